"""Temporal refinement: a pass over a tracked run that uses each frame's neighbours.

Tracking registers each frame on its own, from a prediction; a bone that a frame's images
leave uncertain (a flat objective, an overlap) is off in that frame alone, and a bone that
tracking lost stays off. The pass (``[tracking] refine = true`` or ``track --refine``)
looks at every bone's poses over time, in two parts:

1. **Outliers** (one step per frame, in frame order). A bone is *flagged* in a frame when
   tracking left it ``failed`` or ``low-score``, or its pose is further than
   ``refine_outlier_mm`` / ``refine_outlier_deg`` from the fit of its ``ok`` neighbours
   (:func:`neighbour_fit` over the nearest ``ok`` frames on each side, the frame itself
   left out). The frame is registered again, the flagged bones starting from that fit and
   the others from their tracked poses, and the result is kept when its objective
   (:func:`~.recovery.frame_objective`: Eq. 2 with one similarity term, its ROIs fixed by
   those starts, minus the penetration beyond the tolerance) is higher than the tracked
   poses' and every flagged bone ends no further from its fit than its tracked pose was
   (or within the outlier thresholds; a failed bone: within them): where the objective
   prefers a pose away from the neighbours, the objective is what is in doubt. Ties go to
   the tracked poses. A frame whose views fail status rule 1 (no edges:
   a blank frame) is left as it is.
2. **Prior** (``refine_sweeps`` sweeps over the frames, in frame order). Every frame is
   registered again from its current poses with a smoothness prior
   (:class:`~fluorotrack.registration.prior.PosePrior`): each bone is pulled towards the fit
   of its current poses in the ``refine_window`` frames on each side (one: the
   interpolation of the two neighbours, so the prior is the pose's second difference;
   at the first and last frames the extrapolation of the two nearest). A bone
   ``refine_mm`` or ``refine_deg`` away from that fit loses ``refine_weight`` times its
   reference score (the median ``S_i`` of its tracked ``ok`` frames) from the objective:
   the prior's weight is in units of the frame's own similarity. The result is kept. Each
   step uses the poses the steps before it wrote (frame ``k - 1`` already refined in this
   sweep, ``k + 1`` not yet): one sweep is one block coordinate ascent of the whole run's
   objective plus prior, one registration per frame. (A joint solve of a window of frames
   would need every frame of the window in one registration; not built.)

A frame where a bone has no pose after the outlier step (still failed) is not refined by
the prior. Every step is a deterministic function of the tracked poses and the steps
before it and is written before the next starts (:mod:`.refine_output`), so a pass killed
at any point and resumed writes the same bytes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import (
    invert_transform,
    params_to_transform,
    transform_to_params,
)
from fluorotrack.io.poses import PoseRow, read_poses_csv
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.registration.prior import PosePrior
from fluorotrack.tracking.recovery import frame_objective
from fluorotrack.tracking.refine_output import TRACKED_NAME, RefineOutput
from fluorotrack.tracking.status import (
    FAILED,
    LOW_SCORE,
    OK,
    STATUSES,
    min_edge_pixels_for,
    pose_jump,
)
from fluorotrack.tracking.summary import TrackSummary

#: The ``refine`` column's values.
RECOVERED, REFINED = "recovered", "refined"


@dataclass(frozen=True)
class RefineOptions:
    """Settings of the temporal refinement (``[tracking]`` keys of the same names).

    Attributes
    ----------
    refine : bool
        Run the pass after tracking (module docstring). Off by default (docs/tracking.md,
        "Temporal refinement": what it gained and cost where measured).
    refine_weight : float
        Objective lost, in units of the bone's reference score ``S_i``, by a bone
        ``refine_mm`` / ``refine_deg`` away from its neighbours' fit.
    refine_mm, refine_deg : float
        The distance (centroid, mm) and the turn (deg) from the fit that cost
        ``refine_weight``.
    refine_window : int
        Frames on each side that the fit uses (1: the two neighbours, a straight line;
        more: a parabola, least squares).
    refine_outlier_mm, refine_outlier_deg : float
        An ``ok`` pose further than this from its ``ok`` neighbours' fit is an outlier.
    refine_sweeps : int
        Sweeps of the prior over the frames (0: outliers only).
    """

    refine: bool = False
    refine_weight: float = 0.01
    refine_mm: float = 0.5
    refine_deg: float = 1.0
    refine_window: int = 2
    refine_outlier_mm: float = 1.0
    refine_outlier_deg: float = 1.0
    refine_sweeps: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.refine, bool):
            raise ValueError(f"refine must be true or false, got {self.refine!r}")
        if min(self.refine_mm, self.refine_deg, self.refine_outlier_mm,
               self.refine_outlier_deg) <= 0 or self.refine_weight < 0:
            raise ValueError("refine_mm, refine_deg, refine_outlier_mm and refine_outlier_deg "
                             "must be positive, refine_weight not negative")
        if int(self.refine_window) != self.refine_window or self.refine_window < 1:
            raise ValueError(f"refine_window must be a whole number >= 1, got "
                             f"{self.refine_window!r}")
        if int(self.refine_sweeps) != self.refine_sweeps or self.refine_sweeps < 0:
            raise ValueError(f"refine_sweeps must be a whole number >= 0, got "
                             f"{self.refine_sweeps!r}")


def neighbour_fit(track: Mapping[int, np.ndarray], frame: int, centre_model: np.ndarray,
                  window: int) -> np.ndarray | None:
    """Return the pose of ``frame`` fitted to the nearest poses of ``track`` around it.

    The ``window`` nearest frames of ``track`` on each side (``frame`` itself left out;
    with one side only, ``max(window, 2)`` of that side) are expressed relative to the
    nearest one (centroid translation and rotation vector about its centroid) and fitted,
    per component, by a straight line (``window`` 1, or two frames) or a parabola (least
    squares), evaluated at ``frame``. None when ``track`` has no other frame; the pose of
    the only other frame when it has one.
    """
    before = sorted(f for f in track if f < frame)
    after = sorted(f for f in track if f > frame)
    if before and after:
        used = before[-window:] + after[:window]
    else:
        used = before[-max(window, 2):] if before else after[:max(window, 2)]
    if not used:
        return None
    nearest = min(used, key=lambda f: (abs(f - frame), f))
    ref = np.asarray(track[nearest], dtype=np.float64)
    if len(used) == 1:
        return ref.copy()
    c = ref[:3, :3] @ np.asarray(centre_model, dtype=np.float64) + ref[:3, 3]
    inv = invert_transform(ref)
    params = np.array([transform_to_params(np.asarray(track[f]) @ inv, c) for f in used])
    degree = min(1 if window == 1 else 2, len(used) - 1)
    coef = np.polynomial.polynomial.polyfit(np.array(used, dtype=np.float64) - frame,
                                            params, degree)
    return params_to_transform(coef[0], c) @ ref


@dataclass
class RefinedSummary(TrackSummary):
    """A :class:`TrackSummary` of a refined run, with the frames the prior moved per bone.

    ``seconds_per_frame`` is the tracking run's; ``refine_seconds_per_frame`` the pass's
    steps' wall time (resumed steps' included) over the frames.
    """

    refined_frames: dict[str, list[int]] = field(default_factory=dict)
    refine_seconds_per_frame: float = float("nan")

    def outcome(self) -> dict[str, dict[str, list[int]]]:
        """Per bone, the frames ``flagged``, ``recovered``, ``refined`` and left ``failed``."""
        out = super().outcome()
        for bone, entry in out.items():
            entry["refined"] = self.refined_frames.get(bone, [])
        return out


def refine_steps(frames: Sequence[int], sweeps: int) -> list[tuple[str, int, int]]:
    """Return the pass's steps ``(pass, sweep, frame)`` in their fixed order."""
    order = sorted(int(k) for k in frames)
    return [("outliers", 0, k) for k in order] + [
        ("prior", s, k) for s in range(sweeps) for k in order]


class _State:
    """The poses, statuses, scores and tags of every bone and frame during the pass."""

    def __init__(self, rows: Sequence[PoseRow], bones: Sequence[str]) -> None:
        self.pose: dict[str, dict[int, np.ndarray]] = {b: {} for b in bones}
        self.status: dict[str, dict[int, str]] = {b: {} for b in bones}
        self.score: dict[str, dict[int, Any]] = {b: {} for b in bones}
        self.predictor: dict[str, dict[int, str]] = {b: {} for b in bones}
        self.tag: dict[str, dict[int, str]] = {b: {} for b in bones}
        self.flagged: dict[str, list[int]] = {b: [] for b in bones}
        self.refined: dict[str, set[int]] = {b: set() for b in bones}
        for r in rows:
            if r.bone in self.pose:
                self.pose[r.bone][r.frame] = np.asarray(r.tf_world_bone, dtype=np.float64)
                self.status[r.bone][r.frame] = str(r.extra.get("status", OK))
                self.score[r.bone][r.frame] = r.extra.get("score")
                self.predictor[r.bone][r.frame] = str(r.extra.get("predictor", ""))
        self.anchors = {b: {k: tf for k, tf in self.pose[b].items()
                            if self.status[b][k] == OK} for b in bones}
        self.reference = {}
        for b in bones:
            scores = [float(self.score[b][k]) for k in self.anchors[b]
                      if _finite(self.score[b][k])]
            self.reference[b] = float(np.median(scores)) if scores else 1.0

    def apply(self, step: Mapping[str, Any]) -> None:
        """Take a written step's poses, statuses, scores and tags."""
        k = int(step["frame"])
        for b, tf in (step.get("poses") or {}).items():
            self.pose[b][k] = np.asarray(tf, dtype=np.float64)
            self.status[b][k] = step["status"][b]
            self.score[b][k] = step["scores"].get(b)
            self.predictor[b].setdefault(k, RECOVERED)
        for b, entry in (step.get("outliers") or {}).items():
            self.flagged[b].append(k)
            if entry.get("kept") == "resolved":
                self.tag[b][k] = RECOVERED
        for b in step.get("refined") or {}:
            self.tag[b].setdefault(k, REFINED)
            self.refined[b].add(k)

    def rows(self) -> list[PoseRow]:
        """Return the poses as ``poses.csv`` rows (frame, then the bones' order)."""
        frames = sorted({k for d in self.pose.values() for k in d})
        return [PoseRow(k, b, self.pose[b][k], {
            "score": "" if self.score[b][k] is None else self.score[b][k],
            "status": self.status[b][k], "predictor": self.predictor[b].get(k, ""),
            "refine": self.tag[b].get(k, "")})
            for k in frames for b in self.pose if k in self.pose[b]]


def _finite(value: Any) -> bool:
    try:
        return bool(np.isfinite(float(value)))
    except (TypeError, ValueError):
        return False


def _tracked_result(registrar: Any, poses: Mapping[str, np.ndarray], keys: Sequence[str]
                    ) -> Any:
    """Return tracked poses as a result :func:`frame_objective` scores (``keys``' depths)."""
    bones = registrar.bones
    depth = {}
    for key in keys:
        a, _, b = key.partition("|")
        depth[key] = penetration_depth(bones[a], poses[a], bones[b], poses[b])
    return SimpleNamespace(poses=dict(poses), penetration=depth)


def _moved(a: np.ndarray, b: np.ndarray, centre: np.ndarray) -> dict[str, float]:
    mm, deg = pose_jump(a, b, centre)
    return {"moved_mm": mm, "moved_deg": deg}


class Refiner:
    """Runs the pass of the module docstring over a tracked run with a tracker's registrar.

    Parameters
    ----------
    tracker : Tracker
        The run's tracker (:class:`fluorotrack.tracking.loop.Tracker`): its registrar,
        images and status rules.
    options : RefineOptions
        The pass's settings.
    """

    def __init__(self, tracker: Any, options: RefineOptions) -> None:
        self.tracker = tracker
        self.options = options
        self.registrar = tracker.registrar
        self.names = list(tracker.bones)
        self.centres = {n: b.centroid for n, b in tracker.bones.items()}
        self._anchors: dict[str, dict[int, np.ndarray]] | None = None

    def _prepared(self, k: int) -> tuple[Any, bool]:
        """Return the frame's prepared images and whether every view passes status rule 1."""
        prepared = self.registrar.prepare(self.tracker.raw_images(k), frame=k)
        least = self.tracker.options.status.min_edge_pixels
        edges = all(np.count_nonzero(e) >= min_edge_pixels_for(least, e.shape[1])
                    for e in prepared.edges.values())
        return prepared, edges

    def _base(self, state: _State, k: int, step: tuple[str, int, int]) -> dict[str, Any]:
        return {"format": "fluorotrack-refine/1", "pass": step[0], "sweep": step[1],
                "frame": k}

    def _frame_out(self, rec: dict[str, Any], poses: Mapping[str, np.ndarray],
                   status: Mapping[str, str], scores: Mapping[str, Any]) -> dict[str, Any]:
        rec["poses"] = {b: np.asarray(tf, dtype=np.float64).tolist() for b, tf in poses.items()}
        rec["status"] = dict(status)
        rec["scores"] = {b: scores.get(b) for b in poses}
        return rec

    def anchors(self, state: _State) -> dict[str, dict[int, np.ndarray]]:
        """Return each bone's anchors: its ``ok`` frames less the outliers among them.

        The ``ok`` frame furthest from its anchors' fit (distance over the outlier
        thresholds, the larger of mm and deg) is dropped while that ratio exceeds 1, so one
        outlier does not make its neighbours outliers too. A function of the tracked poses.
        """
        opt = self.options
        out = {}
        for b in self.names:
            kept = dict(state.anchors[b])
            while len(kept) > 2:
                worst, frame = 1.0, None
                for k in sorted(kept):
                    fit = neighbour_fit({f: t for f, t in kept.items() if f != k}, k,
                                        self.centres[b], opt.refine_window)
                    mm, deg = pose_jump(kept[k], fit, self.centres[b])
                    ratio = max(mm / opt.refine_outlier_mm, deg / opt.refine_outlier_deg)
                    if ratio > worst:
                        worst, frame = ratio, k
                if frame is None:
                    break
                del kept[frame]
            out[b] = kept
        return out

    def flag(self, state: _State, k: int) -> dict[str, dict[str, Any]]:
        """Return the bones flagged in frame ``k`` with why (module docstring, 1)."""
        opt = self.options
        if self._anchors is None:
            self._anchors = self.anchors(state)
        out = {}
        for b in self.names:
            fit = neighbour_fit({f: t for f, t in self._anchors[b].items() if f != k}, k,
                                self.centres[b], opt.refine_window)
            tf = state.pose[b].get(k)
            entry: dict[str, Any] = {"from_status": state.status[b].get(k, FAILED)}
            if fit is None:
                continue
            if tf is not None:
                mm, deg = pose_jump(tf, fit, self.centres[b])
                entry.update({"distance_mm": mm, "distance_deg": deg})
                if entry["from_status"] == OK and mm <= opt.refine_outlier_mm \
                        and deg <= opt.refine_outlier_deg:
                    continue
            entry["reason"] = ("off its neighbours' fit" if entry["from_status"] == OK
                               else f"tracked {entry['from_status']}")
            entry["start"] = fit
            out[b] = entry
        return out

    def outliers_step(self, state: _State, k: int, step: tuple[str, int, int]
                      ) -> dict[str, Any]:
        """Re-solve the frame's flagged bones from their neighbours' fit; keep the better."""
        rec = self._base(state, k, step)
        flagged = self.flag(state, k)
        current = {b: state.pose[b][k] for b in self.names if k in state.pose[b]}
        if not flagged:
            return rec
        prepared, edges = self._prepared(k)
        starts = {b: flagged[b]["start"] if b in flagged else current.get(b)
                  for b in self.names}
        if not edges or any(v is None for v in starts.values()):
            rec["outliers"] = {b: {**_public(e), "kept": "tracked",
                                   "why": "no edges" if not edges else "no start"}
                               for b, e in flagged.items()}
            return rec
        res = self.registrar.register(prepared, starts, frame=k)
        new = frame_objective(self.registrar, prepared, starts, res)
        old = float("nan")
        if len(current) == len(self.names):
            old = frame_objective(self.registrar, prepared, starts,
                                  _tracked_result(self.registrar, current, list(res.penetration)))
        better = bool(np.isfinite(new) and (not np.isfinite(old) or new > old))
        away = {b: pose_jump(np.asarray(res.poses[b], dtype=np.float64), e["start"],
                             self.centres[b]) for b, e in flagged.items()}
        nearer = all(self._ratio(*away[b]) <= max(1.0, self._ratio(
            e.get("distance_mm", np.inf), e.get("distance_deg", np.inf)) if b in current
            else 1.0) for b, e in flagged.items())
        keep = better and nearer
        why = None if keep else ("a lower objective" if not better else "further from the fit")
        rec["outliers"] = {b: {**_public(e), "objective_tracked": old,
                               "objective_resolved": new,
                               "score_tracked": state.score[b].get(k),
                               "score_resolved": res.scores.get(b),
                               "resolved_distance_mm": away[b][0],
                               "resolved_distance_deg": away[b][1],
                               "kept": "resolved" if keep else "tracked",
                               **({"why": why} if why else {})}
                           for b, e in flagged.items()}
        if not keep:
            return rec
        poses = {b: np.asarray(res.poses[b], dtype=np.float64) for b in self.names}
        status = {b: state.status[b].get(k, OK) for b in self.names}
        for b in flagged:
            status[b] = self._status_of(state, b, poses[b], flagged[b]["start"],
                                        res.scores.get(b))
            rec["outliers"][b]["status"] = status[b]
        return self._frame_out(rec, poses, status, res.scores)

    def _ratio(self, mm: float, deg: float) -> float:
        """Distance from a fit over the outlier thresholds (the larger of mm and deg)."""
        return max(mm / self.options.refine_outlier_mm, deg / self.options.refine_outlier_deg)

    def _status_of(self, state: _State, b: str, tf: np.ndarray, fit: np.ndarray,
                   score: Any) -> str:
        """``ok`` for a re-solved pose near its fit with a score near the bone's reference."""
        mm, deg = pose_jump(tf, fit, self.centres[b])
        rules = self.tracker.options.status
        near = mm <= self.options.refine_outlier_mm and deg <= self.options.refine_outlier_deg
        good = _finite(score) and float(score) >= rules.low_ratio * state.reference[b]
        return OK if near and good else LOW_SCORE

    def prior_step(self, state: _State, k: int, step: tuple[str, int, int]) -> dict[str, Any]:
        """Register the frame again, pulled towards its neighbours' fit (module docstring, 2)."""
        opt = self.options
        rec = self._base(state, k, step)
        missing = [b for b in self.names if k not in state.pose[b]]
        if missing:
            rec["skipped"] = f"no pose of {', '.join(missing)}"
            return rec
        prepared, edges = self._prepared(k)
        if not edges:
            rec["skipped"] = "no edges"
            return rec
        current = {b: state.pose[b][k] for b in self.names}
        targets, weights = {}, {}
        for i, b in enumerate(self.names):
            others = {f: t for f, t in state.pose[b].items() if f != k}
            if not (min(others, default=k) < k < max(others, default=k)):
                continue  # neighbours on one side only: an extrapolation is no prior
            fit = neighbour_fit(others, k, self.centres[b], opt.refine_window)
            if fit is not None:
                targets[i], weights[i] = fit, opt.refine_weight * abs(state.reference[b])
        if not targets or opt.refine_weight == 0:
            rec["skipped"] = "no neighbours"
            return rec
        prior = PosePrior([self.centres[b] for b in self.names], targets, weights,
                          sigma_mm=opt.refine_mm, sigma_deg=opt.refine_deg)
        res = self.registrar.register(prepared, current, frame=k, prior=prior)
        poses = {b: np.asarray(res.poses[b], dtype=np.float64) for b in self.names}
        if not all(np.all(np.isfinite(tf)) for tf in poses.values()):
            rec["skipped"] = "the registration gave no finite pose"
            return rec
        rec["refined"] = {b: {**_moved(current[b], poses[b], self.centres[b]),
                              "off_fit_mm": pose_jump(poses[b], targets[i],
                                                      self.centres[b])[0],
                              "score_before": state.score[b].get(k),
                              "score_after": res.scores.get(b)}
                          for i, b in enumerate(self.names) if i in targets}
        rec["initial_objective"] = res.initial_objective
        rec["objective"] = res.objective
        status = {b: state.status[b][k] for b in self.names}
        return self._frame_out(rec, poses, status, res.scores)


def _public(entry: Mapping[str, Any]) -> dict[str, Any]:
    return {key: v for key, v in entry.items() if key != "start"}


def _summary(tracked: TrackSummary, state: _State, frames: Sequence[int], out: Path,
             seconds: float) -> RefinedSummary:
    """Return the refined run's summary: final statuses, flags of tracking and of the pass."""
    bones = list(state.pose)
    counts = {b: dict.fromkeys(STATUSES, 0) for b in bones}
    failed: dict[str, list[int]] = {b: [] for b in bones}
    for b in bones:
        for k in sorted(frames):
            status = state.status[b].get(k, FAILED) if k in state.pose[b] else FAILED
            counts[b][status] += 1
            if status == FAILED:
                failed[b].append(k)
    recovered = {b: sorted((set(tracked.recovered_frames.get(b, [])) - set(failed[b]))
                           | {k for k, t in state.tag[b].items() if t == RECOVERED})
                 for b in bones}
    return RefinedSummary(
        frames=tracked.frames, done=tracked.done, resumed=tracked.resumed,
        status_counts=counts, predictor_counts=tracked.predictor_counts,
        failed_frames=failed,
        flagged_frames={b: sorted(set(tracked.flagged_frames.get(b, []))
                                  | set(state.flagged[b])) for b in bones},
        recovered_frames=recovered, seconds_per_frame=tracked.seconds_per_frame,
        output=str(out), refined_frames={b: sorted(state.refined[b]) for b in bones},
        refine_seconds_per_frame=seconds / max(len(frames), 1))


def refine_run(
    tracker: Any,
    out_dir: str | Path,
    frames: Sequence[int],
    options: RefineOptions,
    tracked: TrackSummary,
    *,
    resume: bool = False,
    on_step: Callable[[dict[str, Any]], None] | None = None,
) -> RefinedSummary:
    """Refine the run in ``out_dir / "tracked"`` over ``frames`` (module docstring).

    Parameters
    ----------
    tracker : Tracker
        The tracker of that run.
    out_dir : path-like
        The refined run's folder (:mod:`.refine_output`).
    frames : sequence of int
        The tracked frames.
    options : RefineOptions
        The pass's settings.
    tracked : TrackSummary
        The tracking run's summary (its flagged and recovered frames are carried over).
    resume : bool
        Continue a pass in ``out_dir`` after its last whole step.
    on_step : callable, optional
        Called with each step's record once written (also each one a resume finds, with
        ``"resumed": True``).

    Returns
    -------
    RefinedSummary
    """
    out = Path(out_dir)
    state = _State(read_poses_csv(out / TRACKED_NAME / "poses.csv"), list(tracker.bones))
    steps = refine_steps(frames, options.refine_sweeps)
    settings = {"trial": str(Path(tracker.trial.path).resolve()),
                "frames": sorted(int(k) for k in frames), "refine": asdict(options),
                "registration": tracker.registrar.options.to_dict()}
    refiner = Refiner(tracker, options)
    with RefineOutput(out, settings, resume=resume) as output:
        for i, rec in enumerate(output.steps):
            if i >= len(steps) or (rec["pass"], rec["sweep"], rec["frame"]) != steps[i]:
                raise InputError(f"{output.steps_path}: line {i + 1} is not step {i + 1} of "
                                 "this pass; use --overwrite or another output folder")
            state.apply(rec)
            if on_step is not None:
                on_step({**rec, "resumed": True})
        new_steps = []
        steps_frames = sorted(int(k) for k in frames)
        for step in steps[len(output.steps):]:
            t0 = time.perf_counter()
            run = refiner.outliers_step if step[0] == "outliers" else refiner.prior_step
            rec = run(state, step[2], step)
            rec["seconds"] = time.perf_counter() - t0
            rec = output.append(rec)
            new_steps.append(rec)
            state.apply(rec)
            if on_step is not None:
                on_step(rec)
        steps_done = output.steps + new_steps
        summary = _summary(tracked, state, frames, out,
                           sum(float(r.get("seconds") or 0.0) for r in steps_done))
        final = {b: {k: (state.status[b].get(k, FAILED) if k in state.pose[b] else FAILED,
                         state.score[b].get(k) if k in state.pose[b] else None)
                     for k in steps_frames} for b in state.pose}
        output.finish(state.rows(), summary.outcome(), steps_done, final)
    return summary
