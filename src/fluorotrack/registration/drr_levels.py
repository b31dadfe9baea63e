"""Working resolutions of the ``drr`` similarity: binned frames, cameras and point grids.

The DRR term does not need the detector's full resolution: at each level the frames are
binned by an integer factor ``b`` (pixel means, ``cv2.INTER_AREA``) chosen so that a pixel
covers about ``pixel_mm`` at the bones (``b = max(1, round(pixel_mm * px_per_mm))``,
``px_per_mm`` = focal length over the source-to-bone distance, mean over cameras and bones
at the initial poses), the cameras are rescaled to the binned grid (pixel centres:
``u' = (u + 0.5) / b - 0.5``), and each bone's attenuation points are sampled with a spacing
of ``drr_point_px`` working pixels at the bones. Two levels serve the step schedule: a coarse one
(``drr_coarse_pixel_mm``) while the finite-difference step is >= 1 mm and the fine one
(``drr_pixel_mm``) after it: a coarse-to-fine pyramid that also costs fewer points where
the steps are large.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.bone_volume import BoneAttenuation
from fluorotrack.models.volume import Volume
from fluorotrack.registration.drr_masks import truncation_caps, working_masks
from fluorotrack.registration.drr_similarity import DrrSimilarity, attenuation_candidates
from fluorotrack.registration.model_cache import cached_bone_attenuation


def binned_camera(camera: Camera, factor: int) -> Camera:
    """Return the camera of the frames binned by ``factor`` (pixel centres kept exact)."""
    if factor == 1:
        return camera
    s = 1.0 / factor
    A = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])
    return Camera(camera.name, A @ np.asarray(camera.P), camera.width // factor,
                  camera.height // factor)


def bin_image(image: np.ndarray, factor: int) -> np.ndarray:
    """Mean of ``factor x factor`` blocks (the partial last row/column dropped), float32."""
    image = np.asarray(image, dtype=np.float32)
    if factor == 1:
        return image
    h, w = (image.shape[0] // factor) * factor, (image.shape[1] // factor) * factor
    return cv2.resize(image[:h, :w], (w // factor, h // factor), interpolation=cv2.INTER_AREA)


def full_scale(image: np.ndarray) -> float:
    """Full scale of a frame's values: its integer type's maximum, else its maximum."""
    image = np.asarray(image)
    if np.issubdtype(image.dtype, np.integer):
        return float(np.iinfo(image.dtype).max)
    return float(np.nanmax(image)) if image.size else 1.0


def drr_level(options: Any, step: float) -> str:
    """Return the level a finite-difference step runs on: ``coarse``, ``fine`` or ``final``.

    Steps of at least ``drr_coarse_step_mm`` run on the coarse level (when
    ``drr_coarse_pixel_mm > 0``), steps of at most ``drr_final_step_mm`` on the final level
    (when ``drr_final_pixel_mm > 0``), the others on the fine level.
    """
    if step >= options.drr_coarse_step_mm and options.drr_coarse_pixel_mm > 0:
        return "coarse"
    if options.drr_final_pixel_mm > 0 and step <= options.drr_final_step_mm:
        return "final"
    return "fine"


class DrrLevels:
    """Builds the ``drr`` similarity of a frame at the level a step size asks for.

    Parameters
    ----------
    cameras : mapping of str to Camera
        Full-resolution cameras.
    bones : sequence of BoneModel
        The bones, in registration order.
    volumes : sequence of Volume or None
        Each bone's CT (HU, mesh coordinates) or None.
    options : RegistrationOptions
        Uses the ``drr_*`` settings, ``intensity`` and the ROI margins.
    intensity : mapping of str to str, optional
        Per-camera intensity mode (overrides ``options.intensity``).
    """

    def __init__(
        self,
        cameras: Mapping[str, Camera],
        bones: Sequence[BoneModel],
        volumes: Sequence[Volume | None],
        options: Any,
        intensity: Mapping[str, str | None] | None = None,
    ) -> None:
        self.cameras = dict(cameras)
        self.bones = list(bones)
        self.volumes = list(volumes)
        self.options = options
        intensity = dict(intensity or {})
        self.intensity = {c: intensity.get(c) or options.intensity for c in self.cameras}

    def px_per_mm(self, initial: Sequence[np.ndarray]) -> float:
        """Mean focal length over source-to-bone distance (px per mm at the bones)."""
        values = []
        for cam in self.cameras.values():
            K, _, _ = cam.krt()
            f = 0.5 * (abs(K[0, 0]) + abs(K[1, 1])) / abs(K[2, 2])
            for bone, tf in zip(self.bones, initial, strict=True):
                centre = tf[:3, :3] @ bone.centroid + tf[:3, 3]
                values.append(f / np.linalg.norm(centre - cam.source_position))
        return float(np.mean(values))

    def factor(self, pixel_mm: float, initial: Sequence[np.ndarray]) -> int:
        """Binning factor whose pixel is closest to ``pixel_mm`` at the bones (>= 1)."""
        return max(1, int(round(pixel_mm * self.px_per_mm(initial))))

    def attenuation(self, index: int, spacing_mm: float, soft_tissue_hu: float = 0.0
                    ) -> BoneAttenuation | None:
        """Bone ``index``'s attenuation points at that spacing (cached on the bone and on disk).

        On disk: :mod:`.model_cache`, shared by every process.
        ``soft_tissue_hu`` is ``T`` of :func:`~fluorotrack.models.bone_volume.bone_attenuation`.
        """
        volume = self.volumes[index]
        if volume is None:
            return None
        opt = self.options
        # snapped to steps of 2.5 % so that frames whose initial poses differ a little reuse
        # the points (resampling a bone's volume costs more than a whole analytic solve)
        spacing_mm = float(np.exp(np.round(np.log(spacing_mm) * 40.0) / 40.0))
        key = ("drr_points", round(spacing_mm, 4), opt.drr_margin_mm, opt.drr_taper_mm,
               soft_tissue_hu)
        bone = self.bones[index]
        cached = bone.extra.get(key)
        if cached is None:
            cached = cached_bone_attenuation(
                bone, volume, spacing_mm=spacing_mm, margin_mm=opt.drr_margin_mm,
                taper_mm=opt.drr_taper_mm, soft_tissue_hu=soft_tissue_hu,
                source=f"volume of {bone.name}")
            bone.extra[key] = cached
        return cached

    def similarity(
        self,
        frames: Mapping[str, np.ndarray],
        scales: Mapping[str, float],
        initial: Sequence[np.ndarray],
        *,
        coarse: bool,
        fields: Mapping[str, np.ndarray | None] | None = None,
        context: bool = True,
        final: bool = False,
    ) -> DrrSimilarity:
        """Return the ``drr`` similarity of a frame at the coarse, fine or final level.

        Parameters
        ----------
        frames : mapping of str to (H, W) array
            Full-resolution frames (trapezoid already corrected).
        scales : mapping of str to float
            Full scale of each camera's frames (:func:`full_scale` of the raw frame).
        initial : sequence of (4, 4) arrays
            Initial poses.
        coarse : bool
            The coarse level (when ``drr_coarse_pixel_mm > 0``).
        fields : mapping of str to (H, W) bool array or None, optional
            Full-resolution exposed fields of the frames
            (:func:`fluorotrack.imaging.field.exposed_field`); with the bones' truncated
            ends they fix the pixels the correlations use (:mod:`.drr_masks`).
        context : bool, optional
            Passed to :class:`~.drr_similarity.DrrSimilarity` (False: the analytic path).
        final : bool, optional
            The final level (when ``drr_final_pixel_mm > 0``).
        """
        opt = self.options
        pixel_mm = opt.drr_pixel_mm
        if coarse and opt.drr_coarse_pixel_mm > 0:
            pixel_mm = opt.drr_coarse_pixel_mm
        elif final and opt.drr_final_pixel_mm > 0:
            pixel_mm = opt.drr_final_pixel_mm
        b = self.factor(pixel_mm, initial)
        cameras = {c: binned_camera(cam, b) for c, cam in self.cameras.items()}
        point_px = opt.drr_point_px
        if final and opt.drr_final_pixel_mm > 0 and opt.drr_final_point_px > 0:
            point_px = opt.drr_final_point_px
        spacing = point_px * b / self.px_per_mm(initial)
        images = {}
        for c in self.cameras:
            binned = bin_image(frames[c], b)
            cands = attenuation_candidates(binned, self.intensity[c], full_scale=scales[c])
            if opt.drr_sigma > 0:
                cands = [(n, cv2.GaussianBlur(a, (0, 0), sigmaX=opt.drr_sigma,
                                              sigmaY=opt.drr_sigma)) for n, a in cands]
            images[c] = cands
        # the mesh's fill (T < 0) at the final level only: from 3 mm starts it led the
        # coarse and fine levels off (docs/registration.md, "what biases the rotations")
        fill = opt.drr_final_soft_tissue_hu if final and opt.drr_final_pixel_mm > 0 else 0.0
        att = [self.attenuation(i, spacing, fill) for i in range(len(self.bones))]
        caps = [truncation_caps(bone, volume)
                for bone, volume in zip(self.bones, self.volumes, strict=True)]
        valid = working_masks(cameras, b, fields, caps, initial,
                              px_per_mm=self.px_per_mm(initial),
                              reach_px=3.0 * opt.drr_sigma + 1.0)
        return DrrSimilarity(
            images, cameras, self.bones, att, initial, sigma=opt.drr_sigma,
            measure=opt.drr_measure, roi_margin_px=opt.roi_margin_px / b,
            roi_margin_frac=opt.roi_margin_frac, valid=valid,
            pixel_mm=b / self.px_per_mm(initial), context=context,
        )
