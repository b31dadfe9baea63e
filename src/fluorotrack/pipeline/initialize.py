"""``fluorotrack init``: find every bone's pose in chosen frames of a trial, without a start.

:func:`find_trial_poses` runs :func:`fluorotrack.initialization.find.find_poses` per frame
(group search, or picked landmarks, then the registration); :func:`initialize` also writes
``OUT/poses.csv`` (``fluorotrack-poses/1`` with ``score``, ``confidence``, ``status`` and
``method`` columns, accepted by ``register --initial`` and ``track --initial``),
``OUT/frames.jsonl`` (one line per frame: the search's record and seconds) and
``OUT/overlays/overlay_NNNN.png`` (found contours over both views). ``register`` and
``track`` call :func:`missing_initial_poses` for the bones a trial gives no pose for.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.initialization.find import (
    InitResult,
    find_poses,
    group_from_bones,
    pose_from_picks,
    rest_arrangement,
)
from fluorotrack.initialization.search import InitOptions
from fluorotrack.io.picks import group_picks, read_picks_csv
from fluorotrack.pipeline.progress import SILENT, Reporter
from fluorotrack.registration.options import recommended_settings
from fluorotrack.registration.solve import (
    FrameRegistrar,
    RegistrationOptions,
    registrar_from_trial,
)


def init_options(trial: Any, overrides: Mapping[str, Any] | None = None) -> InitOptions:
    """Return the trial's ``[init]`` table (plus ``overrides``) as :class:`InitOptions`."""
    table = {**dict((trial.options or {}).get("init", {}) or {}), **dict(overrides or {})}
    return InitOptions.from_mapping(table, source=f"{trial.path}: [init]")


def default_registrar(trial: Any) -> FrameRegistrar:
    """Return the registrar ``register`` uses: the trial's table over its default settings.

    The default is ``registration.options.recommended_settings(trial)`` (``drr`` when every
    bone has a CT volume, else ``pathlength``).
    """
    table = dict(trial.options.get("registration", {}) or {})
    if "similarity" not in table:
        table = {**recommended_settings(trial), **table}
    options = RegistrationOptions.from_mapping(table, source=f"{trial.path}: [registration]")
    return registrar_from_trial(trial, options)


def picked_poses(trial: Any, path: str | os.PathLike[str]) -> dict[int, dict[str, np.ndarray]]:
    """Poses from a picks.csv: ``{frame: {bone: tf_world_bone}}`` (InputError for < 3)."""
    path = Path(path)
    picks = read_picks_csv(path)
    if not picks:
        raise InputError(f"{path}: no picks (a pose needs 3 landmarks seen in two views)")
    unknown = sorted({p.bone for p in picks} - set(trial.bones))
    if unknown:
        raise InputError(f"{path}: bone(s) {', '.join(unknown)} are not in {trial.path}")
    cams = sorted({p.camera for p in picks} - set(trial.cameras))
    if cams:
        raise InputError(f"{path}: camera(s) {', '.join(cams)} are not in {trial.path}")
    trapezoids = {c: s.trapezoid for c, s in trial.camera_settings.items()}
    out: dict[int, dict[str, np.ndarray]] = {}
    for (frame, bone), bp in group_picks(picks, trial.cameras).items():
        if frame >= trial.n_frames:
            raise InputError(f"{path}: frame {frame} is outside 0..{trial.n_frames - 1}")
        out.setdefault(frame, {})[bone] = pose_from_picks(bp, trial.cameras, trapezoids,
                                                          source=str(path))
    return out


def find_trial_poses(
    trial: Any,
    frames: Sequence[int],
    *,
    registrar: FrameRegistrar | None = None,
    options: InitOptions | None = None,
    given: Mapping[int, Mapping[str, np.ndarray]] | None = None,
    picks: str | os.PathLike[str] | None = None,
    on_frame: Callable[[InitResult], None] | None = None,
) -> dict[int, InitResult]:
    """Find the bones' poses in each frame.

    Parameters
    ----------
    trial : Trial
    frames : sequence of int
    registrar : FrameRegistrar, optional
        Default :func:`default_registrar`.
    options : InitOptions, optional
        Default: the trial's ``[init]`` table.
    given : mapping of frame to {bone: pose}, optional
        Known poses (kept as starts; the other bones follow the arrangement, no search).
    picks : path, optional
        A picks.csv; its bones' poses come from the picks in their frames.
    on_frame : callable, optional
        Called with each frame's result.

    Returns
    -------
    dict of int to InitResult
    """
    registrar = registrar or default_registrar(trial)
    options = options or init_options(trial)
    names = list(registrar.bones)
    rest = rest_arrangement(names, {n: trial.bones[n].initial_pose for n in names}, options,
                            source=str(trial.path))
    group = group_from_bones(registrar.bones, rest)
    from_picks = picked_poses(trial, picks) if picks is not None else {}
    out: dict[int, InitResult] = {}
    for k in frames:
        res = find_poses(registrar, trial.read_frame(k), group, options, frame=k,
                         given=(given or {}).get(k), picked=from_picks.get(k))
        out[k] = res
        if on_frame is not None:
            on_frame(res)
    return out


def missing_initial_poses(trial: Any, frames: Sequence[int],
                          known: Mapping[int, Mapping[str, np.ndarray]] | None = None,
                          *, registrar: FrameRegistrar | None = None,
                          on_frame: Callable[[InitResult], None] | None = None,
                          ) -> dict[int, dict[str, np.ndarray]]:
    """Return starting poses of every bone in each frame, found for those that have none.

    A bone's start is ``known[frame][bone]`` when given, else the trial's ``initial_pose``;
    when every bone has one, nothing is searched. Otherwise the frame is initialised with
    :func:`find_trial_poses` (the known bones kept as starts) and its refined poses returned.
    """
    out: dict[int, dict[str, np.ndarray]] = {}
    for k in frames:
        per = dict((known or {}).get(k, {}))
        for name, spec in trial.bones.items():
            if name not in per and spec.initial_pose is not None:
                per[name] = spec.initial_pose
        if all(n in per for n in trial.bones):
            out[k] = per
            continue
        res = find_trial_poses(trial, [k], registrar=registrar,
                               given={k: per} if per else None, on_frame=on_frame)[k]
        out[k] = res.poses
    return out


@dataclass
class InitRun:
    """What :func:`initialize` wrote."""

    results: dict[int, InitResult]
    poses: Path
    frames_jsonl: Path
    overlays: dict[int, Path] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Summary for ``--json``."""
        return {
            "poses": str(self.poses), "frames_jsonl": str(self.frames_jsonl),
            "overlays": {str(k): str(p) for k, p in self.overlays.items()},
            "frames": {str(k): {"method": r.method, "scores": r.scores,
                                "confidence": r.confidence, "status": r.registration.status,
                                "seconds": r.seconds} for k, r in self.results.items()},
            "options": self.options,
        }


def initialize(
    trial: Any,
    out_dir: str | os.PathLike[str],
    frames: Sequence[int],
    *,
    picks: str | os.PathLike[str] | None = None,
    options: InitOptions | None = None,
    overlays: bool = True,
    on_frame: Callable[[InitResult], None] | None = None,
) -> InitRun:
    """Find the poses of chosen frames and write poses.csv, frames.jsonl and overlays.

    Parameters
    ----------
    trial : Trial
    out_dir : path-like
        Output folder (created).
    frames : sequence of int
    picks : path, optional
        picks.csv (``fluorotrack-picks/1``).
    options : InitOptions, optional
        Default: the trial's ``[init]`` table.
    overlays : bool
        Write ``overlays/overlay_NNNN.png``.
    on_frame : callable, optional
        Called with each frame's result.

    Returns
    -------
    InitRun
    """
    from fluorotrack.io._files import atomic_writer, dumps_json
    from fluorotrack.io.poses import PoseRow, write_poses_csv
    from fluorotrack.io.run_folder import prepare_output_folder
    from fluorotrack.report.overlays import write_overlays

    out = prepare_output_folder(out_dir)
    options = options or init_options(trial)
    registrar = default_registrar(trial)
    results = find_trial_poses(trial, frames, registrar=registrar, options=options,
                               picks=picks, on_frame=on_frame)
    rows = [PoseRow(k, b, r.poses[b], {"score": r.scores[b], "confidence": r.confidence[b],
                                       "status": r.registration.status, "method": r.method})
            for k, r in results.items() for b in r.poses]
    poses_path = write_poses_csv(out / "poses.csv", rows,
                                 ["score", "confidence", "status", "method"])
    jsonl = out / "frames.jsonl"
    with atomic_writer(jsonl) as fh:
        for r in results.values():
            fh.write(dumps_json(r.to_json()) + "\n")
    pngs: dict[int, Path] = {}
    if overlays:
        per_bone = {b: {k: r.poses[b] for k, r in results.items()} for b in registrar.bones}
        written = write_overlays(out / "overlays", list(results), trial.read_frame,
                                 trial.cameras, registrar.bones, per_bone,
                                 trapezoids={c: s.trapezoid
                                             for c, s in trial.camera_settings.items()})
        pngs = dict(written["png"])
    return InitRun(results, poses_path, jsonl, pngs, options.to_dict())


@dataclass(frozen=True)
class InitTrialOptions:
    """What ``fluorotrack init`` lets a user choose.

    Attributes
    ----------
    frames : str or None
        A ``--frame`` range (:func:`fluorotrack.io.frame_range.parse_frame_range`); None: all.
    picks : Path or None
        A picks.csv (``fluorotrack-picks/1``): those bones start from the picks.
    orientation_deg : float or None
        Search only orientations within this angle of the reference; None: the trial's
        ``[init]`` table.
    overlays : bool
        Write ``overlays/overlay_NNNN.png``.
    """

    frames: str | None = None
    picks: Path | None = None
    orientation_deg: float | None = None
    overlays: bool = True


def init_trial(trial_path: str | os.PathLike[str], out_dir: str | os.PathLike[str],
               options: InitTrialOptions | None = None, *,
               reporter: Reporter = SILENT) -> InitRun:
    """Load a trial and run :func:`initialize` on its chosen frames (``fluorotrack init``).

    Parameters
    ----------
    trial_path : path-like
        Trial folder or its ``trial.toml``.
    out_dir : path-like
        Output folder.
    options : InitTrialOptions, optional
    reporter : Reporter
        Receives a message (frames, bones, how they are found) and the frames' progress.

    Returns
    -------
    InitRun
    """
    from fluorotrack.io.frame_range import parse_frame_range
    from fluorotrack.io.trial import load_trial

    options = options or InitTrialOptions()
    trial = load_trial(trial_path)
    frames = list(parse_frame_range(options.frames, trial.n_frames))
    overrides = {}
    if options.orientation_deg is not None:
        overrides["orientation_deg"] = options.orientation_deg
    init = init_options(trial, overrides)
    how = f"picks {options.picks}" if options.picks is not None else (
        f"group search, orientations within {init.orientation_deg:g} deg")
    reporter.message(f"initialising {len(frames)} frame(s) of {trial.name}: "
                     f"{', '.join(trial.bones)} ({how})")
    with reporter.progress("init", len(frames)) as advance:
        return initialize(trial, out_dir, frames, picks=options.picks, options=init,
                          overlays=options.overlays, on_frame=lambda r: advance())
