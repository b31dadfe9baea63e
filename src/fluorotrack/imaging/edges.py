"""Edge images of fluoroscopic frames: windowing, Gaussian + Canny, short-segment removal.

This is the image side of the edge-matching registration of Ito et al. (2015): every
frame of every camera is turned once into a binary edge image ``F`` that the optimiser
correlates with the virtual contour image of each bone.

Windowing of 16-bit frames
--------------------------
Canny thresholds are defined on 8-bit images (the paper uses 20/30 for the left and
10/20 for the right view). A frame of any other dtype is mapped linearly to 0..255 by
:func:`to_8bit`: the window is ``(lo, hi)`` given by the caller or, by default, the
0.5th and 99.5th percentiles of the frame's finite pixels (robust to a few hot or dead
pixels and to collimator borders); values outside the window are clipped. 8-bit frames
are used as they are unless a window is given.

Edge image
----------
:func:`edge_image` windows the frame to the 0..255 scale *without rounding*
(:func:`to_8bit_float`), applies a Gaussian filter (``sigma`` px), takes 3x3 Sobel
gradients and runs OpenCV's Canny detector on them (hysteresis thresholds ``low``/``high``
on the 8-bit scale, L1 gradient magnitude as in OpenCV's default; for an 8-bit frame this
is ``cv2.Canny`` of the blurred frame, for a 16-bit frame weak edges are not lost to
8-bit rounding), and removes connected edge segments (8-connected
components) with fewer than ``min_length`` pixels. The paper keeps segments of at least
10 px at a detector width of 2688 px; :func:`scaled_length` scales such a length to
another width.
"""

from __future__ import annotations

import cv2
import numpy as np

from fluorotrack.errors import InputError

#: Detector width (px) at which the paper's pixel lengths are given.
PAPER_WIDTH_PX = 2688

#: The paper's minimum edge-segment length in fluoroscopic edge images, px at 2688 px.
PAPER_MIN_EDGE_PX = 10.0

#: The paper's minimum contour-segment length in virtual images, px at 2688 px.
PAPER_MIN_CONTOUR_PX = 100.0

#: Default Canny thresholds (low, high) on the 8-bit scale (the paper's left view).
DEFAULT_CANNY = (20.0, 30.0)

#: Default Gaussian sigma in px before Canny.
DEFAULT_SIGMA = 1.0


def scaled_length(length_px: float, width: int, *, reference_width: int = PAPER_WIDTH_PX) -> float:
    """Scale a pixel length given at ``reference_width`` to an image ``width`` px wide.

    Parameters
    ----------
    length_px : float
        Length in pixels at the reference width (e.g. the paper's 10 px).
    width : int
        Width in pixels of the images at hand.
    reference_width : int, optional
        Width at which ``length_px`` is given (default 2688, the paper's detector).

    Returns
    -------
    float
        ``length_px * width / reference_width``.
    """
    return float(length_px) * float(width) / float(reference_width)


def to_8bit(
    image: np.ndarray,
    window: tuple[float, float] | None = None,
    *,
    percentiles: tuple[float, float] = (0.5, 99.5),
) -> np.ndarray:
    """Window a grayscale image linearly to ``uint8``.

    Parameters
    ----------
    image : (H, W) array
        Grayscale frame of any real dtype.
    window : (lo, hi), optional
        Intensities mapped to 0 and 255. Default: the ``percentiles`` of the finite
        pixels; a ``uint8`` image without a window is returned unchanged.
    percentiles : (float, float), optional
        Percentiles that define the default window.

    Returns
    -------
    (H, W) array of uint8
        ``clip((image - lo) / (hi - lo), 0, 1) * 255``, rounded. A constant image
        (``hi <= lo``) maps to zeros.
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise InputError(f"image: expected a 2D grayscale array, got shape {image.shape}")
    if window is None and image.dtype == np.uint8:
        return image
    data = image.astype(np.float32, copy=False)
    lo, hi = _window(data, window, percentiles)
    if not hi > lo:
        return np.zeros(image.shape, dtype=np.uint8)
    scaled = (np.nan_to_num(data, nan=lo) - lo) * (255.0 / (hi - lo))
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)


def to_8bit_float(
    image: np.ndarray,
    window: tuple[float, float] | None = None,
    *,
    percentiles: tuple[float, float] = (0.5, 99.5),
) -> np.ndarray:
    """Window a grayscale image linearly to the 0..255 scale, as float32 (not rounded).

    Same window as :func:`to_8bit` (a ``uint8`` image without a window is only
    converted); used by :func:`edge_image` so that weak edges survive the windowing.

    Parameters
    ----------
    image : (H, W) array
        Grayscale frame.
    window : (lo, hi), optional
        Intensities mapped to 0 and 255 (default: the ``percentiles``).
    percentiles : (float, float), optional
        Percentiles that define the default window.

    Returns
    -------
    (H, W) array of float32
        Values in [0, 255].
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise InputError(f"image: expected a 2D grayscale array, got shape {image.shape}")
    data = image.astype(np.float32)
    if window is None and image.dtype == np.uint8:
        return data
    lo, hi = _window(data, window, percentiles)
    if not hi > lo:
        return np.zeros(image.shape, dtype=np.float32)
    scaled = (np.nan_to_num(data, nan=lo) - lo) * np.float32(255.0 / (hi - lo))
    return np.clip(scaled, 0.0, 255.0).astype(np.float32)


def _window(
    data: np.ndarray, window: tuple[float, float] | None, percentiles: tuple[float, float]
) -> tuple[float, float]:
    if window is not None:
        return float(window[0]), float(window[1])
    finite = data[np.isfinite(data)]
    if finite.size == 0:
        return 0.0, 0.0
    lo, hi = (float(p) for p in np.percentile(finite, percentiles))
    return lo, hi


def remove_short_segments(edges: np.ndarray, min_length: float) -> np.ndarray:
    """Remove 8-connected edge segments with fewer than ``min_length`` pixels.

    Parameters
    ----------
    edges : (H, W) array
        Edge image; non-zero pixels are edges.
    min_length : float
        Minimum number of pixels a connected segment needs to be kept.

    Returns
    -------
    (H, W) array of uint8
        The kept edges as 255, everything else 0.
    """
    binary = (np.asarray(edges) > 0).astype(np.uint8)
    if min_length <= 1:
        return binary * np.uint8(255)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_length
    keep[0] = False
    return (keep[labels] * 255).astype(np.uint8)


def warp_trapezoid(image: np.ndarray, homography: np.ndarray) -> np.ndarray:
    """Apply a raw-to-corrected trapezoid homography to an image (same size, bilinear).

    Parameters
    ----------
    image : (H, W) array
        Raw frame.
    homography : (3, 3) array
        Maps raw pixel coordinates (u, v) to corrected ones.

    Returns
    -------
    (H, W) array
        The corrected frame, same dtype; pixels that map from outside the raw frame
        take the nearest border value.
    """
    homography = np.asarray(homography, dtype=np.float64)
    if homography.shape != (3, 3):
        raise InputError(f"trapezoid: expected a (3, 3) homography, got {homography.shape}")
    image = np.asarray(image)
    work = image if image.dtype in (np.uint8, np.uint16, np.float32) else image.astype(np.float32)
    height, width = image.shape
    return cv2.warpPerspective(
        work, homography, (width, height), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def edge_image(
    image: np.ndarray,
    *,
    low: float = DEFAULT_CANNY[0],
    high: float = DEFAULT_CANNY[1],
    sigma: float = DEFAULT_SIGMA,
    min_length: float | None = None,
    window: tuple[float, float] | None = None,
) -> np.ndarray:
    """Binary edge image ``F`` of a frame: window to 8 bits, Gaussian, Canny, filter.

    Parameters
    ----------
    image : (H, W) array
        Grayscale frame (uint8, uint16 or float).
    low, high : float, optional
        Canny hysteresis thresholds on the 8-bit scale (default 20 and 30).
    sigma : float, optional
        Gaussian standard deviation in px applied before Canny (0 disables it).
    min_length : float, optional
        Connected edge segments with fewer pixels are removed. Default: the paper's
        10 px scaled to the image width (:func:`scaled_length`).
    window : (lo, hi), optional
        Windowing of non-8-bit frames (see :func:`to_8bit`).

    Returns
    -------
    (H, W) array of uint8
        255 on edges, 0 elsewhere.
    """
    if not (0 <= low <= high):
        raise InputError(f"canny thresholds: need 0 <= low <= high, got {low}, {high}")
    work = to_8bit_float(image, window)
    if sigma > 0:
        work = cv2.GaussianBlur(work, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma))
    # Canny on the float image's Sobel gradients (the 8-bit scale, not re-quantised): the
    # same thresholds as cv2.Canny on an 8-bit image, without losing weak edges to rounding
    dx = np.rint(cv2.Sobel(work, cv2.CV_32F, 1, 0, ksize=3)).astype(np.int16)
    dy = np.rint(cv2.Sobel(work, cv2.CV_32F, 0, 1, ksize=3)).astype(np.int16)
    edges = cv2.Canny(dx, dy, float(low), float(high))
    if min_length is None:
        min_length = scaled_length(PAPER_MIN_EDGE_PX, work.shape[1])
    return remove_short_segments(edges, min_length)


def gradient_magnitude(
    image: np.ndarray,
    *,
    sigma: float = DEFAULT_SIGMA,
    window: tuple[float, float] | None = None,
) -> np.ndarray:
    """Gradient magnitude of a frame on the 8-bit scale (window, Gaussian, 3x3 Sobel).

    Parameters
    ----------
    image : (H, W) array
        Grayscale frame.
    sigma : float, optional
        Gaussian standard deviation in px (0 disables it).
    window : (lo, hi), optional
        Windowing (see :func:`to_8bit`).

    Returns
    -------
    (H, W) array of float32
        ``hypot(Sobel_x, Sobel_y)`` of the windowed, blurred frame.
    """
    work = to_8bit_float(image, window)
    if sigma > 0:
        work = cv2.GaussianBlur(work, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma))
    gx = cv2.Sobel(work, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(work, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.magnitude(gx, gy)
