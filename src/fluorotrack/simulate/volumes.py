"""Split a labelled CT into a static background and rigid bone sub-volumes.

Line integrals add, so a frame is ``background + sum over bones of bone(pose)``:

* each moving bone's voxels are its label dilated by one voxel (to carry the partial-volume
  rim of the cortex), without voxels of any other label;
* the background is the CT in which those voxels (and those of ``hidden`` bones, removed
  from the scene) are replaced by soft tissue: the median HU of the tissue in a shell
  2-4 voxels around the bone (only values within -200..200 HU; 40 HU when none);
* a bone's sub-volume holds ``mu(HU) - mu(fill)`` on its voxels and 0 elsewhere, cropped to
  its box, so that at rest background + bone reproduces ``mu`` of the CT exactly (trilinear
  interpolation is linear);
* contrast agent removed: organs and vessels (labels given), and unlabelled voxels away from
  every bone (vessels the label map misses, the CT couch), are capped at 60 HU;
* field of view ``limb``: tissue farther than ``limb_radius_mm`` from every moving bone is
  set to air and the volume cropped to what remains (a limb-sized field);
  ``thorax``: the whole CT, cropped only to the body (voxels above -900 HU).

All attenuation values are 1/mm near 60 keV (:func:`fluorotrack.imaging.drr.hu_to_mu`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from fluorotrack.errors import InputError
from fluorotrack.imaging.drr import hu_to_mu
from fluorotrack.models.volume import Volume

FOV_CHOICES = ("limb", "thorax")
SOFT_TISSUE_HU = 40.0
#: Cap of the HU of contrast-enhanced organs and vessels (blood without iodine).
CONTRAST_FREE_MAX_HU = 60.0


@dataclass(eq=False)
class BoneVolume:
    """One moving bone's attenuation in excess of the soft tissue it displaced.

    Attributes
    ----------
    name : str
    mu : (I, J, K) float32 array
        ``mu(HU) - mu(fill)`` on the bone's voxels, 0 elsewhere, 1/mm.
    affine : (4, 4) array
        Index to CT world mm (= bone model coordinates).
    fill_hu : float
        The soft-tissue value left behind in the background.
    """

    name: str
    mu: np.ndarray
    affine: np.ndarray
    fill_hu: float


@dataclass(eq=False)
class Scene:
    """A CT split for articulated rendering.

    Attributes
    ----------
    background_mu : (I, J, K) float32 array
        Attenuation of everything that does not move, 1/mm.
    background_affine : (4, 4) array
        Index to CT world mm.
    bones : dict of str to BoneVolume
        Moving bones, in order.
    isocentre_ct : (3,) array
        World origin expressed in CT mm (the centroid of the moving bones' voxels).
    tf_world_ct : (4, 4) array
        Translation by ``-isocentre_ct``: the rest pose of every bone model.
    settings : dict
        How the scene was built (for the record).
    """

    background_mu: np.ndarray
    background_affine: np.ndarray
    bones: dict[str, BoneVolume]
    isocentre_ct: np.ndarray
    tf_world_ct: np.ndarray
    settings: dict = field(default_factory=dict)


def _crop_affine(affine: np.ndarray, start: np.ndarray) -> np.ndarray:
    shift = np.eye(4)
    shift[:3, 3] = start
    return affine @ shift


def _bbox(mask: np.ndarray, margin: int, shape: tuple[int, ...]) -> tuple[slice, ...]:
    idx = np.nonzero(mask)
    return tuple(
        slice(max(int(ix.min()) - margin, 0), min(int(ix.max()) + margin + 1, n))
        for ix, n in zip(idx, shape, strict=True)
    )


def _cap_contrast(hu: np.ndarray, lab: np.ndarray, no_contrast: list[int] | tuple[int, ...],
                  bone_labels: list[int] | tuple[int, ...] | None) -> None:
    """Cap, in place, the HU of contrast-enhanced voxels at ``CONTRAST_FREE_MAX_HU``.

    The voxels of the ``no_contrast`` labels and, with ``bone_labels``, the unlabelled ones
    farther than 2 voxels from every bone (see :func:`build_scene`).
    """
    if len(no_contrast) or bone_labels is not None:
        enhanced = np.isin(lab, list(no_contrast))
        if bone_labels is not None:
            near_bone = ndimage.binary_dilation(np.isin(lab, list(bone_labels)), iterations=2)
            enhanced |= (lab == 0) & ~near_bone
        hu[enhanced] = np.minimum(hu[enhanced], CONTRAST_FREE_MAX_HU)


def _fill_bones(hu: np.ndarray, lab: np.ndarray, moving: dict[str, int], hidden: dict[str, int]
                ) -> tuple[dict[str, np.ndarray], dict[str, float], np.ndarray]:
    """Return each moving bone's voxels, each bone's fill HU and the CT with bones filled.

    A moving bone's voxels: its label dilated by one voxel, without other labels' voxels
    or voxels an earlier bone claimed; moving and hidden bones are filled with the median
    soft-tissue HU of a shell 2-4 voxels around them (``SOFT_TISSUE_HU`` when too few).
    """
    ball = ndimage.generate_binary_structure(3, 1)
    claimed = np.zeros(lab.shape, dtype=bool)
    bone_masks: dict[str, np.ndarray] = {}
    for name, value in moving.items():
        own = lab == value
        grown = ndimage.binary_dilation(own, ball) & ((lab == 0) | own) & ~claimed
        claimed |= grown
        bone_masks[name] = grown
    fills: dict[str, float] = {}
    hu_bg = hu.copy()
    bone_voxels = lab > 0
    targets = {**{n: (bone_masks[n]) for n in moving}}
    for name, value in hidden.items():
        own = lab == value
        targets[name] = ndimage.binary_dilation(own, ball) & ((lab == 0) | own) & ~claimed
    for name, mask in targets.items():
        inner = ndimage.binary_dilation(mask, ball, iterations=2)
        outer = ndimage.binary_dilation(inner, ball, iterations=2)
        shell = outer & ~inner & ~bone_voxels
        vals = hu[shell]
        vals = vals[(vals > -200) & (vals < 200)]
        fill = float(np.median(vals)) if vals.size > 50 else SOFT_TISSUE_HU
        fills[name] = fill
        hu_bg[mask] = fill
    return bone_masks, fills, hu_bg


def _bone_volume(name: str, mask: np.ndarray, hu: np.ndarray, affine: np.ndarray,
                 fill_hu: float, bone_gain: float) -> BoneVolume:
    """Return a bone's sub-volume: ``mu(HU) - mu(fill)`` on its voxels, cropped to its box."""
    box = _bbox(mask, 1, mask.shape)
    m = mask[box]
    fill_mu = float(hu_to_mu(np.array([fill_hu]), bone_gain=bone_gain)[0])
    mu_b = np.where(m, hu_to_mu(hu[box], bone_gain=bone_gain) - fill_mu, 0.0)
    return BoneVolume(
        name=name,
        mu=np.ascontiguousarray(mu_b, dtype=np.float32),
        affine=_crop_affine(affine, np.array([s.start for s in box], dtype=np.float64)),
        fill_hu=fill_hu,
    )


def build_scene(
    ct: Volume,
    labels: Volume,
    moving: dict[str, int],
    *,
    hidden: dict[str, int] | None = None,
    no_contrast: list[int] | tuple[int, ...] = (),
    bone_labels: list[int] | tuple[int, ...] | None = None,
    fov: str = "limb",
    limb_radius_mm: float = 40.0,
    bone_gain: float = 2.0,
) -> Scene:
    """Split a CT and its label map into a background and moving bone sub-volumes.

    Parameters
    ----------
    ct : Volume
        CT in Hounsfield units.
    labels : Volume
        Integer label map on the same grid.
    moving : dict of str to int
        Bone name -> label of each moving bone.
    hidden : dict of str to int, optional
        Bones removed from the scene (filled with soft tissue, e.g. the neighbours of a
        bone imaged alone).
    no_contrast : sequence of int
        Labels of organs and vessels whose HU are capped at ``CONTRAST_FREE_MAX_HU``: the
        CT was contrast-enhanced (aorta ~400 HU) but a fluoroscopy subject is not.
    bone_labels : sequence of int, optional
        Labels of all bones. When given, unlabelled voxels farther than 2 voxels from every
        bone (enhanced vessels the label map misses, the CT couch) are capped the same way;
        the partial-volume rims of the bones are kept.
    fov : {"limb", "thorax"}
        Field of view (see the module docstring).
    limb_radius_mm : float
        Tissue kept around the moving bones for ``fov="limb"``, mm.
    bone_gain : float
        Bone gain of :func:`fluorotrack.imaging.drr.hu_to_mu`.

    Returns
    -------
    Scene
    """
    if fov not in FOV_CHOICES:
        raise InputError(f"fov: expected one of {', '.join(FOV_CHOICES)}, got {fov!r}")
    if ct.data.shape != labels.data.shape or not np.allclose(ct.affine, labels.affine, atol=1e-3):
        raise InputError("label map: not on the CT's grid (shape or affine differ)")
    if not moving:
        raise InputError("simulation: no moving bone given")
    lab = np.asarray(labels.data)
    spacing = ct.spacing
    present = set(np.unique(lab).tolist())
    for name, value in {**moving, **(hidden or {})}.items():
        if value not in present:
            raise InputError(f"label map: bone {name} (label {value}) is absent")

    union = np.isin(lab, list(moving.values()))
    # crop to the region of interest first, so that distance maps stay small
    if fov == "limb":
        margin = int(np.ceil(limb_radius_mm / spacing.min())) + 2
        roi = _bbox(union, margin, lab.shape)
    else:
        roi = tuple(slice(0, n) for n in lab.shape)
    hu = np.clip(np.asarray(ct.data[roi], dtype=np.float32), -1000.0, None)
    lab = lab[roi]
    _cap_contrast(hu, lab, no_contrast, bone_labels)
    affine = _crop_affine(ct.affine, np.array([s.start for s in roi], dtype=np.float64))
    union = union[roi]

    bone_masks, fills, hu_bg = _fill_bones(hu, lab, moving, hidden or {})
    if fov == "limb":
        dist = ndimage.distance_transform_edt(~union, sampling=spacing)
        hu_bg[dist > limb_radius_mm] = -1000.0
        keep = dist <= limb_radius_mm
    else:
        keep = hu_bg > -900.0
    sub = _bbox(keep, 1, hu_bg.shape)
    hu_bg = hu_bg[sub]
    bg_affine = _crop_affine(affine, np.array([s.start for s in sub], dtype=np.float64))
    mu_bg = hu_to_mu(hu_bg, bone_gain=bone_gain)
    bones = {name: _bone_volume(name, bone_masks[name], hu, affine, fills[name], bone_gain)
             for name in moving}

    idx = np.argwhere(union).astype(np.float64)
    centre = idx.mean(axis=0) @ affine[:3, :3].T + affine[:3, 3]
    tf_world_ct = np.eye(4)
    tf_world_ct[:3, 3] = -centre
    settings = {
        "fov": fov,
        "limb_radius_mm": float(limb_radius_mm) if fov == "limb" else None,
        "bone_gain": float(bone_gain),
        "fill_hu": fills,
        "moving_labels": dict(moving),
        "hidden_labels": dict(hidden or {}),
        "no_contrast_labels": sorted(int(v) for v in no_contrast),
        "unlabelled_capped": bone_labels is not None,
    }
    return Scene(mu_bg, bg_affine, bones, centre, tf_world_ct, settings)
