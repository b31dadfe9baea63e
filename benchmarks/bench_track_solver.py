"""Tracking with the analytic solver against finite differences, and a long trial end to end.

Figures (issue 13, the tracking lines of its acceptance), tracking's own settings (the
trial's ``[registration]`` table on top of
:data:`~fluorotrack.registration.options.RECOMMENDED_SETTINGS`: ``pathlength``) with the
optimizer set:

- ``dynamic``: ``spine4-dynamic`` (36 frames, ``--binning``, default 2: 1344 x 1104)
  tracked in the same run with ``optimizer = "analytic"`` (BFGS on the analytic gradients,
  ``registration.solver``) and ``optimizer = "fd"`` (BFGS on finite differences) over its
  first ``--fd-frames`` frames, then, unless ``--fd-frames 0`` or it covers them all, with
  ``analytic`` over every frame: seconds per frame of each (wall time of the tracker: frame
  preparation and prediction included), the ratio fd / analytic on the same frames, and
  the mean absolute error per axis of each against the truth.
- ``long``: a ``--long-frames`` (300) frame ``spine4-dynamic`` trial of the 4 vertebrae
  (``--long-binning``, default 8: 336 x 276) simulated (once, cached) and tracked end to end
  with ``analytic``: minutes to simulate (0 when cached), to track, seconds per frame,
  errors. fd is not run on it; ``dynamic`` gives the ratio.

Trials live in ``cache_dir()/bench-track/`` (``--dynamic`` / ``--long`` take existing
ones). ``--smoke``: ``spine4-fast`` at binning 16 over 2 frames, tracked with both (figures
mean nothing).

Run: ``python benchmarks/bench_track_solver.py [--smoke] [--skip-long]`` (table on stderr,
JSON on stdout) or ``python -m benchmarks track_solver``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

AXES = ("dx_mm", "dy_mm", "dz_mm", "theta_deg", "phi_deg", "psi_deg")
OPTIMIZERS = ("analytic", "fd")


def _trial(preset: str, binning: int, frames: int | None, seed: int, given: str | None
           ) -> tuple[Path, float]:
    """The trial folder and the seconds its simulation took here (0 when cached)."""
    from fluorotrack.data import cache_dir
    from fluorotrack.pipeline.simulate import simulate_trial
    from fluorotrack.simulate.geometry import BiplaneGeometry
    from fluorotrack.simulate.trial import SimulationOptions

    if given:
        return Path(given), 0.0
    folder = cache_dir() / "bench-track" / f"{preset}-b{binning}-f{frames or 'default'}-s{seed}"
    if (folder / "trial.toml").is_file() and (folder / "simulation.json").is_file():
        return folder, 0.0
    print(f"simulating {preset} ({frames or 'default'} frames, binning {binning}) into "
          f"{folder}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    opts = SimulationOptions(preset=preset, frames=frames, seed=seed, calibration=False,
                             geometry=BiplaneGeometry(binning=binning))
    simulate_trial(folder, opts)
    return folder, time.perf_counter() - t0


def _errors(trial, out: Path, frames: int) -> dict:
    from fluorotrack.evaluation.errors import compute_errors, summarize_errors
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    truth = poses_by_bone(read_poses_csv(trial.truth))
    truth = {b: {f: tf for f, tf in d.items() if f < frames} for b, d in truth.items()}
    result = poses_by_bone(read_poses_csv(out / "poses.csv"))
    anat = {b.name: b.tf_model_anat for b in trial.load_bones().values()}
    summary = summarize_errors(compute_errors(truth, result, anat))
    keys = [f"{a.rsplit('_', 1)[0]}_mean_{a.rsplit('_', 1)[1]}" for a in AXES]
    keys += ["translation_mean_mm", "rotation_mean_deg", "worst_mm", "worst_deg"]
    return {k: float(summary[k]) for k in keys if k in summary}


def _track(folder: Path, out: Path, optimizer: str, frames: int | None = None) -> dict:
    """Track the trial (its first ``frames``) with one optimizer; s/frame, status, errors."""
    from fluorotrack.io.trial import load_trial
    from fluorotrack.registration.options import RegistrationOptions
    from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order
    from fluorotrack.tracking.options import registration_table

    trial = load_trial(folder)
    table = {**registration_table(trial), "optimizer": optimizer}
    registration = RegistrationOptions.from_mapping(table, source=f"{trial.path}")
    options = TrackingOptions.from_mapping((trial.options or {}).get("tracking", {}))
    n = min(frames or trial.n_frames, trial.n_frames)
    t0 = time.perf_counter()
    summary = Tracker(trial, options=options, registration=registration).run(
        out, frame_order(0, n), overwrite=True)
    wall = time.perf_counter() - t0
    return {
        "optimizer": optimizer, "similarity": registration.similarity,
        "frames": summary.frames, "seconds": wall,
        "seconds_per_frame": wall / max(summary.frames, 1),
        "bone_frames_failed": sum(len(v) for v in summary.failed_frames.values()),
        "bone_frames_low_score": sum(c.get("low-score", 0)
                                     for c in summary.status_counts.values()),
        "errors": _errors(trial, out, n),
    }


def _print(title: str, res: dict) -> None:
    e = res["errors"]
    means = [e.get(a.rsplit("_", 1)[0] + "_mean_" + a.rsplit("_", 1)[1], float("nan"))
             for a in AXES]
    axes = "  ".join(f"{a}={v:.3f}" for a, v in zip(AXES, means, strict=True))
    print(f"{title}: {res['frames']} frames, {res['seconds_per_frame']:.2f} s/frame, "
          f"{res['bone_frames_failed']} bone-frames failed; mean |error| {axes}",
          file=sys.stderr, flush=True)


def _compare(folder: Path, work: Path, label: str, frames: int | None) -> dict:
    """Both optimizers over the first ``frames`` frames, then analytic over all."""
    runs: dict = {}
    for optimizer in OPTIMIZERS:
        runs[optimizer] = _track(folder, work / f"{folder.name}-{optimizer}", optimizer, frames)
        _print(f"{label}, first {frames or 'all'} frames, {optimizer}", runs[optimizer])
    runs["fd_over_analytic_seconds"] = (runs["fd"]["seconds_per_frame"]
                                        / runs["analytic"]["seconds_per_frame"])
    if frames and runs["analytic"]["frames"] == frames:
        runs["analytic_all"] = _track(folder, work / f"{folder.name}-analytic-all", "analytic")
        _print(f"{label}, all frames, analytic", runs["analytic_all"])
    return runs


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; return its figures (module docstring)."""
    parser = argparse.ArgumentParser(prog="bench_track_solver", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="tiny trial, figures meaningless")
    parser.add_argument("--binning", type=int, default=2, help="binning of spine4-dynamic")
    parser.add_argument("--fd-frames", type=int, default=6,
                        help="frames of spine4-dynamic tracked with both optimizers")
    parser.add_argument("--long-binning", type=int, default=8,
                        help="binning of the long trial")
    parser.add_argument("--long-frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dynamic", default=None, help="existing spine4-dynamic trial folder")
    parser.add_argument("--long", default=None, help="existing long trial folder")
    parser.add_argument("--skip-dynamic", action="store_true")
    parser.add_argument("--skip-long", action="store_true")
    args = parser.parse_args(argv)

    from fluorotrack.data import cache_dir

    work = cache_dir() / "bench-track" / "runs"
    if args.smoke:
        folder, _ = _trial("spine4-fast", 16, 2, args.seed, None)
        return {"smoke": _compare(folder, work, "smoke", None)}
    results: dict = {}
    if not args.skip_dynamic:
        folder, _ = _trial("spine4-dynamic", args.binning, None, args.seed, args.dynamic)
        results["dynamic"] = _compare(folder, work, "spine4-dynamic", args.fd_frames)
    if not args.skip_long:
        t0 = time.perf_counter()
        folder, simulated = _trial("spine4-dynamic", args.long_binning, args.long_frames,
                                   args.seed, args.long)
        res = _track(folder, work / f"{folder.name}-analytic", "analytic")
        res["simulate_minutes"] = simulated / 60.0
        res["track_minutes"] = res["seconds"] / 60.0
        res["end_to_end_minutes"] = (time.perf_counter() - t0) / 60.0
        _print(f"{args.long_frames}-frame spine4-dynamic (binning {args.long_binning}), "
               "analytic", res)
        results["long"] = res
    return results


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2, default=float))
