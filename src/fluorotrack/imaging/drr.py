"""Digitally reconstructed radiographs (DRR) by ray casting through a voxel volume.

The X-ray system is a point source and a flat detector of ``width x height`` pixels. Pixel
``(u, v)`` (u = column, v = row downward, (0, 0) the centre of the top-left pixel) receives
one ray, from the source to the pixel centre. :class:`RayGeometry` stores that geometry as
a 3x3 matrix ``pixel_to_ray`` with ``pixel_centre(u, v) = source + pixel_to_ray @ (u, v, 1)``,
so its projection matrix is exactly ``P = pixel_to_ray^-1 [I | -source]`` (a tilted detector is
still a projective camera: only ``pixel_to_ray`` changes).

:func:`render_drr` integrates a volume of linear attenuation coefficients (1/mm) along the
rays: each ray is clipped to the volume's box (voxel centres at integer indices, the box
from -0.5 to n - 0.5 in each index), and sampled trilinearly with a step of half the
smallest voxel spacing (midpoint rule); samples in blocks of voxels that are all zero are
skipped (exact: they would add 0). The volume may be placed anywhere by a rigid
``tf_world_volume`` (mm); the kernel then casts in the volume's own frame.
:func:`render_spheres` adds the analytic chords of spheres (metal beads).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from fluorotrack.errors import InputError
from fluorotrack.imaging import _drr_kernels

#: Linear attenuation coefficient of water near 60 keV, 1/mm.
MU_WATER_60KEV = 0.0206
#: Linear attenuation coefficient of stainless steel near 60 keV, 1/mm.
MU_STEEL_60KEV = 0.94


@dataclass(frozen=True, eq=False)
class RayGeometry:
    """A point source and the rays to the pixel centres of a flat detector.

    Parameters
    ----------
    source : (3,) array of float
        Source (focal spot) position, world mm.
    pixel_to_ray : (3, 3) array of float
        ``pixel_centre(u, v) - source = pixel_to_ray @ (u, v, 1)``, world mm.
    width, height : int
        Detector size in pixels.
    """

    source: np.ndarray
    pixel_to_ray: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "source", np.asarray(self.source, dtype=np.float64).reshape(3))
        m = np.asarray(self.pixel_to_ray, dtype=np.float64)
        if m.shape != (3, 3) or abs(np.linalg.det(m)) < 1e-12:
            raise InputError("ray geometry: pixel_to_ray must be an invertible (3, 3) matrix")
        object.__setattr__(self, "pixel_to_ray", m)

    @classmethod
    def from_detector(
        cls,
        source: np.ndarray,
        first_pixel: np.ndarray,
        axis_u: np.ndarray,
        axis_v: np.ndarray,
        width: int,
        height: int,
    ) -> RayGeometry:
        """Build from the centre of pixel (0, 0) and the world steps of one pixel in u and v.

        Parameters
        ----------
        source : (3,) array of float
            Source position, mm.
        first_pixel : (3,) array of float
            World position of the centre of pixel (0, 0), mm.
        axis_u, axis_v : (3,) array of float
            World displacement of one pixel along a row (u + 1) and down a column (v + 1), mm.
        width, height : int
            Detector size in pixels.

        Returns
        -------
        RayGeometry
        """
        source = np.asarray(source, dtype=np.float64)
        m = np.column_stack([axis_u, axis_v, np.asarray(first_pixel, dtype=np.float64) - source])
        return cls(source, m, int(width), int(height))

    def projection(self) -> np.ndarray:
        """Return the (3, 4) projection matrix that maps world points to these pixels.

        ``w > 0`` for points in front of the source, and P is scaled so that ``w`` is the
        fraction of the source-to-pixel distance at which the point lies.
        """
        inv = np.linalg.inv(self.pixel_to_ray)
        return np.hstack([inv, -(inv @ self.source)[:, None]])

    def pixel_centres(self, uv: np.ndarray) -> np.ndarray:
        """Return the world positions (N, 3) of the detector points at pixels ``uv`` (N, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        h = np.column_stack([uv, np.ones(len(uv))])
        return self.source + h @ self.pixel_to_ray.T

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points (N, 3) to pixels (N, 2)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        h = (pts - self.source) @ np.linalg.inv(self.pixel_to_ray).T
        return h[:, :2] / h[:, 2:3]


def hu_to_mu(
    hu: np.ndarray,
    *,
    mu_water: float = MU_WATER_60KEV,
    bone_threshold_hu: float = 150.0,
    bone_gain: float = 2.0,
) -> np.ndarray:
    """Convert Hounsfield units to linear attenuation coefficients (1/mm, float32).

    ``mu = mu_water * (1 + HU / 1000)``, clipped at 0 (air), plus, above
    ``bone_threshold_hu``, the excess ``mu_water * (HU - threshold) / 1000`` multiplied by
    ``bone_gain - 1``: bone attenuates relatively more at a lower tube voltage than the
    water-equivalent scale of the CT says (photo-electric effect of calcium).

    Parameters
    ----------
    hu : array of float
        CT values.
    mu_water : float
        Attenuation of water, 1/mm (default: 60 keV).
    bone_threshold_hu : float
        HU above which the bone gain applies.
    bone_gain : float
        Factor on the attenuation in excess of the threshold (1 = plain water scale).

    Returns
    -------
    array of float32, same shape
    """
    hu = np.asarray(hu, dtype=np.float32)
    mu = mu_water * (1.0 + hu / 1000.0)
    excess = np.clip(hu - bone_threshold_hu, 0.0, None)
    mu = mu + (bone_gain - 1.0) * mu_water * excess / 1000.0
    return np.clip(mu, 0.0, None).astype(np.float32)


def volume_corners(shape: tuple[int, int, int], affine: np.ndarray) -> np.ndarray:
    """Return the 8 world corners (8, 3) of a volume's box (half a voxel beyond the centres)."""
    lo = -0.5
    idx = np.array(
        [[i, j, k] for i in (lo, shape[0] - 0.5) for j in (lo, shape[1] - 0.5)
         for k in (lo, shape[2] - 0.5)],
        dtype=np.float64,
    )
    return idx @ affine[:3, :3].T + affine[:3, 3]


def pixel_box(rays: RayGeometry, points: np.ndarray, *, pad: int = 1) -> tuple[int, int, int, int]:
    """Return the pixel box ``(u0, u1, v0, v1)`` (end-exclusive, clipped) covering ``points``.

    All points must lie in front of the source (true for anything between source and
    detector); an empty box ``(0, 0, 0, 0)`` is returned when the projection misses the panel.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    h = (pts - rays.source) @ np.linalg.inv(rays.pixel_to_ray).T
    if np.any(h[:, 2] <= 0):
        return 0, rays.width, 0, rays.height
    uv = h[:, :2] / h[:, 2:3]
    u0 = max(int(np.floor(uv[:, 0].min())) - pad, 0)
    u1 = min(int(np.ceil(uv[:, 0].max())) + pad + 1, rays.width)
    v0 = max(int(np.floor(uv[:, 1].min())) - pad, 0)
    v1 = min(int(np.ceil(uv[:, 1].max())) + pad + 1, rays.height)
    if u1 <= u0 or v1 <= v0:
        return 0, 0, 0, 0
    return u0, u1, v0, v1


#: Empty-space skipping blocks are ``2**BLOCK_SHIFT`` voxels per axis.
BLOCK_SHIFT = 2


def occupancy_blocks(mu: np.ndarray, block_shift: int = BLOCK_SHIFT) -> np.ndarray:
    """Return a uint8 grid: 1 for each block of voxels that a trilinear sample may see non-zero.

    A sample at index position ``x`` reads voxels ``floor(x)`` and ``floor(x) + 1``, within one
    voxel of ``round(x)``; so a block is marked when any voxel within one voxel of it is
    non-zero (the mask is dilated by one voxel before the block reduction).
    """
    nz = ndimage.maximum_filter(mu != 0, size=3, mode="nearest")
    b = 1 << block_shift
    pad = [(0, (-n) % b) for n in nz.shape]
    nz = np.pad(nz, pad)
    s = [n // b for n in nz.shape]
    return nz.reshape(s[0], b, s[1], b, s[2], b).any(axis=(1, 3, 5)).astype(np.uint8)


def render_drr(
    mu: np.ndarray,
    affine: np.ndarray,
    rays: RayGeometry,
    *,
    tf_world_volume: np.ndarray | None = None,
    step_mm: float | None = None,
    out: np.ndarray | None = None,
    occupancy: np.ndarray | None = None,
) -> np.ndarray:
    """Integrate attenuation along every pixel ray (Siddon-free, trilinear ray marching).

    Parameters
    ----------
    mu : (I, J, K) array of float
        Linear attenuation coefficients, 1/mm, indexed ``[i, j, k]``.
    affine : (4, 4) array of float
        Maps ``(i, j, k, 1)`` to the volume's own frame, mm (voxel centres at integers).
    rays : RayGeometry
        Source and detector.
    tf_world_volume : (4, 4) array of float, optional
        Rigid placement of the volume's frame in the world (default identity).
    step_mm : float, optional
        Sampling step along the rays, mm (default half the smallest voxel spacing).
    out : (height, width) array of float64, optional
        Accumulator to add into (line integrals add); allocated as zeros when omitted.
    occupancy : array of uint8, optional
        :func:`occupancy_blocks` of ``mu`` (pass it to save recomputing it per call).

    Returns
    -------
    (height, width) array of float64
        Line integrals (dimensionless, ``sum mu * length``); only the pixels that the
        volume's box projects to are visited.
    """
    mu = np.ascontiguousarray(mu, dtype=np.float32)
    if mu.ndim != 3 or min(mu.shape) < 1:
        raise InputError(f"DRR volume: expected a 3D array, got shape {mu.shape}")
    affine = np.asarray(affine, dtype=np.float64)
    tf = np.eye(4) if tf_world_volume is None else np.asarray(tf_world_volume, dtype=np.float64)
    if out is None:
        out = np.zeros((rays.height, rays.width), dtype=np.float64)
    elif out.shape != (rays.height, rays.width) or out.dtype != np.float64:
        raise InputError("DRR output: expected a float64 array of shape (height, width)")
    if step_mm is None:
        step_mm = 0.5 * float(np.min(np.linalg.norm(affine[:3, :3], axis=0)))
    if occupancy is None:
        occupancy = occupancy_blocks(mu)
    tf_index_world = np.linalg.inv(affine) @ np.linalg.inv(tf)
    corners = volume_corners(mu.shape, affine) @ tf[:3, :3].T + tf[:3, 3]
    u0, u1, v0, v1 = pixel_box(rays, corners)
    if u1 > u0 and v1 > v0:
        _drr_kernels.cast_rays(
            mu, np.ascontiguousarray(occupancy, dtype=np.uint8), BLOCK_SHIFT,
            np.ascontiguousarray(tf_index_world), rays.source,
            np.ascontiguousarray(rays.pixel_to_ray), u0, u1, v0, v1, float(step_mm), out,
        )
    return out


def render_spheres(
    centres: np.ndarray,
    radii: np.ndarray,
    mus: np.ndarray,
    rays: RayGeometry,
    *,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Add the exact line integrals ``mu * chord`` of homogeneous spheres.

    Parameters
    ----------
    centres : (N, 3) array of float
        Sphere centres, world mm.
    radii, mus : (N,) arrays of float
        Radii (mm) and attenuation coefficients (1/mm).
    rays : RayGeometry
    out : (height, width) array of float64, optional
        Accumulator (allocated as zeros when omitted).

    Returns
    -------
    (height, width) array of float64
    """
    centres = np.ascontiguousarray(np.asarray(centres, dtype=np.float64).reshape(-1, 3))
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(centres),)).copy()
    mus = np.broadcast_to(np.asarray(mus, dtype=np.float64), (len(centres),)).copy()
    if out is None:
        out = np.zeros((rays.height, rays.width), dtype=np.float64)
    boxes = np.zeros((len(centres), 4), dtype=np.int64)
    for b, (c, r) in enumerate(zip(centres, radii, strict=True)):
        cube = c + r * np.array(
            [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64
        )
        boxes[b] = pixel_box(rays, cube, pad=2)
    if len(centres):
        _drr_kernels.sphere_chords(
            centres, radii, mus, boxes, rays.source, np.ascontiguousarray(rays.pixel_to_ray), out
        )
    return out
