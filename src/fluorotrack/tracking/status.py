"""Per-frame, per-bone status of a tracking run: ``ok``, ``low-score`` or ``failed``.

The rules, applied in this order to each bone after its frame was registered (defaults in
:class:`StatusRules`, overridable by ``[tracking]`` keys of the same names):

1. ``failed`` when the frame's images hold no usable edges in some view: fewer than
   ``min_edge_pixels`` edge pixels (e.g. a blank or missing frame), or the registration gave
   no finite pose or score.
2. ``failed`` when the pose jumps from the bone's last good pose by more than
   ``max_translation_mm`` (centroid displacement) or ``max_rotation_deg`` per frame of gap:
   bones cannot move that fast between two frames; a registration that did has diverged.
3. ``failed`` when the score ``S_i`` (Eq. 1, at most 2) is below ``min_score``, or below
   ``fail_ratio`` times the median score of the bone's earlier good frames in this run
   (``ok`` or ``low-score``; the median needs at least one earlier good frame).
4. ``low-score`` when ``S_i`` is below ``low_ratio`` times that median.
5. ``ok`` otherwise.

A failed bone has no row in ``poses.csv`` (never a made-up pose); the failure and its reason
are recorded in ``frames.jsonl``. The next frame is predicted from the last good frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fluorotrack.geometry.transforms import apply_transform, rotation_angle_deg

OK = "ok"
LOW_SCORE = "low-score"
FAILED = "failed"
STATUSES = (OK, LOW_SCORE, FAILED)


@dataclass(frozen=True)
class StatusRules:
    """Thresholds of the status rules (see the module docstring).

    Attributes
    ----------
    low_ratio : float
        ``low-score`` below this fraction of the running median score.
    fail_ratio : float
        ``failed`` below this fraction of the running median score.
    min_score : float
        ``failed`` below this absolute score (``S_i`` ranges over ``[0, 2]`` for two views).
    max_translation_mm : float
        Largest centroid displacement per frame, mm.
    max_rotation_deg : float
        Largest rotation per frame, degrees.
    min_edge_pixels : int
        Fewest edge pixels in each view's edge image.
    """

    low_ratio: float = 0.8
    fail_ratio: float = 0.5
    min_score: float = 0.05
    max_translation_mm: float = 25.0
    max_rotation_deg: float = 25.0
    min_edge_pixels: int = 50

    def __post_init__(self) -> None:
        if not 0.0 <= self.fail_ratio <= self.low_ratio <= 1.0:
            raise ValueError(
                f"need 0 <= fail_ratio <= low_ratio <= 1, got {self.fail_ratio}, {self.low_ratio}"
            )
        if self.max_translation_mm <= 0 or self.max_rotation_deg <= 0:
            raise ValueError("max_translation_mm and max_rotation_deg must be positive")


@dataclass(frozen=True)
class BoneStatus:
    """The status of one bone in one frame and the reason for it."""

    status: str
    reason: str = ""


def pose_jump(
    tf_a: np.ndarray, tf_b: np.ndarray, centre_model: np.ndarray
) -> tuple[float, float]:
    """Return the centroid displacement (mm) and rotation (degrees) between two poses.

    Parameters
    ----------
    tf_a, tf_b : (4, 4) array_like
        Two ``tf_world_bone``.
    centre_model : (3,) array_like
        The bone's centroid in model coordinates.

    Returns
    -------
    translation_mm, rotation_deg : float
    """
    tf_a = np.asarray(tf_a, dtype=np.float64)
    tf_b = np.asarray(tf_b, dtype=np.float64)
    c = np.asarray(centre_model, dtype=np.float64)
    d = float(np.linalg.norm(apply_transform(tf_b, c) - apply_transform(tf_a, c)))
    angle = float(rotation_angle_deg(tf_b[:3, :3] @ tf_a[:3, :3].T))
    return d, angle


def classify(
    score: float,
    tf_world_bone: np.ndarray | None,
    *,
    centre_model: np.ndarray,
    history: Sequence[float],
    last_good: tuple[np.ndarray, int] | None,
    frame: int,
    edge_pixels: Sequence[int],
    rules: StatusRules | None = None,
) -> BoneStatus:
    """Apply the status rules to one bone of one registered frame.

    Parameters
    ----------
    score : float
        The bone's registration score ``S_i``.
    tf_world_bone : (4, 4) array_like or None
        The registered pose (None: the registration gave none).
    centre_model : (3,) array_like
        The bone's centroid in model coordinates.
    history : sequence of float
        Scores of the bone's earlier good frames in this run.
    last_good : ((4, 4) array, int) or None
        The bone's last good pose and its frame.
    frame : int
        This frame's index.
    edge_pixels : sequence of int
        Edge pixel count of each view's edge image in this frame.
    rules : StatusRules, optional
        Thresholds.

    Returns
    -------
    BoneStatus
    """
    rules = rules or StatusRules()
    if edge_pixels and min(edge_pixels) < rules.min_edge_pixels:
        return BoneStatus(FAILED, f"no edges in a view ({min(edge_pixels)} edge pixels)")
    if tf_world_bone is None or not np.all(np.isfinite(tf_world_bone)) or not np.isfinite(score):
        return BoneStatus(FAILED, "registration gave no finite pose or score")
    if last_good is not None:
        gap = max(1, abs(frame - last_good[1]))
        dist, angle = pose_jump(last_good[0], tf_world_bone, centre_model)
        if dist > rules.max_translation_mm * gap or angle > rules.max_rotation_deg * gap:
            return BoneStatus(
                FAILED,
                f"pose jump of {dist:.1f} mm / {angle:.1f} deg over {gap} frame(s) from frame "
                f"{last_good[1]}",
            )
    if score < rules.min_score:
        return BoneStatus(FAILED, f"score {score:.3f} below {rules.min_score}")
    if len(history):
        median = float(np.median(np.asarray(history, dtype=np.float64)))
        if score < rules.fail_ratio * median:
            return BoneStatus(
                FAILED, f"score {score:.3f} below {rules.fail_ratio} x median {median:.3f}"
            )
        if score < rules.low_ratio * median:
            return BoneStatus(
                LOW_SCORE, f"score {score:.3f} below {rules.low_ratio} x median {median:.3f}"
            )
    return BoneStatus(OK)
