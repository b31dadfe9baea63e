"""What one-frame registration consumes and returns: prepared frames and frame results."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fluorotrack.registration.bone_status import BONE_STATUSES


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
    initial_scores : dict of str to float
        ``S_i`` at the initial poses.
    bone_status : dict of str to str
        Per bone ``ok``, ``unconverged``, ``worse``, ``disagree`` or ``lost``
        (:mod:`.bone_status`).
    intensity : dict of str to str
        ``"drr"`` mode: the intensity candidate used per camera.
    preferred_shift : dict of str to dict of str to [float, float]
        ``"drr"`` mode: per bone and camera, the length (mm at the bone) of the image shift
        of the bone's DRR that view's term prefers, and its gain (``disagree``,
        :mod:`.bone_status`).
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
    initial_scores: dict[str, float] = field(default_factory=dict)
    bone_status: dict[str, str] = field(default_factory=dict)
    intensity: dict[str, str] = field(default_factory=dict)
    preferred_shift: dict[str, dict[str, list[float]]] = field(default_factory=dict)

    @property
    def status(self) -> str:
        """The frame's status: ``"flagged"`` with problems, else the worst bone status.

        Without per-bone statuses: ``"ok"`` when converged, else ``"unconverged"``.
        """
        if self.problems:
            return "flagged"
        if self.bone_status:
            worst = min(BONE_STATUSES.index(s) for s in self.bone_status.values())
            return BONE_STATUSES[worst]
        return "ok" if self.converged else "unconverged"

    def status_of(self, bone: str) -> str:
        """One bone's status: ``"flagged"`` when it has problems, else its own status."""
        if self.problems.get(bone):
            return "flagged"
        return self.bone_status.get(bone, "ok" if self.converged else "unconverged")

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form, one line of ``frames.jsonl``."""
        return {
            "frame": int(self.frame),
            "status": self.status,
            "objective": float(self.objective),
            "initial_objective": float(self.initial_objective),
            "scores": {k: float(v) for k, v in self.scores.items()},
            "initial_scores": {k: float(v) for k, v in self.initial_scores.items()},
            "bone_status": dict(self.bone_status),
            "intensity": dict(self.intensity),
            "preferred_shift": {b: {c: [float(x) for x in v] for c, v in d.items()}
                                for b, d in self.preferred_shift.items()},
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
    frames : dict of str to (H, W) array or None
        The trapezoid-corrected frames (the ``"drr"`` similarity).
    full_scale : dict of str to float or None
        Full scale of each camera's raw frames (``"drr"``: the ``"linear"`` intensity).
    fields : dict of str to (H, W) bool array or None, or None
        Exposed field of each camera's frame (``"drr"``;
        :func:`fluorotrack.imaging.field.exposed_field`; None: no dark surround).
    """

    edges: dict[str, np.ndarray]
    frame: int | None = None
    gradients: dict[str, np.ndarray] | None = None
    attenuation: dict[str, np.ndarray] | None = None
    frames: dict[str, np.ndarray] | None = None
    full_scale: dict[str, float] | None = None
    fields: dict[str, np.ndarray | None] | None = None
