"""Register chosen frames of a trial, each frame on its own (``fluorotrack register``)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.pipeline.progress import SILENT, Reporter


@dataclass(frozen=True)
class RegisterOptions:
    """What ``fluorotrack register`` lets a user choose.

    Attributes
    ----------
    frames : str or None
        A ``--frames`` range (:func:`fluorotrack.io.frame_range.parse_frame_range`); None: all.
    initial : Path or None
        A poses.csv with one row per frame and bone; None: the trial's ``initial_pose`` for
        every frame.
    picks : Path or None
        A picks.csv (``fluorotrack-picks/1``): the bones it has landmarks for start, in its
        frames, from the rigid fit of their triangulated landmarks
        (:func:`fluorotrack.pipeline.initialize.picked_poses`), before ``initial``.
    axis_scan : bool
        Scan each picked bone about and along its long axis before registering it
        (:func:`fluorotrack.registration.axis_scan.scan_long_axis`; recorded as
        ``axis_scan`` in ``frames.jsonl``).
    similarity : str or None
        ``paper``, ``gaussian``, ``gradient``, ``pathlength`` or ``drr``; None: the trial's
        ``[registration]`` table, else the recommended settings.
    use_penalty : bool
        False leaves out the penetration penalty of Eq. 2.
    optimizer : str or None
        ``analytic``, ``fd`` or ``auto`` (analytic where every term of the objective has a
        gradient); None: the trial's ``[registration] optimizer``, else the recommended
        settings' (``auto`` where every bone has a volume), else ``fd``.
    overwrite : bool
        Replace the results already in the output folder (of register, track or another
        run); without it such a folder is refused (:class:`~fluorotrack.io.run_folder.RunFolder`).
    """

    frames: str | None = None
    initial: Path | None = None
    picks: Path | None = None
    axis_scan: bool = True
    similarity: str | None = None
    use_penalty: bool = True
    optimizer: str | None = None
    overwrite: bool = False


def initial_poses(trial: Any, frames: list[int], path: Path | None, *,
                  picks: Path | None = None,
                  reporter: Reporter = SILENT) -> dict[int, dict[str, np.ndarray]]:
    """Return the initial pose of every bone in every chosen frame.

    Parameters
    ----------
    trial : Trial
        The loaded trial.
    frames : list of int
        Chosen frames.
    path : Path or None
        A poses.csv with one row per frame and bone (every bone the picks do not place),
        or None for the trial's ``initial_pose`` (the same for every frame); a bone without
        one is found in each frame by the search of ``fluorotrack init``
        (:func:`fluorotrack.pipeline.initialize.missing_initial_poses`).
    picks : Path or None
        A picks.csv: the poses of its bones in its frames come from their landmarks
        (:func:`fluorotrack.pipeline.initialize.picked_poses`) and take precedence.
    reporter : Reporter
        Told when the search runs.

    Returns
    -------
    dict of int to dict of str to (4, 4) array
    """
    bones = list(trial.bones)
    known: dict[int, dict[str, np.ndarray]] = {f: {} for f in frames}
    if picks is not None:
        from fluorotrack.pipeline.initialize import picked_poses

        picked = picked_poses(trial, picks)
        for f in frames:
            known[f].update(picked.get(f, {}))
    if path is not None:
        from fluorotrack.io.poses import poses_by_bone, read_poses_csv

        by_bone = poses_by_bone(read_poses_csv(path))
        for f in frames:
            for b in bones:
                tf = known[f].get(b, by_bone.get(b, {}).get(f))
                if tf is None:
                    raise InputError(f"{path}: no pose for bone {b} in frame {f}")
                known[f][b] = tf
        return known
    missing = sorted({b for f in frames for b in bones
                      if b not in known[f] and trial.bones[b].initial_pose is None})
    if missing:
        from fluorotrack.pipeline.initialize import missing_initial_poses

        reporter.message(f"bone(s) {', '.join(missing)} have no initial_pose: searching "
                         "for them in every frame (fluorotrack init; "
                         "docs/initialization.md)")
        return missing_initial_poses(trial, frames, known)
    return {f: {b: known[f].get(b, trial.bones[b].initial_pose) for b in bones}
            for f in frames}


@dataclass
class RegisterRun:
    """What :func:`register_trial` wrote.

    Attributes
    ----------
    trial, output, poses, frames_jsonl : Path
    results : list of FrameResult
        One per registered frame, in order.
    options : RegistrationOptions
        The registration settings used.
    initial : dict of int to dict of str to (4, 4) array
        The initial poses of every frame and bone.
    """

    trial: Path
    output: Path
    poses: Path
    frames_jsonl: Path
    results: list[Any] = field(default_factory=list)
    options: Any = None
    initial: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Return the summary ``fluorotrack register --json`` prints."""
        results = self.results
        seconds = float(sum(r.seconds for r in results))
        evaluations = int(sum(r.evaluations for r in results))
        return {
            "trial": str(self.trial),
            "output": str(self.output),
            "poses": str(self.poses),
            "frames_jsonl": str(self.frames_jsonl),
            "frames": len(results),
            "converged": sum(r.converged for r in results),
            "seconds_per_frame": seconds / len(results),
            "evaluations_per_second": evaluations / seconds if seconds > 0 else 0.0,
            "mean_objective": float(np.mean([r.objective for r in results])),
            "options": self.options.to_dict(),
        }


def register_settings(trial_path: str | os.PathLike[str], options: RegisterOptions
                      ) -> tuple[Any, list[int], Any]:
    """Load a trial; return ``(trial, frames, RegistrationOptions)`` of a register run.

    The cheap half of a run's set-up (no initial-pose search): :func:`register_trial` and
    :mod:`fluorotrack.pipeline.batch`, which registers a trial in frame chunks, share it.
    """
    from fluorotrack.io.frame_range import parse_frame_range
    from fluorotrack.io.trial import load_trial
    from fluorotrack.registration.options import recommended_settings
    from fluorotrack.registration.solve import RegistrationOptions
    from fluorotrack.tracking.loop import registration_table

    trial = load_trial(trial_path)
    table = registration_table(trial, options.similarity,
                               defaults=recommended_settings(trial))
    if not options.use_penalty:
        table["use_penalty"] = False
    if options.optimizer is not None:
        table["optimizer"] = options.optimizer
    reg_options = RegistrationOptions.from_mapping(table,
                                                   source=f"{trial.path}: [registration]")
    return trial, list(parse_frame_range(options.frames, trial.n_frames)), reg_options


def register_fingerprint(trial: Any, frames: list[int], reg_options: Any,
                         initial: dict[int, dict[str, np.ndarray]],
                         scan: Mapping[int, Sequence[str]] | None = None) -> dict[str, Any]:
    """Return the ``run.json`` fingerprint of registering ``frames`` from ``initial``.

    ``scan``: per frame the bones scanned about their long axis first (none: not listed).
    """
    from fluorotrack.io._files import source_hash
    from fluorotrack.io.run_folder import trial_fingerprint

    settings: dict[str, Any] = {"frames": frames, "options": reg_options.to_dict(),
                                "initial": {f: initial[f] for f in frames}}
    if scan:
        settings["axis_scan"] = {f: list(b) for f, b in sorted(scan.items())}
    return trial_fingerprint(trial, settings,
                             code=source_hash("fluorotrack.registration.solve"))


def register_frame(registrar: Any, trial: Any, frame: int,
                   initial: Mapping[str, np.ndarray], *, scan: Sequence[str] = (),
                   scanned: dict[str, Any] | None = None) -> Any:
    """Register every bone of one frame of ``trial`` from ``initial``.

    The step of :func:`register_trial` for one frame, also the viewer's "register from
    here".

    Parameters
    ----------
    registrar : FrameRegistrar
        Built for ``trial`` (e.g. by :func:`~fluorotrack.registration.solve.registrar_from_trial`
        or :func:`fluorotrack.pipeline.track.tracking_registrar`).
    trial : Trial
        The loaded trial (its images).
    frame : int
        Frame index.
    initial : mapping of str to (4, 4) array
        Starting pose of every bone.
    scan : sequence of str, optional
        Bones whose start is first scanned about and along their long axis
        (:func:`fluorotrack.registration.axis_scan.scan_long_axis`: hand-placed ones).
    scanned : dict, optional
        Receives, per scanned bone, what the scan chose (:class:`~.axis_scan.AxisScan`).

    Returns
    -------
    FrameResult
    """
    prepared = registrar.prepare(trial.read_frame(frame), frame=frame)
    starts = dict(initial)
    if scan:
        from fluorotrack.registration.axis_scan import scan_long_axis

        starts, chosen = scan_long_axis(registrar, prepared, starts, list(scan))
        if scanned is not None:
            scanned.update(chosen)
    return registrar.register(prepared, starts, frame=frame)


def register_trial(
    trial_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    options: RegisterOptions | None = None,
    *,
    reporter: Reporter = SILENT,
) -> RegisterRun:
    """Register the chosen frames of a trial; write ``poses.csv`` and ``frames.jsonl``.

    Parameters
    ----------
    trial_path : path-like
        Trial folder or its ``trial.toml``.
    out_dir : path-like
        Output folder (created, locked while it is written): ``poses.csv`` (``score``,
        ``status`` columns), ``frames.jsonl`` (one record per frame), both written
        atomically, and ``run.json``.
    options : RegisterOptions, optional
    reporter : Reporter
        Receives a message and the progress of the frames.
    """
    from fluorotrack.io._files import atomic_path, atomic_writer
    from fluorotrack.io.frame_records import FrameRecord, dumps_record
    from fluorotrack.io.poses import PoseCsvAppender, PoseRow
    from fluorotrack.io.run_folder import RunFolder
    from fluorotrack.registration.solve import registrar_from_trial

    options = options or RegisterOptions()
    trial, frames, reg_options = register_settings(trial_path, options)
    initial = initial_poses(trial, frames, options.initial, picks=options.picks,
                            reporter=reporter)
    picked: dict[int, list[str]] = {}
    if options.picks is not None and options.axis_scan:
        from fluorotrack.pipeline.initialize import picked_poses

        picked = {f: sorted(p) for f, p in picked_poses(trial, options.picks).items()
                  if f in frames}
    registrar = registrar_from_trial(trial, reg_options)
    out = Path(out_dir)
    run = RegisterRun(trial.path, out, out / "poses.csv", out / "frames.jsonl",
                      options=reg_options, initial=initial)
    fingerprint = register_fingerprint(trial, frames, reg_options, initial, picked)
    reporter.message(f"registering {len(frames)} frame(s) of {trial.name}: "
                     f"{', '.join(trial.bones)}")
    with (
        RunFolder(out, "register", fingerprint, overwrite=options.overwrite),
        atomic_path(run.poses) as poses_tmp,
        atomic_writer(run.frames_jsonl) as jsonl,
        PoseCsvAppender(poses_tmp, ["score", "status"], overwrite=True) as rows,
        reporter.progress("register", len(frames)) as advance,
    ):
        for f in frames:
            scanned: dict[str, Any] = {}
            res = register_frame(registrar, trial, f, initial[f], scan=picked.get(f, ()),
                                 scanned=scanned)
            rows.append(
                PoseRow(f, b, res.poses[b], {"score": res.scores[b],
                                             "status": res.status_of(b)})
                for b in res.poses
            )
            extra = ({"axis_scan": {b: c.to_json() for b, c in scanned.items()}}
                     if scanned else {})
            jsonl.write(dumps_record(FrameRecord.from_result(res, **extra)))
            run.results.append(res)
            advance()
    return run
