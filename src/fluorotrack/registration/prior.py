"""A pose prior as an objective term: a pull of each bone towards a target pose.

:class:`PosePrior` returns, per bone ``i`` with a target ``tf*_i`` (the other bones: none),
minus ::

    w_i * ( |c_i - c*_i|^2 / sigma_mm^2 + |e_i|^2 / sigma_rad^2 )

with ``c_i`` and ``c*_i`` the bone's centroid at its pose and at its target (world mm),
``e_i = log(R_i R*_i^T)`` the rotation vector from the target's orientation to the pose's
(rad) and ``w_i`` the bone's weight: a bone ``sigma_mm`` or ``sigma_deg`` away from its
target loses ``w_i`` from the objective. Tracking's temporal refinement
(:mod:`fluorotrack.tracking.refine`) sets the targets to the interpolation of the
neighbouring frames' poses and ``w_i`` to its weight times the bone's score ``S_i``, so the
prior is measured in units of the frame's own similarity.

Gradient (the parametrisation of :mod:`.objective`: ``compose(params_to_transform(p, c_i),
tf_i)`` at ``p = 0``): the translation moves ``c_i`` by ``t`` and the rotation about
``c_i`` leaves it in place, so ``d/dt = -2 w_i (c_i - c*_i) / sigma_mm^2``; the rotation
turns ``R_i`` to ``R(w) R_i``, and ``log(R(w) E) = e + J_l^{-1}(e) w`` to first order with
``J_l^{-1}(e)^T e = e``, so ``d/dw = -2 w_i e_i / sigma_rad^2`` exactly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fluorotrack.geometry.transforms import rotvec_from_rotation


class PosePrior:
    """Minus the weighted squared distance of the bones' poses from targets (module docstring).

    Parameters
    ----------
    centroids : sequence of (3,) arrays
        Each bone's centroid in its own (mesh) coordinates, in the registrar's bone order.
    targets : mapping of int to (4, 4) array
        Target ``tf_world_bone`` per bone index; bones without one are not pulled.
    weights : mapping of int to float
        ``w_i`` per bone index (objective units lost at one sigma).
    sigma_mm, sigma_deg : float
        The distance and the angle from the target that cost ``w_i``.
    """

    def __init__(self, centroids: Sequence[np.ndarray], targets: Mapping[int, np.ndarray],
                 weights: Mapping[int, float], *, sigma_mm: float, sigma_deg: float) -> None:
        if sigma_mm <= 0 or sigma_deg <= 0:
            raise ValueError("PosePrior: sigma_mm and sigma_deg must be positive")
        self.centroids = [np.asarray(c, dtype=np.float64) for c in centroids]
        self.targets = {int(i): np.asarray(t, dtype=np.float64) for i, t in targets.items()}
        self.weights = {int(i): float(weights[i]) for i in self.targets}
        self.sigma_mm = float(sigma_mm)
        self.sigma_rad = float(np.radians(sigma_deg))

    def _offsets(self, i: int, tf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centroid offset (mm) and rotation vector (rad) of ``tf`` from bone ``i``'s target."""
        target = self.targets[i]
        tf = np.asarray(tf, dtype=np.float64)
        c = self.centroids[i]
        d = (tf[:3, :3] @ c + tf[:3, 3]) - (target[:3, :3] @ c + target[:3, 3])
        e = rotvec_from_rotation(tf[:3, :3] @ target[:3, :3].T)
        return d, e

    def _terms(self, i: int, tf: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Bone ``i``'s value at ``tf`` and its translation and rotation gradients."""
        d, e = self._offsets(i, tf)
        w = self.weights[i]
        value = -w * (float(d @ d) / self.sigma_mm**2 + float(e @ e) / self.sigma_rad**2)
        return value, -2.0 * w * d / self.sigma_mm**2, -2.0 * w * e / self.sigma_rad**2

    def bone_value(self, i: int, tf: np.ndarray) -> float:
        """Return bone ``i``'s part of the value at pose ``tf`` (0 without a target)."""
        return self._terms(i, tf)[0] if i in self.targets else 0.0

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Return the sum of the bones' parts (higher is better: at most 0)."""
        return float(sum(self.bone_value(i, poses[i]) for i in self.targets))

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the value and its ``(n_bones, 6)`` gradient (zero rows without a target)."""
        grad = np.zeros((len(poses), 6))
        total = 0.0
        for i in self.targets:
            value, grad[i, :3], grad[i, 3:] = self._terms(i, poses[i])
            total += value
        return total, grad
