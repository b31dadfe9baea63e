import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import (
    apply_transform,
    compose,
    invert_transform,
    make_transform,
    params_to_transform,
    rotation_angle_deg,
    rotation_from_rotvec,
    rotvec_from_rotation,
    transform_to_params,
)

finite = st.floats(-1e3, 1e3, allow_nan=False)
# rotation vectors with angle < pi - 1e-3 (the rotvec of angle pi is not unique)
rotvecs = (
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0, np.pi - 1e-3))
    .filter(lambda a: np.linalg.norm(a[:3]) > 1e-3)
    .map(lambda a: np.array(a[:3]) / np.linalg.norm(a[:3]) * a[3])
)


def random_tfs(rng, n):
    return make_transform(
        Rotation.random(n, random_state=rng).as_matrix(), rng.normal(scale=100.0, size=(n, 3))
    )


def test_make_transform_batch_and_broadcast(rng):
    R = Rotation.random(5, random_state=rng).as_matrix()
    tf = make_transform(R, [1.0, 2.0, 3.0])
    assert tf.shape == (5, 4, 4)
    np.testing.assert_array_equal(tf[:, 3], np.tile([0, 0, 0, 1.0], (5, 1)))
    np.testing.assert_array_equal(tf[:, :3, 3], np.tile([1.0, 2.0, 3.0], (5, 1)))
    np.testing.assert_array_equal(tf[:, :3, :3], R)


def test_invert_and_compose(rng):
    tfs = random_tfs(rng, 7)
    inv = invert_transform(tfs)
    np.testing.assert_allclose(tfs @ inv, np.broadcast_to(np.eye(4), (7, 4, 4)), atol=1e-12)
    a, b, c = random_tfs(rng, 3)
    np.testing.assert_allclose(compose(a, b, c), a @ b @ c, atol=1e-10)
    np.testing.assert_allclose(compose(a), a)
    # broadcast a batch against one transform
    np.testing.assert_allclose(compose(tfs, a), tfs @ a, atol=1e-10)
    with pytest.raises(InputError):
        compose()


def test_apply_transform_shapes(rng):
    tfs = random_tfs(rng, 4)
    pts = rng.normal(scale=50, size=(10, 3))
    one = apply_transform(tfs[0], pts)
    assert one.shape == (10, 3)
    expected = (tfs[0] @ np.column_stack([pts, np.ones(10)]).T).T[:, :3]
    np.testing.assert_allclose(one, expected, atol=1e-10)
    batch = apply_transform(tfs, pts)
    assert batch.shape == (4, 10, 3)
    for f in range(4):
        np.testing.assert_allclose(batch[f], apply_transform(tfs[f], pts), atol=1e-12)
    # per-frame points
    per_frame = apply_transform(tfs, np.stack([pts] * 4))
    np.testing.assert_allclose(per_frame, batch, atol=1e-12)
    # a single point
    np.testing.assert_allclose(apply_transform(tfs[0], pts[0]), one[0], atol=1e-12)


@pytest.mark.parametrize(
    ("func", "args"),
    [
        (apply_transform, (np.eye(4), np.zeros((5, 2)))),
        (apply_transform, (np.eye(3), np.zeros((5, 3)))),
        (make_transform, (np.eye(3), np.zeros(2))),
        (invert_transform, (np.eye(3),)),
        (params_to_transform, (np.zeros(5), np.zeros(3))),
        (params_to_transform, (np.zeros(6), np.zeros((2, 3)))),
        (rotation_from_rotvec, ([np.nan, 0, 0],)),
    ],
)
def test_bad_shapes_raise(func, args):
    with pytest.raises(InputError, match="expected shape|NaN"):
        func(*args)


@settings(max_examples=60, deadline=None)
@given(rv=rotvecs)
def test_rotvec_round_trip(rv):
    R = rotation_from_rotvec(rv)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(rotvec_from_rotation(R), rv, atol=1e-9)
    assert rotation_angle_deg(R) == pytest.approx(np.degrees(np.linalg.norm(rv)), abs=1e-9)


def test_rotvec_batched(rng):
    rv = rng.normal(size=(2, 3, 3))
    R = rotation_from_rotvec(rv)
    assert R.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(R[1, 2], rotation_from_rotvec(rv[1, 2]), atol=1e-14)
    back = rotation_from_rotvec(rotvec_from_rotation(R))
    np.testing.assert_allclose(back, R, atol=1e-12)
    # transforms accepted too
    ang = rotation_angle_deg(make_transform(R, np.zeros(3)))
    assert ang.shape == (2, 3)


def test_rotation_angle_small_angles_accurate():
    for angle in (1e-9, 1e-6, 1e-3):
        R = rotation_from_rotvec([0.0, 0.0, np.radians(angle)])
        assert rotation_angle_deg(R) == pytest.approx(angle, rel=1e-6)
    assert rotation_angle_deg(np.eye(3)) == 0.0


@settings(max_examples=60, deadline=None)
@given(
    t=st.tuples(finite, finite, finite),
    rv=rotvecs,
    c=st.tuples(finite, finite, finite),
)
def test_params_round_trip(t, rv, c):
    params = np.concatenate([t, rv])
    tf = params_to_transform(params, c)
    np.testing.assert_allclose(transform_to_params(tf, c), params, atol=1e-8)
    # the map is x -> R (x - c) + c + t
    x = np.array([[1.0, -2.0, 3.0], [10.0, 20.0, -30.0]])
    R = rotation_from_rotvec(rv)
    expected = (x - c) @ R.T + np.asarray(c) + t
    np.testing.assert_allclose(apply_transform(tf, x), expected, atol=1e-9)


def test_params_about_centre(rng):
    c = np.array([10.0, -20.0, 300.0])
    np.testing.assert_allclose(params_to_transform(np.zeros(6), c), np.eye(4), atol=1e-15)
    # a pure rotation keeps the centre fixed
    tf = params_to_transform([0, 0, 0, 0.2, -0.1, 0.3], c)
    np.testing.assert_allclose(apply_transform(tf, c), c, atol=1e-12)
    # a pure translation moves the centre by t
    tf = params_to_transform([1, 2, 3, 0.2, -0.1, 0.3], c)
    np.testing.assert_allclose(apply_transform(tf, c), c + [1, 2, 3], atol=1e-12)
    # batched
    p = rng.normal(scale=0.3, size=(8, 6))
    tfs = params_to_transform(p, c)
    assert tfs.shape == (8, 4, 4)
    np.testing.assert_allclose(transform_to_params(tfs, c), p, atol=1e-12)
