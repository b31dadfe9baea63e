"""The ``-real`` presets' own ray caster: material path lengths through multi-channel volumes.

It shares no code with the registration's renderer (:mod:`fluorotrack.imaging.drr`), so that
images of the ``-real`` presets are not made by the code and voxels the registration uses.
A volume holds ``C`` material channels per voxel (here the water-equivalent density and the
cortical-bone volume fraction, dimensionless); a ray accumulates, per channel, the integral
of the channel along its length in mm (a material's equivalent thickness).

Method: each ray runs from the point source to its pixel centre and is clipped to the box
of the voxel centres (``[0, n - 1]`` per index: outside the centres there is nothing to
interpolate, and the volumes are padded with zeros), then sampled at a fixed world step
starting half a step in, with trilinear interpolation (Riemann midpoint sum). This differs
from :mod:`fluorotrack.imaging.drr` in the box (centres, not voxel faces), the step rule
(a fixed step, not a whole number of steps), the channels and its empty-space skipping
(blocks of 4 voxels, :func:`empty_space_blocks`).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy import ndimage

from fluorotrack.errors import InputError

#: Voxels per axis of an empty-space block (a power of two).
BLOCK = 4


def empty_space_blocks(channels: np.ndarray) -> np.ndarray:
    """Return uint8 blocks (``BLOCK`` voxels a side): 0 where the march may jump ahead.

    A block is 0 when every voxel within one voxel of it is zero in every channel, and so
    are its 26 neighbour blocks: a sample in it has only zeros within ``BLOCK`` voxels of it
    (a trilinear sample reads voxels within one voxel), so the march skips the samples up to
    ``BLOCK`` voxels ahead exactly.
    """
    nonzero = np.any(channels != 0, axis=-1)
    nonzero = ndimage.maximum_filter(nonzero, size=3, mode="constant")
    pad = [(0, (-n) % BLOCK) for n in nonzero.shape]
    nonzero = np.pad(nonzero, pad)
    s = [n // BLOCK for n in nonzero.shape]
    blocks = nonzero.reshape(s[0], BLOCK, s[1], BLOCK, s[2], BLOCK).any(axis=(1, 3, 5))
    return ndimage.maximum_filter(blocks, size=3, mode="constant").astype(np.uint8)


@numba.njit(cache=True, parallel=True, fastmath=False)
def _march(vol: np.ndarray, blocks: np.ndarray, jump: int, m: np.ndarray, source: np.ndarray,
           pixel_to_ray: np.ndarray, u0: int, u1: int, v0: int, v1: int, step_mm: float,
           out: np.ndarray) -> None:
    """Add each channel's path integral to ``out[c, v, u]`` (see the module docstring).

    Where the sample's block is 0 in ``blocks``, the next ``jump`` samples are skipped
    (they are exactly zero: see :func:`empty_space_blocks`).
    """
    ni, nj, nk, nc = vol.shape
    nbi, nbj, nbk = blocks.shape
    hi = (ni - 1.0, nj - 1.0, nk - 1.0)
    p0 = m[0, 0] * source[0] + m[0, 1] * source[1] + m[0, 2] * source[2] + m[0, 3]
    p1 = m[1, 0] * source[0] + m[1, 1] * source[1] + m[1, 2] * source[2] + m[1, 3]
    p2 = m[2, 0] * source[0] + m[2, 1] * source[1] + m[2, 2] * source[2] + m[2, 3]
    for v in numba.prange(v0, v1):
        acc = np.zeros(nc)
        for u in range(u0, u1):
            w0 = pixel_to_ray[0, 0] * u + pixel_to_ray[0, 1] * v + pixel_to_ray[0, 2]
            w1 = pixel_to_ray[1, 0] * u + pixel_to_ray[1, 1] * v + pixel_to_ray[1, 2]
            w2 = pixel_to_ray[2, 0] * u + pixel_to_ray[2, 1] * v + pixel_to_ray[2, 2]
            ray_mm = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            d = (m[0, 0] * w0 + m[0, 1] * w1 + m[0, 2] * w2,
                 m[1, 0] * w0 + m[1, 1] * w1 + m[1, 2] * w2,
                 m[2, 0] * w0 + m[2, 1] * w1 + m[2, 2] * w2)
            p = (p0, p1, p2)
            t_in = 0.0
            t_out = 1.0
            hit = True
            for a in range(3):
                if d[a] == 0.0:
                    if p[a] < 0.0 or p[a] > hi[a]:
                        hit = False
                    continue
                ta = (0.0 - p[a]) / d[a]
                tb = (hi[a] - p[a]) / d[a]
                t_in = max(t_in, min(ta, tb))
                t_out = min(t_out, max(ta, tb))
            if not hit or t_out <= t_in:
                continue
            dt = step_mm / ray_mm
            for c in range(nc):
                acc[c] = 0.0
            n_samples = int(math.ceil((t_out - t_in) / dt - 0.5))
            step = 0
            while step < n_samples:
                t = t_in + (step + 0.5) * dt
                x = p0 + t * d[0]
                y = p1 + t * d[1]
                z = p2 + t * d[2]
                i = min(int(x), ni - 2)
                j = min(int(y), nj - 2)
                k = min(int(z), nk - 2)
                if jump > 1 and blocks[min(i // BLOCK, nbi - 1), min(j // BLOCK, nbj - 1),
                                       min(k // BLOCK, nbk - 1)] == 0:
                    step += jump
                    continue
                fx = x - i
                fy = y - j
                fz = z - k
                for c in range(nc):
                    a00 = vol[i, j, k, c] + fx * (vol[i + 1, j, k, c] - vol[i, j, k, c])
                    a10 = vol[i, j + 1, k, c] + fx * (vol[i + 1, j + 1, k, c]
                                                      - vol[i, j + 1, k, c])
                    a01 = vol[i, j, k + 1, c] + fx * (vol[i + 1, j, k + 1, c]
                                                      - vol[i, j, k + 1, c])
                    a11 = vol[i, j + 1, k + 1, c] + fx * (vol[i + 1, j + 1, k + 1, c]
                                                          - vol[i, j + 1, k + 1, c])
                    b0 = a00 + fy * (a10 - a00)
                    b1 = a01 + fy * (a11 - a01)
                    acc[c] += b0 + fz * (b1 - b0)
                step += 1
            for c in range(nc):
                out[c, v, u] += acc[c] * step_mm


def path_integrals(
    channels: np.ndarray,
    affine: np.ndarray,
    source: np.ndarray,
    pixel_to_ray: np.ndarray,
    shape: tuple[int, int],
    *,
    tf_world_volume: np.ndarray | None = None,
    step_mm: float | None = None,
    out: np.ndarray | None = None,
    skip_empty: bool = True,
) -> np.ndarray:
    """Add the path integral of every channel of a volume along every pixel's ray.

    Parameters
    ----------
    channels : (I, J, K, C) array of float32
        Per-voxel material amounts (each at least 2 voxels per axis).
    affine : (4, 4) array
        Index to the volume's own frame, mm.
    source : (3,) array
        Source position, world mm.
    pixel_to_ray : (3, 3) array
        ``pixel_centre(u, v) - source = pixel_to_ray @ (u, v, 1)``, world mm.
    shape : (int, int)
        Detector ``(height, width)``.
    tf_world_volume : (4, 4) array, optional
        Rigid placement of the volume (default identity).
    step_mm : float, optional
        Sampling step (default: half the smallest voxel spacing).
    out : (C, height, width) array of float64, optional
        Accumulator.
    skip_empty : bool
        Jump over empty blocks (:func:`empty_space_blocks`; the result is the same).

    Returns
    -------
    (C, height, width) array of float64
        Equivalent thickness of each channel's material along each ray, mm.
    """
    vol = np.ascontiguousarray(channels, dtype=np.float32)
    if vol.ndim != 4 or min(vol.shape[:3]) < 2:
        raise InputError(f"ray caster: expected an (I, J, K, C) volume, got {vol.shape}")
    height, width = shape
    if out is None:
        out = np.zeros((vol.shape[3], height, width), dtype=np.float64)
    tf = np.eye(4) if tf_world_volume is None else np.asarray(tf_world_volume, np.float64)
    affine = np.asarray(affine, dtype=np.float64)
    if step_mm is None:
        step_mm = 0.5 * float(np.linalg.norm(affine[:3, :3], axis=0).min())
    m = np.linalg.inv(tf @ affine)
    n = np.array(vol.shape[:3], dtype=np.float64) - 1.0
    corners = np.array([[a, b, c, 1.0] for a in (0, n[0]) for b in (0, n[1]) for c in (0, n[2])])
    world = corners @ (tf @ affine).T
    rel = np.linalg.solve(np.asarray(pixel_to_ray, np.float64), (world[:, :3] - source).T).T
    if np.any(rel[:, 2] <= 0):
        u0, u1, v0, v1 = 0, width, 0, height
    else:
        uv = rel[:, :2] / rel[:, 2:3]
        u0 = max(int(np.floor(uv[:, 0].min())) - 1, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + 2, width)
        v0 = max(int(np.floor(uv[:, 1].min())) - 1, 0)
        v1 = min(int(np.ceil(uv[:, 1].max())) + 2, height)
    if u1 > u0 and v1 > v0:
        spacing = np.linalg.norm(affine[:3, :3], axis=0)
        jump = int(np.floor(BLOCK * float(spacing.min()) / float(step_mm))) if skip_empty else 1
        blocks = empty_space_blocks(vol) if jump > 1 else np.ones((1, 1, 1), np.uint8)
        _march(vol, blocks, jump, np.ascontiguousarray(m), np.asarray(source, np.float64),
               np.ascontiguousarray(pixel_to_ray, dtype=np.float64), u0, u1, v0, v1,
               float(step_mm), out)
    return out


def sphere_paths(centres: np.ndarray, radius_mm: float, source: np.ndarray,
                 pixel_to_ray: np.ndarray, shape: tuple[int, int],
                 out: np.ndarray | None = None) -> np.ndarray:
    """Add the chord length (mm) of each sphere along the pixel rays (metal markers).

    Computed in numpy over each sphere's pixel box (a few markers, small boxes).
    """
    height, width = shape
    if out is None:
        out = np.zeros((height, width), dtype=np.float64)
    inv = np.linalg.inv(pixel_to_ray)
    for c in np.asarray(centres, dtype=np.float64).reshape(-1, 3):
        rel = inv @ (c - source)
        uc, vc = rel[0] / rel[2], rel[1] / rel[2]
        scale = np.linalg.norm(pixel_to_ray @ np.array([uc, vc, 1.0]))
        pitch = np.linalg.norm(pixel_to_ray[:, 0]) / rel[2]  # pixel size at the sphere, mm
        r_px = radius_mm / pitch + 2
        u0, u1 = max(int(uc - r_px), 0), min(int(uc + r_px) + 2, width)
        v0, v1 = max(int(vc - r_px), 0), min(int(vc + r_px) + 2, height)
        if u1 <= u0 or v1 <= v0 or scale <= 0:
            continue
        uu, vv = np.meshgrid(np.arange(u0, u1), np.arange(v0, v1))
        dirs = np.stack([uu, vv, np.ones_like(uu)], -1).astype(np.float64) @ pixel_to_ray.T
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        along = dirs @ (c - source)
        d2 = np.sum((c - source) ** 2) - along ** 2
        out[v0:v1, u0:u1] += 2.0 * np.sqrt(np.clip(radius_mm ** 2 - d2, 0.0, None))
    return out
