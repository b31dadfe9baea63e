import json

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import rotation_angle_deg
from fluorotrack.registration.solve import (
    FrameRegistrar,
    RegistrationOptions,
    register_frame,
)


def pose_errors(tf_est, tf_true, centroid):
    c_est = tf_est[:3, :3] @ centroid + tf_est[:3, 3]
    c_true = tf_true[:3, :3] @ centroid + tf_true[:3, 3]
    rot = rotation_angle_deg(tf_true[:3, :3].T @ tf_est[:3, :3])
    return float(np.linalg.norm(c_est - c_true)), float(rot)


@pytest.fixture(scope="module")
def fine_cameras(phantoms):
    return phantoms.make_cameras(pixel=0.5)


@pytest.fixture(scope="module")
def one_bone_images(phantoms, fine_cameras, lump):
    return phantoms.render_images(fine_cameras, {"lump": lump}, {"lump": np.eye(4)})


def test_recovers_a_perturbed_pose(phantoms, fine_cameras, lump, one_bone_images):
    rng = np.random.default_rng(3)
    opts = RegistrationOptions(min_contour_px=10.0)
    registrar = FrameRegistrar(fine_cameras, {"lump": lump}, options=opts)
    prepared = registrar.prepare(one_bone_images, frame=0)
    assert registrar.prepare(one_bone_images, frame=0) is prepared
    for _ in range(2):
        init = {"lump": phantoms.perturb(np.eye(4), lump.centroid, rng, mm=2.0, deg=2.0)}
        t0, r0 = pose_errors(init["lump"], np.eye(4), lump.centroid)
        res = registrar.register(prepared, init, frame=0)
        t, r = pose_errors(res.poses["lump"], np.eye(4), lump.centroid)
        assert t < 0.3 and r < 1.2, (t0, r0, t, r)
        assert res.objective > res.initial_objective
        assert res.evaluations > res.iterations > 0 and res.seconds > 0
        assert set(res.scores) == {"lump"} and res.penetration == {}


def test_two_touching_bones_with_penalty(phantoms, fine_cameras):
    from fluorotrack.models.sdf import penetration_depth

    a = phantoms.make_bone("a", offset=(0.0, -15.5, 0.0))
    b = phantoms.make_bone("b", offset=(0.0, 15.5, 0.0))
    bones = {"a": a, "b": b}
    truth = {"a": np.eye(4), "b": np.eye(4)}
    assert penetration_depth(a, np.eye(4), b, np.eye(4)) == 0.0
    gap = b.vertices[:, 1].min() - a.vertices[a.vertices[:, 0] < 25, 1].max()
    assert 0 < gap < 1.5
    images = phantoms.render_images(fine_cameras, bones, truth, seed=1)
    rng = np.random.default_rng(5)
    init = {n: phantoms.perturb(np.eye(4), bones[n].centroid, rng) for n in bones}
    res = register_frame(images, fine_cameras, bones, init,
                         options=RegistrationOptions(min_contour_px=10.0))
    assert set(res.penetration) == {"a|b"}
    assert res.penetration["a|b"] < 0.05
    for n in bones:
        t, r = pose_errors(res.poses[n], truth[n], bones[n].centroid)
        assert t < 0.5 and r < 2.0, (n, t, r)
    line = json.dumps(res.to_json())
    back = json.loads(line)
    assert back["frame"] == 0 and back["status"] in ("ok", "unconverged")
    assert np.allclose(back["poses"]["a"], res.poses["a"])


def test_options_from_mapping_and_errors(fine_cameras, lump, one_bone_images):
    opts = RegistrationOptions.from_mapping({"mu": 10.0, "steps": [1.0, 0.5]})
    assert opts.mu == 10.0 and opts.steps == (1.0, 0.5)
    assert opts.to_dict()["steps"] == [1.0, 0.5]
    with pytest.raises(InputError, match="unknown key"):
        RegistrationOptions.from_mapping({"nope": 1})
    with pytest.raises(InputError, match="similarity"):
        RegistrationOptions(similarity="magic")
    registrar = FrameRegistrar(fine_cameras, {"lump": lump})
    with pytest.raises(InputError, match="cam2"):
        registrar.prepare({"cam1": one_bone_images["cam1"]})
    with pytest.raises(InputError, match="size"):
        registrar.prepare({"cam1": one_bone_images["cam1"][:10],
                           "cam2": one_bone_images["cam2"]})
    prepared = registrar.prepare(one_bone_images)
    with pytest.raises(InputError, match="lump"):
        registrar.register(prepared, {})


def test_camera_settings_thresholds_and_trapezoid(fine_cameras, lump, one_bone_images):
    shift = np.array([[1.0, 0, 3.0], [0, 1, 0], [0, 0, 1]])
    plain = FrameRegistrar(fine_cameras, {"lump": lump})
    strict = FrameRegistrar(fine_cameras, {"lump": lump},
                            settings={"cam1": {"canny_low": 200.0, "canny_high": 250.0}})
    moved = FrameRegistrar(fine_cameras, {"lump": lump},
                           settings={"cam1": {"trapezoid": shift}})
    e_plain = plain.prepare(one_bone_images).edges["cam1"]
    e_strict = strict.prepare(one_bone_images).edges["cam1"]
    e_moved = moved.prepare(one_bone_images).edges["cam1"]
    assert (e_strict > 0).sum() < (e_plain > 0).sum()
    # the windowing percentiles move a little with the replicated border: compare edges
    on_plain = e_plain[:, 37:277] > 0
    on_moved = e_moved[:, 40:280] > 0
    assert (on_plain & on_moved).sum() > 0.95 * on_plain.sum()
    assert (on_plain & on_moved).sum() > 0.95 * on_moved.sum()


def test_penalty_tolerance_and_stage_options(phantoms):
    import trimesh

    from fluorotrack.models.bone import BoneModel
    from fluorotrack.registration.penalty import PenetrationPenalty

    m = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    a = BoneModel("a", m.vertices, m.faces, np.eye(4))
    tf = np.eye(4)
    tf[0, 3] = 19.0  # 1 mm overlap
    assert PenetrationPenalty().depth(a, np.eye(4), a, tf) == pytest.approx(1.0, abs=0.05)
    assert PenetrationPenalty(tolerance=0.4).depth(a, np.eye(4), a, tf) == pytest.approx(
        0.6, abs=0.05)
    assert PenetrationPenalty(tolerance=2.0).depth(a, np.eye(4), a, tf) == 0.0
    with pytest.raises(InputError, match="penalty_stages"):
        RegistrationOptions(penalty_stages="first")
    with pytest.raises(InputError, match="tolerance"):
        RegistrationOptions(penalty_tolerance_mm=-1.0)


def test_staged_penalty_and_pyramid_are_recorded(phantoms, fine_cameras):
    a = phantoms.make_bone("a", offset=(0.0, -15.5, 0.0))
    b = phantoms.make_bone("b", offset=(0.0, 15.5, 0.0))
    bones = {"a": a, "b": b}
    truth = {"a": np.eye(4), "b": np.eye(4)}
    images = phantoms.render_images(fine_cameras, bones, truth, seed=2)
    rng = np.random.default_rng(7)
    init = {n: phantoms.perturb(np.eye(4), bones[n].centroid, rng) for n in bones}
    opts = RegistrationOptions(min_contour_px=10.0, penalty_stages="last", pyramid=True,
                               steps=(1.0, 0.5, 0.25))
    res = register_frame(images, fine_cameras, bones, init, options=opts)
    assert [s["penalty"] for s in res.stages] == [False, False, True]
    blur = [s["blur_px"] for s in res.stages]
    assert blur[0] > blur[1] > blur[2] > 0
    assert res.penetration["a|b"] < 0.05
    for n in bones:
        t, r = pose_errors(res.poses[n], truth[n], bones[n].centroid)
        assert t < 0.5 and r < 2.0, (n, t, r)


def test_contour_offset_draws_the_shrunken_mesh(fine_cameras, lump):
    from fluorotrack.registration.contours import offset_bone

    images = {c: np.full((cam.height, cam.width), 1000, np.uint16)
              for c, cam in fine_cameras.items()}
    plain = FrameRegistrar(fine_cameras, {"lump": lump})
    shifted = FrameRegistrar(fine_cameras, {"lump": lump},
                             options=RegistrationOptions(contour_offset_mm=-0.4))
    prepared = plain.prepare(images)
    sim = shifted.similarity(prepared, [np.eye(4)])
    np.testing.assert_allclose(sim.bones[0].vertices, offset_bone(lump, -0.4).vertices)
    assert plain.similarity(prepared, [np.eye(4)]).bones[0] is lump
    # the penalty and the reported poses keep the mesh itself
    assert shifted.bones["lump"] is lump


def test_pathlength_mode_recovers_a_perturbed_pose(phantoms, fine_cameras, lump,
                                                   one_bone_images):
    # the mode assumes log-converted frames (linear in the line integral, bone dark)
    log_images = phantoms.log_converted(one_bone_images)
    rng = np.random.default_rng(5)
    opts = RegistrationOptions(similarity="pathlength")
    registrar = FrameRegistrar(fine_cameras, {"lump": lump}, options=opts)
    prepared = registrar.prepare(log_images, frame=0)
    assert prepared.attenuation is not None and set(prepared.attenuation) == set(fine_cameras)
    init = {"lump": phantoms.perturb(np.eye(4), lump.centroid, rng, mm=2.0, deg=2.0)}
    res = registrar.register(prepared, init, frame=0)
    t, r = pose_errors(res.poses["lump"], np.eye(4), lump.centroid)
    assert t < 0.05 and r < 0.15, (t, r)
    assert res.objective > res.initial_objective
    with pytest.raises(InputError, match="pathlength_measure"):
        RegistrationOptions(pathlength_measure="bad")
    paper = FrameRegistrar(fine_cameras, {"lump": lump})
    with pytest.raises(InputError, match="attenuation"):
        registrar.similarity(paper.prepare(one_bone_images), [np.eye(4)])


def test_pathlength_mode_with_the_analytic_optimizer_recovers_the_pose(
        phantoms, fine_cameras, lump, one_bone_images):
    log_images = phantoms.log_converted(one_bone_images)
    rng = np.random.default_rng(5)
    init = {"lump": phantoms.perturb(np.eye(4), lump.centroid, rng, mm=2.0, deg=2.0)}
    results = {}
    for optimizer in ("analytic", "fd"):
        opts = RegistrationOptions(similarity="pathlength", optimizer=optimizer)
        registrar = FrameRegistrar(fine_cameras, {"lump": lump}, options=opts)
        results[optimizer] = registrar.register(registrar.prepare(log_images, frame=0), init)
    res = results["analytic"]
    assert res.stages[0]["level"].startswith("fine")
    t, r = pose_errors(res.poses["lump"], np.eye(4), lump.centroid)
    t_fd, r_fd = pose_errors(results["fd"].poses["lump"], np.eye(4), lump.centroid)
    assert t < max(0.05, 1.2 * t_fd) and r < max(0.15, 1.2 * r_fd), (t, r, t_fd, r_fd)
    assert res.objective > res.initial_objective
    assert res.evaluations < results["fd"].evaluations
    shell = RegistrationOptions(similarity="pathlength", pathlength_shell_mm=1.0,
                                optimizer="analytic")
    with pytest.raises(InputError, match="two-density"):
        shell.use_analytic([False])
