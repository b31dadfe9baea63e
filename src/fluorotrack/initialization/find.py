"""Find every bone's pose in one frame without a hand-placed start.

:func:`find_poses` runs the group search (:mod:`~.search`) or starts from picked landmarks
(:func:`pose_from_picks`), then refines every bone with the registration
(:meth:`fluorotrack.registration.solve.FrameRegistrar.register`): after a search, from each
distinct start (the per-bone poses, the group pose alone, the caller's own start), the
highest objective kept (:mod:`~.final_choice`). The result carries each
bone's registration score and a confidence: the margin of the bone's fine-scale score over
the best distinct alternative the search found (docs/initialization.md).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.rigid_fit import fit_rigid
from fluorotrack.geometry.transforms import compose
from fluorotrack.geometry.triangulation import triangulate
from fluorotrack.initialization.coarse import CoarseView, coarse_views, group_roi, view_score
from fluorotrack.initialization.drr_choice import (
    choose_with_drr,
    screen_scan,
    sub_registrar,
    uses_drr,
)
from fluorotrack.initialization.final_choice import distinct_starts, register_best
from fluorotrack.initialization.limb import (
    LimbAxis,
    axis_orientations,
    cut_end,
    limb_axis,
    long_axis,
)
from fluorotrack.initialization.search import (
    BoneGroup,
    Candidate,
    InitOptions,
    distinct_alternatives,
    refine_bones,
    refine_candidate,
    scan_orientations,
    super_fibonacci,
)
from fluorotrack.io.picks import BonePicks


@dataclass
class InitResult:
    """Poses found in one frame.

    Attributes
    ----------
    frame : int
    poses : dict of str to (4, 4) ndarray
        Refined ``tf_world_bone``.
    scores : dict of str to float
        Registration score ``S_i`` of each bone.
    confidence : dict of str to float
        In [0, 1]: 1 - (best distinct alternative's score / the found pose's score) of the
        bone at the fine scale, 1 when the search found no distinct alternative.
    method : str
        ``"search"``, ``"picks"`` or ``"given"`` (every bone had a pose).
    seconds : dict of str to float
        Time of the search stages and of the refinement.
    registration : Any
        The refinement's ``FrameResult``.
    search : dict
        Orientations scanned, candidates, their scores (for frames.jsonl).
    """

    frame: int
    poses: dict[str, np.ndarray]
    scores: dict[str, float]
    confidence: dict[str, float]
    method: str
    seconds: dict[str, float]
    registration: Any
    search: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Plain values for frames.jsonl / --json."""
        return {
            "frame": self.frame, "method": self.method,
            "poses": {n: p.tolist() for n, p in self.poses.items()},
            "scores": self.scores, "confidence": self.confidence, "seconds": self.seconds,
            "search": self.search, "status": getattr(self.registration, "status", None),
        }


def rest_arrangement(names: Sequence[str], initial: Mapping[str, np.ndarray | None],
                     options: InitOptions, *, source: str = "trial") -> list[np.ndarray]:
    """``tf_group_bone`` of every bone: identity (``"meshes"``) or the initial poses."""
    if options.arrangement in ("meshes", "separate"):
        return [np.eye(4) for _ in names]
    missing = [n for n in names if initial.get(n) is None]
    if missing:
        raise InputError(f"{source}: [init] arrangement = 'initial' needs an initial_pose of "
                         f"every bone; {', '.join(missing)} have none")
    return [np.asarray(initial[n], dtype=np.float64) for n in names]


def separate(group: BoneGroup) -> list[BoneGroup]:
    """Return one group per bone (``arrangement = "separate"``: no common CT frame)."""
    return [BoneGroup([n], [group.bones[i]], [group.rest[i]], search_faces=group.search_faces)
            for i, n in enumerate(group.names)]


def group_pose_from(poses: Mapping[str, np.ndarray], group: BoneGroup) -> np.ndarray:
    """Return the group pose that best explains some bones' poses (rigid fit of their vertices)."""
    src, dst = [], []
    for name, bone, rest in zip(group.names, group.bones, group.rest, strict=True):
        if name in poses:
            pts = bone.vertices[:: max(len(bone.vertices) // 200, 1)]
            tf = np.asarray(poses[name], dtype=np.float64)
            src.append(pts @ rest[:3, :3].T + rest[:3, 3])
            dst.append(pts @ tf[:3, :3].T + tf[:3, 3])
    if not src:
        raise ValueError("group_pose_from: no pose of any bone of the group")
    return fit_rigid(np.concatenate(src), np.concatenate(dst)).tf_dst_src


def field_of_view_centre(cameras: Mapping[str, Any]) -> np.ndarray:
    """Return the point nearest to every camera's central ray (where the views' fields overlap)."""
    Ps = [np.asarray(c.P, dtype=np.float64) for c in cameras.values()]
    uv = np.array([[[(c.width - 1) / 2.0, (c.height - 1) / 2.0]] for c in cameras.values()])
    X = triangulate(Ps, uv, refine=False)[0]
    if not np.all(np.isfinite(X)):
        raise InputError("init: the cameras' central rays do not meet (parallel views)")
    return X


def pose_from_picks(picks: BonePicks, cameras: Mapping[str, Any],
                    trapezoids: Mapping[str, np.ndarray | None], *, source: str) -> np.ndarray:
    """``tf_world_bone`` from 3 or more landmarks picked in two or more views.

    Pixels are mapped through each camera's trapezoid homography (raw -> corrected) first,
    triangulated, and the model points rigidly fitted to them.
    """
    seen = picks.seen_in(2)
    if int(seen.sum()) < 3:
        raise InputError(f"{source}: bone {picks.bone} frame {picks.frame}: {int(seen.sum())} "
                         "landmarks seen in two views, a pose needs 3")
    names = [c for c in cameras if c in picks.pixels]
    uv = []
    for c in names:
        px = picks.pixels[c][seen]
        H = trapezoids.get(c)
        if H is not None:
            h = np.c_[px, np.ones(len(px))] @ np.asarray(H, dtype=np.float64).T
            px = h[:, :2] / h[:, 2:3]
        uv.append(px)
    world = triangulate([cameras[c].P for c in names], np.array(uv))
    ok = np.all(np.isfinite(world), axis=1)
    if int(ok.sum()) < 3:
        raise InputError(f"{source}: bone {picks.bone}: fewer than 3 landmarks triangulate")
    return fit_rigid(picks.model_points[seen][ok], world[ok]).tf_dst_src


def _bone_margins(views: Mapping[str, CoarseView], group: BoneGroup, best: Candidate,
                  alternatives: Sequence[Candidate]) -> dict[str, float]:
    out = {}
    best_poses = group.poses(best.tf_world_group)
    alt_poses = [group.poses(a.tf_world_group) for a in alternatives]
    for i, (name, bone) in enumerate(zip(group.names, group.search_bones, strict=True)):
        def score(tf: np.ndarray, bone: Any = bone) -> float:
            return sum(view_score(v, [bone], [tf], group_roi(v, [bone], [tf], 3.0 + 3 * v.sigma))
                       for v in views.values())

        own = score(best_poses[i])
        moved = [p[i] for p in alt_poses
                 if np.linalg.norm(p[i][:3, 3] - best_poses[i][:3, 3]) > 5.0
                 or np.trace(p[i][:3, :3].T @ best_poses[i][:3, :3]) < 1 + 2 * np.cos(0.1745)]
        if own <= 0:
            out[name] = 0.0
        elif not moved:
            out[name] = 1.0
        else:
            out[name] = float(np.clip(1.0 - max(score(p) for p in moved) / own, 0.0, 1.0))
    return out


def _search_start(registrar: Any, images: Mapping[str, np.ndarray], group: BoneGroup,
                  options: InitOptions, reference: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray | None, LimbAxis | None, dict[str, Any]]:
    """Return the search's reference pose, and its orientations where a limb gives them.

    Without a reference the group is put at the views' common centre (on the limb's axis,
    with ``limb_axis``), in its rest orientation. With ``limb_axis`` the orientations are
    those of the whole sample whose long axis lies along the limb's, the group's cut end
    (:func:`~.limb.cut_end`, where it has one) towards the rim; else None (the cone about
    the reference). The last value is the limb's record for frames.jsonl (empty without).
    """
    limb = rotations = None
    record: dict[str, Any] = {}
    if options.limb_axis:
        limb = limb_axis(registrar, images, field_of_view_centre(registrar.cameras))
        pts = np.concatenate([b.vertices @ r[:3, :3].T + r[:3, 3]
                              for b, r in zip(group.bones, group.rest, strict=True)])
        axis = long_axis(pts)
        cut = cut_end(pts, axis)
        rotations = axis_orientations(super_fibonacci(options.rotation_samples).as_matrix(),
                                      axis, limb.direction, options.orientation_deg, cut=cut)
        record = {"limb_axis": {**limb.to_json(), "cut_end": cut}}
        if reference is None:
            reference = np.eye(4)
            reference[:3, 3] = limb.point - group.centre
    if reference is None:
        reference = np.eye(4)
        reference[:3, 3] = field_of_view_centre(registrar.cameras) - group.centre
    return reference, rotations, limb, record


def search_group(registrar: Any, images: Mapping[str, np.ndarray], group: BoneGroup,
                 options: InitOptions, reference: np.ndarray | None = None, *,
                 frame: int | None = None
                 ) -> tuple[Candidate, list[np.ndarray], dict[str, float], dict[str, Any],
                            dict[str, float]]:
    """Run the group search: scan, coarse and fine refinement of the group, then of each bone.

    Where the registrar uses ``drr``, the ``drr_candidates`` best distinct finalists are
    refined against it and the best there is the group's pose (:mod:`~.drr_choice`).

    Returns
    -------
    best : Candidate
        The group's pose.
    bones : list of (4, 4) ndarray
        Each bone's ``tf_world_bone`` after its own refinement.
    confidence : dict of str to float
    record : dict
        What the search did (orientations, candidates, scores).
    seconds : dict of str to float
    """
    t0 = time.perf_counter()
    cameras = registrar.cameras
    # the caller's own group pose is always a finalist (refined at fine_mm, and by drr)
    own = [] if reference is None else [Candidate(np.asarray(reference, dtype=np.float64),
                                                  0.0, options.coarse_mm)]
    reference, rotations, limb, limb_record = _search_start(registrar, images, group, options,
                                                            reference)
    centre = group.centre_world(reference)
    coarse = coarse_views(registrar, images, cameras, centre, options.coarse_mm,
                          mask_mm=options.mask_mm, group_radius_mm=group.radius)
    scan = scan_orientations(coarse, group, reference, options, rotations,
                             None if limb is None
                             else lambda p: limb.inside(p, options.limb_tube))
    found = scan.candidates
    if not found:
        raise InputError("init: the group projects outside the images at every orientation")
    by_scan_drr: list[Candidate] = []
    if options.drr_scan > 0 and uses_drr(registrar):
        by_scan_drr = screen_scan(sub_registrar(registrar, group.names), images, group,
                                  scan.scanned, count=options.drr_scan,
                                  keep=options.candidates, frame=frame)
        by_scan_drr = [c for c in by_scan_drr
                       if len(distinct_alternatives(c, found, group)) == len(found)]
    t1 = time.perf_counter()
    refined = sorted((refine_candidate(coarse, group, c, 2.0 * options.coarse_mm, options)
                      for c in found), key=lambda c: -c.score)
    t2 = time.perf_counter()
    fine = coarse_views(registrar, images, cameras, group.centre_world(refined[0].tf_world_group),
                        options.fine_mm, mask_mm=options.mask_mm,
                        group_radius_mm=group.radius)
    finals = sorted((refine_candidate(fine, group, c, 2.0 * options.fine_mm, options)
                     for c in refined[: options.fine_candidates] + own), key=lambda c: -c.score)
    best = finals[0]
    # the drr-screened scan poses go to the drr choice as they are: a path-length
    # refinement would pull them back to the places the path-length score prefers
    ranked = finals + by_scan_drr + refined[options.fine_candidates:]
    by_drr: list[Candidate] = []
    t_drr = time.perf_counter()
    if options.drr_candidates > 0 and uses_drr(registrar):
        best, by_drr = choose_with_drr(
            sub_registrar(registrar, group.names), images, group, ranked,
            count=options.drr_candidates, step_mm=2.0 * options.fine_mm,
            max_evaluations=options.drr_evaluations, frame=frame,
            screen=options.drr_screen + len(by_scan_drr), always=own)
    t_drr = time.perf_counter() - t_drr
    alternatives = distinct_alternatives(best, ranked, group)
    confidence = _bone_margins(fine, group, best, alternatives)
    t3 = time.perf_counter()
    if by_scan_drr and by_drr:
        # chosen and refined by drr, the registration's own similarity: the path-length
        # refinement of each bone moved the wrist's radius from 0.75 by drr to 35 deg off
        bones = group.poses(best.tf_world_group)
    else:
        bones = refine_bones(fine, group, best.tf_world_group, 2.0 * options.fine_mm,
                             options)
    t4 = time.perf_counter()
    record = {
        "orientations_scanned": scan.orientations,
        "candidates_kept": len(found),
        **({"drr_scan_added": len(by_scan_drr)} if options.drr_scan > 0 else {}),
        "scan_scores": [c.score for c in found],
        "coarse_scores": [c.score for c in refined],
        "fine_scores": [c.score for c in finals],
        "drr_scores": [c.score for c in by_drr],
        "evaluations": int(sum(c.evaluations for c in refined)
                           + sum(c.evaluations for c in finals)
                           + sum(c.evaluations for c in by_drr)),
        **limb_record,
    }
    seconds = {"scan": t1 - t0, "coarse": t2 - t1, "fine": t3 - t2 - t_drr, "drr": t_drr,
               "bones": t4 - t3}
    return best, bones, confidence, record, seconds


def search_parts(registrar: Any, images: Mapping[str, np.ndarray], group: BoneGroup,
                 options: InitOptions, *, prior: np.ndarray | None = None, frame: int = 0
                 ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, float],
                            dict[str, Any], dict[str, float]]:
    """Search the group (or, with ``"separate"``, each bone) once: starts for the registration.

    Returns
    -------
    starts : dict of str to (4, 4) ndarray
        Each bone after its own refinement (step 4).
    placed : dict of str to (4, 4) ndarray
        Each bone at its place in its part's group pose (before step 4).
    confidence : dict of str to float
    record : dict
        The search's record (keyed by the bones' names per part with ``"separate"``).
    seconds : dict of str to float
    """
    starts: dict[str, np.ndarray] = {}
    placed: dict[str, np.ndarray] = {}
    confidence: dict[str, float] = {}
    record: dict[str, Any] = {}
    seconds: dict[str, float] = {}
    parts = search_parts_of(group, options)
    for part in parts:
        best, bones, conf, rec, sec = search_group(
            registrar, images, part, options,
            None if prior is None or len(parts) > 1 else prior, frame=frame)
        starts.update(zip(part.names, bones, strict=True))
        placed.update(zip(part.names, part.poses(best.tf_world_group), strict=True))
        confidence.update(conf)
        record = rec if len(parts) == 1 else {**record, ",".join(part.names): rec}
        for key, value in sec.items():
            seconds[key] = seconds.get(key, 0.0) + value
    return starts, placed, confidence, record, seconds


def register_found(registrar: Any, prepared: Any, starts: Mapping[str, np.ndarray],
                   placed: Mapping[str, np.ndarray], own: Mapping[str, np.ndarray] | None,
                   *, frame: int) -> tuple[Any, dict[str, Any]]:
    """Register a search's result from each distinct start; keep the highest objective.

    The starts are the bones after their own refinement (``bones``), the bones at their
    places in the group pose (``group``) and the caller's own start (``start``, where
    given): step 4 can move a bone off a right group pose, the caller's start can be right
    where the search is not (:mod:`~.final_choice`). Returns the registration kept and
    the record ``{"starts": {name: objective}, "chosen": name}``.
    """
    return register_best(registrar, prepared,
                         distinct_starts([("bones", starts), ("group", placed), ("start", own)]),
                         frame=frame)


def search_parts_of(group: BoneGroup, options: InitOptions) -> list[BoneGroup]:
    """Return the parts searched: the group itself, or one per bone (``"separate"``)."""
    return separate(group) if options.arrangement == "separate" else [group]


def _part_score(result: Any, names: Sequence[str]) -> float:
    """Sum of a registration's ``S_i`` over some bones (-inf where one is not a number)."""
    total = float(sum(result.scores[n] for n in names))
    return total if np.isfinite(total) else -np.inf


def search_tries(registrar: Any, images: Mapping[str, np.ndarray], group: BoneGroup,
                 options: InitOptions, *, prior: np.ndarray | None = None, frame: int = 0,
                 own: Mapping[str, np.ndarray] | None = None
                 ) -> tuple[Any, dict[str, float], dict[str, Any], dict[str, float]]:
    """Search once per setting of ``options.settings_tried()``; keep the best by registration.

    Each try's search (:func:`search_parts`) is refined by the registration; each searched
    part (the group, or each bone with ``"separate"``) takes the try whose registration
    gives its bones the highest summed ``S_i`` (the first of equal ones). Where the parts
    chose different tries, all bones are registered once more from the chosen poses.

    Returns
    -------
    result : FrameResult
        The registration of the chosen poses.
    confidence : dict of str to float
        Each bone's confidence in its chosen try.
    record : dict
        ``tries``: per try its ``settings`` (the overrides), ``scores`` (``S_i``),
        ``camera_scores``, ``confidence``, ``poses``, ``status``, the bones ``chosen`` from it, its
        ``seconds`` and its search's record; ``chosen``: the try of each bone;
        ``combined``: registered once more.
    seconds : dict of str to float
        The stages summed over the tries (``refine``: every registration).
    """
    prepared = registrar.prepare(images, frame=frame)
    runs = []
    seconds: dict[str, float] = {}
    for overrides, opts in options.settings_tried():
        starts, placed, conf, rec, sec = search_parts(registrar, images, group, opts,
                                                      prior=prior, frame=frame)
        t = time.perf_counter()
        result, final = register_found(registrar, prepared, starts, placed, own, frame=frame)
        rec = {**rec, "final": final}
        sec["refine"] = time.perf_counter() - t
        runs.append((overrides, conf, rec, sec, result))
        for key, value in sec.items():
            seconds[key] = seconds.get(key, 0.0) + value
    chosen: dict[str, int] = {}
    for part in search_parts_of(group, options):
        best = int(np.argmax([_part_score(run[4], part.names) for run in runs]))
        chosen.update(dict.fromkeys(part.names, best))
    combined = len(set(chosen.values())) > 1
    if combined:
        t = time.perf_counter()
        result = registrar.register(prepared, {n: runs[k][4].poses[n] for n, k in chosen.items()},
                                    frame=frame)
        seconds["refine"] += time.perf_counter() - t
    else:
        result = runs[chosen[group.names[0]]][4]
    record = {
        "tries": [{"try": i, "settings": ov, "scores": res.scores,
                   "camera_scores": res.camera_scores, "confidence": conf,
                   "poses": {n: p.tolist() for n, p in res.poses.items()},
                   "status": {n: res.status_of(n) for n in res.scores},
                   "chosen": [n for n, k in chosen.items() if k == i], "seconds": sec,
                   "search": rec} for i, (ov, conf, rec, sec, res) in enumerate(runs)],
        "chosen": chosen, "combined": combined,
    }
    return result, {n: runs[k][1][n] for n, k in chosen.items()}, record, seconds


def find_poses(
    registrar: Any,
    images: Mapping[str, np.ndarray],
    group: BoneGroup,
    options: InitOptions,
    *,
    frame: int = 0,
    given: Mapping[str, np.ndarray] | None = None,
    picked: Mapping[str, np.ndarray] | None = None,
    prior: np.ndarray | None = None,
    start: Mapping[str, np.ndarray] | None = None,
) -> InitResult:
    """Find and refine every bone's pose in one frame.

    Parameters
    ----------
    registrar : FrameRegistrar
        Refines the poses (its bones must be the group's).
    images : mapping of str to (H, W) array
        Raw frame per camera.
    group : BoneGroup
        Bones and their arrangement.
    options : InitOptions
    frame : int, optional
    given : mapping of str to (4, 4) array, optional
        Bones whose pose is known: kept as starts; the others follow the arrangement from
        them (no search).
    picked : mapping of str to (4, 4) array, optional
        Poses from picks (:func:`pose_from_picks`): as ``given``, reported as ``"picks"``.
    prior : (4, 4) array, optional
        ``tf_world_group`` whose orientation is the search's reference (the cone's axis)
        and whose position is where the shift search starts.
    start : mapping of str to (4, 4) array, optional
        A start of the caller's own (``tf_world_bone``; bones it lacks follow the
        arrangement from the others): the search runs about it (its group pose is the
        ``prior`` unless one is given), and the registration from it competes with the
        search's (:func:`register_found`). Not with ``given`` or ``picked``.

    Returns
    -------
    InitResult
    """
    t_start = time.perf_counter()
    known = {**(given or {}), **(picked or {})}
    if start is not None and known:
        raise ValueError("find_poses: a start to search about and given or picked poses "
                         "exclude each other")
    own = None
    if start is not None:
        tf_start = group_pose_from(start, group)
        own = {n: np.asarray(start.get(n, p), dtype=np.float64)
               for n, p in zip(group.names, group.poses(tf_start), strict=True)}
        prior = tf_start if prior is None else prior
    seconds: dict[str, float] = {}
    record: dict[str, Any] = {}
    if known:
        method = "picks" if picked else "given"
        tf_group = group_pose_from(known, group)
        starts = {n: known.get(n, p) for n, p in zip(group.names, group.poses(tf_group),
                                                     strict=True)}
        confidence = {n: (1.0 if n in known else float("nan")) for n in group.names}
    else:
        method = "search"
        if options.tries:
            result, confidence, record, seconds = search_tries(
                registrar, images, group, options, prior=prior, frame=frame, own=own)
            seconds["total"] = time.perf_counter() - t_start
            return InitResult(frame=int(frame), poses=result.poses, scores=result.scores,
                              confidence=confidence, method=method, seconds=seconds,
                              registration=result, search=record)
        starts, placed, confidence, record, seconds = search_parts(
            registrar, images, group, options, prior=prior, frame=frame)
    t = time.perf_counter()
    prepared = registrar.prepare(images, frame=frame)
    if method == "search":
        result, final = register_found(registrar, prepared, starts, placed, own, frame=frame)
        record = {**record, "final": final}
    else:
        result = registrar.register(prepared, starts, frame=frame)
    seconds["refine"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start
    return InitResult(frame=int(frame), poses=result.poses, scores=result.scores,
                      confidence=confidence, method=method, seconds=seconds,
                      registration=result, search=record)


def relative_to(tf_world_group: np.ndarray, group: BoneGroup, name: str) -> np.ndarray:
    """``tf_world_bone`` of one bone for a group pose (helper for callers and tests)."""
    return compose(tf_world_group, group.rest[group.names.index(name)])


def group_from_bones(bones: Mapping[str, Any], rest: Sequence[np.ndarray]) -> BoneGroup:
    """Return a :class:`BoneGroup` of the registrar's bones in their order."""
    return BoneGroup(list(bones), list(bones.values()), [np.asarray(r) for r in rest])

