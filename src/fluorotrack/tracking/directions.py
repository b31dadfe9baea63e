"""Tracking in both directions: a forward and a backward run, compared and merged per frame.

``track --direction both`` writes two ordinary, resumable runs and their merge:

``OUT/forward/``
    The run from the first frame of the range to the last (its own ``track.json``,
    ``poses.csv``, ``frames.jsonl``).
``OUT/backward/``
    The run from the last frame to the first, started from the forward run's poses of the
    last frame (a bone with no row there: its latest forward row).
``OUT/poses.csv``
    Per frame and bone the better pose of the two (:func:`merge_rows`): the better status
    (``ok`` over ``low-score``), then the higher score ``S_i`` of the two poses scored by one
    similarity term of that frame (:func:`common_scores`: its ROIs fixed by the forward
    poses; each run's own ``S_i`` has ROIs fixed by its own predictions); ties go to the
    forward run.
    Extra columns ``score``, ``status``, ``predictor``, ``direction`` (the run kept),
    ``disagreement_mm`` and ``disagreement_deg`` (between the two runs' poses, centroid
    displacement and rotation angle; empty when one run has no pose). A bone-frame whose two
    poses differ by more than :data:`DISAGREE_MM` or :data:`DISAGREE_DEG` is ``low-score``
    whatever its run said: disagreement is a confidence signal. A bone-frame neither run
    tracked has no row.
``OUT/directions.json``
    Per bone and frame both runs' status and score, the disagreement and the run kept, and
    the merged run's ``outcome`` (per bone: frames flagged, recovered, left failed).

The merge is a function of the two runs' files, so a killed run resumed with ``--resume``
(each direction resumes on its own) merges to the same bytes.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_path, atomic_write_json
from fluorotrack.io.poses import PoseRow, read_poses_csv, write_poses_csv
from fluorotrack.tracking.options import frame_order
from fluorotrack.tracking.status import FAILED, LOW_SCORE, OK, pose_jump
from fluorotrack.tracking.summary import TrackSummary

#: ``track --direction`` choices.
DIRECTIONS = ("forward", "backward", "both")

#: Two directions' poses further apart than this (mm, centroid; deg) make a bone-frame
#: ``low-score``.
DISAGREE_MM = 1.0
DISAGREE_DEG = 1.0

DIRECTIONS_FORMAT = "fluorotrack-directions/1"
MERGED_COLUMNS = ("score", "status", "predictor", "direction", "disagreement_mm",
                  "disagreement_deg")

_RANK = {OK: 2, LOW_SCORE: 1}


def _score(row: PoseRow) -> float:
    value = float(row.extra.get("score", float("nan")))
    return value if np.isfinite(value) else float("-inf")


def _better(fwd: PoseRow, bwd: PoseRow, common: tuple[float, float] | None) -> str:
    s_f, s_b = common if common is not None else (_score(fwd), _score(bwd))
    key_f = (_RANK.get(str(fwd.extra.get("status")), 0), s_f)
    key_b = (_RANK.get(str(bwd.extra.get("status")), 0), s_b)
    return "backward" if key_b > key_f else "forward"


def common_scores(tracker: Any, forward: Sequence[PoseRow], backward: Sequence[PoseRow]
                  ) -> dict[tuple[int, str], tuple[float, float]]:
    """Score both directions' poses of each frame with one similarity term of that frame.

    Returns ``{(frame, bone): (S_forward, S_backward)}`` for the bone-frames both runs
    tracked; the term's ROIs are fixed by the forward poses (the backward ones where the
    forward run has none).
    """
    fwd = {(r.frame, r.bone): r.tf_world_bone for r in forward}
    bwd = {(r.frame, r.bone): r.tf_world_bone for r in backward}
    names = list(tracker.bones)
    out = {}
    for k in sorted({f for f, _ in set(fwd) & set(bwd)}):
        if any((k, n) not in fwd and (k, n) not in bwd for n in names):
            continue  # a bone neither run tracked here: no ROI for it, keep the runs' scores
        prepared = tracker.registrar.prepare(tracker.raw_images(k))
        sim = tracker.registrar.similarity(prepared, [fwd.get((k, n), bwd.get((k, n)))
                                                      for n in names])
        for i, n in enumerate(names):
            if (k, n) in fwd and (k, n) in bwd:
                out[(k, n)] = (float(sim.score(i, fwd[(k, n)])), float(sim.score(i, bwd[(k, n)])))
    return out


def merge_rows(forward: Sequence[PoseRow], backward: Sequence[PoseRow],
               centres: Mapping[str, np.ndarray],
               common: Mapping[tuple[int, str], tuple[float, float]] | None = None,
               ) -> tuple[list[PoseRow], dict[str, list]]:
    """Merge two directions' rows per frame and bone (rules in the module docstring).

    ``common``: :func:`common_scores` (without it, each run's own score decides).

    Returns
    -------
    rows : list of PoseRow
        The merged rows, by frame then bone (columns :data:`MERGED_COLUMNS`).
    table : dict of str to list of dict
        Per bone, one entry per frame either run tracked: ``frame``, ``forward`` and
        ``backward`` (``status``, ``score`` or None), ``disagreement_mm``,
        ``disagreement_deg``, ``kept``.
    """
    by = {"forward": {(r.frame, r.bone): r for r in forward},
          "backward": {(r.frame, r.bone): r for r in backward}}
    keys = sorted(set(by["forward"]) | set(by["backward"]), key=lambda fb: (fb[0], fb[1]))
    rows, table = [], {}
    for frame, bone in keys:
        f, b = by["forward"].get((frame, bone)), by["backward"].get((frame, bone))
        mm = deg = None
        if f is not None and b is not None:
            mm, deg = pose_jump(f.tf_world_bone, b.tf_world_bone, centres[bone])
            kept = _better(f, b, (common or {}).get((frame, bone)))
        else:
            kept = "forward" if f is not None else "backward"
        row = f if kept == "forward" else b
        assert row is not None
        status = str(row.extra.get("status", OK))
        if mm is not None and deg is not None and (mm > DISAGREE_MM or deg > DISAGREE_DEG):
            status = LOW_SCORE
        rows.append(PoseRow(frame, bone, row.tf_world_bone, {
            "score": row.extra.get("score"), "status": status,
            "predictor": row.extra.get("predictor"), "direction": kept,
            "disagreement_mm": "" if mm is None else mm,
            "disagreement_deg": "" if deg is None else deg}))
        table.setdefault(bone, []).append({
            "frame": frame, "kept": kept, "status": status,
            "disagreement_mm": mm, "disagreement_deg": deg,
            "common_scores": list((common or {}).get((frame, bone), ())) or None,
            **{d: None if r is None else {"status": r.extra.get("status"),
                                          "score": r.extra.get("score")}
               for d, r in (("forward", f), ("backward", b))}})
    return rows, table


def backward_start(forward_poses: Path, bones: Sequence[str], last: int) -> dict[str, np.ndarray]:
    """Return the backward run's start: each bone's forward pose of frame ``last``, else latest."""
    latest: dict[str, PoseRow] = {}
    for row in read_poses_csv(forward_poses):
        if row.frame <= last and (row.bone not in latest or row.frame > latest[row.bone].frame):
            latest[row.bone] = row
    missing = [b for b in bones if b not in latest]
    if missing:
        raise InputError(f"{forward_poses}: the forward run tracked no frame of "
                         f"{', '.join(missing)}, so the backward run has no start")
    return {b: latest[b].tf_world_bone for b in bones}


def _merged_summary(fwd: TrackSummary, bwd: TrackSummary, rows: Sequence[PoseRow],
                    frames: Sequence[int], output: str) -> TrackSummary:
    bones = list(fwd.status_counts)
    status = {b: dict.fromkeys((OK, LOW_SCORE, FAILED), 0) for b in bones}
    predictors = {b: dict.fromkeys(fwd.predictor_counts[b], 0) for b in bones}
    have = {(r.frame, r.bone): r for r in rows}
    failed: dict[str, list[int]] = {b: [] for b in bones}
    flagged: dict[str, list[int]] = {b: [] for b in bones}
    recovered: dict[str, list[int]] = {b: [] for b in bones}
    for k in sorted(frames):
        for b in bones:
            row = have.get((k, b))
            if row is None:
                status[b][FAILED] += 1
                failed[b].append(k)
                flagged[b].append(k)
                continue
            status[b][str(row.extra["status"])] += 1
            predictors[b][str(row.extra["predictor"])] += 1
            run = fwd if row.extra["direction"] == "forward" else bwd
            if row.extra["status"] != OK or k in run.flagged_frames[b]:
                flagged[b].append(k)
            if k in run.recovered_frames[b]:
                recovered[b].append(k)
    seconds = [s for s in (fwd.seconds_per_frame, bwd.seconds_per_frame) if np.isfinite(s)]
    return TrackSummary(
        frames=len(frames), done=min(fwd.done, bwd.done), resumed=fwd.resumed + bwd.resumed,
        status_counts=status, predictor_counts=predictors, failed_frames=failed,
        flagged_frames=flagged, recovered_frames=recovered,
        seconds_per_frame=float(np.mean(seconds)) if seconds else float("nan"), output=output)


def track_both(
    tracker: Any,
    out_dir: str | Path,
    start: int,
    stop: int,
    *,
    resume: bool = False,
    overwrite: bool = False,
    initial: Mapping[str, np.ndarray] | None = None,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
) -> TrackSummary:
    """Track ``[start, stop)`` forward and backward into ``out_dir``; merge the two runs.

    Parameters
    ----------
    tracker : Tracker
        The tracker (:class:`fluorotrack.tracking.loop.Tracker`).
    out_dir : path-like
        Output folder (layout in the module docstring).
    start, stop : int
        Frame range, ``stop`` excluded.
    resume, overwrite : bool
        Passed to both runs.
    initial : mapping of str to (4, 4) array, optional
        Starting poses of the forward run's first frame.
    on_frame : callable, optional
        Called with each frame's record of either run.

    Returns
    -------
    TrackSummary
        Of the merged poses (``status_counts`` of the merged rows; ``failed_frames``: neither
        run tracked the bone; ``flagged_frames``: not ``ok`` after merging or flagged by the
        run kept; ``recovered_frames``: recovered by the run kept).
    """
    out = Path(out_dir)
    if (out / "track.json").is_file() and not overwrite:
        raise InputError(f"{out / 'track.json'}: the folder holds a one-direction run; use "
                         "--overwrite or another output folder")
    order = frame_order(start, stop)
    fwd = tracker.run(out / "forward", order, resume=resume, overwrite=overwrite,
                      initial=initial, on_frame=on_frame)
    back = backward_start(out / "forward" / "poses.csv", list(tracker.bones), order[-1])
    bwd = tracker.run(out / "backward", order[::-1], resume=resume, overwrite=overwrite,
                      initial=back, on_frame=on_frame)
    centres = {n: b.centroid for n, b in tracker.bones.items()}
    forward = read_poses_csv(out / "forward" / "poses.csv")
    backward = read_poses_csv(out / "backward" / "poses.csv")
    rows, table = merge_rows(forward, backward, centres,
                             common_scores(tracker, forward, backward))
    with atomic_path(out / "poses.csv") as tmp:
        write_poses_csv(tmp, rows, MERGED_COLUMNS)
    summary = _merged_summary(fwd, bwd, rows, order, str(out))
    atomic_write_json(out / "directions.json", json.loads(json.dumps({
        "format": DIRECTIONS_FORMAT, "frames": [start, stop],
        "disagree_mm": DISAGREE_MM, "disagree_deg": DISAGREE_DEG,
        "outcome": summary.outcome(), "bones": table}, default=float)))
    return summary
