import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.models.anatomy import (
    VERTEBRA_RECIPE,
    VERTEBRA_REFERENCE_LPS,
    LandmarkRecipe,
    inertia_frame,
    landmark_frame,
    mass_properties,
    mesh_centroid,
)


def _box(extents, rotation=None, centre=None):
    rotation = np.eye(3) if rotation is None else rotation
    centre = np.zeros(3) if centre is None else centre
    tf = np.eye(4)
    tf[:3, :3] = rotation
    tf[:3, 3] = centre
    m = trimesh.creation.box(extents=extents, transform=tf)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _is_rigid(tf):
    R = tf[:3, :3]
    return np.allclose(R.T @ R, np.eye(3), atol=1e-10) and np.linalg.det(R) > 0


ROT = Rotation.from_euler("zyx", [30.0, 20.0, -40.0], degrees=True).as_matrix()
CENTRE = np.array([10.0, -20.0, 35.0])


def test_mass_properties_of_box():
    v, f = _box((10.0, 20.0, 30.0), ROT, CENTRE)
    volume, centroid, inertia = mass_properties(v, f)
    assert volume == pytest.approx(6000.0)
    np.testing.assert_allclose(centroid, CENTRE, atol=1e-9)
    moments = np.linalg.eigvalsh(inertia)
    m = 6000.0 / 12.0
    np.testing.assert_allclose(moments, sorted([m * (20**2 + 30**2), m * (10**2 + 30**2),
                                               m * (10**2 + 20**2)]), rtol=1e-9)
    np.testing.assert_allclose(mesh_centroid(v, f), CENTRE, atol=1e-9)


def test_centroid_is_volumetric_not_vertex_mean():
    # A pyramid (polygonal cone) has its centroid at a quarter of its height.
    m = trimesh.creation.cone(radius=10.0, height=40.0, sections=24)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    assert abs(v[:, 2].mean() - 10.0) > 5.0
    np.testing.assert_allclose(mesh_centroid(v, f), [0.0, 0.0, 10.0], atol=1e-9)


def test_inertia_frame_generic_rule():
    v, f = _box((10.0, 20.0, 30.0), ROT, CENTRE)
    tf = inertia_frame(v, f)
    assert _is_rigid(tf)
    np.testing.assert_allclose(tf[:3, 3], CENTRE, atol=1e-9)
    # x = the long (30 mm, smallest moment) axis, z = the short (10 mm) axis.
    assert abs(np.dot(tf[:3, 0], ROT[:, 2])) == pytest.approx(1.0, abs=1e-9)
    assert abs(np.dot(tf[:3, 2], ROT[:, 0])) == pytest.approx(1.0, abs=1e-9)
    for col in (0, 2):
        axis = tf[:3, col]
        assert axis[np.argmax(np.abs(axis))] > 0
    # Invariant under re-rotating the mesh by a small rotation (no sign flips).
    small = Rotation.from_rotvec([0.02, -0.01, 0.03]).as_matrix()
    tf2 = inertia_frame(v @ small.T, f)
    np.testing.assert_allclose(tf2[:3, :3], small @ tf[:3, :3], atol=1e-6)


def test_inertia_frame_reference_rule():
    # The longest axis lies along world y, but the reference wants x along world -y.
    v, f = _box((10.0, 30.0, 20.0))
    tf = inertia_frame(v, f, reference=VERTEBRA_REFERENCE_LPS)
    assert _is_rigid(tf)
    np.testing.assert_allclose(tf[:3, :3], VERTEBRA_REFERENCE_LPS, atol=1e-9)
    # Any order of principal moments: the axes follow the reference directions.
    v, f = _box((30.0, 10.0, 20.0))
    np.testing.assert_allclose(
        inertia_frame(v, f, reference=VERTEBRA_REFERENCE_LPS)[:3, :3],
        VERTEBRA_REFERENCE_LPS,
        atol=1e-9,
    )
    with pytest.raises(InputError, match="reference"):
        inertia_frame(v, f, reference=np.zeros((3, 3)))


def test_inside_out_mesh_rejected():
    v, f = _box((1.0, 2.0, 3.0))
    with pytest.raises(InputError, match="non-positive volume"):
        inertia_frame(v, f[:, ::-1])


LANDMARKS = {
    "spinous_tip": np.array([0.0, 40.0, -5.0]),  # posterior (LPS +y), a bit caudal
    "body_anterior": np.array([0.0, -20.0, 0.0]),
    "transverse_right": np.array([-35.0, 10.0, 0.0]),
    "transverse_left": np.array([35.0, 12.0, 1.0]),
}


def test_vertebra_recipe():
    centroid = np.array([1.0, 2.0, 3.0])
    tf = landmark_frame(LANDMARKS, VERTEBRA_RECIPE, centroid)
    assert _is_rigid(tf)
    np.testing.assert_allclose(tf[:3, 3], centroid)
    x = LANDMARKS["body_anterior"] - LANDMARKS["spinous_tip"]
    np.testing.assert_allclose(tf[:3, 0], x / np.linalg.norm(x), atol=1e-12)
    # y points left (LPS +x), z cranial (LPS +z).
    assert tf[0, 1] > 0.99 and tf[2, 2] > 0.95
    assert landmark_frame(LANDMARKS, "vertebra", centroid) == pytest.approx(tf)
    assert VERTEBRA_RECIPE.landmark_names() == list(LANDMARKS)


@pytest.mark.parametrize("primary,secondary", [("x", "y"), ("x", "z"), ("y", "x"), ("z", "y"),
                                               ("y", "z"), ("z", "x")])
def test_recipe_axes_right_handed(primary, secondary):
    recipe = LandmarkRecipe("t", primary, "a", "b", secondary, ("a", "b"), "c")
    pts = {"a": np.zeros(3), "b": np.array([3.0, 1.0, 0.5]), "c": np.array([0.0, 4.0, 1.0])}
    tf = landmark_frame(pts, recipe, np.zeros(3))
    assert _is_rigid(tf)
    i = "xyz".index(primary)
    np.testing.assert_allclose(tf[:3, i], pts["b"] / np.linalg.norm(pts["b"]))


def test_landmark_errors():
    with pytest.raises(InputError, match="transverse_left: missing"):
        landmark_frame({k: v for k, v in LANDMARKS.items() if k != "transverse_left"},
                       VERTEBRA_RECIPE, np.zeros(3))
    with pytest.raises(InputError, match="unknown"):
        landmark_frame(LANDMARKS, "femur", np.zeros(3))
    bad = dict(LANDMARKS, transverse_left=LANDMARKS["body_anterior"] * 2
               - LANDMARKS["spinous_tip"], transverse_right=LANDMARKS["spinous_tip"])
    with pytest.raises(InputError, match="parallel"):
        landmark_frame(bad, VERTEBRA_RECIPE, np.zeros(3))


_angles = st.floats(-180.0, 180.0, allow_nan=False)
_shift = st.floats(-100.0, 100.0, allow_nan=False)


def _rigid(angles, shift):
    tf = np.eye(4)
    tf[:3, :3] = Rotation.from_euler("zyx", angles, degrees=True).as_matrix()
    tf[:3, 3] = shift
    return tf


@settings(max_examples=25, deadline=None)
@given(st.tuples(_angles, _angles, _angles), st.tuples(_shift, _shift, _shift))
def test_frames_move_with_the_bone(angles, shift):
    """A rigidly moved bone (with its landmarks / reference) gets the moved frame."""
    tf = _rigid(angles, shift)
    R, t = tf[:3, :3], tf[:3, 3]
    moved = {k: R @ v + t for k, v in LANDMARKS.items()}
    centroid = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(
        landmark_frame(moved, VERTEBRA_RECIPE, R @ centroid + t),
        tf @ landmark_frame(LANDMARKS, VERTEBRA_RECIPE, centroid),
        atol=1e-9,
    )
    v, f = _box((10.0, 30.0, 20.0), ROT, CENTRE)
    np.testing.assert_allclose(
        inertia_frame(v @ R.T + t, f, reference=R @ VERTEBRA_REFERENCE_LPS),
        tf @ inertia_frame(v, f, reference=VERTEBRA_REFERENCE_LPS),
        atol=1e-6,
    )
