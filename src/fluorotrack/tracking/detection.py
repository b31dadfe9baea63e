"""Measuring the status rules: their verdicts on given (planted) poses and images.

A tracking run flags a bone (``failed`` or ``low-score``, :mod:`.status`) from its
registered pose. To measure how often the rules catch a failure, and how often they flag a
good pose, :func:`planted_statuses` applies the same rules, through the tracker's own status
pass, to poses and images given by the caller (a bone displaced, a blank or occluded view, a
pose outside a view) without optimising: :func:`evaluate_poses` builds the registration
result that a registration ending at those poses would report (scores ``S_i`` with the
similarity's ROIs fixed by the prediction, geometry flags, penetration depths).
``benchmarks/bench_detect.py`` plants the failures and writes the table of
``docs/tracking.md``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fluorotrack.models.sdf import penetration_depth
from fluorotrack.registration.result import FrameResult
from fluorotrack.registration.sanity import check_geometry, result_problems
from fluorotrack.tracking.arrangement import centroids_of, update_pairs
from fluorotrack.tracking.predict import constant_velocity
from fluorotrack.tracking.recovery import TrackedFrame
from fluorotrack.tracking.status import BoneStatus


def evaluate_poses(registrar: Any, prepared: Any, poses: Mapping[str, np.ndarray],
                   roi_poses: Mapping[str, np.ndarray], *, frame: int = 0) -> FrameResult:
    """Return the registration result a frame would have at ``poses`` (no optimisation).

    Parameters
    ----------
    registrar : FrameRegistrar
        The run's registrar.
    prepared : PreparedFrame
        The frame (:meth:`~fluorotrack.registration.solve.FrameRegistrar.prepare`).
    poses : mapping of str to (4, 4) array
        The poses to score, every bone.
    roi_poses : mapping of str to (4, 4) array
        The poses that fix the similarity's ROIs (a registration's starting poses).
    frame : int, optional
        Frame index, for the geometry flags.

    Returns
    -------
    FrameResult
        Scores, per-camera scores, penetration of every pair, geometry flags; zero
        iterations.
    """
    names = list(registrar.bones)
    tfs = [np.asarray(poses[n], dtype=np.float64) for n in names]
    starts = [np.asarray(roi_poses[n], dtype=np.float64) for n in names]
    sim = registrar.similarity(prepared, starts)
    cam_scores = {n: sim.camera_scores(i, tfs[i]) for i, n in enumerate(names)}
    before = check_geometry(registrar.cameras, registrar.bones, dict(zip(names, starts,
                                                                         strict=True)))
    problems, unmeasurable = result_problems(before, registrar.cameras, registrar.bones,
                                             dict(zip(names, tfs, strict=True)), frame=frame)
    penetration = {
        f"{names[a]}|{names[b]}": float(penetration_depth(registrar.bones[names[a]], tfs[a],
                                                          registrar.bones[names[b]], tfs[b]))
        for a, b in itertools.combinations(range(len(names)), 2)
    }
    return FrameResult(
        frame=int(frame), poses=dict(zip(names, tfs, strict=True)),
        scores={n: float(sum(cam_scores[n].values())) for n in names},
        objective=float("nan"), penetration=penetration, iterations=0, evaluations=1,
        seconds=0.0, converged=True, message="evaluated at given poses",
        camera_scores=cam_scores, problems=problems, unmeasurable=unmeasurable,
    )


def planted_statuses(
    tracker: Any,
    frame: int,
    raw: Mapping[str, np.ndarray],
    poses: Mapping[str, np.ndarray],
    good: Mapping[str, Sequence[tuple[int, np.ndarray]]],
    reference: Mapping[str, tuple[Sequence[float], Sequence[float]]],
) -> tuple[dict[str, BoneStatus], dict[str, float], dict[str, float]]:
    """Return the status, score and contour support of every bone at the given poses.

    Parameters
    ----------
    tracker : Tracker
        The tracker whose rules are measured (:class:`fluorotrack.tracking.loop.Tracker`).
    frame : int
        Frame index.
    raw : mapping of str to (H, W) array
        The frame's raw images per camera (planted: blank, occluded, ...).
    poses : mapping of str to (4, 4) array
        The poses to judge (planted: displaced, outside a view, ...).
    good : mapping of str to sequence of (int, (4, 4) array)
        Each bone's earlier good frames, oldest first: the last two give the prediction
        (the correction rules and the similarity's ROIs), the last one the jump rule; the
        last frame two bones share, their arrangement reference (``ok`` there). With
        fewer than two, the bone is judged as a run's first frame (its start: ``poses``).
    reference : mapping of str to (scores, supports)
        Each bone's scores and contour supports of its first ``ok`` frames (the ratio
        rules' references).

    Returns
    -------
    statuses : dict of str to BoneStatus
    scores, supports : dict of str to float
        ``S_i`` and contour support per bone (what a run's references are made of).
    """
    from fluorotrack.tracking.loop import _BoneState

    prepared = tracker.registrar.prepare(raw)
    edge_pixels = {c: int(np.count_nonzero(e)) for c, e in prepared.edges.items()}
    state = {n: _BoneState(good=list(good[n]), history=list(reference[n][0]),
                           support=list(reference[n][1])) for n in tracker.bones}
    # the arrangement rule's references: each pair at its last common good frame
    frames = sorted({f for n in tracker.bones for f, _ in good[n]})
    for f in frames:
        at = {n: tf for n in tracker.bones for g, tf in good[n] if g == f}
        update_pairs({n: st.pairs for n, st in state.items()}, f,
                     centroids_of(tracker.bones, at))
    predicted, predictor = {}, {}
    for n, st in state.items():
        if len(st.good) < 2:
            predicted[n], predictor[n] = np.asarray(poses[n], np.float64), "initial"
            continue
        (f0, t0), (f1, t1) = st.good[-2:]
        predicted[n] = constant_velocity(t0, f0, t1, f1, frame, tracker.bones[n].centroid)
        predictor[n] = "velocity"
    result = evaluate_poses(tracker.registrar, prepared, poses, predicted, frame=frame)
    tracked = TrackedFrame(frame, prepared, edge_pixels, predicted, predictor, result)
    verdicts = tracker.classify_frame(tracked, state)
    return ({n: v[0] for n, v in verdicts.items()}, {n: v[2] for n, v in verdicts.items()},
            dict(tracked.support))
