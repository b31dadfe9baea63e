"""Occluding contours of a bone mesh seen from an X-ray source, and their rendering.

The occluding contour of a mesh seen from a point source ``s`` is the set of mesh edges
shared by one face that faces the source and one that faces away. A face with outward
normal ``n`` and a vertex ``a`` faces the source when ``n . (a - s) < 0``. X-rays show
hidden contours as well, so there is no visibility test: every such edge is kept. The
edge-face adjacency is precomputed with the :class:`~fluorotrack.models.bone.BoneModel`;
the facing test runs in the model frame (the source is moved into it), so a pose costs
one matrix-vector product per face and no vertex transform except for the contour's own
vertices.

Contour edges are projected with the camera's ``P`` and grouped into chains (edges that
share a vertex). :func:`render_virtual_edges` draws the segments of chains at least
``min_length`` px long (projected length; the paper keeps segments longer than 100 px at
2688 px width) anti-aliased with 4 fractional bits (1/16 px) into a region of interest
and dilates the drawing twice with a 3x3 square, giving the paper's ``V'``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.models.bone import BoneModel
from fluorotrack.registration import _kernels

#: Fractional bits of the sub-pixel line drawing (OpenCV ``shift``).
SHIFT_BITS = 4


@dataclass(frozen=True)
class Roi:
    """A rectangular region of interest of an image, in whole pixels.

    Parameters
    ----------
    x0, y0 : int
        Column and row of the top-left pixel.
    width, height : int
        Size in pixels.
    """

    x0: int
    y0: int
    width: int
    height: int

    @property
    def slices(self) -> tuple[slice, slice]:
        """``(rows, columns)`` slices that cut the ROI out of a full image."""
        return slice(self.y0, self.y0 + self.height), slice(self.x0, self.x0 + self.width)

    def overlaps(self, other: Roi) -> bool:
        """Return True when the two rectangles share at least one pixel."""
        return (
            self.x0 < other.x0 + other.width
            and other.x0 < self.x0 + self.width
            and self.y0 < other.y0 + other.height
            and other.y0 < self.y0 + self.height
        )


@dataclass(frozen=True, eq=False)
class _ContourTables:
    face_normals: np.ndarray  # (M, 3)
    face_offsets: np.ndarray  # (M,) n . a for a vertex a of the face
    edges: np.ndarray  # (E, 2) interior edges only
    face0: np.ndarray  # (E,)
    face1: np.ndarray  # (E,)


def _tables(bone: BoneModel) -> _ContourTables:
    cached = bone.extra.get("contour_tables")
    if isinstance(cached, _ContourTables):
        return cached
    normals = bone.face_normals
    offsets = np.einsum("ij,ij->i", normals, bone.vertices[bone.faces[:, 0]])
    interior = bone.edge_faces[:, 1] >= 0
    tables = _ContourTables(
        face_normals=np.ascontiguousarray(normals),
        face_offsets=offsets,
        edges=np.ascontiguousarray(bone.edges[interior]),
        face0=np.ascontiguousarray(bone.edge_faces[interior, 0]),
        face1=np.ascontiguousarray(bone.edge_faces[interior, 1]),
    )
    bone.extra["contour_tables"] = tables
    return tables


def source_in_model(tf_world_bone: np.ndarray, source_world: np.ndarray) -> np.ndarray:
    """Return the X-ray source position in the bone's model frame.

    Parameters
    ----------
    tf_world_bone : (4, 4) array of float
        Pose of the bone.
    source_world : (3,) array of float
        Source position in world mm.

    Returns
    -------
    (3,) array of float
    """
    rot = tf_world_bone[:3, :3]
    return rot.T @ (np.asarray(source_world, dtype=np.float64) - tf_world_bone[:3, 3])


def contour_edges(bone: BoneModel, source_model: np.ndarray) -> np.ndarray:
    """Mesh edges on the occluding contour seen from a source given in model coordinates.

    Parameters
    ----------
    bone : BoneModel
        The bone (adjacency and face normals are cached in ``bone.extra``).
    source_model : (3,) array of float
        Source position in the bone's model frame, mm.

    Returns
    -------
    (K, 2) array of int
        Vertex indices of the contour edges.
    """
    tab = _tables(bone)
    front = tab.face_normals @ np.asarray(source_model, dtype=np.float64) > tab.face_offsets
    return tab.edges[front[tab.face0] != front[tab.face1]]


def offset_bone(bone: BoneModel, offset_mm: float) -> BoneModel:
    """Return a copy of a bone with its vertices moved along their normals (contours only).

    The vertex normals are the area-weighted means of the adjacent outward face normals;
    ``offset_mm < 0`` moves the surface inward. Used to draw the virtual contour where
    the image edge of a projected bone lies: inside the silhouette (see
    ``docs/registration.md``, "Edge offset"). The anatomical frame is kept.

    Parameters
    ----------
    bone : BoneModel
        The bone.
    offset_mm : float
        Signed distance to move every vertex along its normal, mm.

    Returns
    -------
    BoneModel
        ``bone`` itself when ``offset_mm == 0``, else a new model (name unchanged).
    """
    if offset_mm == 0:
        return bone
    tri = bone.vertices[bone.faces]
    area_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(bone.vertices)
    for k in range(3):
        np.add.at(normals, bone.faces[:, k], area_normals)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals /= np.where(norm > 0, norm, 1.0)
    return BoneModel(
        name=bone.name, vertices=bone.vertices + float(offset_mm) * normals,
        faces=bone.faces, tf_model_anat=bone.tf_model_anat,
    )


def project(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Project world points with a 3x4 matrix; ``(N, 3) -> (N, 2)`` pixels (u, v)."""
    uvw = points @ P[:, :3].T + P[:, 3]
    return uvw[:, :2] / uvw[:, 2:3]


def contour_segments_px(
    bone: BoneModel,
    tf_world_bone: np.ndarray,
    P: np.ndarray,
    source_world: np.ndarray,
    *,
    min_length: float = 0.0,
) -> np.ndarray:
    """Projected occluding-contour segments, filtered by chain length.

    Parameters
    ----------
    bone : BoneModel
        The bone.
    tf_world_bone : (4, 4) array of float
        Its pose.
    P : (3, 4) array of float
        Camera projection matrix.
    source_world : (3,) array of float
        The camera's source position (world mm).
    min_length : float, optional
        Chains (edges connected through shared vertices) whose projected length is
        shorter than this (px) are dropped.

    Returns
    -------
    (K, 2, 2) array of float
        Segment end points ``[[u0, v0], [u1, v1]]`` in pixels.
    """
    edges = contour_edges(bone, source_in_model(tf_world_bone, source_world))
    if edges.shape[0] == 0:
        return np.zeros((0, 2, 2))
    used, local = np.unique(edges, return_inverse=True)
    local = local.reshape(edges.shape)
    pts = bone.vertices[used] @ tf_world_bone[:3, :3].T + tf_world_bone[:3, 3]
    uv = project(P, pts)
    seg = uv[local]
    if min_length > 0:
        lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
        chain = _kernels.chain_lengths(local.astype(np.int64), used.shape[0], lengths)
        seg = seg[chain >= min_length]
    return seg


def occluding_contour_segments(
    bone: BoneModel, tf_world_bone: np.ndarray, camera: Camera, *, min_length: float = 0.0
) -> np.ndarray:
    """Pixel segments of a bone's occluding contour in a camera (also used by overlays).

    Parameters
    ----------
    bone : BoneModel
        The bone.
    tf_world_bone : (4, 4) array of float
        Its pose (model to world mm).
    camera : Camera
        The camera; its source position is the centre of projection of ``P``.
    min_length : float, optional
        Drop contour chains shorter than this many pixels (default: keep all).

    Returns
    -------
    (K, 2, 2) array of float
        Segment end points in pixels (u, v).
    """
    tf = np.asarray(tf_world_bone, dtype=np.float64)
    return contour_segments_px(
        bone, tf, np.asarray(camera.P, dtype=np.float64), camera.source_position,
        min_length=min_length,
    )


def projected_roi(
    bone: BoneModel,
    tf_world_bone: np.ndarray,
    P: np.ndarray,
    width: int,
    height: int,
    *,
    margin_px: float = 20.0,
    margin_frac: float = 0.1,
) -> Roi | None:
    """Bounding box of the bone's projected vertices, enlarged and clipped to the image.

    Parameters
    ----------
    bone : BoneModel
        The bone.
    tf_world_bone : (4, 4) array of float
        Its pose.
    P : (3, 4) array of float
        Projection matrix.
    width, height : int
        Image size.
    margin_px : float, optional
        Fixed enlargement on every side, px.
    margin_frac : float, optional
        Further enlargement on every side as a fraction of the box's larger side.

    Returns
    -------
    Roi or None
        ``None`` when the box misses the image.
    """
    pts = bone.vertices @ tf_world_bone[:3, :3].T + tf_world_bone[:3, 3]
    uv = project(P, pts)
    lo = uv.min(axis=0)
    hi = uv.max(axis=0)
    pad = margin_px + margin_frac * float(np.max(hi - lo))
    x0 = max(0, int(np.floor(lo[0] - pad)))
    y0 = max(0, int(np.floor(lo[1] - pad)))
    x1 = min(width, int(np.ceil(hi[0] + pad)) + 1)
    y1 = min(height, int(np.ceil(hi[1] + pad)) + 1)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return Roi(x0, y0, x1 - x0, y1 - y0)


_KERNEL3 = np.ones((3, 3), dtype=np.uint8)


def render_virtual_edges(
    segments: np.ndarray,
    roi: Roi,
    *,
    dilations: int = 2,
    antialias: bool = True,
    ramp: bool = False,
) -> np.ndarray:
    """Draw contour segments into the ROI and dilate: the paper's ``V'``.

    Parameters
    ----------
    segments : (K, 2, 2) array of float
        Segment end points in full-image pixels.
    roi : Roi
        Region drawn; segments are clipped to it.
    dilations : int, optional
        Number of 3x3 dilations (the paper: 2).
    antialias : bool, optional
        Anti-aliased lines (sub-pixel intensity) instead of 8-connected ones.
    ramp : bool, optional
        Instead of the last dilation alone, average the drawing and each of its
        successive dilations, so that ``V'`` falls off linearly with the distance from
        the contour (an intensity gradient across the dilated band).

    Returns
    -------
    (roi.height, roi.width) array of uint8
        ``V'`` with values 0..255.
    """
    image = np.zeros((roi.height, roi.width), dtype=np.uint8)
    if segments.shape[0]:
        offset = np.array([roi.x0, roi.y0], dtype=np.float64)
        fixed = np.rint((segments - offset) * (1 << SHIFT_BITS))
        # keep coordinates far inside int32 range; far-away points are clipped by OpenCV
        fixed = np.clip(fixed, -(1 << 24), 1 << 24).astype(np.int32)
        line_type = cv2.LINE_AA if antialias else cv2.LINE_8
        cv2.polylines(image, fixed, False, 255, 1, line_type, SHIFT_BITS)
    if dilations <= 0:
        return image
    if not ramp:
        return cv2.dilate(image, _KERNEL3, iterations=int(dilations))
    acc = image.astype(np.uint16)
    layer = image
    for _ in range(int(dilations)):
        layer = cv2.dilate(layer, _KERNEL3)
        acc += layer
    return (acc // (int(dilations) + 1)).astype(np.uint8)
