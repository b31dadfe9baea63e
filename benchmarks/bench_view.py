"""Viewer benchmark: how fast ``fluorotrack view`` shows a new frame (issue 17 acceptance).

A ``spine4-dynamic`` trial at 1344 x 1104 px (binning 2, 8 frames, the truth as result) is
served by the viewer on loopback and asked over HTTP, as the page asks, for each frame's two
views (JPEG) and its state (poses and the contours of the 4 vertebrae in both views):

- ``cold``: a frame never seen before, cache emptied and no prefetch: read both views from
  disk, window, encode, compute and send the contours. Median and worst over frames and
  repeats (ms). The acceptance: a new frame within 100 ms.
- ``scrub``: frames asked one after another every 100 ms (10 frames/s, the page's default
  playback rate) with the viewer's background prefetch on, the way scrubbing and playing
  meet them: median and worst ms.
- ``cached``: a frame asked again (the browser going back).
- ``contours``: the state request alone (contours of 4 bones x 2 views) and its size.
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
    conn.request("GET", path)
    resp = conn.getresponse()
    body = resp.read()
    if resp.status != 200:
        raise RuntimeError(f"GET {path}: {resp.status} {body[:200]!r}")
    return body


def _frame(conn: http.client.HTTPConnection, k: int, cameras: list[str]) -> tuple[float, int]:
    """Ask for one frame as the page does; return (ms, bytes of the state)."""
    t0 = time.perf_counter()
    for cam in cameras:
        _get(conn, f"/api/frames/{k}/views/{cam}")
    state = _get(conn, f"/api/frames/{k}")
    return (time.perf_counter() - t0) * 1000.0, len(state)


def _stats(values: list[float]) -> dict:
    return {"median_ms": float(np.median(values)), "max_ms": float(np.max(values)),
            "n": len(values)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_view", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="examples/tiny-trial, 1 repeat")
    parser.add_argument("--trial", default=None, help="a trial folder with truth/poses.csv")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    from fluorotrack.report.overlays import overlay_frame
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
            conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=120)
            _frame(conn, 0, cameras)  # warm-up: numba kernels, first encodes
            cold, state_bytes = [], []
            for _ in range(repeats):
                for k in range(n):
                    session.frames.clear()
                    ms, nbytes = _frame(conn, k, cameras)
                    cold.append(ms)
                    state_bytes.append(nbytes)
            cached = [_frame(conn, k, cameras)[0] for k in range(n)]
            t_state = []
            for k in range(n):
                t0 = time.perf_counter()
                _get(conn, f"/api/frames/{k}")
                t_state.append((time.perf_counter() - t0) * 1000.0)
            session.frames.prefetch = 4
            scrub = []
            for _ in range(repeats):
                session.frames.clear()
                for k in range(n):
                    t0 = time.perf_counter()
                    scrub.append(_frame(conn, k, cameras)[0])
                    time.sleep(max(0.0, 0.1 - (time.perf_counter() - t0)))
            conn.close()
        session.close()
        overlay = []
        for k in range(n):
            t0 = time.perf_counter()
            images = trial.read_frame(k)
            poses = session.result.poses(k)
            rgb = overlay_frame(images, trial.cameras, session.bones, poses, frame=k,
                                max_view_px=max(trial.cameras[cameras[0]].width, 1))
            import cv2

            cv2.imencode(".png", rgb)
            overlay.append((time.perf_counter() - t0) * 1000.0)
        out["cold"] = _stats(cold)
        out["scrub_10fps"] = _stats(scrub)
        out["cached"] = _stats(cached)
        out["contours"] = {**_stats(t_state), "state_kb": float(np.mean(state_bytes)) / 1024}
        out["overlay_baseline"] = _stats(overlay)
        out["ratio_cold_to_overlay"] = out["cold"]["median_ms"] / out["overlay_baseline"][
            "median_ms"]
        out["within_100ms_cold"] = bool(out["cold"]["median_ms"] <= 100.0)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"viewer, {size} px, {n} frames, {out['bones']} bones (ms: median / worst)",
          file=sys.stderr)
    for key in ("cold", "scrub_10fps", "cached", "contours", "overlay_baseline"):
        print(f"  {key:17s} {out[key]['median_ms']:8.1f} / {out[key]['max_ms']:8.1f}",
              file=sys.stderr)
    print(f"  state (contours) {out['contours']['state_kb']:.0f} kB per frame; cold / overlay "
          f"= {out['ratio_cold_to_overlay']:.2f}", file=sys.stderr)
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
