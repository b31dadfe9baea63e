"""Holding a bone whose score collapsed at its prediction, so it cannot push its neighbours.

An occluded bone (an opaque object in the beam, a bone hidden behind implant hardware)
has no image evidence: its score ``S_i`` collapses wherever it is put, and the
registration moves it wherever the penalty and the noise take it. Registered together
with its neighbours, it then drags them: on the planted trial of ``bench_detect`` an
opaque box over L1 in both views left T12 and L1 20-30 mm off and T11 7.8 mm off
(``docs/tracking.md``), because the penetration penalty of the wandering bone dominates the
frame's objective.

:func:`hold_collapsed` therefore, after the frame's registration and status pass and
before recovery, looks at the bones made ``failed`` by the score rules (``S_i`` below
``min_score`` or ``fail_ratio`` times its reference) or by the pose-jump rule (the
registration ran away with it); one whose score **at its prediction** is also below
``fail_ratio`` times its reference has nothing to be registered on (a bone lost by a bad
prediction scores well somewhere near it and is left to recovery). It must also show an
occluder: its pixels at its last good pose, moved with its prediction, no longer look as
before (:func:`image_correlation` below ``[tracking] hold_max_correlation``); a bone whose
score collapsed in a hard frame, in view and textured as before, is left to recovery
(holding such bones made a neighbour registered beside them end 10 mm off in the viewer's
backward-track test). The lowest such ratio first, it is fixed at its prediction and the
other bones are registered again, from their predictions, with it as a **fixed bone** of
the registration (:func:`register_holding`): not optimised, but an obstacle of the
penetration penalty, so a neighbour cannot turn into
its place (which it did while held bones were left out of the registration: on the planted
trial T11 turned 33 deg into the held T12's place). The status rules are applied again; while
another bone qualifies it is held too, as long as one bone stays free. A held bone stays
``failed`` (no row in ``poses.csv``; the next frames predict it from its last good
frames, scaled by the gap, and re-find it when it shows again: recovery's hypotheses for a
returning bone); its reason says it was held. Recovery runs in a frame with a held bone
with the held bones fixed (:func:`~.recovery.recover_frame`, ``held``). A **returning**
bone (failed or held in the frame before) is not held before recovery: its prediction,
from older frames, may be what is off, so recovery's hypotheses are tried first and it is
held after them if it still qualifies.

Everything is deterministic, so a resumed run holds exactly as an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from fluorotrack.geometry.transforms import apply_transform
from fluorotrack.tracking.landmarks import silhouette_mask
from fluorotrack.tracking.recovery import TrackedFrame, Verdicts, register_holding
from fluorotrack.tracking.status import FAILED, BoneStatus

#: Search range of :func:`image_correlation` beyond the predicted box, as a fraction of its
#: smaller side.
SEARCH_FRACTION = 0.1

#: Prefix of the reason of a held bone.
HELD_REASON = "held at its prediction"


def collapsed(verdicts: Verdicts, held: Mapping[str, str]) -> list[str]:
    """Bones not held yet whose status is ``failed`` by the score or the pose-jump rules.

    Their reasons start with ``"score "`` (``min_score``, ``fail_ratio``) or ``"pose jump"``
    (the registration ran away, :func:`~.status.classify`); other failures (no edges, no
    finite pose) are not a bone's collapse.
    """
    return [n for n, (v, _, _) in verdicts.items()
            if n not in held and v.status == FAILED
            and v.reason.startswith(("score ", "pose jump"))]


def image_correlation(bone: Any, cameras: Mapping[str, Any],
                      last: tuple[Mapping[str, np.ndarray], np.ndarray],
                      now: tuple[Mapping[str, np.ndarray], np.ndarray],
                      *, search: float = SEARCH_FRACTION) -> float:
    """Return the lowest over the views of how well a bone's last good patch is found now.

    Per view: the pixels of the bone's silhouette at its last good pose, in the image of
    that frame, are searched for in this frame's image (``cv2.matchTemplate``,
    ``TM_CCOEFF_NORMED`` over the silhouette's pixels only: the Pearson correlation),
    around where the projected motion of its centroid (last good pose to this frame's pose)
    takes them and up to ``search`` times the smaller side of the silhouette's box further
    each way (the prediction may be off by that much); the best correlation. A flat
    search window now (an opaque object in the beam: standard deviation below 1 % of the
    patch's) or one that left the view counts 0; a view where the bone showed no texture
    then is skipped, NaN when every view is.

    Parameters
    ----------
    bone : BoneModel
        The bone.
    cameras : mapping of str to Camera
        The views.
    last, now : (images, pose)
        The images (per view, in the cameras' pixel frame) and the bone's pose, of its last
        good frame and of this frame (its prediction).
    search : float, optional
        Search range beyond the predicted box, as a fraction of its smaller side.

    Returns
    -------
    float
        The lowest best correlation over the views, in ``[-1, 1]``.
    """
    lowest = float("nan")
    for name, camera in cameras.items():
        mask = silhouette_mask(bone, last[1], camera)
        vv, uu = np.nonzero(mask)
        if vv.size < 10:
            continue
        v0, v1, u0, u1 = vv.min(), vv.max() + 1, uu.min(), uu.max() + 1
        patch = np.asarray(last[0][name], np.float32)[v0:v1, u0:u1]
        inside = mask[v0:v1, u0:u1].astype(np.float32)
        if patch[inside > 0].std() <= 0:
            continue
        ends = [camera.project(apply_transform(np.asarray(tf, np.float64),
                                               bone.centroid[None]))[0]
                for tf in (last[1], now[1])]
        du, dv = (int(v) for v in np.rint(ends[1] - ends[0]))
        r = max(2, int(search * min(v1 - v0, u1 - u0)))
        image = np.asarray(now[0][name], np.float32)
        window = image[max(0, v0 + dv - r):max(0, v1 + dv + r),
                       max(0, u0 + du - r):max(0, u1 + du + r)]
        if (window.shape[0] < patch.shape[0] or window.shape[1] < patch.shape[1]
                or window.std() <= 0.01 * patch.std()):
            value = 0.0
        else:
            scores = cv2.matchTemplate(window, patch, cv2.TM_CCOEFF_NORMED, mask=inside)
            finite = scores[np.isfinite(scores)]
            value = float(np.clip(finite.max(), -1.0, 1.0)) if finite.size else 0.0
        lowest = value if not np.isfinite(lowest) else min(lowest, value)
    return lowest


def scores_at(registrar: Any, prepared: Any, poses: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Return each bone's ``S_i`` at ``poses`` (one similarity term, its ROIs at ``poses``)."""
    names = list(registrar.bones)
    sim = registrar.similarity(prepared, [np.asarray(poses[n], np.float64) for n in names])
    return {n: float(sim.score(i, np.asarray(poses[n], np.float64))) for i, n in enumerate(names)}


def hold_collapsed(
    registrar: Any,
    frame: TrackedFrame,
    verdicts: Verdicts,
    references: Mapping[str, float | None],
    held: dict[str, str],
    *,
    classify_frame: Callable[[TrackedFrame], Verdicts],
    fail_ratio: float,
    appearance: Callable[[str], float],
    max_correlation: float,
    exclude: Sequence[str] = (),
) -> Verdicts:
    """Hold collapsed bones at their predictions and register the others again (module doc).

    Parameters
    ----------
    registrar : FrameRegistrar
        The run's registrar.
    frame : TrackedFrame
        Its ``result`` is replaced by the registration with the bones held.
    verdicts : dict
        ``{bone: (BoneStatus, pose or None, score)}`` of the frame's status pass.
    references : mapping of str to float or None
        Each bone's reference score: a bone is held only when its score at its prediction
        is below ``fail_ratio`` times it (lowest ratio first).
    held : dict
        Filled with each held bone and the reason it failed.
    classify_frame : callable
        Applies the status rules to ``frame``.
    fail_ratio : float
        The status rules' ``fail_ratio``.
    appearance : callable
        ``appearance(bone)``: :func:`image_correlation` of the bone between its last good
        frame and this frame at its prediction (NaN: nothing to compare).
    max_correlation : float
        A bone is held only when its appearance is below this (the images around it
        changed: evidence of an occluder), ``[tracking] hold_max_correlation``.
    exclude : sequence of str
        Bones not to hold in this pass.

    Returns
    -------
    dict
        The verdicts after holding; a held bone's is ``failed``, reason
        :data:`HELD_REASON` and its first reason.
    """
    names = list(registrar.bones)
    at_prediction: dict[str, float] = {}
    looks: dict[str, float] = {}

    def changed(name: str) -> bool:
        if name not in looks:
            looks[name] = float(appearance(name))
        return bool(looks[name] < max_correlation)  # NaN: no evidence, not held

    def ratio(name: str) -> float:
        score, ref = at_prediction[name], references.get(name)
        score = score if np.isfinite(score) else float("-inf")
        return score / ref if ref else score

    while len(held) + 1 < len(names):
        candidates = collapsed(verdicts, held)
        if candidates and not at_prediction:
            at_prediction.update(scores_at(registrar, frame.prepared,
                                           frame.predicted))
        # only a bone whose score is collapsed at its prediction too: nothing to find there
        # and whose images changed around it (an occluder), not a hard frame
        candidates = [n for n in candidates
                      if n not in exclude and ratio(n) < fail_ratio and changed(n)]
        if not candidates:
            break
        worst = min(candidates, key=lambda n: (ratio(n), names.index(n)))
        held[worst] = (f"{verdicts[worst][0].reason}; image correlation "
                       f"{looks[worst]:.2f} below {max_correlation:g}")
        frame.result = register_holding(registrar, frame.prepared, frame.predicted,
                                        tuple(n for n in names if n in held), frame=frame.k)
        verdicts = mark_held(classify_frame(frame), held)
    return verdicts


def mark_held(verdicts: Verdicts, held: Mapping[str, str]) -> Verdicts:
    """Return the verdicts with every held bone ``failed``, reason :data:`HELD_REASON`."""
    out = dict(verdicts)
    for name, reason in held.items():
        _, tf, score = out[name]
        out[name] = (BoneStatus(FAILED, f"{HELD_REASON}: {reason}"), tf, score)
    return out
