"""Per-bone status of a registered frame: a verdict a user can trust.

For each bone, from the similarity at the initial poses and at the result (the same term,
the same fixed regions of interest; the ``drr`` term with the neighbours at the poses being
scored):

- ``lost``: a camera term at the result is below ``lost_score`` (the bone's model no longer
  correlates with that view: the solve lost it, or its view does not show it);
- ``worse``: the bone's image similarity ``S_i`` ends more than ``drop_tolerance`` below
  where it started (the penalty or a neighbour pushed it off its image);
- ``unconverged``: the optimiser's finest step stopped on its iteration limit;
- ``ok``: none of the above.

The first rule that applies wins, in that order. A frame is ``ok`` only when every bone is.
"""

from __future__ import annotations

from collections.abc import Mapping

#: Statuses in order of precedence.
BONE_STATUSES = ("lost", "worse", "unconverged", "ok")


def bone_status(
    initial_score: float,
    final_score: float,
    camera_scores: Mapping[str, float],
    *,
    converged: bool,
    lost_score: float,
    drop_tolerance: float,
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

    Returns
    -------
    str
        One of :data:`BONE_STATUSES`.
    """
    if not camera_scores or min(camera_scores.values()) < lost_score:
        return "lost"
    if final_score < initial_score - drop_tolerance:
        return "worse"
    if not converged:
        return "unconverged"
    return "ok"
