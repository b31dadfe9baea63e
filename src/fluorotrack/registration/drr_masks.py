"""Pixels the ``drr`` similarity leaves out: outside the exposed field, at truncated bone ends.

Two kinds of pixel carry edges that no pose of the bones can explain, and both are much
stronger than a bone's own edges, so a correlation over them is pulled by them:

- **outside the exposed field** of an image-intensifier frame (:func:`fluorotrack.imaging.
  field.exposed_field`: the dark surround and the vignetted band at the circle's edge);
- **at a truncated bone end**: a bone volume that stops inside the bone (an Autoscoper partial
  volume cut at the CT's or the crop's edge; its mesh, made from the volume, closes the cut
  with a flat cap) renders as a bone that ends abruptly, while in the frame the bone goes
  on. The cut's strong artificial edge then correlates with whatever edge lies nearby in
  the frame (the field's edge, the skin, the other bone) and tilts the bone.

A bone is truncated at a face of its volume's voxel box when mesh vertices lie within half
a voxel of that face (:func:`truncation_caps`; a mesh that stays inside its volume, the usual
case, has none). At the initial poses each cap's vertices are projected into every view;
the convex hull of each cap's projection, dilated by :data:`CUT_BAND_MM` (the initial pose
may be that far off) and the blur's reach, is left out, in every bone's region of interest
(a neighbour's cut end is as misleading as the bone's own). The masks are fixed for the
whole solve, like the regions of interest, so the objective stays smooth in the pose.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.volume import Volume, world_to_index

#: Half-width of the band left out around a projected truncation cap, mm at the bone.
CUT_BAND_MM = 4.0
#: A mesh vertex this close to a face of its volume's voxel box (voxels) marks a cut there.
CAP_TOLERANCE_VOXELS = 0.5
#: Fewest vertices on a face that make it a cut (a few stray vertices do not).
MIN_CAP_VERTICES = 8


def truncation_caps(bone: BoneModel, volume: Volume | None) -> list[np.ndarray]:
    """Return the mesh vertices of each face of the volume's box that cuts the bone.

    Parameters
    ----------
    bone : BoneModel
        The bone's mesh (model coordinates).
    volume : Volume or None
        Its CT volume (affine to the model coordinates); None: no caps.

    Returns
    -------
    list of (N, 3) arrays
        One array of vertices (model mm) per cutting face; empty when the mesh stays
        inside its volume. Cached on ``bone.extra``.
    """
    if volume is None:
        return []
    key = ("truncation_caps", id(volume))
    cached = bone.extra.get(key)
    if cached is not None:
        return cached
    ijk = world_to_index(volume, bone.vertices)
    caps = []
    for axis, size in enumerate(volume.shape):
        for limit in (-0.5, size - 0.5):
            near = np.abs(ijk[:, axis] - limit) <= CAP_TOLERANCE_VOXELS
            if int(near.sum()) >= MIN_CAP_VERTICES:
                caps.append(np.ascontiguousarray(bone.vertices[near]))
    bone.extra[key] = caps
    return caps


def _erode(mask: np.ndarray, radius_px: float) -> np.ndarray:
    if radius_px <= 0 or mask.all():
        return mask
    distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
    return distance > radius_px


def working_masks(
    cameras: Mapping[str, Camera],
    factor: int,
    fields: Mapping[str, np.ndarray | None] | None,
    caps: Sequence[Sequence[np.ndarray]],
    initial: Sequence[np.ndarray],
    *,
    px_per_mm: float,
    reach_px: float,
) -> dict[str, np.ndarray | None]:
    """Return, per camera, the pixels of the working grid the similarity may use.

    Parameters
    ----------
    cameras : mapping of str to Camera
        The cameras of the working grid (binned by ``factor``).
    factor : int
        Binning factor from the full-resolution frames.
    fields : mapping of str to (H, W) bool array or None, optional
        Full-resolution exposed fields (:func:`~fluorotrack.imaging.field.exposed_field`).
    caps : sequence of sequence of (N, 3) arrays
        Per bone, :func:`truncation_caps`.
    initial : sequence of (4, 4) arrays
        Initial poses of the bones.
    px_per_mm : float
        Full-resolution pixels per mm at the bones.
    reach_px : float
        Reach of the blur and the derivative filter, working pixels (the field is eroded
        and the caps' band widened by it).

    Returns
    -------
    dict of str to (h, w) bool array or None
        None where every pixel may be used.
    """
    out: dict[str, np.ndarray | None] = {}
    band = CUT_BAND_MM * px_per_mm / factor + reach_px
    for c, cam in cameras.items():
        mask = None
        field = (fields or {}).get(c)
        if field is not None:
            h, w = cam.height, cam.width
            binned = cv2.resize(field[:h * factor, :w * factor].astype(np.float32), (w, h),
                                interpolation=cv2.INTER_AREA) if factor > 1 else field
            mask = _erode(np.asarray(binned) >= 0.999, reach_px)
        cut = np.zeros((cam.height, cam.width), np.uint8)
        P = np.asarray(cam.P, dtype=np.float64)
        for bone_caps, tf in zip(caps, initial, strict=True):
            for cap in bone_caps:
                xyz = cap @ tf[:3, :3].T + tf[:3, 3]
                uvw = np.c_[xyz, np.ones(len(xyz))] @ P.T
                uv = uvw[:, :2] / uvw[:, 2:3]
                hull = cv2.convexHull(np.round(uv).astype(np.int32))
                cv2.fillConvexPoly(cut, hull, 1)
        if cut.any():
            r = max(1, int(np.ceil(band)))
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            keep = cv2.dilate(cut, kernel) == 0
            mask = keep if mask is None else mask & keep
        out[c] = mask
    return out
