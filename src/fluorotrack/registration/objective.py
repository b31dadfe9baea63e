"""One frame's objective as a sum of terms, each with its value and its analytic gradient.

Terms
-----
A term of the objective (:class:`Term`) sees the world-from-bone poses ``tf_i`` of *all*
bones of the frame, in the registrar's bone order, and returns its value (**higher is
better**, the sense in which the registration maximises; a penalty returns minus its
weighted cost) and the gradient of that value, an ``(n_bones, 6)`` array. A term that
concerns some bones only returns zeros for the others.

Parametrisation of the gradient
-------------------------------
Row ``i`` of the gradient holds the derivatives with respect to
``p = [tx, ty, tz, wx, wy, wz]`` at ``p = 0`` of the perturbed pose ::

    tf_i(p) = compose(params_to_transform(p, c_i), tf_i),   c_i = tf_i [centroid_i, 1]

(:func:`fluorotrack.geometry.transforms.params_to_transform`): ``t`` in mm along the world
axes, ``w`` a rotation vector (rad) about the bone's centroid at its current pose. A point
``X`` of the bone moves with ``dX/dt = I`` and ``dX/dw = -[X - c_i]_x`` (the skew matrix of
``X - c_i``), so a term that knows ``dv/dX`` for each of its points gets its gradient as
``sum_X (dv/dX, (X - c_i) x dv/dX)``. The solver converts this to its own parameters by the
chain rule (:mod:`.solver`).

Every term is tested against :func:`central_difference_gradient` on this same
parametrisation (relative error <= 1e-3 per component).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from fluorotrack.geometry.transforms import compose, params_to_transform


@runtime_checkable
class Term(Protocol):
    """One term of a frame's objective (module docstring)."""

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Return the term's value at the poses (higher is better), without the gradient."""
        ...

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the value and its ``(n_bones, 6)`` gradient (module docstring)."""
        ...


def world_centres(poses: Sequence[np.ndarray], centroids: Sequence[np.ndarray]) -> np.ndarray:
    """Return ``c_i = tf_i [centroid_i, 1]`` of every bone, ``(n_bones, 3)``, world mm.

    Parameters
    ----------
    poses : sequence of (4, 4) arrays
        World-from-bone poses.
    centroids : sequence of (3,) arrays
        Each bone's centroid in its own (mesh) coordinates.

    Returns
    -------
    (n_bones, 3) array of float
    """
    return np.array([np.asarray(tf)[:3, :3] @ np.asarray(c) + np.asarray(tf)[:3, 3]
                     for tf, c in zip(poses, centroids, strict=True)], dtype=np.float64)


def perturbed_poses(
    poses: Sequence[np.ndarray], centres: np.ndarray, params: np.ndarray
) -> list[np.ndarray]:
    """Apply ``params`` ((n_bones, 6), the gradient's parametrisation) to every pose.

    Parameters
    ----------
    poses : sequence of (4, 4) arrays
        Current world-from-bone poses.
    centres : (n_bones, 3) array
        Rotation centres (:func:`world_centres` of ``poses``).
    params : (n_bones, 6) array
        ``[tx, ty, tz, wx, wy, wz]`` per bone (mm, rad).

    Returns
    -------
    list of (4, 4) arrays
        ``compose(params_to_transform(p_i, c_i), tf_i)``.
    """
    params = np.asarray(params, dtype=np.float64).reshape(len(poses), 6)
    return [compose(params_to_transform(p, c), np.asarray(tf, dtype=np.float64))
            for p, c, tf in zip(params, centres, poses, strict=True)]


def central_difference_gradient(
    term: Term, poses: Sequence[np.ndarray], centroids: Sequence[np.ndarray], *,
    step_mm: float = 1e-3, step_rad: float = 1e-5, bones: Sequence[int] | None = None,
) -> np.ndarray:
    """Central-difference gradient of ``term.value`` on the gradient's parametrisation.

    Parameters
    ----------
    term : Term
        The term.
    poses : sequence of (4, 4) arrays
        Where to differentiate.
    centroids : sequence of (3,) arrays
        Each bone's centroid in its own coordinates.
    step_mm, step_rad : float, optional
        Steps of the translations and of the rotation vector.
    bones : sequence of int, optional
        Only these bones' rows (the others stay zero); default all.

    Returns
    -------
    (n_bones, 6) array of float
    """
    n = len(poses)
    centres = world_centres(poses, centroids)
    grad = np.zeros((n, 6))
    for i in range(n) if bones is None else bones:
        for k in range(6):
            h = step_mm if k < 3 else step_rad
            p = np.zeros((n, 6))
            p[i, k] = h
            plus = term.value(perturbed_poses(poses, centres, p))
            minus = term.value(perturbed_poses(poses, centres, -p))
            grad[i, k] = (plus - minus) / (2.0 * h)
    return grad


def point_pose_gradient(
    points: np.ndarray, forces: np.ndarray, centre: np.ndarray
) -> np.ndarray:
    """Gradient (6,) of a value from the derivatives ``forces = dv/dX`` at world points ``X``.

    ``dv/dt = sum_n f_n`` and ``dv/dw = sum_n (X_n - c) x f_n`` (module docstring).

    Parameters
    ----------
    points : (N, 3) array
        World points of the bone at its current pose.
    forces : (N, 3) array
        ``dv/dX_n``.
    centre : (3,) array
        The bone's rotation centre ``c_i``.

    Returns
    -------
    (6,) array of float
    """
    forces = np.asarray(forces, dtype=np.float64)
    arm = np.asarray(points, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    return np.concatenate([forces.sum(axis=0), np.cross(arm, forces).sum(axis=0)])


class FrameObjective:
    """The weighted sum of a frame's terms: itself a :class:`Term`.

    Parameters
    ----------
    terms : sequence of (float, Term)
        Weights and terms; each term's value is multiplied by its weight.
    n_bones : int
        Bones of the frame (the gradient's rows).
    """

    def __init__(self, terms: Sequence[tuple[float, Term]], n_bones: int) -> None:
        self.terms = [(float(w), t) for w, t in terms]
        self.n_bones = int(n_bones)

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Return ``sum_k w_k term_k.value(poses)``."""
        return float(sum(w * t.value(poses) for w, t in self.terms if w != 0.0))

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the weighted sum of the terms' values and of their gradients."""
        total = 0.0
        grad = np.zeros((self.n_bones, 6))
        for w, t in self.terms:
            if w == 0.0:
                continue
            v, g = t.value_and_grad(poses)
            total += w * float(v)
            grad += w * np.asarray(g, dtype=np.float64).reshape(self.n_bones, 6)
        return total, grad
