import json
import tomllib

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.io.poses import read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.io.xmalab import read_frame_spec
from fluorotrack.simulate.outputs import outline_mask

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def static_trial(simulated_trial):
    return simulated_trial("spine4-static", frames=2, markers=True)


def test_trial_loads_with_truth_and_images(static_trial):
    trial = load_trial(static_trial)
    assert list(trial.cameras) == ["cam1", "cam2"]
    assert trial.n_frames == 2
    assert list(trial.bones) == ["T11", "T12", "L1", "L2"]
    for cam in trial.cameras.values():
        img = trial.frames[cam.name].read(0)
        assert img.shape == (cam.height, cam.width) == (276, 336)
        assert img.dtype == np.uint16
    truth = read_poses_csv(trial.truth)
    assert len(truth) == 2 * 4
    initial = read_poses_csv(static_trial / "initial" / "poses.csv")
    bones = trial.load_bones()
    for t, i in zip(truth, initial, strict=True):
        assert (t.frame, t.bone) == (i.frame, i.bone)
        c = np.append(bones[t.bone].centroid, 1.0)
        # the default initial error: 2 mm at the centroid (and 2 deg)
        assert np.linalg.norm((t.tf_world_bone - i.tf_world_bone) @ c) == pytest.approx(2.0)
    sim = json.loads((static_trial / "simulation.json").read_text())
    assert sim["max_penetration_mm"] <= 0.3
    assert trial.bones["L1"].initial_pose is not None
    assert (static_trial / "preview.png").stat().st_size > 1000


def test_bones_are_dark_where_the_truth_projects(static_trial):
    trial = load_trial(static_trial)
    bones = trial.load_bones()
    truth = {r.bone: r.tf_world_bone for r in read_poses_csv(trial.truth) if r.frame == 0}
    for cam in trial.cameras.values():
        img = trial.frames[cam.name].read(0).astype(float)
        inside = np.zeros(img.shape, bool)
        for name, tf in truth.items():
            inside |= outline_mask(bones[name], tf, np.asarray(cam.P), cam.width, cam.height) > 0
        ring = np.zeros_like(inside)
        ys, xs = np.nonzero(inside)
        ring[max(ys.min() - 15, 0):ys.max() + 15, max(xs.min() - 15, 0):xs.max() + 15] = True
        ring &= ~inside
        assert img[inside].mean() < img[ring].mean() - 1000


def test_markers_and_calibration(static_trial):
    trial = load_trial(static_trial)
    pts, names = read_frame_spec(trial.bones["L1"].markers)
    assert pts.shape == (4, 3) and len(names) == 4
    cal = tomllib.loads((static_trial / "calibration" / "calibration.toml").read_text())
    assert cal["format"] == "fluorotrack-calibration/1"
    assert cal["cameras"] == ["cam1", "cam2"]
    truth_cams = tomllib.loads((static_trial / "truth" / "cameras.toml").read_text())
    P = {n: np.array(c["projection"]) for n, c in truth_cams["cameras"].items()}
    for pl in cal["placements"]:
        beads, bead_names = read_frame_spec(static_trial / "calibration" /
                                            cal["objects"][pl["object"]]["beads"])
        tf = np.array(pl["tf_world_object"])
        world = beads @ tf[:3, :3].T + tf[:3, 3]
        for cam, rel in pl["references"].items():
            rows = (static_trial / "calibration" / rel).read_text().splitlines()[1:]
            assert len(rows) >= 4
            for row in rows:
                name, u, v = row.split(",")
                x = np.append(world[bead_names.index(name)], 1.0) @ P[cam].T
                assert np.hypot(x[0] / x[2] - float(u), x[1] / x[2] - float(v)) < 2.5
            assert (static_trial / "calibration" / pl["images"][cam]).is_file()


def test_cli_json_summary(tmp_path, capsys, demo_meshes_dir):
    code = main(["simulate", "--preset", "calibration", "-o", str(tmp_path / "cal"),
                 "--binning", "8", "--json", "--meshes", str(demo_meshes_dir)])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["preset"] == "calibration"
    assert out["calibration"]["placements"] == 8
    assert (tmp_path / "cal" / "calibration" / "calibration.toml").is_file()
    assert (tmp_path / "cal" / "truth" / "cameras.toml").is_file()


def test_cli_bad_input(tmp_path, capsys):
    assert main(["simulate", "--preset", "spine4-static", "-o", str(tmp_path),
                 "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err


def test_every_bone_has_its_ct_volume_on_its_mesh(static_trial, volume_checks):
    """``volumes/<bone>.nii.gz``: the plain CT (HU, CT grid), the mesh on the bone in it."""
    trial = load_trial(static_trial)
    for name, bone in trial.bones.items():
        assert bone.volume == static_trial / "volumes" / f"{name}.nii.gz"
        inside, outside = volume_checks.boundary_contrast(bone.volume, bone.mesh, 1.0)
        contrast = inside - outside
        assert np.nanmedian(contrast) > 200.0 and np.nanmean(contrast > 50.0) > 0.85


@pytest.mark.parametrize("argv,message", [
    (["--preset", "spine4-static-real", "--photons", "1e4"], "--photons: does not apply"),
    (["--preset", "spine4-dynamic-real", "--fov", "limb"], "--fov: does not apply"),
    (["--preset", "spine4-static", "--bits", "8"], "--bits: only for the -real presets"),
])
def test_cli_real_preset_options(tmp_path, capsys, argv, message):
    assert main(["simulate", *argv, "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
