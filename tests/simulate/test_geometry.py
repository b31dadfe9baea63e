import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import decompose_projection
from fluorotrack.simulate.geometry import BiplaneGeometry, camera_rays, cameras_from_rays


@pytest.mark.parametrize("tilt", [0.0, 4.0])
@pytest.mark.parametrize("binning", [2, 8])
def test_written_P_reproduces_the_rays(tilt, binning):
    geo = BiplaneGeometry(binning=binning, tilt_deg=tilt)
    rays = camera_rays(geo)
    cams = cameras_from_rays(rays)
    rng = np.random.default_rng(1)
    for name, r in rays.items():
        cam = cams[name]
        assert (cam.width, cam.height) == (2688 // binning, 2208 // binning)
        uv = rng.uniform([0, 0], [r.width - 1, r.height - 1], size=(40, 2))
        ends = r.pixel_centres(uv)
        for frac in (0.3, 0.77, 1.0):
            pts = r.source + frac * (ends - r.source)
            assert np.max(np.abs(cam.project(pts) - uv)) < 1e-6
        np.testing.assert_allclose(cam.source_position, r.source, atol=1e-6)


def test_isocentre_at_panel_centre_and_magnification():
    geo = BiplaneGeometry(binning=2, sid_mm=1300, sod_mm=1000, elevation_deg=(0.0, 0.0))
    rays = camera_rays(geo)
    for r in rays.values():
        uv = r.project(np.zeros((1, 3)))[0]
        np.testing.assert_allclose(uv, [(r.width - 1) / 2, (r.height - 1) / 2], atol=1e-6)
        # 10 mm at the isocentre spans 10 * 1.3 / 0.32 pixels
        a = r.project(np.array([[0, 0, -5.0], [0, 0, 5.0]]))
        assert abs(np.linalg.norm(a[1] - a[0]) - 10 * 1.3 / 0.32) < 0.05
        assert a[1, 1] < a[0, 1]  # superior is up


def test_quasi_orthogonal_beams():
    geo = BiplaneGeometry()
    rays = camera_rays(geo)
    d = [-r.source / np.linalg.norm(r.source) for r in rays.values()]
    angle = np.degrees(np.arccos(np.dot(d[0], d[1])))
    assert 85 < angle < 95
    K, R, t = decompose_projection(cameras_from_rays(rays)["cam1"].P)
    np.testing.assert_allclose(K[0, 0], 1300 / 0.32, rtol=1e-6)


def test_tilt_makes_a_trapezoid():
    square = np.array([[-50, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, 50.0]])
    flat = camera_rays(BiplaneGeometry(tilt_deg=0))["cam1"].project(square)
    tilted = camera_rays(BiplaneGeometry(tilt_deg=5))["cam1"].project(square)
    h_flat = flat[3, 1] - flat[0, 1], flat[2, 1] - flat[1, 1]
    h_tilt = tilted[3, 1] - tilted[0, 1], tilted[2, 1] - tilted[1, 1]
    assert abs(h_flat[0] - h_flat[1]) < 1e-6  # a rectangle
    assert abs(h_tilt[0] - h_tilt[1]) > 2.0  # left and right edges differ: a trapezoid


def test_bad_geometry():
    with pytest.raises(InputError, match="binning"):
        BiplaneGeometry(binning=3)
    with pytest.raises(InputError, match="source-to"):
        BiplaneGeometry(sid_mm=900, sod_mm=1000)
