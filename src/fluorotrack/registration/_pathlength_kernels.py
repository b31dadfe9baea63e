"""Numba kernel of :mod:`~.pathlength_gradient`: the adjoint of the path-length raster.

The forward raster is :func:`fluorotrack.registration._kernels.path_length_image`; this
kernel walks the same pixels of the same triangles in the same order and accumulates the
derivative of ``sum_pixels weights * T`` with respect to every vertex's projected position
and depth (docs/registration.md, "Analytic gradient of `pathlength`").
"""

from __future__ import annotations

import numba
import numpy as np

from fluorotrack.registration._kernels import triangle_bounds


@numba.njit(cache=True)
def path_length_adjoint(
    uv: np.ndarray, depth: np.ndarray, faces: np.ndarray, x0: int, y0: int,
    weights: np.ndarray, out: np.ndarray, max_slope: float = np.inf,
) -> None:
    """Accumulate d(sum weights * T)/d(u, v, depth) of every vertex into ``out``.

    Inside a triangle seen with orientation ``s`` (+1 clockwise, -1 counter-clockwise in
    (u, v) with v down) a covered pixel centre ``p`` adds ``s * z(p)`` to ``T``, with
    ``z`` the plane through the corners' (position, depth). With the coverage fixed,
    ``dz(p)/d depth_k = w_k(p)`` and ``dz(p)/d x_k = -w_k(p) grad z`` (moving a corner by
    ``delta`` moves the barycentric coordinates as moving ``p`` by ``-w_k delta``).

    Parameters
    ----------
    uv : (N, 2) array of float64
        Projected vertices, full-image pixels.
    depth : (N,) array of float64
        Depth of each vertex (as given to the forward raster).
    faces : (M, 3) array of int64
        Triangles.
    x0, y0 : int
        Full-image pixel of ``weights[0, 0]``.
    weights : (H, W) array of float64
        d(value)/dT at every pixel of the ROI.
    out : (N, 3) array of float64
        Accumulator of (d/du, d/dv, d/d depth) per vertex, modified in place.
    max_slope : float, optional
        Largest ``|grad z|`` (depth per pixel) used for the corners' positions: a steeper
        (near edge-on) triangle's plane gradient is scaled down to it (``inf``: exact).
    """
    height, width = weights.shape
    for m in range(faces.shape[0]):
        ia = faces[m, 0]
        ib = faces[m, 1]
        ic = faces[m, 2]
        ax = uv[ia, 0] - x0
        ay = uv[ia, 1] - y0
        bx = uv[ib, 0] - x0
        by = uv[ib, 1] - y0
        cx = uv[ic, 0] - x0
        cy = uv[ic, 1] - y0
        sign, inv, i0, i1, j0, j1 = triangle_bounds(ax, ay, bx, by, cx, cy, width, height)
        if sign == 0.0 or i1 < i0 or j1 < j0:
            continue
        sa = 0.0
        sb = 0.0
        sc = 0.0
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                wa = ((bx - i) * (cy - j) - (by - j) * (cx - i)) * inv
                wb = ((cx - i) * (ay - j) - (cy - j) * (ax - i)) * inv
                wc = 1.0 - wa - wb
                if wa < 0.0 or wb < 0.0 or wc < 0.0:
                    continue
                g = weights[j, i]
                sa += g * wa
                sb += g * wb
                sc += g * wc
        if sa == 0.0 and sb == 0.0 and sc == 0.0:
            continue
        dac = depth[ia] - depth[ic]
        dbc = depth[ib] - depth[ic]
        gx = ((by - cy) * dac - (ay - cy) * dbc) * inv
        gy = ((ax - cx) * dbc - (bx - cx) * dac) * inv
        slope = np.sqrt(gx * gx + gy * gy)
        if slope > max_slope:
            gx *= max_slope / slope
            gy *= max_slope / slope
        out[ia, 0] -= sign * sa * gx
        out[ia, 1] -= sign * sa * gy
        out[ia, 2] += sign * sa
        out[ib, 0] -= sign * sb * gx
        out[ib, 1] -= sign * sb * gy
        out[ib, 2] += sign * sb
        out[ic, 0] -= sign * sc * gx
        out[ic, 1] -= sign * sc * gy
        out[ic, 2] += sign * sc


@numba.njit(cache=True, inline="always")
def _reflect_101(p: int, n: int) -> int:
    """OpenCV's BORDER_REFLECT_101 index (``borderInterpolate``), repeated reflections."""
    if n == 1:
        return 0
    while p < 0 or p >= n:
        if p < 0:
            p = -p
        else:
            p = 2 * n - p - 2
    return p


@numba.njit(cache=True)
def correlate_rows_adjoint(grad: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Adjoint of OpenCV's 1-D correlation along axis 0 with the reflect-101 border.

    The forward map is ``y[i] = sum_t kernel[t] x[reflect(i + t - c)]`` (``c`` the
    kernel's centre, as ``cv2.sepFilter2D`` with its default anchor and border); this
    returns ``x_bar[m] = sum over (i, t) with reflect(i + t - c) = m of kernel[t] grad[i]``.

    Parameters
    ----------
    grad : (N, W) array of float64
        Derivative with respect to the forward map's output.
    kernel : (K,) array of float64
        The correlation kernel (K odd).

    Returns
    -------
    (N, W) array of float64
    """
    n, w = grad.shape
    c = kernel.shape[0] // 2
    out = np.zeros((n, w))
    for i in range(n):
        for t in range(kernel.shape[0]):
            m = _reflect_101(i + t - c, n)
            k = kernel[t]
            for j in range(w):
                out[m, j] += k * grad[i, j]
    return out


@numba.njit(cache=True)
def correlate_cols_adjoint(grad: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """:func:`correlate_rows_adjoint` along axis 1 (the columns), without a transpose."""
    h, n = grad.shape
    c = kernel.shape[0] // 2
    out = np.zeros((h, n))
    index = np.empty((n, kernel.shape[0]), dtype=np.int64)
    for j in range(n):
        for t in range(kernel.shape[0]):
            index[j, t] = _reflect_101(j + t - c, n)
    for i in range(h):
        for j in range(n):
            g = grad[i, j]
            for t in range(kernel.shape[0]):
                out[i, index[j, t]] += kernel[t] * g
    return out


@numba.njit(cache=True)
def correlation(a: np.ndarray, norm_a: float, part: np.ndarray, scale: float,
                d_part: np.ndarray) -> float:
    """Pearson correlation of a centred frame part with a rendered part, and its derivative.

    Returns ``r = a . p / (norm_a |p|)`` with ``p = part - mean(part)`` (0 when either norm
    is 0) and, when ``scale != 0``, adds ``scale * dr/d part`` (centred) to ``d_part``.
    """
    n = part.size
    flat = part.ravel()
    fa = a.ravel()
    mean = 0.0
    for k in range(n):
        mean += flat[k]
    mean /= n
    pp = 0.0
    ap = 0.0
    for k in range(n):
        p = flat[k] - mean
        pp += p * p
        ap += fa[k] * p
    if norm_a <= 0.0 or pp <= 0.0:
        return 0.0
    norm_p = np.sqrt(pp)
    r = ap / (norm_a * norm_p)
    if scale == 0.0:
        return r
    out = d_part.ravel()
    ca = scale / (norm_a * norm_p)
    cp = scale * r / pp
    shift = 0.0
    for k in range(n):
        shift += ca * fa[k] - cp * (flat[k] - mean)
    shift /= n
    for k in range(n):
        out[k] += ca * fa[k] - cp * (flat[k] - mean) - shift
    return r
