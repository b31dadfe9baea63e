"""Re-finding a bone that a frame's status rules flagged, from several hypotheses.

When a bone of a frame is ``failed`` or ``low-score`` after registration (and the frame's
images hold edges in every view: a blank frame has nothing to re-find a bone in), the frame
is registered again from other starting poses of that bone, the other bones starting from
their registered poses. The hypotheses (:func:`hypotheses`), in this order:

- ``previous``: the bone's last good pose (no motion since);
- ``velocity``: constant velocity from its last two good frames, scaled by the gap;
- ``neighbours:NAME``: the motion of the nearest bone ``NAME`` that is ``ok`` in this frame
  and was good in the flagged bone's last good frame, applied to the flagged bone (the two
  keep their relative pose: vertebrae move together);
- ``acceleration``: constant acceleration from the last three good frames (a bone that
  speeds up or slows down).

A hypothesis within :data:`SAME_START_MM` / :data:`SAME_START_DEG` of the start already
registered (or of an earlier hypothesis) is skipped. Every result is scored by the same
objective (:func:`frame_objective`: Eq. (2), one similarity term whose ROIs are fixed by
the frame's predictions, minus each result's own penetration beyond the registration's
tolerance), and the best is kept; ties go to the result already there. The frame's record
says what was tried, each objective and what was kept (``recovery`` per bone).

In a frame where bones are **held** (:mod:`.hold`: an occluder hides them) recovery runs
with the held bones as fixed bones of every registration (:func:`register_holding`): they
are not re-found and not moved, but stay obstacles of the penetration penalty, so the
flagged bones beside them are re-found without a held bone being registered again.

Everything is deterministic, so a resumed run recovers exactly as an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fluorotrack.geometry.transforms import (
    apply_transform,
    invert_transform,
    params_to_transform,
    transform_to_params,
)
from fluorotrack.registration.result import FrameResult
from fluorotrack.tracking.predict import constant_velocity
from fluorotrack.tracking.status import pose_jump

#: Hypotheses closer than this (mm, centroid) and :data:`SAME_START_DEG` to a start already
#: registered are not registered again.
SAME_START_MM = 0.3
SAME_START_DEG = 0.3


def _as_pose(tf: Any) -> np.ndarray:
    out = np.array(tf, dtype=np.float64)
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def constant_acceleration(good: Sequence[tuple[int, np.ndarray]], frame: int,
                          centre_model: np.ndarray) -> np.ndarray | None:
    """Extrapolate the last three good poses to ``frame`` with constant acceleration.

    The velocity between the last two frames is extrapolated with the change of velocity
    between the two steps before (both as the constant-velocity step of
    :func:`~.predict.constant_velocity`): ``v(k) = v_last + (v_last - v_before)``, applied
    about the centroid. None with fewer than three good frames or unequal gaps.
    """
    if len(good) < 3:
        return None
    (f0, t0), (f1, t1), (f2, t2) = good[-3:]
    if f1 - f0 != f2 - f1 or f2 == f1 or frame - f2 != f2 - f1:
        return None
    c = np.asarray(centre_model, dtype=np.float64)
    guess_f2 = constant_velocity(t0, f0, t1, f1, f2, c)  # frame f2 at the earlier velocity
    # the change of velocity: t2 against that guess, as a rotation about the centroid and a
    # translation of it, applied again to the constant-velocity guess of ``frame``
    change = transform_to_params(t2 @ invert_transform(guess_f2), apply_transform(guess_f2, c))
    guess = constant_velocity(t1, f1, t2, f2, frame, c)
    return params_to_transform(change, apply_transform(guess, c)) @ guess


def _neighbour_hypothesis(name: str, good_frame: int, tf_good: np.ndarray,
                          histories: Mapping[str, Sequence[tuple[int, np.ndarray]]],
                          ok_now: Mapping[str, np.ndarray],
                          centres: Mapping[str, np.ndarray]) -> tuple[str, np.ndarray] | None:
    here = apply_transform(tf_good, centres[name])
    best: tuple[float, str, np.ndarray] | None = None
    for other, tf_now in ok_now.items():
        if other == name:
            continue
        then = dict(histories.get(other, ())).get(good_frame)
        if then is None:
            continue
        dist = float(np.linalg.norm(apply_transform(then, centres[other]) - here))
        if best is None or dist < best[0]:
            best = (dist, other, tf_now @ invert_transform(then) @ tf_good)
    return None if best is None else (f"neighbours:{best[1]}", _as_pose(best[2]))


def hypotheses(
    name: str,
    frame: int,
    good: Sequence[tuple[int, np.ndarray]],
    *,
    histories: Mapping[str, Sequence[tuple[int, np.ndarray]]],
    ok_now: Mapping[str, np.ndarray],
    centres: Mapping[str, np.ndarray],
    tried: Sequence[np.ndarray] = (),
) -> list[tuple[str, np.ndarray]]:
    """Return the starting poses from which a flagged bone is registered again.

    Parameters
    ----------
    name : str
        The flagged bone.
    frame : int
        This frame.
    good : sequence of (int, (4, 4) array)
        The bone's last good frames and poses, oldest first.
    histories : mapping of str to sequence of (int, (4, 4) array)
        The same for every bone.
    ok_now : mapping of str to (4, 4) array
        Registered poses of the bones that are ``ok`` in this frame.
    centres : mapping of str to (3,) array
        Centroid of each bone in model coordinates.
    tried : sequence of (4, 4) array
        Starts already registered (the prediction): hypotheses close to one are dropped.

    Returns
    -------
    list of (str, (4, 4) ndarray)
        ``(label, tf_world_bone)`` in the order of the module docstring.
    """
    if not good:
        return []
    centre = centres[name]
    f_last, tf_last = good[-1]
    out: list[tuple[str, np.ndarray]] = [("previous", _as_pose(tf_last))]
    if len(good) >= 2:
        f_before, tf_before = good[-2]
        out.append(("velocity", constant_velocity(tf_before, f_before, tf_last, f_last,
                                                  frame, centre)))
    neighbour = _neighbour_hypothesis(name, f_last, tf_last, histories, ok_now, centres)
    if neighbour is not None:
        out.append(neighbour)
    accel = constant_acceleration(good, frame, centre)
    if accel is not None:
        out.append(("acceleration", _as_pose(accel)))
    kept: list[tuple[str, np.ndarray]] = []
    seen = [np.asarray(t, dtype=np.float64) for t in tried]
    for label, tf in out:
        if not np.all(np.isfinite(tf)):
            continue
        if any(_same_start(tf, s, centre) for s in seen):
            continue
        kept.append((label, tf))
        seen.append(tf)
    return kept


def _same_start(a: np.ndarray, b: np.ndarray, centre: np.ndarray) -> bool:
    dist, angle = pose_jump(a, b, centre)
    return dist < SAME_START_MM and angle < SAME_START_DEG


def frame_objective(registrar: Any, prepared: Any, roi_poses: Mapping[str, np.ndarray],
                    result: FrameResult) -> float:
    """Return Eq. (2) of a registration result with the similarity's ROIs fixed by ``roi_poses``.

    The sum of the bones' ``S_i`` at the result's poses (one similarity term for every
    result compared in a frame) minus ``2 mu`` times each penetration depth beyond the
    registration's ``penalty_tolerance_mm`` (as its penalty; none when the penalty is off).
    NaN when a pose is missing or not finite.
    """
    names = list(registrar.bones)
    if any(n not in result.poses or not np.all(np.isfinite(result.poses[n])) for n in names):
        return float("nan")
    sim = registrar.similarity(prepared, [np.asarray(roi_poses[n], np.float64) for n in names])
    opt = registrar.options
    mu = opt.mu if opt.use_penalty else 0.0
    tolerance = float(opt.penalty_tolerance_mm)
    total = sum(float(sim.score(i, _as_pose(result.poses[n]))) for i, n in enumerate(names))
    excess = sum(max(0.0, float(v) - tolerance) for v in result.penetration.values())
    return total - 2.0 * mu * excess


def register_holding(registrar: Any, prepared: Any, starts: Mapping[str, np.ndarray],
                     held: tuple[str, ...], *, frame: int) -> FrameResult:
    """Register the bones not in ``held`` from ``starts``; the held ones fixed at their starts.

    One registration of every bone with ``held`` as its fixed bones
    (:meth:`~fluorotrack.registration.solve.FrameRegistrar.register`, ``fixed``): the held
    bones stay obstacles of the penetration penalty (and, with the ``drr`` similarity, are
    rendered in the others' context), so a free neighbour cannot turn into a held bone's
    place. Their ``bone_status`` is ``lost``. With no held bone, a plain registration.
    """
    if not held:
        return registrar.register(prepared, starts, frame=frame)
    result = registrar.register(prepared, starts, frame=frame, fixed=held)
    result.bone_status = {n: "lost" if n in held else s for n, s in result.bone_status.items()}
    return result


def _or_minus_inf(value: float) -> float:
    return float(value) if np.isfinite(value) else float("-inf")


def _finite(poses: Sequence[Any]) -> list[np.ndarray]:
    return [np.asarray(p, np.float64) for p in poses
            if p is not None and np.all(np.isfinite(p))]


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


@dataclass
class TrackedFrame:
    """One frame being tracked: its prepared images, predictions and registration.

    Attributes
    ----------
    k : int
        Frame index.
    prepared : PreparedFrame
        The registrar's prepared frame.
    edge_pixels : dict of str to int
        Edge pixels per camera.
    predicted : dict of str to (4, 4) array
        Each bone's start (its prediction, or the recovery hypothesis kept).
    predictor : dict of str to str
        Each bone's predictor label (``recovered`` once a hypothesis was kept).
    result : FrameResult
        The registration kept.
    support : dict of str to float
        Contour support per bone at the kept result (filled by the status pass).
    """

    k: int
    prepared: Any
    edge_pixels: dict[str, int]
    predicted: dict[str, np.ndarray]
    predictor: dict[str, str]
    result: FrameResult
    support: dict[str, float] = field(default_factory=dict)

    def start_of(self, name: str) -> np.ndarray:
        """Return a bone's start for registering the frame again: its result, else its start."""
        finite = _finite([self.result.poses.get(name)])
        return _as_pose(finite[0]) if finite else self.predicted[name]


Verdicts = dict[str, tuple[Any, "np.ndarray | None", float]]


def recover_frame(
    registrar: Any,
    frame: TrackedFrame,
    goods: Mapping[str, Sequence[tuple[int, np.ndarray]]],
    verdicts: Verdicts,
    recovery: dict[str, dict[str, Any]],
    *,
    classify_frame: Callable[[TrackedFrame], Verdicts],
    statuses: Sequence[str],
    returning: Sequence[str] = (),
    held: Sequence[str] = (),
) -> Verdicts:
    """Register a frame's flagged bones again from the hypotheses; keep the best result.

    Parameters
    ----------
    registrar : FrameRegistrar
        The run's registrar.
    frame : TrackedFrame
        Updated in place (result, starts, predictors) when a hypothesis wins.
    goods : mapping of str to sequence of (int, (4, 4) array)
        Each bone's last good frames, oldest first.
    verdicts : dict
        ``{bone: (BoneStatus, pose or None, score)}`` of the frame's status pass.
    recovery : dict
        Filled per flagged bone: ``from_status``, ``from_reason``, ``objectives`` (of the
        result already there, ``registered``, and of every hypothesis), ``kept`` and the
        final ``status``.
    classify_frame : callable
        Applies the status rules to ``frame`` (after a hypothesis won).
    statuses : sequence of str
        Statuses that start a recovery.
    returning : sequence of str
        Bones whose last good frame is not the frame before (they were failed or held
        since): for them ``low-score`` starts a recovery too.
    held : sequence of str
        Bones held in this frame (:mod:`.hold`): not re-found, fixed at their poses in
        every registration (:func:`register_holding`); ``classify_frame`` must keep their
        verdicts (failed, held).

    Returns
    -------
    dict
        The verdicts of the result kept.
    """
    centres = {n: b.centroid for n, b in registrar.bones.items()}
    roi = dict(frame.predicted)  # one similarity term for every result compared
    objective: float | None = None
    fixed = tuple(n for n in registrar.bones if n in held)
    for name in registrar.bones:
        if name in fixed:
            continue
        first = verdicts[name][0]
        starts_recovery = first.status in statuses or (
            name in returning and first.status == "low-score")
        if not starts_recovery or not goods[name]:
            continue
        if objective is None:
            objective = _or_minus_inf(frame_objective(registrar, frame.prepared, roi,
                                                      frame.result))
        ok_now = {n: v[1] for n, v in verdicts.items() if v[0].status == "ok"}
        starts = hypotheses(name, frame.k, goods[name], histories=goods, ok_now=ok_now,
                            centres=centres,
                            tried=[frame.predicted[name], *_finite([frame.result.poses.get(name)])])
        tried = {"registered": objective}
        best: tuple[str, FrameResult | None, np.ndarray | None] = ("registered", None, None)
        for label, tf in starts:
            init = {n: tf if n == name else frame.start_of(n) for n in registrar.bones}
            res = register_holding(registrar, frame.prepared, init, fixed, frame=frame.k)
            tried[label] = _or_minus_inf(frame_objective(registrar, frame.prepared, roi, res))
            if tried[label] > objective:
                objective, best = tried[label], (label, res, tf)
        label, res, tf = best
        if res is not None and tf is not None:
            frame.result = res
            frame.predicted = {**frame.predicted, name: tf}
            frame.predictor[name] = "recovered"
            verdicts = classify_frame(frame)
        recovery[name] = {"from_status": first.status, "from_reason": first.reason,
                          "objectives": {k: _finite_or_none(v) for k, v in tried.items()},
                          "kept": label, "status": verdicts[name][0].status}
    return verdicts
