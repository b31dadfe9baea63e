"""``fluorotrack view``: review and correct a result in the browser (see docs/viewer.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fluorotrack.cli._common import emit_json, info
from fluorotrack.errors import InputError

NAME = "view"
HELP = ("review and correct a result in the browser: both views, contours, plots, nudges, "
        "register/track from a frame, landmark picks")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "result", type=Path, nargs="?", default=None,
        help="result folder (poses.csv of register or track; corrections are written there; "
        "default: TRIAL/viewer-result)",
    )  # fmt: skip
    parser.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0: any)")
    parser.add_argument(
        "--host", default="127.0.0.1",
        help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 lets "
        "every machine that reaches this one see and edit the result)",
    )  # fmt: skip
    parser.add_argument(
        "--picks", type=Path, default=None, metavar="PICKS.csv",
        help="landmark picks file written by the viewer (default: RESULT/picks.csv)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Load the trial and result, then serve the viewer until interrupted."""
    try:
        from fluorotrack.viewer.server import is_loopback, serve
        from fluorotrack.viewer.session import ViewerSession
    except ImportError as exc:  # the optional extra is missing
        raise InputError(
            f"fluorotrack view needs the 'view' extra ({exc.name} is missing): "
            "pip install 'fluorotrack[view]'"
        ) from None
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port: {args.port} is not a TCP port (0..65535)")
    if args.result is not None and args.result.exists() and not args.result.is_dir():
        raise InputError(f"{args.result}: the result must be a folder (holding poses.csv)")
    session = ViewerSession(args.trial, args.result, picks_path=args.picks)
    if not is_loopback(args.host):
        info(f"[yellow]warning:[/] listening on {args.host}: other machines can see the trial "
             "and change the result")

    def ready(url: str) -> None:
        info(f"viewing {session.trial.name} ({session.trial.n_frames} frames) and "
             f"{session.result.path}")
        info(f"open {url} in a browser; Ctrl+C stops")
        if args.json:
            emit_json({"url": url, "trial": str(session.trial.path),
                       "result": str(session.result.path), "picks": str(session.picks_path)})

    try:
        serve(session, args.host, args.port, on_ready=ready)
    except OSError as exc:
        raise InputError(f"{args.host}:{args.port}: cannot listen ({exc.strerror})") from None
    except KeyboardInterrupt:  # Ctrl+C is how a server is stopped: not an error
        pass
    info("viewer stopped")
    return 0
