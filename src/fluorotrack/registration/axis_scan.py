"""Scan a hand-placed bone about and along its long axis before the registration.

Landmarks picked on a long bone (``register --picks``) pin its long axis well and its roll
about that axis and its position along it poorly: on a shaft the picks are near the axis,
and its ends are hard to see. On the Autoscoper wrist sample the picked first poses were
15-35 deg off in roll, and from frame 0's the registration settled in a wrong basin
(9 mm and 22 deg away, S_i 0.67 against 0.97 at the pose the beads in the bone put it).

:func:`scan_long_axis` scores, at the coarse level of the trial's similarity, each chosen
bone turned about its mesh's long axis (the principal axis of its vertices) by every
``rolls_deg`` and moved along it by every ``shifts_mm`` (the other bones held at their
starts, as the registration's neighbours), and starts the bone from the best of them. The
grid includes the start itself, so a start that scores best is kept. It costs one coarse
score per grid point (117 by default; under a second per bone on the wrist).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

#: Default rolls about the long axis (deg) and shifts along it (mm) scanned.
ROLLS_DEG = tuple(float(a) for a in range(-60, 61, 10))
SHIFTS_MM = tuple(float(s) for s in range(-8, 9, 2))


@dataclass(frozen=True)
class AxisScan:
    """What the scan chose for one bone: the roll and shift, and the scores before and after."""

    roll_deg: float
    shift_mm: float
    start_score: float
    score: float

    def to_json(self) -> dict[str, float]:
        """Plain JSON."""
        return {"roll_deg": self.roll_deg, "shift_mm": self.shift_mm,
                "start_score": self.start_score, "score": self.score}


def long_axis(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the mean of the vertices and the unit principal axis of largest spread."""
    v = np.asarray(vertices, dtype=np.float64)
    centre = v.mean(axis=0)
    _, vectors = np.linalg.eigh(np.cov((v - centre).T))
    return centre, vectors[:, -1]


def about_axis(tf_world_bone: np.ndarray, centre: np.ndarray, axis: np.ndarray,
               roll_deg: float, shift_mm: float) -> np.ndarray:
    """Return the pose turned by ``roll_deg`` about, and moved ``shift_mm`` along, a model axis."""
    R = Rotation.from_rotvec(np.radians(roll_deg) * axis).as_matrix()
    move = np.eye(4)
    move[:3, :3] = R
    move[:3, 3] = centre - R @ centre + shift_mm * axis
    return np.asarray(tf_world_bone, dtype=np.float64) @ move


def scan_long_axis(
    registrar: Any,
    prepared: Any,
    starts: Mapping[str, np.ndarray],
    bones: Sequence[str],
    *,
    rolls_deg: Sequence[float] = ROLLS_DEG,
    shifts_mm: Sequence[float] = SHIFTS_MM,
) -> tuple[dict[str, np.ndarray], dict[str, AxisScan]]:
    """Return the starts with each of ``bones`` moved to its best scanned pose.

    Parameters
    ----------
    registrar : FrameRegistrar
        Its similarity scores the poses (``similarity(..., coarse=True)``).
    prepared : PreparedFrame
        The frame, from ``registrar.prepare``.
    starts : mapping of str to (4, 4) array
        Every bone's starting pose.
    bones : sequence of str
        The bones to scan (the others keep their starts).
    rolls_deg, shifts_mm : sequences of float
        The grid; include 0 in both to keep a start that scores best.

    Returns
    -------
    dict of str to (4, 4) array
        The new starts.
    dict of str to AxisScan
        Per scanned bone, what was chosen.
    """
    names = list(registrar.bones)
    poses = [np.asarray(starts[n], dtype=np.float64) for n in names]
    similarity = registrar.similarity(prepared, poses, coarse=True)
    if hasattr(similarity, "set_context"):
        similarity.set_context(poses)
    out = {n: p for n, p in zip(names, poses, strict=True)}
    chosen: dict[str, AxisScan] = {}
    for name in bones:
        i = names.index(name)
        centre, axis = long_axis(registrar.bones[name].vertices)
        start_score = float(similarity.score(i, poses[i]))
        best = (start_score, 0.0, 0.0, poses[i])
        for roll in rolls_deg:
            for shift in shifts_mm:
                pose = about_axis(poses[i], centre, axis, roll, shift)
                score = float(similarity.score(i, pose))
                if score > best[0]:
                    best = (score, float(roll), float(shift), pose)
        out[name] = best[3]
        chosen[name] = AxisScan(best[1], best[2], start_score, best[0])
    return out, chosen
