"""Track the bones of a trial through its frames (``fluorotrack track``)."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from fluorotrack.errors import InputError
from fluorotrack.pipeline.progress import SILENT, Reporter


@dataclass(frozen=True)
class TrackOptions:
    """What ``fluorotrack track`` lets a user choose.

    Attributes
    ----------
    frames : str or None
        A ``--frames`` range (:func:`fluorotrack.io.frame_range.parse_frame_range`); None: all.
    reverse : bool
        Track from the last frame of the range to the first (``direction="backward"``).
    resume : bool
        Continue the run in the output folder after its last complete frame.
    overwrite : bool
        Replace a run already in the output folder.
    predictor : str or None
        ``template``, ``velocity`` or ``previous``; None: the trial's ``[tracking]`` table.
    initial : Path or None
        A poses.csv giving the first tracked frame's starting poses.
    direction : str
        ``forward``, ``backward`` or ``both`` (:mod:`fluorotrack.tracking.directions`: two
        runs, compared and merged per frame).
    optimizer : str or None
        ``analytic`` or ``fd`` (the registration of each frame); None: the trial's
        ``[registration] optimizer``, else the options' default.
    refine : bool or None
        Run the temporal refinement after tracking (:mod:`fluorotrack.tracking.refine`;
        the tracking run then goes to ``OUT/tracked``); None: the trial's ``[tracking]
        refine``.
    """

    frames: str | None = None
    reverse: bool = False
    resume: bool = False
    overwrite: bool = False
    predictor: str | None = None
    initial: Path | None = None
    direction: str = "forward"
    optimizer: str | None = None
    refine: bool | None = None


def initial_from(path: Path, frame: int, bones: list[str]) -> dict[str, Any]:
    """Return the poses of ``bones`` in ``frame`` of the poses.csv ``path``."""
    from fluorotrack.io.poses import read_poses_csv

    rows = {r.bone: r.tf_world_bone for r in read_poses_csv(path) if r.frame == frame}
    missing = [b for b in bones if b not in rows]
    if missing:
        raise InputError(f"{path}: no pose of {', '.join(missing)} in frame {frame}")
    return rows


def tracking_registrar(trial: Any) -> Any:
    """Return the registrar that :func:`track_frames` registers ``trial``'s frames with.

    The trial's ``[registration]`` table on top of
    :data:`~fluorotrack.registration.options.RECOMMENDED_SETTINGS` when it names no
    similarity (:func:`fluorotrack.tracking.options.registration_table`); the viewer's
    "register from here" uses it too.
    """
    from fluorotrack.registration.solve import RegistrationOptions, registrar_from_trial
    from fluorotrack.tracking.loop import registration_table

    options = RegistrationOptions.from_mapping(registration_table(trial),
                                               source=f"{trial.path}: [registration]")
    return registrar_from_trial(trial, options)


def _registration(trial: Any, options: TrackOptions) -> Any:
    """Return the run's registration options: the trial's, with ``--optimizer``."""
    if options.optimizer is None:
        return None
    from fluorotrack.registration.options import RegistrationOptions
    from fluorotrack.tracking.options import registration_table

    table = {**registration_table(trial), "optimizer": options.optimizer}
    return RegistrationOptions.from_mapping(table, source=f"{trial.path}: [registration]")


def track_trial(
    trial_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    options: TrackOptions | None = None,
    *,
    reporter: Reporter = SILENT,
) -> Any:
    """Track a trial into ``out_dir`` (``poses.csv``, ``frames.jsonl``, ``track.json``).

    Parameters
    ----------
    trial_path : path-like
        Trial folder or its ``trial.toml``.
    out_dir : path-like
        Output folder.
    options : TrackOptions, optional
    reporter : Reporter
        Receives the notes (a start away from frame 0, a dead run's lock taken over) and the
        progress of the frames.

    Returns
    -------
    TrackSummary
        :meth:`fluorotrack.tracking.loop.Tracker.run`'s summary (``to_json()``).
    """
    from fluorotrack.io.trial import load_trial

    return track_frames(load_trial(trial_path), out_dir, options, reporter=reporter)


def track_frames(
    trial: Any,
    out_dir: str | os.PathLike[str],
    options: TrackOptions | None = None,
    *,
    frames: range | None = None,
    initial: Mapping[str, Any] | None = None,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
    reporter: Reporter = SILENT,
) -> Any:
    """Track a loaded trial: :func:`track_trial` and the viewer's "track from here".

    Parameters
    ----------
    trial : Trial
        The loaded trial.
    out_dir : path-like
        Output folder.
    options : TrackOptions, optional
    frames : range, optional
        The frames to track (step 1), in place of ``options.frames``; visited backwards
        when ``options.reverse``.
    initial : mapping of str to (4, 4) array, optional
        Starting poses of the first tracked frame, in place of ``options.initial`` and the
        trial's ``initial_pose``.
    on_frame : callable, optional
        ``on_frame(record)`` after each frame is written (its ``frames.jsonl`` record); may
        raise to stop the run.
    reporter : Reporter
        As :func:`track_trial`'s.

    Returns
    -------
    TrackSummary
    """
    from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order, parse_frames

    options = options or TrackOptions()
    out = Path(out_dir)
    table = (trial.options or {}).get("tracking", {})
    tracking = TrackingOptions.from_mapping(table, source=f"{trial.path}: [tracking]")
    if options.predictor is not None:
        tracking = replace(tracking, predictor=options.predictor)
    from fluorotrack.tracking.directions import DIRECTIONS, track_both

    if options.direction not in DIRECTIONS:
        raise InputError(f"--direction: {options.direction!r} is not one of "
                         f"{', '.join(DIRECTIONS)}")
    both = options.direction == "both"
    if frames is None:
        start, stop = parse_frames(options.frames, trial.n_frames)
    else:
        start, stop = frames.start, frames.stop
    order = frame_order(start, stop,
                        reverse=options.reverse or options.direction == "backward")
    from fluorotrack.tracking.refine import RefineOptions, refine_run, refine_steps
    from fluorotrack.tracking.refine_output import TRACKED_NAME

    refine = tracking.refine if options.refine is None else replace(
        tracking.refine, refine=options.refine)
    # the tracked run's settings leave the pass out: its options are refine.json's
    from fluorotrack.initialization.near import search_near

    tracker = Tracker(trial, options=replace(tracking, refine=RefineOptions()),
                      registration=_registration(trial, options),
                      group_search=search_near if tracking.group.group else None)
    run_dir = out / TRACKED_NAME if refine.refine else out
    refined = _refined_run(out)
    if refined is not None and refined != refine.refine and not options.overwrite:
        raise InputError(f"{out / 'track.json'}: the folder holds a run "
                         f"{'with' if refined else 'without'} the temporal refinement; use "
                         f"{'--refine, ' if refined else ''}--overwrite or another output folder")
    if initial is None:
        initial = _starting_poses(trial, tracker, options, run_dir, order, reporter)
    else:
        initial = dict(initial)
    reporter.message(f"tracking {len(tracker.bones)} bone(s) through {len(order)} frame(s) of "
                     f"{trial.name} ({tracking.predictor} prediction) into {run_dir}"
                     + (", then refining them (temporal refinement)" if refine.refine else ""))

    def frame_done(record: dict[str, Any]) -> None:
        advance(1)
        if on_frame is not None:
            on_frame(record)

    n_steps = len(refine_steps(order, refine.refine_sweeps)) if refine.refine else 0
    with reporter.progress("track", total=len(order) * (2 if both else 1) + n_steps) as advance:
        if both:
            summary = track_both(tracker, run_dir, start, stop, resume=options.resume,
                                 overwrite=options.overwrite, initial=initial,
                                 on_frame=frame_done)
        else:
            summary = tracker.run(run_dir, order, resume=options.resume,
                                  overwrite=options.overwrite, initial=initial,
                                  on_frame=frame_done)
        if refine.refine:
            summary = refine_run(tracker, out, order, refine, summary, resume=options.resume,
                                 on_step=lambda rec: advance(1))
    stale = tracker.stale_lock
    if stale:
        reporter.message(f"[yellow]note:[/] took over the lock of a run that is gone (pid "
                         f"{stale.get('pid')}, since {stale.get('since')})")
    return summary


def _refined_run(out: Path) -> bool | None:
    """Whether ``out`` holds a refined run (its ``track.json`` has ``refine``); None: no run."""
    import json

    path = out / "track.json"
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # the run's own output reports it
    return isinstance(doc, dict) and "refine" in doc


def _starting_poses(trial: Any, tracker: Any, options: TrackOptions, out: Path,
                    order: list[int], reporter: Reporter) -> dict[str, Any] | None:
    """Return the first tracked frame's starting poses (None: the trial's ``initial_pose``)."""
    initial = None
    missing = [n for n, s in trial.bones.items() if s.initial_pose is None]
    if options.initial is not None:
        initial = initial_from(options.initial, order[0], list(tracker.bones))
    elif options.resume and (out / "track.json").is_file() and missing:
        import json

        import numpy as np

        stored = json.loads((out / "track.json").read_text()).get("initial") or {}
        initial = {n: np.asarray(t, dtype=np.float64) for n, t in stored.items()}
    elif not options.resume and missing:
        from fluorotrack.pipeline.initialize import missing_initial_poses

        reporter.message(f"bone(s) {', '.join(missing)} have no initial_pose: searching for "
                         f"them in frame {order[0]} (fluorotrack init; docs/initialization.md)")
        initial = missing_initial_poses(trial, [order[0]])[order[0]]
    elif order[0] != 0 and not options.resume:
        reporter.message(f"[yellow]note:[/] starting at frame {order[0]} from the trial's "
                         "initial_pose (given for frame 0); use --initial POSES_CSV to start "
                         "from tracked poses")
    return initial
