"""Fast registration benchmark (issue 13): analytic gradients against finite differences.

Figures, all measured in the same run on the same frames:

- ``spine4-static-real`` (T11-L2, 1344 x 1104 px at binning 2) registered frame by frame
  from the simulator's seeded ``initial/poses.csv`` (truth perturbed by 2 mm / 2 deg) with
  the default settings of a trial whose bones have volumes
  (:data:`~fluorotrack.registration.options.RECOMMENDED_WITH_VOLUMES`, ``drr``) solved by
  ``analytic`` (BFGS on analytic gradients) and by ``fd`` (BFGS on finite differences, the
  default), and the default of trials without volumes
  (:data:`~fluorotrack.registration.options.RECOMMENDED_SETTINGS`, ``pathlength``, fd).
  Per setting: median seconds per frame (wall, and process CPU), objective evaluations,
  mean absolute error per axis (dx, dy, dz mm in the bone's true anatomical axes; theta,
  phi, psi deg), and the ratios of the medians (fd / analytic, pathlength / analytic) and
  the per-axis differences analytic - fd.
- peak memory of one ``drr-analytic`` registration of 4 bones at 2688 x 2208 (the paper's
  resolution): the binning-2 frames upsampled by 2 with the cameras rescaled to match, in a
  fresh process (its peak resident set, ``VmHWM``).

``--final-point-px X`` adds the setting ``drr-analytic-fpX``: ``drr-analytic`` with the final
level's points ``X`` working pixels apart (``drr_final_point_px``; ``drr-analytic`` itself is
register's default with volumes, 2 since f331cbc; 0 means ``drr_point_px``, 1.5 there).

``--smoke``: single-L1 at binning 8 (a plain preset: quick to simulate), one frame, no memory
run (figures mean nothing). ``--threads`` sets numba's threads (default: numba's, i.e. the cores).

Run: ``python benchmarks/bench_fast.py [--frames N] [--smoke]`` or ``python -m benchmarks fast``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

AXES = ("dx_mm", "dy_mm", "dz_mm", "theta_deg", "phi_deg", "psi_deg")


def _configs(final_point_px: list[float]) -> dict[str, dict]:
    from fluorotrack.registration.options import RECOMMENDED_SETTINGS, RECOMMENDED_WITH_VOLUMES

    analytic = {**RECOMMENDED_WITH_VOLUMES, "optimizer": "analytic"}
    configs = {
        "drr-analytic": analytic,
        "drr-fd": {**RECOMMENDED_WITH_VOLUMES, "optimizer": "fd"},
        "pathlength-fd": {**RECOMMENDED_SETTINGS, "optimizer": "fd"},
    }
    for px in final_point_px:
        configs[f"drr-analytic-fp{px:g}"] = {**analytic, "drr_final_point_px": px}
    return configs


def _trial(preset: str, binning: int, frames: int, given: str | None, *, folder: str) -> Path:
    from fluorotrack.data import cache_dir
    from fluorotrack.pipeline.simulate import simulate_trial
    from fluorotrack.simulate.geometry import BiplaneGeometry
    from fluorotrack.simulate.trial import SimulationOptions

    if given:
        return Path(given)
    path = cache_dir() / folder / f"{preset}-b{binning}-f{frames}"
    if not (path / "simulation.json").is_file():
        print(f"simulating {preset} (binning {binning}) into {path}", file=sys.stderr,
              flush=True)
        simulate_trial(path, SimulationOptions(preset=preset, frames=frames, calibration=False,
                                               geometry=BiplaneGeometry(binning=binning)))
    return path


def _errors(truth: dict, result: dict, anat: dict) -> dict:
    from fluorotrack.evaluation.errors import compute_errors

    table = compute_errors(truth, result, anat)
    values = np.abs(np.concatenate([table.translation, table.rotation], axis=1))
    per_axis = dict(zip(AXES, values.mean(axis=0).tolist(), strict=True))
    return {"per_axis": per_axis, "translation_mm": float(np.abs(table.translation).mean()),
            "rotation_deg": float(np.abs(table.rotation).mean())}


def _run(trial_path: Path, settings: dict, frames: list[int]) -> dict:
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.models.volume import read_bone_volume
    from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions

    trial = load_trial(trial_path)
    initial = poses_by_bone(read_poses_csv(trial.root / "initial" / "poses.csv"))
    truth = poses_by_bone(read_poses_csv(trial.truth or trial.root / "truth" / "poses.csv"))
    options = RegistrationOptions(**settings)
    volumes = {n: read_bone_volume(s.volume) for n, s in trial.bones.items()
               if s.volume is not None} if options.similarity == "drr" else {}
    bones = trial.load_bones()
    registrar = FrameRegistrar(trial.cameras, bones, settings=trial.camera_settings,
                               options=options, volumes=volumes)
    names = list(bones)
    result: dict[str, dict[int, np.ndarray]] = {b: {} for b in names}
    wall, cpu, evals, status = [], [], [], []
    for f in frames:
        raw = trial.read_frame(f)
        w0, c0 = time.perf_counter(), time.process_time()
        prepared = registrar.prepare(raw)
        res = registrar.register(prepared, {b: initial[b][f] for b in names}, frame=f)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
        evals.append(res.evaluations)
        status.append(res.status)
        for b in names:
            result[b][f] = res.poses[b]
    anat = {b: bones[b].tf_model_anat for b in names}
    sub = {b: {f: truth[b][f] for f in frames} for b in names}
    return {
        "settings": settings, "frames": frames, "status": status,
        "seconds_per_frame": wall, "cpu_seconds_per_frame": cpu,
        "median_s": float(np.median(wall)), "median_cpu_s": float(np.median(cpu)),
        "evaluations_per_frame": float(np.mean(evals)),
        "errors": _errors(sub, result, anat),
        "start": _errors(sub, {b: {f: initial[b][f] for f in frames} for b in names}, anat),
    }


def upsampled_memory(trial_path: Path, frame: int) -> float:
    """Peak RSS (MB) of a fresh process registering one frame upsampled to 2688 x 2208."""
    root = str(Path(__file__).resolve().parents[1])
    code = (
        f"import json, sys; sys.path.insert(0, {root!r}); "
        "from benchmarks.bench_fast import peak_mb, register_upsampled; "
        f"register_upsampled({str(trial_path)!r}, {int(frame)}); "
        "print(json.dumps(peak_mb()))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=dict(os.environ))
    return float(out.stdout.strip().splitlines()[-1])


def peak_mb() -> float:
    """This process's peak resident set, MB: ``VmHWM`` (``ru_maxrss`` survives ``exec``, so
    a child started by a large parent would report the parent's peak)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def register_upsampled(trial_path: str, frame: int) -> None:
    """Register one frame of a binning-2 trial upsampled by 2 (4 bones, drr, analytic)."""
    import cv2

    from fluorotrack.geometry.camera import Camera
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.models.volume import read_bone_volume
    from fluorotrack.registration.options import RECOMMENDED_WITH_VOLUMES
    from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions

    trial = load_trial(trial_path)
    up = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])  # inverse of binning 2
    cameras = {n: Camera(n, up @ np.asarray(c.P), 2 * c.width, 2 * c.height)
               for n, c in trial.cameras.items()}
    images = {n: cv2.resize(im, (2 * im.shape[1], 2 * im.shape[0]),
                            interpolation=cv2.INTER_LINEAR)
              for n, im in trial.read_frame(frame).items()}
    initial = poses_by_bone(read_poses_csv(Path(trial_path) / "initial" / "poses.csv"))
    volumes = {n: read_bone_volume(s.volume) for n, s in trial.bones.items()}
    registrar = FrameRegistrar(cameras, trial.load_bones(), settings=trial.camera_settings,
                               options=RegistrationOptions(**RECOMMENDED_WITH_VOLUMES,
                                                           optimizer="analytic"),
                               volumes=volumes)
    res = registrar.register(registrar.prepare(images),
                             {b: initial[b][frame] for b in registrar.bones}, frame=frame)
    print(f"upsampled {cameras[next(iter(cameras))].width} px: {res.seconds:.1f} s",
          file=sys.stderr)


def _table(runs: dict) -> str:
    lines = [f"{'setting':<20}{'median s':>10}{'cpu s':>8}{'evals':>8}" + "".join(
        f"{a:>11}" for a in AXES)]
    for name, run in runs.items():
        e = run["errors"]["per_axis"]
        lines.append(f"{name:<20}{run['median_s']:>10.2f}{run['median_cpu_s']:>8.2f}"
                     f"{run['evaluations_per_frame']:>8.0f}" + "".join(
                         f"{e[a]:>11.3f}" for a in AXES))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; return its figures (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--trial", default=None, help="a spine4-static-real trial folder")
    parser.add_argument("--configs", default=None, help="comma-separated subset of settings")
    parser.add_argument("--threads", type=int, default=None, help="numba threads")
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--final-point-px", type=float, action="append", default=[],
                        help="also drr-analytic with drr_final_point_px = this "
                             "(setting drr-analytic-fpX; repeatable)")
    args = parser.parse_args(argv)
    if args.threads:
        import numba

        numba.set_num_threads(args.threads)
    if args.smoke:  # a plain preset: the -real preset's set-up takes minutes
        frames = 1
        trial = _trial("single-L1", 8, 1, args.trial, folder="bench-fast")
    else:
        frames = args.frames
        trial = _trial("spine4-static-real", 2, frames, args.trial, folder="bench-fast")
    configs = _configs(args.final_point_px)
    if args.smoke:
        configs.pop("pathlength-fd")
    if args.configs:
        configs = {k: configs[k] for k in args.configs.split(",")}
    runs = {}
    for name, settings in configs.items():
        runs[name] = _run(trial, settings, list(range(frames)))
        print(f"{name}: median {runs[name]['median_s']:.2f} s/frame", file=sys.stderr,
              flush=True)
    out: dict = {"trial": str(trial), "frames": frames, "runs": runs}
    print(_table(runs), file=sys.stderr)
    fast = runs.get("drr-analytic")
    if fast is not None:
        for name, run in runs.items():
            if name != "drr-analytic":
                out[f"speedup_vs_{name}"] = run["median_s"] / fast["median_s"]
                out[f"cpu_speedup_vs_{name}"] = run["median_cpu_s"] / fast["median_cpu_s"]
        if "drr-fd" in runs:
            a, f = fast["errors"]["per_axis"], runs["drr-fd"]["errors"]["per_axis"]
            out["analytic_minus_fd"] = {k: a[k] - f[k] for k in AXES}
    if not (args.smoke or args.no_memory):
        out["peak_memory_mb_2688"] = upsampled_memory(trial, 0)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2, default=float))
