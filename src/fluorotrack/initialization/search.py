"""Global search of a rigid bone group's 6-DOF pose on coarse images of all views.

The bones of one CT keep their arrangement at rest: bone ``i`` sits at ``G @ rest_i`` for one
unknown group pose ``G`` (``rest_i`` = identity when the meshes are in the CT's coordinates,
or the trial's ``initial_pose``). The search (docs/initialization.md):

1. Orientations: a super-Fibonacci sample of SO(3) (Alexa 2022, uniform, deterministic),
   ``rotation_samples`` over the whole sphere, kept where the rotation from the reference
   orientation is at most ``orientation_deg``; the reference itself is always included.
2. For each orientation the group is rendered (summed path length) at the reference
   position in every coarse view, and its gradient correlation with the view is computed
   at every 2-D shift (:func:`~.coarse.shift_map`). The ``peaks`` best shifts of each of
   the first two views are back-projected and each ray searched for the 3-D position of the
   group's centre whose re-projected shifts score best summed over all views (depth changes
   of the magnification are ignored at this stage).
3. The best ``candidates`` distinct poses are refined by Nelder-Mead on the 6 group
   parameters at the coarse scale, the best ``fine_candidates`` again at ``fine_mm``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.initialization.coarse import (
    CoarseView,
    group_roi,
    render_group,
    shift_map,
    view_score,
)
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.meshing import decimate
from fluorotrack.registration.contours import project


@dataclass
class InitOptions:
    """Settings of the search (the ``[init]`` table of trial.toml).

    Attributes
    ----------
    orientation_deg : float
        Largest rotation of the group from the reference orientation that is searched
        (180: the whole sphere). The reference is the orientation of the given poses
        (``--initial``, a start) when there are any, else the rest arrangement itself
        (identity: the bones as they lie in the CT).
    rotation_samples : int
        Super-Fibonacci orientations over the whole sphere (the cone keeps its share).
    coarse_mm, fine_mm : float
        Pixel size at the group's centre of the search's coarse and refinement images, mm.
    peaks : int
        Best 2-D shifts per view paired to 3-D positions, per orientation.
    positions : int
        Best 3-D positions kept per orientation (5 mm apart).
    candidates : int
        Distinct poses refined at the coarse scale.
    per_position : int
        Of those, at most this many (orientations 15 deg apart) with centres within 10 mm
        of each other: one place of the image matched at many orientations would otherwise
        fill the list (on spine4-static-real the column moved about 100 mm, at a dozen
        orientations, filled it and the truth's place was never refined).
    fine_candidates : int
        Of those, refined again at ``fine_mm``.
    max_evaluations : int
        Nelder-Mead evaluations per refinement.
    mask_mm : float
        The subject's outline (where the views show air around it) is eroded by this much
        and image gradients outside are ignored, so that the skin edge is not taken for a
        bone's (:func:`~.coarse.body_mask`); negative: no mask.
    drr_candidates : int
        Where the registration uses ``drr`` (every bone has a CT volume): this many best
        distinct finalists are refined again on the group's 6 parameters against the
        ``drr`` similarity (coarse level) and the best there is chosen
        (:mod:`~.drr_choice`); 0: the path-length score alone chooses.
    drr_evaluations : int
        Nelder-Mead evaluations of each of those refinements.
    drr_screen : int
        Where ``drr`` is used: this many best distinct candidates of the path-length stages
        are scored once by ``drr`` (no refinement) and the ``drr_candidates`` best of them
        refined; at most ``drr_candidates``: the path-length order alone picks them.
    local_seeds : int
        After the scan, the orientations of this many best scan candidates (5 deg apart)
        are sampled again around them (:func:`local_orientations`); 0: no local sampling.
    local_step_deg : float
        Spacing of that local sampling: the 26 neighbours of each seed on a grid of
        rotation vectors this far apart, then the 26 of the best at half the spacing.
    drr_scan : int
        Where ``drr`` is used: this many best distinct poses of the scan itself (by its
        path-length score, no two within 5 mm and 10 deg) are scored once by ``drr``, and
        the ``candidates`` best of them join the ``drr`` choice (3b) as they are, beside
        its ``drr_screen`` (:func:`~.drr_choice.screen_scan`); 0: none. On the
        Autoscoper wrist's frame 0 the radius's true place scored 0.55 in the scan, below
        a dozen wrong places (0.59-0.69), but 0.75 by ``drr`` against 0.23-0.48 for those.
    limb_axis : bool
        The group's long axis lies along a limb that runs out of the image intensifier's
        field (:mod:`~.limb`): the orientations searched are those of the whole sample
        (``rotation_samples``) whose long axis is within ``orientation_deg`` of the limb's
        axis found in the views, either way along it, any roll about it; the shift search
        starts on that axis. False: the cone about the reference orientation.
    limb_tube : float
        With ``limb_axis``: the shift search keeps the group's centres within this many
        times the limb's half-width of its axis (:meth:`~.limb.LimbAxis.inside`).
    arrangement : str
        ``"meshes"``: the meshes are in one CT's coordinates (rest poses identity);
        ``"initial"``: the trial's ``initial_pose`` of every bone gives the arrangement;
        ``"separate"``: no common frame (e.g. one partial CT volume per bone): each bone
        is searched alone.
    tries : list of dict
        Further setting sets (tables of the keys above but ``arrangement``) overriding this
        table's, each one more search of the frame after the table's own; each searched part
        (the group, or each bone when ``"separate"``) takes the try whose registration scores
        its bones highest (:func:`~.find.search_tries`). Empty (the default): one search.
    """

    orientation_deg: float = 180.0
    rotation_samples: int = 1000
    coarse_mm: float = 1.0
    fine_mm: float = 0.5
    peaks: int = 8
    positions: int = 3
    candidates: int = 12
    per_position: int = 2
    fine_candidates: int = 3
    max_evaluations: int = 300
    mask_mm: float = 8.0
    drr_candidates: int = 3
    drr_evaluations: int = 150
    drr_screen: int = 12
    local_seeds: int = 4
    local_step_deg: float = 4.0
    drr_scan: int = 0
    limb_axis: bool = False
    limb_tube: float = 1.25
    arrangement: str = "meshes"
    tries: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not 0 <= self.orientation_deg <= 180:
            raise ValueError(f"orientation_deg: {self.orientation_deg} is not in 0..180")
        if self.arrangement not in ("meshes", "initial", "separate"):
            raise ValueError(f"arrangement: {self.arrangement!r} is not 'meshes', 'initial' "
                             "or 'separate'")
        for name in ("rotation_samples", "peaks", "positions", "candidates", "fine_candidates",
                     "max_evaluations", "per_position"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: must be at least 1")
            setattr(self, name, int(getattr(self, name)))
        for name in ("drr_candidates", "drr_evaluations", "drr_screen", "local_seeds",
                     "drr_scan"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name}: must be 0 or more")
            setattr(self, name, int(getattr(self, name)))
        for name in ("coarse_mm", "fine_mm"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name}: must be positive")
        if not float(self.local_step_deg) > 0:
            raise ValueError("local_step_deg: must be positive")
        if (not isinstance(self.limb_tube, (int, float)) or isinstance(self.limb_tube, bool)
                or not self.limb_tube > 0):
            raise ValueError(f"limb_tube: {self.limb_tube!r} is not a positive number")
        if not isinstance(self.limb_axis, bool):
            raise ValueError(f"limb_axis: {self.limb_axis!r} is not true or false")
        self._check_tries()

    def _check_tries(self) -> None:
        """Validate ``tries``: a list of non-empty tables of the other settings."""
        if not isinstance(self.tries, (list, tuple)) or not all(
                isinstance(t, Mapping) for t in self.tries):
            raise ValueError(f"tries: {self.tries!r} is not a list of tables of [init] settings")
        self.tries = [dict(t) for t in self.tries]
        allowed = {f.name for f in fields(self)} - {"tries", "arrangement"}
        for i, table in enumerate(self.tries):
            if not table:
                raise ValueError(f"tries[{i}]: an empty table repeats the [init] settings")
            bad = sorted(set(table) - allowed)
            if bad:
                raise ValueError(f"tries[{i}]: key(s) {', '.join(bad)} cannot be tried; "
                                 f"known: {', '.join(sorted(allowed))}")
            try:
                self._with(table)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"tries[{i}]: {exc}") from None

    def _with(self, table: Mapping[str, Any]) -> InitOptions:
        own = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "tries"}
        return type(self)(**{**own, **dict(table)})

    def settings_tried(self) -> list[tuple[dict[str, Any], InitOptions]]:
        """Return each try's overrides and options: this table's own first, then ``tries``."""
        return [({}, self._with({}))] + [(dict(t), self._with(t)) for t in self.tries]

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any] | None, *, source: str = "[init]"
                     ) -> InitOptions:
        """Options from a trial's ``[init]`` table (unknown keys and bad values: InputError)."""
        table = dict(table or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise InputError(f"{source}: unknown key(s) {', '.join(unknown)}; known: "
                             f"{', '.join(sorted(known))}")
        try:
            return cls(**table)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{source}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """Plain values, for the record."""
        return {f.name: (list(map(dict, self.tries)) if f.name == "tries"
                         else getattr(self, f.name)) for f in fields(self)}


@dataclass(eq=False)
class BoneGroup:
    """Bones that move as one rigid body for the search.

    Attributes
    ----------
    names : list of str
        Bone names.
    bones : list of BoneModel
        Their models.
    rest : list of (4, 4) ndarray
        ``tf_group_bone``: each bone's pose in the group's frame.
    search_faces : int
        Faces of the decimated copies (``search_bones``) the coarse images are rendered
        from (:func:`fluorotrack.models.meshing.decimate`); a coarse pixel is 1-2 mm, so
        finer meshes only cost time.
    """

    names: list[str]
    bones: list[BoneModel]
    rest: list[np.ndarray]
    search_faces: int = 1500
    centre: np.ndarray = field(init=False)
    radius: float = field(init=False)
    search_bones: list[BoneModel] = field(init=False)

    def __post_init__(self) -> None:
        self.search_bones = []
        for bone in self.bones:
            v, f = bone.vertices, bone.faces
            if len(f) > self.search_faces:
                v, f = decimate(v, f, self.search_faces)
            self.search_bones.append(BoneModel(name=bone.name, vertices=v, faces=f,
                                               tf_model_anat=bone.tf_model_anat))
        pts = np.concatenate([b.vertices @ r[:3, :3].T + r[:3, 3]
                              for b, r in zip(self.bones, self.rest, strict=True)])
        self.centre = pts.mean(axis=0)
        self.radius = max(float(np.sqrt(((pts - self.centre) ** 2).sum(axis=1).mean())), 1.0)

    def poses(self, tf_world_group: np.ndarray) -> list[np.ndarray]:
        """``tf_world_bone`` of every bone for a group pose."""
        return [compose(tf_world_group, r) for r in self.rest]

    def centre_world(self, tf_world_group: np.ndarray) -> np.ndarray:
        """Return the group's centre in world mm."""
        return tf_world_group[:3, :3] @ self.centre + tf_world_group[:3, 3]


@dataclass
class Candidate:
    """A group pose and its score (sum over views of the gradient correlation)."""

    tf_world_group: np.ndarray
    score: float
    scale_mm: float
    evaluations: int = 0


def super_fibonacci(n: int) -> Rotation:
    """``n`` rotations spread uniformly over SO(3) (super-Fibonacci spiral, Alexa 2022)."""
    i = np.arange(n) + 0.5
    s = i / n
    r, big_r = np.sqrt(s), np.sqrt(1.0 - s)
    alpha = 2.0 * np.pi * i / np.sqrt(2.0)
    beta = 2.0 * np.pi * i / 1.533751168755204288118041
    quat = np.stack([r * np.sin(alpha), r * np.cos(alpha), big_r * np.sin(beta),
                     big_r * np.cos(beta)], axis=1)
    return Rotation.from_quat(quat)


def orientation_samples(options: InitOptions) -> np.ndarray:
    """Rotations (K, 3, 3) relative to the reference: identity first, then the cone's share."""
    rot = super_fibonacci(options.rotation_samples)
    keep = np.degrees(rot.magnitude()) <= options.orientation_deg + 1e-9
    mats = rot[keep].as_matrix() if np.any(keep) else np.zeros((0, 3, 3))
    return np.concatenate([np.eye(3)[None], mats])


def _group_pose(rotation: np.ndarray, group: BoneGroup, centre_world: np.ndarray) -> np.ndarray:
    tf = np.eye(4)
    tf[:3, :3] = rotation
    tf[:3, 3] = centre_world - rotation @ group.centre
    return tf


#: Group centres the shift search may return: ``allowed(points (N, 3)) -> (N,) bool``.
Region = Callable[[np.ndarray], np.ndarray]

#: Depths searched along a peak's ray either side of the reference centre, mm.
RAY_HALF_LENGTH_MM = 150.0


def _ray_points(view: CoarseView, uv: np.ndarray, near: np.ndarray, step_mm: float
                ) -> np.ndarray:
    """Points (R, T, 3) along the rays through pixels ``uv`` (R, 2) of ``view``.

    Each ray is sampled every ``step_mm`` within :data:`RAY_HALF_LENGTH_MM` of its point
    nearest to ``near`` (the reference centre).
    """
    M = view.P[:, :3]
    d = np.linalg.solve(M, np.c_[uv, np.ones(len(uv))].T).T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t0 = (near - view.source) @ d.T
    t = np.arange(-RAY_HALF_LENGTH_MM, RAY_HALF_LENGTH_MM + 1e-9, step_mm)
    return view.source + (t0[:, None] + t[None, :])[..., None] * d[:, None, :]


def _px_per_mm(view: CoarseView, point: np.ndarray) -> float:
    """Coarse pixels per mm at a world point (across the view's ray through it)."""
    axis = point - view.source
    axis /= np.linalg.norm(axis)
    across = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    uv = project(view.P, np.stack([point, point + across]))
    return max(float(np.linalg.norm(uv[1] - uv[0])), 1e-9)


def _translate(view_list: Sequence[CoarseView], group: BoneGroup, tf: np.ndarray,
               peaks: int, keep: int, allowed: Region | None = None
               ) -> list[tuple[float, np.ndarray]]:
    """Best 3-D positions of the group (fixed orientation) from the views' shift maps.

    The ``peaks`` best shifts of each of the first two views are back-projected, and each
    ray is searched (every half coarse pixel) for the 3-D centre whose re-projected shifts
    score best summed over all views; pairing the two views' peak lists instead lost the
    true place where it was not among one view's best peaks (spine4-static-real frame 0, the
    column 4 deg from the truth's orientation: the true place scored 0.54, the best pair
    0.45 at 83 mm). Returns up to ``keep`` (score, centre) pairs, best first, at least 5 mm
    apart: a chain of similar bones (vertebrae) also matches one bone further along it, and
    only the finer stages tell the two apart. ``allowed``: only the centres it keeps (a
    limb's tube, :meth:`~.limb.LimbAxis.inside`).
    """
    poses = group.poses(tf)
    centre = group.centre_world(tf)
    maps = []
    for view in view_list:
        roi = group_roi(view, group.search_bones, poses, margin_px=3.0 + 3.0 * view.sigma)
        sm = shift_map(view, render_group(view, group.search_bones, poses, roi), roi)
        if sm is None:
            return []
        maps.append(sm)
    c0 = [project(v.P, centre[None])[0] for v in view_list]
    step = 0.5 / _px_per_mm(view_list[0], centre)
    rays = [_ray_points(view_list[i], c0[i] + maps[i].peaks(peaks, 2), centre, step)
            for i in (0, 1)]
    X = np.concatenate([r.reshape(-1, 3) for r in rays])
    total = np.zeros(len(X))
    for view, sm, c in zip(view_list, maps, c0, strict=True):
        total += sm.at(project(view.P, X) - c)
    if allowed is not None:
        total[~allowed(X)] = -len(view_list)
    out: list[tuple[float, np.ndarray]] = []
    for i in np.argsort(-total):
        if total[i] <= -len(view_list) + 1e-9:
            break
        if all(np.linalg.norm(X[i] - x) > 5.0 for _, x in out):
            out.append((float(total[i]), X[i]))
        if len(out) >= keep:
            break
    return out


def _distinct(a: np.ndarray, b: np.ndarray, group: BoneGroup, *, mm: float, deg: float) -> bool:
    d = np.linalg.norm(group.centre_world(a) - group.centre_world(b))
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return bool(d > mm or math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0)))) > deg)


def _scan(view_list: Sequence[CoarseView], group: BoneGroup, rotations: Sequence[np.ndarray],
          centre: np.ndarray, options: InitOptions, allowed: Region | None = None
          ) -> list[Candidate]:
    """Every rotation (world ``tf_world_group`` orientation) with its best positions."""
    found = []
    for rot in rotations:
        tf = _group_pose(rot, group, centre)
        for score, position in _translate(view_list, group, tf, options.peaks,
                                          options.positions, allowed):
            found.append(Candidate(_group_pose(rot, group, position), score,
                                   scale_mm=options.coarse_mm, evaluations=1))
    return found


def _grid_neighbours(step_deg: float) -> np.ndarray:
    """Return the 26 rotations whose rotation vectors are the non-zero points of a 3^3 grid."""
    g = np.radians(step_deg) * np.array([-1.0, 0.0, 1.0])
    vec = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    vec = vec[np.linalg.norm(vec, axis=1) > 0]
    return Rotation.from_rotvec(vec).as_matrix()


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))


def local_orientations(view_list: Sequence[CoarseView], group: BoneGroup,
                       found: Sequence[Candidate], centre: np.ndarray, options: InitOptions,
                       allowed: Region | None = None) -> tuple[list[Candidate], int]:
    """Sample the orientations around the scan's best candidates again, finer.

    The scan's orientations are about 10 deg apart within a 45 deg cone of 4000 samples; the
    true place wins the shift search only within about 4 deg of the truth's orientation
    (spine4-static-real frame 0: 2 deg off, the truth's place scored best; 6-12 deg off,
    the column placed 80-100 mm along it did), while the wrong places score well over the
    same orientations. So the ``local_seeds`` best candidates (orientations 5 deg apart)
    are each turned to their 26 neighbours on a grid of rotation vectors
    ``local_step_deg`` apart, the translation searched anew at each, and the best of all
    each seed's best new one turned again to its 26 neighbours at half the spacing.
    Returns the candidates found and the number of orientations scanned.
    """
    if options.local_seeds <= 0 or not found:
        return [], 0
    seeds: list[np.ndarray] = []
    for cand in sorted(found, key=lambda c: -c.score):
        rot = cand.tf_world_group[:3, :3]
        if all(_angle_deg(rot, r) > 5.0 for r in seeds):
            seeds.append(rot)
        if len(seeds) >= options.local_seeds:
            break
    out: list[Candidate] = []
    scanned = 0
    step = float(options.local_step_deg)
    for _ in range(2):
        turns = _grid_neighbours(step)
        next_seeds = []
        for seed in seeds:
            new = _scan(view_list, group, [t @ seed for t in turns], centre, options, allowed)
            scanned += len(turns)
            out.extend(new)
            if new:
                next_seeds.append(max(new, key=lambda c: c.score).tf_world_group[:3, :3])
        seeds = next_seeds
        step *= 0.5
    return out, scanned


def _select(found: Sequence[Candidate], group: BoneGroup, options: InitOptions
            ) -> list[Candidate]:
    """Return the best candidates, none within 10 mm / 15 deg, ``per_position`` per place."""
    kept: list[Candidate] = []
    for cand in sorted(found, key=lambda c: -c.score):
        here = group.centre_world(cand.tf_world_group)
        near = [k for k in kept
                if np.linalg.norm(group.centre_world(k.tf_world_group) - here) <= 10.0]
        if len(near) < options.per_position and all(
                _distinct(cand.tf_world_group, k.tf_world_group, group, mm=10.0, deg=15.0)
                for k in near):
            kept.append(cand)
        if len(kept) >= options.candidates:
            break
    return kept


@dataclass
class Scan:
    """What :func:`scan_orientations` found.

    Attributes
    ----------
    candidates : list of Candidate
        The kept candidates, best first (at most ``options.candidates``).
    orientations : int
        Orientations whose translation was searched: the sample's share of the cone plus
        the local orientations around the best (:func:`local_orientations`).
    scanned : list of Candidate
        Every pose the scan scored (all orientations, their best positions), unsorted:
        for a ``drr`` screening of the scan itself (``drr_scan``).
    """

    candidates: list[Candidate]
    orientations: int
    scanned: list[Candidate] = field(default_factory=list)


def scan_orientations(views: Mapping[str, CoarseView], group: BoneGroup,
                      reference: np.ndarray, options: InitOptions,
                      rotations: np.ndarray | None = None, allowed: Region | None = None
                      ) -> Scan:
    """Scan (steps 1-2): sampled orientations with their best positions, best first (distinct).

    Parameters
    ----------
    views : mapping of str to CoarseView
        At least two views at the coarse scale.
    group : BoneGroup
        The bones and their arrangement.
    reference : (4, 4) array
        ``tf_world_group`` whose orientation is the cone's axis and whose centre is where the
        group is rendered before the shift search.
    options : InitOptions
    rotations : (K, 3, 3) array, optional
        World orientations of the group to scan instead of the cone about the reference's
        (the limb's, :func:`~.limb.axis_orientations`).
    allowed : callable, optional
        ``allowed(points (N, 3)) -> (N,) bool``: the group centres the shift search may
        return (the limb's tube); None: any.

    Returns
    -------
    Scan
        Its candidates: at most ``options.candidates``, no two within 10 mm and 15 deg of
        each other and at most ``options.per_position`` with centres within 10 mm; the
        orientations of the sample and those of :func:`local_orientations` around the best
        of them. Its ``orientations``: how many were scanned.
    """
    view_list = list(views.values())
    if len(view_list) < 2:
        raise InputError("init: the search needs at least two camera views")
    centre = group.centre_world(reference)
    if rotations is None:
        rotations = np.array([rot @ reference[:3, :3] for rot in orientation_samples(options)])
    found = _scan(view_list, group, rotations, centre, options, allowed)
    local, local_scanned = local_orientations(view_list, group, found, centre, options,
                                              allowed)
    return Scan(_select(found + local, group, options), len(rotations) + local_scanned,
                found + local)


def group_score(views: Mapping[str, CoarseView], group: BoneGroup, tf: np.ndarray,
                rois: Mapping[str, Any] | None = None) -> float:
    """Sum over views of the group's gradient correlation at ``tf_world_group``."""
    poses = group.poses(tf)
    total = 0.0
    for c, view in views.items():
        roi = rois[c] if rois is not None else group_roi(
            view, group.search_bones, poses, margin_px=3.0 + 3.0 * view.sigma)
        total += view_score(view, group.search_bones, poses, roi)
    return total


def refine_candidate(views: Mapping[str, CoarseView], group: BoneGroup, cand: Candidate,
                     step_mm: float, options: InitOptions) -> Candidate:
    """Nelder-Mead on the group's 6 parameters (rotations in mm of arc at its radius)."""
    tf0 = cand.tf_world_group
    centre = group.centre_world(tf0)
    poses0 = group.poses(tf0)
    rois = {}
    for c, view in views.items():
        base = group_roi(view, group.search_bones, poses0, margin_px=0.0)
        pad = int(np.ceil(0.15 * max(base.width, base.height) + 3.0 + 3.0 * view.sigma))
        rois[c] = type(base)(base.x0 - pad, base.y0 - pad, base.width + 2 * pad,
                             base.height + 2 * pad)

    def pose(x: np.ndarray) -> np.ndarray:
        prm = np.concatenate([x[:3], x[3:] / group.radius])
        return compose(params_to_transform(prm, centre), tf0)

    simplex = np.vstack([np.zeros(6), np.eye(6) * step_mm])
    res = minimize(lambda x: -group_score(views, group, pose(x), rois), np.zeros(6),
                   method="Nelder-Mead",
                   options={"initial_simplex": simplex, "maxfev": options.max_evaluations,
                            "xatol": 0.05 * step_mm, "fatol": 1e-4})
    return Candidate(pose(res.x), -float(res.fun), cand.scale_mm,
                     cand.evaluations + int(res.nfev))


def distinct_alternatives(best: Candidate, others: Sequence[Candidate], group: BoneGroup,
                          ) -> list[Candidate]:
    """Return the candidates whose pose differs from ``best`` by more than 5 mm or 10 deg."""
    return [c for c in others if c is not best
            and _distinct(c.tf_world_group, best.tf_world_group, group, mm=5.0, deg=10.0)]


def refine_bones(views: Mapping[str, CoarseView], group: BoneGroup, tf_world_group: np.ndarray,
                 step_mm: float, options: InitOptions) -> list[np.ndarray]:
    """Each bone refined alone (Nelder-Mead, 6 parameters) from its place in the group pose.

    The group's rest arrangement is only approximately that of the frame (a joint moves a
    little): this stage lets every bone follow its own image before the registration.
    """
    out = []
    for name, bone, tf in zip(group.names, group.search_bones, group.poses(tf_world_group),
                              strict=True):
        single = BoneGroup([name], [bone], [tf], search_faces=max(len(bone.faces), 1))
        cand = refine_candidate(views, single, Candidate(np.eye(4), 0.0, step_mm), step_mm,
                                options)
        out.append(compose(cand.tf_world_group, tf))
    return out
