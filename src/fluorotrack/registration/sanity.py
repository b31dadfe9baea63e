"""Geometry sanity before solving: whether the cameras can measure the bones at their poses.

Image similarity alone cannot tell a measurable set-up from one that is not: two cameras
with the same viewpoint give no depth, a source inside a bone sees nothing sensible, and a
bone that projects outside every image scores 0 whatever its pose, so the optimiser stops
at once and calls it converged. :func:`check_geometry` finds these cases from the
cameras, the bone models and the poses, before any image is looked at:

- ``rays``: the rays from the X-ray sources to a bone's centre meet at less than
  ``min_ray_angle_deg`` (or more than 180 minus it) for every pair of cameras, so the bone's
  position along them is not measurable. Fatal. (Not judged for a bone outside every view.)
- ``source``: a camera's source lies inside a bone, or within ``min_source_gap_mm`` of its
  surface (its bounding sphere around the centroid). Fatal.
- ``outside``: no vertex of a bone projects into a camera's image in front of its source.
  Outside every view the bone cannot be registered (fatal for that bone); outside one view
  its pose rests on the others alone (flagged).

Fatal problems make a caller refuse; others flag a result (never ``ok``). A registration
whose final similarity fell far below its start is the ``worse`` rule of
:mod:`.bone_status` (one rule, not two).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.models.bone import BoneModel

#: At most this many vertices of a bone are projected to judge whether it is in a view.
MAX_VERTICES = 400


@dataclass(frozen=True)
class SanityRules:
    """Thresholds of the geometry checks (see the module docstring).

    Attributes
    ----------
    min_ray_angle_deg : float
        Smallest angle between two cameras' rays at a bone for its depth to be measurable.
    min_source_gap_mm : float
        Smallest distance from a source to a bone's bounding sphere.
    """

    min_ray_angle_deg: float = 10.0
    min_source_gap_mm: float = 50.0


@dataclass(frozen=True)
class GeometryProblem:
    """One finding of :func:`check_geometry`.

    Attributes
    ----------
    kind : str
        ``"rays"``, ``"source"`` or ``"outside"``.
    bone : str
        The bone concerned.
    reason : str
        One line for the user.
    fatal : bool
        The bone cannot be measured at all (a caller refuses); else the result is flagged.
    """

    kind: str
    bone: str
    reason: str
    fatal: bool


def _posed(bone: BoneModel, tf: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Return the posed centre, up to :data:`MAX_VERTICES` posed vertices, and the radius."""
    vertices = bone.vertices
    if len(vertices) > MAX_VERTICES:
        vertices = vertices[np.linspace(0, len(vertices) - 1, MAX_VERTICES).astype(int)]
    R, t = tf[:3, :3], tf[:3, 3]
    centre = R @ bone.centroid + t
    radius = float(np.max(np.linalg.norm(bone.vertices - bone.centroid, axis=1)))
    return centre, vertices @ R.T + t, radius


def visible_fraction(camera: Camera, points: np.ndarray) -> float:
    """Return the fraction of ``points`` that project into ``camera``'s image, in front."""
    P = np.asarray(camera.P, dtype=np.float64)
    h = points @ P[:, :3].T + P[:, 3]
    w = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = h[:, 0] / w, h[:, 1] / w
    inside = (w > 0) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    return float(np.count_nonzero(inside)) / max(len(points), 1)


def ray_angle_deg(a: Camera, b: Camera, point: np.ndarray) -> float:
    """Return the angle (degrees, 0-180) between the rays of two cameras through ``point``."""
    da = point - np.asarray(a.source_position)
    db = point - np.asarray(b.source_position)
    cos = float(da @ db / max(np.linalg.norm(da) * np.linalg.norm(db), 1e-300))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def check_geometry(
    cameras: Mapping[str, Camera],
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, np.ndarray],
    *,
    rules: SanityRules | None = None,
    when: str = "",
) -> list[GeometryProblem]:
    """Check that the cameras can measure each posed bone (see the module docstring).

    Parameters
    ----------
    cameras : mapping of str to Camera
        The calibrated views.
    bones : mapping of str to BoneModel
        Bone models.
    poses : mapping of str to (4, 4) array
        ``tf_world_bone`` of the bones to check (bones without a pose are skipped).
    rules : SanityRules, optional
        Thresholds.
    when : str
        Appended to every reason, e.g. ``"at the initial pose of frame 3"``.

    Returns
    -------
    list of GeometryProblem
        Empty when everything is measurable.
    """
    rules = rules or SanityRules()
    suffix = f" {when}" if when else ""
    problems: list[GeometryProblem] = []
    names = list(cameras)
    for bone_name, tf in poses.items():
        if bone_name not in bones:
            continue
        centre, vertices, radius = _posed(bones[bone_name], np.asarray(tf, dtype=np.float64))
        for cam_name in names:
            gap = float(np.linalg.norm(np.asarray(cameras[cam_name].source_position) - centre))
            gap -= radius
            if gap < rules.min_source_gap_mm:
                where = "inside" if gap < 0 else f"{gap:.0f} mm from"
                problems.append(GeometryProblem(
                    "source", bone_name,
                    f"the X-ray source of camera {cam_name} is {where} bone {bone_name}'s "
                    f"bounding sphere (need {rules.min_source_gap_mm:g} mm){suffix}", True))
        outside = [c for c in names if visible_fraction(cameras[c], vertices) == 0.0]
        if outside:
            every = len(outside) == len(names)
            which = "every view" if every else "view " + ", ".join(outside)
            problems.append(GeometryProblem(
                "outside", bone_name,
                f"bone {bone_name} projects outside {which} (no part of it in the image)"
                f"{suffix}", every))
        if len(names) >= 2 and len(outside) < len(names):  # seen somewhere: is depth measurable?
            angles = {(a, b): ray_angle_deg(cameras[a], cameras[b], centre)
                      for a, b in itertools.combinations(names, 2)}
            best = max(min(x, 180.0 - x) for x in angles.values())
            if best < rules.min_ray_angle_deg:
                pair = " and ".join(max(angles, key=lambda k: min(angles[k], 180 - angles[k])))
                problems.append(GeometryProblem(
                    "rays", bone_name,
                    f"cameras {pair} see bone {bone_name} along nearly parallel rays "
                    f"({best:.1f} deg apart, need {rules.min_ray_angle_deg:g}): no second "
                    f"viewpoint to measure its depth{suffix}", True))
    return problems


def fatal_message(problems: Sequence[GeometryProblem]) -> str | None:
    """Return one line joining the fatal problems' reasons (None when there is none)."""
    reasons = list(dict.fromkeys(p.reason for p in problems if p.fatal))
    return "; ".join(reasons) if reasons else None


def refuse_unmeasurable(problems: Sequence[GeometryProblem]) -> None:
    """Raise :class:`~fluorotrack.errors.InputError` for fatal ray and source problems.

    These come from the cameras' set-up (or a pose no camera can see sensibly), not from
    one frame's images, so no registration is tried. A bone outside every view is left to
    the result's flags (a tracking run marks it failed in that frame and goes on).
    """
    from fluorotrack.errors import InputError

    message = fatal_message([p for p in problems if p.kind in ("rays", "source")])
    if message:
        raise InputError(f"camera geometry: {message}")


def result_problems(
    before: Sequence[GeometryProblem],
    cameras: Mapping[str, Camera],
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, np.ndarray],
    *,
    frame: int = 0,
    rules: SanityRules | None = None,
) -> tuple[dict[str, list[str]], list[str]]:
    """Return the flags of a registration result and its unmeasurable bones.

    Parameters
    ----------
    before : sequence of GeometryProblem
        :func:`check_geometry` at the initial poses.
    cameras, bones : mappings
        As for :func:`check_geometry`.
    poses : mapping of str to (4, 4) array
        The registered poses.
    frame : int
        Frame index, named in the reasons.
    rules : SanityRules, optional
        Thresholds.

    Returns
    -------
    problems : dict of str to list of str
        Per flagged bone, its reasons.
    unmeasurable : list of str
        Bones outside every view (at the start or at the result): no pose can be trusted.
    """
    after = check_geometry(cameras, bones, poses, rules=rules,
                           when=f"at the result of frame {frame}")
    problems: dict[str, list[str]] = {}
    unmeasurable: list[str] = []
    for p in [*before, *after]:
        if p.kind == "outside":
            problems.setdefault(p.bone, []).append(p.reason)
            if p.fatal and p.bone not in unmeasurable:
                unmeasurable.append(p.bone)
    return problems, unmeasurable
