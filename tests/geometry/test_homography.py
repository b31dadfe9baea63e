import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fluorotrack.errors import CalibrationError, InputError
from fluorotrack.geometry.homography import apply_homography, estimate_homography


def trapezoid(rng):
    """A mild projective distortion of a 1024 image, like an imperfectly aligned detector."""
    H = np.eye(3)
    H[:2, :2] += rng.normal(0, 0.02, (2, 2))
    H[:2, 2] = rng.normal(0, 10.0, 2)
    H[2, :2] = rng.normal(0, 2e-5, 2)
    return H


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(4, 30))
def test_recovers_homography(seed, n):
    rng = np.random.default_rng(seed)
    H = trapezoid(rng)
    src = rng.uniform(0, 1023, (n, 2))
    dst = apply_homography(H, src)
    H_est = estimate_homography(src, dst)
    assert H_est[2, 2] == 1.0
    np.testing.assert_allclose(H_est, H / H[2, 2], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(apply_homography(H_est, src), dst, atol=1e-8)


def test_apply_and_inverse(rng):
    H = trapezoid(rng)
    uv = rng.uniform(0, 1023, (10, 2))
    back = apply_homography(np.linalg.inv(H), apply_homography(H, uv))
    np.testing.assert_allclose(back, uv, atol=1e-9)
    np.testing.assert_array_equal(apply_homography(np.eye(3), uv), uv)
    assert apply_homography(H, uv.reshape(2, 5, 2)).shape == (2, 5, 2)
    # a point mapped to infinity
    H_inf = np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 0]])
    assert np.all(np.isnan(apply_homography(H_inf, [[0.0, 5.0]])))


def test_degenerate_inputs(rng):
    src = rng.uniform(0, 1023, (3, 2))
    with pytest.raises(CalibrationError, match="at least 4"):
        estimate_homography(src, src)
    line = np.column_stack([np.arange(6.0), 2 * np.arange(6.0)])
    with pytest.raises(CalibrationError, match="degenerate"):
        estimate_homography(line, line + 1.0)
    three_on_a_line = np.array([[0.0, 0], [1, 1], [2, 2], [5, 0]])
    with pytest.raises(CalibrationError, match="degenerate"):
        estimate_homography(three_on_a_line, three_on_a_line * 2.0)
    with pytest.raises(InputError, match="differ"):
        estimate_homography(rng.uniform(0, 10, (5, 2)), rng.uniform(0, 10, (4, 2)))
