"""Large motion: where the whole bone went, searched coarse to fine over the expected motion.

The template predictor (:mod:`.predict`) matches small landmark templates in a window
around the constant-velocity guess; on ``spine4-fast`` (6-10 mm and 5-8 deg between
frames) those templates change too much and too few landmarks agree, and the fall-back
guess (the last pose, or constant velocity) is outside the registration's capture range
(``docs/tracking.md``). :func:`predict_by_shift` finds the translation of the whole bone
instead:

1. per view, the bone's template is the square patch of the last good frame around the
   projection of its centroid, as wide as the projected bone (``1.1`` x the larger side of
   its projected bounding box);
2. its **search range** comes from the measured motion: the centroid's image motion over
   the last step (``from the last two good frames``) times :data:`MOTION_FACTOR`, at least
   ``shift_min_mm`` (in px at the bone), times the frame gap; with one good frame known
   (the run's second frame: no velocity yet) ``shift_first_mm``; around the guess's
   projection;
3. **coarse to fine**: the template and the window are shrunk by a power of two (so the
   template keeps at least :data:`COARSE_MIN_PX` px), the best normalised cross-correlation
   found there (``cv2.matchTemplate``), then refined at full resolution within two coarse
   pixels, sub-pixel by a parabola;
4. the two views' centroid positions are triangulated; the match holds when every view's
   peak correlation is at least ``shift_min_correlation`` and the triangulation's RMS
   reprojection error is at most ``max_reprojection_px`` (the views agree).

The prediction is the guess translated so that its centroid lands on the triangulated
point (the rotation of the guess is kept: the registration's steps take up the turn).
Deterministic, as the other predictors.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.geometry.transforms import apply_transform
from fluorotrack.geometry.triangulation import reprojection_rms, triangulate
from fluorotrack.tracking.landmarks import silhouette_mask
from fluorotrack.tracking.status import pose_jump

#: The search range is this many times the last step's image motion (the guess's error
#: when the velocity changes by up to that much between two frames).
MOTION_FACTOR = 1.5

#: The coarse level keeps templates of at least this side, px.
COARSE_MIN_PX = 24


@dataclass(frozen=True)
class ShiftPrediction:
    """The outcome of :func:`predict_by_shift` for one bone.

    Attributes
    ----------
    tf_world_bone : (4, 4) ndarray or None
        The guess moved to the found centroid; None when not found (``reason``).
    moved_mm : float
        Distance from the guess's centroid to the found one, mm (NaN when not found).
    correlation : dict of str to float
        Peak correlation per view.
    radius_px : dict of str to int
        Search half-width per view, px (full resolution).
    rms_px : float
        RMS reprojection error of the triangulated centroid, px.
    reason : str
        Empty when found, else why not.
    """

    tf_world_bone: np.ndarray | None
    moved_mm: float
    correlation: dict[str, float]
    radius_px: dict[str, int]
    rms_px: float
    reason: str = ""

    def to_json(self) -> dict[str, object]:
        """Plain-JSON form (the frame record's ``prediction.shift``)."""
        out: dict[str, object] = {
            "correlation": {c: round(v, 4) for c, v in self.correlation.items()},
            "radius_px": dict(self.radius_px)}
        if self.tf_world_bone is not None:
            out["moved_mm"] = round(self.moved_mm, 3)
            out["rms_px"] = round(self.rms_px, 3)
        if self.reason:
            out["reason"] = self.reason
        return out


def _odd(value: float) -> int:
    side = max(3, int(round(value)))
    return side if side % 2 == 1 else side + 1


def _px_per_mm(camera: Camera, point: np.ndarray) -> float:
    K, _, _ = camera.krt()
    return float(0.5 * (K[0, 0] + K[1, 1]) / np.linalg.norm(point - camera.source_position))


def search_radius_px(camera: Camera, centre_last: np.ndarray, centre_before: np.ndarray | None,
                     *, gap: int, min_mm: float, first_mm: float, step_gap: int = 1) -> int:
    """Half-width of the search window in ``camera``'s image, px (module docstring, 2).

    ``centre_before``: the centroid one good step earlier (None with one good frame), its
    step ``step_gap`` frames long.
    """
    scale = _px_per_mm(camera, centre_last)
    if centre_before is None:
        return max(1, int(np.ceil(first_mm * scale * max(gap, 1))))
    uv = camera.project(np.stack([centre_last, centre_before]))
    step_px = float(np.linalg.norm(uv[0] - uv[1])) / max(step_gap, 1)
    radius = max(MOTION_FACTOR * step_px, min_mm * scale) * max(gap, 1)
    return max(1, int(np.ceil(radius)))


def _peak(image: np.ndarray, tpl: np.ndarray, mask: np.ndarray, uv_guess: np.ndarray,
          radius: int) -> tuple[np.ndarray, float] | None:
    """Best masked ``TM_CCOEFF_NORMED`` position of the template centre within ``radius``."""
    s = tpl.shape[0]
    r = s // 2
    h, w = image.shape
    cu, cv = int(round(float(uv_guess[0]))), int(round(float(uv_guess[1])))
    u_lo, u_hi = max(cu - radius, r), min(cu + radius, w - 1 - r)
    v_lo, v_hi = max(cv - radius, r), min(cv + radius, h - 1 - r)
    if u_lo > u_hi or v_lo > v_hi:
        return None
    window = np.ascontiguousarray(image[v_lo - r:v_hi + r + 1, u_lo - r:u_hi + r + 1], np.float32)
    ncc = cv2.matchTemplate(window, tpl, cv2.TM_CCOEFF_NORMED, mask=mask)
    ncc = np.nan_to_num(np.minimum(ncc, 1.0), nan=-1.0, posinf=-1.0, neginf=-1.0)
    iv, iu = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
    du = dv = 0.0
    if 0 < iu < ncc.shape[1] - 1:
        du = _parabola(ncc[iv, iu - 1], ncc[iv, iu], ncc[iv, iu + 1])
    if 0 < iv < ncc.shape[0] - 1:
        dv = _parabola(ncc[iv - 1, iu], ncc[iv, iu], ncc[iv + 1, iu])
    return np.array([u_lo + iu + du, v_lo + iv + dv]), float(ncc[iv, iu])


def _parabola(left: float, centre: float, right: float) -> float:
    denom = left - 2.0 * centre + right
    if not denom < 0.0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5))


def _patch(image: np.ndarray, uv: np.ndarray, side: int) -> np.ndarray | None:
    """Return the ``side`` px square of ``image`` centred on pixel ``uv`` (None: outside)."""
    r = side // 2
    cu, cv = int(round(float(uv[0]))), int(round(float(uv[1])))
    h, w = image.shape
    if cu - r < 0 or cv - r < 0 or cu + r > w - 1 or cv + r > h - 1:
        return None
    return np.ascontiguousarray(image[cv - r:cv + r + 1, cu - r:cu + r + 1], np.float32)


def _find(image_last: np.ndarray, image_next: np.ndarray, silhouette: np.ndarray,
          uv_last: np.ndarray, uv_guess: np.ndarray, side: int, radius: int
          ) -> tuple[np.ndarray, float] | None:
    """Search the bone's patch near ``uv_guess``, coarse to fine.

    The patch is ``side`` px around ``uv_last`` (its pixels inside ``silhouette`` only);
    returns where ``uv_last`` went and the correlation there.
    """
    factor = 1
    while side // (2 * factor) >= COARSE_MIN_PX and radius // (2 * factor) >= 2:
        factor *= 2
    centre = np.rint(np.asarray(uv_last, np.float64))  # the patch's centre pixel
    frac = np.asarray(uv_last, np.float64) - centre
    start = np.asarray(uv_guess, np.float64) - frac  # where that pixel is expected
    tpl, mask = _patch(image_last, centre, side), _patch(silhouette, centre, side)
    if tpl is None or mask is None or not mask.any():
        return None
    uv = start
    if factor > 1:
        small_side = _odd(side / factor)
        small_tpl = cv2.resize(tpl, (small_side, small_side), interpolation=cv2.INTER_AREA)
        small_mask = (cv2.resize(mask, (small_side, small_side),
                                 interpolation=cv2.INTER_AREA) > 0.5).astype(np.float32)
        small_next = cv2.resize(np.asarray(image_next, np.float32), None, fx=1.0 / factor,
                                fy=1.0 / factor, interpolation=cv2.INTER_AREA)
        coarse = _peak(small_next, small_tpl, small_mask, (start + 0.5) / factor - 0.5,
                       max(1, radius // factor))
        if coarse is None:
            return None
        uv = (coarse[0] + 0.5) * factor - 0.5
    fine = _peak(np.asarray(image_next, np.float32), tpl, mask, uv,
                 2 * factor if factor > 1 else radius)
    if fine is None:
        return None
    if np.max(np.abs(fine[0] - start)) > radius - 1.0:
        return None  # the peak is at the window's border: the bone may lie beyond it
    return fine[0] + frac, fine[1]


def predict_by_shift(
    cameras: Mapping[str, Camera],
    bone: Any,
    tf_last: np.ndarray,
    tf_guess: np.ndarray,
    images_last: Mapping[str, np.ndarray],
    images_next: Mapping[str, np.ndarray],
    radius_px: Mapping[str, int],
    *,
    min_correlation: float,
    max_reprojection_px: float,
) -> ShiftPrediction:
    """Find the bone's translation since ``tf_last`` by whole-bone matching (module doc).

    Parameters
    ----------
    cameras : mapping of str to Camera
        The views (at least two).
    bone : BoneModel
        The bone (its projected size and silhouette, its centroid).
    tf_last : (4, 4) array
        Its pose in the frame of ``images_last``.
    tf_guess : (4, 4) array
        The expected pose (centre of the search; its rotation is kept).
    images_last, images_next : mapping of str to (H, W) array
        Per view, the frame the template is cut from and the frame searched.
    radius_px : mapping of str to int
        Search half-width per view (:func:`search_radius_px`).
    min_correlation, max_reprojection_px : float
        Acceptance of the match (module docstring, 4).

    Returns
    -------
    ShiftPrediction
    """
    names = list(cameras)
    c_last = apply_transform(tf_last, np.asarray(bone.centroid, np.float64))
    c_guess = apply_transform(tf_guess, np.asarray(bone.centroid, np.float64))
    pts = apply_transform(tf_last, np.asarray(bone.vertices, np.float64))
    found, corr = [], {}
    for name in names:
        cam = cameras[name]
        uv = cam.project(pts)
        side = _odd(1.1 * float(np.max(uv.max(axis=0) - uv.min(axis=0))))
        inside = cv2.dilate(silhouette_mask(bone, tf_last, cam).astype(np.uint8),
                            np.ones((5, 5), np.uint8)).astype(np.float32)
        uv_last = cam.project(c_last[None])[0]
        hit = _find(images_last[name], images_next[name], inside, uv_last,
                    cam.project(c_guess[None])[0], side, int(radius_px[name]))
        if hit is None:
            return ShiftPrediction(None, float("nan"), corr, dict(radius_px), float("nan"),
                                   f"view {name}: the bone's patch leaves the view or its "
                                   "best match lies at the search range's border")
        corr[name] = float(hit[1])
        found.append(hit[0])
    low = [n for n in names if not corr[n] >= min_correlation]
    if low:
        return ShiftPrediction(None, float("nan"), corr, dict(radius_px), float("nan"),
                               f"correlation below {min_correlation} in {', '.join(low)}")
    proj = [cameras[n].P for n in names]
    uv_all = np.stack(found)[:, None, :]
    point = triangulate(proj, uv_all, refine=True)
    rms = float(reprojection_rms(proj, point, uv_all)[0])
    if not rms <= max_reprojection_px:
        return ShiftPrediction(None, float("nan"), corr, dict(radius_px), rms,
                               f"the views disagree ({rms:.1f} px)")
    tf = np.array(tf_guess, dtype=np.float64)
    tf[:3, 3] += point[0] - c_guess
    return ShiftPrediction(tf, float(np.linalg.norm(point[0] - c_guess)), corr,
                           dict(radius_px), rms)


@dataclass(frozen=True)
class ShiftOptions:
    """Settings of the whole-bone search (``[tracking]`` keys of the same names).

    Attributes
    ----------
    shift : bool
        Search for the whole bone before the ``template`` and ``velocity`` predictors
        (module docstring). Off by default: on ``spine4-fast`` at binning 8 it left fewer
        bone-frames failed but the kept poses further off (``docs/tracking.md``).
    shift_min_mm : float
        Least search half-width, mm at the bone (per frame of gap); the search runs only
        when the bone's last good step was longer than this per frame (or unknown).
    shift_first_mm : float
        Search half-width when only one good frame is known (no measured motion), mm.
    shift_min_correlation : float
        Least peak correlation in every view.
    shift_apply_mm : float
        The found translation replaces the guess only when it moves the guess's centroid
        by more than this (smaller corrections are the registration's).
    """

    shift: bool = False
    shift_min_mm: float = 3.0
    shift_first_mm: float = 12.0
    shift_min_correlation: float = 0.7
    shift_apply_mm: float = 1.5

    def applies(self, predictor: str) -> bool:
        """Whether the search runs for a run with this ``predictor``."""
        return self.shift and predictor != "previous"

    def __post_init__(self) -> None:
        if not isinstance(self.shift, bool):
            raise ValueError(f"shift must be true or false, got {self.shift!r}")
        if self.shift_min_mm <= 0 or self.shift_first_mm <= 0 or self.shift_apply_mm < 0:
            raise ValueError("shift_min_mm and shift_first_mm must be positive, "
                             "shift_apply_mm not negative")
        if not -1.0 <= self.shift_min_correlation <= 1.0:
            raise ValueError("shift_min_correlation must be in [-1, 1]")


def shifted_guess(
    cameras: Mapping[str, Camera], bone: Any, good: Sequence[tuple[int, np.ndarray]], frame: int,
    guess: tuple[np.ndarray, str], images_last: Mapping[str, np.ndarray],
    images_next: Mapping[str, np.ndarray], options: Any, info: dict[str, Any],
) -> tuple[np.ndarray, str]:
    """Return a tracker's guess moved by :func:`predict_by_shift`, or as it is.

    Only where the motion is large: with one good frame known (no measured motion) or a
    last good step of more than ``shift_min_mm`` per frame. The search range comes from
    that step (:func:`search_radius_px`, at most a quarter of the view); the found pose
    replaces the guess (label ``shift``) when it moves it by more than ``shift_apply_mm``
    and stays within the status rules' physical limits.

    Parameters
    ----------
    cameras : mapping of str to Camera
        The views.
    bone : BoneModel
        The bone.
    good : sequence of (int, (4, 4) array)
        Its last good frames, oldest first (at least one).
    frame : int
        The frame predicted.
    guess : ((4, 4) array, str)
        The guess and its label (``velocity`` or ``previous``).
    images_last, images_next : mapping of str to (H, W) array
        The last good frame's and this frame's images.
    options : TrackingOptions
        ``shift``, ``status`` and ``template.max_reprojection_px``.
    info : dict
        The bone's prediction record: ``info["shift"]`` gets the search.

    Returns
    -------
    ((4, 4) ndarray, str)
        The pose and its label.
    """
    opts = options.shift
    f_last, tf_last = good[-1]
    c_last = apply_transform(tf_last, bone.centroid)
    before, step_gap = None, 1
    if len(good) >= 2:
        before = apply_transform(good[-2][1], bone.centroid)
        step_gap = abs(f_last - good[-2][0])
    gap = abs(frame - f_last)
    if before is not None and float(np.linalg.norm(c_last - before)) / max(step_gap, 1) \
            <= opts.shift_min_mm:
        return guess  # small measured motion: constant velocity is within the capture range
    radius = {c: min(search_radius_px(cam, c_last, before, gap=gap, min_mm=opts.shift_min_mm,
                                      first_mm=opts.shift_first_mm, step_gap=step_gap),
                     min(cam.width, cam.height) // 4)
              for c, cam in cameras.items()}
    pred = predict_by_shift(
        cameras, bone, tf_last, guess[0], images_last, images_next,
        radius, min_correlation=opts.shift_min_correlation,
        max_reprojection_px=options.template.max_reprojection_px)
    info["shift"] = pred.to_json()
    if pred.tf_world_bone is None or not pred.moved_mm > opts.shift_apply_mm:
        return guess
    dist, angle = pose_jump(tf_last, pred.tf_world_bone, bone.centroid)
    rules = options.status
    if dist > rules.max_translation_mm * gap or angle > rules.max_rotation_deg * gap:
        info["shift"]["reason"] = f"motion {dist:.1f} mm / {angle:.1f} deg is implausible"
        return guess
    return pred.tf_world_bone, "shift"
