"""The ``drr`` similarity: each camera's sum of the bones' DRRs against the frame.

Model image
-----------
Per camera ``c`` and bone ``i`` the model image over the bone's fixed ROI (fixed by the
initial poses, as for the other terms) is ::

    M_ic = D_i(tf_i) + sum_{j != i} D_j(tf_j^context)

``D_i`` is bone ``i``'s DRR (:mod:`.drr_render`: its CT attenuation points splatted and
blurred by ``sigma``; a bone without a volume is its mesh's uniform-density path length), so
each ROI sees its neighbours where they overlap in projection. The neighbours are held at
their *context* poses (:meth:`DrrSimilarity.set_context`), which the solver updates between
BFGS runs; within one run the objective is a sum of per-bone terms, so the optimiser's
one-bone finite differences stay exact.

Measure
-------
``measure = "gradient"`` (default): gradient correlation, the mean of the Pearson
correlations of the x and of the y Sobel derivatives of ``M_ic`` and of the frame over the
ROI; insensitive to a smooth background and to any increasing affine grey-level map, and
little affected by structures whose edges do not correlate with the bones'. ``"ncc"``: the
Pearson correlation of the images themselves. Each camera term lies in [-1, 1].

Intensity
---------
The frame must be (a monotone map of) the line integral. Per camera, the prepared frame
offers candidate attenuation images (:func:`attenuation_candidates`): for ``"log"`` the
frame and its negative (bone bright or dark), for ``"linear"`` ``-log`` of the transmitted
intensity with the bone dark or bright, for ``"auto"`` all four. The candidate whose
summed correlation over all bones' ROIs at the initial poses is highest is used for the
whole registration (:attr:`DrrSimilarity.chosen`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.bone_volume import BoneAttenuation, uniform_attenuation_per_mm
from fluorotrack.registration.contours import Roi
from fluorotrack.registration.drr_render import depth_projection, mesh_path_length, splat_drr
from fluorotrack.registration.similarity import _fixed_rois

#: Intensity handling of a camera's frames.
INTENSITY_MODES = ("log", "linear", "auto", "log-dark", "log-bright", "linear-dark",
                   "linear-bright")
#: The candidate names; as a mode, each is used alone (the polarity is known).
INTENSITY_CANDIDATES = ("log-dark", "log-bright", "linear-dark", "linear-bright")
#: Measures of the ``drr`` similarity.
DRR_MEASURES = ("gradient", "ncc")


def attenuation_candidates(image: np.ndarray, mode: str, *, full_scale: float) -> list[
        tuple[str, np.ndarray]]:
    """Return the named candidate attenuation images of one frame.

    Parameters
    ----------
    image : (H, W) array
        The frame (after trapezoid correction and binning), any numeric type.
    mode : {"log", "linear", "auto"}
        ``"log"``: the frame is linear in the line integral (log-converted fluoroscopy):
        candidates ``"log-dark"`` = ``-x`` and ``"log-bright"`` = ``x``. ``"linear"``: the
        frame is proportional to the transmitted intensity: ``"linear-dark"`` =
        ``-log(x / s)`` and ``"linear-bright"`` = ``-log((s - x) / s)`` (an inverted display,
        bone bright), ``s`` the full scale, values floored at ``s / 4096``. ``"auto"``: all
        four. A candidate's name (``"linear-dark"``, ...): that candidate alone, for frames
        whose convention is known (the automatic choice compares correlations at the initial
        poses, which a poor first pose can get wrong).
    full_scale : float
        ``s``: 255 for 8-bit, 65535 for 16-bit frames, the maximum for float frames.

    Returns
    -------
    list of (str, float32 array)
    """
    if mode in INTENSITY_CANDIDATES:
        all_four = attenuation_candidates(image, "auto", full_scale=full_scale)
        return [c for c in all_four if c[0] == mode]
    x = np.asarray(image, dtype=np.float32)
    out: list[tuple[str, np.ndarray]] = []
    if mode in ("log", "auto"):
        out += [("log-dark", -x), ("log-bright", x.copy())]
    if mode in ("linear", "auto"):
        s = np.float32(max(full_scale, 1e-12))
        floor = s / np.float32(4096.0)
        out += [
            ("linear-dark", -np.log(np.maximum(x, floor) / s)),
            ("linear-bright", -np.log(np.maximum(s - x, floor) / s)),
        ]
    if not out:
        raise ValueError(f"intensity: {mode!r} is not one of {INTENSITY_MODES}")
    return out


def _parts(image: np.ndarray, measure: str) -> list[np.ndarray]:
    if measure == "ncc":
        return [image]
    return [cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3),
            cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3)]


def _centred(a: np.ndarray) -> tuple[np.ndarray, float]:
    if a.size == 0:
        return a.ravel(), 0.0
    a = (a - np.float32(a.mean())).ravel()
    return a, float(np.sqrt(np.dot(a, a)))


@dataclass(eq=False)
class _DrrView:
    roi: Roi
    candidates: list[list[tuple[np.ndarray, float]]]  # per candidate, centred parts + norms
    context: np.ndarray  # neighbours' DRRs over this ROI
    index: np.ndarray | None = None  # flat indices of the ROI's pixels in use (None: all)


def _roi_index(valid: np.ndarray | None, roi: Roi) -> np.ndarray | None:
    """Flat indices of the usable pixels of ``roi`` (None when all are usable)."""
    if valid is None:
        return None
    inside = valid[roi.slices]
    return None if inside.all() else np.flatnonzero(inside)


def _pick(a: np.ndarray, index: np.ndarray | None) -> np.ndarray:
    return a.ravel() if index is None else a.ravel()[index]


class DrrSimilarity:
    """Correlation of the frame with the sum of the bones' DRRs (module docstring).

    Parameters
    ----------
    images : mapping of str to list of (str, (H, W) float32 array)
        Per camera, the named candidate attenuation images (:func:`attenuation_candidates`),
        on the cameras' pixel grid.
    cameras : mapping of str to Camera
        The cameras (of the working resolution).
    bones : sequence of BoneModel
        The bones, indexed as in :meth:`score`.
    attenuations : sequence of BoneAttenuation or None
        Per bone, its CT attenuation points, or None (uniform-density path length).
    initial : sequence of (4, 4) arrays
        Initial poses (fix the ROIs, the first context and the intensity candidate).
    sigma : float, optional
        Gaussian blur of the DRRs, px.
    measure : {"gradient", "ncc"}, optional
        See the module docstring.
    roi_margin_px, roi_margin_frac : float, optional
        Enlargement of the ROIs.
    valid : mapping of str to (H, W) bool array or None, optional
        Per camera, the pixels the correlations may use (:mod:`.drr_masks`: the exposed
        field, away from truncated bone ends); a camera without one uses every pixel.
    pixel_mm : float, optional
        Size of a pixel of ``images`` at the bones, mm (:meth:`preferred_shifts_mm`).
    context : bool, optional
        False: render nothing here (no neighbours' context, candidate 0 until
        :attr:`chosen` is set): for :class:`~.drr_gradient.DrrTerm`, which renders every
        bone where it is and chooses the candidates itself.
    """

    def __init__(
        self,
        images: Mapping[str, Sequence[tuple[str, np.ndarray]]],
        cameras: Mapping[str, Camera],
        bones: Sequence[BoneModel],
        attenuations: Sequence[BoneAttenuation | None],
        initial: Sequence[np.ndarray],
        *,
        sigma: float = 1.0,
        measure: str = "gradient",
        roi_margin_px: float = 20.0,
        roi_margin_frac: float = 0.1,
        valid: Mapping[str, np.ndarray | None] | None = None,
        pixel_mm: float = 1.0,
        context: bool = True,
    ) -> None:
        if measure not in DRR_MEASURES:
            raise ValueError(f"measure: {measure!r} is not one of {DRR_MEASURES}")
        self.bones = list(bones)
        self.attenuations = list(attenuations)
        self.camera_names = list(cameras)
        self.sigma = float(sigma)
        self.measure = measure
        self.pixel_mm = float(pixel_mm)
        self._P = {c: np.asarray(cameras[c].P, dtype=np.float64) for c in self.camera_names}
        self._source = {c: np.asarray(cameras[c].source_position) for c in self.camera_names}
        self._depth = {c: depth_projection(cameras[c]) for c in self.camera_names}
        self._density = uniform_attenuation_per_mm()
        self.candidate_names = {c: [name for name, _ in images[c]] for c in self.camera_names}
        self.views: list[dict[str, _DrrView]] = []
        for rois in _fixed_rois(self.bones, initial, cameras, self._P,
                                roi_margin_px, roi_margin_frac):
            per_cam: dict[str, _DrrView] = {}
            for c, roi in rois.items():
                index = _roi_index((valid or {}).get(c), roi)
                cands = []
                for _, image in images[c]:
                    a = np.ascontiguousarray(image[roi.slices], dtype=np.float32)
                    cands.append([_centred(_pick(p, index)) for p in _parts(a, measure)])
                per_cam[c] = _DrrView(roi=roi, candidates=cands,
                                      context=np.zeros((roi.height, roi.width), np.float32),
                                      index=index)
            self.views.append(per_cam)
        self.chosen = dict.fromkeys(self.camera_names, 0)
        if context:
            self.set_context(initial)
            self._choose_candidates(initial)

    def rois(self, bone_index: int) -> dict[str, Roi]:
        """Return the fixed region of interest of a bone in each camera that sees it."""
        return {c: v.roi for c, v in self.views[bone_index].items()}

    def render(self, bone_index: int, tf_world_bone: np.ndarray, camera: str, roi: Roi
               ) -> np.ndarray:
        """Return bone ``bone_index``'s blurred DRR over ``roi`` in ``camera``."""
        att = self.attenuations[bone_index]
        if att is None:
            return mesh_path_length(
                self.bones[bone_index], tf_world_bone, self._P[camera], self._source[camera],
                roi, density=self._density, sigma=self.sigma,
            )
        P, area = self._depth[camera]
        return splat_drr(att.points, att.weights, tf_world_bone, P, area, roi, sigma=self.sigma)

    def set_context(self, poses: Sequence[np.ndarray]) -> None:
        """Hold every bone's neighbours at ``poses`` (rendered into its ROIs)."""
        for i, views in enumerate(self.views):
            for c, view in views.items():
                context = np.zeros((view.roi.height, view.roi.width), np.float32)
                for j, other in enumerate(self.views):
                    if j != i and c in other and other[c].roi.overlaps(view.roi):
                        context += self.render(j, poses[j], c, view.roi)
                view.context = context

    def _choose_candidates(self, poses: Sequence[np.ndarray]) -> None:
        for c in self.camera_names:
            n = len(self.candidate_names[c])
            totals = np.zeros(n)
            for i, views in enumerate(self.views):
                if c not in views:
                    continue
                model = self.model_image(i, poses[i], c)
                for k in range(n):
                    totals[k] += self._correlate(views[c].candidates[k], model,
                                                 views[c].index)
            self.chosen[c] = int(np.argmax(totals))

    @property
    def chosen_names(self) -> dict[str, str]:
        """Per camera, the name of the attenuation candidate in use."""
        return {c: self.candidate_names[c][k] for c, k in self.chosen.items()}

    def model_image(self, bone_index: int, tf_world_bone: np.ndarray, camera: str) -> np.ndarray:
        """``M_ic``: the bone's DRR plus its neighbours' context over its ROI."""
        view = self.views[bone_index][camera]
        model = self.render(bone_index, tf_world_bone, camera, view.roi)
        model += view.context
        return model

    def _correlate(self, frame_parts: list[tuple[np.ndarray, float]], model: np.ndarray,
                   index: np.ndarray | None = None) -> float:
        total = 0.0
        for (a, na), part in zip(frame_parts, _parts(model, self.measure), strict=True):
            if self.measure == "ncc":  # image values: centre first (float32 cancellation)
                p, n_p = _centred(_pick(part, index))
                pp = n_p * n_p
            else:  # Sobel parts have a mean near 0; a has zero mean: a . (p - mean) = a . p
                p = _pick(part, index)
                pp = float(np.dot(p, p)) - float(p.sum()) ** 2 / max(p.size, 1)
            if na > 0 and p.size and pp > 0:
                total += float(np.dot(a, p)) / (na * np.sqrt(pp))
        return total / len(frame_parts)

    def camera_scores(self, bone_index: int, tf_world_bone: np.ndarray) -> dict[str, float]:
        """Return the per-camera correlations (each in [-1, 1])."""
        out: dict[str, float] = {}
        for c, view in self.views[bone_index].items():
            model = self.model_image(bone_index, tf_world_bone, c)
            out[c] = self._correlate(view.candidates[self.chosen[c]], model, view.index)
        return out

    def score(self, bone_index: int, tf_world_bone: np.ndarray) -> float:
        """``S_i``: the sum of the per-camera correlations."""
        return float(sum(self.camera_scores(bone_index, tf_world_bone).values()))

    def preferred_shifts(self, bone_index: int, tf_world_bone: np.ndarray, reach_px: int
                         ) -> dict[str, tuple[float, float]]:
        """Per camera, how far (px) and with what gain each view alone would move the bone.

        The bone's DRR (its neighbours' context held still) is shifted over the ROI by
        every whole-pixel offset up to ``reach_px`` in x and y; the camera term of each
        shift is compared with the unshifted one.

        Returns
        -------
        dict of str to (float, float)
            Per camera: the length (working px) of the best-scoring shift and its gain
            (best term minus the term at the pose, >= 0).
        """
        out: dict[str, tuple[float, float]] = {}
        for c, view in self.views[bone_index].items():
            own = self.render(bone_index, tf_world_bone, c, view.roi)
            parts = view.candidates[self.chosen[c]]
            at_pose = self._correlate(parts, own + view.context, view.index)
            best, best_len = at_pose, 0.0
            for dy in range(-reach_px, reach_px + 1):
                for dx in range(-reach_px, reach_px + 1):
                    if dx == 0 and dy == 0:
                        continue
                    value = self._correlate(parts, _shifted(own, dx, dy) + view.context,
                                            view.index)
                    if value > best:
                        best, best_len = value, float(np.hypot(dx, dy))
            out[c] = (best_len, best - at_pose)
        return out

    def preferred_shifts_mm(self, bone_index: int, tf_world_bone: np.ndarray, reach_mm: float
                            ) -> dict[str, tuple[float, float]]:
        """:meth:`preferred_shifts` searched up to ``reach_mm``, lengths in mm at the bone."""
        reach = max(1, int(np.ceil(reach_mm / self.pixel_mm)))
        return {c: (length * self.pixel_mm, gain) for c, (length, gain)
                in self.preferred_shifts(bone_index, tf_world_bone, reach).items()}


def _shifted(image: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """``image`` moved by whole pixels (``dx`` right, ``dy`` down), zeros shifted in."""
    out = np.zeros_like(image)
    h, w = image.shape
    if abs(dx) >= w or abs(dy) >= h:
        return out
    src_y = slice(max(0, -dy), h - max(0, dy))
    dst_y = slice(max(0, dy), h - max(0, -dy))
    src_x = slice(max(0, -dx), w - max(0, dx))
    dst_x = slice(max(0, dx), w - max(0, -dx))
    out[dst_y, dst_x] = image[src_y, src_x]
    return out


class SumSimilarity:
    """A weighted sum of similarity terms over the same bones and cameras.

    Parameters
    ----------
    parts : list of (float, similarity)
        Weights and terms; each term offers ``camera_scores`` and ``rois``. The ROIs (used
        for the pair test) are those of the last term; ``set_context`` reaches every term
        that has one.
    """

    def __init__(self, parts: Sequence[tuple[float, object]]) -> None:
        self.parts = list(parts)

    def rois(self, bone_index: int) -> dict[str, Roi]:
        """Return the last term's fixed regions of interest of a bone."""
        return self.parts[-1][1].rois(bone_index)  # type: ignore[attr-defined]

    def set_context(self, poses: Sequence[np.ndarray]) -> None:
        """Hold the neighbours at ``poses`` in every term that models them."""
        for _, part in self.parts:
            if hasattr(part, "set_context"):
                part.set_context(poses)

    @property
    def chosen_names(self) -> dict[str, str]:
        """The intensity candidates of the DRR term."""
        for _, part in self.parts:
            if hasattr(part, "chosen_names"):
                return part.chosen_names
        return {}

    def camera_scores(self, bone_index: int, tf_world_bone: np.ndarray) -> dict[str, float]:
        """Per camera, the weighted sum of the terms' camera scores."""
        out: dict[str, float] = {}
        for weight, part in self.parts:
            scores = part.camera_scores(bone_index, tf_world_bone)  # type: ignore[attr-defined]
            for c, v in scores.items():
                out[c] = out.get(c, 0.0) + weight * v
        return out

    def score(self, bone_index: int, tf_world_bone: np.ndarray) -> float:
        """Return the weighted sum of the terms' scores."""
        return float(sum(self.camera_scores(bone_index, tf_world_bone).values()))
