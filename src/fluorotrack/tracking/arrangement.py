"""The arrangement rule: a bone whose distance to its neighbours changed is not ``ok``.

Neighbouring bones of a joint chain (vertebrae, carpals) keep the distance between their
centroids: they articulate. A registration that put a bone on the wrong vertebra or in a
wrong place after an occlusion can score near its reference there (the planted trial of
``docs/tracking.md``: L1 came back ``ok`` 44-59 mm off after its occluder), and the
pose-jump rule allows ``max_translation_mm`` per frame of the gap since the bone's last good
frame. This rule compares, after the other rules, the centroid distance of every two bones
of the frame (those not ``failed``) with the same distance in the last frame where both were ``ok``
(:func:`update_pairs`, kept per pair). Pairs whose distance changed by more than
``StatusRules.max_arrangement_mm`` are broken; the bone in the most broken pairs (on a
tie, whose distances changed most in sum) is blamed and left out, and so on while a broken
pair is left (:func:`blamed`; all the tied bones when that ties too: two bones alone
cannot tell which one moved). So a bone moved away from the chain is
blamed, not the neighbours it left, even when it stayed at its distance from one of them.
A blamed bone is ``low-score`` (:func:`check_arrangement`), which makes recovery re-find it
when it returns after failed frames (``tracking.recovery``).

A pair with no common ``ok`` frame is not compared. Bones whose centroid distance changes
with the motion (a knee's femur and tibia flexing) need a larger ``max_arrangement_mm``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fluorotrack.geometry.transforms import apply_transform
from fluorotrack.tracking.status import FAILED, LOW_SCORE, BoneStatus


def centroids_of(bones: Mapping[str, Any],
                 poses: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """World centroid of each bone of ``poses``."""
    return {n: apply_transform(np.asarray(tf, np.float64), bones[n].centroid)
            for n, tf in poses.items()}


def update_pairs(pairs: Mapping[str, dict[str, tuple[int, float]]], frame: int,
                 centres: Mapping[str, np.ndarray]) -> None:
    """Record the distance of every two bones ``ok`` in ``frame`` (``centres``: theirs).

    ``pairs[a][b]`` becomes ``(frame, distance)``: the reference of the pair.
    """
    names = sorted(centres)
    for a in names:
        for b in names:
            if a != b:
                pairs[a][b] = (int(frame), float(np.linalg.norm(centres[a] - centres[b])))


def pair_changes(centres: Mapping[str, np.ndarray],
                 pairs: Mapping[str, Mapping[str, tuple[int, float]]]
                 ) -> dict[tuple[str, str], tuple[float, float, int]]:
    """Return how the distance of every two bones of ``centres`` changed since both were ok.

    ``{(a, b): (change mm, reference distance mm, reference frame)}``, ``a < b``; pairs
    without a reference are left out.
    """
    out = {}
    names = sorted(centres)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            ref = pairs.get(a, {}).get(b)
            if ref is not None:
                change = abs(float(np.linalg.norm(centres[a] - centres[b])) - ref[1])
                out[(a, b)] = (change, ref[1], ref[0])
    return out


def blamed(centres: Mapping[str, np.ndarray],
           pairs: Mapping[str, Mapping[str, tuple[int, float]]],
           limit_mm: float) -> dict[str, list[str]]:
    """Return the bones that break the arrangement, each with its broken pairs (module doc).

    While a pair of the bones left changed by more than ``limit_mm``, the bone in the most
    such pairs is blamed and left out; on a tie, the one whose distances changed most in
    sum over all its pairs; all of them when that ties too (two bones alone cannot tell
    which one moved).
    """
    left = dict(centres)
    out: dict[str, list[str]] = {}
    while True:
        changes = pair_changes(left, pairs)
        broken = {p: c for p, c in changes.items() if c[0] > limit_mm}
        if not broken:
            return out
        rank: dict[str, tuple[int, float]] = {}
        for (a, b), (change, _, _) in changes.items():
            for name in (a, b):
                count, total = rank.get(name, (0, 0.0))
                rank[name] = (count + ((a, b) in broken), total + change)
        worst = max(rank.values())
        for name in sorted(n for n, r in rank.items()
                           if r[0] == worst[0] and abs(r[1] - worst[1]) <= 1e-9):
            out[name] = [
                f"{b if a == name else a} {c:.1f} mm (from {d:.1f} in frame {f})"
                for (a, b), (c, d, f) in sorted(broken.items()) if name in (a, b)]
            del left[name]


def check_arrangement(verdicts: dict[str, tuple[BoneStatus, Any, float]],
                      bones: Mapping[str, Any],
                      pairs: Mapping[str, Mapping[str, tuple[int, float]]],
                      limit_mm: float) -> dict[str, tuple[BoneStatus, Any, float]]:
    """Apply the arrangement rule to a frame's verdicts; return them (``low-score`` added).

    ``verdicts``: ``{bone: (BoneStatus, pose or None, score)}`` of the other rules; every
    bone not ``failed`` takes part (:func:`blamed`). A blamed bone already ``low-score``
    gets the reason added.
    """
    poses = {n: v[1] for n, v in verdicts.items() if v[0].status != FAILED and v[1] is not None}
    out = dict(verdicts)
    for name, parts in blamed(centroids_of(bones, poses), pairs, limit_mm).items():
        verdict, tf, score = verdicts[name]
        reason = (f"arrangement: centroid distance to {', '.join(parts)} changed by more "
                  f"than {limit_mm:g} mm")
        joined = f"{verdict.reason}; {reason}" if verdict.reason else reason
        out[name] = (BoneStatus(LOW_SCORE, joined), tf, score)
    return out
