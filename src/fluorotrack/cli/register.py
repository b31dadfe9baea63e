"""``fluorotrack register``: register the bones of chosen frames, each frame independently."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.cli._common import emit_json, info, progress
from fluorotrack.errors import InputError

NAME = "register"
HELP = "register every bone in chosen frames independently (edge matching, Ito et al. 2015)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "-o", "--output", type=Path, required=True, metavar="OUT",
        help="output folder: OUT/poses.csv (score, status columns) and OUT/frames.jsonl",
    )  # fmt: skip
    parser.add_argument(
        "--frames", default=None, metavar="A:B",
        help="frames A to B-1 (Python slice, 0-based; 'K' for one frame; default: all)",
    )  # fmt: skip
    parser.add_argument(
        "--initial", type=Path, default=None, metavar="POSES.csv",
        help="initial poses, one row per frame and bone (default: the trial's initial_pose "
        "for every frame)",
    )  # fmt: skip
    parser.add_argument(
        "--similarity", choices=("paper", "gaussian", "gradient", "pathlength", "drr"),
        default=None,
        help="similarity mode with its own defaults (default: the trial's [registration] "
        "table, else registration.options.recommended_settings: drr when every bone has a "
        "volume, else pathlength; penalty in the last stage)",
    )  # fmt: skip
    parser.add_argument(
        "--no-penalty", action="store_true", help="leave out the penetration penalty of Eq. 2"
    )
    parser.add_argument(
        "--overwrite", action="store_true",
        help="replace the results already in OUT (of register, track or another run)",
    )  # fmt: skip


def parse_frames(text: str | None, n_frames: int) -> list[int]:
    """Return the frame indices of ``A:B`` (Python slice, 0-based), ``K`` or all.

    Parameters
    ----------
    text : str or None
        The ``--frames`` value.
    n_frames : int
        Frames in the trial.

    Returns
    -------
    list of int
    """
    if text is None:
        return list(range(n_frames))
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 2:
                raise ValueError
            start = int(parts[0]) if parts[0] else 0
            stop = int(parts[1]) if parts[1] else n_frames
            frames = list(range(n_frames))[slice(start, stop)]
        else:
            k = int(text)
            if not 0 <= k < n_frames:
                raise InputError(f"--frames: frame {k} is outside 0..{n_frames - 1}")
            frames = [k]
    except ValueError:
        raise InputError(f"--frames: expected A:B or K, got {text!r}") from None
    if not frames:
        raise InputError(f"--frames: {text!r} selects no frame of {n_frames}")
    return frames


def initial_poses(trial: Any, frames: list[int], path: Path | None
                  ) -> dict[int, dict[str, np.ndarray]]:
    """Return the initial pose of every bone in every chosen frame.

    Parameters
    ----------
    trial : Trial
        The loaded trial.
    frames : list of int
        Chosen frames.
    path : Path or None
        A poses.csv with one row per frame and bone, or None for the trial's
        ``initial_pose`` (the same for every frame); a bone without one is found in each
        frame by the search of ``fluorotrack init``
        (:func:`fluorotrack.pipeline.initialize.missing_initial_poses`).

    Returns
    -------
    dict of int to dict of str to (4, 4) array
    """
    bones = list(trial.bones)
    if path is None:
        missing = [b for b in bones if trial.bones[b].initial_pose is None]
        if missing:
            from fluorotrack.pipeline.initialize import missing_initial_poses

            info(f"bone(s) {', '.join(missing)} have no initial_pose: searching for them "
                 "in every frame (fluorotrack init; docs/initialization.md)")
            return missing_initial_poses(trial, frames)
        return {f: {b: trial.bones[b].initial_pose for b in bones} for f in frames}
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    by_bone = poses_by_bone(read_poses_csv(path))
    out: dict[int, dict[str, np.ndarray]] = {}
    for f in frames:
        per: dict[str, np.ndarray] = {}
        for b in bones:
            tf = by_bone.get(b, {}).get(f)
            if tf is None:
                raise InputError(f"{path}: no pose for bone {b} in frame {f}")
            per[b] = tf
        out[f] = per
    return out


def run(args: argparse.Namespace) -> int:
    """Register the chosen frames and write poses.csv and frames.jsonl."""
    from fluorotrack.io._files import atomic_path, atomic_writer, dumps_json, source_hash
    from fluorotrack.io.poses import PoseCsvAppender, PoseRow
    from fluorotrack.io.run_folder import RunFolder, trial_fingerprint
    from fluorotrack.io.trial import load_trial
    from fluorotrack.registration.options import recommended_settings
    from fluorotrack.registration.solve import (
            RegistrationOptions,
        registrar_from_trial,
    )

    trial = load_trial(args.trial)
    table = dict(trial.options.get("registration", {}) or {})
    if args.similarity is not None:
        table["similarity"] = args.similarity
    elif "similarity" not in table:
        table = {**recommended_settings(trial), **table}
    if args.no_penalty:
        table["use_penalty"] = False
    options = RegistrationOptions.from_mapping(table, source=f"{trial.path}: [registration]")
    frames = parse_frames(args.frames, trial.n_frames)
    initial = initial_poses(trial, frames, args.initial)
    registrar = registrar_from_trial(trial, options)
    out_dir = Path(args.output)
    poses_path = out_dir / "poses.csv"
    jsonl_path = out_dir / "frames.jsonl"
    settings = {"frames": frames, "options": options.to_dict(),
                "initial": {f: initial[f] for f in frames}}
    fingerprint = trial_fingerprint(trial, settings,
                                    code=source_hash("fluorotrack.registration.solve"))
    results = []
    info(f"registering {len(frames)} frame(s) of {trial.name}: {', '.join(trial.bones)}")
    with (
        RunFolder(out_dir, "register", fingerprint, overwrite=args.overwrite),
        atomic_path(poses_path) as poses_tmp,
        atomic_writer(jsonl_path) as jsonl,
        PoseCsvAppender(poses_tmp, ["score", "status"], overwrite=True) as out,
        progress("register", len(frames)) as advance,
    ):
        for f in frames:
            prepared = registrar.prepare(trial.read_frame(f), frame=f)
            res = registrar.register(prepared, initial[f], frame=f)
            out.append(
                PoseRow(f, b, res.poses[b], {"score": res.scores[b],
                                             "status": res.status_of(b)})
                for b in res.poses
            )
            jsonl.write(dumps_json(res.to_json()) + "\n")
            results.append(res)
            advance()
    seconds = float(sum(r.seconds for r in results))
    evaluations = int(sum(r.evaluations for r in results))
    summary = {
        "trial": str(trial.path),
        "output": str(out_dir),
        "poses": str(poses_path),
        "frames_jsonl": str(jsonl_path),
        "frames": len(results),
        "converged": sum(r.converged for r in results),
        "seconds_per_frame": seconds / len(results),
        "evaluations_per_second": evaluations / seconds if seconds > 0 else 0.0,
        "mean_objective": float(np.mean([r.objective for r in results])),
        "options": options.to_dict(),
    }
    info(
        f"{summary['converged']}/{len(results)} frames converged, "
        f"{summary['seconds_per_frame']:.2f} s/frame, "
        f"{summary['evaluations_per_second']:.0f} evaluations/s -> {poses_path}"
    )
    if args.json:
        emit_json(summary)
    return 0
