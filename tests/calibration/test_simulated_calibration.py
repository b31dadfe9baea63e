"""Calibration of the simulator's ``calibration`` preset (real-CT background, noise)."""

import tomllib

import numpy as np
import pytest

from fluorotrack.calibration.layout import read_calibration
from fluorotrack.calibration.solve import CalibrationOptions, calibrate
from fluorotrack.geometry.camera import project_points
from fluorotrack.geometry.homography import apply_homography


@pytest.mark.slow
def test_simulated_tilted_calibration(simulated_trial):
    # Binning 4 (672 x 552 px of 0.64 mm) keeps the render and the fit short; the preset's
    # default binning 2 is measured in docs/calibration.md.
    folder = simulated_trial("calibration", binning=4, tilt_deg=3.0)
    layout = read_calibration(folder / "calibration")
    result = calibrate(layout, CalibrationOptions(holdout_folds=3))
    truth = tomllib.loads((folder / "truth" / "cameras.toml").read_text())["cameras"]
    world = np.vstack([layout.world_beads(p) for p in layout.placements])
    for name, cam in result.cameras.items():
        P_true = np.asarray(truth[name]["projection"])
        raw = np.linalg.norm(project_points(cam.projection_raw, world)
                             - project_points(P_true, world), axis=1)
        assert np.sqrt(np.mean(raw**2)) <= 0.2
        corrected = np.linalg.norm(
            project_points(cam.projection, world)
            - apply_homography(cam.trapezoid, project_points(P_true, world)), axis=1)
        assert np.sqrt(np.mean(corrected**2)) <= 0.2
        assert cam.tilt_deg == pytest.approx(3.0, abs=0.3)
        assert cam.reprojection_rms_px <= 0.2
        assert len(cam.observations) >= 90
    s = result.summary()
    # 0.64 mm pixels: twice the preset's, so the bead error bound doubles (0.05 mm at binning 2).
    assert s["bead_error_mean_mm"] <= 0.1
    assert s["holdout"]["mean_mm"] <= 0.1
