"""One-frame registration of all bones: Eq. (2) of Ito et al. (2015) maximised by BFGS.

Objective
---------
For the bones ``i`` of a frame::

    I = sum_i ( S_i - sum_{j != i} mu D_ij )

with ``S_i`` the edge similarity of Eq. (1) (:class:`~.similarity.EdgeSimilarity`) and
``D_ij`` the penetration depth in mm (:class:`~.penalty.PenetrationPenalty`); as in the
paper the inner sum runs over all other bones, so each pair enters twice. Only pairs whose
bounding spheres at the initial poses are closer than ``pair_slack_mm`` plus their radii
and whose regions of interest overlap in every camera are evaluated; any other pair cannot
touch during the optimisation and costs nothing.

Parameters
----------
Six per bone, relative to the initial pose ``tf0``: ``tf = T(t, r) @ tf0`` where ``T``
translates the bone's centroid (world mm) by ``t`` and rotates about that centroid by the
rotation vector ``r / radius`` (rad): rotations are expressed in mm of arc at the bone's
radius of gyration, so that a unit step moves the bone's surface by about 1 mm whether it
translates or rotates. The finite-difference schedule ``steps`` is thus in mm for both.

Pipeline
--------
:meth:`FrameRegistrar.prepare` turns the frame's images into edge images ``F`` (trapezoid
correction when the camera settings give one, then :func:`fluorotrack.imaging.edges.
edge_image` with the camera's Canny thresholds); :meth:`FrameRegistrar.register` builds
the similarity's regions of interest from the initial poses and runs
:func:`~.optimizer.fd_bfgs`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera
from fluorotrack.imaging.edges import (
    PAPER_MIN_CONTOUR_PX,
    PAPER_MIN_EDGE_PX,
    edge_image,
    gradient_magnitude,
    scaled_length,
    to_8bit_float,
    warp_trapezoid,
)
from fluorotrack.imaging.field import exposed_field
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.models.volume import Volume
from fluorotrack.registration.bone_status import bone_status
from fluorotrack.registration.contours import offset_bone
from fluorotrack.registration.drr_levels import DrrLevels, drr_level, full_scale
from fluorotrack.registration.drr_similarity import DrrSimilarity, SumSimilarity
from fluorotrack.registration.drr_solve import preferred_shifts, register_drr
from fluorotrack.registration.frame_problem import FrameProblem
from fluorotrack.registration.optimizer import OptimizerResult, fd_bfgs
from fluorotrack.registration.options import (  # noqa: F401  (re-exported)
    RECOMMENDED_SETTINGS,
    SIMILARITY_MODES,
    RegistrationOptions,
)
from fluorotrack.registration.pathlength_solve import register_pathlength
from fluorotrack.registration.penalty import PenetrationPenalty
from fluorotrack.registration.result import FrameResult, PreparedFrame
from fluorotrack.registration.sanity import check_geometry, refuse_unmeasurable, result_problems
from fluorotrack.registration.similarity import EdgeSimilarity, PathLengthSimilarity


def _setting(settings: Any, key: str) -> Any:
    if settings is None:
        return None
    if isinstance(settings, Mapping):
        return settings.get(key)
    return getattr(settings, key, None)


class FrameRegistrar:
    """Registers the bones of one frame at a time against fixed cameras.

    Parameters
    ----------
    cameras : mapping of str to Camera
        Calibrated views.
    bones : mapping of str to BoneModel
        Bone models to register (all are registered together).
    settings : mapping of str to camera settings, optional
        Per camera: ``canny_low``, ``canny_high`` (8-bit thresholds) and ``trapezoid``
        ((3, 3) raw-to-corrected homography), as attributes or keys; missing values fall
        back to the options.
    options : RegistrationOptions, optional
        Defaults when omitted.
    volumes : mapping of str to Volume, optional
        Each bone's CT (HU, mesh coordinates) for the ``"drr"`` similarity; a bone without
        one is rendered as its mesh's uniform-density path length.
    """

    def __init__(
        self,
        cameras: Mapping[str, Camera],
        bones: Mapping[str, BoneModel],
        *,
        settings: Mapping[str, Any] | None = None,
        options: RegistrationOptions | None = None,
        volumes: Mapping[str, Volume | None] | None = None,
    ) -> None:
        if not cameras:
            raise InputError("cameras: at least one calibrated camera is needed")
        if not bones:
            raise InputError("bones: at least one bone model is needed")
        self.cameras = dict(cameras)
        self.bones = dict(bones)
        self.settings = dict(settings or {})
        self.options = options or RegistrationOptions()
        self.penalty = PenetrationPenalty(
            self.options.sdf_spacing, tolerance=self.options.penalty_tolerance_mm
        )
        if self.options.use_penalty and len(self.bones) > 1:
            self.penalty.prepare(list(self.bones.values()))
            if self.options.penalty_relative:
                self.penalty.set_reference(list(self.bones.values()))
        volumes = dict(volumes or {})
        self.drr = DrrLevels(
            self.cameras, list(self.bones.values()), [volumes.get(n) for n in self.bones],
            self.options, {c: _setting(self.settings.get(c), "intensity") for c in self.cameras},
        )
        self._cache: dict[int, PreparedFrame] = {}
        self._contour_bones = [
            offset_bone(b, self.options.contour_offset_mm) for b in self.bones.values()
        ]
        self._radius = {}
        for name, bone in self.bones.items():
            d = bone.vertices - bone.centroid
            self._radius[name] = max(float(np.sqrt((d * d).sum(axis=1).mean())), 1e-3)

    def _thresholds(self, cam: str) -> tuple[float, float]:
        s = self.settings.get(cam)
        low = _setting(s, "canny_low")
        high = _setting(s, "canny_high")
        low = self.options.canny_low if low is None else float(low)
        high = self.options.canny_high if high is None else float(high)
        return low, high

    def checked_frame(self, cam: str, image: np.ndarray) -> np.ndarray:
        """One camera's raw frame, its size checked, trapezoid-corrected (no other change).

        Parameters
        ----------
        cam : str
            Camera name.
        image : (H, W) array
            The raw frame of that camera.

        Returns
        -------
        (H, W) ndarray
            What every image of the registration is computed from (InputError for a wrong
            shape).
        """
        camera = self.cameras[cam]
        image = np.asarray(image)
        if image.ndim != 2:
            raise InputError(f"image of camera {cam}: expected a 2D image, got {image.shape}")
        if image.shape != (camera.height, camera.width):
            raise InputError(
                f"image of camera {cam}: size {image.shape[1]}x{image.shape[0]} does not match "
                f"the calibration's {camera.width}x{camera.height}"
            )
        trapezoid = _setting(self.settings.get(cam), "trapezoid")
        if trapezoid is not None:
            image = warp_trapezoid(image, trapezoid)
        return image

    def gradient_image(self, cam: str, image: np.ndarray) -> np.ndarray:
        """Gradient magnitude of a frame (trapezoid, 0..255 window, Gaussian, Sobel)."""
        return gradient_magnitude(self.checked_frame(cam, image),
                                  sigma=self.options.gaussian_sigma)

    def attenuation_image(self, cam: str, image: np.ndarray) -> np.ndarray:
        """Negated frame on the 0..255 window, blurred by ``gaussian_sigma`` (bone bright)."""
        work = -to_8bit_float(self.checked_frame(cam, image))
        sigma = self.options.gaussian_sigma
        if sigma > 0:
            work = cv2.GaussianBlur(work, (0, 0), sigmaX=sigma, sigmaY=sigma)
        return work

    def edge_image(self, cam: str, image: np.ndarray) -> np.ndarray:
        """Edge image ``F`` of one camera's raw frame (trapezoid, Gaussian, Canny, filter)."""
        camera = self.cameras[cam]
        image = self.checked_frame(cam, image)
        low, high = self._thresholds(cam)
        min_edge = self.options.min_edge_px
        if min_edge is None:
            min_edge = scaled_length(PAPER_MIN_EDGE_PX, camera.width)
        return edge_image(
            image, low=low, high=high, sigma=self.options.gaussian_sigma, min_length=min_edge
        )

    def prepare(self, images: Mapping[str, np.ndarray], *, frame: int | None = None
                ) -> PreparedFrame:
        """Edge images of one frame (cached by ``frame`` when it is given).

        Parameters
        ----------
        images : mapping of str to (H, W) array
            One raw frame per camera.
        frame : int, optional
            Frame index; the last few prepared frames are cached under it.

        Returns
        -------
        PreparedFrame
        """
        if frame is not None and frame in self._cache:
            return self._cache[frame]
        missing = [c for c in self.cameras if c not in images]
        if missing:
            raise InputError(f"images: no image for camera(s) {', '.join(missing)}")
        gradients = None
        if self.options.similarity == "gradient":
            gradients = {c: self.gradient_image(c, images[c]) for c in self.cameras}
        attenuation = None
        if self.options.similarity == "pathlength":
            attenuation = {c: self.attenuation_image(c, images[c]) for c in self.cameras}
        frames = scales = fields = None
        if self.options.similarity == "drr":
            frames = {c: self.checked_frame(c, images[c]) for c in self.cameras}
            scales = {c: full_scale(images[c]) for c in self.cameras}
            fields = {c: exposed_field(frames[c], full_scale=scales[c]) for c in self.cameras}
        prepared = PreparedFrame(
            edges={c: self.edge_image(c, images[c]) for c in self.cameras}, frame=frame,
            gradients=gradients, attenuation=attenuation, frames=frames, full_scale=scales,
            fields=fields,
        )
        if frame is not None:
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[frame] = prepared
        return prepared

    def _min_contour(self) -> float:
        if self.options.min_contour_px is not None:
            return float(self.options.min_contour_px)
        if self.options.similarity == "gradient":
            return 0.0
        width = max(c.width for c in self.cameras.values())
        return scaled_length(PAPER_MIN_CONTOUR_PX, width)

    def similarity(
        self, prepared: PreparedFrame, initial: list[np.ndarray], *, blur_px: float = 0.0,
        coarse: bool = False, context: bool = True, final: bool = False,
    ) -> EdgeSimilarity | PathLengthSimilarity | DrrSimilarity | SumSimilarity:
        """Return the similarity term for this frame, its ROIs fixed by the initial poses.

        ``blur_px > 0`` blurs ``F`` by that Gaussian sigma (the pyramid's stages; in the
        ``"pathlength"`` mode it widens the blur of the path-length image); ``coarse``
        and ``final`` pick the ``"drr"`` mode's coarse and final levels; ``context=False``
        builds the ``"drr"`` similarity without rendering (for ``DrrTerm``).
        """
        opt = self.options
        if opt.similarity == "drr":
            if prepared.frames is None or prepared.full_scale is None:
                raise InputError("prepared frame: no frames for the drr similarity")
            drr = self.drr.similarity(prepared.frames, prepared.full_scale, initial,
                                      coarse=coarse, fields=prepared.fields,
                                      context=context, final=final)
            if opt.drr_edge_weight <= 0:
                return drr
            edges = EdgeSimilarity(
                prepared.edges, self.cameras, self._contour_bones, initial,
                min_contour_px=self._min_contour(), dilations=opt.dilations,
                roi_margin_px=opt.roi_margin_px, roi_margin_frac=opt.roi_margin_frac,
                antialias=opt.antialias, ramp=opt.dilation_profile == "ramp",
            )
            return SumSimilarity([(1.0, drr), (opt.drr_edge_weight, edges)])
        if opt.similarity == "pathlength":
            if prepared.attenuation is None:
                raise InputError("prepared frame: no attenuation images (prepared in another mode)")
            return PathLengthSimilarity(
                prepared.attenuation, self.cameras, list(self.bones.values()), initial,
                sigma=float(np.hypot(opt.pathlength_sigma, blur_px)),
                measure=opt.pathlength_measure, shell_mm=opt.pathlength_shell_mm,
                roi_margin_px=opt.roi_margin_px, roi_margin_frac=opt.roi_margin_frac,
            )
        gradient = opt.similarity == "gradient"
        if gradient and prepared.gradients is None:
            raise InputError("prepared frame: no gradient images (prepared in another mode)")
        return EdgeSimilarity(
            prepared.gradients if gradient else prepared.edges,
            self.cameras, self._contour_bones, initial,
            min_contour_px=self._min_contour(), dilations=opt.dilations,
            roi_margin_px=opt.roi_margin_px, roi_margin_frac=opt.roi_margin_frac,
            edge_sigma=blur_px if blur_px > 0 else (
                opt.edge_sigma if opt.similarity == "gaussian" else 0.0),
            antialias=opt.antialias, ramp=opt.dilation_profile == "ramp",
            binarize=not gradient, zero_mean=gradient,
        )

    def _px_per_mm(self, centres: list[np.ndarray]) -> float:
        values = []
        for cam in self.cameras.values():
            K, _, _ = cam.krt()
            for c in centres:
                values.append(0.5 * (K[0, 0] + K[1, 1]) / np.linalg.norm(c - cam.source_position))
        return float(np.mean(values))

    def _pairs(
        self, sim: EdgeSimilarity | PathLengthSimilarity, initial: list[np.ndarray]
    ) -> list[tuple[int, int]]:
        from fluorotrack.models.sdf import bounding_sphere

        bones = list(self.bones.values())
        pairs = []
        for a in range(len(bones)):
            for b in range(a + 1, len(bones)):
                ca, ra = bounding_sphere(bones[a])
                cb, rb = bounding_sphere(bones[b])
                wa = initial[a][:3, :3] @ ca + initial[a][:3, 3]
                wb = initial[b][:3, :3] @ cb + initial[b][:3, 3]
                if np.linalg.norm(wa - wb) > ra + rb + self.options.pair_slack_mm:
                    continue
                roi_a, roi_b = sim.rois(a), sim.rois(b)
                common = set(roi_a) & set(roi_b)
                if common and not all(roi_a[c].overlaps(roi_b[c]) for c in common):
                    continue
                pairs.append((a, b))
        return pairs

    def _initial_poses(self, initial: Mapping[str, np.ndarray], frame: int
                       ) -> tuple[list[np.ndarray], Any]:
        names = list(self.bones)
        missing = [n for n in names if n not in initial]
        if missing:
            raise InputError(f"initial poses: no pose for bone(s) {', '.join(missing)}")
        tf0 = []
        for n in names:
            tf = np.asarray(initial[n], dtype=np.float64)
            if tf.shape != (4, 4) or not np.all(np.isfinite(tf)):
                raise InputError(f"initial pose of {n}: expected a finite (4, 4) matrix")
            tf0.append(tf)
        before = check_geometry(self.cameras, self.bones, dict(zip(names, tf0, strict=True)),
                                when=f"at the initial pose of frame {frame}")
        refuse_unmeasurable(before)
        return tf0, before

    def register(
        self, prepared: PreparedFrame, initial: Mapping[str, np.ndarray], *, frame: int = 0,
        fixed: Sequence[str] = (), prior: Any = None,
    ) -> FrameResult:
        """Register every bone of a prepared frame from initial poses.

        The joint analytic solve (:mod:`.solver`) where the options allow it
        (:meth:`RegistrationOptions.use_analytic`), else BFGS on finite differences.

        Parameters
        ----------
        prepared : PreparedFrame
            From :meth:`prepare`.
        initial : mapping of str to (4, 4) array
            Initial ``tf_world_bone`` of every bone.
        frame : int, optional
            Frame index recorded in the result.
        fixed : sequence of str, optional
            Bones held at their initial poses: not optimised (their pose in the result is
            the initial pose itself) but obstacles of the penetration penalty, and in the
            ``drr`` similarity rendered in the others' context (:mod:`.frame_problem`).
        prior : PosePrior, optional
            A term added to the objective at every stage (:mod:`.prior`: tracking's temporal
            refinement pulls bones towards their neighbours' interpolation); the result's
            ``objective`` includes it, its ``scores`` do not.

        Returns
        -------
        FrameResult
        """
        start = time.perf_counter()
        tf0, before = self._initial_poses(initial, frame)
        names = list(self.bones)
        unknown = sorted(set(fixed) - set(names))
        if unknown:
            raise InputError(f"fixed bones: no bone named {', '.join(unknown)}")
        if set(fixed) >= set(names):
            raise InputError("fixed bones: every bone is fixed, nothing to register")
        problem = FrameProblem(self, tf0, fixed=[names.index(n) for n in fixed])
        problem.prior = prior
        if self.options.use_analytic(self._analytic_terms()):
            return self._register_analytic(prepared, problem, before, frame=frame, start=start)
        sim = self.similarity(prepared, tf0)
        problem.set_similarity(sim)
        initial_objective = problem.objective(problem.x0)
        initial_scores = [sim.camera_scores(i, tf0[i]) for i in range(len(tf0))]
        res = self._solve_fd(prepared, problem, sim)
        problem.current = sim
        problem.penalised = problem.use_pen
        tfs = problem.poses_of(res.x)
        if self.options.similarity == "drr":
            sim.set_context(tfs)
        scores = [sim.camera_scores(i, tfs[i]) for i in range(len(tfs))]
        return self._result(problem, tfs, res, before, (initial_objective, initial_scores),
                            (problem.objective(res.x), scores), frame=frame,
                            seconds=time.perf_counter() - start,
                            intensity=getattr(sim, "chosen_names", {}),
                            shifts=preferred_shifts(sim, tfs, list(self.bones), self.options))

    def _analytic_terms(self) -> list[bool]:
        """Per bone, whether its image term has an analytic gradient in these options."""
        return [v is not None for v in self.drr.volumes]

    def _solve_fd(self, prepared: PreparedFrame, problem: FrameProblem, sim: Any
                  ) -> OptimizerResult:
        """BFGS on finite differences over the step schedule (:func:`~.optimizer.fd_bfgs`)."""
        opt = self.options
        tf0 = problem.tf0
        px_per_mm = self._px_per_mm(problem.centres) if opt.pyramid else 0.0
        drr = opt.similarity == "drr"
        sims: dict[str, Any] = {}  # the coarse and final levels, built when first used
        schedule = list(opt.steps) + [opt.steps[-1]] * (opt.drr_context_rounds - 1 if drr else 0)
        x, stages, its, evals = problem.x0, [], 0, 1
        res = None
        for k, h in enumerate(schedule):
            last = k >= len(opt.steps) - 1
            problem.penalised = problem.use_pen and (opt.penalty_stages == "all" or last)
            blur = opt.pyramid_scale * h * px_per_mm if opt.pyramid else 0.0
            level = drr_level(opt, h) if drr else ""
            if level in ("coarse", "final"):
                if level not in sims:
                    sims[level] = self.similarity(prepared, tf0, coarse=level == "coarse",
                                                  final=level == "final")
                problem.current = sims[level]
            elif blur > 0:
                problem.current = self.similarity(prepared, tf0, blur_px=blur)
            else:
                problem.current = sim
            if drr:
                problem.current.set_context(problem.poses_of(x))
            exact = drr  # drr: the penalty with its own small step (optimizer; measured on drr)
            res = fd_bfgs(problem.fd_objective, x, steps=(h,), block_fun=(
                problem.image_block_objective if exact else problem.block_objective),
                block_size=6, max_iterations=opt.max_iterations, ftol=opt.ftol, xtol=opt.xtol,
                max_step=opt.max_step, exact_block_fun=problem.block_penalty if exact else None)
            x, its, evals = res.x, its + res.iterations, evals + res.evaluations
            stages += [{**st, "blur_px": blur, "penalty": problem.penalised,
                        **({"drr_level": level} if drr else {})} for st in res.stages]
        res.x, res.iterations, res.evaluations, res.stages = x, its, evals, stages
        return res

    def _register_analytic(self, prepared: PreparedFrame, problem: FrameProblem, before: Any,
                           *, frame: int, start: float) -> FrameResult:
        """BFGS on analytic gradients (:mod:`.drr_solve`, :mod:`.pathlength_solve`)."""
        if self.options.similarity == "pathlength":
            return register_pathlength(self, prepared, problem, before, frame=frame, start=start)
        return register_drr(self, prepared, problem, before, frame=frame, start=start)

    def _result(self, problem: FrameProblem, tfs: list[np.ndarray], res: OptimizerResult,
                before: Any, initial: tuple[float, list[dict[str, float]]],
                final: tuple[float, list[dict[str, float]]], *, frame: int, seconds: float,
                intensity: dict[str, str], shifts: dict[str, dict[str, tuple[float, float]]]
                ) -> FrameResult:
        """Return the :class:`FrameResult` of ``tfs``; ``initial``, ``final``: (I, scores)."""
        opt = self.options
        names = list(self.bones)
        bones = list(self.bones.values())
        poses = {n: np.array(tfs[i], dtype=np.float64) for i, n in enumerate(names)}
        cam_scores = {n: final[1][i] for i, n in enumerate(names)}
        scores = {n: float(sum(cam_scores[n].values())) for n in names}
        start_scores = {n: float(sum(initial[1][i].values())) for i, n in enumerate(names)}
        problems, unmeasurable = result_problems(before, self.cameras, self.bones, poses,
                                                 frame=int(frame))
        status = {
            n: bone_status(start_scores[n], scores[n], cam_scores[n], converged=res.converged,
                           lost_score=opt.lost_camera_score,
                           drop_tolerance=opt.score_drop_tolerance, shifts=shifts.get(n),
                           agree_mm=opt.agree_mm, agree_gain=opt.agree_gain)
            for n in names
        }
        penetration = {}
        for a, b in problem.pairs:
            penetration[f"{names[a]}|{names[b]}"] = penetration_depth(
                bones[a], tfs[a], bones[b], tfs[b]
            )
        return FrameResult(
            frame=int(frame), poses=poses, scores=scores, objective=final[0],
            penetration=penetration, iterations=res.iterations,
            evaluations=res.evaluations + 1, seconds=seconds,
            converged=res.converged, message=res.message,
            initial_objective=initial[0], camera_scores=cam_scores, stages=res.stages,
            problems=problems, unmeasurable=unmeasurable,
            initial_scores=start_scores, bone_status=status, intensity=intensity,
            preferred_shift={n: {c: list(v) for c, v in d.items()} for n, d in shifts.items()},
        )


def registrar_from_trial(trial: Any, options: RegistrationOptions | None = None
                         ) -> FrameRegistrar:
    """Return a :class:`FrameRegistrar` for a loaded trial (``fluorotrack.io.trial.Trial``).

    Parameters
    ----------
    trial : Trial
        Uses ``cameras``, ``camera_settings``, ``load_bones()`` and ``options``.
    options : RegistrationOptions, optional
        Default: the trial's ``[registration]`` table.

    Returns
    -------
    FrameRegistrar
    """
    if options is None:
        table = (getattr(trial, "options", None) or {}).get("registration", {})
        options = RegistrationOptions.from_mapping(table, source=f"{trial.path}: [registration]")
    volumes = {}
    if options.similarity == "drr":
        from fluorotrack.models.volume import read_bone_volume

        for name, spec in trial.bones.items():
            if getattr(spec, "volume", None) is not None:
                volumes[name] = read_bone_volume(spec.volume)
    return FrameRegistrar(
        trial.cameras, trial.load_bones(), settings=trial.camera_settings, options=options,
        volumes=volumes,
    )


def register_frame(
    images: Mapping[str, np.ndarray],
    cameras: Mapping[str, Camera],
    bones: Mapping[str, BoneModel],
    initial: Mapping[str, np.ndarray],
    *,
    options: RegistrationOptions | None = None,
    settings: Mapping[str, Any] | None = None,
    frame: int = 0,
) -> FrameResult:
    """Register the bones of one frame (convenience wrapper of :class:`FrameRegistrar`).

    Parameters
    ----------
    images : mapping of str to (H, W) array
        One raw frame per camera.
    cameras : mapping of str to Camera
        Calibrated views.
    bones : mapping of str to BoneModel
        Bone models.
    initial : mapping of str to (4, 4) array
        Initial poses.
    options : RegistrationOptions, optional
        Settings.
    settings : mapping, optional
        Per-camera settings (Canny thresholds, trapezoid).
    frame : int, optional
        Frame index recorded in the result.

    Returns
    -------
    FrameResult
    """
    registrar = FrameRegistrar(cameras, bones, settings=settings, options=options)
    return registrar.register(registrar.prepare(images, frame=frame), initial, frame=frame)
