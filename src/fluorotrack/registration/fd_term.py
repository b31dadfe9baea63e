"""A term whose gradient is taken by central differences: for cheap terms without one.

:class:`FiniteDifferenceTerm` turns a value function of the poses into a
:class:`~.objective.Term` whose gradient is the central difference on the objective's
parametrisation (:func:`~.objective.central_difference_gradient`) over the bones the value
depends on. It serves terms that cost little next to the image term, such as the
penetration penalty of a few bone pairs (:class:`PenaltyTerm`), until they have an analytic
gradient of their own.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.registration.objective import central_difference_gradient
from fluorotrack.registration.penalty import PenetrationPenalty


class FiniteDifferenceTerm:
    """A value function as a :class:`~.objective.Term`, gradient by central differences.

    Parameters
    ----------
    fun : callable
        ``fun(poses) -> float`` (higher is better).
    centroids : sequence of (3,) arrays
        Each bone's centroid in its own coordinates.
    bones : sequence of int
        The bones ``fun`` depends on (the other rows of the gradient stay zero).
    step_mm, step_rad : float, optional
        Central-difference steps of the translations and of the rotation vector.
    """

    def __init__(self, fun: Callable[[Sequence[np.ndarray]], float],
                 centroids: Sequence[np.ndarray], bones: Sequence[int], *,
                 step_mm: float = 0.05, step_rad: float = 1e-3) -> None:
        self.fun = fun
        self.centroids = [np.asarray(c, dtype=np.float64) for c in centroids]
        self.bones = list(bones)
        self.step_mm = float(step_mm)
        self.step_rad = float(step_rad)

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Return ``fun(poses)``."""
        return float(self.fun(poses))

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the value and its central-difference ``(n_bones, 6)`` gradient."""
        grad = central_difference_gradient(self, poses, self.centroids, step_mm=self.step_mm,
                                           step_rad=self.step_rad, bones=self.bones)
        return self.value(poses), grad


class PenaltyTerm:
    """``-2 mu sum_pairs D_ab`` (Eq. 2, each pair counted twice), gradient by differences.

    A pair whose cost is zero with a margin wider than the largest displacement of a
    difference step (``step_mm`` plus ``step_rad`` times the bones' bounding radius) has a
    zero gradient (the depth is 1-Lipschitz in the vertices' positions) and is skipped;
    the others are differenced pair by pair over their two bones.

    Parameters
    ----------
    penalty : PenetrationPenalty
        The pair cost (its ``depth``, ``reference`` and ``tolerance``).
    bones : sequence of BoneModel
        All bones, in the objective's order.
    pairs : sequence of (int, int)
        The pairs evaluated.
    mu : float
        Penalty coefficient.
    step_mm, step_rad : float, optional
        Central-difference steps.
    """

    def __init__(self, penalty: PenetrationPenalty, bones: Sequence[BoneModel],
                 pairs: Sequence[tuple[int, int]], mu: float, *, step_mm: float = 0.05,
                 step_rad: float = 1e-3) -> None:
        self.penalty = penalty
        self.bones = list(bones)
        self.pairs = list(pairs)
        self.mu = float(mu)
        self.step_mm = float(step_mm)
        self.step_rad = float(step_rad)
        self.centroids = [b.centroid for b in self.bones]
        reach = [float(np.linalg.norm(b.vertices - b.centroid, axis=1).max()) for b in bones]
        self._slack = {(a, b): 2.0 * (self.step_mm + self.step_rad * max(reach[a], reach[b]))
                       for a, b in self.pairs}

    def _margin(self, poses: Sequence[np.ndarray], a: int, b: int) -> float:
        """Raw depth minus what the penalty forgives (> 0: the pair costs)."""
        bone_a, bone_b = self.bones[a], self.bones[b]
        depth = penetration_depth(bone_a, poses[a], bone_b, poses[b])
        forgiven = self.penalty.reference.get((id(bone_a), id(bone_b)), 0.0)
        return depth - forgiven - self.penalty.tolerance

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Return ``-2 mu sum D_ab``."""
        return -2.0 * self.mu * sum(max(0.0, self._margin(poses, a, b)) for a, b in self.pairs)

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the value and its ``(n_bones, 6)`` gradient (active pairs differenced)."""
        grad = np.zeros((len(poses), 6))
        total = 0.0
        for a, b in self.pairs:
            margin = self._margin(poses, a, b)
            total += max(0.0, margin)
            if margin <= -self._slack[(a, b)]:
                continue

            def pair(ps: Sequence[np.ndarray], a: int = a, b: int = b) -> float:
                return -2.0 * self.mu * max(0.0, self._margin(ps, a, b))

            term = FiniteDifferenceTerm(pair, self.centroids, (a, b), step_mm=self.step_mm,
                                        step_rad=self.step_rad)
            grad += term.value_and_grad(poses)[1]
        return -2.0 * self.mu * total, grad
