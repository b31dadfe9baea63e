"""The viewer's web server: a Starlette application over a :class:`~.session.ViewerSession`.

Routes (JSON unless said otherwise; every request body is a JSON object sent with
``Content-Type: application/json``):

==========================================  ==============================================
``GET /``                                   the page (``static/index.html``)
``GET /static/NAME``                        its script and style sheet
``GET /api/meta``                           trial, cameras, bones, frame count, files
``GET /api/series``                         scores, statuses, joint angles, flagged frames
``GET /api/frames/K``                       poses, statuses, scores, contours of frame K
                                            (``?contours=0``: without the contours)
``GET /api/frames/K/contours``              the contours packed (``ViewerSession.
                                            contour_bytes``), as the page asks for them
``GET /api/frames/K/views/CAMERA``          the view as JPEG (``?format=png``: PNG)
``GET /api/frames/K/landmarks/BONE``        the bone's landmark candidates projected
``POST /api/nudge``                         ``{frame, bone, axis, amount[, contours]}``
                                            -> frame state
``POST /api/register``                      ``{frame}`` -> ``{job}`` (background)
``POST /api/track``                         ``{frame, direction: forward|backward}``
``GET /api/jobs/ID``, ``POST .../cancel``   a background run's state; stop it
``GET /api/picks``, ``POST /api/picks``     landmark picks; ``{frame, bone, landmark,
                                            camera, u, v}`` adds or moves one
``POST /api/picks/remove``                  ``{frame, bone, landmark, camera}``
``GET /files/trial/PATH``,                  a file inside the trial folder or the result
``GET /files/result/PATH``                  folder, nothing outside them
==========================================  ==============================================

Security: :func:`serve` binds to the loopback address unless told otherwise; when bound
to loopback, requests whose ``Host`` header names another host are refused (400), which
stops DNS-rebinding pages; ``/files`` resolves the path (symbolic links included) and
serves it only when it lies inside one of the two folders; malformed requests get 400
(bad JSON, wrong types), 404 (unknown frame, camera, bone, job, file), 409 (no pose to
start from), 413 (a body over 64 kB) or 415 (not JSON).
"""

from __future__ import annotations

import ipaddress
import json
import math
import socket
import threading
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from fluorotrack.viewer.frames import FORMATS
from fluorotrack.viewer.session import MAX_NUDGE, NUDGE_AXES, ViewerSession

STATIC = Path(__file__).resolve().parent / "static"

#: Default address: loopback only.
DEFAULT_HOST = "127.0.0.1"

#: Largest request body accepted, bytes.
MAX_BODY = 64 * 1024

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1", "[::1]")


def is_loopback(host: str) -> bool:
    """Return True when ``host`` is a loopback address or ``localhost``."""
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _error(status: int, message: str) -> HTTPException:
    return HTTPException(status_code=status, detail=message)


async def _body(request: Request) -> dict[str, Any]:
    if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
        raise _error(415, "the body must be JSON (Content-Type: application/json)")
    length = request.headers.get("content-length")
    if length is not None and (not length.isdigit() or int(length) > MAX_BODY):
        raise _error(413, f"the body must be at most {MAX_BODY} bytes")
    raw = await request.body()
    if len(raw) > MAX_BODY:
        raise _error(413, f"the body must be at most {MAX_BODY} bytes")
    try:
        doc = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise _error(400, "the body is not valid JSON") from None
    if not isinstance(doc, dict):
        raise _error(400, "the body must be a JSON object")
    return doc


def _int(doc: dict[str, Any], key: str) -> int:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise _error(400, f"{key}: expected an integer")
    return value


def _number(doc: dict[str, Any], key: str) -> float:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _error(400, f"{key}: expected a finite number")
    return float(value)


def _text(doc: dict[str, Any], key: str) -> str:
    value = doc.get(key)
    if not isinstance(value, str) or not value or len(value) > 200:
        raise _error(400, f"{key}: expected a name")
    return value


class _Checks:
    """Checks of the frame, bone and camera named in a request (404 when unknown)."""

    def __init__(self, session: ViewerSession) -> None:
        self.session = session
        self.n_frames = session.trial.n_frames

    def frame(self, value: Any) -> int:
        """Return the frame index ``value`` names."""
        try:
            k = int(value)
        except (TypeError, ValueError):
            raise _error(400, f"frame: expected an integer, got {value!r}") from None
        if not 0 <= k < self.n_frames:
            raise _error(404, f"frame {k}: the trial has frames 0..{self.n_frames - 1}")
        return k

    def bone(self, name: str) -> str:
        """Return ``name`` when it is a bone of the trial."""
        if name not in self.session.bones:
            raise _error(404, f"bone {name!r}: not a bone of the trial")
        return name

    def camera(self, name: str) -> str:
        """Return ``name`` when it is a camera of the trial."""
        if name not in self.session.trial.cameras:
            raise _error(404, f"camera {name!r}: not a camera of the trial")
        return name


def _view_routes(session: ViewerSession, check: _Checks) -> list[Route]:
    """Return the routes of what the page shows: meta, series, frames, contours, views."""

    async def meta(request: Request) -> Response:
        return JSONResponse(session.meta())

    async def series(request: Request) -> Response:
        return JSONResponse(session.series())

    async def frame_state(request: Request) -> Response:
        k = check.frame(request.path_params["frame"])
        with_contours = request.query_params.get("contours", "1") != "0"
        return JSONResponse(session.frame_state(k, contours=with_contours))

    async def contours(request: Request) -> Response:
        k = check.frame(request.path_params["frame"])
        return Response(session.contour_bytes(k), media_type="application/octet-stream")

    def view(request: Request) -> Response:  # sync: runs in the thread pool (decoding)
        k = check.frame(request.path_params["frame"])
        cam = check.camera(request.path_params["camera"])
        fmt = request.query_params.get("format", "jpeg")
        if fmt not in FORMATS:
            raise _error(400, f"format: expected one of {', '.join(FORMATS)}")
        data = session.frames.get(k, cam, fmt)
        return Response(data, media_type=f"image/{fmt}",
                        headers={"Cache-Control": "private, max-age=3600"})

    async def landmarks(request: Request) -> Response:
        k = check.frame(request.path_params["frame"])
        bone = check.bone(request.path_params["bone"])
        return JSONResponse(session.projected_landmarks(k, bone))

    return [
        Route("/api/meta", meta),
        Route("/api/series", series),
        Route("/api/frames/{frame}", frame_state),
        Route("/api/frames/{frame}/contours", contours),
        Route("/api/frames/{frame}/views/{camera}", view),
        Route("/api/frames/{frame}/landmarks/{bone}", landmarks),
    ]


def _edit_routes(session: ViewerSession, check: _Checks) -> list[Route]:
    """Return the routes that change the result: nudge, register, track, their jobs."""

    async def nudge(request: Request) -> Response:
        doc = await _body(request)
        k = check.frame(_int(doc, "frame"))
        bone = check.bone(_text(doc, "bone"))
        axis = _text(doc, "axis")
        if axis not in NUDGE_AXES:
            raise _error(400, f"axis: expected one of {', '.join(NUDGE_AXES)}")
        amount = _number(doc, "amount")
        if abs(amount) > MAX_NUDGE:
            raise _error(400, f"amount: at most {MAX_NUDGE} mm or degrees per nudge")
        try:
            return JSONResponse(session.nudge(k, bone, axis, amount,
                                              contours=doc.get("contours", True) is not False))
        except LookupError as exc:
            raise _error(409, str(exc)) from None

    async def register(request: Request) -> Response:
        doc = await _body(request)
        k = check.frame(_int(doc, "frame"))
        try:
            return JSONResponse({"job": session.register_from_here(k)}, status_code=202)
        except LookupError as exc:
            raise _error(409, str(exc)) from None

    async def track(request: Request) -> Response:
        doc = await _body(request)
        k = check.frame(_int(doc, "frame"))
        direction = doc.get("direction", "forward")
        if direction not in ("forward", "backward"):
            raise _error(400, "direction: expected forward or backward")
        try:
            job = session.track_from_here(k, reverse=direction == "backward")
        except LookupError as exc:
            raise _error(409, str(exc)) from None
        return JSONResponse({"job": job}, status_code=202)

    def job_of(request: Request) -> Any:
        try:
            job = session.jobs.jobs.get(int(request.path_params["job"]))
        except ValueError:
            job = None
        if job is None:
            raise _error(404, "no such job")
        return job

    async def job_state(request: Request) -> Response:
        return JSONResponse(job_of(request).to_json())

    async def job_cancel(request: Request) -> Response:
        job = job_of(request)
        session.jobs.cancel(job.id)
        return JSONResponse(job.to_json())

    return [
        Route("/api/nudge", nudge, methods=["POST"]),
        Route("/api/register", register, methods=["POST"]),
        Route("/api/track", track, methods=["POST"]),
        Route("/api/jobs/{job}", job_state),
        Route("/api/jobs/{job}/cancel", job_cancel, methods=["POST"]),
    ]


def _pick_routes(session: ViewerSession, check: _Checks) -> list[Route]:
    """Return the routes of the landmark picks (list, add, remove)."""

    async def picks(request: Request) -> Response:
        if request.method == "GET":
            return JSONResponse(session.picks_json())
        doc = await _body(request)
        k = check.frame(_int(doc, "frame"))
        bone = check.bone(_text(doc, "bone"))
        cam = check.camera(_text(doc, "camera"))
        landmark = _text(doc, "landmark")
        u, v = _number(doc, "u"), _number(doc, "v")
        try:
            return JSONResponse(session.add_pick(k, bone, landmark, cam, u, v))
        except LookupError as exc:
            raise _error(404, str(exc)) from None

    async def picks_remove(request: Request) -> Response:
        doc = await _body(request)
        k = check.frame(_int(doc, "frame"))
        return JSONResponse(session.remove_pick(
            k, check.bone(_text(doc, "bone")), _text(doc, "landmark"),
            check.camera(_text(doc, "camera"))))

    return [
        Route("/api/picks", picks, methods=["GET", "POST"]),
        Route("/api/picks/remove", picks_remove, methods=["POST"]),
    ]


def _file_route(session: ViewerSession) -> Route:
    """Return the route of the trial's and the result's files (inside their folders only)."""
    roots = {"trial": session.trial.root.resolve(), "result": session.result.folder.resolve()}

    async def files(request: Request) -> Response:
        root = roots.get(request.path_params["root"])
        rel = request.path_params["path"]
        if root is None or "\x00" in rel:
            raise _error(404, "no such file")
        target = (root / rel).resolve()
        if not target.is_relative_to(root) or not target.is_file():
            raise _error(404, "no such file")
        return FileResponse(target)

    return Route("/files/{root}/{path:path}", files)


def build_app(session: ViewerSession, *, loopback_only: bool = True) -> Starlette:
    """Return the Starlette application serving ``session``.

    Parameters
    ----------
    session : ViewerSession
        The viewed trial and result.
    loopback_only : bool
        Accept only ``Host`` headers naming a loopback host (set when bound to loopback).

    Returns
    -------
    Starlette
    """
    check = _Checks(session)

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    routes = [
        Route("/", index),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
        *_view_routes(session, check),
        *_edit_routes(session, check),
        *_pick_routes(session, check),
        _file_route(session),
    ]
    middleware = []
    if loopback_only:
        middleware.append(Middleware(TrustedHostMiddleware, allowed_hosts=list(LOOPBACK_NAMES)))

    async def http_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, HTTPException)
        return JSONResponse({"error": exc.detail}, status_code=exc.status_code)

    return Starlette(routes=routes, middleware=middleware,
                     exception_handlers={HTTPException: http_error})


def bind_socket(host: str, port: int) -> socket.socket:
    """Return a listening TCP socket on ``host:port`` (``port=0``: a free port)."""
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    # proto IPPROTO_TCP (not 0): asyncio sets TCP_NODELAY only on sockets that say so, and
    # without it Nagle + delayed ACKs add ~40 ms to every keep-alive response
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host.strip("[]"), port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


class RunningServer:
    """A viewer server on a background thread (tests, benchmarks, notebooks).

    Parameters
    ----------
    session : ViewerSession
        What to serve.
    host : str, optional
        Address to bind (default loopback).
    port : int, optional
        Port (default 0: a free one).
    """

    def __init__(self, session: ViewerSession, host: str = DEFAULT_HOST, port: int = 0) -> None:
        import uvicorn

        self.session = session
        self.socket = bind_socket(host, port)
        self.port = int(self.socket.getsockname()[1])
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{self.port}"
        app = build_app(session, loopback_only=is_loopback(host))
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run,
                                       kwargs={"sockets": [self.socket]}, daemon=True)
        self.thread.start()
        while not self.server.started and self.thread.is_alive():
            self.thread.join(0.02)
        if not self.server.started:
            raise RuntimeError("the viewer server did not start")

    def stop(self) -> None:
        """Stop the server and wait for its thread."""
        self.server.should_exit = True
        self.thread.join(10)
        self.socket.close()

    def __enter__(self) -> RunningServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def serve(session: ViewerSession, host: str = DEFAULT_HOST, port: int = 8765, *,
          on_ready: Any = None) -> None:
    """Serve ``session`` until interrupted (the ``fluorotrack view`` command).

    Parameters
    ----------
    session : ViewerSession
        What to serve.
    host : str
        Address to bind; loopback by default. Any other address makes the viewer (and
        its write access to the result folder) reachable by other machines.
    port : int
        TCP port (0: a free one).
    on_ready : callable, optional
        Called with the URL once the socket is bound.
    """
    import uvicorn

    sock = bind_socket(host, port)
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{sock.getsockname()[1]}/"
    app = build_app(session, loopback_only=is_loopback(host))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False))
    if on_ready is not None:
        on_ready(url)
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
        session.close()
