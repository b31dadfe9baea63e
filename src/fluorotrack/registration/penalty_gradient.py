"""The penetration penalty (Eq. 2) as an objective term with its analytic gradient.

:class:`PenaltyTerm` returns ``-weight * sum_pairs max(0, D_ab - D_ab^CT - tolerance)`` (the
objective's sense: higher is better; ``weight`` is ``2 mu`` in ``registration.solve``, each
pair entering Eq. 2 twice) with :class:`~.penalty.PenetrationPenalty`'s depth ``D_ab``, and
its derivative with respect to every bone's six pose parameters (``p = [t, w]`` at ``p = 0``
of ``compose(params_to_transform(p, c_i), tf_i)``, ``c_i`` the bone's world centroid).

Derivation (docs/registration.md, "Analytic gradient of the penalty"): ``D_ab`` is the
larger of the two directions' depths, ``-min_v sdf_b(q_v)`` with ``q_v = tf_b^-1 tf_a v``
the vertices of ``a`` in ``b``'s model frame (and the same with ``a`` and ``b`` swapped).
Away from ties the minimum is attained at one vertex ``v``; with ``Y = tf_a v`` in the world
and ``n = R_b grad sdf_b(q_v)`` (the trilinear field's gradient turned to world axes)::

    d(-sdf)/dp_a = -[n, (Y - c_a) x n]        d(-sdf)/dp_b = +[n, (Y - c_b) x n]

since moving bone ``a`` moves ``Y`` by ``dt + dw x (Y - c_a)`` and moving bone ``b`` moves
``Y`` in ``b``'s frame by the inverse motion. A pair below its tolerance, or with its
bounding spheres apart, contributes neither value nor gradient.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import bone_sdf, spheres_apart
from fluorotrack.registration.penalty import PenetrationPenalty


def _deepest_vertex(vertices: np.ndarray, tf_dst_src: np.ndarray, dst: BoneModel
                    ) -> tuple[float, np.ndarray]:
    """Depth of the deepest vertex of ``src`` in ``dst`` and its point in ``dst``'s frame."""
    pts = vertices @ tf_dst_src[:3, :3].T + tf_dst_src[:3, 3]
    values = bone_sdf(dst).query(pts)
    k = int(np.argmin(values))
    return max(0.0, -float(values[k])), pts[k]


class PenaltyTerm:
    """Minus the weighted penetration penalty of a frame's bone pairs, value and gradient.

    Parameters
    ----------
    penalty : PenetrationPenalty
        Depth, tolerance and CT reference of each pair (``set_reference``), as in
        ``registration.solve``.
    bones : sequence of BoneModel
        All bones of the frame, in the registrar's order.
    pairs : sequence of (int, int)
        The pairs (indices into ``bones``) that can touch.
    weight : float
        Weight of each pair's depth (``2 mu`` for Eq. 2 with every pair counted twice).
    """

    def __init__(self, penalty: PenetrationPenalty, bones: Sequence[BoneModel],
                 pairs: Sequence[tuple[int, int]], weight: float) -> None:
        self.penalty = penalty
        self.bones = list(bones)
        self.pairs = [(int(a), int(b)) for a, b in pairs]
        self.weight = float(weight)

    def _excess(self, a: int, b: int, depth: float) -> float:
        reference = self.penalty.reference.get((id(self.bones[a]), id(self.bones[b])), 0.0)
        return depth - reference - self.penalty.tolerance

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """``-weight * sum`` of the pairs' depths beyond their tolerance."""
        total = 0.0
        for a, b in self.pairs:
            total += self.penalty.depth(self.bones[a], np.asarray(poses[a], dtype=np.float64),
                                        self.bones[b], np.asarray(poses[b], dtype=np.float64))
        return -self.weight * total

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the value and its ``(n_bones, 6)`` gradient (zero rows for bones in no pair)."""
        grad = np.zeros((len(self.bones), 6))
        total = 0.0
        for a, b in self.pairs:
            tf_a = np.asarray(poses[a], dtype=np.float64)
            tf_b = np.asarray(poses[b], dtype=np.float64)
            bone_a, bone_b = self.bones[a], self.bones[b]
            if spheres_apart(bone_a, tf_a, bone_b, tf_b):
                continue
            tf_b_a = np.linalg.solve(tf_b, tf_a)
            tf_a_b = np.linalg.solve(tf_a, tf_b)
            d_ab, q_ab = _deepest_vertex(bone_a.vertices, tf_b_a, bone_b)
            d_ba, q_ba = _deepest_vertex(bone_b.vertices, tf_a_b, bone_a)
            excess = self._excess(a, b, max(d_ab, d_ba))
            if excess <= 0:
                continue
            total += excess
            # the deeper direction: vertex of `src` inside `dst` (ties go to a in b, as max)
            src, dst, q = (a, b, q_ab) if d_ab >= d_ba else (b, a, q_ba)
            tf_src, tf_dst = (tf_a, tf_b) if src == a else (tf_b, tf_a)
            normal = tf_dst[:3, :3] @ bone_sdf(self.bones[dst]).gradient(q[None, :])[0]
            point = tf_dst[:3, :3] @ q + tf_dst[:3, 3]
            c_src = tf_src[:3, :3] @ self.bones[src].centroid + tf_src[:3, 3]
            c_dst = tf_dst[:3, :3] @ self.bones[dst].centroid + tf_dst[:3, 3]
            grad[src, :3] -= normal
            grad[src, 3:] -= np.cross(point - c_src, normal)
            grad[dst, :3] += normal
            grad[dst, 3:] += np.cross(point - c_dst, normal)
        return -self.weight * total, -self.weight * grad
