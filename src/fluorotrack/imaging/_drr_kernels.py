"""Numba kernels of the DRR ray caster (see :mod:`fluorotrack.imaging.drr` for the API).

The kernels only loop; the wrapper checks shapes, builds the matrices and allocates.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _trilinear(vol: np.ndarray, x: float, y: float, z: float) -> float:
    """Trilinear sample at index coordinates, clamped to the grid (voxel centres = integers)."""
    ni, nj, nk = vol.shape
    x = min(max(x, 0.0), ni - 1.0)
    y = min(max(y, 0.0), nj - 1.0)
    z = min(max(z, 0.0), nk - 1.0)
    i0 = min(int(x), ni - 2) if ni > 1 else 0
    j0 = min(int(y), nj - 2) if nj > 1 else 0
    k0 = min(int(z), nk - 2) if nk > 1 else 0
    i1 = min(i0 + 1, ni - 1)
    j1 = min(j0 + 1, nj - 1)
    k1 = min(k0 + 1, nk - 1)
    fx = x - i0
    fy = y - j0
    fz = z - k0
    c00 = vol[i0, j0, k0] * (1.0 - fx) + vol[i1, j0, k0] * fx
    c10 = vol[i0, j1, k0] * (1.0 - fx) + vol[i1, j1, k0] * fx
    c01 = vol[i0, j0, k1] * (1.0 - fx) + vol[i1, j0, k1] * fx
    c11 = vol[i0, j1, k1] * (1.0 - fx) + vol[i1, j1, k1] * fx
    c0 = c00 * (1.0 - fy) + c10 * fy
    c1 = c01 * (1.0 - fy) + c11 * fy
    return c0 * (1.0 - fz) + c1 * fz


@numba.njit(cache=True, parallel=True)
def cast_rays(
    vol: np.ndarray,
    occupancy: np.ndarray,
    block_shift: int,
    tf_index_world: np.ndarray,
    source: np.ndarray,
    pixel_to_ray: np.ndarray,
    u0: int,
    u1: int,
    v0: int,
    v1: int,
    step_mm: float,
    out: np.ndarray,
) -> None:
    """Add the line integral of ``vol`` along each pixel's ray to ``out[v, u]``.

    The ray of pixel (u, v) runs from ``source`` to ``source + pixel_to_ray @ (u, v, 1)``
    (world mm). It is clipped to the volume's box ``[-0.5, n - 0.5]`` in index space and
    integrated by the midpoint rule with ``ceil(length / step_mm)`` equal steps.
    Only pixels ``u0 <= u < u1``, ``v0 <= v < v1`` are visited. ``occupancy[b]`` is 0 for a
    block of ``2**block_shift`` voxels per axis (indexed by the rounded sample position) whose
    trilinear samples are all exactly 0: the march jumps over such blocks, landing on the
    same sample positions (empty-space skipping, exact).

    Long because: it is one numba ``prange`` kernel; the clip of each ray to the box and its
    march stay in one loop body of scalar locals (each axis written out, nothing allocated
    per ray), which is what keeps the simulator's renders fast and exact.
    """
    nbi, nbj, nbk = occupancy.shape
    ni, nj, nk = vol.shape
    lo0 = -0.5
    lo1 = -0.5
    lo2 = -0.5
    hi0 = ni - 0.5
    hi1 = nj - 0.5
    hi2 = nk - 0.5
    a = tf_index_world
    s0 = a[0, 0] * source[0] + a[0, 1] * source[1] + a[0, 2] * source[2] + a[0, 3]
    s1 = a[1, 0] * source[0] + a[1, 1] * source[1] + a[1, 2] * source[2] + a[1, 3]
    s2 = a[2, 0] * source[0] + a[2, 1] * source[1] + a[2, 2] * source[2] + a[2, 3]
    for v in numba.prange(v0, v1):
        for u in range(u0, u1):
            dw0 = pixel_to_ray[0, 0] * u + pixel_to_ray[0, 1] * v + pixel_to_ray[0, 2]
            dw1 = pixel_to_ray[1, 0] * u + pixel_to_ray[1, 1] * v + pixel_to_ray[1, 2]
            dw2 = pixel_to_ray[2, 0] * u + pixel_to_ray[2, 1] * v + pixel_to_ray[2, 2]
            world_len = math.sqrt(dw0 * dw0 + dw1 * dw1 + dw2 * dw2)
            d0 = a[0, 0] * dw0 + a[0, 1] * dw1 + a[0, 2] * dw2
            d1 = a[1, 0] * dw0 + a[1, 1] * dw1 + a[1, 2] * dw2
            d2 = a[2, 0] * dw0 + a[2, 1] * dw1 + a[2, 2] * dw2
            t_near = 0.0
            t_far = 1.0
            # slab clipping, axis by axis
            if abs(d0) < 1e-300:
                if s0 < lo0 or s0 > hi0:
                    continue
            else:
                ta = (lo0 - s0) / d0
                tb = (hi0 - s0) / d0
                if ta > tb:
                    ta, tb = tb, ta
                t_near = max(t_near, ta)
                t_far = min(t_far, tb)
            if abs(d1) < 1e-300:
                if s1 < lo1 or s1 > hi1:
                    continue
            else:
                ta = (lo1 - s1) / d1
                tb = (hi1 - s1) / d1
                if ta > tb:
                    ta, tb = tb, ta
                t_near = max(t_near, ta)
                t_far = min(t_far, tb)
            if abs(d2) < 1e-300:
                if s2 < lo2 or s2 > hi2:
                    continue
            else:
                ta = (lo2 - s2) / d2
                tb = (hi2 - s2) / d2
                if ta > tb:
                    ta, tb = tb, ta
                t_near = max(t_near, ta)
                t_far = min(t_far, tb)
            if t_far <= t_near:
                continue
            length = (t_far - t_near) * world_len
            n_steps = int(math.ceil(length / step_mm))
            if n_steps < 1:
                n_steps = 1
            dt = (t_far - t_near) / n_steps
            total = 0.0
            s = 0
            while s < n_steps:
                t = t_near + (s + 0.5) * dt
                x = s0 + t * d0
                y = s1 + t * d1
                z = s2 + t * d2
                bi = min(max(int(x + 0.5), 0) >> block_shift, nbi - 1)
                bj = min(max(int(y + 0.5), 0) >> block_shift, nbj - 1)
                bk = min(max(int(z + 0.5), 0) >> block_shift, nbk - 1)
                if occupancy[bi, bj, bk]:
                    total += _trilinear(vol, x, y, z)
                    s += 1
                    continue
                # empty block: jump to the last sample before the ray leaves it (exact)
                t_exit = 1e300
                if d0 > 0:
                    t_exit = min(t_exit, (((bi + 1) << block_shift) - 0.5 - s0) / d0)
                elif d0 < 0:
                    t_exit = min(t_exit, ((bi << block_shift) - 0.5 - s0) / d0)
                if d1 > 0:
                    t_exit = min(t_exit, (((bj + 1) << block_shift) - 0.5 - s1) / d1)
                elif d1 < 0:
                    t_exit = min(t_exit, ((bj << block_shift) - 0.5 - s1) / d1)
                if d2 > 0:
                    t_exit = min(t_exit, (((bk + 1) << block_shift) - 0.5 - s2) / d2)
                elif d2 < 0:
                    t_exit = min(t_exit, ((bk << block_shift) - 0.5 - s2) / d2)
                jump = (t_exit - t_near) / dt - 0.5
                if jump > n_steps:
                    break
                s = max(s + 1, int(math.floor(jump)))
            out[v, u] += total * (length / n_steps)


@numba.njit(cache=True, parallel=True)
def sphere_chords(
    centres: np.ndarray,
    radii: np.ndarray,
    mus: np.ndarray,
    boxes: np.ndarray,
    source: np.ndarray,
    pixel_to_ray: np.ndarray,
    out: np.ndarray,
) -> None:
    """Add ``mu * chord`` of each sphere along the pixel rays inside its pixel box.

    ``boxes[b] = (u0, u1, v0, v1)``; rays are the source-to-pixel lines of
    :func:`cast_rays` (the chord is that of the infinite line through both points, the
    spheres lying between source and detector).
    """
    height = out.shape[0]
    for v in numba.prange(height):
        for b in range(centres.shape[0]):
            if v < boxes[b, 2] or v >= boxes[b, 3]:
                continue
            c0 = centres[b, 0] - source[0]
            c1 = centres[b, 1] - source[1]
            c2 = centres[b, 2] - source[2]
            r2 = radii[b] * radii[b]
            for u in range(boxes[b, 0], boxes[b, 1]):
                dw0 = pixel_to_ray[0, 0] * u + pixel_to_ray[0, 1] * v + pixel_to_ray[0, 2]
                dw1 = pixel_to_ray[1, 0] * u + pixel_to_ray[1, 1] * v + pixel_to_ray[1, 2]
                dw2 = pixel_to_ray[2, 0] * u + pixel_to_ray[2, 1] * v + pixel_to_ray[2, 2]
                n = math.sqrt(dw0 * dw0 + dw1 * dw1 + dw2 * dw2)
                proj = (c0 * dw0 + c1 * dw1 + c2 * dw2) / n
                d2 = c0 * c0 + c1 * c1 + c2 * c2 - proj * proj
                if d2 < r2:
                    out[v, u] += mus[b] * 2.0 * math.sqrt(r2 - d2)
