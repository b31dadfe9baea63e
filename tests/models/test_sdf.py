import numpy as np
import pytest
import trimesh

from fluorotrack.errors import InputError
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import SignedDistanceField, bone_sdf, penetration_depth


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    return m.vertices.copy(), m.faces.copy()


@pytest.fixture(scope="module")
def sphere_sdf(sphere):
    return SignedDistanceField.from_mesh(*sphere, spacing=0.5, margin=4.0)


def test_sphere_sign_and_values(sphere_sdf):
    rng = np.random.default_rng(0)
    p = rng.uniform(-13.5, 13.5, (3000, 3))
    true = np.linalg.norm(p, axis=1) - 10.0
    d = sphere_sdf.query(p)
    near = np.abs(true) < 2.0
    assert np.abs(d - true)[near].max() < 0.03
    # sign is right everywhere the magnitude is not tiny
    clear = np.abs(true) > 0.1
    assert np.all(np.sign(d[clear]) == np.sign(true[clear]))
    assert np.abs(d - true).max() < 0.6
    assert sphere_sdf.query(np.zeros((1, 3)))[0] == pytest.approx(-10.0, abs=0.3)


def test_outside_grid_returns_positive_lower_bound(sphere_sdf):
    p = np.array([[100.0, 0, 0], [0, -50, 40], [30, 30, 30]])
    d = sphere_sdf.query(p)
    true = np.linalg.norm(p, axis=1) - 10.0
    assert np.all(d > 0) and np.all(d <= true + 1e-9)


def test_cube_values():
    box = trimesh.creation.box(extents=(20.0, 10.0, 6.0))
    sdf = SignedDistanceField.from_mesh(box.vertices, box.faces, spacing=0.5, margin=3.0)
    p = np.array([[0, 0, 0], [0, 0, 2.5], [11, 0, 0], [0, 6, 0], [9.5, 0, 0]])
    np.testing.assert_allclose(sdf.query(p), [-3.0, -0.5, 1.0, 1.0, -0.5], atol=0.02)


def test_penetration_of_two_spheres(sphere):
    v, f = sphere
    a = BoneModel("a", v, f, np.eye(4))
    b = BoneModel("b", v, f, np.eye(4))
    for gap, expected in ((18.0, 2.0), (19.5, 0.5), (21.0, 0.0), (40.0, 0.0)):
        tf = np.eye(4)
        tf[:3, 3] = [gap / np.sqrt(2), gap / np.sqrt(2), 0]
        assert penetration_depth(a, np.eye(4), b, tf) == pytest.approx(expected, abs=0.05)
    assert isinstance(a.extra["sdf"], SignedDistanceField)
    assert bone_sdf(a) is a.extra["sdf"]


def test_penetration_is_symmetric_for_different_sizes():
    big = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    small = trimesh.creation.icosphere(subdivisions=3, radius=3.0)
    a = BoneModel("big", big.vertices, big.faces, np.eye(4))
    b = BoneModel("small", small.vertices, small.faces, np.eye(4))
    tf = np.eye(4)
    tf[:3, 3] = [0, 0, 11.0]  # small sphere's bottom 2 mm inside the big one
    d1 = penetration_depth(a, np.eye(4), b, tf)
    d2 = penetration_depth(b, tf, a, np.eye(4))
    assert d1 == pytest.approx(d2)
    assert d1 == pytest.approx(2.0, abs=0.1)


def test_bad_input():
    with pytest.raises(InputError):
        SignedDistanceField.from_mesh(np.zeros((3, 3)), np.zeros((1, 3), int))
    box = trimesh.creation.box()
    with pytest.raises(InputError):
        SignedDistanceField.from_mesh(box.vertices, box.faces, spacing=0.0)
