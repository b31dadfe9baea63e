"""Viewer benchmark: how fast ``fluorotrack view`` shows a new frame (issue 17 acceptance).

A ``spine4-dynamic`` trial at 1344 x 1104 px (binning 2, 8 frames, the truth as result) is
served by the viewer on loopback. Each frame is asked for as the page asks: its two views
(JPEG), its state (JSON) and its contours (4 vertebrae x 2 views, packed), the four
requests at once on four connections:

- ``browser_cold`` / ``browser_scrub``: the page itself in headless Chromium (when
  ``/usr/bin/chromium`` and Playwright are there): the time from asking for a frame to the
  views and contours drawn on the canvases (``viewerState.lastMs``), cache emptied before
  each frame and prefetch off (cold), or frames one after another every 100 ms with
  prefetch on (scrub, 10 frames/s = the page's default playback rate). The acceptance: a
  new frame within 100 ms.
  Chromium's own cache is disabled (every frame is fetched).
- ``cold``: the same over plain HTTP from Python (no drawing), cache emptied, no prefetch:
  read both views from disk, window, encode, compute and pack the contours. The client
  threads share the server's process (and its GIL), so this is an upper bound.
- ``scrub_10fps``: HTTP, one frame every 100 ms, prefetch on.
- ``cached``: HTTP, a frame asked again (the browser going back).
- ``contours``: the packed contours alone, and their size.
- Baseline, same run: the report's overlay of the same frame (``report.overlays.
  overlay_frame`` of both views + PNG encoding), what a user has without the viewer;
  ``ratio_cold_to_overlay`` compares them.

Trials are simulated once into ``cache_dir()/bench-view/`` and reused (``--trial`` gives
one). ``--smoke``: ``examples/tiny-trial`` (80 x 64 px, 3 frames; figures mean nothing).

Run: ``python benchmarks/bench_view.py [--smoke]`` (table on stderr, JSON on stdout) or
``python -m benchmarks view``.
"""

from __future__ import annotations

import argparse
import http.client
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _trial(binning: int, frames: int, given: str | None) -> Path:
    from fluorotrack.data import cache_dir
    from fluorotrack.pipeline.simulate import simulate_trial
    from fluorotrack.simulate.geometry import BiplaneGeometry
    from fluorotrack.simulate.trial import SimulationOptions

    if given:
        return Path(given)
    folder = cache_dir() / "bench-view" / f"spine4-dynamic-b{binning}-f{frames}"
    if not (folder / "simulation.json").is_file():
        print(f"simulating spine4-dynamic (binning {binning}) into {folder}", file=sys.stderr,
              flush=True)
        opts = SimulationOptions(preset="spine4-dynamic", frames=frames, calibration=False,
                                 geometry=BiplaneGeometry(binning=binning))
        simulate_trial(folder, opts)
    return folder


def _get(conn: http.client.HTTPConnection, path: str) -> bytes:
    try:
        conn.request("GET", path)
        resp = conn.getresponse()
    except (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError):
        # The server closed a keep-alive connection left idle past its timeout (uvicorn: 5 s,
        # e.g. while another request of the warm-up compiled numba kernels): ask again on a
        # fresh connection, as a browser does.
        conn.close()
        conn.request("GET", path)
        resp = conn.getresponse()
    body = resp.read()
    if resp.status != 200:
        raise RuntimeError(f"GET {path}: {resp.status} {body[:200]!r}")
    return body


class _Pages:
    """Asks for a frame as the page does: every request at once, one connection each."""

    def __init__(self, port: int, cameras: list[str]) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self.cameras = cameras
        self.paths = [*(f"/api/frames/{{k}}/views/{c}" for c in cameras),
                      "/api/frames/{k}?contours=0", "/api/frames/{k}/contours"]
        self.conns = [http.client.HTTPConnection("127.0.0.1", port, timeout=120)
                      for _ in self.paths]
        self.pool = ThreadPoolExecutor(max_workers=len(self.paths))

    def frame(self, k: int) -> tuple[float, int]:
        """Return (ms until every answer is in, bytes of the packed contours)."""
        t0 = time.perf_counter()
        futures = [self.pool.submit(_get, conn, path.format(k=k))
                   for conn, path in zip(self.conns, self.paths, strict=True)]
        bodies = [f.result() for f in futures]
        return (time.perf_counter() - t0) * 1000.0, len(bodies[-1])

    def close(self) -> None:
        self.pool.shutdown()
        for conn in self.conns:
            conn.close()


def _browser(session, url: str, n: int, repeats: int) -> dict | None:
    """Time the page itself in headless Chromium; None when there is no browser."""
    chromium = Path("/usr/bin/chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None
    if not chromium.exists():
        return None
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"]
    out = {}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(chromium), args=args)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        cdp = page.context.new_cdp_session(page)
        cdp.send("Network.setCacheDisabled", {"cacheDisabled": True})  # every frame is new
        page.goto(url + "/")
        page.wait_for_selector("body[data-ready='1']", timeout=120000)

        def show(k: int) -> float:
            page.evaluate(f"showFrame({k})")
            page.wait_for_function(f"document.body.dataset.shownFrame === '{k}'",
                                   timeout=60000)
            return float(page.evaluate("viewerState.lastMs"))

        for mode, prefetch in (("cold", 0), ("scrub", 4)):
            session.frames.prefetch = prefetch
            times = []
            for _ in range(repeats):
                session.frames.clear()
                page.evaluate("showFrame(0)")  # JS side: any frame but the next
                page.wait_for_function("document.body.dataset.shownFrame === '0'")
                for k in range(1, n):
                    if mode == "cold":
                        session.frames.clear()
                    t0 = time.perf_counter()
                    times.append(show(k))
                    if mode == "scrub":
                        time.sleep(max(0.0, 0.1 - (time.perf_counter() - t0)))
            out[f"browser_{mode}"] = _stats(times)
        browser.close()
    session.frames.prefetch = 0
    return out


def _stats(values: list[float]) -> dict:
    return {"median_ms": float(np.median(values)), "max_ms": float(np.max(values)),
            "n": len(values)}


def _http_timings(session: object, port: int, cameras: list[str], n: int, repeats: int
                  ) -> tuple[list[float], list[int], list[float], list[float], list[float]]:
    """Time the page's requests over HTTP: cold, packed sizes, cached, contours, 10 fps scrub."""
    pages = _Pages(port, cameras)
    pages.frame(0)  # warm-up: numba kernels, first encodes
    cold, packed = [], []
    for _ in range(repeats):
        for k in range(n):
            session.frames.clear()
            ms, nbytes = pages.frame(k)
            cold.append(ms)
            packed.append(nbytes)
    cached = []
    for k in range(n):
        pages.frame(k)  # fill the cache
        cached.append(pages.frame(k)[0])
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    t_contours = []
    for k in range(n):
        t0 = time.perf_counter()
        _get(conn, f"/api/frames/{k}/contours")
        t_contours.append((time.perf_counter() - t0) * 1000.0)
    conn.close()
    session.frames.prefetch = 4
    scrub = []
    for _ in range(repeats):
        session.frames.clear()
        for k in range(n):
            t0 = time.perf_counter()
            scrub.append(pages.frame(k)[0])
            time.sleep(max(0.0, 0.1 - (time.perf_counter() - t0)))
    session.frames.prefetch = 0
    pages.close()
    return cold, packed, cached, t_contours, scrub


def _overlay_timings(session: object, n: int) -> list[float]:
    """Time the baseline: the report's overlay of both views of each frame, PNG-encoded."""
    import cv2

    from fluorotrack.report.overlays import overlay_frame

    trial = session.trial
    cameras = list(trial.cameras)
    overlay = []
    for k in range(n):
        t0 = time.perf_counter()
        images = trial.read_frame(k)
        poses = session.result.poses(k)
        rgb = overlay_frame(images, trial.cameras, session.bones, poses, frame=k,
                            max_view_px=max(trial.cameras[cameras[0]].width, 1))
        cv2.imencode(".png", rgb)
        overlay.append((time.perf_counter() - t0) * 1000.0)
    return overlay


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_view", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="examples/tiny-trial, 1 repeat")
    parser.add_argument("--trial", default=None, help="a trial folder with truth/poses.csv")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    from fluorotrack.viewer.server import RunningServer
    from fluorotrack.viewer.session import ViewerSession

    repeats = 1 if args.smoke else max(1, args.repeats)
    tiny = Path(__file__).resolve().parents[1] / "examples" / "tiny-trial"
    folder = tiny if args.smoke and not args.trial else _trial(2, 8, args.trial)
    work = Path(tempfile.mkdtemp(prefix="bench-view-"))
    try:
        result = work / "result"
        result.mkdir()
        shutil.copy(folder / "truth" / "poses.csv", result / "poses.csv")
        session = ViewerSession(folder, result, prefetch=0)
        trial = session.trial
        cameras = list(trial.cameras)
        n = trial.n_frames
        size = f"{trial.cameras[cameras[0]].width} x {trial.cameras[cameras[0]].height}"
        out: dict = {"trial": str(folder), "image_size": size, "frames": n,
                     "bones": len(session.bones)}
        with RunningServer(session) as server:
            cold, packed, cached, t_contours, scrub = _http_timings(session, server.port,
                                                                    cameras, n, repeats)
            if not args.smoke:
                browser = _browser(session, server.url, n, repeats)
                if browser is not None:
                    out.update(browser)
        session.close()
        overlay = _overlay_timings(session, n)
        out["cold"] = _stats(cold)
        out["scrub_10fps"] = _stats(scrub)
        out["cached"] = _stats(cached)
        out["contours"] = {**_stats(t_contours), "packed_kb": float(np.mean(packed)) / 1024}
        out["overlay_baseline"] = _stats(overlay)
        out["ratio_cold_to_overlay"] = out["cold"]["median_ms"] / out["overlay_baseline"][
            "median_ms"]
        headline = out.get("browser_cold", out["cold"])
        out["within_100ms_cold"] = bool(headline["median_ms"] <= 100.0)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    _print_table(out, size, n)
    return out


def _print_table(out: dict, size: str, n: int) -> None:
    """Print the benchmark's table on stderr."""
    print(f"viewer, {size} px, {n} frames, {out['bones']} bones (ms: median / worst)",
          file=sys.stderr)
    for key in ("browser_cold", "browser_scrub", "cold", "scrub_10fps", "cached", "contours",
                "overlay_baseline"):
        if key in out:
            print(f"  {key:17s} {out[key]['median_ms']:8.1f} / {out[key]['max_ms']:8.1f}",
                  file=sys.stderr)
    print(f"  packed contours {out['contours']['packed_kb']:.0f} kB per frame; cold / overlay "
          f"= {out['ratio_cold_to_overlay']:.2f}", file=sys.stderr)


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
