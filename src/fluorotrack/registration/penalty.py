"""Penalty terms between pairs of bones (Eq. 2 of Ito et al. 2015).

A pair penalty returns a non-negative cost in mm for two bones at two poses; the
objective subtracts ``mu`` times it. :class:`PenetrationPenalty` is the paper's
penetration depth ``D_ij``, computed from each bone's signed distance field (see
:mod:`fluorotrack.models.sdf` for the definition: the deepest vertex of either mesh inside
the other, both directions, 0 when none or when the bounding spheres are apart).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.registration.model_cache import cached_bone_sdf


class PairPenalty(Protocol):
    """What the optimiser needs from a pair penalty."""

    def depth(
        self, bone_a: BoneModel, tf_a: np.ndarray, bone_b: BoneModel, tf_b: np.ndarray
    ) -> float:
        """Non-negative cost (mm) of the pair at the given poses."""
        ...


class PenetrationPenalty:
    """Penetration depth ``D_ij`` (mm) from signed distance fields.

    Parameters
    ----------
    sdf_spacing : float, optional
        Grid spacing (mm) of the signed distance fields computed on first use and cached
        in ``BoneModel.extra["sdf"]``.
    tolerance : float, optional
        Penetration (mm) allowed without cost: the penalty is ``max(0, D - tolerance)``.
        0 (default) is the paper's ``D_ij``; a tolerance absorbs the small overlaps of
        segmented meshes that touch in the true pose.
    """

    def __init__(self, sdf_spacing: float = 0.5, tolerance: float = 0.0) -> None:
        self.sdf_spacing = float(sdf_spacing)
        self.tolerance = float(tolerance)
        self.reference: dict[tuple[int, int], float] = {}

    def set_reference(self, bones: list[BoneModel]) -> dict[tuple[str, str], float]:
        """Measure every pair's depth in the CT arrangement and forgive it from now on.

        In the CT the meshes were segmented from, every bone sits at the identity pose;
        segmented meshes of touching bones overlap there by what the segmentation left.
        After this call :meth:`depth` is ``max(0, D - D_CT - tolerance)``.

        Parameters
        ----------
        bones : list of BoneModel
            All bones (meshes in the CT's coordinates).

        Returns
        -------
        dict of (str, str) to float
            ``D_CT`` (mm) of every pair that overlaps there.
        """
        eye = np.eye(4)
        out = {}
        for a, bone_a in enumerate(bones):
            for bone_b in bones[a + 1:]:
                d = penetration_depth(bone_a, eye, bone_b, eye)
                key = (id(bone_a), id(bone_b))
                self.reference[key] = self.reference[key[::-1]] = d
                if d > 0:
                    out[(bone_a.name, bone_b.name)] = d
        return out

    def prepare(self, bones: list[BoneModel]) -> None:
        """Compute (or reuse, :mod:`.model_cache`) the signed distance field of every bone."""
        for bone in bones:
            cached_bone_sdf(bone, self.sdf_spacing)

    def depth(
        self, bone_a: BoneModel, tf_a: np.ndarray, bone_b: BoneModel, tf_b: np.ndarray
    ) -> float:
        """Return the penetration depth of the pair beyond the tolerance, mm."""
        depth = penetration_depth(bone_a, tf_a, bone_b, tf_b)
        reference = self.reference.get((id(bone_a), id(bone_b)), 0.0)
        return max(0.0, depth - reference - self.tolerance)
