"""Shared helpers for the geometry tests: realistic random X-ray cameras."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation


def xray_camera(rng: np.random.Generator, direction: np.ndarray | None = None):
    """Return (P, K, R, t, C) of a random realistic X-ray view of the isocentre (origin).

    Source 1000-1500 mm from the isocentre, focal length 6000-9000 px, principal point
    within 40 px of the centre of a 1024 x 1024 image, slight anisotropy and skew.
    """
    if direction is None:
        direction = rng.normal(size=3)
    direction = np.asarray(direction, dtype=float)
    direction /= np.linalg.norm(direction)
    dist = rng.uniform(1000.0, 1500.0)
    C = dist * direction + rng.normal(scale=20.0, size=3)
    z = -direction  # principal axis towards the isocentre
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R0 = np.vstack([x, y, z])
    roll = Rotation.from_rotvec(z * rng.uniform(-np.pi, np.pi)).as_matrix()
    R = R0 @ roll.T  # rotate the image axes about the principal axis
    R = Rotation.from_matrix(R).as_matrix()
    f = rng.uniform(6000.0, 9000.0)
    K = np.array(
        [
            [f, rng.normal(scale=2.0), 511.5 + rng.uniform(-40, 40)],
            [0.0, f * rng.uniform(0.99, 1.01), 511.5 + rng.uniform(-40, 40)],
            [0.0, 0.0, 1.0],
        ]
    )
    t = -R @ C
    P = K @ np.column_stack([R, t])
    return P, K, R, t, C


def volume_points(rng: np.random.Generator, n: int, half_size: float = 60.0) -> np.ndarray:
    """Random points in a cube around the isocentre, mm."""
    return rng.uniform(-half_size, half_size, size=(n, 3))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20150101)


@pytest.fixture(scope="session")
def make_camera():
    return xray_camera


@pytest.fixture(scope="session")
def make_points():
    return volume_points
