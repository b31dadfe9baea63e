import numpy as np
import pytest
import trimesh

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import rotation_angle_deg
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.simulate.motion import MotionSettings, chain_motions, make_motion, perturb_pose


def _stack(n=3, gap=1.0, size=(30.0, 30.0, 20.0)):
    """A column of boxes (vertebra-like), top to bottom, ``gap`` mm apart."""
    bones = []
    for k in range(n):
        box = trimesh.creation.box(extents=size)
        box.apply_translation([0, 0, -(size[2] + gap) * k])
        box = box.subdivide().subdivide()
        centroid = box.center_mass
        tf = np.eye(4)
        tf[:3, 3] = centroid
        bones.append(BoneModel(f"b{k}", box.vertices, box.faces, tf))
    return bones


def _depth_fn(bones):
    def depth(motions):
        worst = 0.0
        for a in range(len(bones)):
            for b in range(a + 1, len(bones)):
                worst = max(worst, penetration_depth(bones[a], motions[a], bones[b], motions[b]))
        return worst

    return depth


@pytest.mark.parametrize("kind", ["static", "dynamic", "fast"])
def test_no_interpenetration_beyond_limit(kind):
    bones = _stack()
    centroids = np.array([b.centroid for b in bones])
    depth = _depth_fn(bones)
    # joint angles of 12 deg would push 15 mm-half-width boxes 1 mm apart into each other
    settings = MotionSettings(joint_deg=12.0)
    motions, depths, info = make_motion(kind, 6, centroids, seed=3, settings=settings,
                                        penetration=depth)
    assert motions.shape == (6, 3, 4, 4)
    assert np.all(depths <= 0.3 + 1e-9)
    for f in range(6):
        assert depth(motions[f]) == pytest.approx(depths[f])
    assert min(info["joint_scale"]) < 1.0  # some frames had to be shrunk
    if kind == "dynamic":  # one factor for the whole smooth trajectory
        assert len(set(info["joint_scale"])) == 1


def test_rigid_parts_of_motion():
    bones = _stack()
    centroids = np.array([b.centroid for b in bones])
    motions, _, _ = make_motion("fast", 8, centroids, seed=0,
                                settings=MotionSettings(joint_deg=0.0, joint_gap_mm=0.0))
    # without joint motion all bones move together
    np.testing.assert_allclose(motions[:, 0], motions[:, 2], atol=1e-9)
    root = motions[:, -1]
    steps_mm = np.linalg.norm(np.diff(root[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("fij,fkj->fik", root[1:, :3, :3], root[:-1, :3, :3])
    steps_deg = rotation_angle_deg(rel)
    assert np.all(steps_deg > 4.99) and np.all(steps_deg < 8.01)
    # translation of the origin also picks up rotation about it; the step itself is 6-10 mm
    assert np.median(steps_mm) > 5.0


def test_dynamic_is_smooth_and_static_is_bounded():
    centroids = np.array([[0, 0, 20.0], [0, 0, 0], [0, 0, -20.0]])
    dyn, _, _ = make_motion("dynamic", 40, centroids, seed=1)
    step = np.linalg.norm(np.diff(dyn[:, 1, :3, 3], axis=0), axis=1)
    assert step.max() < 2.0
    sta, _, _ = make_motion("static", 5, centroids, seed=1)
    assert np.all(np.abs(sta[:, -1, :3, 3]) < 10.0 * 3)


def test_joint_rotates_about_the_midpoint():
    centroids = np.array([[0, 0, 20.0], [0, 0, 0.0]])
    m = chain_motions(centroids, np.zeros(6), np.array([[10.0, 0, 0]]))
    joint = np.array([0, 0, 10.0, 1])
    np.testing.assert_allclose(m[0] @ joint, joint, atol=1e-12)
    np.testing.assert_allclose(m[1], np.eye(4), atol=1e-12)


def test_joint_gap_distracts_along_the_centroid_line():
    centroids = np.array([[0, 0, 20.0], [0, 0, 0.0], [0, 0, -20.0]])
    m = chain_motions(centroids, np.zeros(6), np.zeros((2, 3)), joint_gap_mm=1.5)
    np.testing.assert_allclose(m[2], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(m[1][:3, 3], [0, 0, 1.5], atol=1e-12)
    np.testing.assert_allclose(m[0][:3, 3], [0, 0, 3.0], atol=1e-12)


def test_perturb_pose_has_the_requested_size():
    rng = np.random.default_rng(0)
    tf = np.eye(4)
    tf[:3, 3] = [5, 6, 7]
    c = np.array([1.0, 2.0, 3.0])
    out = perturb_pose(tf, c, 2.0, 3.0, rng)
    assert rotation_angle_deg(out[:3, :3] @ tf[:3, :3].T) == pytest.approx(3.0)
    moved = out[:3, :3] @ c + out[:3, 3] - (tf[:3, :3] @ c + tf[:3, 3])
    assert np.linalg.norm(moved) == pytest.approx(2.0)


def test_bad_kind():
    with pytest.raises(InputError, match="motion"):
        make_motion("wobble", 3, np.zeros((2, 3)), seed=0)
