"""Coarse images of a frame and of a bone group, and their gradient correlation.

The search of :mod:`fluorotrack.initialization.search` scores a rigid group of bones on
down-sampled views: each camera's attenuation image (the registration's, bone bright) is
reduced by area averaging to about ``mm_per_px`` millimetres per pixel at the bones, and
the group's summed path-length image is rasterised directly at that size (the projection
matrix scaled to the coarse pixels). The score of a camera is the gradient correlation used
by the ``pathlength`` registration (mean of the Pearson correlations of the x and of the y
Sobel derivatives), so the search and the refinement agree on what a match is; the
correlation over every 2-D shift at once is OpenCV's ``TM_CCOEFF_NORMED`` template match.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.imaging.field import exposed_field
from fluorotrack.models.bone import BoneModel
from fluorotrack.registration import _kernels
from fluorotrack.registration.contours import Roi, project
from fluorotrack.registration.drr_levels import full_scale


def scaled_projection(P: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Projection onto an image reduced ``fx`` times in width and ``fy`` in height.

    Pixel centres map as ``u' = (u + 0.5) / fx - 0.5`` (and likewise ``v``), the
    convention of area-averaging resizes.
    """
    S = np.array([[1.0 / fx, 0.0, 0.5 / fx - 0.5], [0.0, 1.0 / fy, 0.5 / fy - 0.5],
                  [0.0, 0.0, 1.0]])
    return S @ np.asarray(P, dtype=np.float64)


def _sobel(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3),
            cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3))


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a = a.ravel() - a.mean()
    b = b.ravel() - b.mean()
    den = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    return float(np.dot(a, b)) / den if den > 0 else 0.0


@dataclass(eq=False)
class CoarseView:
    """One camera's frame at a coarse scale.

    Attributes
    ----------
    name : str
        Camera name.
    P : (3, 4) ndarray
        World mm to coarse pixels.
    source : (3,) ndarray
        X-ray source, world mm.
    gx, gy : (h, w) float32 ndarray
        Sobel derivatives of the blurred coarse attenuation image.
    sigma : float
        Gaussian blur (coarse px) applied to the image and to rendered path lengths.
    """

    name: str
    P: np.ndarray
    source: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    sigma: float

    @property
    def shape(self) -> tuple[int, int]:
        """``(h, w)`` of the coarse image."""
        return self.gx.shape  # type: ignore[return-value]


def coarse_field(field: np.ndarray | None, size: tuple[int, int]) -> np.ndarray | None:
    """Reduce a full-size exposed field (:func:`~fluorotrack.imaging.field.exposed_field`).

    Parameters
    ----------
    field : (H, W) bool array or None
        True inside the image intensifier's field; None: the frame has no dark surround.
    size : (w, h)
        The coarse image's size.

    Returns
    -------
    (h, w) uint8 ndarray or None
        1 where the coarse pixel lies wholly inside the field (area average of 1).
    """
    if field is None:
        return None
    mask = np.asarray(field, dtype=np.float32)
    if mask.shape[::-1] != tuple(size):
        mask = cv2.resize(mask, size, interpolation=cv2.INTER_AREA)
    return (mask >= 0.999).astype(np.uint8)


def body_mask(image: np.ndarray, erode_px: int, min_area_px: float = 0.0,
              inside: np.ndarray | None = None) -> np.ndarray | None:
    """Pixels of the subject, eroded, where the image also shows air; None where it does not.

    Air is taken to be present when at least 5 % of the pixels lie within 3 % of the
    intensity range from the darkest value (attenuation images: air is darkest); the
    subject is then what Otsu's threshold puts above the air, eroded by ``erode_px`` so
    that the strong skin-to-air edge does not count as a bone edge. A subject smaller than
    ``min_area_px`` is taken to be the bones alone (no soft tissue around them): None.
    ``inside`` (1 = in the exposed field, :func:`coarse_field`) restricts all of this to
    the field; the subject mask is 0 outside it.
    """
    field = np.ones(image.shape, bool) if inside is None else inside.astype(bool)
    values = image[field]
    if values.size == 0:
        return None
    lo, hi = float(values.min()), float(values.max())
    if hi <= lo or np.mean(values <= lo + 0.03 * (hi - lo)) < 0.05:
        return None
    u8 = np.round(255.0 * np.clip((image - lo) / (hi - lo), 0.0, 1.0)).astype(np.uint8)
    level, _ = cv2.threshold(u8[field].reshape(-1, 1), 0, 1,
                             cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    mask = ((u8 > level) & field).astype(np.uint8)
    if float(mask.sum()) < min_area_px:
        return None
    if erode_px > 0:
        mask = cv2.erode(mask, np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8))
    return mask.astype(np.float32)


def coarse_view(name: str, camera: Camera, attenuation: np.ndarray, factor: float, *,
                sigma: float = 1.0, mask_erode_px: int = 0, mask_min_area_px: float = 0.0,
                field: np.ndarray | None = None) -> CoarseView:
    """Reduce one camera's attenuation image ``factor`` times (area average) and differentiate.

    Parameters
    ----------
    name : str
        Camera name.
    camera : Camera
        Full-size calibration.
    attenuation : (H, W) array
        The registration's attenuation image (bone bright).
    factor : float
        Reduction (>= 1).
    sigma : float, optional
        Gaussian blur after the reduction, coarse px.
    mask_erode_px : int, optional
        Erosion of the subject's mask (:func:`body_mask`); the gradients outside the eroded
        mask are set to 0. Negative: no mask.
    mask_min_area_px : float, optional
        Smallest subject (coarse px) the mask is used for (:func:`body_mask`).
    field : (H, W) bool array, optional
        The full-size frame's exposed field (:func:`~fluorotrack.imaging.field.exposed_field`
        of the trapezoid-corrected raw frame); None: no image intensifier's surround.

    Returns
    -------
    CoarseView
        Where ``field`` is given, the gradients outside the field and within
        ``3 + 2 sigma`` px of its rim are 0 whatever ``mask_erode_px`` says.
    """
    image = np.asarray(attenuation, dtype=np.float32)
    h, w = image.shape
    factor = max(float(factor), 1.0)
    size = (max(int(round(w / factor)), 16), max(int(round(h / factor)), 16))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA) if factor > 1 else image
    field = coarse_field(field, size)
    if field is not None and field.any():
        small = np.where(field > 0, small, np.float32(np.median(small[field > 0])))
    if sigma > 0:
        small = cv2.GaussianBlur(small, (0, 0), sigmaX=sigma, sigmaY=sigma)
    gx, gy = _sobel(small)
    mask = body_mask(small, mask_erode_px, mask_min_area_px, inside=field) \
        if mask_erode_px >= 0 else None
    if field is not None:
        rim = int(np.ceil(3.0 + 2.0 * sigma))
        inner = cv2.erode(field, np.ones((2 * rim + 1, 2 * rim + 1), np.uint8))
        mask = inner.astype(np.float32) if mask is None else mask * inner
    if mask is not None:
        gx, gy = gx * mask, gy * mask
    P = scaled_projection(camera.P, w / size[0], h / size[1])
    return CoarseView(name, P, np.asarray(camera.source_position, dtype=np.float64), gx, gy,
                      float(sigma))


def px_per_mm(camera: Camera, point: np.ndarray) -> float:
    """Pixels per mm of a full-size camera at a world point (focal length over distance)."""
    K, _, _ = camera.krt()
    return float(0.5 * (K[0, 0] + K[1, 1]) / np.linalg.norm(point - camera.source_position))


def group_roi(view: CoarseView, bones: Sequence[BoneModel], poses: Sequence[np.ndarray],
              margin_px: float) -> Roi:
    """Bounding box of the group's projected vertices plus a margin (not clipped)."""
    uv = np.concatenate([project(view.P, b.vertices @ tf[:3, :3].T + tf[:3, 3])
                         for b, tf in zip(bones, poses, strict=True)])
    lo = np.floor(uv.min(axis=0) - margin_px).astype(int)
    hi = np.ceil(uv.max(axis=0) + margin_px).astype(int)
    return Roi(int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))


def render_group(view: CoarseView, bones: Sequence[BoneModel], poses: Sequence[np.ndarray],
                 roi: Roi) -> np.ndarray:
    """Return the bones' summed path length (mm) through each pixel of ``roi``, blurred."""
    out = np.zeros((roi.height, roi.width))
    for bone, tf in zip(bones, poses, strict=True):
        pts = bone.vertices @ tf[:3, :3].T + tf[:3, 3]
        uv = project(view.P, pts)
        depth = np.linalg.norm(pts - view.source, axis=1)
        depth -= depth.mean()
        _kernels.path_length_image(np.ascontiguousarray(uv[bone.faces]),
                                   np.ascontiguousarray(depth[bone.faces]), roi.x0, roi.y0, out)
    out32 = out.astype(np.float32)
    if view.sigma > 0:
        out32 = cv2.GaussianBlur(out32, (0, 0), sigmaX=view.sigma, sigmaY=view.sigma)
    return out32


def _clip(roi: Roi, shape: tuple[int, int]) -> tuple[slice, slice, slice, slice] | None:
    h, w = shape
    x0, y0 = max(roi.x0, 0), max(roi.y0, 0)
    x1, y1 = min(roi.x0 + roi.width, w), min(roi.y0 + roi.height, h)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    return (slice(y0, y1), slice(x0, x1),
            slice(y0 - roi.y0, y1 - roi.y0), slice(x0 - roi.x0, x1 - roi.x0))


def view_score(view: CoarseView, bones: Sequence[BoneModel], poses: Sequence[np.ndarray],
               roi: Roi) -> float:
    """Gradient correlation (in [-1, 1]) of the group's path length and the frame over ``roi``.

    The part of ``roi`` outside the image is left out; 0 when too little of it is inside.
    """
    cut = _clip(roi, view.shape)
    if cut is None:
        return 0.0
    iy, ix, ty, tx = cut
    tgx, tgy = _sobel(render_group(view, bones, poses, roi))
    return 0.5 * (_corr(view.gx[iy, ix], tgx[ty, tx]) + _corr(view.gy[iy, ix], tgy[ty, tx]))


@dataclass(eq=False)
class ShiftMap:
    """Gradient correlation of a rendered template at every 2-D shift in one view.

    Attributes
    ----------
    ncc : (h', w') float32 ndarray
        ``ncc[y, x]``: correlation with the template's top-left corner at pixel ``(x, y)``.
    x0, y0 : int
        Where the template was rendered (its top-left corner, coarse px).
    """

    ncc: np.ndarray
    x0: int
    y0: int

    def at(self, shift: np.ndarray) -> np.ndarray:
        """Correlation at integer-rounded shifts ``(N, 2)`` (u, v); -1 outside the map."""
        x = np.rint(self.x0 + shift[:, 0]).astype(int)
        y = np.rint(self.y0 + shift[:, 1]).astype(int)
        h, w = self.ncc.shape
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        out = np.full(len(shift), -1.0)
        out[inside] = self.ncc[y[inside], x[inside]]
        return out

    def peaks(self, count: int, radius: int) -> np.ndarray:
        """Return the ``count`` best local maxima, ``radius`` px apart, as shifts (u, v)."""
        radius = max(int(radius), 1)
        size = 2 * radius + 1
        local = self.ncc >= cv2.dilate(self.ncc, np.ones((size, size), np.uint8))
        ys, xs = np.nonzero(local)
        chosen: list[tuple[int, int]] = []
        for i in np.argsort(-self.ncc[ys, xs]):  # a plateau gives one peak, not many
            if all(max(abs(xs[i] - x), abs(ys[i] - y)) > radius for x, y in chosen):
                chosen.append((int(xs[i]), int(ys[i])))
                if len(chosen) >= count:
                    break
        xy = np.array(chosen, dtype=np.float64).reshape(-1, 2)
        return xy - np.array([self.x0, self.y0], dtype=np.float64)


def floored_ncc(image: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation at every shift, the window's energy floored at the median's.

    As OpenCV's ``TM_CCOEFF_NORMED`` (the template's top-left corner at each pixel), except
    that a window whose variance is below the median window variance of the image is
    normalised by the median: a window of air or of a masked region holds almost no
    gradient, and the plain normalisation would score a few matching pixels there as highly
    as a whole matching bone.
    """
    t = template.astype(np.float32) - np.float32(template.mean())
    t_norm = float(np.sqrt(np.dot(t.ravel(), t.ravel())))
    num = cv2.matchTemplate(image, t, cv2.TM_CCORR).astype(np.float64)
    th, tw = template.shape
    h, w = num.shape
    s1 = cv2.integral(image, sdepth=cv2.CV_64F)
    s2 = cv2.integral(np.square(image, dtype=np.float32), sdepth=cv2.CV_64F)

    def window(s: np.ndarray) -> np.ndarray:
        return s[th:th + h, tw:tw + w] - s[:h, tw:tw + w] - s[th:th + h, :w] + s[:h, :w]

    var = np.maximum(window(s2) - window(s1) ** 2 / (th * tw), 0.0)
    positive = var[var > 0]
    floor = float(np.median(positive)) if positive.size else 0.0
    den = t_norm * np.sqrt(np.maximum(var, floor))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den > 0, num / den, 0.0)
    return out.astype(np.float32)


def shift_map(view: CoarseView, template: np.ndarray, roi: Roi) -> ShiftMap | None:
    """Correlate a rendered template (over ``roi``) with the view at every shift.

    The correlation of each derivative is :func:`floored_ncc`. Returns None when the
    template is as large as the image or has no gradient.
    """
    h, w = view.shape
    if template.shape[0] >= h or template.shape[1] >= w:
        return None
    tgx, tgy = _sobel(template)
    if not np.any(tgx) or not np.any(tgy):
        return None
    ncc = 0.5 * (floored_ncc(view.gx, tgx) + floored_ncc(view.gy, tgy))
    return ShiftMap(np.nan_to_num(ncc, nan=-1.0), roi.x0, roi.y0)


def coarse_views(registrar: object, images: Mapping[str, np.ndarray], cameras: Mapping[str, Camera],
                 centre: np.ndarray, mm_per_px: float, *, mask_mm: float = 8.0,
                 group_radius_mm: float = 0.0) -> dict[str, CoarseView]:
    """Coarse views of a frame at about ``mm_per_px`` mm per pixel at ``centre``.

    Parameters
    ----------
    registrar : FrameRegistrar
        Gives the attenuation images (trapezoid, window, negation, blur).
    images : mapping of str to (H, W) array
        Raw frame per camera.
    cameras : mapping of str to Camera
        Full-size cameras.
    centre : (3,) array
        Where the scale is taken (the group's expected centre), world mm.
    mm_per_px : float
        Target pixel size at ``centre``.
    mask_mm : float, optional
        Erosion of the subject's mask, mm at ``centre`` (:func:`body_mask`); negative: none.
    group_radius_mm : float, optional
        Radius of the bones' group: the mask is used only for a subject larger than 2 disks
        of that radius (else the images show the bones alone).

    Returns
    -------
    dict of str to CoarseView
    """
    out = {}
    for c, cam in cameras.items():
        factor = mm_per_px * px_per_mm(cam, np.asarray(centre, dtype=np.float64))
        att = registrar.attenuation_image(c, images[c])  # type: ignore[attr-defined]
        # the registration's own check and trapezoid correction of the raw frame, whose
        # intensifier surround exposed_field finds as the drr registration does
        raw = registrar.checked_frame(c, images[c])  # type: ignore[attr-defined]
        field = exposed_field(raw, full_scale=full_scale(images[c]))
        erode = int(round(mask_mm / mm_per_px)) if mask_mm >= 0 else -1
        area = 2.0 * np.pi * (group_radius_mm / mm_per_px) ** 2
        out[c] = coarse_view(c, cam, att, factor, mask_erode_px=erode, mask_min_area_px=area,
                             field=field)
    return out
