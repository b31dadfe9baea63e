"""Capture range: how far from the truth a start may be, local solver alone vs the search.

Figures (issue 14):

- For each start error ``L`` in :data:`LEVELS` (2, 5, 10, 15, 20): every bone of every frame
  is started ``L`` mm (random direction) and ``L`` deg (random axis) from its true pose,
  independently per bone, seeded; the rate of bone-frames that end within
  :data:`SUCCESS_MM` / :data:`SUCCESS_DEG` of the truth (distance of the anatomical origins;
  angle of ``R_true^T R_est``):

  - ``local``: the registration of ``fluorotrack register`` (its default settings)
    from those starts;
  - ``search``: ``fluorotrack init``'s group search about the starts (``find_poses(...,
    start=...)``: the group pose fitted to them is the reference; orientations within
    ``--cone`` deg of it; translation from the views' shift maps over the whole image), then
    the same registration from each distinct start (the per-bone poses, the group pose,
    the starts themselves), the highest objective kept (``final_choice`` in the JSON
    says which won per frame).

  ``truth`` is the registration started at the truth: the ceiling the success criterion
  allows on these images.
- ``no-initial``: no start at all, only the meshes and the trial: the search over
  orientations within ``--orientation-deg`` of the CT's own orientation (180: the whole
  sphere), per frame; the rate and the errors of every bone-frame, seconds per frame.
- A plot of the rates (``--plot PNG``; ``docs/images/capture-range.png``).

Trials: ``--trial PATH`` (repeat), default the simulated ``spine4-static-real`` and ``single-L1``
at ``--binning`` (cached under ``cache_dir()/bench-capture``). Seconds are wall time on the
machine of the run, next to the local solver's in the same run. ``--smoke``: single-L1 at
binning 8, one frame, level 20, a small search (figures mean nothing). ``--only levels``
runs the seeded starts alone, ``--only no-initial`` the search without a start alone (on a
crowded machine, to split a run over processes: frames given with ``--frame`` draw the same
starts as in a run of all frames only when they come first). Measured figures:
docs/initialization.md ("Capture range ...").

Run: ``python benchmarks/bench_capture.py [--smoke]`` (table on stderr, JSON on stdout) or
``python -m benchmarks capture``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

#: Start errors, mm and deg at once.
LEVELS = (2.0, 5.0, 10.0, 15.0, 20.0)
#: A bone-frame is a success within this distance and angle of the truth.
SUCCESS_MM = 0.5
SUCCESS_DEG = 0.5
#: A bone-frame is captured within this distance and angle: the registration's own accuracy
#: on the simulator's binning-4 images (started at the truth it ends 0.4-0.6 mm / 0.9-1.3 deg
#: away), so that the rate measures the capture and not the accuracy.
CAPTURE_MM = 1.0
CAPTURE_DEG = 2.0


def _trial(preset: str, binning: int, frames: int | None) -> Path:
    from fluorotrack.data import cache_dir
    from fluorotrack.pipeline.simulate import simulate_trial
    from fluorotrack.simulate.geometry import BiplaneGeometry
    from fluorotrack.simulate.trial import SimulationOptions

    folder = cache_dir() / "bench-capture" / f"{preset}-b{binning}-f{frames or 'default'}"
    if not (folder / "simulation.json").is_file():
        print(f"simulating {preset} (binning {binning}) into {folder}", file=sys.stderr,
              flush=True)
        simulate_trial(folder, SimulationOptions(preset=preset, frames=frames, calibration=False,
                                                 geometry=BiplaneGeometry(binning=binning)))
    return folder


def pose_error(tf: np.ndarray, truth: np.ndarray, centre: np.ndarray) -> tuple[float, float]:
    """Distance (mm) of a model point and angle (deg) between two poses."""
    d = (tf[:3, :3] - truth[:3, :3]) @ centre + tf[:3, 3] - truth[:3, 3]
    cos = (np.trace(tf[:3, :3].T @ truth[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(d)), float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def perturbed(truth: np.ndarray, centre: np.ndarray, level: float,
              rng: np.random.Generator) -> np.ndarray:
    """``truth`` moved ``level`` mm in a random direction and turned ``level`` deg."""
    from fluorotrack.geometry.transforms import compose, params_to_transform

    d = rng.normal(size=3)
    a = rng.normal(size=3)
    prm = np.concatenate([d * level / np.linalg.norm(d),
                          a * np.radians(level) / np.linalg.norm(a)])
    world_centre = truth[:3, :3] @ centre + truth[:3, 3]
    return compose(params_to_transform(prm, world_centre), truth)


def _scores(errors: list[tuple[float, float]]) -> dict:
    arr = np.array(errors, dtype=np.float64).reshape(-1, 2)
    ok = (arr[:, 0] <= SUCCESS_MM) & (arr[:, 1] <= SUCCESS_DEG)
    caught = (arr[:, 0] <= CAPTURE_MM) & (arr[:, 1] <= CAPTURE_DEG)
    return {"rate": float(ok.mean()) if len(ok) else float("nan"), "n": int(len(ok)),
            "captured": float(caught.mean()) if len(caught) else float("nan"),
            "median_mm": float(np.median(arr[:, 0])), "median_deg": float(np.median(arr[:, 1])),
            "errors": arr.round(4).tolist()}


def _progress(path: Path, frame: int, level: str, runs: dict, n: int, seconds: dict) -> None:
    """One line on stderr per frame and level (mm/deg of each bone, local then search)."""
    def fmt(errs: list) -> str:
        return " ".join(f"{e[0]:.2f}/{e[1]:.2f}" for e in errs[-n:])

    print(f"{path.name} frame {frame} level {level}: local {fmt(runs['local'][level])} "
          f"({seconds['local'][-1]:.0f} s), search {fmt(runs['search'][level])} "
          f"({seconds['search'][-1]:.0f} s wall)", file=sys.stderr, flush=True)


def _run_trial(path: Path, frames: list[int], levels: tuple[float, ...], cone: float,
               orientation_deg: float, seed: int, rotation_samples: int,
               overrides: dict | None = None, only: str | None = None) -> dict:
    from fluorotrack.initialization.find import find_poses, group_from_bones
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.pipeline.initialize import default_registrar, init_options

    trial = load_trial(path)
    registrar = default_registrar(trial)
    names = list(registrar.bones)
    truth = poses_by_bone(read_poses_csv(trial.truth))
    centres = {n: registrar.bones[n].centroid for n in names}
    group = group_from_bones(registrar.bones, [np.eye(4)] * len(names))
    base = init_options(trial)
    common = {**base.to_dict(), "rotation_samples": rotation_samples, **(overrides or {})}
    prior_opts = type(base)(**{**common, "orientation_deg": cone})
    blind_opts = type(base)(**{**common, "orientation_deg": orientation_deg})
    rng = np.random.default_rng(seed)
    runs: dict = {"truth": {}, "local": {}, "search": {}}
    seconds: dict = {"local": [], "search": [], "no-initial": []}
    cpu: dict = {"local": [], "search": [], "no-initial": []}
    blind, chosen, blind_chosen = [], {}, []
    for k in frames:
        images = trial.read_frame(k)
        prepared = registrar.prepare(images, frame=k)
        true_k = {n: truth[n][k] for n in names}
        res = registrar.register(prepared, true_k, frame=k)
        runs["truth"].setdefault("0", []).extend(
            pose_error(res.poses[n], true_k[n], centres[n]) for n in names)
        print(f"{path.name} frame {k} from the truth: " + " ".join(
            f"{e[0]:.2f}/{e[1]:.2f}" for e in runs["truth"]["0"][-len(names):]),
            file=sys.stderr, flush=True)
        if only != "levels":
            t0, c0 = time.perf_counter(), time.process_time()
            found = find_poses(registrar, images, group, blind_opts, frame=k)
            seconds["no-initial"].append(time.perf_counter() - t0)
            cpu["no-initial"].append(time.process_time() - c0)
            blind.extend(pose_error(found.poses[n], true_k[n], centres[n]) for n in names)
            blind_chosen.append(found.search.get("final", {}))
            print(f"{path.name} frame {k} no initial pose: "
                  + " ".join(f"{e[0]:.2f}/{e[1]:.2f}" for e in blind[-len(names):])
                  + f" ({seconds['no-initial'][-1]:.0f} s wall, "
                  f"{cpu['no-initial'][-1]:.0f} s CPU)", file=sys.stderr, flush=True)
        for level in levels if only != "no-initial" else ():
            starts = {n: perturbed(true_k[n], centres[n], level, rng) for n in names}
            t0, c0 = time.perf_counter(), time.process_time()
            res = registrar.register(prepared, starts, frame=k)
            seconds["local"].append(time.perf_counter() - t0)
            cpu["local"].append(time.process_time() - c0)
            runs["local"].setdefault(f"{level:g}", []).extend(
                pose_error(res.poses[n], true_k[n], centres[n]) for n in names)
            t0, c0 = time.perf_counter(), time.process_time()
            found = find_poses(registrar, images, group, prior_opts, frame=k, start=starts)
            chosen.setdefault(f"{level:g}", []).append(found.search.get("final", {}))
            seconds["search"].append(time.perf_counter() - t0)
            cpu["search"].append(time.process_time() - c0)
            runs["search"].setdefault(f"{level:g}", []).extend(
                pose_error(found.poses[n], true_k[n], centres[n]) for n in names)
            _progress(path, k, f"{level:g}", runs, len(names), seconds)
    out = {"trial": str(path), "bones": names, "frames": frames,
           "image_px": [trial.cameras[c].width for c in trial.cameras],
           "cone_deg": cone, "orientation_deg": orientation_deg,
           "final_choice": {"search": chosen, "no-initial": blind_chosen},
           "seconds_per_frame": {m: float(np.median(s)) for m, s in seconds.items() if s},
           "cpu_seconds_per_frame": {m: float(np.median(s)) for m, s in cpu.items() if s}}
    for method, per in runs.items():
        out[method] = {level: _scores(errs) for level, errs in per.items()}
    out["no-initial"] = _scores(blind) if blind else None
    return out


def _table(run: dict) -> str:
    lines = [f"capture range: {Path(run['trial']).name} ({', '.join(run['bones'])}), frames "
             f"{run['frames']}; rate within {SUCCESS_MM} mm / {SUCCESS_DEG} deg (captured: "
             f"within {CAPTURE_MM} mm / {CAPTURE_DEG} deg)",
             f"{'start error':>12} {'local':>8} {'search':>8} {'local':>10} {'search':>10}"]
    for level in sorted(run["local"], key=float):
        loc, sea = run["local"][level], run["search"][level]
        lines.append(f"{level + ' mm/deg':>12} {loc['rate']:8.0%} {sea['rate']:8.0%} "
                     f"{loc['captured']:10.0%} {sea['captured']:10.0%}")
    truth = run["truth"]["0"]
    lines.append(f"{'from truth':>12} {truth['rate']:8.0%} {'':8} {truth['captured']:10.0%}")
    blind = run["no-initial"]
    if blind is not None:
        lines.append(f"no initial pose (orientations within {run['orientation_deg']:g} deg): "
                     f"{blind['rate']:.0%} (captured {blind['captured']:.0%}) of {blind['n']} "
                     "bone-frames, median "
                     f"{blind['median_mm']:.2f} mm / {blind['median_deg']:.2f} deg")
    sec, cpu = run["seconds_per_frame"], run.get("cpu_seconds_per_frame", {})
    lines.append("seconds per frame (median, wall / CPU of this process): " + ", ".join(
        f"{m} {s:.1f} / {cpu.get(m, float('nan')):.1f}" for m, s in sec.items()))
    return "\n".join(lines)


def plot(runs: list[dict], path: Path) -> Path:
    """Plot the success rate (the issue's criterion) against the start error, per trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.8), dpi=120)
    for i, run in enumerate(runs):
        name = Path(run["trial"]).name
        keys = sorted(run["local"], key=float)  # --levels may give them in any order
        levels = [float(k) for k in keys]
        colour = f"C{i}"
        ax.plot(levels, [100 * run["local"][k]["rate"] for k in keys], "o--",
                color=colour, label=f"{name}: local solver")
        ax.plot(levels, [100 * run["search"][k]["rate"] for k in keys], "s-",
                color=colour, label=f"{name}: with the search")
    ax.axhline(95, color="0.6", lw=0.8)
    ax.axhline(80, color="0.6", lw=0.8)
    ax.set_xlabel("start error (mm and deg)")
    ax.set_ylabel(f"bone-frames within {SUCCESS_MM:g} mm / {SUCCESS_DEG:g} deg (%)")
    ax.set_ylim(-3, 103)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; print tables on stderr; return the figures."""
    parser = argparse.ArgumentParser(prog="bench_capture", description=__doc__.split("\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (figures mean nothing)")
    parser.add_argument("--trial", action="append", default=None, help="trial folder (repeat)")
    parser.add_argument("--binning", type=int, default=4, help="detector binning (4: 672 px)")
    parser.add_argument("--frames", type=int, default=None, help="first N frames only")
    parser.add_argument("--frame", type=int, action="append", default=None,
                        help="this frame only (repeat; overrides --frames)")
    parser.add_argument("--cone", type=float, default=45.0,
                        help="orientations searched around the starts' group pose, deg")
    parser.add_argument("--orientation-deg", type=float, default=45.0,
                        help="orientations searched without a start, deg from the CT's")
    parser.add_argument("--rotation-samples", type=int, default=4000,
                        help="InitOptions.rotation_samples (over the whole sphere; a 45 deg "
                        "cone keeps about 2.5 %%)")
    parser.add_argument("--levels", type=float, nargs="+", default=None,
                        help="start errors, mm and deg (default: 2 5 10 15 20)")
    parser.add_argument("--only", choices=("levels", "no-initial"), default=None,
                        help="run only the seeded starts' levels (local and search) or only "
                        "the search without a start (default: both)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", type=Path, default=None, help="PNG of the rates")
    parser.add_argument("--jobs", type=int, default=1, help="trials run in parallel processes")
    parser.add_argument("--runs-json", type=Path, default=None,
                        help="write every bone-frame's errors here (JSON)")
    args = parser.parse_args(argv)
    levels = tuple(args.levels) if args.levels else LEVELS
    if args.smoke:
        paths, levels, n = [_trial("single-L1", 8, 1)], (20.0,), 1
        args.rotation_samples = 400
        overrides = {"candidates": 2, "fine_candidates": 1, "max_evaluations": 40,
                     "local_seeds": 1}
    else:
        overrides = {}
        paths = [Path(p) for p in args.trial] if args.trial else [
            _trial("spine4-static-real", args.binning, None),
            _trial("single-L1", args.binning, None)]
        n = args.frames
    from concurrent.futures import ProcessPoolExecutor

    from fluorotrack.io.trial import load_trial

    plan = [(path, args.frame or list(range(load_trial(path).n_frames if n is None else n)),
             levels,
             args.cone, args.orientation_deg, args.seed, args.rotation_samples, overrides,
             args.only)
            for path in paths]
    if args.jobs > 1 and len(plan) > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            runs = list(pool.map(_run_trial, *zip(*plan, strict=True)))
    else:
        runs = [_run_trial(*p) for p in plan]
    for run in runs:
        print(_table(run), file=sys.stderr, flush=True)
    if args.plot is not None:
        plot(runs, args.plot)
    if args.runs_json is not None:
        args.runs_json.write_text(json.dumps(runs))
    figures: dict = {}
    for run in runs:
        key = Path(run["trial"]).name
        figures[key] = {
            **{f"local_{k}": v["rate"] for k, v in run["local"].items()},
            **{f"search_{k}": v["rate"] for k, v in run["search"].items()},
            **{f"captured_local_{k}": v["captured"] for k, v in run["local"].items()},
            **{f"captured_search_{k}": v["captured"] for k, v in run["search"].items()},
            "from_truth": run["truth"]["0"]["rate"],
            **({"no_initial": run["no-initial"]["rate"],
                "no_initial_median_mm": run["no-initial"]["median_mm"],
                "no_initial_median_deg": run["no-initial"]["median_deg"]}
               if run["no-initial"] is not None else {}),
            **{f"seconds_{m}": s for m, s in run["seconds_per_frame"].items()},
            **{f"cpu_seconds_{m}": s for m, s in run["cpu_seconds_per_frame"].items()},
        }
    return figures


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2))
