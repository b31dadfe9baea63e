"""The scene of the ``-real`` presets: the whole body around finer, sharper bones.

* Background: the contrast-free CT of the ``thorax`` field (:func:`build_scene`: ribs,
  lungs, heart, liver, the skin line; the moving bones replaced by soft tissue), extended
  caudally past the CT's last slice (which cuts L2) by the body outline of that slice
  filled with its HU smoothed over 15 mm (bone capped at 150 HU), so that the end of the
  CT is not an edge across the tracked bones. Rendered once per camera (cached).
* Each moving bone is rebuilt on a finer grid (``FINE_SPACING_MM``) from the CT, not cut
  out of it: its boundary is the label's signed distance, interpolated and smoothed on the
  fine grid, moved out or in by a seeded offset and by a smooth seeded random field (so it
  is not the mesh's boundary); inside it, the CT's HU interpolated, with a seeded
  trabecular texture and a cortical shell of seeded thickness and density that the CT's
  2.5 mm slices cannot resolve. Voxels the label map gives to another bone are left out.
* Values are materials (:func:`fluorotrack.simulate.xray.materials_from_hu`): water
  equivalent density and cortical-bone fraction, in excess of the soft tissue each bone
  displaced in the background.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from fluorotrack.imaging.drr import MU_WATER_60KEV
from fluorotrack.models.volume import Volume
from fluorotrack.simulate.volumes import Scene
from fluorotrack.simulate.xray import Look, materials_from_hu

#: Voxel size of the rendering bones, mm (the CT: 0.70 x 0.70 x 2.5 mm).
FINE_SPACING_MM = 0.5
#: Smoothing of the interpolated signed distance (removes the slices' staircase), mm.
BOUNDARY_SMOOTHING_MM = 0.8
#: Correlation length of the boundary's random displacement, mm.
BOUNDARY_NOISE_SCALE_MM = 4.0
#: Correlation length of the trabecular texture, mm.
TEXTURE_SCALE_MM = 0.6
#: Soft tissue added below the CT's last slice, mm, and the smoothing of its HU.
CAUDAL_EXTENSION_MM = 80.0
EXTENSION_SMOOTHING_MM = 15.0
#: Tissue kept around a bone's label on its fine grid, mm.
FINE_MARGIN_MM = 2.5
#: In-plane pooling of the background (2: 1.4 mm voxels; it is not what is tracked, and its
#: render at full size is the slowest step).
BACKGROUND_POOLING = 2


@dataclass(eq=False)
class FineBone:
    """A moving bone's material excess on its own fine grid.

    Attributes
    ----------
    name : str
    channels : (I, J, K, 2) float32 array
        Water-equivalent density and cortical-bone fraction in excess of the fill.
    affine : (4, 4) array
        Index to CT mm (= the bone model's coordinates).
    stats : dict
        Voxel counts and the boundary's displacement from the label's, for the record.
    """

    name: str
    channels: np.ndarray
    affine: np.ndarray
    stats: dict


def background_channels(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Return the background's materials (I, J, K, 2) and affine, extended caudally.

    Pooled in-plane by ``BACKGROUND_POOLING`` (mean of the materials).

    ``scene`` must have been built with ``bone_gain=1`` (the plain water scale), so that
    its attenuation gives back the HU exactly: ``HU = 1000 (mu / mu_water - 1)``.
    """
    hu = np.asarray(scene.background_mu, dtype=np.float32) / np.float32(MU_WATER_60KEV)
    hu = (hu - 1.0) * 1000.0
    affine = np.asarray(scene.background_affine, dtype=np.float64)
    axis_z = int(np.argmax(np.abs(affine[2, :3])))
    step = abs(float(affine[2, axis_z]))
    n_extra = int(round(CAUDAL_EXTENSION_MM / step))
    low_first = affine[2, axis_z] > 0  # index 0 is the caudal end
    edge = np.take(hu, 0 if low_first else hu.shape[axis_z] - 1, axis=axis_z)
    # the body's outline in the last slice (smoothed), filled with that slice's HU smoothed
    # over EXTENSION_SMOOTHING_MM: its inner structures repeated along z would draw streaks,
    # uniform tissue a step at the CT's end
    dense = edge > -500.0
    parts, n_parts = ndimage.label(dense)
    if n_parts > 1:  # the largest part is the body; the others (the CT couch) repeat as they are
        sizes = ndimage.sum(dense, parts, index=np.arange(1, n_parts + 1))
        dense = parts == (1 + int(np.argmax(sizes)))
    body = ndimage.binary_fill_holes(ndimage.gaussian_filter(dense.astype(np.float32), 2.0)
                                     > 0.5) & (ndimage.binary_dilation(dense, iterations=3))
    sigma = EXTENSION_SMOOTHING_MM / float(np.linalg.norm(affine[:3, (axis_z + 1) % 3]))
    inside = np.where(body, np.clip(edge, -1000.0, 150.0), 0.0).astype(np.float32)
    weight = ndimage.gaussian_filter(body.astype(np.float32), sigma)
    smooth = ndimage.gaussian_filter(inside, sigma) / np.maximum(weight, 1e-6)
    edge = np.where(body, smooth, np.where(dense, -1000.0, edge)).astype(np.float32)
    block = np.repeat(np.expand_dims(edge, axis_z), n_extra, axis=axis_z)
    if low_first:
        hu = np.concatenate([block, hu], axis=axis_z)
        shift = np.eye(4)
        shift[axis_z, 3] = -n_extra
        affine = affine @ shift
    else:
        hu = np.concatenate([hu, block], axis=axis_z)
    w, f = materials_from_hu(hu)
    channels = np.stack([w, f], axis=-1)
    pool = [BACKGROUND_POOLING if a != axis_z else 1 for a in range(3)]
    trim = [n - n % k for n, k in zip(channels.shape[:3], pool, strict=True)]
    channels = channels[:trim[0], :trim[1], :trim[2]]
    channels = channels.reshape(trim[0] // pool[0], pool[0], trim[1] // pool[1], pool[1],
                                trim[2] // pool[2], pool[2], 2).mean(axis=(1, 3, 5))
    pooled = affine.copy()
    pooled[:3, :3] = affine[:3, :3] * np.array(pool, dtype=np.float64)
    # the pooled voxel's centre is the mean of its members' centres
    pooled[:3, 3] = affine[:3, :3] @ ((np.array(pool) - 1) / 2.0) + affine[:3, 3]
    return np.ascontiguousarray(channels, dtype=np.float32), pooled


def _smooth_noise(shape: tuple[int, ...], sigma_vox: float, rng: np.random.Generator
                  ) -> np.ndarray:
    field = ndimage.gaussian_filter(rng.standard_normal(shape).astype(np.float32), sigma_vox)
    std = float(field.std())
    return field / std if std > 0 else field


def fine_bone(
    name: str,
    ct: Volume,
    labels: np.ndarray,
    label: int,
    fill_hu: float,
    look: Look,
    rng: np.random.Generator,
) -> FineBone:
    """Rebuild one bone on a fine grid (see the module docstring).

    Parameters
    ----------
    name : str
    ct : Volume
        The CT in HU.
    labels : (I, J, K) int array
        Its label map.
    label : int
        The bone's label.
    fill_hu : float
        Soft tissue left in the background where the bone was.
    look : Look
        Cortex, texture and boundary parameters.
    rng : numpy.random.Generator
        Source of the boundary field and the texture.
    """
    own = labels == label
    spacing = ct.spacing
    pad = np.ceil((FINE_MARGIN_MM + 2 * BOUNDARY_SMOOTHING_MM) / spacing).astype(int) + 2
    idx = np.nonzero(own)
    lo = np.array([max(int(ix.min()) - p, 0) for ix, p in zip(idx, pad, strict=True)])
    hi = np.array([min(int(ix.max()) + p + 1, n) for ix, p, n in
                   zip(idx, pad, own.shape, strict=True)])
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    own_c = own[box]
    other_c = (labels[box] != label) & (labels[box] != 0)
    hu_c = np.asarray(ct.data[box], dtype=np.float32)
    # signed distance on the CT grid, negative inside, zero half-way between voxel centres
    sdf = (ndimage.distance_transform_edt(~own_c, sampling=spacing)
           - ndimage.distance_transform_edt(own_c, sampling=spacing)).astype(np.float32)

    # the fine grid: same axes as the CT, FINE_SPACING_MM steps over the cropped box
    extent = (hi - lo - 1) * spacing
    n_fine = np.floor(extent / FINE_SPACING_MM).astype(int) + 1
    step = FINE_SPACING_MM / spacing  # CT index step per fine voxel
    grids = np.meshgrid(*[np.arange(n, dtype=np.float32) * s for n, s in
                          zip(n_fine, step, strict=True)], indexing="ij")
    coords = np.stack(grids)  # indices into the cropped CT
    phi = ndimage.map_coordinates(sdf, coords, order=1, mode="nearest")
    phi = ndimage.gaussian_filter(phi, BOUNDARY_SMOOTHING_MM / FINE_SPACING_MM)
    displacement = (look.boundary_offset_mm + look.boundary_noise_mm * _smooth_noise(
        phi.shape, BOUNDARY_NOISE_SCALE_MM / FINE_SPACING_MM, rng))
    phi_render = phi - displacement  # positive displacement: the boundary moves out
    other = ndimage.map_coordinates(other_c.astype(np.float32), coords, order=0, mode="nearest")
    inside = (phi_render < 0) & (other < 0.5)
    hu = ndimage.map_coordinates(hu_c, coords, order=1, mode="nearest")
    shell = inside & (phi_render > -look.cortex_mm)
    shell_ct_hu = float(hu[shell].mean()) if shell.any() else 0.0
    texture = look.texture_hu * _smooth_noise(phi.shape, TEXTURE_SCALE_MM / FINE_SPACING_MM,
                                              rng)
    hu = np.where(shell, np.maximum(hu, look.cortex_hu), hu + texture)
    hu = np.where(inside, hu, fill_hu)
    w, f = materials_from_hu(hu)
    w_fill, f_fill = materials_from_hu(np.array([fill_hu], dtype=np.float32))
    channels = np.stack([np.where(inside, w - w_fill[0], 0.0),
                         np.where(inside, f - f_fill[0], 0.0)], axis=-1).astype(np.float32)
    affine = ct.affine.copy()
    affine[:3, :3] = ct.affine[:3, :3] * step  # columns scaled to FINE_SPACING_MM
    affine[:3, 3] = ct.affine[:3, :3] @ lo + ct.affine[:3, 3]
    label_fine = phi < 0
    stats = {
        "fine_voxels": int(inside.sum()),
        "label_fine_voxels": int(label_fine.sum()),
        "voxels_changed_fraction": float(np.mean(inside != label_fine) * inside.size
                                         / max(label_fine.sum(), 1)),
        "boundary_displacement_mm_mean": float(displacement[np.abs(phi) < 0.5].mean()),
        "boundary_displacement_mm_std": float(displacement[np.abs(phi) < 0.5].std()),
        "max_hu": float(hu[inside].max()) if inside.any() else 0.0,
        "shell_mean_hu_ct": shell_ct_hu,
        "shell_mean_hu": float(hu[shell].mean()) if shell.any() else 0.0,
    }
    return FineBone(name, np.ascontiguousarray(channels), affine, stats)
