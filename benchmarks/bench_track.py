"""Tracking benchmark: whole simulated trials tracked, errors against truth, failures counted.

Figures (issue 6 acceptance):

- ``dynamic``: ``spine4-dynamic`` (36 frames, binning 2) tracked with template prediction
  and, as its baseline, constant velocity only (``--dynamic-predictors``): frames tracked,
  per-status counts, mean absolute error per axis (dx, dy, dz mm in each bone's true
  anatomical axes; theta, phi, psi deg, y-x-z Euler angles of ``R_true^T R_est``) per bone
  and pooled, against the paper's dynamic 0.36 mm / 0.42 deg.
- ``fast``: ``spine4-fast`` (6-10 mm, 5-8 deg between frames) tracked with template
  prediction, with constant velocity only (``--no-template``), from the previous frame's
  result (the paper's plain frame-by-frame registration), and with constant velocity
  plus the whole-bone search (``velocity-shift``, ``template-shift``: ``[tracking] shift =
  true``, ``tracking.motion_search``; the plain runs are their baselines);
  ``--fast-predictors`` picks the runs (``-noshift``: the search off),
  ``--fast-frames`` a shorter trial. Failed frames and errors of each, same run.
- ``dynamic_refined``: with ``--dynamic-refine [KEY=VALUE,...]``, each dynamic run is
  refined after tracking (the temporal refinement, ``tracking.refine``; the keys override
  ``RefineOptions``, e.g. ``refine_weight=0.05,refine_sweeps=2``) and scored again: mean
  per-axis error, worst bone-frame (distance, angle), bone-frames failed, seconds per frame
  of tracking and of the pass, against issue 15's line (0.15 mm / 0.15 deg mean, none worse
  than 0.5 mm / 0.5 deg, none failed). ``--dynamic-frames N``: only the first N frames.
  Measured (docs/tracking.md, "Temporal refinement"; the same track-then-refine through
  ``track --refine``, scored by score_poses): spine4-dynamic-real, binning 4, all 36
  frames, template prediction: per-axis means tracked 1.657/0.526/0.292 mm,
  1.313/1.239/1.038 deg, refined 1.637/0.456/0.244 mm, 1.241/1.328/1.067 deg; worst
  15.11 mm / 8.99 deg -> 15.27 / 8.39; none failed; 86.8 s/frame tracking (load 9-15),
  the pass one registration per frame plus one per flagged frame.
- seconds per frame of each run (wall time, this machine).

Trials are simulated once into ``cache_dir()/bench-track/`` and reused, or given with
``--dynamic`` / ``--fast``. ``--smoke``: ``spine4-fast`` at binning 16 over 2 frames, tracked
with templates (its figures mean nothing).

Run: ``python benchmarks/bench_track.py [--smoke] [--binning N]`` (table on stderr, JSON on
stdout) or ``python -m benchmarks track``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

AXES = ("dx_mm", "dy_mm", "dz_mm", "theta_deg", "phi_deg", "psi_deg")


def _trial(preset: str, binning: int, frames: int | None, seed: int, given: str | None) -> Path:
    from fluorotrack.data import cache_dir
    from fluorotrack.pipeline.simulate import simulate_trial
    from fluorotrack.simulate.geometry import BiplaneGeometry
    from fluorotrack.simulate.trial import SimulationOptions

    if given:
        return Path(given)
    folder = cache_dir() / "bench-track" / f"{preset}-b{binning}-f{frames or 'default'}-s{seed}"
    if not (folder / "trial.toml").is_file() or not (folder / "simulation.json").is_file():
        print(f"simulating {preset} (binning {binning}) into {folder}", file=sys.stderr,
              flush=True)
        opts = SimulationOptions(preset=preset, frames=frames, seed=seed, calibration=False,
                                 geometry=BiplaneGeometry(binning=binning))
        simulate_trial(folder, opts)
    return folder


def _evaluate(trial, out: Path) -> dict:
    from fluorotrack.evaluation.errors import compute_errors, summarize_errors
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    truth = poses_by_bone(read_poses_csv(trial.truth))
    result = poses_by_bone(read_poses_csv(out / "poses.csv"))
    frames = {b.name: b.tf_model_anat for b in trial.load_bones().values()}
    summary = summarize_errors(compute_errors(truth, result, frames))
    pick = ["n", "translation_mean_mm", "rotation_mean_deg", "worst_mm", "worst_deg"]
    pick += [f"{a.rsplit('_', 1)[0]}_mean_{a.rsplit('_', 1)[1]}" for a in AXES]
    out_dict = {k: summary[k] for k in pick if k in summary}
    out_dict["missing"] = summary.get("missing")
    out_dict["bones"] = {b: {k: s[k] for k in pick if k in s}
                         for b, s in summary.get("bones", {}).items()}
    return out_dict


def _track(folder: Path, out: Path, predictor: str, *, frames: int | None = None,
           tracking: dict | None = None) -> dict:
    """Track ``folder`` (its first ``frames``) with ``predictor`` and ``tracking`` keys."""
    from fluorotrack.io.trial import load_trial
    from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order

    trial = load_trial(folder)
    table = {**(trial.options or {}).get("tracking", {}), **(tracking or {})}
    options = replace(TrackingOptions.from_mapping(table), predictor=predictor)
    n = trial.n_frames if frames is None else min(frames, trial.n_frames)
    t0 = time.perf_counter()
    summary = Tracker(trial, options=options).run(out, frame_order(0, n), overwrite=True)
    wall = time.perf_counter() - t0
    failed = sum(len(v) for v in summary.failed_frames.values())
    low = sum(c["low-score"] for c in summary.status_counts.values())
    result = {
        "frames": summary.frames,
        "bone_frames_failed": failed,
        "bone_frames_low_score": low,
        "frames_with_a_failure": len({k for v in summary.failed_frames.values() for k in v}),
        "predictors": {p: sum(c[p] for c in summary.predictor_counts.values())
                       for p in ("initial", "template", "velocity", "previous", "shift",
                                 "recovered")},
        "seconds_per_frame": wall / max(summary.frames, 1),
    }
    result["errors"] = _evaluate(trial, out)
    return result


def _refine(folder: Path, out: Path, predictor: str, keys: str, frames: int | None) -> dict:
    """Track ``folder`` into ``out/tracked``, then refine it into ``out``; score both."""
    from fluorotrack.io.trial import load_trial
    from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order
    from fluorotrack.tracking.refine import RefineOptions, refine_run

    trial = load_trial(folder)
    options = replace(TrackingOptions.from_mapping((trial.options or {}).get("tracking", {})),
                      predictor=predictor)
    pairs = [kv.split("=", 1) for kv in keys.split(",") if kv]
    refine = RefineOptions(**{**{k.strip(): json.loads(v) for k, v in pairs}, "refine": True})
    n = trial.n_frames if frames is None else min(frames, trial.n_frames)
    order = frame_order(0, n)
    tracker = Tracker(trial, options=options)
    t0 = time.perf_counter()
    tracked = tracker.run(out / "tracked", order, overwrite=True)
    t1 = time.perf_counter()
    summary = refine_run(tracker, out, order, refine, tracked)
    t2 = time.perf_counter()

    def line(errors: dict, failed: int) -> dict:
        t_axes = [errors[f"{a}_mean_mm"] for a in ("dx", "dy", "dz")]
        r_axes = [errors[f"{a}_mean_deg"] for a in ("theta", "phi", "psi")]
        return {"max_axis_mean_mm": float(np.max(t_axes)),
                "max_axis_mean_deg": float(np.max(r_axes)),
                "meets_issue_15": bool(failed == 0 and np.max(t_axes) <= 0.15
                                       and np.max(r_axes) <= 0.15
                                       and errors["worst_mm"] <= 0.5
                                       and errors["worst_deg"] <= 0.5)}

    before = _evaluate(trial, out / "tracked")
    after = _evaluate(trial, out)
    failed_before = sum(len(v) for v in tracked.failed_frames.values())
    failed_after = sum(len(v) for v in summary.failed_frames.values())
    return {"frames": n, "refine": {k: v for k, v in vars(refine).items()},
            "tracked": {"errors": before, "bone_frames_failed": failed_before,
                        "seconds_per_frame": (t1 - t0) / n, **line(before, failed_before)},
            "refined": {"errors": after, "bone_frames_failed": failed_after,
                        "seconds_per_frame": (t2 - t1) / n,
                        "recovered": {b: v for b, v in summary.recovered_frames.items() if v},
                        "refined_frames": sum(len(v) for v in summary.refined_frames.values()),
                        **line(after, failed_after)}}


def _print_errors(title: str, errors: dict) -> None:
    print(f"\n{title}", file=sys.stderr)
    head = "bone      " + "".join(f"{a:>11}" for a in AXES)
    print(head, file=sys.stderr)
    rows = list(errors["bones"].items()) + [("all", errors)]
    for bone, e in rows:
        vals = [e.get(f"{a.rsplit('_', 1)[0]}_mean_{a.rsplit('_', 1)[1]}", float("nan"))
                for a in AXES]
        print(f"{bone:<10}" + "".join(f"{v:>11.3f}" for v in vals), file=sys.stderr)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_track", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="tiny trial, figures meaningless")
    parser.add_argument("--binning", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dynamic", default=None, help="existing spine4-dynamic trial folder")
    parser.add_argument("--dynamic-refine", nargs="?", const="", default=None,
                        metavar="KEY=VALUE,...", help="also refine each dynamic run (the "
                        "temporal refinement; keys override RefineOptions)")
    parser.add_argument("--dynamic-frames", type=int, default=None,
                        help="with --dynamic-refine: only the first N frames")
    parser.add_argument("--fast", default=None, help="existing spine4-fast trial folder")
    parser.add_argument("--skip-dynamic", action="store_true")
    parser.add_argument("--skip-fast", action="store_true")
    parser.add_argument("--dynamic-predictors", default="template,velocity",
                        help="comma-separated predictors for the dynamic trial")
    parser.add_argument("--fast-predictors",
                        default="template,velocity,previous,velocity-shift,template-shift",
                        help="comma-separated runs of the fast trial (-shift: with the "
                        "whole-bone search, [tracking] shift = true; -noshift: without)")
    parser.add_argument("--fast-frames", type=int, default=None,
                        help="simulate and track only this many frames of spine4-fast")
    args = parser.parse_args(argv)

    from fluorotrack.data import cache_dir

    work = cache_dir() / "bench-track" / "runs"
    results: dict = {}
    if args.smoke:
        folder = _trial("spine4-fast", 16, 2, args.seed, None)
        results["smoke_template"] = _track(folder, work / f"{folder.name}-template", "template")
        results["smoke_refined"] = _refine(folder, work / f"{folder.name}-refine", "velocity",
                                           "", None)
        return results
    if not args.skip_dynamic:
        folder = _trial("spine4-dynamic", args.binning, None, args.seed, args.dynamic)
        for predictor in args.dynamic_predictors.split(","):
            if args.dynamic_refine is not None:
                res = _refine(folder, work / f"{folder.name}-{predictor}-refine", predictor,
                              args.dynamic_refine, args.dynamic_frames)
                results[f"dynamic_refined_{predictor}"] = res
                for part in ("tracked", "refined"):
                    _print_errors(f"spine4-dynamic, {predictor}, {part} ({res['frames']} "
                                  f"frames, {res[part]['bone_frames_failed']} bone-frames "
                                  f"failed, {res[part]['seconds_per_frame']:.1f} s/frame): "
                                  "mean |error|", res[part]["errors"])
                continue
            res = _track(folder, work / f"{folder.name}-{predictor}", predictor)
            key = "dynamic" if predictor == "template" else f"dynamic_{predictor}"
            results[key] = res
            _print_errors(f"spine4-dynamic, {predictor} prediction ({res['frames']} frames, "
                          f"{res['bone_frames_failed']} bone-frames failed): mean |error|",
                          res["errors"])
            e = res["errors"]
            t_axes = [e[f"{a}_mean_mm"] for a in ("dx", "dy", "dz")]
            r_axes = [e[f"{a}_mean_deg"] for a in ("theta", "phi", "psi")]
            res["max_axis_mean_mm"] = float(np.max(t_axes))
            res["max_axis_mean_deg"] = float(np.max(r_axes))
            res["meets_paper_dynamic"] = bool(
                res["bone_frames_failed"] == 0 and np.max(t_axes) <= 0.36
                and np.max(r_axes) <= 0.42
            )
    if not args.skip_fast:
        folder = _trial("spine4-fast", args.binning, args.fast_frames, args.seed, args.fast)
        for run in args.fast_predictors.split(","):
            predictor, _, variant = run.partition("-")
            shift = {"shift": True} if variant == "shift" else (
                {"shift": False} if variant == "noshift" else None)
            res = _track(folder, work / f"{folder.name}-{run}", predictor, tracking=shift)
            results[f"fast_{run.replace('-', '_')}"] = res
            _print_errors(f"spine4-fast, {run} prediction ({res['frames']} frames, "
                          f"{res['bone_frames_failed']} bone-frames failed, "
                          f"{res['bone_frames_low_score']} low-score): mean |error|",
                          res["errors"])
    return results


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2, default=float))
