"""Simulator benchmark of the ``-real`` presets: one frame pair, against the plain presets'.

Figures per detector size (binning 2 = the default 1344 x 1104, and binning 8 = the test
fixtures' 336 x 276): median wall time (after a warm-up) of one ``spine4-static-real`` frame
pair -- four finer bones cast by the simulator's own ray caster over the cached body,
markers, the polychromatic image chain -- and, as the baseline in the same run, one
``spine4-static`` frame pair (registration-style DRRs, log, window) at the same size. Also
the one-off set-up of the real chain (rendering bones, exposure; the body's render is cached
per camera geometry, so its first-time cost is reported separately when it happens). CPU
time of all threads is reported too: on a shared, loaded machine the wall time overstates.

Run: ``python benchmarks/bench_simulate_real.py [--smoke] [--binning 2,8] [--repeats N]``
(JSON on stdout) or ``python -m benchmarks simulate_real``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import statistics
import sys
import time

import numba
import numpy as np


def _time(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_simulate_real", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="binning 16 only, 1 run")
    parser.add_argument("--binning", default="2,8", help="detector binnings (default 2,8)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    from fluorotrack.simulate.geometry import BiplaneGeometry, camera_rays
    from fluorotrack.simulate.motion import make_motion
    from fluorotrack.simulate.presets import get_preset
    from fluorotrack.simulate.real_chain import RealChain
    from fluorotrack.simulate.trial import PlainChain, SimulationOptions, with_overrides

    binnings = [16] if args.smoke else [int(b) for b in args.binning.split(",")]
    repeats = 1 if args.smoke else max(args.repeats, 1)
    result: dict = {"threads": numba.get_num_threads(), "repeats": repeats, "sizes": {}}
    for binning in binnings:
        options = with_overrides(SimulationOptions(preset="spine4-static-real"),
                                 binning=binning, seed=0)
        geometry = BiplaneGeometry(binning=binning)
        rays = camera_rays(geometry)
        t0 = time.perf_counter()
        real = RealChain(options, get_preset("spine4-static-real"), rays)
        t_setup = time.perf_counter() - t0
        plain = PlainChain(dataclasses.replace(options, preset="spine4-static"),
                           get_preset("spine4-static"), "limb", rays)
        tf_rest = plain.scene.tf_world_ct
        names = list(real.bones)
        centroids = np.array([b.affine[:3, :3] @ (np.array(b.channels.shape[:3]) / 2)
                              + b.affine[:3, 3] + tf_rest[:3, 3] for b in real.bones.values()])
        motions, _, _ = make_motion("static", 1, centroids, seed=0)
        poses = {n: motions[0, k] @ tf_rest for k, n in enumerate(names)}
        beads = np.array([tf_rest[:3, :3] @ c + tf_rest[:3, 3] for c in centroids])
        real_s, real_cpu = _time(functools.partial(real.render_frame, poses, beads), repeats)
        plain_s, plain_cpu = _time(functools.partial(plain.render_frame, poses, beads), repeats)
        w, h = geometry.size
        result["sizes"][f"{w}x{h}"] = {
            "binning": binning,
            "real_frame_pair_s": real_s,
            "real_frame_pair_cpu_s": real_cpu,
            "plain_frame_pair_s": plain_s,
            "plain_frame_pair_cpu_s": plain_cpu,
            "real_over_plain": real_s / plain_s,
            "real_setup_s": t_setup,
            "real_background_render_s": sum(real.seconds["background"].values()),
        }
        print(f"simulate_real: {w}x{h}: -real frame pair {real_s:.2f} s wall ({real_cpu:.2f} s "
              f"CPU), plain {plain_s:.2f} s ({plain_cpu:.2f} s CPU): x{real_s / plain_s:.1f}; "
              f"set-up {t_setup:.1f} s (body render "
              f"{result['sizes'][f'{w}x{h}']['real_background_render_s']:.1f} s, 0 if cached)",
              file=sys.stderr)
    return result


if __name__ == "__main__":
    print(json.dumps(main()))
