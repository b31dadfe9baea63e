"""The joint analytic solver: chain rule to its parameters, L-BFGS-B over levels, options."""

from __future__ import annotations

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import make_transform, rotation_from_rotvec
from fluorotrack.registration.objective import point_pose_gradient, world_centres
from fluorotrack.registration.options import RegistrationOptions
from fluorotrack.registration.solver import Level, PoseParameters, left_jacobian, solve_levels


class _Springs:
    """Bone points pulled to targets: value = -sum |X - Y|^2 / 2, maximum at the targets."""

    def __init__(self, points, targets, centroids):  # noqa: ANN001
        self.points, self.targets, self.centroids = points, targets, centroids

    def value(self, poses):  # noqa: ANN001, ANN201
        return self.value_and_grad(poses)[0]

    def value_and_grad(self, poses):  # noqa: ANN001, ANN201
        centres = world_centres(poses, self.centroids)
        grad = np.zeros((len(poses), 6))
        total = 0.0
        for i, tf in enumerate(poses):
            X = self.points[i] @ tf[:3, :3].T + tf[:3, 3]
            diff = X - self.targets[i]
            total -= 0.5 * float((diff * diff).sum())
            grad[i] = point_pose_gradient(X, -diff, centres[i])
        return total, grad


def _problem(seed: int):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    points = [rng.normal(scale=15.0, size=(40, 3)) for _ in range(2)]
    centroids = [p.mean(axis=0) for p in points]
    truth = [make_transform(rotation_from_rotvec(rng.normal(scale=0.2, size=3)),
                            rng.normal(scale=3.0, size=3)) for _ in range(2)]
    targets = [p @ tf[:3, :3].T + tf[:3, 3] for p, tf in zip(points, truth, strict=True)]
    tf0 = [np.eye(4), np.eye(4)]
    params = PoseParameters(tf0, world_centres(tf0, centroids), np.array([12.0, 20.0]))
    return _Springs(points, targets, centroids), params, truth


def test_left_jacobian_composes_rotations() -> None:
    rng = np.random.default_rng(0)
    for w in (rng.normal(size=3), np.array([1e-8, 0.0, 0.0]), np.array([0.0, 2.5, 0.3])):
        dv = 1e-6 * rng.normal(size=3)
        lhs = rotation_from_rotvec(w + dv)
        rhs = rotation_from_rotvec(left_jacobian(w) @ dv) @ rotation_from_rotvec(w)
        assert np.abs(lhs - rhs).max() < 1e-11


@pytest.mark.parametrize("seed", [1, 2])
def test_chain_rule_matches_differences_of_the_parameters(seed: int) -> None:
    term, params, _ = _problem(seed)
    x = np.random.default_rng(seed).normal(scale=[2, 2, 2, 8, 8, 8] * 2)
    grad = params.chain(x, term.value_and_grad(params.poses(x))[1])
    numeric = np.zeros_like(x)
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = 1e-5
        numeric[k] = (term.value(params.poses(x + e)) - term.value(params.poses(x - e))) / 2e-5
    assert np.allclose(grad, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())


def test_solve_levels_reaches_the_maximum() -> None:
    term, params, truth = _problem(3)
    started = []
    out = solve_levels(params, [Level("a", term, step=2.0, ftol=1e-10, xtol=1e-6,
                                      start=started.append),
                                Level("b", term, step=0.25, ftol=1e-14, xtol=1e-9,
                                      max_iterations=200)])
    assert out.converged and len(out.stages) == 2 and len(started) == 1
    for tf, expected in zip(params.poses(out.x), truth, strict=True):
        assert np.abs(tf - expected).max() < 1e-5


def test_fixed_bones_have_no_parameters_and_keep_their_pose() -> None:
    term, full, truth = _problem(4)
    params = PoseParameters(full.initial, full.centres, full.radius, free=[1])
    assert params.size == 6
    out = solve_levels(params, [Level("a", term, step=2.0, ftol=1e-14, xtol=1e-9,
                                      max_iterations=200)])
    poses = params.poses(out.x)
    assert poses[0] is full.initial[0]  # the fixed bone's pose itself, not a recomputation
    assert np.abs(poses[1] - truth[1]).max() < 1e-5  # the free one reaches its optimum
    x = np.random.default_rng(4).normal(scale=[2, 2, 2, 8, 8, 8])
    grad = params.chain(x, term.value_and_grad(params.poses(x))[1])
    numeric = np.array([(term.value(params.poses(x + e)) - term.value(params.poses(x - e)))
                        / 2e-5 for e in 1e-5 * np.eye(6)])
    assert np.allclose(grad, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())


def test_optimizer_option() -> None:
    assert not RegistrationOptions(similarity="drr").use_analytic([True])  # default fd
    drr = RegistrationOptions(similarity="drr", optimizer="auto")
    assert drr.use_analytic([True, True])
    assert not drr.use_analytic([True, False])
    assert not RegistrationOptions(similarity="drr", optimizer="fd").use_analytic([True])
    assert not RegistrationOptions(similarity="pathlength").use_analytic([False])
    with pytest.raises(InputError, match="analytic"):
        RegistrationOptions(similarity="paper", optimizer="analytic").use_analytic([True])
    with pytest.raises(InputError, match="optimizer"):
        RegistrationOptions(optimizer="newton")
