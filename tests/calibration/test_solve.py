import shutil
import tomllib

import numpy as np
import pytest

from fluorotrack.calibration.layout import read_calibration
from fluorotrack.calibration.solve import CalibrationOptions, calibrate
from fluorotrack.errors import CalibrationError, InputError
from fluorotrack.geometry.camera import project_points
from fluorotrack.geometry.homography import apply_homography
from fluorotrack.io.images import write_tiff16


def true_projections(folder):
    doc = tomllib.loads((folder / "truth.toml").read_text())
    return {n: np.array(c["projection"]) for n, c in doc["cameras"].items()}


def all_world_beads(layout):
    return np.vstack([layout.world_beads(p) for p in layout.placements])


def test_recovers_cameras_and_reports_the_paper_error(calibrated, calib_folder):
    truth = true_projections(calib_folder)
    world = all_world_beads(calibrated.layout)
    s = calibrated.summary()
    for name, cam in calibrated.cameras.items():
        d = np.linalg.norm(project_points(cam.projection_raw, world)
                           - project_points(truth[name], world), axis=1)
        assert np.sqrt(np.mean(d**2)) < 0.05
        assert cam.reprojection_rms_px < 0.1
        assert cam.trapezoid is None  # untilted panels: below min_tilt_deg
        assert cam.tilt_deg < 0.5
        assert len(cam.observations) >= 30
        assert s["cameras"][name]["projection"] == cam.projection.tolist()
    assert s["n_beads_3d"] >= 30
    assert s["bead_error_mean_mm"] < 0.02
    assert 0 < s["bead_error_sd_mm"] < 0.02
    assert s["holdout"]["n"] == s["n_beads_3d"]
    assert s["bead_error_mean_mm"] <= s["holdout"]["mean_mm"] < 0.03
    # Every visible bead is used; matched counts never exceed the object's beads.
    for entry in s["placements"].values():
        for cam in entry.values():
            assert cam["matched"] <= cam["beads"]
            assert cam["matched"] >= cam["beads"] - 2


def test_tilted_panels_are_corrected(tilted_folder):
    layout = read_calibration(tilted_folder)
    result = calibrate(layout, CalibrationOptions(holdout_folds=0))
    truth = true_projections(tilted_folder)
    world = all_world_beads(layout)
    for name, cam in result.cameras.items():
        assert cam.tilt_deg == pytest.approx(4.0, abs=0.3)
        assert cam.trapezoid is not None
        # Corrected camera, against the truth carried through the same correction:
        expected = apply_homography(cam.trapezoid, project_points(truth[name], world))
        d = np.linalg.norm(project_points(cam.projection, world) - expected, axis=1)
        assert np.sqrt(np.mean(d**2)) < 0.05
        assert cam.reprojection_rms_px < 0.1
        np.testing.assert_allclose(cam.projection[2, :3] @ cam.projection[2, :3], 1.0)
    assert result.summary()["bead_error_mean_mm"] < 0.02
    assert result.holdout_errors_mm.shape == (0,)
    none = calibrate(layout, CalibrationOptions(trapezoid=False, holdout_folds=0))
    assert all(c.trapezoid is None for c in none.cameras.values())
    np.testing.assert_allclose(none.summary()["bead_error_mean_mm"],
                               result.summary()["bead_error_mean_mm"], rtol=1e-6)


def test_one_camera(calib_folder):
    result = calibrate(read_calibration(calib_folder, cameras=["cam2"]))
    s = result.summary()
    assert list(s["cameras"]) == ["cam2"]
    assert s["bead_error_mean_mm"] is None
    assert any("one camera" in n for n in s["notes"])


@pytest.mark.parametrize(
    ("kwargs", "error", "text"),
    [
        ({"placements": "lframe_00", "n_refs": 8}, CalibrationError, "do not determine a camera"),
        ({"placements": "lframe_00", "n_refs": 5}, CalibrationError, "only 5 reference beads"),
        ({"n_refs": 0}, CalibrationError, "no reference clicks"),
    ],
)
def test_degenerate_references(synth, tmp_path, kwargs, error, text):
    if "placements" in kwargs:
        kwargs["placements"] = [p for p in synth.PLACEMENTS if p[0] == kwargs["placements"]]
    folder = synth.write_folder(tmp_path / "c", **kwargs)
    with pytest.raises(error, match=text) as info:
        calibrate(read_calibration(folder))
    assert "camera cam1" in str(info.value)


def test_bad_images(synth, calib_folder, tmp_path):
    folder = tmp_path / "c"
    shutil.copytree(calib_folder, folder)
    # A different size for one image of cam2:
    write_tiff16(folder / "images/cam2/bar_00.tif", np.full((100, 120), 30000, np.uint16))
    with pytest.raises(InputError, match=r"bar_00.tif: image is 120x100 px but .* is 400x340"):
        calibrate(read_calibration(folder))
    # No beads in any image of cam1:
    rng = np.random.default_rng(0)
    for p in synth.PLACEMENTS:
        noise = 30000 + rng.normal(0, 50, (synth.HEIGHT, synth.WIDTH))
        write_tiff16(folder / f"images/cam1/{p[0]}.tif", noise.astype(np.uint16))
    with pytest.raises(CalibrationError, match="camera cam1: only 0 beads found"):
        calibrate(read_calibration(folder))


def test_unknown_reference_bead(calib_folder, tmp_path):
    folder = tmp_path / "c"
    shutil.copytree(calib_folder, folder)
    ref = folder / "references/cam1/bar_00.csv"
    ref.write_text(ref.read_text().replace("B01", "X99"))
    with pytest.raises(InputError, match="bar_00.csv: bead 'X99' is not a bead of object 'bar'"):
        calibrate(read_calibration(folder))
