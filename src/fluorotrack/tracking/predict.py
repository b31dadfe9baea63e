"""Predicting each bone's pose in the next frame, before registration refines it.

Two predictors, as in the paper (Ito et al. 2015, "Automatic model-registration method"):

- **template** (:func:`predict_by_templates`): small templates around each landmark are cut
  out of the last good frame's images at the landmarks' projections through that frame's
  registered pose, searched for by normalised cross-correlation in the new frame's images
  (both views), the matches triangulated, and a rigid fit from the last frame's 3D landmarks
  to the new ones gives the bone's motion.
- **constant velocity** (:func:`constant_velocity`): the last two good poses extrapolated,
  rotation about the bone's centroid and translation of the centroid both scaled by the
  frame gap. It is the fall-back when templates give too few matches, and the guess that
  centres the template search windows.

Everything is deterministic: the same images and poses give the same prediction, which
makes a resumed tracking run identical to an uninterrupted one.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera
from fluorotrack.geometry.rigid_fit import fit_rigid
from fluorotrack.geometry.transforms import (
    apply_transform,
    invert_transform,
    params_to_transform,
    transform_to_params,
)
from fluorotrack.geometry.triangulation import reprojection_rms, triangulate
from fluorotrack.imaging.templates import (
    extract_template,
    match_template_peaks,
    template_size_for,
)

#: Default template side at the paper's 2688 px width: twice the paper's 30 px (31 px at
#: 1344 px). Measured on spine4-dynamic (binning 2) from the true previous poses, the paper's
#: scaled 15 px predicted 75 % of bone-frames with a median error of 1.05 mm / 3.5 deg, 31 px
#: all of them with 0.66 mm / 1.4 deg: smooth DRR-like images need larger patches.
DEFAULT_TEMPLATE_PX_AT_PAPER_WIDTH = 62

#: Most landmark triples a rigid-motion consensus tries.
_MAX_TRIPLES = 200


def constant_velocity(
    tf_before: np.ndarray,
    frame_before: int,
    tf_last: np.ndarray,
    frame_last: int,
    frame: int,
    centre_model: np.ndarray,
) -> np.ndarray:
    """Extrapolate two poses of a bone to ``frame`` at constant velocity.

    The motion from ``tf_before`` to ``tf_last`` is split into a rotation about the bone's
    centroid and a translation of the centroid; both are scaled by
    ``(frame - frame_last) / (frame_last - frame_before)`` and applied to ``tf_last``. Frames
    may run backwards (reverse tracking): only the ratio of the gaps matters.

    Parameters
    ----------
    tf_before, tf_last : (4, 4) array_like
        ``tf_world_bone`` in two earlier frames.
    frame_before, frame_last : int
        Their frame indices (different).
    frame : int
        Frame to predict.
    centre_model : (3,) array_like
        The bone's centroid in model coordinates, mm.

    Returns
    -------
    (4, 4) ndarray
        Predicted ``tf_world_bone``.
    """
    if frame_last == frame_before:
        raise ValueError("constant_velocity: the two frames must differ")
    ratio = (frame - frame_last) / (frame_last - frame_before)
    tf_before = np.asarray(tf_before, dtype=np.float64)
    tf_last = np.asarray(tf_last, dtype=np.float64)
    centre_before = apply_transform(tf_before, np.asarray(centre_model, dtype=np.float64))
    centre_last = apply_transform(tf_last, np.asarray(centre_model, dtype=np.float64))
    step = tf_last @ invert_transform(tf_before)
    params = transform_to_params(step, centre_before)
    return params_to_transform(ratio * params, centre_last) @ tf_last


@dataclass(frozen=True)
class TemplateOptions:
    """Settings of the template predictor (``[tracking]`` keys of the same names).

    Attributes
    ----------
    template_px : int or None
        Template side, px (odd); None: :data:`DEFAULT_TEMPLATE_PX_AT_PAPER_WIDTH` (62 px, twice
        the paper's 30 px) at 2688 px scaled with each image's width
        (:func:`~fluorotrack.imaging.templates.template_size_for`): 31 px at 1344 px.
    search_px : int or None
        Half-width of the search window around the guess, px; None: four template sides.
    min_correlation : float
        Matches whose peak correlation is below this are ignored.
    n_peaks : int
        Correlation peaks kept per landmark and view (best first, at least a quarter
        template apart); the combination of peaks across views that triangulates
        consistently with the highest summed correlation is the landmark's match. A
        template whose best peak is wrong (an edge, a repeated pattern, overlapping static
        tissue) is still matched when a lower peak agrees with the other view.
    max_reprojection_px : float
        Peaks whose combination triangulates with an RMS reprojection error above this (px:
        an epipolar mismatch) are not a match.
    max_residual_mm : float
        The motion is the one most landmarks agree on within this distance (a consensus
        over landmark triples); the others are outliers, and the motion is refitted to the
        agreeing ones.
    min_landmarks : int
        Fewest landmarks that must agree on the motion (at least 3, not collinear).
    min_contrast : float
        A template whose grey-level standard deviation is below this fraction of its
        image's is flat and not used.
    """

    template_px: int | None = None
    search_px: int | None = None
    min_correlation: float = 0.6
    n_peaks: int = 5
    max_reprojection_px: float = 3.0
    max_residual_mm: float = 2.0
    min_landmarks: int = 4
    min_contrast: float = 0.02

    def __post_init__(self) -> None:
        if self.template_px is not None and (self.template_px < 3 or self.template_px % 2 != 1):
            raise ValueError(f"template_px must be an odd number >= 3, got {self.template_px}")
        if self.search_px is not None and self.search_px < 1:
            raise ValueError(f"search_px must be >= 1, got {self.search_px}")
        if not -1.0 <= self.min_correlation <= 1.0:
            raise ValueError(f"min_correlation must be in [-1, 1], got {self.min_correlation}")
        if self.min_landmarks < 3:
            raise ValueError(f"min_landmarks must be >= 3, got {self.min_landmarks}")
        if self.n_peaks < 1:
            raise ValueError(f"n_peaks must be >= 1, got {self.n_peaks}")

    def template_size(self, camera: Camera) -> int:
        """Return the template side used in ``camera``'s images, px."""
        return self.template_px if self.template_px is not None else template_size_for(
            camera.width, paper_px=DEFAULT_TEMPLATE_PX_AT_PAPER_WIDTH
        )

    def search_radius(self, camera: Camera) -> int:
        """Return the search half-width used in ``camera``'s images, px."""
        return self.search_px if self.search_px is not None else 4 * self.template_size(camera)


@dataclass
class TemplatePrediction:
    """The outcome of :func:`predict_by_templates` for one bone.

    Attributes
    ----------
    tf_world_bone : (4, 4) ndarray or None
        Predicted pose; None when too few landmarks matched (see ``reason``).
    n_landmarks : int
        Landmarks tried.
    n_matched : int
        Landmarks matched in every view above the correlation threshold and consistent.
    rms_mm : float
        RMS residual of the rigid fit over the landmarks kept (NaN without a fit).
    reason : str
        Empty on success, else why no prediction was made.
    uv : dict of str to (N, 2) ndarray
        Matched positions per camera (NaN where not matched), px.
    correlation : dict of str to (N,) ndarray
        Peak correlation per landmark and camera (NaN where not searched).
    """

    tf_world_bone: np.ndarray | None
    n_landmarks: int
    n_matched: int
    rms_mm: float
    reason: str = ""
    uv: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    correlation: dict[str, np.ndarray] = field(default_factory=dict, repr=False)


def _landmark_peaks(
    cameras: Mapping[str, Camera], names: list[str], p_last: np.ndarray, p_guess: np.ndarray,
    images_last: Mapping[str, np.ndarray], images_next: Mapping[str, np.ndarray],
    options: TemplateOptions, search_scale: float,
) -> list[list[list]]:
    """Return the candidate peaks of each landmark (world ``p_last``) in each view."""
    n = len(p_last)
    peaks: list[list[list]] = [[[] for _ in names] for _ in range(n)]
    for c, name in enumerate(names):
        cam = cameras[name]
        size = options.template_size(cam)
        radius = max(1, int(round(options.search_radius(cam) * search_scale)))
        uv_last = cam.project(p_last)
        uv_guess = cam.project(p_guess)
        min_std = options.min_contrast * float(np.std(images_last[name]))
        for i in range(n):
            tpl = extract_template(images_last[name], uv_last[i], size, min_std=min_std)
            if tpl is None:
                continue
            peaks[i][c] = match_template_peaks(
                images_next[name], tpl, uv_guess[i], radius, n_peaks=options.n_peaks,
                min_score=options.min_correlation,
            )
    return peaks


def _consistent_matches(
    cameras: Mapping[str, Camera], names: list[str], peaks: list[list[list]],
    options: TemplateOptions,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Per landmark, the peaks (one per view) that triangulate consistently, best first.

    The combination with RMS reprojection error <= ``max_reprojection_px`` and the highest
    summed correlation; returns its pixels per view (views, N, 2), its points (N, 3) and
    correlations per camera (NaN where a landmark has none).
    """
    n = len(peaks)
    projections = [cameras[name].P for name in names]
    uv_new = np.full((len(names), n, 2), np.nan)
    points = np.full((n, 3), np.nan)
    corr = {name: np.full(n, np.nan) for name in names}
    for i in range(n):
        if any(not view for view in peaks[i]):
            continue
        combos = list(itertools.product(*peaks[i]))
        uv = np.stack([[m.uv for m in combo] for combo in combos], axis=1)  # (views, K, 2)
        xyz = triangulate(projections, uv, refine=True)
        rms = reprojection_rms(projections, xyz, uv)
        total = np.array([sum(m.score for m in combo) for combo in combos])
        total[~(np.isfinite(rms) & (rms <= options.max_reprojection_px))] = -np.inf
        best = int(np.argmax(total))
        if not np.isfinite(total[best]):
            continue
        uv_new[:, i] = uv[:, best]
        points[i] = xyz[best]
        for c, name in enumerate(names):
            corr[name][i] = combos[best][c].score
    return uv_new, points, corr


def predict_by_templates(
    cameras: Mapping[str, Camera],
    landmarks_model: np.ndarray,
    tf_last: np.ndarray,
    images_last: Mapping[str, np.ndarray],
    images_next: Mapping[str, np.ndarray],
    *,
    tf_guess: np.ndarray | None = None,
    options: TemplateOptions | None = None,
    search_scale: float = 1.0,
) -> TemplatePrediction:
    """Predict a bone's pose in a new frame by template matching of its landmarks.

    Parameters
    ----------
    cameras : mapping of str to Camera
        The views (at least two), by name.
    landmarks_model : (N, 3) array_like
        Landmarks in bone-model coordinates, mm.
    tf_last : (4, 4) array_like
        The bone's registered pose in the frame of ``images_last``.
    images_last, images_next : mapping of str to (H, W) array
        Per camera, the image where the templates are cut and the one searched.
    tf_guess : (4, 4) array_like, optional
        Expected pose in the new frame (e.g. :func:`constant_velocity`); the search windows
        are centred on the landmarks' projections through it. Default ``tf_last``.
    options : TemplateOptions, optional
        Thresholds and sizes.
    search_scale : float, optional
        Multiplies the search half-width, e.g. by the number of frames since
        ``images_last`` when failed frames were skipped.

    Returns
    -------
    TemplatePrediction
        The predicted pose, or None with the reason.
    """
    options = options or TemplateOptions()
    landmarks = np.asarray(landmarks_model, dtype=np.float64).reshape(-1, 3)
    tf_last = np.asarray(tf_last, dtype=np.float64)
    tf_guess = tf_last if tf_guess is None else np.asarray(tf_guess, dtype=np.float64)
    names = list(cameras)
    n = landmarks.shape[0]
    if len(names) < 2:
        raise InputError("template prediction: needs at least two cameras")
    p_last = apply_transform(tf_last, landmarks)
    p_guess = apply_transform(tf_guess, landmarks)
    peaks = _landmark_peaks(cameras, names, p_last, p_guess, images_last, images_next,
                            options, search_scale)
    uv_new, points, corr = _consistent_matches(cameras, names, peaks, options)
    result_uv = {name: uv_new[c] for c, name in enumerate(names)}
    matched = np.all(np.isfinite(points), axis=1)

    def failed(reason: str, n_matched: int) -> TemplatePrediction:
        return TemplatePrediction(None, n, n_matched, float("nan"), reason, result_uv, corr)

    if int(matched.sum()) < options.min_landmarks:
        return failed(
            f"{int(matched.sum())} of {n} landmarks matched consistently in every view",
            int(matched.sum()),
        )
    idx = np.flatnonzero(matched)
    keep = _ransac_rigid(p_last[idx], points[idx], options.max_residual_mm)
    if keep is None or int(keep.sum()) < options.min_landmarks:
        got = 0 if keep is None else int(keep.sum())
        return failed(f"{got} of {n} landmarks agree on one rigid motion", got)
    try:
        fit = fit_rigid(p_last[idx[keep]], points[idx[keep]])
    except InputError as exc:
        return failed(f"rigid fit: {exc}", int(keep.sum()))
    tf_pred = fit.tf_dst_src @ tf_last
    tf_pred[3] = [0.0, 0.0, 0.0, 1.0]
    return TemplatePrediction(tf_pred, n, int(keep.sum()), float(fit.rms), "", result_uv, corr)


def _ransac_rigid(src: np.ndarray, dst: np.ndarray, tolerance_mm: float) -> np.ndarray | None:
    """Return the inliers of the rigid motion that most point pairs agree on.

    Every triple of pairs (at most ``_MAX_TRIPLES``, drawn with a fixed seed, so the result
    is deterministic) proposes a motion; the one with the most pairs within
    ``tolerance_mm`` (ties: the smaller RMS) wins. None when no triple spans a plane.
    """
    m = src.shape[0]
    triples = list(itertools.combinations(range(m), 3))
    if len(triples) > _MAX_TRIPLES:
        rng = np.random.default_rng(0)
        pick = rng.choice(len(triples), size=_MAX_TRIPLES, replace=False)
        triples = [triples[j] for j in sorted(pick)]
    best: tuple[int, float] | None = None
    best_mask = None
    for tri in triples:
        try:
            fit = fit_rigid(src[list(tri)], dst[list(tri)])
        except InputError:
            continue
        d = np.linalg.norm(apply_transform(fit.tf_dst_src, src) - dst, axis=1)
        inliers = d <= tolerance_mm
        if not inliers.any():
            continue
        key = (int(inliers.sum()), -float(np.sqrt(np.mean(d[inliers] ** 2))))
        if best is None or key > best:
            best, best_mask = key, inliers
    return best_mask
