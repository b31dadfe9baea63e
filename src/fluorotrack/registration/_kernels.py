"""Numba kernels of the registration (loops only; wrappers in the documented modules)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _find(parent: np.ndarray, a: int) -> int:
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@numba.njit(cache=True)
def chain_lengths(edges: np.ndarray, n_nodes: int, lengths: np.ndarray) -> np.ndarray:
    """Total length of the connected chain each edge belongs to.

    Parameters
    ----------
    edges : (K, 2) array of int64
        Node indices (0 .. n_nodes - 1) of each edge.
    n_nodes : int
        Number of nodes.
    lengths : (K,) array of float64
        Length of each edge.

    Returns
    -------
    (K,) array of float64
        For every edge, the summed length of all edges connected to it through shared
        nodes (its own included).
    """
    parent = np.arange(n_nodes)
    for e in range(edges.shape[0]):
        ra = _find(parent, edges[e, 0])
        rb = _find(parent, edges[e, 1])
        if ra != rb:
            parent[rb] = ra
    total = np.zeros(n_nodes)
    roots = np.empty(edges.shape[0], dtype=np.int64)
    for e in range(edges.shape[0]):
        r = _find(parent, edges[e, 0])
        roots[e] = r
        total[r] += lengths[e]
    out = np.empty(edges.shape[0])
    for e in range(edges.shape[0]):
        out[e] = total[roots[e]]
    return out


@numba.njit(cache=True, inline="always")
def triangle_bounds(ax: float, ay: float, bx: float, by: float, cx: float, cy: float,
                    width: int, height: int) -> tuple[float, float, int, int, int, int]:
    """Return the set-up of one projected triangle for the rasterisers (ROI pixels).

    Returns ``(sign, inv, i0, i1, j0, j1)``: ``sign`` +1 for a clockwise triangle (in (u, v)
    with v down), -1 counter-clockwise, 0 for a degenerate one (zero area: skip it);
    ``inv`` = 1 / twice the signed area (the barycentric weights' scale); the pixel columns
    ``i0..i1`` and rows ``j0..j1`` whose centres can lie inside, clipped to the ROI (empty
    when ``i1 < i0`` or ``j1 < j0``). :func:`path_length_image` and its adjoint
    (:mod:`._pathlength_kernels`) share it, so both walk the same pixels.
    """
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if area == 0.0:
        return 0.0, 0.0, 0, -1, 0, -1
    sign = 1.0 if area > 0 else -1.0
    i0 = max(int(np.ceil(min(ax, bx, cx))), 0)
    i1 = min(int(np.floor(max(ax, bx, cx))), width - 1)
    j0 = max(int(np.ceil(min(ay, by, cy))), 0)
    j1 = min(int(np.floor(max(ay, by, cy))), height - 1)
    return sign, 1.0 / area, i0, i1, j0, j1


@numba.njit(cache=True)
def path_length_image(
    tri_uv: np.ndarray, tri_depth: np.ndarray, x0: int, y0: int, out: np.ndarray
) -> None:
    """Accumulate the path length of pixel rays through a closed mesh into ``out``.

    Every projected triangle adds ``+depth`` at the pixel centres it covers when it is
    seen clockwise (in (u, v) with v down) and ``-depth`` when counter-clockwise; for a
    closed, consistently oriented mesh the sum is the total length of the ray inside
    the mesh. The depth is interpolated linearly in the image (the perspective error is
    negligible for triangles a few mm wide seen from a metre).

    Parameters
    ----------
    tri_uv : (M, 3, 2) array of float64
        Projected triangle corners, full-image pixels.
    tri_depth : (M, 3) array of float64
        Distance of each corner from the source, minus a common reference, mm.
    x0, y0 : int
        Full-image pixel of ``out[0, 0]``.
    out : (H, W) array of float64
        Accumulator, modified in place.
    """
    height, width = out.shape
    for m in range(tri_uv.shape[0]):
        ax = tri_uv[m, 0, 0] - x0
        ay = tri_uv[m, 0, 1] - y0
        bx = tri_uv[m, 1, 0] - x0
        by = tri_uv[m, 1, 1] - y0
        cx = tri_uv[m, 2, 0] - x0
        cy = tri_uv[m, 2, 1] - y0
        sign, inv, i0, i1, j0, j1 = triangle_bounds(ax, ay, bx, by, cx, cy, width, height)
        if sign == 0.0:
            continue
        da = tri_depth[m, 0]
        db = tri_depth[m, 1]
        dc = tri_depth[m, 2]
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                wa = ((bx - i) * (cy - j) - (by - j) * (cx - i)) * inv
                wb = ((cx - i) * (ay - j) - (cy - j) * (ax - i)) * inv
                wc = 1.0 - wa - wb
                if wa < 0.0 or wb < 0.0 or wc < 0.0:
                    continue
                out[j, i] += sign * (wa * da + wb * db + wc * dc)
