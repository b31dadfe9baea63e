"""The ``pathlength`` similarity solved on its analytic gradient (``optimizer = analytic``).

:func:`register_pathlength` is :class:`~.solve.FrameRegistrar`'s analytic path for the
``pathlength`` similarity: the frame's :class:`~.pathlength_gradient.PathLengthTerm`
(slope-limited, :data:`~.pathlength_gradient.SOLVER_MAX_TILT_DEG`) and
:class:`~.penalty_gradient.PenaltyTerm`, maximised jointly by :func:`~.solver.solve_levels`
over the finite-difference path's stages (one per step of ``steps``, the penalty as
``penalty_stages`` says; the step sets the first move's length).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from fluorotrack.registration.frame_problem import FrameProblem
from fluorotrack.registration.objective import FrameObjective
from fluorotrack.registration.optimizer import OptimizerResult
from fluorotrack.registration.pathlength_gradient import SOLVER_MAX_TILT_DEG, PathLengthTerm
from fluorotrack.registration.penalty_gradient import PenaltyTerm
from fluorotrack.registration.result import FrameResult, PreparedFrame
from fluorotrack.registration.solver import Level, PoseParameters, solve_levels


def register_pathlength(registrar: Any, prepared: PreparedFrame, problem: FrameProblem,
                        before: Any, *, frame: int, start: float) -> FrameResult:
    """Register a prepared frame with the ``pathlength`` term's analytic gradient.

    Parameters
    ----------
    registrar : FrameRegistrar
        Its options, bones, penalty, similarity and result assembly.
    prepared : PreparedFrame
        The frame.
    problem : FrameProblem
        The frame's parameters at the initial poses.
    before : object
        The geometry checks at the initial poses.
    frame : int
        Frame index.
    start : float
        ``time.perf_counter()`` at the start of the registration.

    Returns
    -------
    FrameResult
    """
    opt = registrar.options
    bones = list(registrar.bones.values())
    tf0 = problem.tf0
    sim = registrar.similarity(prepared, tf0)
    problem.set_similarity(sim)
    term = PathLengthTerm(sim, max_tilt_deg=SOLVER_MAX_TILT_DEG)
    penalty = PenaltyTerm(registrar.penalty, bones, problem.pairs, 2.0 * opt.mu) \
        if problem.use_pen and problem.pairs else None

    def objective(penalised: bool) -> FrameObjective:
        parts: list[tuple[float, Any]] = [(1.0, term)]
        if penalised and penalty is not None:
            parts.append((1.0, penalty))
        if problem.prior is not None:
            parts.append((1.0, problem.prior))
        return FrameObjective(parts, len(bones))

    def levels() -> Iterator[Level]:
        for k, h in enumerate(opt.steps):
            penalised = opt.penalty_stages == "all" or k == len(opt.steps) - 1
            yield Level(f"fine {h:g}", objective(penalised), step=h,
                        max_iterations=opt.max_iterations, ftol=opt.ftol, xtol=opt.xtol,
                        max_step=opt.max_step)

    def scores(tfs: list[np.ndarray]) -> list[dict[str, float]]:
        return [sim.camera_scores(i, tf) for i, tf in enumerate(tfs)]

    full = objective(True)
    initial = (full.value(tf0), scores(tf0))
    params = PoseParameters(tf0, np.array(problem.centres), problem.radius, problem.free)
    out = solve_levels(params, levels())
    res = OptimizerResult(x=out.x, fun=-out.value, iterations=out.iterations,
                          evaluations=out.evaluations, converged=out.converged,
                          message=out.message, stages=out.stages)
    tfs = params.poses(out.x)
    return registrar._result(problem, tfs, res, before, initial, (full.value(tfs), scores(tfs)),
                             frame=frame, seconds=time.perf_counter() - start, intensity={},
                             shifts={})
