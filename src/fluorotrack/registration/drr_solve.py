"""The ``drr`` similarity solved on its analytic gradient (``optimizer = analytic``).

:func:`register_drr` is :class:`~.solve.FrameRegistrar`'s analytic path for the ``drr``
similarity: the frame's :class:`~.drr_gradient.DrrTerm` at each stage's level and the
:class:`~.penalty_gradient.PenaltyTerm`, maximised jointly by :func:`~.solver.solve_levels` over the
finite-difference path's stages: one per step of ``steps`` (plus
``drr_context_rounds - 1`` repeats of the last), each on the level
:func:`~.drr_levels.drr_level` names (coarse, fine or final), the neighbours' context
renewed at the start of each, the penalty as ``penalty_stages`` says; the step sets only the
first move's length. Each level's BFGS starts from the inverse Hessian the previous one
ended with (``carry_curvature``): with a fresh one the penalised last stage of the foreign
trial's frame 0 made no step (docs/registration.md, "Measured: analytic with the final
level").
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from fluorotrack.registration.drr_gradient import DrrTerm
from fluorotrack.registration.drr_levels import drr_level
from fluorotrack.registration.drr_similarity import DrrSimilarity
from fluorotrack.registration.frame_problem import FrameProblem
from fluorotrack.registration.objective import FrameObjective
from fluorotrack.registration.optimizer import OptimizerResult
from fluorotrack.registration.penalty_gradient import PenaltyTerm
from fluorotrack.registration.result import FrameResult, PreparedFrame
from fluorotrack.registration.solver import Level, PoseParameters, solve_levels


def preferred_shifts(sim: Any, poses: list[np.ndarray], names: list[str], options: Any
                     ) -> dict[str, dict[str, tuple[float, float]]]:
    """Per bone and camera, the image shift its ``drr`` term prefers (mm, gain); {} else.

    Searched up to twice ``agree_mm`` (:mod:`.bone_status`, ``disagree``).
    """
    parts = [sim] if isinstance(sim, DrrSimilarity) else [
        p for _, p in getattr(sim, "parts", []) if isinstance(p, DrrSimilarity)]
    if not parts or options.agree_mm <= 0:
        return {}
    drr = parts[0]
    return {n: drr.preferred_shifts_mm(i, poses[i], 2.0 * options.agree_mm)
            for i, n in enumerate(names)}


def register_drr(registrar: Any, prepared: PreparedFrame, problem: FrameProblem,
                 before: Any, *, frame: int, start: float) -> FrameResult:
    """Register a prepared frame with the ``drr`` term's analytic gradient (module docstring).

    Parameters
    ----------
    registrar : FrameRegistrar
        Its options, bones, penalty, similarity levels and result assembly.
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
    centroids = [b.centroid for b in bones]
    tf0 = problem.tf0
    fine = registrar.similarity(prepared, tf0, context=False)
    problem.set_similarity(fine)
    terms = {"fine": DrrTerm(fine, centroids, tf0)}
    penalty = PenaltyTerm(registrar.penalty, bones, problem.pairs, 2.0 * opt.mu) \
        if problem.use_pen and problem.pairs else None

    def objective(term: DrrTerm, penalised: bool) -> FrameObjective:
        parts: list[tuple[float, Any]] = [(1.0, term)]
        if penalised and penalty is not None:
            parts.append((1.0, penalty))
        if problem.prior is not None:
            parts.append((1.0, problem.prior))
        return FrameObjective(parts, len(bones))

    def levels() -> Iterator[Level]:
        schedule = list(opt.steps) + [opt.steps[-1]] * (opt.drr_context_rounds - 1)
        for k, h in enumerate(schedule):
            level = drr_level(opt, h)
            if level not in terms:
                terms[level] = DrrTerm(registrar.similarity(
                    prepared, tf0, coarse=level == "coarse", final=level == "final",
                    context=False), centroids, tf0)
            penalised = opt.penalty_stages == "all" or k >= len(opt.steps) - 1
            yield Level(f"{level} {h:g}", objective(terms[level], penalised), step=h,
                        max_iterations=opt.max_iterations, ftol=opt.ftol, xtol=opt.xtol,
                        max_step=opt.max_step, start=terms[level].set_context)

    initial = (objective(terms["fine"], True).value(tf0), terms["fine"].camera_scores(tf0))
    params = PoseParameters(tf0, np.array(problem.centres), problem.radius, problem.free)
    out = solve_levels(params, levels(), carry_curvature=True)
    stages = [{**st, "drr_level": st["level"].split()[0]} for st in out.stages]
    res = OptimizerResult(x=out.x, fun=-out.value, iterations=out.iterations,
                          evaluations=out.evaluations, converged=out.converged,
                          message=out.message, stages=stages)
    tfs = params.poses(out.x)
    terms["fine"].set_context(tfs)
    shifts = {}
    if opt.agree_mm > 0:
        fine.set_context(tfs)
        shifts = preferred_shifts(fine, tfs, list(registrar.bones), opt)
    final = (objective(terms["fine"], True).value(tfs), terms["fine"].camera_scores(tfs))
    return registrar._result(problem, tfs, res, before, initial, final, frame=frame,
                             seconds=time.perf_counter() - start,
                             intensity=fine.chosen_names, shifts=shifts)
