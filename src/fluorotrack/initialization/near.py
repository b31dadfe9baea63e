"""The group search near known poses: large motion between two tracked frames.

The global search (:mod:`.find`) looks for a bone group anywhere in the views, in a cone of
orientations about a reference. Tracking knows more: the bones' poses in the last good
frame and how far they moved per frame. :func:`search_near` runs the same stages
(:func:`~.search.scan_orientations` on coarse views, Nelder-Mead refinement of the group
at the coarse and the fine scale, then of each bone, :func:`~.search.refine_bones`) with

- the group's arrangement taken from the given poses (their relative poses: the bones move
  together, the joints turn a little between two frames),
- the cone of orientations ``cone_deg`` about the given orientation,
- the shift search limited to group centres within ``radius_mm`` of the given centre
  (vertebrae look alike: unbounded, frame 2 of ``spine4-fast`` at binning 8 found the
  column one vertebra along, 25-41 mm off).

Deterministic (the orientation sample, the peaks and Nelder-Mead are), so a resumed
tracking run computes the same poses.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fluorotrack.initialization.coarse import coarse_views
from fluorotrack.initialization.search import (
    BoneGroup,
    InitOptions,
    refine_bones,
    refine_candidate,
    scan_orientations,
)

#: Search settings of :func:`search_near` beside its range: no ``drr`` stages (tracking's
#: registration uses the path length), the 1000-sample orientation sphere (a 15 deg cone
#: keeps its reference and a few; the local sampling about the best scan poses does the rest).
NEAR_OPTIONS = InitOptions(rotation_samples=1000, drr_candidates=0, drr_scan=0)


@dataclass(frozen=True)
class NearResult:
    """What :func:`search_near` found.

    Attributes
    ----------
    poses : dict of str to (4, 4) ndarray
        Each bone's ``tf_world_bone`` after its own refinement.
    score : float
        The group's fine-scale score (sum over views of the gradient correlation).
    record : dict
        Orientations scanned, scores per stage, the group centre's move (mm), seconds.
    """

    poses: dict[str, np.ndarray]
    score: float
    record: dict[str, Any]


def search_near(registrar: Any, images: Mapping[str, np.ndarray],
                poses: Mapping[str, np.ndarray], *, radius_mm: float, cone_deg: float,
                options: InitOptions | None = None) -> NearResult:
    """Find a bone group near known poses (see the module's text).

    Parameters
    ----------
    registrar : FrameRegistrar
        Its cameras and bones (every bone of ``poses`` must be one of them).
    images : mapping of str to (H, W) array
        The frame's raw image per camera.
    poses : mapping of str to (4, 4) array
        ``tf_world_bone`` of every bone of the group where it was last seen; their
        relative poses are the group's arrangement.
    radius_mm : float
        The group's centre is searched within this distance of its centre at ``poses``.
    cone_deg : float
        Largest turn of the group from its orientation at ``poses``.
    options : InitOptions, optional
        Default :data:`NEAR_OPTIONS`; its ``orientation_deg`` is replaced by ``cone_deg``.

    Returns
    -------
    NearResult
    """
    t0 = time.perf_counter()
    opts = replace(options or NEAR_OPTIONS, orientation_deg=float(min(max(cone_deg, 0.0), 180.0)))
    names = list(poses)
    group = BoneGroup(names, [registrar.bones[n] for n in names],
                      [np.asarray(poses[n], dtype=np.float64) for n in names])
    reference = np.eye(4)
    centre = group.centre_world(reference)
    radius = float(radius_mm)

    def allowed(points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.atleast_2d(points) - centre, axis=-1) <= radius

    cameras = registrar.cameras
    coarse = coarse_views(registrar, images, cameras, centre, opts.coarse_mm,
                          mask_mm=opts.mask_mm, group_radius_mm=group.radius)
    scan = scan_orientations(coarse, group, reference, opts, None, allowed)
    if not scan.candidates:
        return NearResult({n: group.rest[i] for i, n in enumerate(names)}, float("nan"),
                          {"reason": "no group pose within the range projects into the views",
                           "seconds": time.perf_counter() - t0})
    refined = sorted((refine_candidate(coarse, group, c, 2.0 * opts.coarse_mm, opts)
                      for c in scan.candidates), key=lambda c: -c.score)
    fine = coarse_views(registrar, images, cameras,
                        group.centre_world(refined[0].tf_world_group), opts.fine_mm,
                        mask_mm=opts.mask_mm, group_radius_mm=group.radius)
    finals = sorted((refine_candidate(fine, group, c, 2.0 * opts.fine_mm, opts)
                     for c in refined[: opts.fine_candidates]), key=lambda c: -c.score)
    best = finals[0]
    bones = refine_bones(fine, group, best.tf_world_group, 2.0 * opts.fine_mm, opts)
    moved = float(np.linalg.norm(group.centre_world(best.tf_world_group) - centre))
    record = {"orientations_scanned": int(scan.orientations),
              "candidates_kept": len(scan.candidates), "score": float(best.score),
              "moved_mm": moved, "seconds": time.perf_counter() - t0}
    return NearResult(dict(zip(names, bones, strict=True)), float(best.score), record)
