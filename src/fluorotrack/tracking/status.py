"""Per-frame, per-bone status of a tracking run: ``ok``, ``low-score`` or ``failed``.

The rules, applied in this order to each bone after its frame was registered (defaults in
:class:`StatusRules`, overridable by ``[tracking]`` keys of the same names):

1. ``failed`` when the frame's images hold no usable edges in some view: fewer than
   ``min_edge_pixels`` edge pixels (given for a 1024 px wide image, scaled down in
   proportion for narrower ones; e.g. a blank or missing frame), or the registration gave
   no finite pose or score.
2. ``failed`` when the pose jumps from the bone's last good pose by more than
   ``max_translation_mm`` (centroid displacement) or ``max_rotation_deg`` per frame of gap:
   bones cannot move that fast between two frames; a registration that did has diverged.
3. ``failed`` when the score ``S_i`` (Eq. 1, at most 2) is below ``min_score``, or below
   ``fail_ratio`` times the bone's reference score: the median of its first
   ``reference_frames`` ``ok`` frames in this run (a fixed reference, so a slow decline is not
   absorbed by a running median; needs at least one earlier good frame).
4. ``low-score`` (a suspect pose, kept in ``poses.csv`` with its reason) when any of:

   - ``S_i`` is below ``low_ratio`` times the reference score;
   - the contour support (:func:`contour_support`, mean over the views: the fraction of the
     projected occluding contour within ``support_px`` of an edge pixel) is below
     ``support_ratio`` times the median support of the bone's first ``reference_frames``
     ``ok`` frames;
   - the registration moved the bone from its prediction by more than
     ``max_correction_mm`` or ``max_correction_deg`` per frame of gap since its last good
     frame (a jump against the prediction);
   - the registration left the prediction unchanged (``unrefined``: no image evidence
     refined this pose; a run of such frames is prediction only);
   - the bone penetrates a neighbour by more than ``max_penetration_mm``
     (``models.sdf.penetration_depth`` as reported by the registration);
   - after the rules above, over the frame's bones: the bone breaks the arrangement, its
     centroid distances to the other bones changed by more than ``max_arrangement_mm``
     since each pair was last ``ok`` (:mod:`fluorotrack.tracking.arrangement`: a bone on
     the wrong vertebra).
5. ``ok`` otherwise.

A failed bone has no row in ``poses.csv`` (never a made-up pose); the failure and its reason
are recorded in ``frames.jsonl``. The next frame is predicted from the last good frames.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.geometry.transforms import apply_transform, rotation_angle_deg
from fluorotrack.registration.contours import occluding_contour_segments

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
        Fewest edge pixels in each view's edge image, at a 1024 px wide image (scaled down
        for narrower ones: :func:`min_edge_pixels_for`).
    reference_frames : int
        The bone's first good frames whose median score (and contour support) is the
        reference of the ratio rules.
    support_px : float
        Distance within which an edge pixel supports a contour sample, px.
    support_ratio : float
        ``low-score`` below this fraction of the reference contour support.
    max_correction_mm, max_correction_deg : float
        ``low-score`` when the registration moved the bone further than this from its
        prediction.
    max_penetration_mm : float
        ``low-score`` when the bone penetrates a neighbour deeper than this.
    max_arrangement_mm : float
        A pair of bones whose centroid distance changed by more than this since both were
        last ``ok`` is broken; the bone in the most broken pairs is ``low-score``
        (:mod:`fluorotrack.tracking.arrangement`).
    """

    low_ratio: float = 0.8
    fail_ratio: float = 0.5
    min_score: float = 0.05
    max_translation_mm: float = 25.0
    max_rotation_deg: float = 25.0
    min_edge_pixels: int = 50
    reference_frames: int = 5
    support_px: float = 2.0
    support_ratio: float = 0.6
    max_correction_mm: float = 10.0
    max_correction_deg: float = 10.0
    max_penetration_mm: float = 1.0
    max_arrangement_mm: float = 10.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.fail_ratio <= self.low_ratio <= 1.0:
            raise ValueError(
                f"need 0 <= fail_ratio <= low_ratio <= 1, got {self.fail_ratio}, {self.low_ratio}"
            )
        if self.max_translation_mm <= 0 or self.max_rotation_deg <= 0:
            raise ValueError("max_translation_mm and max_rotation_deg must be positive")
        if self.reference_frames < 1:
            raise ValueError(f"reference_frames must be >= 1, got {self.reference_frames}")
        if self.max_correction_mm <= 0 or self.max_correction_deg <= 0:
            raise ValueError("max_correction_mm and max_correction_deg must be positive")
        if not 0.0 <= self.support_ratio <= 1.0 or self.support_px <= 0:
            raise ValueError("need 0 <= support_ratio <= 1 and support_px > 0")
        if not self.max_arrangement_mm > 0:
            raise ValueError(f"max_arrangement_mm must be positive, got {self.max_arrangement_mm}")


@dataclass(frozen=True)
class BoneStatus:
    """The status of one bone in one frame and the reason for it."""

    status: str
    reason: str = ""


def reference_score(values: Sequence[float], n: int) -> float | None:
    """Median of the first ``n`` finite values, None when there are none.

    The reference of the ratio rules, from a bone's score or contour support history.
    """
    first = np.asarray([v for v in values if v is not None and np.isfinite(v)][:n], np.float64)
    return float(np.median(first)) if first.size else None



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


#: Image width (px) at which ``StatusRules.min_edge_pixels`` applies unscaled.
EDGE_REFERENCE_WIDTH_PX = 1024


def min_edge_pixels_for(min_edge_pixels: float, width: int | None) -> float:
    """Return the edge-pixel minimum of rule 1 for an image ``width`` px wide.

    An edge's pixel count grows with the image's resolution, so the minimum (given for
    :data:`EDGE_REFERENCE_WIDTH_PX`) shrinks in proportion for narrower images: the
    hand-sized example's 80 px views show its bone with about 30 edge pixels. Wider images
    keep the minimum; it never drops below one pixel (a blank view always fails).
    """
    if width is None:
        return float(min_edge_pixels)
    return max(1.0, float(min_edge_pixels) * min(1.0, width / EDGE_REFERENCE_WIDTH_PX))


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
    predicted: np.ndarray | None = None,
    support: float | None = None,
    support_history: Sequence[float] = (),
    penetration: Mapping[str, float] | None = None,
    image_widths: Sequence[int] | None = None,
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
        Scores of the bone's earlier ``ok`` frames in this run.
    last_good : ((4, 4) array, int) or None
        The bone's last good pose and its frame.
    frame : int
        This frame's index.
    edge_pixels : sequence of int
        Edge pixel count of each view's edge image in this frame.
    rules : StatusRules, optional
        Thresholds.
    predicted : (4, 4) array_like, optional
        The pose registration started from (its prediction): the correction and
        ``unrefined`` rules.
    support : float, optional
        The bone's contour support in this frame (:func:`contour_support`, mean over views).
    support_history : sequence of float
        Contour supports of the bone's earlier ``ok`` frames in this run.
    penetration : mapping of str to float, optional
        Penetration depth (mm) into each neighbour, by neighbour name.
    image_widths : sequence of int, optional
        Width (px) of each view's image, in the order of ``edge_pixels``: the edge-pixel
        minimum is scaled to it (:func:`min_edge_pixels_for`). Default: not scaled.

    Returns
    -------
    BoneStatus
        The first rule that applies; several ``low-score`` reasons are joined by ``"; "``.
    """
    rules = rules or StatusRules()
    widths = list(image_widths) if image_widths is not None else [None] * len(edge_pixels)
    for count, width in zip(edge_pixels, widths, strict=True):
        needed = min_edge_pixels_for(rules.min_edge_pixels, width)
        if count < needed:
            return BoneStatus(FAILED, f"no edges in a view ({count} edge pixels, "
                                      f"fewer than {needed:.3g})")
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
    suspect = []
    reference = reference_score(history, rules.reference_frames)
    if reference is not None:
        if score < rules.fail_ratio * reference:
            return BoneStatus(
                FAILED, f"score {score:.3f} below {rules.fail_ratio} x reference {reference:.3f}"
            )
        if score < rules.low_ratio * reference:
            suspect.append(f"score {score:.3f} below {rules.low_ratio} x reference {reference:.3f}")
    ref_support = reference_score(support_history, rules.reference_frames)
    if support is not None and ref_support is not None and np.isfinite(support) \
            and support < rules.support_ratio * ref_support:
        suspect.append(f"contour support {support:.2f} below {rules.support_ratio} x reference "
                       f"{ref_support:.2f}")
    if predicted is not None:
        gap = max(1, abs(frame - last_good[1])) if last_good is not None else 1
        dist, angle = pose_jump(predicted, tf_world_bone, centre_model)
        if dist > rules.max_correction_mm * gap or angle > rules.max_correction_deg * gap:
            suspect.append(f"registration moved {dist:.1f} mm / {angle:.1f} deg from the "
                           "prediction")
        elif dist < 1e-9 and angle < 1e-9:
            suspect.append("unrefined: registration left the prediction unchanged")
    for other, depth in (penetration or {}).items():
        if np.isfinite(depth) and depth > rules.max_penetration_mm:
            suspect.append(f"penetrates {other} by {depth:.1f} mm")
    if suspect:
        return BoneStatus(LOW_SCORE, "; ".join(suspect))
    return BoneStatus(OK)


def contour_support(
    bone: Any,
    tf_world_bone: np.ndarray,
    camera: Camera,
    edges: np.ndarray,
    *,
    tolerance_px: float = 2.0,
    spacing_px: float = 1.0,
) -> float:
    """Return the fraction of a bone's projected occluding contour that image edges support.

    The contour (:func:`fluorotrack.registration.contours.occluding_contour_segments`) is
    sampled every ``spacing_px`` along its segments; a sample is supported when an edge
    pixel of ``edges`` lies within ``tolerance_px`` of it (Euclidean distance transform of
    the non-edge pixels). Samples outside the image count as unsupported.

    Parameters
    ----------
    bone : BoneModel
        The bone.
    tf_world_bone : (4, 4) array_like
        Its pose.
    camera : Camera
        The view.
    edges : (H, W) array
        Edge image of the view (non-zero on edges).
    tolerance_px : float, optional
        Largest distance from a contour sample to an edge pixel, px.
    spacing_px : float, optional
        Sampling step along the contour, px.

    Returns
    -------
    float
        Supported fraction in ``[0, 1]``; NaN when the contour is empty.
    """
    segments = occluding_contour_segments(bone, np.asarray(tf_world_bone, np.float64), camera)
    if len(segments) == 0:
        return float("nan")
    a, b = segments[:, 0], segments[:, 1]
    lengths = np.linalg.norm(b - a, axis=1)
    counts = np.maximum(1, np.ceil(lengths / spacing_px).astype(int))
    seg = np.repeat(np.arange(len(segments)), counts)
    start = np.cumsum(counts) - counts
    t = (np.arange(int(counts.sum())) - np.repeat(start, counts) + 0.5) / counts[seg]
    pts = a[seg] + t[:, None] * (b[seg] - a[seg])
    mask = np.asarray(edges) == 0
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    h, w = dist.shape
    iu = np.rint(pts[:, 0]).astype(int)
    iv = np.rint(pts[:, 1]).astype(int)
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    supported = np.zeros(len(pts), dtype=bool)
    supported[inside] = dist[iv[inside], iu[inside]] <= tolerance_px
    return float(np.mean(supported))
