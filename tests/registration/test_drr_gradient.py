"""The ``drr`` term's analytic gradient against central differences, and its value."""

from __future__ import annotations

import numpy as np
import pytest

from fluorotrack.registration.drr_gradient import DrrTerm
from fluorotrack.registration.objective import central_difference_gradient
from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions


@pytest.fixture(scope="module")
def scene(phantoms):  # noqa: ANN001, ANN201
    """Two overlapping bones with volumes, frames ray-cast at the truth, a drr term."""
    cameras = phantoms.make_cameras(size=(200, 200), pixel=1.0)
    bones = {"a": phantoms.make_bone("a", offset=(0.0, -12.0, -14.0)),
             "b": phantoms.make_bone("b", offset=(0.0, 12.0, 14.0))}
    truth = {n: np.eye(4) for n in bones}
    images = phantoms.render_images(cameras, bones, truth, seed=3)
    opts = RegistrationOptions(similarity="drr", drr_coarse_pixel_mm=0.0, drr_pixel_mm=1.0)
    registrar = FrameRegistrar(cameras, bones, options=opts,
                               volumes={n: phantoms.hu_volume(b) for n, b in bones.items()})
    prepared = registrar.prepare(images, frame=0)
    rng = np.random.default_rng(5)
    start = [phantoms.perturb(np.eye(4), b.centroid, rng) for b in bones.values()]
    sim = registrar.drr.similarity(prepared.frames, prepared.full_scale, start, coarse=False)
    centroids = [b.centroid for b in bones.values()]
    return DrrTerm(sim, centroids, start), sim, centroids, start


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drr_gradient_matches_central_differences(phantoms, scene, seed: int) -> None:
    """Relative error <= 1e-3 per component (norm-relative where a component is ~0)."""
    term, _, centroids, start = scene
    rng = np.random.default_rng(seed)
    bones = scene[0].n_bones
    poses = [phantoms.perturb(start[i], centroids[i], rng, mm=1.0, deg=1.0)
             for i in range(bones)]
    value, grad = term.value_and_grad(poses)
    assert value == pytest.approx(term.value(poses), abs=1e-12)
    numeric = central_difference_gradient(term, poses, centroids, step_mm=2e-5,
                                          step_rad=2e-7)
    for i in range(bones):
        scale = np.abs(numeric[i]).max()
        for k in range(6):
            err = abs(grad[i, k] - numeric[i, k])
            assert err <= 1e-3 * max(abs(numeric[i, k]), 1e-2 * scale), (i, k, grad, numeric)


def test_drr_value_is_the_similarity_of_the_bones_in_view(phantoms, scene) -> None:
    """Neighbours held at the same context poses: DrrSimilarity's score, up to borders."""
    term, sim, centroids, start = scene
    rng = np.random.default_rng(7)
    moved = [phantoms.perturb(start[i], centroids[i], rng, mm=0.5, deg=0.5)
             for i in range(term.n_bones)]
    sim.set_context(start)
    expected = [sim.camera_scores(i, moved[i]) for i in range(term.n_bones)]
    got = term.camera_scores(moved)
    for i in range(term.n_bones):
        for c, value in expected[i].items():
            assert got[i][c] == pytest.approx(value, abs=0.01), (i, c)


def test_drr_gradient_points_uphill(phantoms, scene) -> None:
    """A small step along the gradient raises the value (the solver's premise)."""
    from fluorotrack.registration.objective import perturbed_poses, world_centres

    term, _, centroids, start = scene
    value, grad = term.value_and_grad(start)
    step = 1e-2 * grad / np.abs(grad).max()
    moved = perturbed_poses(start, world_centres(start, centroids), step)
    assert term.value(moved) > value


def test_drr_gradient_is_bit_identical_for_any_thread_count(scene) -> None:
    """Fixed point blocks, added in order: the same bits with 1 thread or all of them."""
    import numba

    term, _, _, start = scene
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = term.value_and_grad(start)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = term.value_and_grad(start)
    finally:
        numba.set_num_threads(before)
    assert one[0] == many[0]
    assert np.array_equal(one[1], many[1])
