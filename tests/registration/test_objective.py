"""The objective object: the Term protocol, the sum of terms and the gradient helpers."""

from __future__ import annotations

import numpy as np
import pytest

from fluorotrack.geometry.transforms import make_transform, rotation_from_rotvec
from fluorotrack.registration.objective import (
    FrameObjective,
    Term,
    central_difference_gradient,
    perturbed_poses,
    point_pose_gradient,
    world_centres,
)


class _Springs:
    """Each bone's points pulled towards fixed targets: value = -sum |X - Y|^2 / 2."""

    def __init__(self, points: list[np.ndarray], targets: list[np.ndarray],
                 centroids: list[np.ndarray], only: int | None = None) -> None:
        self.points, self.targets, self.centroids, self.only = points, targets, centroids, only

    def _world(self, i: int, tf: np.ndarray) -> np.ndarray:
        return self.points[i] @ tf[:3, :3].T + tf[:3, 3]

    def value(self, poses):  # noqa: ANN001, ANN201
        return self.value_and_grad(poses)[0]

    def value_and_grad(self, poses):  # noqa: ANN001, ANN201
        centres = world_centres(poses, self.centroids)
        grad = np.zeros((len(poses), 6))
        total = 0.0
        for i, tf in enumerate(poses):
            if self.only is not None and i != self.only:
                continue
            X = self._world(i, tf)
            diff = X - self.targets[i]
            total -= 0.5 * float((diff * diff).sum())
            grad[i] = point_pose_gradient(X, -diff, centres[i])
        return total, grad


def _scene(seed: int):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    points = [rng.normal(scale=10.0, size=(30, 3)) + rng.normal(scale=30, size=3)
              for _ in range(3)]
    centroids = [p.mean(axis=0) for p in points]
    targets = [p + rng.normal(scale=2.0, size=p.shape) for p in points]
    poses = [make_transform(rotation_from_rotvec(rng.normal(scale=0.3, size=3)),
                            rng.normal(scale=5.0, size=3)) for _ in range(3)]
    return points, centroids, targets, poses


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_point_gradient_matches_central_differences(seed: int) -> None:
    points, centroids, targets, poses = _scene(seed)
    term = _Springs(points, targets, centroids)
    assert isinstance(term, Term)
    _, grad = term.value_and_grad(poses)
    numeric = central_difference_gradient(term, poses, centroids)
    scale = np.abs(numeric).max()
    assert np.allclose(grad, numeric, rtol=1e-3, atol=1e-6 * scale)


def test_frame_objective_is_the_weighted_sum() -> None:
    points, centroids, targets, poses = _scene(3)
    a = _Springs(points, targets, centroids, only=0)
    b = _Springs(points, targets, centroids, only=2)
    total = FrameObjective([(2.0, a), (0.5, b), (0.0, b)], n_bones=3)
    value, grad = total.value_and_grad(poses)
    va, ga = a.value_and_grad(poses)
    vb, gb = b.value_and_grad(poses)
    assert value == pytest.approx(2.0 * va + 0.5 * vb)
    assert total.value(poses) == pytest.approx(value)
    assert np.allclose(grad, 2.0 * ga + 0.5 * gb)
    assert np.all(grad[1] == 0.0)


def test_perturbation_rotates_about_the_centroid() -> None:
    points, centroids, _, poses = _scene(4)
    centres = world_centres(poses, centroids)
    p = np.zeros((3, 6))
    p[1, 3:] = [0.2, -0.1, 0.3]
    moved = perturbed_poses(poses, centres, p)
    assert np.allclose(world_centres(moved, centroids), centres)
    assert np.allclose(moved[0], poses[0]) and np.allclose(moved[2], poses[2])
    assert not np.allclose(moved[1], poses[1])
