"""Registration benchmark: accuracy of one-frame registration on simulated static trials.

Figures (issue 5 acceptance):

- ``spine4-static`` (T11-L2 articulated, 5 static frames, 1344 x 1104 px at binning 2),
  registered frame by frame from the simulator's ``initial/poses.csv`` (truth perturbed by
  2 mm / 2 deg, seeded), with each setting of :data:`CONFIGS` (``paper``: the paper's
  method, Eq. 1 on Canny edges and the penalty of Eq. 2 throughout; without the penalty;
  with the penalty in the finest stage only; ``gradient``: our gradient-magnitude
  correlation; ``pathlength``: gradient correlation of the frame with the mesh's
  projected path length, the default of ``fluorotrack register`` with the penalty in the
  finest stage and a 0.3 mm tolerance). Per bone and pooled: mean absolute error per
  axis (dx, dy, dz mm in the bone's true anatomical axes; theta, phi, psi deg, y-x-z Euler angles of
  ``R_true^T R_est``), next to the do-nothing baseline (the initial poses as result), and
  against the paper's static 0.27 mm / 0.24 deg.
- ``single-L1`` (L1 alone, unarticulated): the same for :data:`SINGLE`.
- ``spine4-static`` again on images ray-cast through the voxelised meshes at the true poses
  (:func:`mesh_images`), for :data:`IDEAL`: the method's own accuracy when the images agree
  with the bone models.
- speed: seconds per frame (4 bones, 1344 x 1104) and objective evaluations per second.

Trials are simulated once into ``cache_dir()/bench-register/`` and reused, or given with
``--spine4`` / ``--single``. ``--smoke``: ``single-L1`` at binning 8 over 1 frame, paper
setting only (its figures mean nothing).

Run: ``python benchmarks/bench_register.py [--smoke]`` (tables on stderr, JSON on stdout) or
``python -m benchmarks register``.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

AXES = ("dx_mm", "dy_mm", "dz_mm", "theta_deg", "phi_deg", "psi_deg")
PAPER_STATIC = {"translation_mm": 0.27, "rotation_deg": 0.24}

#: Registration settings compared (RegistrationOptions fields).
CONFIGS: dict[str, dict] = {
    "paper": {"similarity": "paper"},
    "paper-no-penalty": {"similarity": "paper", "use_penalty": False},
    "paper-penalty-last": {"similarity": "paper", "penalty_stages": "last"},
    "paper-penalty-last-tol": {"similarity": "paper", "penalty_stages": "last",
                               "penalty_tolerance_mm": 0.3},
    "gradient": {"similarity": "gradient", "gaussian_sigma": 1.5},
    "gradient-penalty-last": {"similarity": "gradient", "gaussian_sigma": 1.5,
                              "penalty_stages": "last"},
    "gradient-no-penalty": {"similarity": "gradient", "gaussian_sigma": 1.5,
                            "use_penalty": False},
    "pathlength": {"similarity": "pathlength", "pathlength_sigma": 2.0},
    # RECOMMENDED_SETTINGS of registration.solve: the default of `fluorotrack register`
    "pathlength-penalty-last-tol": {"similarity": "pathlength", "pathlength_sigma": 2.0,
                                    "penalty_stages": "last", "penalty_tolerance_mm": 0.3},
    # DRRs of each bone's CT (issue 12), penalty relative to the CT arrangement; the
    # finest step on a final level at 0.25 mm whose model adds 100 HU of the mesh's fill
    # (RECOMMENDED_WITH_VOLUMES)
    "drr": {"similarity": "drr", "drr_point_px": 1.5, "drr_final_pixel_mm": 0.25,
            "drr_final_soft_tissue_hu": -100.0,
            "penalty_stages": "last", "penalty_tolerance_mm": 0.3, "penalty_relative": True},
    # the same with the plain CT at the final level (the default before the fill)
    "drr-no-fill": {"similarity": "drr", "drr_point_px": 1.5, "drr_final_pixel_mm": 0.25,
                    "penalty_stages": "last", "penalty_tolerance_mm": 0.3,
                    "penalty_relative": True},
    # the same without the final level (every fine step at 0.5 mm)
    "drr-no-final": {"similarity": "drr", "drr_point_px": 1.5, "penalty_stages": "last",
                     "penalty_tolerance_mm": 0.3, "penalty_relative": True},
    "drr-edge": {"similarity": "drr", "drr_point_px": 1.5, "drr_edge_weight": 1.0,
                 "penalty_stages": "last", "penalty_tolerance_mm": 0.3,
                 "penalty_relative": True},
}
#: Settings run on the foreign trial (rendered by other code), from its initial poses and
#: from its truth.
FOREIGN = ("paper", "paper-no-penalty", "pathlength-penalty-last-tol", "drr", "drr-no-fill",
           "drr-no-final", "drr-edge")
#: Where the foreign trial lies (skipped when absent).
FOREIGN_TRIAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "foreign-trials" \
    / "upper4-static"
#: Settings also run on single-L1 (one bone: no penalty involved).
SINGLE = ("paper", "gradient-no-penalty", "pathlength", "drr", "drr-no-final", "drr-edge")
#: Settings also run on images rendered from the meshes themselves.
IDEAL = ("paper", "paper-no-penalty", "paper-penalty-last", "paper-penalty-last-tol")


def _trial(preset: str, binning: int, frames: int | None, given: str | None) -> Path:
    from fluorotrack.data import cache_dir
    from fluorotrack.pipeline.simulate import simulate_trial
    from fluorotrack.simulate.geometry import BiplaneGeometry
    from fluorotrack.simulate.trial import SimulationOptions

    if given:
        return Path(given)
    folder = cache_dir() / "bench-register" / f"{preset}-b{binning}-f{frames or 'default'}"
    if not (folder / "simulation.json").is_file():
        print(f"simulating {preset} (binning {binning}) into {folder}", file=sys.stderr,
              flush=True)
        opts = SimulationOptions(preset=preset, frames=frames, calibration=False,
                                 geometry=BiplaneGeometry(binning=binning))
        simulate_trial(folder, opts)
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


def mesh_images(trial_path: Path, frames: list[int], *, seed: int = 0) -> list[dict]:
    """Radiographs ray-cast through the voxelised meshes at the true poses (same cameras).

    These images agree exactly with the bone models (the simulator's CT-based images do
    not: bone edges there come from the CT and its label mask); they separate the error of
    the method from the error of the image model. Attenuation 0.03/mm inside the mesh with
    a one-voxel partial-volume edge (0.5 mm voxels), 1 % Gaussian noise.
    """
    from fluorotrack.imaging.drr import RayGeometry, render_drr
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.models.sdf import SignedDistanceField

    trial = load_trial(trial_path)
    truth = poses_by_bone(read_poses_csv(trial.truth))
    volumes = {}
    for name, bone in trial.load_bones().items():
        sdf = SignedDistanceField.from_mesh(bone.vertices, bone.faces, spacing=0.5, margin=2.0)
        affine = np.diag([0.5, 0.5, 0.5, 1.0])
        affine[:3, 3] = sdf.origin
        volumes[name] = (np.clip(0.5 - sdf.values / 0.5, 0, 1).astype(np.float32) * 0.03, affine)
    rng = np.random.default_rng(seed)
    out = []
    for f in frames:
        images = {}
        for c, cam in trial.cameras.items():
            inv = np.linalg.inv(np.asarray(cam.P)[:, :3])
            centre = inv @ np.array([cam.width / 2, cam.height / 2, 1.0])
            rays = RayGeometry(cam.source_position, inv * (2000.0 / np.linalg.norm(centre)),
                               cam.width, cam.height)
            line = np.zeros((cam.height, cam.width))
            for name, (mu, affine) in volumes.items():
                render_drr(mu, affine, rays, tf_world_volume=truth[name][f], out=line)
            img = np.exp(-line) + rng.normal(0.0, 0.01, line.shape)
            images[c] = np.clip(img * 50000.0, 0, 65535).astype(np.uint16)
        out.append(images)
    return out


def bone_volumes(trial) -> dict:
    """Each bone's CT: the trial's ``volume`` files, else (the project's presets, whose
    trials do not carry them yet) the real CT cropped around the bone's label, in the
    meshes' coordinates (the CT's world, as ``fluorotrack mesh`` writes them)."""
    from fluorotrack.data import VERTEBRAE, fetch_ct
    from fluorotrack.models.segmentation import mask_from_label
    from fluorotrack.models.volume import crop_to_mask, read_bone_volume, read_volume

    volumes = {n: read_bone_volume(s.volume) for n, s in trial.bones.items() if s.volume}
    missing = [n for n in trial.bones if n not in volumes and n in VERTEBRAE]
    if missing:
        paths = fetch_ct(quiet=True)
        ct, labels = read_volume(paths.ct), read_volume(paths.mask)
        for n in missing:
            volumes[n] = crop_to_mask(ct, mask_from_label(labels, VERTEBRAE[n]))
    return volumes


def _initial_and_truth(trial) -> tuple[dict, dict]:
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    initial = trial.root / "initial" / "poses.csv"
    if not initial.is_file():
        initial = trial.root / "initial_poses.csv"  # the foreign trials
    truth = trial.truth or trial.root / "truth" / "poses.csv"
    return poses_by_bone(read_poses_csv(initial)), poses_by_bone(read_poses_csv(truth))


def _run(trial_path: Path, settings: dict, frames: list[int] | None,
         images: list[dict] | None = None, *, from_truth: bool = False) -> dict:
    from fluorotrack.io.trial import load_trial
    from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions

    trial = load_trial(trial_path)
    initial, truth = _initial_and_truth(trial)
    if from_truth:
        initial = truth
    options = RegistrationOptions(**settings)
    t0 = time.perf_counter()
    volumes = bone_volumes(trial) if options.similarity == "drr" else {}
    registrar = FrameRegistrar(trial.cameras, trial.load_bones(),
                               settings=trial.camera_settings, options=options, volumes=volumes)
    setup_s = time.perf_counter() - t0
    bones = trial.load_bones()
    names = list(bones)
    frames = list(range(trial.n_frames)) if frames is None else frames
    result: dict[str, dict[int, np.ndarray]] = {b: {} for b in names}
    seconds, evaluations, iterations, penetration, statuses = [], [], [], [], []
    for k, f in enumerate(frames):
        raw = trial.read_frame(f) if images is None else images[k]
        prepared = registrar.prepare(raw)
        res = registrar.register(prepared, {b: initial[b][f] for b in names}, frame=f)
        for b in names:
            result[b][f] = res.poses[b]
            statuses.append((f, b, res.status_of(b)))
        seconds.append(res.seconds)
        evaluations.append(res.evaluations)
        iterations.append(res.iterations)
        penetration.append(max(res.penetration.values(), default=0.0))
    anat = {b: bones[b].tf_model_anat for b in names}
    sub_truth = {b: {f: truth[b][f] for f in frames} for b in names}
    sub_init = {b: {f: initial[b][f] for f in frames} for b in names}
    unart = names if len(names) == 1 else []
    return {
        "settings": settings,
        "images": "simulator" if images is None else "mesh",
        "start": "truth" if from_truth else "initial",
        "status": statuses,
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
        # the process's peak resident memory so far (ru_maxrss is in KiB on Linux)
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "result": _summary(sub_truth, result, anat, unart),
        "baseline": _summary(sub_truth, sub_init, anat, unart),
    }


def _table(run: dict) -> str:
    bones = list(run["result"]["bones"])
    head = f"{'':<11}" + "".join(f"{b:>16}" for b in bones)
    lines = [
        f"-- {run.get('trial', '')} ({run['images']} images, from the {run['start']}) "
        f"{run['settings']}: "
        f"{run['frames']} frames, {run['image']} px, {run['seconds_per_frame']:.1f} s/frame, "
        f"{run['evaluations_per_second']:.0f} evaluations/s, peak {run['peak_rss_mb']:.0f} MB "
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
    parser.add_argument("--frames", type=int, default=None, help="first N frames only")
    parser.add_argument("--configs", default=None,
                        help="comma-separated setting names (default: all)")
    parser.add_argument("--only", default=None,
                        help="comma-separated parts: spine4,single,mesh,foreign (default: all)")
    parser.add_argument("--foreign", default=str(FOREIGN_TRIAL), help="foreign trial folder")
    args = parser.parse_args(argv)
    chosen = set(args.configs.split(",")) if args.configs else set(CONFIGS)
    parts = set(args.only.split(",")) if args.only else {"spine4", "single", "mesh", "foreign"}
    out: dict = {"runs": []}
    if args.smoke:
        path = _trial("single-L1", 8, 1, args.single)
        run = _run(path, {"similarity": "paper"}, [0])
        run["trial"], run["name"] = "smoke", "paper"
        print(_table(run), file=sys.stderr)
        out["runs"].append(run)
        return _figures(out)
    spine = _trial("spine4-static", args.binning, None, args.spine4)
    single = _trial("single-L1", args.binning, None, args.single)
    n_spine = _n_frames(spine) if args.frames is None else args.frames
    n_single = _n_frames(single) if args.frames is None else args.frames
    plan = []
    if "spine4" in parts:
        plan += [(name, "spine4-static", spine, cfg, None, False)
                 for name, cfg in CONFIGS.items() if name in chosen]
    if "single" in parts:
        plan += [(name, "single-L1", single, CONFIGS[name], None, False)
                 for name in SINGLE if name in chosen]
    if "mesh" in parts:
        ideal = mesh_images(spine, list(range(n_spine)))
        plan += [(name, "spine4-static", spine, CONFIGS[name], ideal, False)
                 for name in IDEAL if name in chosen]
    foreign = Path(args.foreign)
    if "foreign" in parts and (foreign / "trial.toml").is_file():
        for from_truth in (False, True):
            plan += [(name, "upper4-static", foreign, CONFIGS[name], None, from_truth)
                     for name in FOREIGN if name in chosen]
    elif "foreign" in parts:
        print(f"foreign trial not found at {foreign}: skipped", file=sys.stderr)
    for name, label, path, cfg, images, from_truth in plan:
        n = n_single if label == "single-L1" else n_spine
        if label == "upper4-static":
            n = _n_frames(path) if args.frames is None else args.frames
        run = _run(path, cfg, list(range(n)), images, from_truth=from_truth)
        run["trial"], run["name"] = label, name
        print(_table(run), file=sys.stderr, flush=True)
        out["runs"].append(run)
    print(_comparison(out["runs"]), file=sys.stderr)
    return _figures(out)


def _comparison(runs: list[dict]) -> str:
    """One line per setting, one column pair per trial and start: pooled mm and deg."""
    columns = []
    for run in runs:
        col = (run["trial"], run["images"], run["start"])
        if col not in columns:
            columns.append(col)
    names = list(dict.fromkeys(run["name"] for run in runs))
    head = f"{'setting':<28}" + "".join(f"{f'{t} {i} {s}':>36}" for t, i, s in columns)
    lines = ["mean absolute per-axis error, mm / deg (not ok: bone-frames whose status is "
             "not ok)", head]
    for name in names:
        cells = ""
        for col in columns:
            match = [r for r in runs if r["name"] == name
                     and (r["trial"], r["images"], r["start"]) == col]
            if not match:
                cells += f"{'-':>36}"
                continue
            r = match[0]["result"]
            bad = sum(1 for *_, st in match[0].get("status", []) if st != "ok")
            cells += f"{r['translation_mm']:>14.3f} / {r['rotation_deg']:.3f} (not ok {bad:>2})"
        lines.append(f"{name:<28}{cells}")
    return "\n".join(lines)


def _n_frames(path: Path) -> int:
    from fluorotrack.io.trial import load_trial

    return load_trial(path).n_frames


def _figures(out: dict) -> dict:
    figures: dict = {}
    for run in out["runs"]:
        key = f"{run['trial']}.{run['images']}.{run['name']}"
        if run.get("start") == "truth":
            key += ".from-truth"
        figures[key] = {
            "translation_mm": run["result"]["translation_mm"],
            "rotation_deg": run["result"]["rotation_deg"],
            "baseline_translation_mm": run["baseline"]["translation_mm"],
            "baseline_rotation_deg": run["baseline"]["rotation_deg"],
            "seconds_per_frame": run["seconds_per_frame"],
            "evaluations_per_second": run["evaluations_per_second"],
            "bones": run["result"]["bones"],
            "not_ok": sum(1 for *_, s in run.get("status", []) if s != "ok"),
        }
    return figures


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2))
