"""2D homographies, e.g. the linear (trapezoid) correction of a fluoroscopic image.

``[u' s, v' s, s]^T = H [u, v, 1]^T``; pixels follow the package convention (u column,
v row, (0, 0) the centre of the top-left pixel). Estimated by the normalised DLT and
returned with ``H[2, 2] = 1`` (or unit Frobenius norm when ``H[2, 2]`` is 0).
"""

from __future__ import annotations

import numpy as np

from fluorotrack.errors import CalibrationError, InputError
from fluorotrack.geometry._checks import as_array

__all__ = ["apply_homography", "estimate_homography"]


def _normalizer_2d(points: np.ndarray) -> np.ndarray:
    centroid = points.mean(axis=0)
    mean_dist = np.linalg.norm(points - centroid, axis=1).mean()
    s = np.sqrt(2.0) / mean_dist if mean_dist > 0 else 1.0
    return np.array([[s, 0.0, -s * centroid[0]], [0.0, s, -s * centroid[1]], [0.0, 0.0, 1.0]])


def estimate_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Estimate the homography mapping ``src`` pixels onto ``dst`` (normalised DLT).

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Corresponding pixels, N >= 4, no three of the four (or all N) collinear.

    Returns
    -------
    (3, 3) ndarray
        ``H`` with ``H[2, 2] = 1`` (unit Frobenius norm if ``H[2, 2]`` vanishes).

    Raises
    ------
    CalibrationError
        Fewer than 4 correspondences or a degenerate (e.g. collinear) configuration.

    References
    ----------
    Hartley R, Zisserman A. Multiple View Geometry in Computer Vision, 2nd ed., 2004,
    algorithm 4.2.
    """
    a = as_array(src, "src", (None, 2), max_ndim=2)
    b = as_array(dst, "dst", (None, 2), max_ndim=2)
    if a.shape != b.shape:
        raise InputError(f"src and dst: {a.shape[0]} and {b.shape[0]} points differ")
    n = a.shape[0]
    if n < 4:
        raise CalibrationError(f"homography: {n} correspondences, at least 4 are needed")
    Ta, Tb = _normalizer_2d(a), _normalizer_2d(b)
    x = np.column_stack([a, np.ones(n)]) @ Ta.T
    y = np.column_stack([b, np.ones(n)]) @ Tb.T
    A = np.zeros((max(2 * n, 9), 9))  # a zero row for n = 4 keeps the null vector in vt
    A[0 : 2 * n : 2, 3:6] = -x
    A[0 : 2 * n : 2, 6:9] = y[:, 1:2] * x
    A[1 : 2 * n : 2, 0:3] = x
    A[1 : 2 * n : 2, 6:9] = -y[:, 0:1] * x
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] < 1e-8 * sv[0]:
        raise CalibrationError(
            f"homography: the {n} correspondences are degenerate (collinear points?)"
        )
    H = np.linalg.solve(Tb, vt[-1].reshape(3, 3) @ Ta)
    if abs(H[2, 2]) > 1e-12 * np.linalg.norm(H):
        return H / H[2, 2]
    return H / np.linalg.norm(H)


def apply_homography(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Map pixels through a homography.

    Parameters
    ----------
    H : (3, 3) array_like
    uv : (N, 2) array_like
        Pixels (any leading shape ``(..., 2)``).

    Returns
    -------
    (N, 2) ndarray
        Mapped pixels; NaN where a point maps to infinity.
    """
    H = as_array(H, "H", (3, 3), max_ndim=2)
    pix = as_array(uv, "uv", (2,), min_ndim=1)
    h = pix @ H[:, :2].T + H[:, 2]
    w = h[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = h[..., :2] / w
    out[np.broadcast_to(w == 0, out.shape)] = np.nan
    return out
