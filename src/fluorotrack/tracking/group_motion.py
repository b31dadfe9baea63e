"""Large motion: the bones found together near their last poses, in a range set by their motion.

On ``spine4-fast`` (6-10 mm and 5-8 deg per frame, a random walk: each step's direction is
drawn anew) constant velocity predicts worse than standing still: from the true poses of
frames ``k - 2`` and ``k - 1`` its guess is 14-22 mm off in frames 2-4, where the last pose
is one step (6-10 mm) off (``docs/tracking.md``, *Large motion*). No predictor from past
poses alone follows such a motion; the images must be searched, over a range that covers
both the last pose and the constant-velocity guess.

:func:`group_frame` does that in a frame where the **measured motion** is large (the
largest last good step of any bone above ``group_min_mm`` per frame, or no bone with two
good frames yet): the bones' last good poses are handed, as one group in their current
arrangement, to a search (``search``, :func:`fluorotrack.initialization.near.search_near`
given by :mod:`fluorotrack.pipeline.track`: tracking does not import the initialisation,
its peer layer) that runs coarse to fine: orientations in a cone about the last
orientation, every 2-D shift of the group's coarse rendering scored in both views and
triangulated, the group centre kept within the range of the last one, Nelder-Mead of the
group at the coarse and the fine scale, then of each bone. The range is ``group_factor``
x the largest measured step per frame x the frame gap, at least ``group_first_mm``; the
cone ``group_factor`` x the largest measured turn x the gap, at least ``group_min_deg``.
A bone whose last good frame was only ``low-score`` enters the group where its nearest
``ok`` neighbour puts it (:func:`arranged_poses`): its own suspect pose would carry the
group's arrangement, and so itself, off.

The frame is then registered from the found poses (predictor ``group``); only where the
search found nothing within the range does it start from the plain guesses (constant
velocity, or the last pose). The found poses are not compared with the plain guesses by the
objective (Eq. 2): on ``spine4-fast`` at binning 8 (frame 1) the registration from the plain
guesses reached a higher objective (1.387 against 1.361, ROIs fixed by the found poses)
and ended three bones ``low-score`` and L2 ``failed``. Templates are not used in such a
frame (they are cut for small motion). The found poses are the frame's predictions, so the
status rules and the hold gate judge the registration against them, not against a far-off
constant-velocity guess.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fluorotrack.geometry.transforms import invert_transform
from fluorotrack.tracking.predict import constant_velocity
from fluorotrack.tracking.status import pose_jump

#: ``search(registrar, raw_images, poses, radius_mm=, cone_deg=)`` returns an object with
#: ``poses`` (bone to (4, 4) array), ``score`` and ``record`` (a plain dict).
GroupSearch = Callable[..., Any]

#: Widest cone searched, deg (a wider one is no longer a tracking step).
MAX_CONE_DEG = 45.0


@dataclass(frozen=True)
class GroupOptions:
    """Settings of the group search (``[tracking]`` keys of the same names).

    Attributes
    ----------
    group : bool
        Search the bones together where the measured motion is large.
    group_min_mm : float
        Measured step per frame (the largest bone's last good step) above which it runs.
    group_first_mm : float
        Smallest range of the group centre, mm (the range with no measured motion yet).
    group_factor : float
        Range and cone: this many times the largest measured step and turn per frame, times
        the frame gap.
    group_min_deg : float
        Smallest cone of orientations, deg.
    """

    group: bool = False
    group_min_mm: float = 3.0
    group_first_mm: float = 15.0
    group_factor: float = 2.0
    group_min_deg: float = 15.0

    def __post_init__(self) -> None:
        if not isinstance(self.group, bool):
            raise ValueError(f"group must be true or false, got {self.group!r}")
        for name in ("group_min_mm", "group_first_mm", "group_factor", "group_min_deg"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")


def measured_motion(goods: Mapping[str, Sequence[tuple[int, np.ndarray]]],
                    centres: Mapping[str, np.ndarray]) -> tuple[float, float] | None:
    """Return the largest last good step per frame over the bones: (mm, deg); None: none known.

    A bone's step is between its last two good frames, divided by their frame gap.
    """
    steps = []
    for name, good in goods.items():
        if len(good) < 2:
            continue
        (f0, tf0), (f1, tf1) = good[-2], good[-1]
        gap = max(abs(f1 - f0), 1)
        d, a = pose_jump(tf0, tf1, centres[name])
        steps.append((d / gap, a / gap))
    if not steps:
        return None
    return max(s[0] for s in steps), max(s[1] for s in steps)


def search_range(motion: tuple[float, float] | None, gap: int, options: GroupOptions
                 ) -> tuple[float, float] | None:
    """Return (range mm, cone deg) of a frame ``gap`` frames on; None: motion small, no search."""
    if motion is not None and motion[0] <= options.group_min_mm:
        return None
    step_mm, step_deg = motion if motion is not None else (0.0, 0.0)
    radius = max(options.group_first_mm, options.group_factor * step_mm * gap)
    cone = min(max(options.group_min_deg, options.group_factor * step_deg * gap), MAX_CONE_DEG)
    return radius, cone


def plain_guess(good: Sequence[tuple[int, np.ndarray]], frame: int, centre: np.ndarray
                ) -> tuple[np.ndarray, str]:
    """Constant velocity from the last two good frames, else the last good pose."""
    if len(good) >= 2:
        (f0, tf0), (f1, tf1) = good[-2], good[-1]
        return constant_velocity(tf0, f0, tf1, f1, frame, centre), "velocity"
    return np.asarray(good[-1][1], dtype=np.float64), "previous"


def arranged_poses(goods: Mapping[str, Sequence[tuple[int, np.ndarray]]],
                   pairs: Mapping[str, Mapping[str, tuple[int, float]]]
                   ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Return each seen bone's last good pose, a bone not ``ok`` there placed by a neighbour.

    A bone whose last good frame was not ``ok`` (``low-score``: no arrangement reference of
    that frame in ``pairs``) takes the pose it had relative to its nearest neighbour that
    was ``ok`` in its own last good frame, in the last frame where both were ``ok``
    (``pairs``, :mod:`.arrangement`), applied to that neighbour's last pose: a suspect pose
    would carry the group's arrangement off. Returns the poses and ``{bone: neighbour}`` of
    the bones so placed.
    """
    last = {n: g[-1] for n, g in goods.items() if g}

    def was_ok(name: str) -> bool:
        return any(f == last[name][0] for f, _ in pairs.get(name, {}).values())

    out = {n: np.asarray(tf, dtype=np.float64) for n, (_, tf) in last.items()}
    placed: dict[str, str] = {}
    for name in last:
        if was_ok(name):
            continue
        best = None
        for other, (ref, dist) in pairs.get(name, {}).items():
            if other not in last or not was_ok(other):
                continue
            mine, theirs = dict(goods[name]).get(ref), dict(goods[other]).get(ref)
            if mine is not None and theirs is not None and (best is None or dist < best[0]):
                best = (dist, other, np.asarray(theirs), np.asarray(mine))
        if best is not None:
            _, other, theirs, mine = best
            out[name] = out[other] @ invert_transform(theirs) @ mine
            out[name][3] = [0.0, 0.0, 0.0, 1.0]
            placed[name] = other
    return out, placed


def group_frame(registrar: Any, search: GroupSearch | None, options: GroupOptions,
                k: int, goods: Mapping[str, Sequence[tuple[int, np.ndarray]]],
                start: Mapping[str, np.ndarray], raw: Mapping[str, np.ndarray], prepared: Any,
                pairs: Mapping[str, Mapping[str, tuple[int, float]]] | None = None,
                ) -> tuple[dict[str, np.ndarray], dict[str, str], dict[str, dict[str, Any]],
                           Any] | None:
    """Predict and register frame ``k`` by the group search; None where it does not run.

    Parameters
    ----------
    registrar : FrameRegistrar
        The tracker's registrar.
    search : GroupSearch or None
        The search; None (or ``options.group`` false): nothing runs.
    options : GroupOptions
    k : int
        The frame.
    goods : mapping of str to sequence of (int, (4, 4) array)
        Each bone's last good frames, oldest first.
    start : mapping of str to (4, 4) array
        The run's starting poses (a bone not seen yet is searched from there).
    raw : mapping of str to (H, W) array
        The frame's raw images.
    prepared : PreparedFrame
        ``registrar.prepare(raw)``.
    pairs : mapping, optional
        Each bone's arrangement references (:mod:`.arrangement`): a bone whose last good
        frame was not ``ok`` enters the group placed by a neighbour (:func:`arranged_poses`).

    Returns
    -------
    (predicted, predictor, info, result) or None
        The predictions and their labels per bone, each bone's prediction record
        (``group``: the search's record, range and cone; ``reason`` when the search found
        nothing) and the registration.
    """
    if search is None or not options.group or not any(goods.values()):
        return None
    names = list(registrar.bones)
    centres = {n: registrar.bones[n].centroid for n in names}
    gap = min((abs(k - g[-1][0]) for g in goods.values() if g), default=1)
    ranged = search_range(measured_motion(goods, centres), gap, options)
    if ranged is None:
        return None
    radius, cone = ranged
    arranged, placed = arranged_poses(goods, pairs or {})
    last = {n: arranged.get(n, np.asarray(start[n], np.float64)) for n in names}
    found = search(registrar, raw, last, radius_mm=radius, cone_deg=cone)
    record = {**found.record, "radius_mm": radius, "cone_deg": cone,
              **({"placed_by": placed} if placed else {})}
    if not np.isfinite(found.score):  # nothing within the range: the plain guesses
        plain, labels = {}, {}
        for n in names:
            plain[n], labels[n] = (plain_guess(goods[n], k, centres[n]) if goods[n]
                                   else (last[n], "initial"))
        info = {n: {"group": record, "reason": "the group search found nothing"} for n in names}
        return plain, labels, info, registrar.register(prepared, plain, frame=k)
    return (dict(found.poses), dict.fromkeys(names, "group"),
            {n: {"group": record} for n in names},
            registrar.register(prepared, found.poses, frame=k))
