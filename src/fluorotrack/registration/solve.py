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
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import cv2
import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera
from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.imaging.edges import (
    DEFAULT_CANNY,
    DEFAULT_SIGMA,
    PAPER_MIN_CONTOUR_PX,
    PAPER_MIN_EDGE_PX,
    edge_image,
    gradient_magnitude,
    scaled_length,
    to_8bit_float,
    warp_trapezoid,
)
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.registration.contours import offset_bone
from fluorotrack.registration.optimizer import fd_bfgs
from fluorotrack.registration.penalty import PenetrationPenalty
from fluorotrack.registration.sanity import check_geometry, refuse_unmeasurable, result_problems
from fluorotrack.registration.similarity import EdgeSimilarity, PathLengthSimilarity

#: Similarity modes: the paper's binary edge image ``F``; ``F`` blurred by a Gaussian;
#: the gradient magnitude of the frame correlated (zero-mean) with ``V'``; the frame
#: correlated with the mesh's projected path length (:class:`~.similarity.
#: PathLengthSimilarity`).
SIMILARITY_MODES = ("paper", "gaussian", "gradient", "pathlength")

#: Settings of ``fluorotrack register`` when neither ``--similarity`` nor the trial's
#: ``[registration]`` table chooses a similarity: the most accurate setting measured on
#: the simulator's presets (docs/registration.md, "Measured"). ``RegistrationOptions()``
#: itself stays the paper's method.
RECOMMENDED_SETTINGS: dict[str, Any] = {
    "similarity": "pathlength",
    "pathlength_sigma": 2.0,
    "penalty_stages": "last",
    "penalty_tolerance_mm": 0.3,
}


@dataclass
class RegistrationOptions:
    """Settings of one-frame registration (the ``[registration]`` table of trial.toml).

    Attributes
    ----------
    mu : float
        Penalty coefficient of Eq. (2) (paper: 1000).
    use_penalty : bool
        Include the penetration penalty.
    penalty_stages : str
        ``"all"``: the penalty is part of the objective at every step size (the paper);
        ``"last"``: only while BFGS runs with the last (finest) step size, so that the
        bones first follow their edges and the penalty then resolves the remaining
        overlaps (initial guesses of articulated bones that interpenetrate by millimetres
        otherwise let the steep penalty, mu = 1000 per mm, dominate the whole search).
    penalty_tolerance_mm : float
        Penetration allowed without cost: the penalty uses ``max(0, D_ij - tolerance)``
        (0 = the paper). ``FrameResult.penetration`` always reports the full ``D_ij``.
    steps : tuple of float
        Finite-difference step sizes, coarse to fine, mm (rotations in mm of arc at the
        bone's radius of gyration); BFGS restarts at each.
    max_iterations : int
        BFGS iterations per step size.
    ftol, xtol : float
        Convergence tolerances (:func:`~.optimizer.fd_bfgs`).
    max_step : float
        Largest move of one bone in one iteration, mm.
    similarity : str
        ``"paper"`` (binary Canny ``F``, Eq. 1), ``"gaussian"`` (``F`` blurred by
        ``edge_sigma``) or ``"gradient"`` (``F`` = gradient magnitude of the frame after
        the Gaussian filter, no Canny; each camera term the Pearson correlation of ``F``
        and ``V'`` over the ROI) or ``"pathlength"`` (the windowed frame, negated and
        blurred by ``gaussian_sigma``, against the mesh's projected path length blurred by
        ``pathlength_sigma``; see :class:`~.similarity.PathLengthSimilarity`).
    edge_sigma : float
        Blur (px) of ``F`` in the ``"gaussian"`` mode.
    canny_low, canny_high : float
        Canny thresholds for cameras whose settings give none (8-bit scale).
    gaussian_sigma : float
        Gaussian filter (px) before Canny.
    min_edge_px, min_contour_px : float or None
        Shortest edge segment kept in ``F`` and shortest contour chain drawn in ``V``;
        ``None``: the paper's 10 px and 100 px scaled to the image width (in the
        ``"gradient"`` mode, contour chains are not filtered by default: chains that
        appear and vanish with the pose make the score jump).
    dilations : int
        3x3 dilations of ``V`` (paper: 2).
    dilation_profile : str
        ``"ramp"``: ``V'`` is the mean of ``V`` and its successive dilations, so it falls
        off linearly across the band (our reading of the paper's "to create an intensity
        gradient along the edges, V was dilated twice"); ``"flat"``: the last dilation
        alone (a binary band, flat inside).
    roi_margin_px, roi_margin_frac : float
        Enlargement of each bone's region of interest.
    sdf_spacing : float
        Grid spacing of the signed distance fields, mm.
    pair_slack_mm : float
        Pairs farther apart than this (bounding spheres, initial poses) are skipped.
    antialias : bool
        Draw contours anti-aliased (sub-pixel).
    pyramid : bool
        Coarse-to-fine smoothing tied to the step schedule: while BFGS runs with step
        ``h`` (mm), ``F`` is blurred by a Gaussian of ``pyramid_scale * h * px_per_mm``
        pixels (``px_per_mm``: focal length over the source-to-bone distance, mean over
        bones and cameras), so that coarse steps see a wide basin and fine steps a sharp
        one. Off in the paper's method.
    pyramid_scale : float
        Blur per mm of step, in units of the projected millimetre.
    contour_offset_mm : float
        The virtual contour is drawn from the mesh moved along its vertex normals by this
        distance (mm, negative = inward; 0 = the paper): the intensity edge of a projected
        bone whose surface is blurred (CT resolution, detector blur, a dense cortex just
        inside the surface) lies inside its geometric silhouette, so the exact contour
        correlates best with a slightly enlarged or tilted pose. Only the contours move;
        the penalty uses the meshes as they are.
    pathlength_sigma : float
        Gaussian blur (px) of the path-length image in the ``"pathlength"`` mode.
    pathlength_measure : str
        ``"gradient"`` (gradient correlation) or ``"intensity"`` (Pearson correlation of
        the images) in the ``"pathlength"`` mode.
    pathlength_shell_mm : float
        Cortical shell thickness (mm) of the two-density bone model in the
        ``"pathlength"`` mode (0: uniform density).
    """

    mu: float = 1000.0
    use_penalty: bool = True
    penalty_tolerance_mm: float = 0.0
    penalty_stages: str = "all"
    steps: tuple[float, ...] = (2.0, 1.0, 0.5, 0.25)
    max_iterations: int = 40
    ftol: float = 1e-7
    xtol: float = 1e-3
    max_step: float = 5.0
    similarity: str = "paper"
    edge_sigma: float = 2.0
    canny_low: float = DEFAULT_CANNY[0]
    canny_high: float = DEFAULT_CANNY[1]
    gaussian_sigma: float = DEFAULT_SIGMA
    min_edge_px: float | None = None
    min_contour_px: float | None = None
    dilations: int = 2
    dilation_profile: str = "ramp"
    roi_margin_px: float = 20.0
    roi_margin_frac: float = 0.1
    sdf_spacing: float = 0.5
    pair_slack_mm: float = 10.0
    antialias: bool = True
    pyramid: bool = False
    pyramid_scale: float = 0.5
    contour_offset_mm: float = 0.0
    pathlength_sigma: float = 1.0
    pathlength_measure: str = "gradient"
    pathlength_shell_mm: float = 0.0

    def __post_init__(self) -> None:
        self.steps = tuple(float(s) for s in self.steps)
        if not self.steps or any(s <= 0 for s in self.steps):
            raise InputError(f"[registration] steps: need positive step sizes, got {self.steps}")
        if self.similarity not in SIMILARITY_MODES:
            raise InputError(
                f"[registration] similarity: {self.similarity!r} is not one of {SIMILARITY_MODES}"
            )
        if self.dilation_profile not in ("ramp", "flat"):
            raise InputError(
                f"[registration] dilation_profile: {self.dilation_profile!r} "
                "is not 'ramp' or 'flat'"
            )
        if self.pathlength_measure not in ("gradient", "intensity"):
            raise InputError(
                f"[registration] pathlength_measure: {self.pathlength_measure!r} "
                "is not 'gradient' or 'intensity'"
            )
        if self.penalty_stages not in ("all", "last"):
            raise InputError(
                f"[registration] penalty_stages: {self.penalty_stages!r} is not 'all' or 'last'"
            )
        if self.pathlength_shell_mm < 0:
            raise InputError("[registration] pathlength_shell_mm: must be >= 0")
        if self.penalty_tolerance_mm < 0:
            raise InputError("[registration] penalty_tolerance_mm: must be >= 0")
        if self.mu < 0:
            raise InputError(f"[registration] mu: must be >= 0, got {self.mu}")
        if self.max_iterations < 1:
            raise InputError("[registration] max_iterations: must be >= 1")

    @classmethod
    def from_mapping(
        cls, table: Mapping[str, Any] | None, *, source: str = "[registration]"
    ) -> RegistrationOptions:
        """Build options from a dict (e.g. trial.toml's ``[registration]`` table).

        Parameters
        ----------
        table : mapping or None
            Keys are attribute names; missing keys keep their defaults.
        source : str, optional
            Named in error messages.

        Returns
        -------
        RegistrationOptions
        """
        known = {f.name for f in fields(cls)}
        table = dict(table or {})
        unknown = sorted(set(table) - known)
        if unknown:
            raise InputError(f"{source}: unknown key(s) {', '.join(unknown)}")
        try:
            return cls(**table)
        except TypeError as exc:
            raise InputError(f"{source}: {exc}") from exc

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (for records)."""
        out = asdict(self)
        out["steps"] = list(self.steps)
        return out


@dataclass
class FrameResult:
    """Result of registering the bones of one frame.

    Attributes
    ----------
    frame : int
        Frame index.
    poses : dict of str to (4, 4) array
        Registered ``tf_world_bone`` per bone.
    scores : dict of str to float
        ``S_i`` of Eq. (1) per bone at the result.
    objective : float
        ``I`` of Eq. (2) at the result.
    penetration : dict of str to float
        ``"A|B"`` -> ``D_ij`` (mm) for every evaluated pair.
    iterations, evaluations : int
        BFGS iterations and objective evaluations (a partial evaluation for one bone's
        finite difference counts as one).
    seconds : float
        Wall time of the optimisation.
    converged : bool
        The finest step size stopped by a convergence rule.
    message : str
        Why the optimiser stopped.
    initial_objective : float
        ``I`` at the initial poses.
    camera_scores : dict
        Per bone, the per-camera terms of Eq. (1).
    stages : list of dict
        Per finite-difference step size: iterations, objective, message.
    problems : dict of str to list of str
        Per bone, why its pose is suspect (:mod:`.sanity`: outside a view, similarity far
        below its start); a frame with any is ``flagged``, never ``ok``.
    unmeasurable : list of str
        Bones outside every view: their poses mean nothing.
    """

    frame: int
    poses: dict[str, np.ndarray]
    scores: dict[str, float]
    objective: float
    penetration: dict[str, float]
    iterations: int
    evaluations: int
    seconds: float
    converged: bool
    message: str
    initial_objective: float = float("nan")
    camera_scores: dict[str, dict[str, float]] = field(default_factory=dict)
    stages: list[dict] = field(default_factory=list)
    problems: dict[str, list[str]] = field(default_factory=dict)
    unmeasurable: list[str] = field(default_factory=list)

    @property
    def status(self) -> str:
        """``"flagged"`` with problems, else ``"ok"`` when converged, else ``"unconverged"``."""
        if self.problems:
            return "flagged"
        return "ok" if self.converged else "unconverged"

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form, one line of ``frames.jsonl``."""
        return {
            "frame": int(self.frame),
            "status": self.status,
            "objective": float(self.objective),
            "initial_objective": float(self.initial_objective),
            "scores": {k: float(v) for k, v in self.scores.items()},
            "camera_scores": {
                b: {c: float(v) for c, v in d.items()} for b, d in self.camera_scores.items()
            },
            "penetration": {k: float(v) for k, v in self.penetration.items()},
            "iterations": int(self.iterations),
            "evaluations": int(self.evaluations),
            "seconds": float(self.seconds),
            "converged": bool(self.converged),
            "message": self.message,
            "stages": [
                {k: (float(v) if isinstance(v, float | np.floating) else v) for k, v in s.items()}
                for s in self.stages
            ],
            "poses": {k: np.asarray(v, dtype=float).tolist() for k, v in self.poses.items()},
            "problems": {k: list(v) for k, v in self.problems.items()},
            "unmeasurable": list(self.unmeasurable),
        }


@dataclass(eq=False)
class PreparedFrame:
    """Edge images of one frame, ready for registration.

    Attributes
    ----------
    edges : dict of str to (H, W) uint8 array
        ``F`` per camera (255 on edges).
    gradients : dict of str to (H, W) float32 array or None
        Gradient magnitude per camera (the ``"gradient"`` similarity), else None.
    frame : int or None
        Frame index, when given to :meth:`FrameRegistrar.prepare`.
    attenuation : dict of str to (H, W) float32 array or None
        Negated, windowed, blurred frame per camera (the ``"pathlength"`` similarity).
    """

    edges: dict[str, np.ndarray]
    frame: int | None = None
    gradients: dict[str, np.ndarray] | None = None
    attenuation: dict[str, np.ndarray] | None = None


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
    """

    def __init__(
        self,
        cameras: Mapping[str, Camera],
        bones: Mapping[str, BoneModel],
        *,
        settings: Mapping[str, Any] | None = None,
        options: RegistrationOptions | None = None,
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

    def _checked(self, cam: str, image: np.ndarray) -> np.ndarray:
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
        return gradient_magnitude(self._checked(cam, image), sigma=self.options.gaussian_sigma)

    def attenuation_image(self, cam: str, image: np.ndarray) -> np.ndarray:
        """Negated frame on the 0..255 window, blurred by ``gaussian_sigma`` (bone bright)."""
        work = -to_8bit_float(self._checked(cam, image))
        sigma = self.options.gaussian_sigma
        if sigma > 0:
            work = cv2.GaussianBlur(work, (0, 0), sigmaX=sigma, sigmaY=sigma)
        return work

    def edge_image(self, cam: str, image: np.ndarray) -> np.ndarray:
        """Edge image ``F`` of one camera's raw frame (trapezoid, Gaussian, Canny, filter)."""
        camera = self.cameras[cam]
        image = self._checked(cam, image)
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
        prepared = PreparedFrame(
            edges={c: self.edge_image(c, images[c]) for c in self.cameras}, frame=frame,
            gradients=gradients, attenuation=attenuation,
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
        self, prepared: PreparedFrame, initial: list[np.ndarray], *, blur_px: float = 0.0
    ) -> EdgeSimilarity | PathLengthSimilarity:
        """Return the similarity term for this frame, its ROIs fixed by the initial poses.

        ``blur_px > 0`` blurs ``F`` by that Gaussian sigma (the pyramid's stages; in the
        ``"pathlength"`` mode it widens the blur of the path-length image).
        """
        opt = self.options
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

    def register(
        self, prepared: PreparedFrame, initial: Mapping[str, np.ndarray], *, frame: int = 0
    ) -> FrameResult:
        """Register every bone of a prepared frame from initial poses.

        Parameters
        ----------
        prepared : PreparedFrame
            From :meth:`prepare`.
        initial : mapping of str to (4, 4) array
            Initial ``tf_world_bone`` of every bone.
        frame : int, optional
            Frame index recorded in the result.

        Returns
        -------
        FrameResult
        """
        start = time.perf_counter()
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
        bones = [self.bones[n] for n in names]
        centres = [tf[:3, :3] @ b.centroid + tf[:3, 3] for tf, b in zip(tf0, bones, strict=True)]
        radius = np.array([self._radius[n] for n in names])
        sim = self.similarity(prepared, tf0)
        current = [sim]
        opt = self.options
        use_pen = opt.use_penalty and len(bones) > 1 and opt.mu > 0
        penalised = [use_pen]
        pairs = self._pairs(sim, tf0) if use_pen else []
        partners: dict[int, list[tuple[int, int]]] = {i: [] for i in range(len(bones))}
        for a, b in pairs:
            partners[a].append((a, b))
            partners[b].append((a, b))

        def poses_of(x: np.ndarray, only: int | None = None) -> list[np.ndarray | None]:
            blocks = x.reshape(-1, 6)
            out: list[np.ndarray | None] = []
            for i, blk in enumerate(blocks):
                if only is not None and only != i and not any(
                    i in pair for pair in partners[only]
                ):
                    out.append(None)
                    continue
                prm = np.concatenate([blk[:3], blk[3:] / radius[i]])
                out.append(compose(params_to_transform(prm, centres[i]), tf0[i]))
            return out

        def depth(tfs: list, a: int, b: int) -> float:
            return self.penalty.depth(bones[a], tfs[a], bones[b], tfs[b])

        def objective(x: np.ndarray) -> float:
            tfs = poses_of(x)
            total = sum(current[0].score(i, tfs[i]) for i in range(len(bones)))
            if penalised[0]:
                total -= 2.0 * opt.mu * sum(depth(tfs, a, b) for a, b in pairs)
            return -total

        def block_objective(x: np.ndarray, i: int) -> float:
            tfs = poses_of(x, only=i)
            value = current[0].score(i, tfs[i])
            if penalised[0]:
                value -= 2.0 * opt.mu * sum(depth(tfs, a, b) for a, b in partners[i])
            return -value

        x0 = np.zeros(6 * len(bones))
        initial_objective = -objective(x0)
        px_per_mm = self._px_per_mm(centres) if opt.pyramid else 0.0
        x, stages, its, evals = x0, [], 0, 1
        res = None
        for k, h in enumerate(opt.steps):
            last = k == len(opt.steps) - 1
            penalised[0] = use_pen and (opt.penalty_stages == "all" or last)
            blur = opt.pyramid_scale * h * px_per_mm if opt.pyramid else 0.0
            current[0] = self.similarity(prepared, tf0, blur_px=blur) if blur > 0 else sim
            res = fd_bfgs(
                objective, x, steps=(h,), block_fun=block_objective, block_size=6,
                max_iterations=opt.max_iterations, ftol=opt.ftol, xtol=opt.xtol,
                max_step=opt.max_step,
            )
            x, its, evals = res.x, its + res.iterations, evals + res.evaluations
            stages += [{**st, "blur_px": blur, "penalty": penalised[0]} for st in res.stages]
        current[0] = sim
        penalised[0] = use_pen
        res.x, res.iterations, res.evaluations, res.stages = x, its, evals, stages
        res.fun = objective(x)
        tfs = poses_of(res.x)
        poses = {n: tfs[i] for i, n in enumerate(names)}
        cam_scores = {n: sim.camera_scores(i, tfs[i]) for i, n in enumerate(names)}
        scores = {n: float(sum(cam_scores[n].values())) for n in names}
        start_scores = {n: float(sum(sim.camera_scores(i, tf0[i]).values()))
                        for i, n in enumerate(names)}
        problems, unmeasurable = result_problems(before, self.cameras, self.bones, poses,
                                                 start_scores, scores, frame=int(frame))
        penetration = {}
        for a, b in pairs:
            penetration[f"{names[a]}|{names[b]}"] = penetration_depth(
                bones[a], tfs[a], bones[b], tfs[b]
            )
        return FrameResult(
            frame=int(frame), poses=poses, scores=scores, objective=-res.fun,
            penetration=penetration, iterations=res.iterations,
            evaluations=res.evaluations + 1, seconds=time.perf_counter() - start,
            converged=res.converged, message=res.message,
            initial_objective=initial_objective, camera_scores=cam_scores, stages=res.stages,
            problems=problems, unmeasurable=unmeasurable,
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
    return FrameRegistrar(
        trial.cameras, trial.load_bones(), settings=trial.camera_settings, options=options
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
