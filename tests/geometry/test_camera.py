import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fluorotrack.errors import CalibrationError, InputError
from fluorotrack.geometry.camera import (
    Camera,
    camera_centre,
    decompose_projection,
    dlt_from_projection,
    estimate_projection,
    normalize_projection,
    project_points,
    projection_from_dlt,
    projection_from_krt,
    refine_projection,
    reprojection_errors,
)

seeds = st.integers(0, 2**32 - 1)


def same_up_to_scale(P, Q):
    """Relative difference of two projection matrices after matching scale and sign."""
    P = P / np.linalg.norm(P)
    Q = Q / np.linalg.norm(Q)
    return min(np.linalg.norm(P - Q), np.linalg.norm(P + Q))


def homogeneous_w(P, points):
    return points @ P[2, :3] + P[2, 3]


@settings(max_examples=60, deadline=None)
@given(seed=seeds)
def test_p_dlt_krt_round_trip(seed, make_camera):
    rng = np.random.default_rng(seed)
    P, K, R, t, C = make_camera(rng)
    scale = rng.uniform(0.1, 10.0) * rng.choice([-1.0, 1.0])
    Ps = scale * P
    # P <-> DLT
    L = dlt_from_projection(Ps)
    assert L.shape == (11,)
    P_dlt = projection_from_dlt(L)
    assert P_dlt[2, 3] == 1.0
    assert same_up_to_scale(P_dlt, P) < 1e-12
    np.testing.assert_allclose(dlt_from_projection(P_dlt), L, rtol=1e-12, atol=1e-15)
    # P -> K, R, t (whatever the sign and scale of P)
    K2, R2, t2 = decompose_projection(Ps)
    assert np.allclose(np.tril(K2, -1), 0.0)
    assert np.all(np.diag(K2) > 0) and K2[2, 2] == 1.0
    np.testing.assert_allclose(R2 @ R2.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R2) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(K2, K, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(R2, R, atol=1e-10)
    np.testing.assert_allclose(t2, t, rtol=1e-9, atol=1e-7)
    # K, R, t -> P and the source position
    assert same_up_to_scale(projection_from_krt(K2, R2, t2), P) < 1e-12
    np.testing.assert_allclose(camera_centre(Ps), C, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(-R2.T @ t2, C, rtol=1e-10, atol=1e-8)
    # the DLT of a camera looking at the isocentre keeps w > 0 for imaged points
    pts = rng.uniform(-60, 60, size=(20, 3))
    assert np.all(homogeneous_w(P_dlt, pts) > 0)


def test_projection_matches_krt(rng, make_camera, make_points):
    P, K, R, t, C = make_camera(rng)
    pts = make_points(rng, 30)
    cam = (pts @ R.T + t) @ K.T
    uv = cam[:, :2] / cam[:, 2:3]
    np.testing.assert_allclose(project_points(P, pts), uv, rtol=1e-12)
    # points in front have positive depth and project inside a 1024 image
    assert np.all(cam[:, 2] > 0)
    assert np.all((uv > 0) & (uv < 1024))
    # any leading shape
    assert project_points(P, pts.reshape(5, 6, 3)).shape == (5, 6, 2)
    # a point on the source's principal plane has no pixel
    plane_pt = C + R[0] * 10.0
    assert np.all(np.isnan(project_points(P, plane_pt[None])))


def test_dlt_undefined_when_origin_on_principal_plane(rng, make_camera):
    P, K, R, t, C = make_camera(rng)
    # move the world origin onto the principal plane: translate so that t_z = 0
    P2 = projection_from_krt(K, R, np.array([t[0], t[1], 0.0]))
    with pytest.raises(InputError, match="principal plane"):
        dlt_from_projection(P2)


def test_dlt_sign_when_origin_behind_source(rng, make_camera):
    P, K, R, t, C = make_camera(rng)
    # world origin 3000 mm behind the source: the DLT form flips the sign of w
    shift = C + 3000.0 * (C / np.linalg.norm(C))
    P_shift = P @ np.array(
        [[1, 0, 0, shift[0]], [0, 1, 0, shift[1]], [0, 0, 1, shift[2]], [0, 0, 0, 1.0]]
    )
    pts = rng.uniform(-60, 60, size=(10, 3)) - shift  # the same imaged points, new frame
    P_dlt = projection_from_dlt(dlt_from_projection(P_shift))
    assert np.all(homogeneous_w(P_dlt, pts) < 0)
    np.testing.assert_allclose(project_points(P_dlt, pts), project_points(P_shift, pts), rtol=1e-10)
    # normalize_projection restores the sign rule from imaged points
    Pn = normalize_projection(P_dlt, pts)
    assert np.all(homogeneous_w(Pn, pts) > 0)
    assert np.linalg.norm(Pn[2, :3]) == pytest.approx(1.0)


def test_mirrored_camera_decomposition(rng, make_camera):
    P, K, R, t, C = make_camera(rng)
    flip = np.diag([-1.0, 1.0, 1.0])
    flip[0, 2] = 1023.0  # u -> 1023 - u: the image seen from behind the detector
    Pm = flip @ P
    assert np.linalg.det(Pm[:, :3]) < 0
    K2, R2, t2 = decompose_projection(Pm)
    assert np.all(np.diag(K2) > 0) and np.linalg.det(R2) == pytest.approx(1.0)
    assert same_up_to_scale(projection_from_krt(K2, R2, t2), Pm) < 1e-12
    pts = rng.uniform(-60, 60, size=(10, 3))
    assert np.all(pts @ R2[2] + t2[2] < 0)  # documented: imaged points at negative depth
    np.testing.assert_allclose(camera_centre(Pm), C, rtol=1e-10, atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(seed=seeds)
def test_estimate_projection_exact_on_noise_free_points(seed, make_camera, make_points):
    rng = np.random.default_rng(seed)
    P, *_ = make_camera(rng)
    pts = make_points(rng, int(rng.integers(6, 60)))
    uv = project_points(P, pts)
    for refine in (False, True):
        P_est = estimate_projection(pts, uv, refine=refine)
        assert same_up_to_scale(P_est, P) < 1e-9
        assert np.max(reprojection_errors(P_est, pts, uv)) < 1e-6
        assert np.linalg.norm(P_est[2, :3]) == pytest.approx(1.0)
        w = homogeneous_w(P_est, pts)
        assert np.all(w > 0)
        # w is the depth in mm along the principal axis
        _, R, t = decompose_projection(P)
        np.testing.assert_allclose(w, pts @ R[2] + t[2], rtol=1e-8)


def test_refinement_reduces_reprojection_error(rng, make_camera, make_points):
    P, *_ = make_camera(rng)
    pts = make_points(rng, 200)
    uv = project_points(P, pts) + rng.normal(scale=0.5, size=(200, 2))
    linear = estimate_projection(pts, uv, refine=False)
    refined = estimate_projection(pts, uv)
    e_lin = np.sqrt(np.mean(reprojection_errors(linear, pts, uv) ** 2))
    e_ref = np.sqrt(np.mean(reprojection_errors(refined, pts, uv) ** 2))
    assert e_ref <= e_lin + 1e-12
    # noise of 0.5 px per axis: the fit residual is below the noise level
    assert 0.3 < e_ref < 0.75
    again = refine_projection(linear, pts, uv)
    assert same_up_to_scale(again, refined) < 1e-6
    # the true camera is recovered to well within the noise
    test_pts = make_points(rng, 100)
    err = np.linalg.norm(project_points(refined, test_pts) - project_points(P, test_pts), axis=1)
    assert np.mean(err) < 0.2
    assert np.max(err) < 0.5


def test_degenerate_calibrations_raise(rng, make_camera, make_points):
    P, *_ = make_camera(rng)
    pts = make_points(rng, 5)
    with pytest.raises(CalibrationError, match="at least 6"):
        estimate_projection(pts, project_points(P, pts))
    plane = make_points(rng, 30)
    plane[:, 2] = 0.3 * plane[:, 0] - 0.1 * plane[:, 1] + 5.0
    with pytest.raises(CalibrationError, match="coplanar"):
        estimate_projection(plane, project_points(P, plane))
    line = np.outer(np.linspace(-50, 50, 10), [0.3, 0.5, 0.8])
    with pytest.raises(CalibrationError, match="collinear"):
        estimate_projection(line, project_points(P, line))
    pts = make_points(rng, 10)
    with pytest.raises(CalibrationError, match="image points"):
        estimate_projection(pts, np.tile([100.0, 200.0], (10, 1)))
    with pytest.raises(InputError, match="10 3D points but 9"):
        estimate_projection(pts, project_points(P, pts)[:9])
    with pytest.raises(InputError, match="expected shape"):
        estimate_projection(pts[:, :2], project_points(P, pts))


def test_camera_object(rng, make_camera, make_points):
    P, K, R, t, C = make_camera(rng)
    cam = Camera("cam1", P, 1024, 1024)
    with pytest.raises(ValueError, match="read-only"):
        cam.P[0, 0] = 1.0
    pts = make_points(rng, 7)
    np.testing.assert_array_equal(cam.project(pts), project_points(P, pts))
    np.testing.assert_allclose(cam.source_position, C, rtol=1e-10)
    K2, R2, t2 = cam.krt()
    np.testing.assert_allclose(K2, K, rtol=1e-9)
    uv = cam.project(pts)
    d = cam.ray_directions(uv)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # the rays from the source through the pixels pass through the points, forwards
    to_pts = pts - C
    lam = np.einsum("ij,ij->i", to_pts, d)
    assert np.all(lam > 0)
    np.testing.assert_allclose(C + lam[:, None] * d, pts, atol=1e-8)
    assert "cam1" in repr(cam)
    copy = pickle.loads(pickle.dumps(cam))
    np.testing.assert_array_equal(copy.P, cam.P)
    assert not copy.P.flags.writeable and copy.width == 1024 and copy.name == "cam1"
    with pytest.raises(InputError, match="width"):
        Camera("cam1", P, 0, 1024)
    with pytest.raises(InputError, match="height"):
        Camera("cam1", P, 1024, 10.5)
    with pytest.raises(InputError, match="cam2: P"):
        Camera("cam2", P[:2], 1024, 1024)
    with pytest.raises(InputError, match="singular"):
        Camera("cam2", np.zeros((3, 4)), 1024, 1024)


def test_negative_scale_inputs_follow_the_sign_rule(rng, make_camera, make_points):
    P, *_ = make_camera(rng)
    pts = make_points(rng, 30)
    uv = project_points(P, pts) + rng.normal(scale=0.2, size=(30, 2))
    refined = refine_projection(-3.0 * P, pts, uv)
    assert np.all(homogeneous_w(refined, pts) > 0)
    assert np.linalg.norm(refined[2, :3]) == pytest.approx(1.0)
    # a Camera with -P projects the same pixels but its rays point the other way
    cam, flipped = Camera("a", P, 1024, 1024), Camera("b", -P, 1024, 1024)
    np.testing.assert_allclose(flipped.project(pts), cam.project(pts), rtol=1e-12)
    np.testing.assert_allclose(flipped.source_position, cam.source_position, rtol=1e-12)
    np.testing.assert_allclose(flipped.ray_directions(uv), -cam.ray_directions(uv), atol=1e-12)
    for a, b in zip(flipped.krt(), cam.krt(), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_points_straddling_the_source_are_rejected(rng, make_camera, make_points):
    P, K, R, t, C = make_camera(rng)
    pts = make_points(rng, 10)
    mirrored = 2 * C - pts  # the point reflection through the source projects identically
    both = np.vstack([pts, mirrored])
    with pytest.raises(CalibrationError, match="both sides"):
        estimate_projection(both, project_points(P, both))


def test_planar_object_in_several_placements(rng, make_camera):
    """A planar L-frame is coplanar alone, but several tilted placements calibrate exactly."""
    from scipy.spatial.transform import Rotation

    P, *_ = make_camera(rng)
    grid = np.array([[x, y, 0.0] for x in range(0, 100, 20) for y in range(0, 100, 20)])
    grid -= grid.mean(axis=0)
    with pytest.raises(CalibrationError, match="several placements"):
        estimate_projection(grid, project_points(P, grid))
    placed = []
    for k in range(3):
        rot = Rotation.from_rotvec(rng.normal(scale=0.4, size=3)).as_matrix()
        placed.append(grid @ rot.T + rng.normal(scale=10.0, size=3) + [0, 0, 20.0 * k])
    pts = np.vstack(placed)
    P_est = estimate_projection(pts, project_points(P, pts))
    assert same_up_to_scale(P_est, P) < 1e-9
