"""Joint quasi-Newton solve of one frame on analytic gradients, coarse to fine.

Parameters
----------
As in the finite-difference path (:mod:`.solve`): six per bone, relative to the initial
pose ``tf0_i``, ``tf_i(x) = compose(params_to_transform([t, r / rho_i], c0_i), tf0_i)``
with ``c0_i`` the bone's centroid at ``tf0_i`` and ``rho_i`` its radius of gyration, so
that rotations are in mm of arc and every coordinate moves the bone's surface by about
1 mm per unit.

Chain rule
----------
The terms (:mod:`.objective`) give the gradient ``(g_t, g_w)`` with respect to a left
perturbation ``compose(params_to_transform([dt, dw], c_i), tf_i)`` about the *current*
centroid ``c_i = c0_i + t``. Changing ``x`` by ``(dt, dr)`` moves a point ``X`` of the bone
by ``dt`` and turns it about ``c_i`` by ``dw = J_l(w) dr / rho_i``, ``J_l`` the left
Jacobian of SO(3) at ``w = r / rho_i`` (``R(w + dv) = R(J_l(w) dv) R(w)`` to first order),
so ``df/dt = g_t`` and ``df/dr = J_l(w)^T g_w / rho_i``.

Solver and stopping rules
-------------------------
Per level of a coarse-to-fine list (the ``drr`` levels of :mod:`.drr_levels`: binned
frames and coarser point grids first), the BFGS of :func:`~.optimizer.fd_bfgs` with the
exact gradient in place of central differences minimises ``-objective`` over all bones'
parameters at once (the penalty's pairs see every bone where it is; the ``drr`` term's
neighbours are context poses, renewed by the level's ``start`` hook), starting from the
previous level's result with a fresh inverse Hessian (first step of length ``step``).
Its backtracking Armijo line search needs values only (no gradient: a third of the cost)
and, unlike a Wolfe search, copes with the kinks of the objective (the bilinear splat's
gradient jumps where a point crosses a pixel line; the penalty's where the deepest vertex
changes): scipy's L-BFGS-B, tried first, stopped on such kinks ("ABNORMAL") with bones
still interpenetrating. Stopping rules per level, as
``fd_bfgs``'s: (a) no decrease even along steepest descent, (b) decrease of one iteration
below ``ftol (1 + |f|)`` or largest bone move below ``xtol``: converged; (c)
``max_iterations``: not converged. The result is ``converged`` when the last level is.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.registration.objective import Term
from fluorotrack.registration.optimizer import fd_bfgs


def left_jacobian(w: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3) at the rotation vector ``w`` (3, 3).

    ``R(w + dv) = R(J dv) R(w)`` to first order in ``dv``.
    """
    w = np.asarray(w, dtype=np.float64)
    theta = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (np.eye(3) + (1.0 - np.cos(theta)) / theta**2 * K
            + (theta - np.sin(theta)) / theta**3 * K @ K)


@dataclass
class PoseParameters:
    """The solver's parametrisation of the bones' poses (module docstring).

    Attributes
    ----------
    initial : list of (4, 4) arrays
        ``tf0_i``.
    centres : (n, 3) array
        ``c0_i``, world mm.
    radius : (n,) array
        ``rho_i``, mm.
    free : sequence of int, optional
        The bones with parameters (default: all); the others are fixed at ``tf0_i``
        (:mod:`.frame_problem`: obstacles of the penalty, not optimised). ``x`` holds six
        per free bone, block ``b`` belonging to bone ``free[b]``.
    """

    initial: list[np.ndarray]
    centres: np.ndarray
    radius: np.ndarray
    free: Sequence[int] | None = None

    def __post_init__(self) -> None:
        self.free = list(range(len(self.initial)) if self.free is None else self.free)

    @property
    def size(self) -> int:
        """Number of parameters (six per free bone)."""
        return 6 * len(self.free)

    def poses(self, x: np.ndarray) -> list[np.ndarray]:
        """Return every bone's pose at ``x`` ((6 n_free,) array; fixed bones: ``tf0_i``)."""
        out = list(self.initial)
        blocks = np.asarray(x, dtype=np.float64).reshape(-1, 6)
        for blk, i in zip(blocks, self.free, strict=True):
            prm = np.concatenate([blk[:3], blk[3:] / self.radius[i]])
            out[i] = compose(params_to_transform(prm, self.centres[i]), self.initial[i])
        return out

    def chain(self, x: np.ndarray, grad: np.ndarray) -> np.ndarray:
        """Return ``df/dx`` (6 n_free,) from the terms' ``(n, 6)`` gradient at ``poses(x)``."""
        blocks = np.asarray(x, dtype=np.float64).reshape(-1, 6)
        out = np.empty_like(blocks)
        for b, (blk, i) in enumerate(zip(blocks, self.free, strict=True)):
            J = left_jacobian(blk[3:] / self.radius[i])
            out[b, :3] = grad[i, :3]
            out[b, 3:] = J.T @ grad[i, 3:] / self.radius[i]
        return out.ravel()


@dataclass
class SolveResult:
    """Outcome of :func:`solve_levels` (the fields :class:`~.result.FrameResult` records)."""

    x: np.ndarray
    value: float
    iterations: int
    evaluations: int
    converged: bool
    message: str
    stages: list[dict] = field(default_factory=list)


@dataclass
class Level:
    """One level of the coarse-to-fine solve: its objective and its stopping rules."""

    name: str
    objective: Term
    step: float = 1.0
    max_iterations: int = 40
    ftol: float = 1e-7
    xtol: float = 1e-3
    max_step: float = 5.0
    start: Callable[[list[np.ndarray]], None] | None = None  # called with the start poses


def solve_levels(params: PoseParameters, levels: Iterable[Level], *,
                 x0: np.ndarray | None = None, carry_curvature: bool = False) -> SolveResult:
    """Maximise each level's objective in turn by BFGS on its gradient (module docstring).

    Parameters
    ----------
    params : PoseParameters
        The parametrisation.
    levels : iterable of Level
        Coarse to fine; each starts where the previous one ended (a generator may build
        a level's objective only when it is reached).
    x0 : (6 n,) array, optional
        Start (default: the initial poses, zeros); ``(6 n_free,)``.
    carry_curvature : bool, optional
        Start each level's BFGS from the inverse Hessian the previous level ended with
        (False: a fresh, scaled identity per level).

    Returns
    -------
    SolveResult
    """
    x = np.zeros(params.size) if x0 is None else np.asarray(x0, dtype=np.float64).copy()
    stages: list[dict] = []
    its = evals = 0
    converged, message, value = False, "no levels", float("nan")
    hess = None
    for level in levels:
        if level.start is not None:
            level.start(params.poses(x))
        objective = level.objective

        def fun(z: np.ndarray, objective: Term = objective) -> float:
            return -float(objective.value(params.poses(z)))

        def grad(z: np.ndarray, objective: Term = objective) -> np.ndarray:
            _, g = objective.value_and_grad(params.poses(z))
            return -params.chain(z, np.asarray(g))

        res = fd_bfgs(fun, x, steps=(level.step,), gradient=grad, block_size=6,
                      max_iterations=level.max_iterations, ftol=level.ftol, xtol=level.xtol,
                      max_step=level.max_step,
                      inverse_hessian=hess if carry_curvature else None)
        x, value, hess = res.x, -float(res.fun), res.inverse_hessian
        its += res.iterations
        evals += res.evaluations
        converged, message = res.converged, f"{level.name}: {res.message}"
        stages.append({"level": level.name, "step": level.step, "iterations": res.iterations,
                       "evaluations": res.evaluations, "fun": res.fun, "message": res.message})
    return SolveResult(x=x, value=value, iterations=its, evaluations=evals,
                       converged=converged, message=message, stages=stages)
