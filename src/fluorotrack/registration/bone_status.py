"""Per-bone status of a registered frame: a verdict a user can trust.

For each bone, from the similarity at the initial poses and at the result (the same term,
the same fixed regions of interest; the ``drr`` term with the neighbours at the poses being
scored):

- ``lost``: a camera term at the result is below ``lost_score`` (the bone's model no longer
  correlates with that view: the solve lost it, or its view does not show it);
- ``disagree`` (the ``drr`` similarity): some view on its own would put the bone elsewhere:
  the bone's DRR shifted in that image by more than ``agree_mm`` (at the bone) scores
  higher there by more than ``agree_gain`` (:meth:`.drr_similarity.DrrSimilarity.
  preferred_shifts`). At a right pose every view's term peaks at it; a pose the views do not
  agree on (one view pulled by a wrong structure, a tilt one view sees and the other does
  not, a solve that stopped short) is a compromise that some view would leave;
- ``worse``: the bone's image similarity ``S_i`` ends more than ``drop_tolerance`` below
  where it started (the penalty or a neighbour pushed it off its image);
- ``unconverged``: the optimiser's finest step stopped on its iteration limit;
- ``ok``: none of the above.

The first rule that applies wins, in that order. A frame is ``ok`` only when every bone is.
"""

from __future__ import annotations

from collections.abc import Mapping

#: Statuses in order of precedence.
BONE_STATUSES = ("lost", "disagree", "worse", "unconverged", "ok")


def bone_status(
    initial_score: float,
    final_score: float,
    camera_scores: Mapping[str, float],
    *,
    converged: bool,
    lost_score: float,
    drop_tolerance: float,
    shifts: Mapping[str, tuple[float, float]] | None = None,
    agree_mm: float = float("inf"),
    agree_gain: float = 0.0,
) -> str:
    """Return one bone's status (module docstring).

    Parameters
    ----------
    initial_score, final_score : float
        ``S_i`` at the initial poses and at the result.
    camera_scores : mapping of str to float
        Per-camera terms at the result.
    converged : bool
        The optimiser converged at its finest step.
    lost_score : float
        Lowest acceptable camera term.
    drop_tolerance : float
        Allowed decrease of ``S_i``.
    shifts : mapping of str to (float, float), optional
        Per camera, the length (mm at the bone) of the image shift its term prefers and the
        gain of that shift; None: not measured.
    agree_mm, agree_gain : float, optional
        A preferred shift longer than ``agree_mm`` with a gain above ``agree_gain`` makes
        the bone ``disagree``.

    Returns
    -------
    str
        One of :data:`BONE_STATUSES`.
    """
    if not camera_scores or min(camera_scores.values()) < lost_score:
        return "lost"
    if shifts and any(length > agree_mm and gain > agree_gain
                      for length, gain in shifts.values()):
        return "disagree"
    if final_score < initial_score - drop_tolerance:
        return "worse"
    if not converged:
        return "unconverged"
    return "ok"
