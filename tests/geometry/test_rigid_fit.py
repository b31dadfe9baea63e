import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry.rigid_fit import RigidFit, fit_rigid
from fluorotrack.geometry.transforms import apply_transform, make_transform, rotation_angle_deg


def random_tf(rng):
    return make_transform(Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 200, 3))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 40))
def test_recovers_rigid_transform(seed, n):
    rng = np.random.default_rng(seed)
    tf = random_tf(rng)
    src = rng.normal(0, 30, (n, 3))
    fit = fit_rigid(src, apply_transform(tf, src))
    assert isinstance(fit, RigidFit)
    np.testing.assert_allclose(fit.tf_dst_src, tf, atol=1e-9)
    assert fit.residuals.shape == (n,)
    assert fit.rms < 1e-9 and fit.scale == 1.0


def test_similarity_and_residuals(rng):
    tf = random_tf(rng)
    src = rng.normal(0, 30, (12, 3))
    dst = 1.25 * apply_transform(tf, src)  # scale about the world origin
    fit = fit_rigid(src, dst, with_scale=True)
    assert fit.scale == pytest.approx(1.25, rel=1e-12)
    np.testing.assert_allclose(apply_transform(fit.tf_dst_src, src), dst, atol=1e-9)
    # without scale the residuals report the misfit, and rms is their RMS
    rigid = fit_rigid(src, dst)
    assert rigid.scale == 1.0
    np.testing.assert_allclose(
        rigid.residuals, np.linalg.norm(apply_transform(rigid.tf_dst_src, src) - dst, axis=1)
    )
    assert rigid.rms == pytest.approx(np.sqrt(np.mean(rigid.residuals**2)))
    assert rigid.rms > 1.0
    np.testing.assert_allclose(
        rigid.tf_dst_src[:3, :3] @ rigid.tf_dst_src[:3, :3].T, np.eye(3), atol=1e-12
    )


def test_weights_ignore_an_outlier(rng):
    tf = random_tf(rng)
    src = rng.normal(0, 30, (6, 3))
    dst = apply_transform(tf, src)
    dst[5] += [5.0, -3.0, 2.0]
    w = np.array([1.0, 1, 1, 1, 1, 0])
    fit = fit_rigid(src, dst, weights=w)
    np.testing.assert_allclose(fit.tf_dst_src, tf, atol=1e-9)
    assert fit.residuals[5] == pytest.approx(np.linalg.norm([5.0, -3.0, 2.0]))
    unweighted = fit_rigid(src, dst)
    assert rotation_angle_deg(unweighted.tf_dst_src[:3, :3].T @ tf[:3, :3]) > 1e-3


def test_noisy_fit_is_close(rng):
    tf = random_tf(rng)
    src = rng.normal(0, 30, (8, 3))
    dst = apply_transform(tf, src) + rng.normal(0, 0.1, (8, 3))
    fit = fit_rigid(src, dst)
    assert np.linalg.norm(fit.tf_dst_src[:3, 3] - tf[:3, 3]) < 0.5
    assert rotation_angle_deg(fit.tf_dst_src[:3, :3].T @ tf[:3, :3]) < 0.5
    assert 0.03 < fit.rms < 0.2


def test_bad_inputs(rng):
    src = rng.normal(0, 30, (4, 3))
    with pytest.raises(InputError, match="at least 3"):
        fit_rigid(src[:2], src[:2])
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="collinear"):
        fit_rigid(line, line + 1.0)
    with pytest.raises(InputError, match="collinear"):
        fit_rigid(src, np.zeros((4, 3)))
    with pytest.raises(InputError, match="differ"):
        fit_rigid(src, src[:3])
    with pytest.raises(InputError, match="weights"):
        fit_rigid(src, src, weights=[1.0, 1.0, 0.0, 0.0])
    with pytest.raises(InputError, match="weights"):
        fit_rigid(src, src, weights=[1.0, 1.0, 1.0, -1.0])
    with pytest.raises(InputError, match="NaN"):
        fit_rigid(src, np.full((4, 3), np.nan))


def test_mirrored_points_still_give_a_proper_rotation(rng):
    src = rng.normal(0, 30, (10, 3))
    dst = src * [-1.0, 1.0, 1.0]
    fit = fit_rigid(src, dst)
    assert np.linalg.det(fit.tf_dst_src[:3, :3]) == pytest.approx(1.0)
    assert fit.rms > 1.0
