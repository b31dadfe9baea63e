"""Settings of one-frame registration: the ``[registration]`` table of trial.toml.

:class:`RegistrationOptions` holds every setting with the paper's method as its defaults;
:data:`RECOMMENDED_SETTINGS` is what ``fluorotrack register`` and ``track`` use when neither
the command line nor the trial chooses a similarity (docs/registration.md, "Measured").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from fluorotrack.errors import InputError
from fluorotrack.imaging.edges import DEFAULT_CANNY, DEFAULT_SIGMA

#: Similarity modes: the paper's binary edge image ``F``; ``F`` blurred by a Gaussian;
#: the gradient magnitude of the frame correlated (zero-mean) with ``V'``; the frame
#: correlated with the mesh's projected path length (:class:`~.similarity.
#: PathLengthSimilarity`); the frame correlated with the sum of the bones' DRRs from their
#: CT volumes (:class:`~.drr_similarity.DrrSimilarity`).
SIMILARITY_MODES = ("paper", "gaussian", "gradient", "pathlength", "drr")
#: Intensity handling of raw frames in the ``"drr"`` mode (per camera, see
#: :func:`~.drr_similarity.attenuation_candidates`).
INTENSITY_MODES = ("log", "linear", "auto", "log-dark", "log-bright", "linear-dark",
                   "linear-bright")
#: Optimisers: ``"analytic"`` (BFGS on analytic gradients, :mod:`.solver`), ``"fd"`` (BFGS
#: on finite differences, :mod:`.optimizer`; the options' default), ``"auto"``: analytic
#: where every term of the objective has a gradient
#: (:meth:`RegistrationOptions.analytic_problem`), else fd (the default of ``register``
#: with volumes, :data:`RECOMMENDED_WITH_VOLUMES`).
OPTIMIZERS = ("auto", "analytic", "fd")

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
#: The default when every bone of the trial has a CT volume (``[bones.NAME] volume``):
#: the ``drr`` similarity (docs/registration.md, "Measured", chooses it), solved on its
#: analytic gradient where it has one (``auto``; docs/registration.md, "Measured: analytic
#: with the final level").
RECOMMENDED_WITH_VOLUMES: dict[str, Any] = {
    "similarity": "drr",
    "drr_point_px": 1.5,
    "drr_final_pixel_mm": 0.25,
    "drr_final_point_px": 2.0,
    "drr_final_soft_tissue_hu": -100.0,
    "penalty_stages": "last",
    "penalty_tolerance_mm": 0.3,
    "penalty_relative": True,
    "optimizer": "auto",
}


def recommended_settings(trial: Any) -> dict[str, Any]:
    """Return the default settings for a trial that chooses no similarity.

    Parameters
    ----------
    trial : Trial
        Uses ``bones`` (their ``volume``).

    Returns
    -------
    dict
        :data:`RECOMMENDED_WITH_VOLUMES` when every bone has a volume, else
        :data:`RECOMMENDED_SETTINGS`.
    """
    bones = getattr(trial, "bones", {}) or {}
    if bones and all(getattr(spec, "volume", None) is not None for spec in bones.values()):
        return dict(RECOMMENDED_WITH_VOLUMES)
    return dict(RECOMMENDED_SETTINGS)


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
    drr_pixel_mm : float
        ``"drr"`` mode: working pixel size at the bones (mm); frames are binned by the
        integer factor that comes closest (never below 1).
    drr_coarse_pixel_mm : float
        Working pixel size while the finite-difference step is >= ``drr_coarse_step_mm``
        (a coarse pyramid level with a coarser point grid; 0: the same level throughout).
    drr_coarse_step_mm : float
        Finite-difference steps of at least this (mm) use the coarse level, smaller ones
        the fine level (``drr_pixel_mm``).
    drr_final_pixel_mm : float
        Working pixel size of the final level, used by the finite-difference steps of at
        most ``drr_final_step_mm`` (0: no final level, the fine level serves them).
    drr_final_step_mm : float
        Steps of at most this (mm) run on the final level. The coarse-step and final-level
        settings serve both solvers (:func:`~.drr_levels.drr_level`).
    drr_sigma : float
        Gaussian blur of the DRRs and of the frame at the working level, px.
    drr_point_px : float
        Spacing of the bone's attenuation points, in working pixels at the bones.
    drr_final_point_px : float
        That spacing at the final level (0: ``drr_point_px``). The final level's points
        are most of a registration's cost (docs/registration.md, "Measured: the final
        level's points").
    drr_measure : str
        ``"gradient"`` (gradient correlation) or ``"ncc"``.
    drr_margin_mm, drr_taper_mm : float
        Mask of the bone's voxels: signed distance to the mesh <= margin, cosine taper over
        ``taper`` beyond (:mod:`fluorotrack.models.bone_volume`).
    drr_final_soft_tissue_hu : float
        ``T`` of the bone's attenuation ``max(0, HU - T)`` inside the mask at the final
        level (the other levels use 0: water; no effect without a final level). A negative
        ``T`` adds ``-T`` HU uniformly over the mesh's inside: the mesh's sharp outline,
        which the CT's voxels blur (docs/registration.md, "Measured: what biases the
        rotations").
    drr_context_rounds : int
        How often the step schedule is run: the neighbours' context poses are updated
        after each BFGS run; with more than one round the schedule repeats its finest
        step with the updated context.
    drr_edge_weight : float
        ``"drr"`` mode: weight of the paper's edge term (Eq. 1 on Canny edges, full
        resolution) added to the DRR term per camera (0: the DRR term alone).
    intensity : str
        Intensity handling of cameras whose settings name none: ``"log"``, ``"linear"``,
        ``"auto"`` or one candidate by name (``"linear-dark"``, ...;
        :func:`~.drr_similarity.attenuation_candidates`).
    penalty_relative : bool
        The penalty tolerance of each pair is taken relative to its penetration depth in the
        CT arrangement (every bone at the identity pose, as the meshes were segmented):
        ``max(0, D_ij - D_ij^CT - tolerance)``. Segmented meshes of touching bones overlap
        there by what the segmentation left, and nothing in the images can separate them
        further.
    lost_camera_score : float
        A bone whose similarity in some camera ends below this is ``lost``
        (:mod:`.bone_status`).
    score_drop_tolerance : float
        A bone whose ``S_i`` ends more than this below its initial value is ``worse``.
    agree_mm, agree_gain : float
        ``"drr"`` mode: a bone whose DRR, shifted in some view by more than ``agree_mm``
        (mm at the bone, searched up to twice that), scores higher in that view by more than
        ``agree_gain`` is ``disagree`` (:mod:`.bone_status`; ``agree_mm = 0``: not checked).
    optimizer : str
        ``"fd"`` (default), ``"analytic"`` or ``"auto"`` (:data:`OPTIMIZERS`).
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
    drr_pixel_mm: float = 0.5
    drr_coarse_pixel_mm: float = 1.0
    drr_coarse_step_mm: float = 1.0
    drr_final_pixel_mm: float = 0.0
    drr_final_step_mm: float = 0.25
    drr_sigma: float = 1.0
    drr_point_px: float = 1.0
    drr_final_point_px: float = 0.0
    drr_measure: str = "gradient"
    drr_margin_mm: float = 0.0
    drr_taper_mm: float = 0.5
    drr_final_soft_tissue_hu: float = 0.0
    drr_context_rounds: int = 1
    drr_edge_weight: float = 0.0
    intensity: str = "auto"
    penalty_relative: bool = False
    lost_camera_score: float = 0.1
    score_drop_tolerance: float = 0.02
    agree_mm: float = 1.5
    agree_gain: float = 0.02
    optimizer: str = "fd"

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
        if self.drr_measure not in ("gradient", "ncc"):
            raise InputError(
                f"[registration] drr_measure: {self.drr_measure!r} is not 'gradient' or 'ncc'"
            )
        if self.intensity not in INTENSITY_MODES:
            raise InputError(
                f"[registration] intensity: {self.intensity!r} is not one of {INTENSITY_MODES}"
            )
        if not self.drr_pixel_mm > 0 or self.drr_coarse_pixel_mm < 0 or self.drr_sigma < 0:
            raise InputError("[registration] drr_pixel_mm: must be > 0 (coarse and sigma >= 0)")
        if not self.drr_coarse_step_mm > 0:
            raise InputError("[registration] drr_coarse_step_mm: must be > 0")
        if self.drr_final_pixel_mm < 0 or not self.drr_final_step_mm > 0:
            raise InputError("[registration] drr_final_pixel_mm, drr_final_step_mm: must be "
                             ">= 0 and > 0")
        if not self.drr_point_px > 0:
            raise InputError("[registration] drr_point_px: must be > 0")
        if self.drr_final_point_px < 0:
            raise InputError("[registration] drr_final_point_px: must be >= 0 (0: drr_point_px)")
        if self.drr_margin_mm < 0 or self.drr_taper_mm < 0:
            raise InputError("[registration] drr_margin_mm, drr_taper_mm: must be >= 0")
        if self.drr_context_rounds < 1:
            raise InputError("[registration] drr_context_rounds: must be >= 1")
        if self.penalty_stages not in ("all", "last"):
            raise InputError(
                f"[registration] penalty_stages: {self.penalty_stages!r} is not 'all' or 'last'"
            )
        if self.pathlength_shell_mm < 0:
            raise InputError("[registration] pathlength_shell_mm: must be >= 0")
        if self.penalty_tolerance_mm < 0:
            raise InputError("[registration] penalty_tolerance_mm: must be >= 0")
        if self.agree_mm < 0 or self.agree_gain < 0:
            raise InputError("[registration] agree_mm, agree_gain: must be >= 0")
        if self.mu < 0:
            raise InputError(f"[registration] mu: must be >= 0, got {self.mu}")
        if self.max_iterations < 1:
            raise InputError("[registration] max_iterations: must be >= 1")
        if self.optimizer not in OPTIMIZERS:
            raise InputError(
                f"[registration] optimizer: {self.optimizer!r} is not one of {OPTIMIZERS}"
            )

    def analytic_problem(self, has_volume: list[bool]) -> str | None:
        """Return why the analytic optimiser cannot serve these settings, or None.

        Parameters
        ----------
        has_volume : list of bool
            Per bone, whether it has a CT volume.
        """
        if self.similarity == "pathlength":
            if self.pathlength_shell_mm > 0:
                return ("the two-density pathlength model (pathlength_shell_mm > 0) has no "
                        "analytic gradient")
            if self.pyramid:
                return "the pyramid (pyramid = true) is a schedule of the finite differences"
            return None
        if self.similarity != "drr":
            return f"the {self.similarity!r} similarity has no analytic gradient"
        if self.drr_edge_weight > 0:
            return "the edge term (drr_edge_weight > 0) has no analytic gradient"
        if not all(has_volume):
            return "a bone without a CT volume is rendered as a mesh path length, which " \
                "has no analytic gradient"
        return None

    def use_analytic(self, has_volume: list[bool]) -> bool:
        """Whether to solve with the analytic optimiser (``"analytic"`` where it can)."""
        problem = self.analytic_problem(has_volume)
        if self.optimizer == "analytic" and problem is not None:
            raise InputError(f"[registration] optimizer: 'analytic' impossible: {problem}")
        return self.optimizer != "fd" and problem is None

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
