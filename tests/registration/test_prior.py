"""The pose prior term: its gradient, and a registration pulled towards a target."""

from __future__ import annotations

import numpy as np
import pytest

from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.registration.objective import central_difference_gradient
from fluorotrack.registration.prior import PosePrior
from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions
from fluorotrack.tracking.status import pose_jump


def _pose(params, centre=None):
    centre = np.zeros(3) if centre is None else centre
    return params_to_transform(np.asarray(params, dtype=np.float64), centre)


def test_gradient_matches_central_differences():
    rng = np.random.default_rng(4)
    centroids = [np.array([1.0, 2.0, 3.0]), np.array([-4.0, 0.5, 9.0]), np.zeros(3)]
    poses = [_pose(np.concatenate([rng.normal(0, 3, 3), rng.normal(0, 0.2, 3)]))
             for _ in centroids]
    targets = {0: _pose([0.5, -1.0, 2.0, 0.1, -0.05, 0.2]), 2: np.eye(4)}
    prior = PosePrior(centroids, targets, {0: 0.7, 2: 1.3}, sigma_mm=0.5, sigma_deg=0.5)
    value, grad = prior.value_and_grad(poses)
    assert value == pytest.approx(prior.value(poses)) and value < 0
    numeric = central_difference_gradient(prior, poses, centroids, step_mm=1e-4, step_rad=1e-6)
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-6)
    assert np.all(grad[1] == 0)  # no target: not pulled
    # one sigma away costs the bone's weight
    one = compose(_pose([0.5, 0, 0, 0, 0, 0]), targets[0])
    assert prior.bone_value(0, one) == pytest.approx(-0.7)
    c_world = targets[0][:3, :3] @ centroids[0] + targets[0][:3, 3]
    turned = compose(_pose([0, 0, 0, 0, 0, np.radians(0.5)], c_world), targets[0])
    assert prior.bone_value(0, turned) == pytest.approx(-0.7)
    with pytest.raises(ValueError):
        PosePrior(centroids, {}, {}, sigma_mm=0.0, sigma_deg=1.0)


@pytest.mark.parametrize("optimizer", ["fd", "analytic"])
def test_a_strong_prior_holds_the_registration_at_its_target(phantoms, lump, optimizer):
    cameras = phantoms.make_cameras(pixel=0.5)
    images = phantoms.render_images(cameras, {"lump": lump}, {"lump": np.eye(4)})
    opts = RegistrationOptions(similarity="pathlength", optimizer=optimizer, steps=(1.0, 0.5))
    registrar = FrameRegistrar(cameras, {"lump": lump}, options=opts)
    prepared = registrar.prepare(images, frame=0)
    start = _pose([1.5, -1.0, 0.5, 0.0, 0.0, 0.0])
    free = registrar.register(prepared, {"lump": start})
    target = _pose([2.0, -1.5, 1.0, 0.0, 0.0, 0.0])
    held = registrar.register(prepared, {"lump": start}, prior=PosePrior(
        [lump.centroid], {0: target}, {0: 1e3}, sigma_mm=0.1, sigma_deg=0.1))
    free_mm, _ = pose_jump(free.poses["lump"], np.eye(4), lump.centroid)
    held_mm, held_deg = pose_jump(held.poses["lump"], target, lump.centroid)
    assert free_mm < 0.5  # the image alone brings it back to the truth
    assert held_mm < 0.05 and held_deg < 0.05  # the prior keeps it at its target
    assert held.scores["lump"] < free.scores["lump"]
