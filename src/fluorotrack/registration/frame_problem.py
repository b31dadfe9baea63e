"""One frame's registration problem: parameters, penalty pairs and the objective ``I``.

The parameters are six per bone relative to the initial pose, rotations in mm of arc at the
bone's radius of gyration (:mod:`.solve`, "Parameters"); :class:`FrameProblem` maps them to
poses and evaluates Eq. (2), ``I = sum_i S_i - 2 mu sum_pairs D_ab``, with the similarity
it currently holds (``current``; the finite-difference path switches levels by replacing
it) and, for :func:`~.optimizer.fd_bfgs`, the part of ``-I`` that one bone moves.
"""

from __future__ import annotations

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
    """

    def __init__(self, registrar: Any, tf0: list[np.ndarray]) -> None:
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
        self.pairs: list[tuple[int, int]] = []
        self.partners: dict[int, list[tuple[int, int]]] = {i: [] for i in range(len(tf0))}
        self.x0 = np.zeros(6 * len(tf0))

    def set_similarity(self, sim: Any) -> None:
        """Use ``sim`` and take the penalty's pairs from its ROIs."""
        self.current = sim
        self.pairs = self.registrar._pairs(sim, self.tf0) if self.use_pen else []
        for a, b in self.pairs:
            self.partners[a].append((a, b))
            self.partners[b].append((a, b))

    def poses_of(self, x: np.ndarray, only: int | None = None) -> list[np.ndarray | None]:
        """Poses at ``x``; with ``only``, None for bones that do not touch bone ``only``."""
        out: list[np.ndarray | None] = []
        for i, blk in enumerate(x.reshape(-1, 6)):
            if only is not None and only != i and not any(
                i in pair for pair in self.partners[only]
            ):
                out.append(None)
                continue
            prm = np.concatenate([blk[:3], blk[3:] / self.radius[i]])
            out.append(compose(params_to_transform(prm, self.centres[i]), self.tf0[i]))
        return out

    def _depth(self, tfs: list, a: int, b: int) -> float:
        return self.registrar.penalty.depth(self.bones[a], tfs[a], self.bones[b], tfs[b])

    def objective(self, x: np.ndarray) -> float:
        """``I`` of Eq. (2) at ``x`` (higher is better; the current similarity)."""
        tfs = self.poses_of(x)
        total = sum(self.current.score(i, tfs[i]) for i in range(len(self.bones)))
        if self.penalised:
            total -= 2.0 * self.mu * sum(self._depth(tfs, a, b) for a, b in self.pairs)
        return float(total)

    def fd_objective(self, x: np.ndarray) -> float:
        """``-I`` (minimised by :func:`~.optimizer.fd_bfgs`)."""
        return -self.objective(x)

    def block_objective(self, x: np.ndarray, i: int) -> float:
        """``-(S_i - penalty of bone i's pairs)``: the part of ``-I`` that bone ``i`` moves."""
        tfs = self.poses_of(x, only=i)
        value = self.current.score(i, tfs[i])
        if self.penalised:
            value -= 2.0 * self.mu * sum(self._depth(tfs, a, b) for a, b in self.partners[i])
        return -value

    def image_block_objective(self, x: np.ndarray, i: int) -> float:
        """``-S_i``: the image part of :meth:`block_objective`."""
        return -self.current.score(i, self.poses_of(x, only=i)[i])

    def block_penalty(self, x: np.ndarray, i: int) -> float:
        """Return the penalty part of :meth:`block_objective` (0 while not penalised)."""
        if not self.penalised:
            return 0.0
        tfs = self.poses_of(x, only=i)
        return 2.0 * self.mu * sum(self._depth(tfs, a, b) for a, b in self.partners[i])
