"""Numba kernels of :mod:`fluorotrack.models.sdf` (loops only; the wrapper checks inputs)."""

from __future__ import annotations

import math

import numba
import numpy as np

# Tiny irrational offsets of the parity rays, so that no ray passes exactly through a
# mesh vertex or edge (which would count a crossing twice or not at all).
_RAY_OFFSET_J = 1.0e-6 * math.pi
_RAY_OFFSET_K = 1.0e-6 * math.e


@numba.njit(cache=True)
def parity_crossings(tri_idx: np.ndarray, shape: tuple) -> np.ndarray:
    """Toggle array whose cumulative XOR along axis 0 is the inside mask.

    ``tri_idx`` holds the triangles (M, 3, 3) in continuous grid-index coordinates. A ray
    along +i through every (j, k) column crosses the surface where it meets a triangle;
    the crossing toggles the voxels from the next integer i on.
    """
    ni, nj, nk = shape
    cross = np.zeros((ni + 1, nj, nk), dtype=np.uint8)
    for m in range(tri_idx.shape[0]):
        a = tri_idx[m, 0]
        b = tri_idx[m, 1]
        c = tri_idx[m, 2]
        jmin = max(0, int(math.ceil(min(a[1], b[1], c[1]) - _RAY_OFFSET_J)))
        jmax = min(nj - 1, int(math.floor(max(a[1], b[1], c[1]) - _RAY_OFFSET_J)))
        kmin = max(0, int(math.ceil(min(a[2], b[2], c[2]) - _RAY_OFFSET_K)))
        kmax = min(nk - 1, int(math.floor(max(a[2], b[2], c[2]) - _RAY_OFFSET_K)))
        # 2D barycentric set-up in the (j, k) plane
        d = (b[1] - a[1]) * (c[2] - a[2]) - (c[1] - a[1]) * (b[2] - a[2])
        if d == 0.0:
            continue
        for j in range(jmin, jmax + 1):
            pj = j + _RAY_OFFSET_J
            for k in range(kmin, kmax + 1):
                pk = k + _RAY_OFFSET_K
                w1 = ((pj - a[1]) * (c[2] - a[2]) - (c[1] - a[1]) * (pk - a[2])) / d
                w2 = ((b[1] - a[1]) * (pk - a[2]) - (pj - a[1]) * (b[2] - a[2])) / d
                w0 = 1.0 - w1 - w2
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                hit = w0 * a[0] + w1 * b[0] + w2 * c[0]
                first = int(math.ceil(hit))
                if first < 0:
                    first = 0
                if first > ni:
                    continue
                cross[first, j, k] ^= 1
    return cross


@numba.njit(cache=True, inline="always")
def _point_triangle_dist2(px, py, pz, a, b, c) -> float:
    """Squared distance from a point to a triangle (Ericson, Real-Time Collision Detection)."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return apx * apx + apy * apy + apz * apz
    bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bpx * bpx + bpy * bpy + bpz * bpz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        qx, qy, qz = apx - v * abx, apy - v * aby, apz - v * abz
        return qx * qx + qy * qy + qz * qz
    cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cpx * cpx + cpy * cpy + cpz * cpz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        qx, qy, qz = apx - w * acx, apy - w * acy, apz - w * acz
        return qx * qx + qy * qy + qz * qz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        qx = px - (b[0] + w * (c[0] - b[0]))
        qy = py - (b[1] + w * (c[1] - b[1]))
        qz = pz - (b[2] + w * (c[2] - b[2]))
        return qx * qx + qy * qy + qz * qz
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    qx = apx - v * abx - w * acx
    qy = apy - v * aby - w * acy
    qz = apz - v * abz - w * acz
    return qx * qx + qy * qy + qz * qz


@numba.njit(cache=True)
def band_distance(tri_mm: np.ndarray, origin: np.ndarray, spacing: float, shape: tuple,
                  band: float) -> np.ndarray:
    """Exact unsigned distance (mm) to the mesh at grid points within ``band`` of a face.

    Points farther than ``band`` from every face keep ``inf``.
    """
    ni, nj, nk = shape
    out = np.full((ni, nj, nk), np.inf)
    band2 = band * band
    for m in range(tri_mm.shape[0]):
        a = tri_mm[m, 0]
        b = tri_mm[m, 1]
        c = tri_mm[m, 2]
        lo = np.empty(3, dtype=np.int64)
        hi = np.empty(3, dtype=np.int64)
        for ax in range(3):
            vmin = min(a[ax], b[ax], c[ax]) - band
            vmax = max(a[ax], b[ax], c[ax]) + band
            lo[ax] = max(0, int(math.ceil((vmin - origin[ax]) / spacing)))
            hi[ax] = min(shape[ax] - 1, int(math.floor((vmax - origin[ax]) / spacing)))
        for i in range(lo[0], hi[0] + 1):
            px = origin[0] + i * spacing
            for j in range(lo[1], hi[1] + 1):
                py = origin[1] + j * spacing
                for k in range(lo[2], hi[2] + 1):
                    pz = origin[2] + k * spacing
                    d2 = _point_triangle_dist2(px, py, pz, a, b, c)
                    if d2 <= band2 and d2 < out[i, j, k] * out[i, j, k]:
                        out[i, j, k] = math.sqrt(d2)
    return out


@numba.njit(cache=True)
def trilinear_query(values: np.ndarray, origin: np.ndarray, spacing: float,
                    points: np.ndarray, outside_offset: float) -> np.ndarray:
    """Trilinear interpolation of ``values`` at model points; bound outside the grid.

    A point outside the grid box gets its Euclidean distance to the box plus
    ``outside_offset`` (a lower bound of its distance to the mesh).
    """
    ni, nj, nk = values.shape
    n = points.shape[0]
    out = np.empty(n)
    for p in range(n):
        fi = (points[p, 0] - origin[0]) / spacing
        fj = (points[p, 1] - origin[1]) / spacing
        fk = (points[p, 2] - origin[2]) / spacing
        if fi < 0.0 or fj < 0.0 or fk < 0.0 or fi > ni - 1 or fj > nj - 1 or fk > nk - 1:
            di = max(0.0, -fi, fi - (ni - 1))
            dj = max(0.0, -fj, fj - (nj - 1))
            dk = max(0.0, -fk, fk - (nk - 1))
            out[p] = math.sqrt(di * di + dj * dj + dk * dk) * spacing + outside_offset
            continue
        i0 = min(int(fi), ni - 2)
        j0 = min(int(fj), nj - 2)
        k0 = min(int(fk), nk - 2)
        ti = fi - i0
        tj = fj - j0
        tk = fk - k0
        c00 = values[i0, j0, k0] * (1 - ti) + values[i0 + 1, j0, k0] * ti
        c01 = values[i0, j0, k0 + 1] * (1 - ti) + values[i0 + 1, j0, k0 + 1] * ti
        c10 = values[i0, j0 + 1, k0] * (1 - ti) + values[i0 + 1, j0 + 1, k0] * ti
        c11 = values[i0, j0 + 1, k0 + 1] * (1 - ti) + values[i0 + 1, j0 + 1, k0 + 1] * ti
        c0 = c00 * (1 - tj) + c10 * tj
        c1 = c01 * (1 - tj) + c11 * tj
        out[p] = c0 * (1 - tk) + c1 * tk
    return out


@numba.njit(cache=True)
def trilinear_gradient(values: np.ndarray, origin: np.ndarray, spacing: float,
                       points: np.ndarray) -> np.ndarray:
    """Gradient (1, per mm) of the trilinear interpolation of ``values`` at model points.

    The derivative of :func:`trilinear_query` inside the grid box (the interpolant of the
    cell holding the point, differentiated); points outside the box get the gradient of
    the box distance (the outward direction to the box).
    """
    ni, nj, nk = values.shape
    n = points.shape[0]
    out = np.zeros((n, 3))
    for p in range(n):
        fi = (points[p, 0] - origin[0]) / spacing
        fj = (points[p, 1] - origin[1]) / spacing
        fk = (points[p, 2] - origin[2]) / spacing
        if fi < 0.0 or fj < 0.0 or fk < 0.0 or fi > ni - 1 or fj > nj - 1 or fk > nk - 1:
            di = min(fi, 0.0) + max(fi - (ni - 1), 0.0)
            dj = min(fj, 0.0) + max(fj - (nj - 1), 0.0)
            dk = min(fk, 0.0) + max(fk - (nk - 1), 0.0)
            norm = math.sqrt(di * di + dj * dj + dk * dk)
            if norm > 0.0:
                out[p, 0] = di / norm
                out[p, 1] = dj / norm
                out[p, 2] = dk / norm
            continue
        i0 = min(int(fi), ni - 2)
        j0 = min(int(fj), nj - 2)
        k0 = min(int(fk), nk - 2)
        ti = fi - i0
        tj = fj - j0
        tk = fk - k0
        v000 = values[i0, j0, k0]
        v100 = values[i0 + 1, j0, k0]
        v010 = values[i0, j0 + 1, k0]
        v110 = values[i0 + 1, j0 + 1, k0]
        v001 = values[i0, j0, k0 + 1]
        v101 = values[i0 + 1, j0, k0 + 1]
        v011 = values[i0, j0 + 1, k0 + 1]
        v111 = values[i0 + 1, j0 + 1, k0 + 1]
        c00 = v000 * (1 - ti) + v100 * ti
        c01 = v001 * (1 - ti) + v101 * ti
        c10 = v010 * (1 - ti) + v110 * ti
        c11 = v011 * (1 - ti) + v111 * ti
        c0 = c00 * (1 - tj) + c10 * tj
        c1 = c01 * (1 - tj) + c11 * tj
        e00 = v100 - v000
        e01 = v101 - v001
        e10 = v110 - v010
        e11 = v111 - v011
        e0 = e00 * (1 - tj) + e10 * tj
        e1 = e01 * (1 - tj) + e11 * tj
        out[p, 0] = (e0 * (1 - tk) + e1 * tk) / spacing
        out[p, 1] = ((c10 - c00) * (1 - tk) + (c11 - c01) * tk) / spacing
        out[p, 2] = (c1 - c0) / spacing
    return out
