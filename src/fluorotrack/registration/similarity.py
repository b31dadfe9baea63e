"""Similarity terms between a bone's pose and the edge images of one frame.

A similarity term scores one bone at one pose against the prepared frame; the optimiser
only calls :meth:`BoneSimilarity.score`, so another term (e.g. an intensity DRR term)
plugs in by implementing that one method.

Eq. (1) of Ito et al. (2015), :class:`EdgeSimilarity`
-----------------------------------------------------
For bone ``i`` and each camera ``c``::

    S_i = sum_c  F_c . V'_c / (sqrt(F_c . F_c) sqrt(V'_c . V'_c))

``F_c`` is the binary edge image of the frame (0/1), ``V'_c`` the twice-dilated virtual
contour image of the bone at the pose (0..1, anti-aliased), and the dot products run over
the pixels of a fixed region of interest: the bounding box of the bone's projection at the
*initial* pose of the registration, enlarged by ``roi_margin_px + roi_margin_frac * size``
on every side and clipped to the image. Fixing the ROI for the whole optimisation keeps
``F . F`` constant, so the score changes only through ``V'``; contours that leave the ROI
are clipped. A camera whose ROI holds no edge pixel, or whose ``V'`` is empty, adds 0.
Each camera term lies in [0, 1], so ``S_i`` lies in [0, number of cameras].

With ``edge_sigma > 0`` the edge image is blurred by a Gaussian of that many pixels
before the products (the "gaussian" mode: a smoother score with a wider basin); 0 is the
paper's binary ``F``.

With ``binarize=False`` the images are used as weights (e.g. the gradient magnitude of
the frame, the "gradient" mode) and with ``zero_mean=True`` both ``F`` and ``V'`` have
their mean over the ROI removed, so that each camera term is the Pearson correlation
coefficient of the two images over the ROI (in [-1, 1]).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.models.bone import BoneModel
from fluorotrack.registration import _kernels
from fluorotrack.registration.contours import (
    Roi,
    contour_segments_px,
    offset_bone,
    project,
    projected_roi,
    render_virtual_edges,
)


class BoneSimilarity(Protocol):
    """What the optimiser needs from a similarity term."""

    def score(self, bone_index: int, tf_world_bone: np.ndarray) -> float:
        """Similarity of bone ``bone_index`` at pose ``tf_world_bone`` (larger is better)."""
        ...


@dataclass(eq=False)
class _View:
    roi: Roi
    edges: np.ndarray  # float32 (h, w), the ROI's F
    ff: float


class EdgeSimilarity:
    """Eq. (1): summed normalised correlation of edge images and dilated contours.

    Parameters
    ----------
    edge_images : mapping of str to (H, W) array
        Edge image ``F`` per camera name (non-zero = edge).
    cameras : mapping of str to Camera
        The cameras, same names.
    bones : sequence of BoneModel
        The bones, indexed as in :meth:`score`.
    initial : sequence of (4, 4) arrays
        Initial pose of each bone; fixes the regions of interest.
    min_contour_px : float
        Contour chains shorter than this (projected px) are not drawn.
    dilations : int, optional
        3x3 dilations of the virtual image (paper: 2).
    roi_margin_px, roi_margin_frac : float, optional
        Enlargement of the ROI around the projected bone.
    edge_sigma : float, optional
        Gaussian blur (px) of ``F`` before correlation; 0 = the paper's binary ``F``.
    antialias : bool, optional
        Draw contours anti-aliased (sub-pixel) instead of 8-connected.
    ramp : bool, optional
        ``V'`` falls off linearly across the dilated band (see
        :func:`~fluorotrack.registration.contours.render_virtual_edges`).
    binarize : bool, optional
        Use ``F > 0`` (the paper); ``False`` uses the image values as weights.
    zero_mean : bool, optional
        Correlate ``F`` and ``V'`` after removing their means over the ROI.
    """

    def __init__(
        self,
        edge_images: Mapping[str, np.ndarray],
        cameras: Mapping[str, Camera],
        bones: Sequence[BoneModel],
        initial: Sequence[np.ndarray],
        *,
        min_contour_px: float,
        dilations: int = 2,
        roi_margin_px: float = 20.0,
        roi_margin_frac: float = 0.1,
        edge_sigma: float = 0.0,
        antialias: bool = True,
        ramp: bool = False,
        binarize: bool = True,
        zero_mean: bool = False,
    ) -> None:
        self.bones = list(bones)
        self.camera_names = list(cameras)
        self.min_contour_px = float(min_contour_px)
        self.dilations = int(dilations)
        self.antialias = bool(antialias)
        self.ramp = bool(ramp)
        self.zero_mean = bool(zero_mean)
        self._P = {c: np.asarray(cameras[c].P, dtype=np.float64) for c in self.camera_names}
        self._source = {c: np.asarray(cameras[c].source_position) for c in self.camera_names}
        self.views: list[dict[str, _View]] = []
        for rois in _fixed_rois(self.bones, initial, cameras, self._P,
                                roi_margin_px, roi_margin_frac):
            per_cam: dict[str, _View] = {}
            for c, roi in rois.items():
                f = np.asarray(edge_images[c])[roi.slices]
                f = (f > 0).astype(np.float32) if binarize else f.astype(np.float32)
                if edge_sigma > 0:
                    f = cv2.GaussianBlur(f, (0, 0), sigmaX=edge_sigma, sigmaY=edge_sigma)
                if self.zero_mean:
                    f = f - np.float32(f.mean())
                f = np.ascontiguousarray(f)
                per_cam[c] = _View(roi=roi, edges=f, ff=float(np.dot(f.ravel(), f.ravel())))
            self.views.append(per_cam)

    def rois(self, bone_index: int) -> dict[str, Roi]:
        """Return the fixed region of interest of a bone in each camera that sees it."""
        return {c: v.roi for c, v in self.views[bone_index].items()}

    def camera_scores(self, bone_index: int, tf_world_bone: np.ndarray) -> dict[str, float]:
        """Return the per-camera terms of Eq. (1) (each in [0, 1]; [-1, 1] if zero-mean)."""
        bone = self.bones[bone_index]
        out: dict[str, float] = {}
        for c, view in self.views[bone_index].items():
            if view.ff <= 0:
                out[c] = 0.0
                continue
            seg = contour_segments_px(
                bone, tf_world_bone, self._P[c], self._source[c], min_length=self.min_contour_px
            )
            v = render_virtual_edges(
                seg, view.roi, dilations=self.dilations, antialias=self.antialias,
                ramp=self.ramp,
            ).ravel().astype(np.float32)
            vv = float(np.dot(v, v))
            if self.zero_mean:
                vv -= float(v.sum()) ** 2 / v.size
            if vv <= 0:
                out[c] = 0.0
                continue
            out[c] = float(np.dot(view.edges.ravel(), v)) / (np.sqrt(view.ff) * np.sqrt(vv))
        return out

    def score(self, bone_index: int, tf_world_bone: np.ndarray) -> float:
        """``S_i`` of Eq. (1) for bone ``bone_index`` at the given pose."""
        return float(sum(self.camera_scores(bone_index, tf_world_bone).values()))


def _sobel(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3),
            cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3))


def _centred(a: np.ndarray) -> tuple[np.ndarray, float]:
    a = (a - np.float32(a.mean())).ravel()
    return a, float(np.sqrt(np.dot(a, a)))


def _fixed_rois(
    bones: Sequence[BoneModel],
    initial: Sequence[np.ndarray],
    cameras: Mapping[str, Camera],
    projections: Mapping[str, np.ndarray],
    margin_px: float,
    margin_frac: float,
) -> list[dict[str, Roi]]:
    """Return, per bone, its fixed ROI in each camera its initial pose projects into."""
    out: list[dict[str, Roi]] = []
    for bone, tf in zip(bones, initial, strict=True):
        rois: dict[str, Roi] = {}
        for c, cam in cameras.items():
            roi = projected_roi(
                bone, np.asarray(tf, dtype=np.float64), projections[c], cam.width, cam.height,
                margin_px=margin_px, margin_frac=margin_frac,
            )
            if roi is not None:
                rois[c] = roi
        out.append(rois)
    return out


@dataclass(eq=False)
class _IntensityView:
    roi: Roi
    parts: list[tuple[np.ndarray, float]]  # zero-mean image terms and their norms


class PathLengthSimilarity:
    """Correlation of the frame with the bone's projected path length (ours, not the paper's).

    For each camera the mesh is rasterised into a path-length image ``T`` (length of each
    pixel ray inside the closed mesh, mm; :func:`~._kernels.path_length_image`) over the
    bone's fixed ROI, blurred by a Gaussian of ``sigma`` px (the image's own blur). It is
    compared with the attenuation image ``A`` (the negated windowed frame: bone is dark):

    - ``measure="gradient"``: gradient correlation, the mean of the Pearson correlations of
      the x and of the y Sobel derivatives of ``T`` and ``A`` over the ROI (insensitive
      to the smooth soft-tissue background);
    - ``measure="intensity"``: the Pearson correlation of ``T`` and ``A``.

    With ``shell_mm > 0`` the bone is modelled as a dense cortical shell of that thickness
    around a less dense interior: a second path-length image ``T_in`` of the mesh moved
    inward by ``shell_mm`` (:func:`~.contours.offset_bone`) is rasterised, and each
    correlation is the multiple correlation of the frame's part with the two parts of
    ``T - T_in`` (shell) and ``T_in`` (interior), i.e. the best linear
    mix of the two densities (``sqrt(a^T G^-1 a) / |A|``, G the Gram matrix of the two
    centred parts, a their products with the centred frame part), signed by the shell's
    own correlation.

    Each camera term lies in [-1, 1]; ``S_i`` is their sum. Unlike the edge terms, the whole
    projected body counts, not only where its contour falls on an edge pixel, so a
    soft (blurred) silhouette does not pull the pose.

    Parameters
    ----------
    images : mapping of str to (H, W) float32 array
        Attenuation image ``A`` per camera (already windowed and blurred).
    cameras : mapping of str to Camera
        The cameras.
    bones : sequence of BoneModel
        Closed, outward-oriented meshes.
    initial : sequence of (4, 4) arrays
        Initial poses (fix the ROIs).
    sigma : float, optional
        Gaussian blur of ``T``, px.
    measure : {"gradient", "intensity"}, optional
        See above.
    shell_mm : float, optional
        Cortical shell thickness of the two-density model, mm (0: uniform density).
    roi_margin_px, roi_margin_frac : float, optional
        Enlargement of the ROI.
    """

    def __init__(
        self,
        images: Mapping[str, np.ndarray],
        cameras: Mapping[str, Camera],
        bones: Sequence[BoneModel],
        initial: Sequence[np.ndarray],
        *,
        sigma: float = 1.0,
        measure: str = "gradient",
        shell_mm: float = 0.0,
        roi_margin_px: float = 20.0,
        roi_margin_frac: float = 0.1,
    ) -> None:
        if measure not in ("gradient", "intensity"):
            raise ValueError(f"measure: {measure!r} is not 'gradient' or 'intensity'")
        self.bones = list(bones)
        self.camera_names = list(cameras)
        self.sigma = float(sigma)
        self.measure = measure
        self.shell_mm = float(shell_mm)
        self._inner = [offset_bone(b, -self.shell_mm) if self.shell_mm > 0 else None
                       for b in self.bones]
        self._P = {c: np.asarray(cameras[c].P, dtype=np.float64) for c in self.camera_names}
        self._source = {c: np.asarray(cameras[c].source_position) for c in self.camera_names}
        self.views: list[dict[str, _IntensityView]] = []
        for rois in _fixed_rois(self.bones, initial, cameras, self._P,
                                roi_margin_px, roi_margin_frac):
            per_cam: dict[str, _IntensityView] = {}
            for c, roi in rois.items():
                a = np.ascontiguousarray(np.asarray(images[c])[roi.slices], dtype=np.float32)
                per_cam[c] = _IntensityView(roi=roi, parts=[_centred(p) for p in self._parts(a)])
            self.views.append(per_cam)

    def _parts(self, image: np.ndarray) -> tuple[np.ndarray, ...]:
        return _sobel(image) if self.measure == "gradient" else (image,)

    def rois(self, bone_index: int) -> dict[str, Roi]:
        """Return the fixed region of interest of a bone in each camera that sees it."""
        return {c: v.roi for c, v in self.views[bone_index].items()}

    def path_length(self, bone_index: int, tf_world_bone: np.ndarray, camera: str, *,
                    inner: bool = False) -> np.ndarray:
        """Return the blurred path-length image ``T`` (mm) over the bone's ROI in a camera.

        ``inner=True``: that of the interior (the mesh moved inward by ``shell_mm``).
        """
        bone = self._inner[bone_index] if inner else self.bones[bone_index]
        if bone is None:
            raise ValueError("path_length: no inner surface (shell_mm is 0)")
        roi = self.views[bone_index][camera].roi
        tf = np.asarray(tf_world_bone, dtype=np.float64)
        pts = bone.vertices @ tf[:3, :3].T + tf[:3, 3]
        uv = project(self._P[camera], pts)
        depth = np.linalg.norm(pts - self._source[camera], axis=1)
        depth -= depth.mean()
        out = np.zeros((roi.height, roi.width))
        _kernels.path_length_image(
            np.ascontiguousarray(uv[bone.faces]), np.ascontiguousarray(depth[bone.faces]),
            roi.x0, roi.y0, out,
        )
        out = out.astype(np.float32)
        if self.sigma > 0:
            out = cv2.GaussianBlur(out, (0, 0), sigmaX=self.sigma, sigmaY=self.sigma)
        return out

    def camera_scores(self, bone_index: int, tf_world_bone: np.ndarray) -> dict[str, float]:
        """Return the per-camera correlations (each in [-1, 1]; 0 for an empty image)."""
        out: dict[str, float] = {}
        for c, view in self.views[bone_index].items():
            t = self.path_length(bone_index, tf_world_bone, c)
            total = 0.0
            if self.shell_mm > 0:
                t_in = self.path_length(bone_index, tf_world_bone, c, inner=True)
                pairs = zip(view.parts, self._parts(t - t_in), self._parts(t_in), strict=True)
                for (a, na), shell, core in pairs:
                    p, n_p = _centred(shell)
                    q, n_q = _centred(core)
                    if na <= 0 or n_p <= 0:
                        continue
                    ap = float(np.dot(a, p)) / (na * n_p)
                    if n_q <= 0:
                        total += ap
                        continue
                    aq = float(np.dot(a, q)) / (na * n_q)
                    pq = float(np.dot(p, q)) / (n_p * n_q)
                    det = 1.0 - pq * pq
                    if det <= 1e-9:
                        total += ap
                        continue
                    r2 = (ap * ap + aq * aq - 2.0 * ap * aq * pq) / det
                    total += float(np.copysign(np.sqrt(max(r2, 0.0)), ap))
            else:
                for (a, na), part in zip(view.parts, self._parts(t), strict=True):
                    p, npart = _centred(part)
                    if na > 0 and npart > 0:
                        total += float(np.dot(a, p)) / (na * npart)
            out[c] = total / len(view.parts)
        return out

    def score(self, bone_index: int, tf_world_bone: np.ndarray) -> float:
        """``S_i``: the sum of the per-camera correlations."""
        return float(sum(self.camera_scores(bone_index, tf_world_bone).values()))
