"""Simulator benchmark: one biplanar frame pair with four moving vertebrae, background cached.

Figure: median wall time (after a warm-up) of rendering one frame pair at binning 2
(1344 x 1104 pixels per view): the four bone sub-volumes ray-cast at their poses over the
cached background line integrals, plus image formation (blur, Poisson noise, log, window).
Baseline measured in the same run: the one-off background render of both views (the whole
static CT, what the cache saves per frame). Target: <= 2 s per frame pair on 2 cores. The CPU
time of all threads is reported too: on a shared, loaded machine the wall time overstates.

Run: ``python benchmarks/bench_simulate.py [--smoke] [--repeats N]`` (JSON on stdout) or
``python -m benchmarks simulate``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numba
import numpy as np


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_simulate", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="tiny detector (binning 16), 1 run")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    from fluorotrack.imaging.drr import render_drr
    from fluorotrack.simulate.formation import FormationSettings, form_image, window_for
    from fluorotrack.simulate.geometry import BiplaneGeometry, camera_rays
    from fluorotrack.simulate.motion import make_motion
    from fluorotrack.simulate.trial import load_scene, render_bones

    binning = 16 if args.smoke else 2
    repeats = 1 if args.smoke else max(args.repeats, 1)
    scene, _ = load_scene("spine4-static")  # the trials' scene (cached after a first build)
    geometry = BiplaneGeometry(binning=binning)
    rays = camera_rays(geometry)
    names = list(scene.bones)
    centroids = []
    for n in names:
        b = scene.bones[n]
        idx = np.argwhere(b.mu > 0).mean(axis=0)
        centroids.append(b.affine[:3, :3] @ idx + b.affine[:3, 3] + scene.tf_world_ct[:3, 3])
    motions, _, _ = make_motion("static", 1, np.array(centroids), seed=0)
    poses = {n: motions[0, k] @ scene.tf_world_ct for k, n in enumerate(names)}

    # baseline: the background of both views (the cached part), first call compiles
    render_drr(scene.background_mu[:8, :8, :8], scene.background_affine, rays["cam1"])
    t0 = time.perf_counter()
    background = {c: render_drr(scene.background_mu, scene.background_affine, r,
                                tf_world_volume=scene.tf_world_ct) for c, r in rays.items()}
    t_background = time.perf_counter() - t0

    formation = FormationSettings()
    windows = {c: window_for(background[c], formation) for c in rays}
    rng = np.random.default_rng(0)

    def frame_pair() -> None:
        for c, r in rays.items():
            line = render_bones(scene, r, poses, background[c].copy())
            form_image(line, settings=formation, pitch_mm=geometry.pitch_mm,
                       window=windows[c], rng=rng)

    frame_pair()  # warm-up
    times = []
    cpu = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        c0 = time.process_time()
        frame_pair()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    t_bones = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for c, r in rays.items():
            render_bones(scene, r, poses, np.zeros_like(background[c]))
        t_bones.append(time.perf_counter() - t0)
    w, h = geometry.size
    result = {
        "detector": f"{w}x{h}",
        "bones": len(names),
        "threads": numba.get_num_threads(),
        "frame_pair_s": statistics.median(times),
        "frame_pair_cpu_s": statistics.median(cpu),
        "bones_raycast_s": statistics.median(t_bones),
        "background_pair_s": t_background,
        "speedup_vs_background": t_background / statistics.median(times),
        "target_frame_pair_s": 2.0,
        "meets_target": bool(statistics.median(times) <= 2.0),
        "repeats": repeats,
    }
    print(f"simulate: frame pair {result['frame_pair_s']:.3f} s wall "
          f"({result['frame_pair_cpu_s']:.3f} s CPU, all threads) at {w}x{h} with "
          f"{len(names)} bones ({result['bones_raycast_s']:.3f} s ray casting), background "
          f"render {t_background:.2f} s (baseline; cached in trials), {result['threads']} "
          f"threads", file=sys.stderr)
    return result


if __name__ == "__main__":
    print(json.dumps(main()))
