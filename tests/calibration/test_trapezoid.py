import numpy as np
import pytest

from fluorotrack.calibration.trapezoid import trapezoid_correction
from fluorotrack.geometry.camera import project_points
from fluorotrack.geometry.homography import apply_homography


@pytest.mark.parametrize(("tilt", "axis"), [(0.0, "v"), (3.0, "v"), (-5.0, "u"), (8.0, "u")])
def test_correction_gives_the_untilted_panel(synth, tilt, axis):
    WIDTH, HEIGHT, detector_projection = synth.WIDTH, synth.HEIGHT, synth.detector_projection
    beam = np.array([0.2, 1.0, 0.1])
    up = np.array([0.0, 0.0, 1.0])
    P_tilted = detector_projection(beam, up, tilt_deg=tilt, tilt_axis=axis)
    P_ideal = detector_projection(beam, up)
    c = trapezoid_correction(P_tilted, WIDTH, HEIGHT)
    assert c.tilt_deg == pytest.approx(abs(tilt), abs=1e-9)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-80, 80, (50, 3))
    # The corrected camera is the panel normal to the central ray, same pitch and centre.
    np.testing.assert_allclose(project_points(c.projection, pts), project_points(P_ideal, pts),
                               atol=1e-6)
    # H maps raw pixels to corrected ones consistently with H P.
    raw = project_points(P_tilted, pts)
    np.testing.assert_allclose(apply_homography(c.homography, raw),
                               project_points(c.projection, pts), atol=1e-6)
    assert c.homography[2, 2] == 1.0
    centre = np.array([[(WIDTH - 1) / 2, (HEIGHT - 1) / 2]])
    np.testing.assert_allclose(apply_homography(c.homography, centre), centre, atol=1e-9)


def test_depth_sign_is_kept(synth):
    WIDTH, HEIGHT, detector_projection = synth.WIDTH, synth.HEIGHT, synth.detector_projection
    P = detector_projection(np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), tilt_deg=6.0)
    c = trapezoid_correction(P, WIDTH, HEIGHT)
    origin = np.array([0.0, 0.0, 0.0, 1.0])
    assert (P @ origin)[2] > 0
    assert (c.projection @ origin)[2] > 0
    assert np.linalg.norm(c.projection[2, :3]) == pytest.approx(1.0)
