import math

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.evaluation.markers import marker_truth, match_beads
from fluorotrack.geometry.camera import Camera, projection_from_krt

SIZE = 200


def _camera(name, yaw_deg):
    a = math.radians(yaw_deg)
    # looks along +z rotated about y; source 800 mm from the origin
    r = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    k = np.array([[1600.0, 0, SIZE / 2], [0, 1600.0, SIZE / 2], [0, 0, 1]])
    t = np.array([0.0, 0.0, 800.0])
    return Camera(name, projection_from_krt(k, r, t), SIZE, SIZE)


CAMERAS = {"cam1": _camera("cam1", -45.0), "cam2": _camera("cam2", 45.0)}
BEADS = {
    "A": np.array([[-25.0, -20, 0], [-10.0, -8.0, 2.0], [-20.0, 10.0, 6.0], [0.0, 5.0, -12.0]]),
    "B": np.array([[20.0, 20, 0], [30.0, -5.0, 5.0], [10.0, 30.0, -6.0], [28.0, 25.0, 9.0]]),
}


def _pose(k):
    c, s = math.cos(0.02 * k), math.sin(0.02 * k)
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    out[:3, 3] = [0.4 * k, -0.3 * k, 0.2 * k]
    return out


def _render(camera, points, radius_px):
    vv, uu = np.mgrid[0:SIZE, 0:SIZE].astype(np.float64)
    img = np.full((SIZE, SIZE), 3000.0)
    for u, v in camera.project(points):
        img -= 1200.0 * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * (radius_px / 1.3) ** 2))
    return np.clip(img + np.random.default_rng(0).normal(0, 10, img.shape), 0, 65535).astype(
        np.uint16
    )


class Frames:
    def __init__(self, camera):
        self.camera = camera

    def read(self, k):
        pts = np.concatenate([(_pose(k)[:3, :3] @ b.T).T + _pose(k)[:3, 3] for b in BEADS.values()])
        return _render(self.camera, pts, 2.0)


def test_marker_truth_recovers_poses():
    frames = {c: Frames(cam) for c, cam in CAMERAS.items()}
    initial = {b: _pose(0) @ np.array([[1, 0, 0, 1.5], [0, 1, 0, -1.0], [0, 0, 1, 0.5],
                                        [0, 0, 0, 1.0]]) for b in BEADS}
    truth = marker_truth(frames, 4, CAMERAS, BEADS, initial, bead_diameter_mm=2.0, gate_px=12.0)
    assert truth.unfitted == {"A": [], "B": []}
    assert len(truth.fits) == 8
    for bone in BEADS:
        for k in range(4):
            est = truth.poses[bone][k]
            np.testing.assert_allclose(est[:3, 3], _pose(k)[:3, 3], atol=0.05)
            np.testing.assert_allclose(est[:3, :3], _pose(k)[:3, :3], atol=2e-3)
    summary = truth.summary()
    assert summary["residual_rms_mm"] < 0.05
    assert summary["reprojection_rms_px"] < 0.3
    assert summary["bones"]["A"]["frames"] == 4


def test_unpredictable_bone_and_matching():
    with pytest.raises(InputError, match="initial_pose"):
        marker_truth({}, 1, CAMERAS, BEADS, {"A": np.eye(4)}, bead_diameter_mm=2.0)
    pred = np.array([[10.0, 10.0], [50.0, 50.0], [np.nan, np.nan]])
    det = np.array([[51.0, 50.0], [11.0, 9.0], [200.0, 200.0]])
    got = match_beads(pred, det, gate_px=3.0)
    np.testing.assert_array_equal(got[:2], [[11.0, 9.0], [51.0, 50.0]])
    assert np.all(np.isnan(got[2]))
