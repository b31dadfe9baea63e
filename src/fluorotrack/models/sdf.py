"""Signed distance fields of bone meshes and the penetration depth between two bones.

Definition
----------
:class:`SignedDistanceField` samples the signed Euclidean distance (mm) to a closed mesh
on a regular grid in the mesh's model frame: negative inside, positive outside. The grid
covers the mesh's bounding box enlarged by ``margin`` mm on every side, with voxel centres
every ``spacing`` mm. Inside/outside comes from ray parity along the grid's first axis;
the distance is exact (point-to-triangle) within ``band`` mm of the surface and the
Euclidean distance transform of the inside mask beyond it (never less than ``band``).
:meth:`SignedDistanceField.query` interpolates trilinearly; a point outside the grid box
gets its distance to the box plus ``margin``, a positive lower bound of its true distance.

Penetration depth
-----------------
:func:`penetration_depth` of bones A and B is the deepest vertex of either mesh inside the
other: ``max(0, -min_v sdf_B(v in A), -min_w sdf_A(w in B))`` in mm, with each bone's
vertices moved into the other's model frame by the two poses. It is 0 when no vertex of
one lies inside the other (including when the bounding spheres are apart, which is
tested first). Edge-edge crossings without a vertex inside are not counted; with meshes
of a few thousand vertices such crossings are shallower than the vertex spacing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from fluorotrack.errors import InputError
from fluorotrack.models import _sdf_kernels
from fluorotrack.models.bone import BoneModel

#: Grid spacing (mm) of the fields attached to bone models by :func:`bone_sdf`.
DEFAULT_BONE_SDF_SPACING = 0.5


@dataclass(frozen=True, eq=False)
class SignedDistanceField:
    """Signed distance to a closed mesh sampled on a grid in the model frame.

    Parameters
    ----------
    values : (ni, nj, nk) array of float64
        Signed distance (mm) at the voxel centres ``origin + spacing * (i, j, k)``.
    origin : (3,) array of float
        Model coordinates (mm) of voxel (0, 0, 0).
    spacing : float
        Voxel size in mm (isotropic).
    margin : float
        Distance (mm) between the mesh's bounding box and the grid box.
    """

    values: np.ndarray
    origin: np.ndarray
    spacing: float
    margin: float

    @classmethod
    def from_mesh(
        cls,
        vertices: np.ndarray,
        faces: np.ndarray,
        *,
        spacing: float = 1.0,
        margin: float = 5.0,
        band: float | None = None,
    ) -> SignedDistanceField:
        """Sample the signed distance of a closed mesh.

        Parameters
        ----------
        vertices : (N, 3) array of float
            Vertex positions, mm.
        faces : (M, 3) array of int
            Triangles of a closed (watertight) mesh.
        spacing : float, optional
            Grid spacing in mm.
        margin : float, optional
            Grid extent beyond the mesh's bounding box, mm.
        band : float, optional
            Distance from the surface (mm) within which distances are exact; default
            ``1.5 + 2 * spacing``.

        Returns
        -------
        SignedDistanceField
        """
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
            raise InputError(f"mesh: vertices must be (N >= 4, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) < 4:
            raise InputError(f"mesh: faces must be (M >= 4, 3), got {faces.shape}")
        if not spacing > 0 or not margin >= 0:
            raise InputError(f"sdf: need spacing > 0 and margin >= 0, got {spacing}, {margin}")
        band = 1.5 + 2.0 * spacing if band is None else float(band)
        lo = vertices.min(axis=0) - margin
        hi = vertices.max(axis=0) + margin
        shape = tuple(int(n) for n in np.ceil((hi - lo) / spacing).astype(int) + 1)
        tri_mm = np.ascontiguousarray(vertices[faces])
        tri_idx = np.ascontiguousarray((tri_mm - lo) / spacing)
        cross = _sdf_kernels.parity_crossings(tri_idx, shape)
        inside = (np.bitwise_xor.accumulate(cross, axis=0)[:-1] & 1).astype(bool)
        dist = _sdf_kernels.band_distance(tri_mm, lo, float(spacing), shape, band)
        far = ~np.isfinite(dist)
        if far.any():
            approx_out = ndimage.distance_transform_edt(~inside, sampling=spacing)
            approx_in = ndimage.distance_transform_edt(inside, sampling=spacing)
            approx = np.where(inside, approx_in, approx_out)
            dist[far] = np.maximum(approx[far], band)
        values = np.where(inside, -dist, dist)
        return cls(values=values, origin=lo, spacing=float(spacing), margin=float(margin))

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid shape (ni, nj, nk)."""
        return tuple(self.values.shape)

    def query(self, points_model: np.ndarray) -> np.ndarray:
        """Signed distance (mm) at points given in the model frame.

        Parameters
        ----------
        points_model : (N, 3) array of float
            Points in model coordinates, mm.

        Returns
        -------
        (N,) array of float
            Trilinear interpolation inside the grid (negative inside the mesh); outside
            the grid box, the distance to the box plus ``margin`` (a positive bound).
        """
        pts = np.ascontiguousarray(points_model, dtype=np.float64).reshape(-1, 3)
        return _sdf_kernels.trilinear_query(
            self.values, self.origin, self.spacing, pts, self.margin
        )

    def gradient(self, points_model: np.ndarray) -> np.ndarray:
        """Gradient of :meth:`query` at points given in the model frame (per mm).

        Parameters
        ----------
        points_model : (N, 3) array of float
            Points in model coordinates, mm.

        Returns
        -------
        (N, 3) array of float
            Inside the grid box the derivative of the trilinear interpolant of the cell
            holding the point (on a cell face, that of the cell :meth:`query` uses);
            outside it, the unit direction away from the box.
        """
        pts = np.ascontiguousarray(points_model, dtype=np.float64).reshape(-1, 3)
        return _sdf_kernels.trilinear_gradient(self.values, self.origin, self.spacing, pts)


def bone_sdf(bone: BoneModel, *, spacing: float = DEFAULT_BONE_SDF_SPACING) -> SignedDistanceField:
    """Return the bone's signed distance field, computed once and cached in ``bone.extra``.

    Parameters
    ----------
    bone : BoneModel
        The bone; the field is stored in ``bone.extra["sdf"]``.
    spacing : float, optional
        Grid spacing in mm used when the field is computed here.

    Returns
    -------
    SignedDistanceField
    """
    sdf = bone.extra.get("sdf")
    if not isinstance(sdf, SignedDistanceField):
        sdf = SignedDistanceField.from_mesh(bone.vertices, bone.faces, spacing=spacing)
        bone.extra["sdf"] = sdf
    return sdf


def bounding_sphere(bone: BoneModel) -> tuple[np.ndarray, float]:
    """Centre (model mm) and radius (mm) of a sphere around the mesh (cached).

    Parameters
    ----------
    bone : BoneModel
        The bone.

    Returns
    -------
    centre : (3,) array of float
        The centre of the vertices' bounding box.
    radius : float
        Largest distance of a vertex from the centre.
    """
    cached = bone.extra.get("bounding_sphere")
    if cached is None:
        centre = 0.5 * (bone.vertices.min(axis=0) + bone.vertices.max(axis=0))
        radius = float(np.linalg.norm(bone.vertices - centre, axis=1).max())
        cached = (centre, radius)
        bone.extra["bounding_sphere"] = cached
    return cached


def _deepest(vertices_src: np.ndarray, tf_dst_src: np.ndarray, sdf: SignedDistanceField) -> float:
    pts = vertices_src @ tf_dst_src[:3, :3].T + tf_dst_src[:3, 3]
    return max(0.0, -float(sdf.query(pts).min()))


def spheres_apart(
    bone_a: BoneModel, tf_world_a: np.ndarray, bone_b: BoneModel, tf_world_b: np.ndarray
) -> bool:
    """Return True when the bounding spheres of two placed bones do not intersect.

    Parameters
    ----------
    bone_a, bone_b : BoneModel
        The two bones.
    tf_world_a, tf_world_b : (4, 4) array of float
        Their poses.

    Returns
    -------
    bool
    """
    ca, ra = bounding_sphere(bone_a)
    cb, rb = bounding_sphere(bone_b)
    wa = tf_world_a[:3, :3] @ ca + tf_world_a[:3, 3]
    wb = tf_world_b[:3, :3] @ cb + tf_world_b[:3, 3]
    return bool(np.linalg.norm(wa - wb) > ra + rb)


def penetration_depth(
    bone_a: BoneModel,
    tf_world_a: np.ndarray,
    bone_b: BoneModel,
    tf_world_b: np.ndarray,
) -> float:
    """Deepest vertex of either bone inside the other, mm (0 when none).

    Parameters
    ----------
    bone_a, bone_b : BoneModel
        The two bones; their signed distance fields are computed on first use and cached
        in ``bone.extra["sdf"]``.
    tf_world_a, tf_world_b : (4, 4) array of float
        Poses (bone model to world).

    Returns
    -------
    float
        ``max(0, -min sdf_B(vertices of A), -min sdf_A(vertices of B))``, mm.
    """
    tf_world_a = np.asarray(tf_world_a, dtype=np.float64)
    tf_world_b = np.asarray(tf_world_b, dtype=np.float64)
    if spheres_apart(bone_a, tf_world_a, bone_b, tf_world_b):
        return 0.0
    tf_b_a = np.linalg.solve(tf_world_b, tf_world_a)
    tf_a_b = np.linalg.solve(tf_world_a, tf_world_b)
    depth_ab = _deepest(bone_a.vertices, tf_b_a, bone_sdf(bone_b))
    depth_ba = _deepest(bone_b.vertices, tf_a_b, bone_sdf(bone_a))
    return max(depth_ab, depth_ba)
