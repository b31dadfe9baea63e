"""One frame's registration problem: parameters, penalty pairs and the objective ``I``.

The parameters are six per bone relative to the initial pose, rotations in mm of arc at the
bone's radius of gyration (:mod:`.solve`, "Parameters"); :class:`FrameProblem` maps them to
poses and evaluates Eq. (2), ``I = sum_i S_i - 2 mu sum_pairs D_ab``, with the similarity
it currently holds (``current``; the finite-difference path switches levels by replacing
it) and, for :func:`~.optimizer.fd_bfgs`, the part of ``-I`` that one bone moves. A
``prior`` (:class:`~.prior.PosePrior`, set by ``FrameRegistrar.register``) adds its value to
``I`` and each bone's part to that bone's block.

**Fixed bones** (``fixed``: indices into the registrar's bones) have no parameters: ``x``
holds six per free bone only, in the registrar's order, and a fixed bone stays exactly at
its initial pose. It still enters the objective: its own ``S_i`` (constant, or through the
``drr`` context, where it is rendered with the others) and the penetration penalty of
its pairs with free bones, so a free bone cannot be pushed into it. Pairs of two fixed
bones are constant and left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fluorotrack.geometry.transforms import compose, params_to_transform


class FrameProblem:
    """One frame's parameters, penalty pairs and its objective ``I`` (module docstring).

    Parameters
    ----------
    registrar : FrameRegistrar
        Supplies the bones, their radii, the options, the penalty and the pair test.
    tf0 : list of (4, 4) arrays
        Initial poses, in the registrar's bone order.
    fixed : sequence of int, optional
        Bones (indices) held at their initial poses (module docstring).
    """

    def __init__(self, registrar: Any, tf0: list[np.ndarray], fixed: Sequence[int] = ()
                 ) -> None:
        self.registrar = registrar
        self.tf0 = tf0
        self.bones = list(registrar.bones.values())
        self.centres = [tf[:3, :3] @ b.centroid + tf[:3, 3]
                        for tf, b in zip(tf0, self.bones, strict=True)]
        self.radius = np.array([registrar._radius[n] for n in registrar.bones])
        opt = registrar.options
        self.mu = opt.mu
        self.use_pen = opt.use_penalty and len(self.bones) > 1 and opt.mu > 0
        self.penalised = self.use_pen
        self.current: Any = None
        self.prior: Any = None  # a PosePrior added to the objective (None: none)
        self.pairs: list[tuple[int, int]] = []
        self.partners: dict[int, list[tuple[int, int]]] = {i: [] for i in range(len(tf0))}
        self.fixed = tuple(sorted({int(i) for i in fixed}))
        #: The bones with parameters, in order: block ``b`` of ``x`` is bone ``free[b]``.
        self.free = [i for i in range(len(tf0)) if i not in self.fixed]
        self.x0 = np.zeros(6 * len(self.free))

    def set_similarity(self, sim: Any) -> None:
        """Use ``sim`` and take the penalty's pairs from its ROIs."""
        self.current = sim
        pairs = self.registrar._pairs(sim, self.tf0) if self.use_pen and self.free else []
        self.pairs = [(a, b) for a, b in pairs if a not in self.fixed or b not in self.fixed]
        for a, b in self.pairs:
            self.partners[a].append((a, b))
            self.partners[b].append((a, b))

    def poses_of(self, x: np.ndarray, only: int | None = None) -> list[np.ndarray | None]:
        """Poses of every bone at ``x``; with ``only`` (a bone), None for bones not touching it.

        A fixed bone's pose is its initial pose itself.
        """
        out: list[np.ndarray | None] = list(self.tf0)
        blocks = np.asarray(x).reshape(-1, 6)
        for i in range(len(self.tf0)):
            if only is not None and only != i and not any(
                i in pair for pair in self.partners[only]
            ):
                out[i] = None
        for blk, i in zip(blocks, self.free, strict=True):
            if out[i] is None:
                continue
            prm = np.concatenate([blk[:3], blk[3:] / self.radius[i]])
            out[i] = compose(params_to_transform(prm, self.centres[i]), self.tf0[i])
        return out

    def _depth(self, tfs: list, a: int, b: int) -> float:
        return self.registrar.penalty.depth(self.bones[a], tfs[a], self.bones[b], tfs[b])

    def objective(self, x: np.ndarray) -> float:
        """``I`` of Eq. (2) at ``x`` (higher is better; the current similarity)."""
        tfs = self.poses_of(x)
        total = sum(self.current.score(i, tfs[i]) for i in range(len(self.bones)))
        if self.penalised:
            total -= 2.0 * self.mu * sum(self._depth(tfs, a, b) for a, b in self.pairs)
        if self.prior is not None:
            total += self.prior.value(tfs)
        return float(total)

    def fd_objective(self, x: np.ndarray) -> float:
        """``-I`` (minimised by :func:`~.optimizer.fd_bfgs`)."""
        return -self.objective(x)

    def block_objective(self, x: np.ndarray, block: int) -> float:
        """``-(S_i - penalty of bone i's pairs)``: the part of ``-I`` that bone ``i`` moves.

        ``block`` indexes the free bones: bone ``i = free[block]``.
        """
        i = self.free[block]
        tfs = self.poses_of(x, only=i)
        value = self.current.score(i, tfs[i])
        if self.penalised:
            value -= 2.0 * self.mu * sum(self._depth(tfs, a, b) for a, b in self.partners[i])
        return -value - self._prior_of(i, tfs[i])

    def _prior_of(self, i: int, tf: Any) -> float:
        return 0.0 if self.prior is None else self.prior.bone_value(i, tf)

    def image_block_objective(self, x: np.ndarray, block: int) -> float:
        """``-S_i`` (and the prior's part): :meth:`block_objective` without the penalty."""
        i = self.free[block]
        tf = self.poses_of(x, only=i)[i]
        return -self.current.score(i, tf) - self._prior_of(i, tf)

    def block_penalty(self, x: np.ndarray, block: int) -> float:
        """Return the penalty part of :meth:`block_objective` (0 while not penalised)."""
        if not self.penalised:
            return 0.0
        i = self.free[block]
        tfs = self.poses_of(x, only=i)
        return 2.0 * self.mu * sum(self._depth(tfs, a, b) for a, b in self.partners[i])
