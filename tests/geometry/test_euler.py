import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fluorotrack.errors import InputError
from fluorotrack.geometry.euler import (
    PAPER_SEQUENCE,
    SEQUENCES,
    euler_from_matrix,
    matrix_from_euler,
)
from fluorotrack.geometry.transforms import make_transform


def axis_rotation(axis: str, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_sequences_listed():
    assert len(SEQUENCES) == 12
    assert len(set(SEQUENCES)) == 12
    assert PAPER_SEQUENCE == "yxz"
    for seq in SEQUENCES:
        assert seq[0] != seq[1] and seq[1] != seq[2]


@pytest.mark.parametrize("seq", SEQUENCES)
def test_intrinsic_definition(seq):
    """R = R_a(alpha) R_b(beta) R_c(gamma): intrinsic rotations about moving axes."""
    angles = np.array([25.0, 35.0, -50.0])
    expected = axis_rotation(seq[0], angles[0]) @ axis_rotation(seq[1], angles[1])
    expected = expected @ axis_rotation(seq[2], angles[2])
    np.testing.assert_allclose(matrix_from_euler(angles, seq), expected, atol=1e-14)
    np.testing.assert_allclose(euler_from_matrix(expected, seq), angles, atol=1e-10)


def test_paper_naming():
    """For "yxz": phi about y, theta about x, psi about z, in that order."""
    phi, theta, psi = 12.0, -7.0, 3.0
    R = axis_rotation("y", phi) @ axis_rotation("x", theta) @ axis_rotation("z", psi)
    np.testing.assert_allclose(euler_from_matrix(R), [phi, theta, psi], atol=1e-12)
    np.testing.assert_allclose(
        euler_from_matrix(R, degrees=False), np.radians([phi, theta, psi]), atol=1e-14
    )
    # a 4x4 transform's rotation block is used
    np.testing.assert_allclose(
        euler_from_matrix(make_transform(R, [1, 2, 3])), [phi, theta, psi], atol=1e-12
    )


@st.composite
def sequence_and_angles(draw):
    seq = draw(st.sampled_from(SEQUENCES))
    a = draw(st.floats(-179.0, 179.0))
    c = draw(st.floats(-179.0, 179.0))
    if seq[0] == seq[2]:  # proper Euler: middle in (0, 180), away from 0 and 180
        b = draw(st.floats(1.0, 179.0))
    else:  # Tait-Bryan: middle in (-90, 90), away from +-90
        b = draw(st.floats(-89.0, 89.0))
    return seq, np.array([a, b, c])


@settings(max_examples=300, deadline=None)
@given(sequence_and_angles())
def test_round_trip_all_sequences(case):
    seq, angles = case
    R = matrix_from_euler(angles, seq)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    back = euler_from_matrix(R, seq)
    np.testing.assert_allclose(back, angles, atol=1e-7)
    np.testing.assert_allclose(matrix_from_euler(back, seq), R, atol=1e-12)


def test_batched_shapes():
    rng = np.random.default_rng(3)
    angles = rng.uniform(-80, 80, size=(4, 5, 3))
    R = matrix_from_euler(angles, "zyx")
    assert R.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(euler_from_matrix(R, "zyx"), angles, atol=1e-9)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_gimbal_lock_is_silent_and_exact(seq):
    middle = 0.0 if seq[0] == seq[2] else 90.0
    R = matrix_from_euler([30.0, middle, 20.0], seq)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = euler_from_matrix(R, seq)
    assert back[2] == 0.0
    np.testing.assert_allclose(matrix_from_euler(back, seq), R, atol=1e-12)


def test_unknown_sequence_and_shape():
    with pytest.raises(InputError, match="intrinsic sequences"):
        matrix_from_euler([0, 0, 0], "xxy")
    with pytest.raises(InputError, match="expected shape"):
        euler_from_matrix(np.eye(2))
    # upper case is the same intrinsic sequence
    np.testing.assert_allclose(
        matrix_from_euler([10, 20, 30], "YXZ"), matrix_from_euler([10, 20, 30], "yxz")
    )


@settings(max_examples=200, deadline=None)
@given(
    seq=st.sampled_from(SEQUENCES),
    a=st.floats(-180.0, 180.0),
    b=st.floats(-1.0, 1.0),
    c=st.floats(-180.0, 180.0),
    near=st.sampled_from([0.0, 1e-9, 1e-6, 1e-3]),
)
def test_near_gimbal_lock_reproduces_the_rotation(seq, a, b, c, near):
    """Close to the singular middle angle the outer angles are ill-defined, the matrix is not."""
    lock = 0.0 if seq[0] == seq[2] else 90.0
    middle = lock + np.sign(b) * near if seq[0] != seq[2] else near
    R = matrix_from_euler([a, middle, c], seq)
    back = euler_from_matrix(R, seq)
    # within scipy's lock threshold (~1e-7 rad) the third angle is zeroed (documented)
    np.testing.assert_allclose(matrix_from_euler(back, seq), R, atol=2e-7)
    if near >= 1e-3:
        np.testing.assert_allclose(matrix_from_euler(back, seq), R, atol=1e-12)
