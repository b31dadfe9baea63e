"""Analytic gradients of the pathlength and penalty terms against central differences.

The gradient's parametrisation is the objective terms' one: ``[t, w]`` at 0 of
``compose(params_to_transform(p, c_i), tf_i)`` with ``c_i`` the bone's world centroid.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.imaging.edges import to_8bit_float
from fluorotrack.models.sdf import SignedDistanceField
from fluorotrack.registration.objective import Term, central_difference_gradient
from fluorotrack.registration.pathlength_gradient import (
    PathLengthTerm,
    has_gradient,
    parts_adjoint,
    render_parts,
)
from fluorotrack.registration.penalty import PenetrationPenalty
from fluorotrack.registration.penalty_gradient import PenaltyTerm
from fluorotrack.registration.similarity import PathLengthSimilarity


def _centre(bone, tf):
    return tf[:3, :3] @ bone.centroid + tf[:3, 3]


def central_differences(term, poses, bones, h):
    """Central-difference gradient of ``term.value`` (n_bones, 6), steps ``h`` (mm and rad)."""
    return central_difference_gradient(term, poses, [b.centroid for b in bones],
                                       step_mm=h, step_rad=h)


def assert_gradient_close(analytic, numeric, rel=1e-3):
    """Relative error <= rel per component; norm-relative where a component is ~0."""
    scale = np.maximum(np.abs(numeric), 1e-2 * np.linalg.norm(numeric, axis=1, keepdims=True))
    assert np.all(np.abs(analytic - numeric) <= rel * scale + 1e-12), (analytic, numeric)


@pytest.fixture(scope="module")
def two_bones(phantoms):
    a = phantoms.make_bone("a")
    b = phantoms.make_bone("b", offset=(0.0, 0.0, 40.0))
    return a, b


@pytest.fixture(scope="module")
def attenuation(cameras, two_bones, phantoms):
    a, b = two_bones
    images = phantoms.render_images(cameras, {"a": a, "b": b}, {"a": np.eye(4), "b": np.eye(4)})
    return {c: cv2.GaussianBlur(-to_8bit_float(im), (0, 0), 1.0) for c, im in images.items()}


@pytest.mark.parametrize("sigma", [0.0, 2.0, 7.3])
def test_rendered_parts_are_opencvs_blur_and_sobel_and_their_adjoint_is_exact(sigma):
    rng = np.random.default_rng(0)
    image = rng.normal(size=(37, 52))
    blurred = image.astype(np.float32)
    if sigma > 0:
        blurred = cv2.GaussianBlur(blurred, (0, 0), sigmaX=sigma, sigmaY=sigma)
    expected = [cv2.Sobel(blurred, cv2.CV_32F, 1, 0, ksize=3),
                cv2.Sobel(blurred, cv2.CV_32F, 0, 1, ksize=3)]
    for got, want in zip(render_parts(image, sigma, "gradient"), expected, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(render_parts(image, sigma, "intensity")[0], blurred, atol=1e-5)
    for measure in ("gradient", "intensity"):
        grads = [rng.normal(size=image.shape) for _ in render_parts(image, sigma, measure)]
        forward = sum(float(np.sum(g * p))
                      for g, p in zip(grads, render_parts(image, sigma, measure), strict=True))
        backward = float(np.sum(image * parts_adjoint(grads, sigma, measure)))
        assert backward == pytest.approx(forward, rel=1e-12)


@pytest.mark.parametrize("measure", ["gradient", "intensity"])
def test_pathlength_term_value_is_the_similaritys_score(cameras, two_bones, attenuation,
                                                        phantoms, measure):
    rng = np.random.default_rng(3)
    initial = [phantoms.perturb(np.eye(4), b.centroid, rng) for b in two_bones]
    sim = PathLengthSimilarity(attenuation, cameras, list(two_bones), initial, sigma=2.0,
                               measure=measure)
    term = PathLengthTerm(sim)
    assert isinstance(term, Term)
    poses = [phantoms.perturb(tf, _centre(b, tf), rng, mm=1.0, deg=1.0)
             for tf, b in zip(initial, two_bones, strict=True)]
    expected = sum(sim.score(i, tf) for i, tf in enumerate(poses))
    assert term.value(poses) == pytest.approx(expected, rel=1e-5, abs=1e-6)
    value, _ = term.value_and_grad(poses)
    assert value == pytest.approx(term.value(poses), rel=1e-12)


@pytest.mark.parametrize("measure", ["gradient", "intensity"])
def test_pathlength_gradient_matches_central_differences(cameras, two_bones, attenuation,
                                                         phantoms, measure):
    rng = np.random.default_rng(11)
    initial = [phantoms.perturb(np.eye(4), b.centroid, rng) for b in two_bones]
    sim = PathLengthSimilarity(attenuation, cameras, list(two_bones), initial, sigma=2.0,
                               measure=measure)
    term = PathLengthTerm(sim)
    for _ in range(3):
        poses = [phantoms.perturb(tf, _centre(b, tf), rng, mm=1.5, deg=1.5)
                 for tf, b in zip(initial, two_bones, strict=True)]
        _, grad = term.value_and_grad(poses)
        # a tiny step: T is piecewise smooth (kinks where pixel centres cross edges)
        numeric = central_differences(term, poses, two_bones, 1e-7)
        assert np.linalg.norm(numeric) > 1e-3
        assert_gradient_close(grad, numeric)


def test_pathlength_term_of_some_bones_has_zero_rows_for_the_others(
        cameras, two_bones, attenuation):
    sim = PathLengthSimilarity(attenuation, cameras, list(two_bones), [np.eye(4), np.eye(4)])
    poses = [np.eye(4), np.eye(4)]
    poses[1] = compose(params_to_transform(np.array([0.5, 0, 0, 0, 0.01, 0]),
                                           _centre(two_bones[1], poses[1])), poses[1])
    value, grad = PathLengthTerm(sim, bones=[1]).value_and_grad(poses)
    assert value == pytest.approx(sim.score(1, poses[1]), rel=1e-5)
    assert np.all(grad[0] == 0) and np.any(grad[1] != 0)


def test_shell_model_has_no_analytic_gradient(cameras, two_bones, attenuation):
    sim = PathLengthSimilarity(attenuation, cameras, list(two_bones), [np.eye(4)] * 2,
                               shell_mm=1.5)
    assert not has_gradient(sim)
    with pytest.raises(ValueError, match="shell_mm"):
        PathLengthTerm(sim)


def test_sdf_gradient_matches_differences_of_queries(two_bones):
    a = two_bones[0]
    sdf = SignedDistanceField.from_mesh(a.vertices, a.faces, spacing=1.0)
    rng = np.random.default_rng(5)
    pts = a.vertices[rng.choice(len(a.vertices), 20)] + rng.normal(0, 2.0, (20, 3))
    pts = np.vstack([pts, sdf.origin - 3.0])  # one point outside the grid box
    h = 1e-6
    numeric = np.stack([(sdf.query(pts + h * e) - sdf.query(pts - h * e)) / (2 * h)
                        for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(sdf.gradient(pts), numeric, rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def overlapping(phantoms):
    a = phantoms.make_bone("a")
    b = phantoms.make_bone("b", offset=(0.0, 0.0, 17.0))
    penalty = PenetrationPenalty(sdf_spacing=0.5, tolerance=0.3)
    penalty.prepare([a, b])
    return a, b, penalty


def test_penalty_term_value_is_minus_the_weighted_depth(overlapping, phantoms):
    a, b, penalty = overlapping
    term = PenaltyTerm(penalty, [a, b], [(0, 1)], weight=2000.0)
    assert isinstance(term, Term)
    rng = np.random.default_rng(2)
    poses = [phantoms.perturb(np.eye(4), bone.centroid, rng, 0.5, 1.0) for bone in (a, b)]
    depth = penalty.depth(a, poses[0], b, poses[1])
    assert depth > 0
    assert term.value(poses) == pytest.approx(-2000.0 * depth, rel=1e-12)
    value, _ = term.value_and_grad(poses)
    assert value == pytest.approx(term.value(poses), rel=1e-12)
    apart = [np.eye(4), np.eye(4)]
    apart[1][:3, 3] = [0.0, 0.0, 200.0]
    value, grad = term.value_and_grad(apart)
    assert value == 0.0 and not np.any(grad)


def test_penalty_gradient_matches_central_differences(overlapping, phantoms):
    a, b, penalty = overlapping
    c = phantoms.make_bone("c", offset=(200.0, 0.0, 0.0))  # in no pair: zero row
    term = PenaltyTerm(penalty, [a, b, c], [(0, 1)], weight=2000.0)
    rng = np.random.default_rng(7)
    for _ in range(4):
        poses = [phantoms.perturb(np.eye(4), bone.centroid, rng, 1.0, 3.0)
                 for bone in (a, b, c)]
        value, grad = term.value_and_grad(poses)
        assert value < 0
        numeric = central_differences(term, poses, [a, b, c], 1e-6)
        assert_gradient_close(grad, numeric)
        assert not np.any(grad[2])


def test_slope_limit_scales_only_the_corners_position_gradient():
    from fluorotrack.registration._pathlength_kernels import path_length_adjoint

    uv = np.array([[2.0, 2.0], [30.0, 4.0], [6.0, 25.0]])
    depth = np.array([0.0, 40.0, 5.0])  # a steep plane: |grad z| > 1 mm per px
    faces = np.array([[0, 1, 2]])
    weights = np.ones((32, 32))
    exact, limited = np.zeros((3, 3)), np.zeros((3, 3))
    path_length_adjoint(uv, depth, faces, 0, 0, weights, exact)
    path_length_adjoint(uv, depth, faces, 0, 0, weights, limited, 0.5)
    m = np.array([uv[0] - uv[2], uv[1] - uv[2]])
    slope = np.linalg.norm(np.linalg.solve(m, depth[:2] - depth[2]))
    assert slope > 0.5
    np.testing.assert_allclose(limited[:, :2], exact[:, :2] * 0.5 / slope, rtol=1e-12)
    np.testing.assert_array_equal(limited[:, 2], exact[:, 2])


def test_tilt_limited_term_keeps_the_value(cameras, two_bones, attenuation):
    sim = PathLengthSimilarity(attenuation, cameras, list(two_bones), [np.eye(4)] * 2)
    poses = [np.eye(4), np.eye(4)]
    v_exact, g_exact = PathLengthTerm(sim).value_and_grad(poses)
    v_tilt, g_tilt = PathLengthTerm(sim, max_tilt_deg=80.0).value_and_grad(poses)
    assert v_tilt == v_exact
    assert np.all(np.isfinite(g_tilt)) and np.any(g_tilt != g_exact)
