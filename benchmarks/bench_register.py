"""Registration benchmark: accuracy of one-frame registration on simulated static trials.

Figures (issue 5 acceptance):

- ``spine4-static`` (T11-L2 articulated, 5 static frames, 1344 x 1104 px at binning 2),
  registered frame by frame from the simulator's ``initial/poses.csv`` (truth perturbed by
  2 mm / 2 deg, seeded), with each similarity mode (``paper``: Eq. 1 on Canny edges;
  ``gradient``: our gradient-magnitude correlation) with and without the penetration
  penalty of Eq. 2. Per bone and pooled: mean absolute error per axis (dx, dy, dz mm in the
  bone's true anatomical axes; theta, phi, psi deg, y-x-z Euler angles of
  ``R_true^T R_est``), next to the do-nothing baseline (the initial poses as result), and
  against the paper's static 0.27 mm / 0.24 deg.
- ``single-L1`` (L1 alone, unarticulated): the same per mode.
- speed: seconds per frame (4 bones, 1344 x 1104) and objective evaluations per second.

Trials are simulated once into ``cache_dir()/bench-register/`` and reused, or given with
``--spine4`` / ``--single``. ``--smoke``: ``single-L1`` at binning 8 over 1 frame, paper mode
only (its figures mean nothing).

Run: ``python benchmarks/bench_register.py [--smoke]`` (tables on stderr, JSON on stdout) or
``python -m benchmarks register``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

AXES = ("dx_mm", "dy_mm", "dz_mm", "theta_deg", "phi_deg", "psi_deg")
PAPER_STATIC = {"translation_mm": 0.27, "rotation_deg": 0.24}


def _trial(preset: str, binning: int, frames: int | None, given: str | None) -> Path:
    from fluorotrack.data import cache_dir
    from fluorotrack.simulate.geometry import BiplaneGeometry
    from fluorotrack.simulate.trial import SimulationOptions, simulate

    if given:
        return Path(given)
    folder = cache_dir() / "bench-register" / f"{preset}-b{binning}-f{frames or 'default'}"
    if not (folder / "simulation.json").is_file():
        print(f"simulating {preset} (binning {binning}) into {folder}", file=sys.stderr,
              flush=True)
        opts = SimulationOptions(preset=preset, frames=frames, calibration=False,
                                 geometry=BiplaneGeometry(binning=binning))
        simulate(folder, opts)
    return folder


def _summary(truth: dict, result: dict, frames: dict, unarticulated: list[str]) -> dict:
    from fluorotrack.evaluation.errors import compute_errors, summarize_errors

    table = compute_errors(truth, result, frames)
    summary = summarize_errors(table, unarticulated=unarticulated)
    per_bone = {}
    for bone in table.bone_names:
        mask = table.select([bone])
        values = np.abs(np.concatenate([table.translation[mask], table.rotation[mask]], axis=1))
        per_bone[bone] = dict(zip(AXES, values.mean(axis=0).tolist(), strict=True))
    return {
        "translation_mm": float(np.abs(table.translation).mean()),
        "rotation_deg": float(np.abs(table.rotation).mean()),
        "bones": per_bone,
        "summary": summary,
    }


def _run(trial_path: Path, mode: str, penalty: bool, frames: list[int] | None) -> dict:
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.registration.solve import RegistrationOptions, registrar_from_trial

    trial = load_trial(trial_path)
    initial = poses_by_bone(read_poses_csv(trial.root / "initial" / "poses.csv"))
    truth = poses_by_bone(read_poses_csv(trial.truth))
    options = RegistrationOptions(similarity=mode, use_penalty=penalty)
    t0 = time.perf_counter()
    registrar = registrar_from_trial(trial, options)
    setup_s = time.perf_counter() - t0
    bones = trial.load_bones()
    names = list(bones)
    frames = list(range(trial.n_frames)) if frames is None else frames
    result: dict[str, dict[int, np.ndarray]] = {b: {} for b in names}
    seconds, evaluations, iterations, penetration = [], [], [], []
    for f in frames:
        prepared = registrar.prepare(trial.read_frame(f), frame=f)
        res = registrar.register(prepared, {b: initial[b][f] for b in names}, frame=f)
        for b in names:
            result[b][f] = res.poses[b]
        seconds.append(res.seconds)
        evaluations.append(res.evaluations)
        iterations.append(res.iterations)
        penetration.append(max(res.penetration.values(), default=0.0))
    anat = {b: bones[b].tf_model_anat for b in names}
    sub_truth = {b: {f: truth[b][f] for f in frames} for b in names}
    sub_init = {b: {f: initial[b][f] for f in frames} for b in names}
    unart = names if len(names) == 1 else []
    return {
        "mode": mode,
        "penalty": penalty,
        "frames": len(frames),
        "bones": len(names),
        "image": f"{trial.cameras[next(iter(trial.cameras))].width}x"
                 f"{trial.cameras[next(iter(trial.cameras))].height}",
        "setup_s": setup_s,
        "seconds_per_frame": float(np.mean(seconds)),
        "evaluations_per_frame": float(np.mean(evaluations)),
        "evaluations_per_second": float(np.sum(evaluations) / np.sum(seconds)),
        "iterations_per_frame": float(np.mean(iterations)),
        "max_penetration_mm": float(np.max(penetration)),
        "result": _summary(sub_truth, result, anat, unart),
        "baseline": _summary(sub_truth, sub_init, anat, unart),
    }


def _table(run: dict) -> str:
    bones = list(run["result"]["bones"])
    head = f"{'':<11}" + "".join(f"{b:>16}" for b in bones)
    lines = [
        f"-- {run['mode']} mode, penalty {'on' if run['penalty'] else 'off'}: "
        f"{run['frames']} frames, {run['image']} px, {run['seconds_per_frame']:.1f} s/frame, "
        f"{run['evaluations_per_second']:.0f} evaluations/s "
        "(result | do-nothing baseline, mean absolute error)",
        head,
    ]
    for axis in AXES:
        cells = "".join(
            f"{run['result']['bones'][b][axis]:>8.2f} |{run['baseline']['bones'][b][axis]:>5.2f} "
            for b in bones
        )
        lines.append(f"{axis:<11}{cells}")
    r, b = run["result"], run["baseline"]
    lines.append(
        f"pooled: {r['translation_mm']:.3f} mm, {r['rotation_deg']:.3f} deg "
        f"(baseline {b['translation_mm']:.3f} mm, {b['rotation_deg']:.3f} deg; paper static "
        f"{PAPER_STATIC['translation_mm']} mm, {PAPER_STATIC['rotation_deg']} deg)"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; print tables on stderr; return the figures."""
    parser = argparse.ArgumentParser(prog="bench_register", description=__doc__.split("\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (figures mean nothing)")
    parser.add_argument("--spine4", default=None, help="existing spine4-static trial folder")
    parser.add_argument("--single", default=None, help="existing single-L1 trial folder")
    parser.add_argument("--binning", type=int, default=2, help="detector binning (2: 1344 px)")
    parser.add_argument("--modes", default="paper,gradient", help="similarity modes to run")
    parser.add_argument("--frames", type=int, default=None, help="first N frames only")
    args = parser.parse_args(argv)
    out: dict = {"runs": []}
    if args.smoke:
        path = _trial("single-L1", 8, 1, args.single)
        run = _run(path, "paper", True, [0])
        print(_table(run), file=sys.stderr)
        out["runs"].append(run)
        return _figures(out)
    modes = [m for m in args.modes.split(",") if m]
    frames = None if args.frames is None else list(range(args.frames))
    spine = _trial("spine4-static", args.binning, None, args.spine4)
    single = _trial("single-L1", args.binning, None, args.single)
    for mode in modes:
        for penalty in (True, False):
            run = _run(spine, mode, penalty, frames)
            run["trial"] = "spine4-static"
            print(_table(run), file=sys.stderr, flush=True)
            out["runs"].append(run)
        run = _run(single, mode, True, frames)
        run["trial"] = "single-L1"
        print(_table(run), file=sys.stderr, flush=True)
        out["runs"].append(run)
    return _figures(out)


def _figures(out: dict) -> dict:
    figures: dict = {}
    for run in out["runs"]:
        key = f"{run.get('trial', 'smoke')}.{run['mode']}.{'penalty' if run['penalty'] else 'free'}"
        figures[key] = {
            "translation_mm": run["result"]["translation_mm"],
            "rotation_deg": run["result"]["rotation_deg"],
            "baseline_translation_mm": run["baseline"]["translation_mm"],
            "baseline_rotation_deg": run["baseline"]["rotation_deg"],
            "seconds_per_frame": run["seconds_per_frame"],
            "evaluations_per_second": run["evaluations_per_second"],
            "bones": run["result"]["bones"],
        }
    return figures


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2))
