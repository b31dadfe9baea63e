"""The search's last choice: every distinct start registered, the best objective kept.

The group search ends with a group pose and, from it, each bone refined alone by the
path-length score (:func:`~.search.refine_bones`). That per-bone step can move a bone off
a right group pose: on spine4-static-real (binning 2, frame 0, a start 2 mm / 2 deg from
the truth) the group pose chosen by ``drr`` was 0.5 mm / 0.9 deg from the truth, the
per-bone step moved T11 15.7 mm (its region holds the rib heads), and the registration
from there ended 17.9 mm off with ``I`` = 2.11, where the registration from the group
pose itself ended at the truth's optimum with ``I`` = 3.93. And where the caller has a
start of its own (a pose a few mm off), the registration from it, the local path, may be
right where the search is not.

So the registration (:meth:`fluorotrack.registration.solve.FrameRegistrar.register`) is
run from each distinct start, the search's per-bone poses, the group pose alone and the
caller's start, and the result with the highest objective ``I`` (Eq. 2, the one the
registration itself maximises, penalty included) is kept: one objective, the local path's,
decides between them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fluorotrack.errors import InputError

#: Two starts whose every bone lies within this distance (mm) and angle (deg) of the
#: other's are one start (registered once).
SAME_MM = 0.01
SAME_DEG = 0.01


def _same(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    for name, tf in a.items():
        other = np.asarray(b[name], dtype=np.float64)
        if np.linalg.norm(np.asarray(tf)[:3, 3] - other[:3, 3]) > SAME_MM:
            return False
        cos = (np.trace(np.asarray(tf)[:3, :3].T @ other[:3, :3]) - 1.0) / 2.0
        if np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) > SAME_DEG:
            return False
    return True


def distinct_starts(named: Sequence[tuple[str, Mapping[str, np.ndarray] | None]]
                    ) -> list[tuple[str, dict[str, np.ndarray]]]:
    """Drop the missing starts (None) and those equal to an earlier one, keeping the order."""
    out: list[tuple[str, dict[str, np.ndarray]]] = []
    for name, poses in named:
        if poses is not None and not any(_same(poses, p) for _, p in out):
            out.append((name, dict(poses)))
    return out


def register_best(registrar: Any, prepared: Any,
                  starts: Sequence[tuple[str, Mapping[str, np.ndarray]]], *, frame: int
                  ) -> tuple[Any, dict[str, Any]]:
    """Register from each start; return the result with the highest objective and a record.

    Parameters
    ----------
    registrar : FrameRegistrar
    prepared : PreparedFrame
        From ``registrar.prepare``.
    starts : sequence of (str, mapping of str to (4, 4) array)
        Named starts, every bone's ``tf_world_bone`` in each; the first wins ties.
    frame : int

    Returns
    -------
    result : FrameResult
        The registration whose ``objective`` is highest.
    record : dict
        ``starts``: each start's name -> its registration's objective (None where the
        registration refused the start: a bone outside every view); ``chosen``: the name
        kept.

    Raises
    ------
    InputError
        When the registration refused every start (the first refusal).
    """
    if not starts:
        raise ValueError("register_best: no start")
    objectives: dict[str, float | None] = {}
    best: tuple[str, Any] | None = None
    refusal: InputError | None = None
    for name, poses in starts:
        try:
            res = registrar.register(prepared, poses, frame=frame)
        except InputError as exc:
            objectives[name] = None
            refusal = refusal or exc
            continue
        objectives[name] = float(res.objective)
        if best is None or res.objective > best[1].objective:
            best = (name, res)
    if best is None:
        assert refusal is not None
        raise refusal
    return best[1], {"starts": objectives, "chosen": best[0]}
