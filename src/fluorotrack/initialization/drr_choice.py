"""Choosing between the search's finalists with the registration's ``drr`` similarity.

The scan and its refinements score a group by the gradient correlation of its uniform
path-length image (:mod:`~.coarse`): cheap, but blind to what lies inside a bone. A
vertebral column turned upside down, or moved one vertebra along, has nearly the same
outline and scores about as well (docs/initialization.md). Where the registration would use
``drr`` (every bone has a CT volume), each of the best distinct finalists is refined once
more on the group's six parameters by Nelder-Mead against the ``drr`` similarity at its
coarse level (:meth:`fluorotrack.registration.solve.FrameRegistrar.similarity`, the
registration's own term, the bones' CT densities rendered), and the finalist that scores
best there is the group's pose.

Moving the group moves every bone, so the neighbours' context of the ``drr`` term is
re-rendered at every evaluation (:meth:`DrrSimilarity.set_context`); the score of a group
pose is the sum over bones of ``S_i``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import minimize

from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.initialization.search import BoneGroup, Candidate, distinct_alternatives


def uses_drr(registrar: Any) -> bool:
    """Return True when the registrar registers with the ``drr`` similarity."""
    return getattr(getattr(registrar, "options", None), "similarity", None) == "drr"


def sub_registrar(registrar: Any, names: Sequence[str]) -> Any:
    """Return the registrar itself when ``names`` are all its bones, else one of those bones alone.

    A part of the group searched alone (``arrangement = "separate"``) is scored without the
    other bones (no penalty, no context of bones not placed yet).
    """
    if list(names) == list(registrar.bones):
        return registrar
    index = {n: i for i, n in enumerate(registrar.bones)}
    return type(registrar)(
        registrar.cameras, {n: registrar.bones[n] for n in names}, settings=registrar.settings,
        options=registrar.options,
        volumes={n: registrar.drr.volumes[index[n]] for n in names})


def drr_group_score(sim: Any, group: BoneGroup, tf_world_group: np.ndarray) -> float:
    """Sum over bones of the ``drr`` score, every bone at its place in the group pose."""
    poses = group.poses(tf_world_group)
    sim.set_context(poses)
    return float(sum(sim.score(i, tf) for i, tf in enumerate(poses)))


def refine_with_drr(registrar: Any, prepared: Any, group: BoneGroup, cand: Candidate, *,
                    step_mm: float, max_evaluations: int) -> Candidate:
    """Nelder-Mead on the group's 6 parameters against the coarse ``drr`` similarity.

    Parameters
    ----------
    registrar : FrameRegistrar
        Its bones are the group's, in the same order; ``similarity = "drr"``.
    prepared : PreparedFrame
        The frame, from ``registrar.prepare``.
    group : BoneGroup
    cand : Candidate
        Start; its pose fixes the similarity's regions of interest and intensity choice.
    step_mm : float
        Initial simplex size (rotations in mm of arc at the group's radius).
    max_evaluations : int
        Nelder-Mead evaluations; 0: the start is only scored.

    Returns
    -------
    Candidate
        ``score`` is the ``drr`` group score (in ``[-2 n_bones, 2 n_bones]`` for two views).
    """
    tf0 = cand.tf_world_group
    centre = group.centre_world(tf0)
    sim = registrar.similarity(prepared, group.poses(tf0), coarse=True)

    def pose(x: np.ndarray) -> np.ndarray:
        prm = np.concatenate([x[:3], x[3:] / group.radius])
        return compose(params_to_transform(prm, centre), tf0)

    if max_evaluations <= 0:
        return Candidate(tf0, drr_group_score(sim, group, tf0), cand.scale_mm,
                         cand.evaluations + 1)
    simplex = np.vstack([np.zeros(6), np.eye(6) * step_mm])
    res = minimize(lambda x: -drr_group_score(sim, group, pose(x)), np.zeros(6),
                   method="Nelder-Mead",
                   options={"initial_simplex": simplex, "maxfev": int(max_evaluations),
                            "xatol": 0.05 * step_mm, "fatol": 1e-4})
    return Candidate(pose(res.x), -float(res.fun), cand.scale_mm,
                     cand.evaluations + int(res.nfev))


def finalists(ranked: Sequence[Candidate], group: BoneGroup, count: int) -> list[Candidate]:
    """Return the ``count`` best candidates of a ranked list, no two within 5 mm / 10 deg."""
    out: list[Candidate] = []
    for cand in ranked:
        if not out or len(distinct_alternatives(cand, out, group)) == len(out):
            out.append(cand)
        if len(out) >= count:
            break
    return out


def choose_with_drr(registrar: Any, images: Any, group: BoneGroup,
                    ranked: Sequence[Candidate], *, count: int, step_mm: float,
                    max_evaluations: int, frame: int | None = None, screen: int = 0,
                    always: Sequence[Candidate] = ()) -> tuple[Candidate, list[Candidate]]:
    """Refine the ``count`` best distinct candidates with ``drr``; return the best and all.

    With ``screen`` > ``count``, the ``screen`` best distinct candidates of ``ranked`` are
    first scored once by ``drr`` and the ``count`` best of them refined: the path-length
    order puts a column moved along the thorax above the truth's place as often as not
    (spine4-static-real frame 0), ``drr`` does not.

    Parameters
    ----------
    registrar : FrameRegistrar
        ``similarity = "drr"``; its bones are the group's.
    images : mapping of str to (H, W) array
        The raw frame.
    group : BoneGroup
    ranked : sequence of Candidate
        Best first (the path-length search's order).
    count : int
        Distinct finalists refined (:func:`finalists`).
    step_mm, max_evaluations : float, int
        See :func:`refine_with_drr`.
    frame : int, optional
        Frame index (the registrar caches the prepared frame under it).
    screen : int, optional
        Distinct candidates scored once by ``drr`` before the choice of the ``count``.
    always : sequence of Candidate, optional
        Refined and compared beside the ``count`` whatever their scores (the search's
        reference where the caller gave one: on spine4-static-real b2 frame 3 from a start
        20 mm / 20 deg off its group pose, 11.2 mm / 13.1 deg from the truth and scored
        1.16 once by ``drr``, below every screened candidate, was refined to 2.8 mm /
        3.6 deg and 2.95, where the best of the others reached 2.01, 40 mm off).

    Returns
    -------
    best : Candidate
    refined : list of Candidate
        Every refined finalist, best first.
    """
    prepared = registrar.prepare(images, frame=frame)
    chosen = finalists(ranked, group, max(count, screen))
    if len(chosen) > count:
        chosen = _best_by_one_drr_score(registrar, prepared, group, chosen, count)
    chosen = list(chosen) + list(always)
    refined = sorted((refine_with_drr(registrar, prepared, group, c, step_mm=step_mm,
                                      max_evaluations=max_evaluations)
                      for c in chosen), key=lambda c: -c.score)
    return refined[0], refined


def screen_scan(registrar: Any, images: Any, group: BoneGroup, scanned: Sequence[Candidate],
                *, count: int, keep: int, frame: int | None = None) -> list[Candidate]:
    """Score the scan's ``count`` best distinct poses once by ``drr``; return the ``keep`` best.

    The scan's shift maps rank by the path-length template's edges, which a partial
    volume's cut end and a hand's many edges mislead (the Autoscoper wrist); ``drr`` scores
    the bone's CT and is cheap once (about 0.03 s a pose on that frame), so the scan's own
    list is screened by it before the refinements (``[init] drr_scan``).

    Parameters
    ----------
    registrar : FrameRegistrar
        ``similarity = "drr"``; its bones are the group's.
    images : mapping of str to (H, W) array
        The raw frame.
    group : BoneGroup
    scanned : sequence of Candidate
        The scan's poses (any order).
    count : int
        Distinct poses scored (the best by their scan score, no two within 5 mm / 10 deg).
    keep : int
        How many of them are returned, best ``drr`` score first (the scan's score kept).
    frame : int, optional
        Frame index (the registrar caches the prepared frame under it).

    Returns
    -------
    list of Candidate
    """
    if count <= 0 or keep <= 0 or not scanned:
        return []
    prepared = registrar.prepare(images, frame=frame)
    chosen = finalists(sorted(scanned, key=lambda c: -c.score), group, count)
    return _best_by_one_drr_score(registrar, prepared, group, chosen, keep)


def _best_by_one_drr_score(registrar: Any, prepared: Any, group: BoneGroup,
                           chosen: Sequence[Candidate], keep: int) -> list[Candidate]:
    """Return the ``keep`` of ``chosen`` that ``drr`` scores best, each scored once as it is.

    With no evaluations the refinement only scores the candidate (its step is unused); the
    candidates are returned unchanged (their own scores kept), best ``drr`` score first,
    ties in ``chosen``'s order.
    """
    scored = [(refine_with_drr(registrar, prepared, group, c, step_mm=1.0,
                               max_evaluations=0).score, i) for i, c in enumerate(chosen)]
    return [chosen[i] for _, i in sorted(scored, key=lambda t: -t[0])[:keep]]
