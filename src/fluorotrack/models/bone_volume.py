"""A bone's X-ray attenuation from its CT volume, as weighted points in the model frame.

Which voxels belong to the bone
-------------------------------
The volume file of a bone (``[bones.NAME] volume``) may hold its neighbours and soft tissue.
The bone is what lies inside its mesh, plus a margin: a point ``p`` of the model frame gets
the weight ::

    m(p) = 1                                            if d(p) <= margin
         = 0.5 (1 + cos(pi (d(p) - margin) / taper))    if margin < d(p) < margin + taper
         = 0                                            beyond

with ``d`` the signed distance to the mesh (:mod:`fluorotrack.models.sdf`, negative inside).
The default margin, :data:`DEFAULT_MARGIN_MM` = 0 mm, keeps the bone to its mesh and the
cosine taper, :data:`DEFAULT_TAPER_MM` = 0.5 mm, lets the mask fall to zero smoothly over
about one CT voxel, so the DRR has no artificial edge where the mask ends and the cortex the
mesh cuts still counts half. A wider margin takes in what touches the bone: the next
vertebra across a thin disc, rib heads at the costovertebral joints. Those move with the
bone in the DRR but not in the frame, and pull the pose (measured in docs/registration.md:
on the foreign trial a 1 mm margin + 1 mm taper put the peak of the score 1-1.5 deg off
the truth in rotation; 0 + 0.5 mm put it within 0.5 deg).

Attenuation
-----------
The linear attenuation of a voxel relative to water is ``1 + HU / 1000``. A bone moving in
the body displaces the soft tissue that takes its place, so its contribution to the image is
its attenuation *minus that of the soft tissue it displaces* (``SOFT_TISSUE_HU`` = 0, water):
``a(p) = mu_water * max(0, HU(p) - SOFT_TISSUE_HU) / 1000`` per mm, clipped at 0 (fat and air
in the margin add nothing), times ``m(p)``. ``mu_water`` = :data:`MU_WATER_PER_MM`
(0.02 / mm, about 60 keV) only sets the units: the line integral of ``a`` along a ray is the
bone's share of ``-log`` of the transmitted intensity.

``soft_tissue_hu`` (``T``, default :data:`SOFT_TISSUE_HU`) replaces the 0 HU: with ``T`` < 0
every point of the mask above ``T`` gains ``-T`` HU, so the model is the CT's DRR plus
``-T`` times the mesh's uniform-density path length. That path length rises steeply at the
mesh's silhouette, where the CT (0.7 x 0.7 x 2.5 mm voxels) has blurred the cortex into its
surroundings: it gives back the sharp outline that radiographs of real, finer bone have.
The ``drr`` default of registration uses ``T = -100`` at its final level only (measured in
docs/registration.md, "Measured: what biases the rotations").

Sampling
--------
The CT is resampled trilinearly (``scipy.ndimage.map_coordinates``, order 1) onto a regular
grid in the model frame with isotropic spacing ``spacing_mm``, covering the mesh's bounding
box enlarged by margin + taper. Each grid point with a non-zero weight becomes a point of
:class:`BoneAttenuation` carrying ``a(p) * spacing_mm**3`` (mm^2: attenuation times volume),
so that splatting the points onto a detector whose pixel covers ``A`` mm^2 at the point
gives the line integral (``weight / A``). Grids finer than the CT's slices are the
super-sampling a splatting renderer needs (points closer than a pixel leave no holes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from fluorotrack.errors import InputError
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import bone_sdf
from fluorotrack.models.volume import Volume, world_to_index

#: Distance outside the mesh (mm) that still belongs to the bone.
DEFAULT_MARGIN_MM = 0.0
#: Width (mm) of the cosine taper of the mask beyond the margin.
DEFAULT_TAPER_MM = 0.5
#: HU of the soft tissue a bone displaces (water).
SOFT_TISSUE_HU = 0.0
#: Linear attenuation of water per mm (about 60 keV); sets the units only.
MU_WATER_PER_MM = 0.02
#: Attenuation (relative to water, above soft tissue) of the uniform-density stand-in for a
#: bone without a volume: a cancellous-and-cortical mean of 700 HU.
UNIFORM_BONE_HU = 700.0


@dataclass(frozen=True, eq=False)
class BoneAttenuation:
    """Weighted points that carry a bone's attenuation, in its model frame.

    Attributes
    ----------
    points : (N, 3) float64 array
        Point positions, model mm.
    weights : (N,) float64 array
        Attenuation times the point's volume, mm^2 (see the module docstring).
    spacing_mm : float
        Grid spacing the points were sampled at.
    margin_mm, taper_mm : float
        The mask's margin and taper.
    """

    points: np.ndarray
    weights: np.ndarray
    spacing_mm: float
    margin_mm: float
    taper_mm: float

    @property
    def total(self) -> float:
        """Sum of the weights (mm^2: the bone's integrated attenuation)."""
        return float(self.weights.sum())


def mask_weight(distance: np.ndarray, margin_mm: float, taper_mm: float) -> np.ndarray:
    """Return the bone mask ``m`` for signed distances to the mesh (module docstring).

    Parameters
    ----------
    distance : array of float
        Signed distance to the mesh, mm (negative inside).
    margin_mm, taper_mm : float
        Margin and cosine-taper width, mm.

    Returns
    -------
    array of float
        Weights in [0, 1], the shape of ``distance``.
    """
    d = np.asarray(distance, dtype=np.float64)
    if taper_mm <= 0:
        return (d <= margin_mm).astype(np.float64)
    x = np.clip((d - margin_mm) / taper_mm, 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * x))


def bone_attenuation(
    bone: BoneModel,
    volume: Volume,
    *,
    spacing_mm: float = 0.5,
    margin_mm: float = DEFAULT_MARGIN_MM,
    taper_mm: float = DEFAULT_TAPER_MM,
    soft_tissue_hu: float = SOFT_TISSUE_HU,
    source: str = "volume",
) -> BoneAttenuation:
    """Return the bone's attenuation points from its CT volume.

    Parameters
    ----------
    bone : BoneModel
        The bone's mesh (its signed distance field is computed once, cached in
        ``bone.extra["sdf"]``).
    volume : Volume
        The CT around the bone in HU, its affine mapping voxels to model mm.
    spacing_mm : float, optional
        Grid spacing of the points, mm.
    margin_mm, taper_mm : float, optional
        Mask margin and taper, mm.
    soft_tissue_hu : float, optional
        ``T`` of the attenuation ``mu_water max(0, HU - T) / 1000`` inside the mask
        (:data:`SOFT_TISSUE_HU`, water, by default). A lower ``T`` adds a uniform
        ``-T`` HU over the mask, i.e. the mesh's own path length (see the module docstring).
    source : str, optional
        Named in error messages (the volume file).

    Returns
    -------
    BoneAttenuation

    Raises
    ------
    InputError
        A non-positive spacing, or no voxel of the volume inside the mask (the volume does
        not cover the bone).
    """
    if not spacing_mm > 0 or margin_mm < 0 or taper_mm < 0:
        raise InputError(f"{source}: need spacing > 0, margin >= 0 and taper >= 0")
    reach = margin_mm + taper_mm
    lo = bone.vertices.min(axis=0) - reach
    hi = bone.vertices.max(axis=0) + reach
    axes = [np.arange(a, b + 0.5 * spacing_mm, spacing_mm) for a, b in zip(lo, hi, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    sdf = bone_sdf(bone)
    mask = mask_weight(sdf.query(grid), margin_mm, taper_mm)
    keep = mask > 0
    grid, mask = grid[keep], mask[keep]
    ijk = world_to_index(volume, grid)
    inside = np.all((ijk >= -0.5) & (ijk <= np.asarray(volume.shape) - 0.5), axis=1)
    if not inside.any():
        raise InputError(f"{source}: no voxel inside the bone's mesh (does it cover the bone?)")
    hu = ndimage.map_coordinates(
        np.asarray(volume.data, dtype=np.float32), ijk.T, order=1, mode="nearest"
    )
    hu = np.where(inside, hu, soft_tissue_hu)
    att = MU_WATER_PER_MM * np.maximum(hu - soft_tissue_hu, 0.0) / 1000.0
    weights = att * mask * spacing_mm**3
    keep = weights > 0
    return BoneAttenuation(
        points=np.ascontiguousarray(grid[keep]),
        weights=np.ascontiguousarray(weights[keep]),
        spacing_mm=float(spacing_mm),
        margin_mm=float(margin_mm),
        taper_mm=float(taper_mm),
    )


def uniform_attenuation_per_mm() -> float:
    """Attenuation per mm of the uniform-density stand-in for a bone without a volume."""
    return MU_WATER_PER_MM * (UNIFORM_BONE_HU - SOFT_TISSUE_HU) / 1000.0
