"""Normalised cross-correlation template matching on OpenCV, with sub-pixel peaks.

Templates are small square patches cut out of one frame around a landmark's pixel position
and searched for in the next frame inside a window around a guess. Sizes are odd
(``2 r + 1``) so that a template has a centre pixel: the template pixel ``[r, r]`` sits on
the landmark. Pixel coordinates follow the package convention (``u`` = column, ``v`` = row,
``(0, 0)`` the centre of the top-left pixel, ``image[v, u]``).

The score is OpenCV's ``TM_CCOEFF_NORMED``, the zero-mean normalised cross-correlation in
``[-1, 1]``, which ignores affine changes of brightness and contrast. The peak is refined to
sub-pixel precision by fitting a parabola through the peak and its two neighbours along
each axis.

References
----------
.. [1] Brunelli R. Template matching techniques in computer vision: theory and practice.
   Wiley, 2009.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Template side of the paper (30 px) at its detector width (2688 px).
PAPER_TEMPLATE_PX = 30
PAPER_IMAGE_WIDTH_PX = 2688

#: Image windows whose grey-level standard deviation is below this fraction of the
#: template's cannot be a match (their normalised correlation is numerically meaningless).
MIN_WINDOW_STD_RATIO = 0.2


def template_size_for(width: int, *, paper_px: int = PAPER_TEMPLATE_PX, minimum: int = 9) -> int:
    """Return the odd template side (px) for an image ``width`` px wide.

    The paper's 30 px at 2688 px is scaled with the width, rounded to the nearest odd
    number and kept at least ``minimum``.

    Parameters
    ----------
    width : int
        Image width, px.
    paper_px : int, optional
        Template side at the paper's 2688 px width.
    minimum : int, optional
        Smallest side returned (made odd).

    Returns
    -------
    int
        Odd template side, px.
    """
    if width <= 0:
        raise ValueError(f"image width must be positive, got {width}")
    side = paper_px * width / PAPER_IMAGE_WIDTH_PX
    side = max(int(minimum), int(round(side)))
    return side if side % 2 == 1 else side + 1


def as_float_image(image: np.ndarray) -> np.ndarray:
    """Return a 2-D image as contiguous ``float32`` (what :func:`cv2.matchTemplate` takes).

    Parameters
    ----------
    image : (H, W) array
        Grayscale image of any real dtype.

    Returns
    -------
    (H, W) float32 array
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"expected a 2-D grayscale image, got shape {image.shape}")
    return np.ascontiguousarray(image, dtype=np.float32)


def extract_template(
    image: np.ndarray, uv: np.ndarray, size: int, *, min_std: float = 0.0
) -> np.ndarray | None:
    """Cut a ``size`` x ``size`` patch centred on the sub-pixel position ``uv``.

    Bilinear interpolation (:func:`cv2.getRectSubPix`) puts the patch's centre pixel exactly
    on ``uv``.

    Parameters
    ----------
    image : (H, W) array
        Source image.
    uv : (2,) array_like
        Patch centre ``(u, v)``, px.
    size : int
        Odd patch side, px.
    min_std : float, optional
        A patch whose grey-level standard deviation is not above this is flat (nothing to
        match: its correlation with anything would be noise) and rejected. Callers pass a
        fraction of the image's contrast (e.g. 2 % of its standard deviation).

    Returns
    -------
    (size, size) float32 array or None
        The patch, or None when it does not lie wholly inside the image or is flat.
    """
    if size % 2 != 1 or size < 3:
        raise ValueError(f"template size must be odd and >= 3, got {size}")
    img = as_float_image(image)
    u, v = float(uv[0]), float(uv[1])
    r = size // 2
    h, w = img.shape
    if not (np.isfinite(u) and np.isfinite(v)):
        return None
    if u - r < 0 or v - r < 0 or u + r > w - 1 or v + r > h - 1:
        return None
    patch = cv2.getRectSubPix(img, (size, size), (u, v))
    if not float(np.std(patch)) > max(float(min_std), 0.0):
        return None
    return patch


@dataclass(frozen=True)
class Match:
    """The outcome of one template search.

    Attributes
    ----------
    uv : (2,) ndarray
        Best position of the template centre, sub-pixel, px (NaN when not found).
    score : float
        Peak normalised cross-correlation in ``[-1, 1]`` (NaN when not found).
    runner_up : float
        Highest other local maximum (3 x 3) of the correlation in the window, the peak's
        neighbours excluded (-1 when there is none). A runner-up close to ``score`` means
        the match is ambiguous: the template sits on a straight edge (the aperture
        problem: a ridge of near-equal maxima) or on a repeated pattern.
    """

    uv: np.ndarray
    score: float
    runner_up: float = -1.0

    @property
    def distinctness(self) -> float:
        """``score - runner_up``: how much the peak stands out (NaN when not found)."""
        return float(self.score - self.runner_up)

    @property
    def found(self) -> bool:
        """True when a peak was found (it may still be below a caller's threshold)."""
        return bool(np.isfinite(self.score))


_NOT_FOUND = Match(uv=np.array([np.nan, np.nan]), score=float("nan"), runner_up=float("nan"))


def _parabola_offset(left: float, centre: float, right: float) -> float:
    denom = left - 2.0 * centre + right
    if denom >= 0.0 or not np.isfinite(denom):
        return 0.0
    return float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5))


def _ncc_surface(
    image: np.ndarray, template: np.ndarray, uv_guess: np.ndarray, radius: int
) -> tuple[np.ndarray, int, int] | None:
    """NCC of ``template`` at every centre within ``radius`` of ``uv_guess``.

    Returns the surface and the (u, v) of its element [0, 0], or None when the window
    leaves no room for the template.
    """
    img = as_float_image(image)
    tpl = as_float_image(template)
    s = tpl.shape[0]
    if tpl.shape != (s, s) or s % 2 != 1:
        raise ValueError(f"template must be square with an odd side, got {tpl.shape}")
    if radius < 1:
        raise ValueError(f"search radius must be >= 1 px, got {radius}")
    r = s // 2
    h, w = img.shape
    gu, gv = float(uv_guess[0]), float(uv_guess[1])
    if not (np.isfinite(gu) and np.isfinite(gv)):
        return None
    cu, cv = int(round(gu)), int(round(gv))
    # Range of template-centre positions searched, clipped to the image.
    u_lo, u_hi = max(cu - radius, r), min(cu + radius, w - 1 - r)
    v_lo, v_hi = max(cv - radius, r), min(cv + radius, h - 1 - r)
    if u_lo > u_hi or v_lo > v_hi:
        return None
    window = img[v_lo - r : v_hi + r + 1, u_lo - r : u_hi + r + 1]
    ncc = cv2.matchTemplate(window, tpl, cv2.TM_CCOEFF_NORMED)
    ncc = np.nan_to_num(ncc, nan=-1.0, posinf=-1.0, neginf=-1.0)
    # OpenCV returns 0 or +-1 where the image window is (nearly) flat; such positions
    # hold no evidence: rule out windows much flatter than the template.
    centred = window - np.float32(window.mean())
    box = np.ones_like(tpl)
    n_px = float(s * s)
    mean = cv2.matchTemplate(centred, box, cv2.TM_CCORR) / n_px
    mean_sq = cv2.matchTemplate(centred * centred, box, cv2.TM_CCORR) / n_px
    window_std = np.sqrt(np.maximum(mean_sq - mean * mean, 0.0))
    ncc[window_std < MIN_WINDOW_STD_RATIO * float(np.std(tpl))] = -1.0
    return np.minimum(ncc, 1.0), u_lo, v_lo


def _refine(ncc: np.ndarray, iv: int, iu: int, u0: int, v0: int) -> np.ndarray:
    peak = float(ncc[iv, iu])
    du = dv = 0.0
    if 0 < iu < ncc.shape[1] - 1:
        du = _parabola_offset(ncc[iv, iu - 1], peak, ncc[iv, iu + 1])
    if 0 < iv < ncc.shape[0] - 1:
        dv = _parabola_offset(ncc[iv - 1, iu], peak, ncc[iv + 1, iu])
    return np.array([u0 + iu + du, v0 + iv + dv], dtype=np.float64)


def _local_maxima(ncc: np.ndarray) -> np.ndarray:
    """Return the (iv, iu) of the 3 x 3 local maxima, best first (ties: raster order)."""
    is_max = (ncc >= cv2.dilate(ncc, np.ones((3, 3), np.uint8))) & (ncc > -1.0)
    iv, iu = np.nonzero(is_max)
    order = np.argsort(-ncc[iv, iu], kind="stable")
    return np.stack([iv[order], iu[order]], axis=1)


def match_template(
    image: np.ndarray,
    template: np.ndarray,
    uv_guess: np.ndarray,
    radius: int,
) -> Match:
    """Find ``template`` in ``image`` within ``radius`` px of ``uv_guess``.

    Parameters
    ----------
    image : (H, W) array
        Image to search.
    template : (s, s) array
        Template with odd side ``s`` (e.g. from :func:`extract_template`).
    uv_guess : (2,) array_like
        Expected position of the template centre, px.
    radius : int
        Half-width of the square search window around the rounded guess, px: positions
        within ``radius`` along each axis are tried.

    Returns
    -------
    Match
        Sub-pixel centre, peak correlation and runner-up; not found when the window leaves
        no room for the template inside the image.
    """
    surface = _ncc_surface(image, template, uv_guess, radius)
    if surface is None:
        return _NOT_FOUND
    ncc, u0, v0 = surface
    iv, iu = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
    uv = _refine(ncc, iv, iu, u0, v0)
    # Runner-up: the best *other* local maximum (3 x 3), the peak's neighbours excluded.
    local_max = ncc >= cv2.dilate(ncc, np.ones((3, 3), np.uint8))
    local_max[max(iv - 1, 0) : iv + 2, max(iu - 1, 0) : iu + 2] = False
    others = ncc[local_max]
    runner_up = float(others.max()) if others.size else -1.0
    return Match(uv=uv, score=float(ncc[iv, iu]), runner_up=runner_up)


def match_template_peaks(
    image: np.ndarray,
    template: np.ndarray,
    uv_guess: np.ndarray,
    radius: int,
    *,
    n_peaks: int = 5,
    min_score: float = -1.0,
    min_separation: float | None = None,
) -> list[Match]:
    """Return the best few distinct correlation peaks of ``template`` near ``uv_guess``.

    Where the best peak alone is ambiguous (an edge, a repeated pattern, a static
    background that the template also contains), a caller can choose among the candidates
    with other evidence (e.g. epipolar consistency with another view).

    Parameters
    ----------
    image, template, uv_guess, radius
        As in :func:`match_template`.
    n_peaks : int, optional
        Most peaks returned.
    min_score : float, optional
        Peaks with a lower correlation are left out.
    min_separation : float, optional
        Peaks closer than this (px) to a better one are left out; default a quarter of the
        template side (at least 2 px).

    Returns
    -------
    list of Match
        Sub-pixel peaks, best first; ``runner_up`` of each is the next peak's score (-1 for
        the last).
    """
    surface = _ncc_surface(image, template, uv_guess, radius)
    if surface is None:
        return []
    ncc, u0, v0 = surface
    sep = max(2.0, template.shape[0] / 4.0) if min_separation is None else float(min_separation)
    kept: list[np.ndarray] = []
    for iv, iu in _local_maxima(ncc):
        if ncc[iv, iu] < min_score or len(kept) >= n_peaks:
            break
        if any(abs(iv - k[0]) < sep and abs(iu - k[1]) < sep for k in kept):
            continue
        kept.append(np.array([iv, iu]))
    scores = [float(ncc[iv, iu]) for iv, iu in kept]
    return [
        Match(uv=_refine(ncc, iv, iu, u0, v0), score=scores[i],
              runner_up=scores[i + 1] if i + 1 < len(scores) else -1.0)
        for i, (iv, iu) in enumerate(kept)
    ]


def corner_response(image: np.ndarray, *, block_size: int = 5, sigma: float = 1.0) -> np.ndarray:
    """Return the Shi-Tomasi corner response (smallest structure-tensor eigenvalue).

    High where the image varies in two directions, i.e. where a template can be located
    in both ``u`` and ``v`` (the criterion of :func:`cv2.goodFeaturesToTrack`).

    Parameters
    ----------
    image : (H, W) array
        Grayscale image; it is scaled to ``[0, 1]`` first, so the response does not depend
        on the dtype.
    block_size : int, optional
        Neighbourhood of the structure tensor, px.
    sigma : float, optional
        Gaussian pre-smoothing, px (0: none).

    Returns
    -------
    (H, W) float32 array
    """
    img = as_float_image(image)
    lo, hi = float(img.min()), float(img.max())
    img = (img - lo) / (hi - lo) if hi > lo else np.zeros_like(img)
    if sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    return cv2.cornerMinEigenVal(img, int(block_size), ksize=3)
