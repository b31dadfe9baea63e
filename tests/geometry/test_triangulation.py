import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import project_points
from fluorotrack.geometry.triangulation import reprojection_rms, triangulate

seeds = st.integers(0, 2**32 - 1)


def views(rng, make_camera, n_views):
    dirs = [[1.0, 0.2, 0.1], [0.1, 1.0, -0.2], [0.5, -0.5, 0.7]][:n_views]
    return [make_camera(rng, np.array(d))[0] for d in dirs]


@settings(max_examples=25, deadline=None)
@given(seed=seeds, n_views=st.sampled_from([2, 3]), refine=st.booleans())
def test_exact_on_noise_free_points(seed, n_views, refine, make_camera, make_points):
    rng = np.random.default_rng(seed)
    Ps = views(rng, make_camera, n_views)
    pts = make_points(rng, 25)
    uv = np.stack([project_points(P, pts) for P in Ps])
    X = triangulate(Ps, uv, refine=refine)
    np.testing.assert_allclose(X, pts, rtol=0, atol=1e-9)
    assert np.all(reprojection_rms(Ps, X, uv) < 1e-7)


def test_visibility_and_nan_rows(rng, make_camera, make_points):
    Ps = views(rng, make_camera, 3)
    pts = make_points(rng, 6)
    uv = np.stack([project_points(P, pts) for P in Ps])
    uv[2, 0] = np.nan  # seen in views 0 and 1: still exact
    uv[1:, 1] = np.nan  # seen in view 0 only: NaN
    uv[:, 2] = np.nan  # seen nowhere: NaN
    uv[0, 3, 1] = np.nan  # one NaN coordinate counts as not seen
    X = triangulate(Ps, uv)
    np.testing.assert_allclose(X[[0, 3, 4, 5]], pts[[0, 3, 4, 5]], atol=1e-9)
    assert np.all(np.isnan(X[1])) and np.all(np.isnan(X[2]))
    rms = reprojection_rms(Ps, X, uv)
    assert np.isnan(rms[1]) and np.isnan(rms[2])
    assert np.all(rms[[0, 3, 4, 5]] < 1e-7)
    # a point seen by a single view still has a reprojection error
    assert reprojection_rms(Ps, pts, uv)[1] < 1e-7


def test_identical_cameras_give_nan(rng, make_camera, make_points):
    P = make_camera(rng)[0]
    pts = make_points(rng, 4)
    uv = np.stack([project_points(P, pts)] * 2)
    assert np.all(np.isnan(triangulate([P, 2.0 * P], uv)))


@pytest.mark.parametrize("angle_deg", [1.0, 5.0, 20.0])
def test_nearly_parallel_rays(rng, make_camera, make_points, angle_deg):
    a = np.radians(angle_deg)
    P1 = make_camera(rng, np.array([1.0, 0.0, 0.0]))[0]
    P2 = make_camera(rng, np.array([np.cos(a), np.sin(a), 0.0]))[0]
    pts = make_points(rng, 20)
    uv = np.stack([project_points(P, pts) for P in (P1, P2)])
    X = triangulate([P1, P2], uv)
    np.testing.assert_allclose(X, pts, atol=1e-8)
    # with 0.1 px noise the error grows like 1 / sin(angle) along the rays, but stays finite
    noisy = uv + rng.normal(scale=0.1, size=uv.shape)
    Xn = triangulate([P1, P2], noisy)
    err = np.linalg.norm(Xn - pts, axis=1)
    bound = 0.1 * 5 * 1500.0 / 6000.0 / np.sin(a)
    assert np.all(err < bound)


def test_refinement_reduces_reprojection_error(rng, make_camera, make_points):
    Ps = views(rng, make_camera, 3)
    pts = make_points(rng, 50)
    uv = np.stack([project_points(P, pts) for P in Ps])
    uv += rng.normal(scale=1.0, size=uv.shape)
    lin = triangulate(Ps, uv, refine=False)
    ref = triangulate(Ps, uv)
    r_lin = reprojection_rms(Ps, lin, uv)
    r_ref = reprojection_rms(Ps, ref, uv)
    assert np.all(r_ref <= r_lin + 1e-9)
    assert np.mean(r_ref) < np.mean(r_lin)
    # first-order optimality: the refined point is a stationary point of the pixel error
    for i in range(3):
        base = reprojection_rms(Ps, ref[i : i + 1], uv[:, i : i + 1])[0]
        for d in np.eye(3) * 1e-3:
            moved = reprojection_rms(Ps, ref[i : i + 1] + d, uv[:, i : i + 1])[0]
            assert moved >= base - 1e-9


def test_bad_inputs(rng, make_camera):
    Ps = views(rng, make_camera, 2)
    with pytest.raises(InputError, match="2 projections"):
        triangulate(Ps, np.zeros((3, 4, 2)))
    with pytest.raises(InputError, match="expected shape"):
        triangulate(Ps, np.zeros((2, 4)))
    with pytest.raises(InputError, match="infinite"):
        triangulate(Ps, np.full((2, 1, 2), np.inf))
    with pytest.raises(InputError, match="at least one"):
        triangulate([], np.zeros((0, 1, 2)))


def test_accepts_camera_objects(rng, make_camera, make_points):
    from fluorotrack.geometry.camera import Camera

    Ps = views(rng, make_camera, 2)
    cams = [Camera(f"cam{i + 1}", P, 1024, 1024) for i, P in enumerate(Ps)]
    pts = make_points(rng, 5)
    uv = np.stack([c.project(pts) for c in cams])
    np.testing.assert_allclose(triangulate(cams, uv), pts, atol=1e-9)
    assert np.all(reprojection_rms(cams, pts, uv) < 1e-7)
