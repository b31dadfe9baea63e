"""Quasi-Newton (BFGS) minimisation with central finite differences at several step sizes.

The edge-matching objective is a sum of rendered-image correlations: it is piecewise
smooth at best and full of small local minima (Ito et al. 2015 compute "partial
derivatives with multiple different step sizes" as the remedy). :func:`fd_bfgs` runs
BFGS once per finite-difference step size ``h`` of a coarse-to-fine schedule, each run
starting from the previous run's result with a fresh inverse Hessian:

* gradient: central differences ``(f(x + h e_k) - f(x - h e_k)) / 2h`` for every
  coordinate ``k``. When the objective is a sum of per-block terms (one block of
  parameters per bone) and ``block_fun(x, b)`` returns the part of the objective that
  depends on block ``b``, only that part is evaluated for the coordinates of block ``b``.
  Terms given as ``exact_block_fun(x, b)`` instead are differentiated with the small step
  ``exact_step`` whatever ``h`` is: ``h`` smooths the image terms (coarse to fine), but a
  geometric term with a hinge, such as a penetration penalty that is zero at ``x`` and
  positive at ``x + h e_k``, would get from the wide step a gradient that points away from
  a barrier the pose does not touch, large enough (1000 per mm) to drown the image terms:
  the line search along it then fails and the stage ends where it began.
* direction ``p = -H g`` with the BFGS inverse Hessian ``H``, started as
  ``(h / |g|) I`` (a first step of length ``h``) and rescaled by ``s.y / y.y`` before the
  first update (Nocedal & Wright, Eq. 6.20); updates with ``s.y <= 0`` are skipped. A
  direction that is not a descent direction resets ``H``. The step is capped so that no
  block moves farther than ``max_step``.
* line search: backtracking from ``t = 1``, halving up to ``max_halvings`` times, until
  ``f(x + t p) < f(x) + 1e-4 t g.p`` (Armijo).

Stopping rules, per step size: (a) the line search fails even after a reset of ``H`` to
steepest descent — the objective cannot be decreased at this resolution, which is
treated as convergence; (b) the decrease of one iteration is below
``ftol * (1 + |f|)`` or the step's largest block norm is below ``xtol``: converged;
(c) ``max_iterations`` iterations at this step size: not converged. The result is
``converged`` when the last (finest) step size stopped by (a) or (b).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass
class OptimizerResult:
    """Outcome of :func:`fd_bfgs`.

    Attributes
    ----------
    x : (n,) array of float
        Best parameters found.
    fun : float
        Objective at ``x``.
    iterations : int
        BFGS iterations over all step sizes.
    evaluations : int
        Calls of ``fun`` plus calls of ``block_fun``.
    converged : bool
        The finest step size ended by a convergence rule, not the iteration cap.
    message : str
        Why the finest step size stopped.
    stages : list of dict
        Per step size: ``step``, ``iterations``, ``fun``, ``message``.
    inverse_hessian : (n, n) array or None
        The BFGS inverse Hessian at the end of the last step size (None: no update yet).
    """

    x: np.ndarray
    fun: float
    iterations: int
    evaluations: int
    converged: bool
    message: str
    stages: list[dict] = field(default_factory=list)
    inverse_hessian: np.ndarray | None = None


class _Counter:
    def __init__(self, fun: Callable[[np.ndarray], float],
                 block_fun: Callable[[np.ndarray, int], float] | None) -> None:
        self._fun = fun
        self._block_fun = block_fun
        self.count = 0

    def fun(self, x: np.ndarray) -> float:
        self.count += 1
        return float(self._fun(x))

    def block(self, x: np.ndarray, b: int) -> float:
        self.count += 1
        if self._block_fun is None:
            return float(self._fun(x))
        return float(self._block_fun(x, b))


def _central(fun: Callable[[np.ndarray, int], float], x: np.ndarray, k: int, b: int,
             h: float) -> float:
    xp = x.copy()
    xp[k] += h
    xm = x.copy()
    xm[k] -= h
    return (fun(xp, b) - fun(xm, b)) / (2.0 * h)


def fd_gradient(
    counter: _Counter, x: np.ndarray, h: float, block_size: int,
    exact: tuple[Callable[[np.ndarray, int], float], float] | None = None,
) -> np.ndarray:
    """Central finite-difference gradient with step ``h`` (per-block partial objectives).

    ``exact = (exact_block_fun, exact_step)`` adds the central differences of those terms
    with their own small step (module notes).
    """
    g = np.zeros_like(x)
    for k in range(x.size):
        b = k // block_size
        g[k] = _central(counter.block, x, k, b, h)
        if exact is not None:
            g[k] += _central(exact[0], x, k, b, exact[1])
    return g


def _cap(p: np.ndarray, block_size: int, max_step: float) -> np.ndarray:
    norms = np.linalg.norm(p.reshape(-1, block_size), axis=1)
    top = float(norms.max()) if norms.size else 0.0
    if top > max_step:
        return p * (max_step / top)
    return p


def fd_bfgs(
    fun: Callable[[np.ndarray], float],
    x0: np.ndarray,
    *,
    steps: Sequence[float] = (2.0, 1.0, 0.5, 0.25),
    block_fun: Callable[[np.ndarray, int], float] | None = None,
    block_size: int = 6,
    max_iterations: int = 50,
    ftol: float = 1e-7,
    xtol: float = 1e-3,
    max_step: float = 5.0,
    max_halvings: int = 8,
    gradient: Callable[[np.ndarray], np.ndarray] | None = None,
    exact_block_fun: Callable[[np.ndarray, int], float] | None = None,
    exact_step: float = 0.01,
    inverse_hessian: np.ndarray | None = None,
) -> OptimizerResult:
    """Minimise ``fun`` by BFGS restarted at each finite-difference step size.

    Long because: one BFGS loop, its line search, resets and the stopping rules of the
    module notes, read in one piece against them.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> float``, the objective to minimise.
    x0 : (n,) array of float
        Start; ``n`` must be a multiple of ``block_size``.
    steps : sequence of float, optional
        Finite-difference step sizes, coarse to fine (units of ``x``).
    block_fun : callable, optional
        ``block_fun(x, b) -> float``: the terms of ``fun`` that depend on block ``b``
        (``fun`` minus terms independent of block ``b``); used for gradients.
    block_size : int, optional
        Parameters per block.
    max_iterations : int, optional
        BFGS iterations per step size.
    ftol, xtol : float, optional
        Convergence tolerances (see the module notes).
    max_step : float, optional
        Largest displacement of one block in one iteration (units of ``x``).
    max_halvings : int, optional
        Backtracking steps of the line search.
    gradient : callable, optional
        ``gradient(x) -> (n,) array``, the exact gradient of ``fun``: used instead of the
        central differences (``steps`` then only set the first step's length of each run
        and the ``xtol`` scale); each call counts as one evaluation.
    exact_block_fun : callable, optional
        ``exact_block_fun(x, b) -> float``: terms of ``fun`` (depending on block ``b``) left
        out of ``block_fun`` and differentiated with ``exact_step`` (module notes).
    exact_step : float, optional
        Finite-difference step of ``exact_block_fun`` (units of ``x``).
    inverse_hessian : (n, n) array, optional
        Start of the first step size's inverse Hessian (the curvature an earlier run
        ended with, :attr:`OptimizerResult.inverse_hessian`) instead of the scaled identity;
        a direction it gives that is not a descent direction resets it as usual.

    Returns
    -------
    OptimizerResult
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    if x.size % block_size:
        raise ValueError(f"x0 has {x.size} parameters, not a multiple of {block_size}")
    counter = _Counter(fun, block_fun)
    exact = None if exact_block_fun is None else (exact_block_fun, float(exact_step))
    f = counter.fun(x)
    total_iterations = 0
    stages: list[dict] = []
    converged = False
    message = "no step sizes"
    def grad_at(x: np.ndarray, h: float) -> np.ndarray:
        if gradient is None:
            return fd_gradient(counter, x, h, block_size, exact)
        counter.count += 1
        return np.asarray(gradient(x), dtype=np.float64)

    carried = None if inverse_hessian is None else np.array(inverse_hessian, dtype=np.float64)
    hess: np.ndarray | None = None
    for h in steps:
        g = grad_at(x, h)
        hess, carried = carried, None
        fresh = hess is None
        it = 0
        message = f"iteration limit ({max_iterations}) at step {h:g}"
        converged = False
        while it < max_iterations:
            gnorm = float(np.linalg.norm(g))
            if gnorm == 0.0:
                message = f"zero gradient at step {h:g}"
                converged = True
                break
            if hess is None:
                p = -g * (h / gnorm)
            else:
                p = -hess @ g
                if float(g @ p) >= 0.0:
                    hess = None
                    fresh = True
                    p = -g * (h / gnorm)
            p = _cap(p, block_size, max_step)
            slope = float(g @ p)
            t = 1.0
            accepted = False
            for _ in range(max_halvings + 1):
                x_new = x + t * p
                f_new = counter.fun(x_new)
                if f_new < f + 1e-4 * t * slope:
                    accepted = True
                    break
                t *= 0.5
            if not accepted:
                if hess is not None:
                    hess = None
                    fresh = True
                    continue
                message = f"no decrease along steepest descent at step {h:g}"
                converged = True
                break
            it += 1
            s = x_new - x
            decrease = f - f_new
            x, f = x_new, f_new
            g_new = grad_at(x, h)
            y = g_new - g
            g = g_new
            sy = float(s @ y)
            if sy > 1e-12:
                if hess is None or fresh:
                    hess = np.eye(x.size) * (sy / float(y @ y))
                    fresh = False
                rho = 1.0 / sy
                eye = np.eye(x.size)
                hess = (eye - rho * np.outer(s, y)) @ hess @ (eye - rho * np.outer(y, s))
                hess += rho * np.outer(s, s)
            step_norm = float(np.linalg.norm(s.reshape(-1, block_size), axis=1).max())
            if decrease < ftol * (1.0 + abs(f)) or step_norm < xtol:
                message = f"converged at step {h:g} (decrease {decrease:.2e}, step {step_norm:.2e})"
                converged = True
                break
        total_iterations += it
        stages.append({"step": float(h), "iterations": it, "fun": f, "message": message})
    return OptimizerResult(
        x=x, fun=f, iterations=total_iterations, evaluations=counter.count,
        converged=converged, message=message, stages=stages, inverse_hessian=hess,
    )
