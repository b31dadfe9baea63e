"""Automatic initialisation on ray-cast phantoms: picks, and the group search (no swaps)."""

from __future__ import annotations

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.initialization import find as find_module
from fluorotrack.initialization.find import (
    field_of_view_centre,
    find_poses,
    group_from_bones,
    group_pose_from,
    pose_from_picks,
)
from fluorotrack.initialization.search import Candidate, InitOptions, super_fibonacci
from fluorotrack.io.picks import BonePicks
from fluorotrack.registration.solve import (
    RECOMMENDED_SETTINGS,
    FrameRegistrar,
    RegistrationOptions,
)


def _errors(tf, truth, centre):
    p = tf[:3, :3] @ centre + tf[:3, 3]
    q = truth[:3, :3] @ centre + truth[:3, 3]
    cos = (np.trace(tf[:3, :3].T @ truth[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(p - q)), float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def _picks(bone, tf, cameras, rows):
    pts = bone.vertices[rows]
    world = pts @ tf[:3, :3].T + tf[:3, 3]
    pixels = {c: cam.project(world) for c, cam in cameras.items()}
    return BonePicks(bone.name, 0, [f"p{i}" for i in rows], pts, pixels)


def test_super_fibonacci_rotations_cover_the_sphere_evenly():
    rot = super_fibonacci(2000)
    q = rot.as_quat()
    # every random rotation has a sample within 20 deg (uniform covering radius ~12 deg)
    probe = super_fibonacci(7).as_quat() * [1, -1, 1, -1]
    angle = 2 * np.degrees(np.arccos(np.clip(np.abs(probe @ q.T).max(axis=1), 0, 1)))
    assert angle.max() < 20.0
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)


def test_pose_from_picks_recovers_the_pose_through_the_trapezoid(phantoms, cameras):
    bone = phantoms.make_bone()
    truth = compose(params_to_transform(np.array([3.0, -2.0, 4.0, 0.2, -0.1, 0.3]),
                                        bone.centroid), np.eye(4))
    picks = _picks(bone, truth, cameras, [0, 40, 90, 150, 200])
    tf = pose_from_picks(picks, cameras, {}, source="picks.csv")
    assert max(_errors(tf, truth, bone.centroid)) < 1e-6
    # a trapezoid homography maps the raw pixels picked onto the corrected ones P sees
    H = np.array([[1.01, 0.002, -1.5], [0.001, 0.99, 2.0], [1e-6, 2e-6, 1.0]])
    raw = {}
    for c, px in picks.pixels.items():
        h = np.c_[px, np.ones(len(px))] @ np.linalg.inv(H).T
        raw[c] = h[:, :2] / h[:, 2:3]
    tilted = BonePicks(picks.bone, 0, picks.landmarks, picks.model_points, raw)
    tf = pose_from_picks(tilted, cameras, {"cam1": H, "cam2": H}, source="picks.csv")
    assert max(_errors(tf, truth, bone.centroid)) < 1e-6


def test_fewer_than_three_picks_in_two_views_is_one_line_error(phantoms, cameras):
    bone = phantoms.make_bone()
    picks = _picks(bone, np.eye(4), cameras, [0, 40, 90])
    picks.pixels["cam2"][2] = np.nan  # third landmark seen in one view only
    with pytest.raises(InputError, match=r"picks.csv: bone lump frame 0: 2 landmarks seen in "
                                         r"two views, a pose needs 3"):
        pose_from_picks(picks, cameras, {}, source="picks.csv")


def test_field_of_view_centre_is_where_the_central_rays_meet(cameras):
    assert np.linalg.norm(field_of_view_centre(cameras)) < 1e-6


@pytest.fixture(scope="module")
def twin_scene(phantoms, cameras):
    """Two identical bones stacked 60 mm apart (look-alike neighbours), group moved."""
    a = phantoms.make_bone("upper", offset=(0.0, 0.0, 30.0))
    b = phantoms.make_bone("lower", offset=(0.0, 0.0, -30.0))
    bones = {"upper": a, "lower": b}
    centre = 0.5 * (a.centroid + b.centroid)
    move = params_to_transform(np.array([6.0, -4.0, 5.0, 0.25, -0.15, 0.35]), centre)
    # the lower bone has moved a little relative to the upper one (a joint)
    joint = params_to_transform(np.array([0.8, 0.0, -0.5, 0.0, 0.03, 0.0]), b.centroid)
    truth = {"upper": move, "lower": compose(move, joint)}
    images = phantoms.log_converted(phantoms.render_images(cameras, bones, truth, seed=3))
    return bones, truth, images


def test_group_search_finds_look_alike_neighbours_without_swapping(twin_scene, cameras):
    bones, truth, images = twin_scene
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = group_from_bones(bones, [np.eye(4), np.eye(4)])
    options = InitOptions(orientation_deg=40.0, rotation_samples=3000, candidates=6)
    res = find_poses(registrar, images, group, options)
    assert res.method == "search"
    for name, bone in bones.items():
        t, r = _errors(res.poses[name], truth[name], bone.centroid)
        assert t < 0.3 and r < 0.5, (name, t, r)
        # and not where its look-alike neighbour is
        other = "lower" if name == "upper" else "upper"
        found = res.poses[name][:3, :3] @ bone.centroid + res.poses[name][:3, 3]
        there = truth[other][:3, :3] @ bones[other].centroid + truth[other][:3, 3]
        assert np.linalg.norm(found - there) > 50.0
    assert set(res.confidence) == set(bones)
    assert all(0.0 <= c <= 1.0 for c in res.confidence.values())


def test_known_poses_place_the_others_by_the_arrangement(twin_scene, cameras, phantoms):
    bones, truth, images = twin_scene
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = group_from_bones(bones, [np.eye(4), np.eye(4)])
    given = {"upper": phantoms.perturb(truth["upper"], bones["upper"].centroid,
                                       np.random.default_rng(1), mm=1.0, deg=1.0)}
    res = find_poses(registrar, images, group, InitOptions(), given=given)
    assert res.method == "given"
    t, r = _errors(res.poses["lower"], truth["lower"], bones["lower"].centroid)
    assert t < 0.3 and r < 0.5, (t, r)


def test_init_options_reject_unknown_keys_and_bad_values():
    with pytest.raises(InputError, match=r"\[init\]: unknown key\(s\) orientation"):
        InitOptions.from_mapping({"orientation": 3})
    with pytest.raises(InputError, match="orientation_deg"):
        InitOptions.from_mapping({"orientation_deg": 200})
    with pytest.raises(InputError, match="drr_scan: must be 0 or more"):
        InitOptions.from_mapping({"drr_scan": -1})
    with pytest.raises(InputError, match="limb_axis: 'yes' is not true or false"):
        InitOptions.from_mapping({"limb_axis": "yes"})
    with pytest.raises(InputError, match=r"limb_tube: 0 is not a positive number"):
        InitOptions.from_mapping({"limb_tube": 0})
    with pytest.raises(InputError, match=r"tries: 3 is not a list of tables"):
        InitOptions.from_mapping({"tries": 3})
    with pytest.raises(InputError, match=r"tries: \[\{'drr_scan': 1\}, 'x'\] is not a list"):
        InitOptions.from_mapping({"tries": [{"drr_scan": 1}, "x"]})
    with pytest.raises(InputError, match=r"tries\[0\]: an empty table repeats"):
        InitOptions.from_mapping({"tries": [{}]})
    with pytest.raises(InputError, match=r"\[init\]: tries\[1\]: key\(s\) arrangement, tries "
                                         r"cannot be tried; known: candidates"):
        InitOptions.from_mapping({"tries": [{"drr_scan": 9},
                                            {"arrangement": "meshes", "tries": []}]})
    with pytest.raises(InputError, match=r"tries\[0\]: key\(s\) drr_scn cannot be tried"):
        InitOptions.from_mapping({"tries": [{"drr_scn": 300}]})
    with pytest.raises(InputError, match=r"\[init\]: tries\[0\]: drr_scan: must be 0 or more"):
        InitOptions.from_mapping({"tries": [{"drr_scan": -1}]})


def test_tries_are_the_table_then_each_override():
    opts = InitOptions.from_mapping({"mask_mm": -1.0, "tries": [{"drr_scan": 300},
                                                                 {"mask_mm": 4.0}]})
    tried = opts.settings_tried()
    assert [t for t, _ in tried] == [{}, {"drr_scan": 300}, {"mask_mm": 4.0}]
    assert [(o.mask_mm, o.drr_scan, o.tries) for _, o in tried] == [
        (-1.0, 0, []), (-1.0, 300, []), (4.0, 0, [])]
    assert opts.to_dict()["tries"] == [{"drr_scan": 300}, {"mask_mm": 4.0}]


def test_each_bone_takes_the_try_its_registration_scores_highest(twin_scene, cameras,
                                                                 phantoms, monkeypatch):
    # the searches are stood in for: try 0 puts "upper" right and "lower" 25 mm off,
    # try 1 the other way round; the registration (real) and the choice decide
    import fluorotrack.initialization.find as find

    bones, truth, images = twin_scene
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = group_from_bones(bones, [np.eye(4), np.eye(4)])
    off = params_to_transform(np.array([25.0, 0.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(3))
    rng = np.random.default_rng(4)
    near = {n: phantoms.perturb(truth[n], bones[n].centroid, rng, mm=1.0, deg=1.0)
            for n in bones}
    starts = [{"upper": near["upper"], "lower": compose(off, truth["lower"])},
              {"upper": compose(off, truth["upper"]), "lower": near["lower"]}]
    calls = []

    def fake_search(registrar, images, group, opts, *, prior=None, frame=0):
        calls.append(opts.local_seeds)
        start = starts[len(calls) - 1]
        return (dict(start), dict(start), {n: 0.5 for n in start}, {"stand-in": len(calls) - 1},
                {"scan": 0.0})

    monkeypatch.setattr(find, "search_parts", fake_search)
    options = InitOptions(arrangement="separate", tries=[{"local_seeds": 2}])
    res = find_poses(registrar, images, group, options)
    assert calls == [4, 2]  # the table's own setting, then the try's
    record = res.search
    assert record["chosen"] == {"upper": 0, "lower": 1} and record["combined"] is True
    assert [t["settings"] for t in record["tries"]] == [{}, {"local_seeds": 2}]
    assert [t["chosen"] for t in record["tries"]] == [["upper"], ["lower"]]
    assert [t["search"]["stand-in"] for t in record["tries"]] == [0, 1]
    for k, name in ((0, "upper"), (1, "lower")):
        other = record["tries"][1 - k]["scores"][name]
        assert record["tries"][k]["scores"][name] > other, (name, record["tries"])
    for name, bone in bones.items():
        t, r = _errors(res.poses[name], truth[name], bone.centroid)
        assert t < 0.3 and r < 0.5, (name, t, r)
    assert res.method == "search" and res.seconds["refine"] > 0


def _moved(tf, centre, mm, deg):
    """``tf`` moved ``mm`` along x and turned ``deg`` about z at ``centre``."""
    return compose(params_to_transform(np.array([mm, 0.0, 0.0, 0.0, 0.0, np.radians(deg)]),
                                       centre), tf)


def test_a_bone_moved_off_by_the_per_bone_step_is_not_kept(twin_scene, cameras, monkeypatch):
    # the per-bone path-length step moved T11 of spine4-static-real 15.7 mm off a right group
    # pose and the registration kept it there; here that step moves "upper" 30 mm / 30 deg (from
    # there the registration alone ends 57 mm off, objective 2.88 against 3.87)
    bones, truth, images = twin_scene
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = group_from_bones(bones, [np.eye(4), np.eye(4)])
    real = find_module.refine_bones

    def drifting(views, grp, tf_world_group, step_mm, options):
        out = real(views, grp, tf_world_group, step_mm, options)
        i = grp.names.index("upper")
        out[i] = _moved(out[i], bones["upper"].centroid, 30.0, 30.0)
        return out

    monkeypatch.setattr(find_module, "refine_bones", drifting)
    options = InitOptions(orientation_deg=40.0, rotation_samples=3000, candidates=6)
    res = find_poses(registrar, images, group, options)
    for name, bone in bones.items():
        t, r = _errors(res.poses[name], truth[name], bone.centroid)
        assert t < 0.3 and r < 0.5, (name, t, r)
    final = res.search["final"]
    assert final["chosen"] == "group"
    assert final["starts"]["group"] > final["starts"]["bones"]


def test_the_callers_start_competes_with_a_wrong_search(twin_scene, cameras, phantoms,
                                                        monkeypatch):
    bones, truth, images = twin_scene
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = group_from_bones(bones, [np.eye(4), np.eye(4)])
    rng = np.random.default_rng(4)
    start = {n: phantoms.perturb(truth[n], b.centroid, rng, mm=2.0, deg=2.0)
             for n, b in bones.items()}
    seen = {}

    def wrong_search(reg, imgs, grp, options, reference=None, *, frame=None):
        # a search that ends 40 mm / 30 deg away (the column placed one vertebra along)
        seen["reference"] = reference
        tf = _moved(reference, grp.centre, 40.0, 30.0)
        return Candidate(tf, 1.0, 1.0), grp.poses(tf), {n: 0.0 for n in grp.names}, {}, {}

    monkeypatch.setattr(find_module, "search_group", wrong_search)
    res = find_poses(registrar, images, group, InitOptions(), start=start)
    # the search ran about the start: its group pose is the reference
    assert np.allclose(seen["reference"], group_pose_from(start, group))
    assert res.method == "search"
    assert res.search["final"]["chosen"] == "start"
    prepared = registrar.prepare(images)
    local = registrar.register(prepared, start)
    assert res.registration.objective == pytest.approx(local.objective)
    for name, bone in bones.items():
        t, r = _errors(res.poses[name], truth[name], bone.centroid)
        assert t < 0.3 and r < 0.5, (name, t, r)
    with pytest.raises(ValueError, match="exclude each other"):
        find_poses(registrar, images, group, InitOptions(), start=start, given=start)


def test_search_near_follows_a_large_step_and_not_to_the_look_alike(twin_scene, cameras):
    """Tracking's large-motion search: from poses one big step (8 mm, 8 deg) before the
    frame, within the range around them (measured: 0.01 mm / 0.05-0.12 deg); the look-alike
    neighbour 60 mm away is not taken."""
    from fluorotrack.initialization.near import search_near

    bones, truth, images = twin_scene
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    centre = 0.5 * (bones["upper"].centroid + bones["lower"].centroid)
    back = params_to_transform(np.array([-5.0, 4.0, -4.5, 0.08, -0.06, 0.09]), centre)
    before = {n: compose(back, truth[n]) for n in bones}
    for name, bone in bones.items():  # the step is beyond a registration's capture range
        assert _errors(before[name], truth[name], bone.centroid)[0] > 7.0
    res = search_near(registrar, images, before, radius_mm=15.0, cone_deg=15.0)
    for name, bone in bones.items():
        t, r = _errors(res.poses[name], truth[name], bone.centroid)
        assert t < 0.3 and r < 0.5, (name, t, r)
    assert 7.0 < res.record["moved_mm"] < 9.0
    assert res.record["orientations_scanned"] > 1 and np.isfinite(res.score)


def test_the_callers_group_pose_is_always_a_finalist(twin_scene, cameras, monkeypatch):
    # spine4-static-real b2 frame 3 from 20 mm / 20 deg: every scan candidate lay 20-110 mm
    # off, the start's group pose (11 mm off) was never refined; here the scan is made to
    # keep one place only, the group moved 60 mm along (the upper bone on the lower's place)
    bones, truth, images = twin_scene
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = group_from_bones(bones, [np.eye(4), np.eye(4)])
    tf_true = group_pose_from(truth, group)
    real = find_module.scan_orientations

    def far_scan(*args, **kwargs):
        scan = real(*args, **kwargs)
        shift = np.eye(4)
        shift[2, 3] = -60.0
        scan.candidates = [Candidate(shift @ tf_true, 0.5, 1.0)]
        return scan

    monkeypatch.setattr(find_module, "scan_orientations", far_scan)
    options = InitOptions(orientation_deg=5.0, rotation_samples=200, candidates=2,
                          local_seeds=0)
    prior = compose(params_to_transform(np.array([2.0, -1.0, 1.5, 0.02, -0.02, 0.01]),
                                        group.centre_world(tf_true)), tf_true)
    best, *_ = find_module.search_group(registrar, images, group, options, prior)
    t, r = _errors(best.tf_world_group, tf_true, group.centre)
    assert t < 1.0 and r < 1.0, (t, r)
