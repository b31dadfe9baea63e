"""Autoscoper / XMALab interoperability: import a .cfg, export .tra/.cfg and XMALab CSVs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
from scipy.spatial.transform import Rotation

from fluorotrack.cli import main
from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.io.autoscoper import read_tra
from fluorotrack.io.mayacam import write_mayacam
from fluorotrack.io.meshes import read_mesh
from fluorotrack.io.poses import PoseRow, poses_by_bone, read_poses_csv, write_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.io.xmalab import read_rigid_body_csv
from fluorotrack.models.volume import read_bone_volume
from fluorotrack.pipeline.autoscoper_export import export_autoscoper
from fluorotrack.pipeline.autoscoper_import import (
    AutoscoperImportOptions,
    import_autoscoper,
)
from fluorotrack.pipeline.xmalab_export import export_xmalab, read_points_csv

WRIST = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "autoscoper-wrist"
W, H = 64, 48
SPACING = (0.5, 0.4, 0.8)
SHAPE = (22, 26, 18)  # columns, rows, pages
CENTRE_CRP = (10.0, 14.0, 7.0)  # ellipsoid centre: column, row, page


def _camera(name: str, angle_deg: float) -> Camera:
    R = Rotation.from_euler("y", angle_deg, degrees=True).as_matrix()
    K = np.array([[300.0, 0.0, W / 2], [0.0, 300.0, H / 2], [0.0, 0.0, 1.0]])
    t = np.array([-5.0, -5.0, 400.0]) - R @ np.array([0.0, 0.0, 0.0])
    return Camera(name=name, P=projection_from_krt(K, R, t), width=W, height=H)


def _write_sample(root: Path, flip: str = "1 0 0", version: str = "1.1") -> Path:
    """A tiny Autoscoper trial: 2 MayaCam 2.0 cameras, 3 frames each, one TIFF volume."""
    for k, angle in ((1, 0.0), (2, 70.0)):
        write_mayacam(root / "Calibration" / f"cam0{k}.txt", _camera(f"cam{k}", angle))
        folder = root / "Images" / f"cam0{k}"
        folder.mkdir(parents=True)
        for n in (9, 10, 100):  # natural order differs from text order
            img = np.full((H, W), 120 + n, np.uint8)
            cv2.imwrite(str(folder / f"xr_cam0{k}_UND.{n}.png"), img)
    p, r, c = np.meshgrid(*[np.arange(n) for n in SHAPE[::-1]], indexing="ij")
    inside = (((c - CENTRE_CRP[0]) / 7.0) ** 2 + ((r - CENTRE_CRP[1]) / 9.0) ** 2
              + ((p - CENTRE_CRP[2]) / 5.0) ** 2) <= 1
    pages = np.where(inside, 2400, 0).astype(np.uint16)
    (root / "Models").mkdir()
    tifffile.imwrite(root / "Models" / "bone_dcm_cropped.tif", pages, photometric="minisblack")
    cfg = root / "task.cfg"
    cfg.write_text(
        f"Version {version}\n"
        "mayaCam_csv Calibration/cam01.txt\nmayaCam_csv Calibration/cam02.txt\n"
        "CameraRootDir Images/cam01/\nCameraRootDir Images/cam02/\n"
        f"VolumeFile Models/bone_dcm_cropped.tif\nVolumeFlip {flip}\n"
        f"VoxelSize {' '.join(map(str, SPACING))}\n"
        "RenderResolution 256 256\nOptimizationOffsets 0.1 0.1 0.1 0.2 0.2 0.2\n"
    )
    return cfg


def _centre_in_autoscoper(flip: tuple[int, int, int]) -> np.ndarray:
    """Autoscoper's coordinates of the ellipsoid centre, written out from the formula."""
    (c, r, p), (w, h, d), (sx, sy, sz) = CENTRE_CRP, SHAPE, SPACING
    c = w - 1 - c if flip[0] else c
    r = h - 1 - r if flip[1] else r
    p = d - 1 - p if flip[2] else p
    return np.array([sx * (c + 0.5), sy * (h - r - 0.5), -sz * (p + 0.5)])


def _random_poses(seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        tf = np.eye(4)
        tf[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        tf[:3, 3] = rng.normal(scale=20.0, size=3)
        out.append(tf)
    return out


@pytest.fixture
def sample(tmp_path):
    return _write_sample(tmp_path / "autoscoper")


def test_import_writes_a_trial_in_autoscoper_volume_coordinates(sample, tmp_path):
    result = import_autoscoper(sample, tmp_path / "trial")
    trial = load_trial(result.trial)
    assert list(trial.bones) == ["bone"] and result.version == "1.1"
    assert trial.n_frames == 3
    assert trial.frames["cam1"].names == [f"xr_cam01_UND.{n}.png" for n in (9, 10, 100)]
    volume = read_bone_volume(trial.bones["bone"].volume)
    assert volume.shape == SHAPE
    np.testing.assert_allclose(volume.spacing, SPACING, rtol=1e-6)
    assert volume.data.max() == 2400 - 1024 and volume.data.min() == -1024  # HU
    vertices, _ = read_mesh(trial.bones["bone"].mesh)
    np.testing.assert_allclose(vertices.mean(axis=0), _centre_in_autoscoper((1, 0, 0)), atol=0.3)
    (bone,) = result.bones
    assert bone.threshold == "value > 0 (support)" and abs(bone.volume_ratio - 1) < 0.05
    assert result.tracked is None
    record = json.loads(result.record.read_text())
    assert record["volumes"][0]["flip"] == [1, 0, 0]
    assert record["render_resolution"] == [256, 256]
    # volumes in their own coordinates: no overlap at the identity is the CT's own
    assert trial.options["registration"] == {"penalty_relative": False}
    from fluorotrack.pipeline.register import RegisterOptions, register_settings

    assert register_settings(result.trial, RegisterOptions())[2].penalty_relative is False
    # nor a rest arrangement: init searches each bone alone
    from fluorotrack.pipeline.initialize import init_options

    assert trial.options["init"] == {"arrangement": "separate"}
    assert init_options(trial).arrangement == "separate"


def test_import_options_threshold_and_names(sample, tmp_path):
    options = AutoscoperImportOptions(bone_names={"bone": "radius"}, threshold_hu=1000.0)
    result = import_autoscoper(sample, tmp_path / "trial", options)
    assert result.bones[0].name == "radius" and result.bones[0].threshold == "HU >= 1000"
    dark = import_autoscoper(sample, tmp_path / "dark",
                             AutoscoperImportOptions(intensity="linear-dark"))
    settings = load_trial(dark.trial).camera_settings
    assert {s.intensity for s in settings.values()} == {"linear-dark"}
    with pytest.raises(InputError, match="intensity"):
        import_autoscoper(sample, tmp_path / "bad", AutoscoperImportOptions(intensity="dark"))
    with pytest.raises(InputError, match="no voxel at or above 2000 HU"):
        import_autoscoper(sample, tmp_path / "t2", AutoscoperImportOptions(threshold_hu=2000.0))
    with pytest.raises(InputError, match="no volume 'ulna'"):
        import_autoscoper(sample, tmp_path / "t3", AutoscoperImportOptions(
            bone_names={"ulna": "x"}))
    with pytest.raises(InputError, match="no volume 'ulna'"):
        import_autoscoper(sample, tmp_path / "t4", AutoscoperImportOptions(volumes=("ulna",)))
    (sample.parent / "Models" / "bone_dcm_cropped.tif").unlink()
    with pytest.raises(InputError, match="VolumeFile .*bone_dcm_cropped.tif: no such file"):
        import_autoscoper(sample, tmp_path / "t5")


def test_round_trip_import_poses_export_reimport(sample, tmp_path):
    imported = import_autoscoper(sample, tmp_path / "trial")
    tf0, tf2 = _random_poses(1, 2)
    result_dir = tmp_path / "result"
    write_poses_csv(result_dir / "poses.csv", [PoseRow(0, "bone", tf0, {}),
                                               PoseRow(2, "bone", tf2, {})])
    exported = export_autoscoper(result_dir, tmp_path / "back", imported.trial)
    tra = tmp_path / "back" / "Tracking" / "task_bone.tra"
    assert exported.tra == {"bone": tra} and exported.tracked == {"bone": 2}
    lines = tra.read_text().splitlines()
    assert len(lines) == 3 and lines[1] == ",".join(["NaN"] * 16)
    np.testing.assert_array_equal(np.array(lines[0].split(","), float).reshape(4, 4), tf0)
    assert exported.cfg == tmp_path / "back" / "task.cfg"
    again = import_autoscoper(exported.cfg, tmp_path / "again")
    assert again.bones[0].mesh_source == "MeshFile" and again.version == "1.2"
    back = poses_by_bone(read_poses_csv(again.tracked))["bone"]
    assert sorted(back) == [0, 2]
    for frame, tf in ((0, tf0), (2, tf2)):
        assert np.max(np.abs(back[frame][:3, 3] - tf[:3, 3])) < 1e-6
        assert np.max(np.abs(back[frame][:3, :3] - tf[:3, :3])) < 1e-9
    np.testing.assert_allclose(load_trial(again.trial).bones["bone"].initial_pose, tf0,
                               atol=1e-9)
    vol_a = read_bone_volume(load_trial(imported.trial).bones["bone"].volume)
    vol_b = read_bone_volume(load_trial(again.trial).bones["bone"].volume)
    np.testing.assert_array_equal(vol_a.data, vol_b.data)
    np.testing.assert_allclose(vol_a.affine, vol_b.affine, atol=1e-6)


def test_export_of_a_trial_not_from_autoscoper_writes_its_volume(sample, tmp_path):
    imported = import_autoscoper(sample, tmp_path / "trial")
    (tmp_path / "trial" / "autoscoper.json").unlink()  # now an ordinary trial with a volume
    tf0 = _random_poses(2, 1)[0]
    write_poses_csv(tmp_path / "poses.csv", [PoseRow(0, "bone", tf0, {})])
    exported = export_autoscoper(tmp_path / "poses.csv", tmp_path / "back", imported.trial)
    assert (tmp_path / "back" / "volumes" / "bone.tif").is_file()
    again = import_autoscoper(exported.cfg, tmp_path / "again")
    tf_aut = poses_by_bone(read_poses_csv(again.tracked))["bone"][0]
    model, _ = read_mesh(load_trial(imported.trial).bones["bone"].mesh)
    aut, _ = read_mesh(load_trial(again.trial).bones["bone"].mesh)
    world_a = model @ tf0[:3, :3].T + tf0[:3, 3]
    world_b = aut @ tf_aut[:3, :3].T + tf_aut[:3, 3]
    assert np.max(np.abs(world_a - world_b)) < 1e-4  # STL stores float32 vertices
    vol_a = read_bone_volume(load_trial(imported.trial).bones["bone"].volume)
    vol_b = read_bone_volume(load_trial(again.trial).bones["bone"].volume)
    np.testing.assert_array_equal(vol_a.data.shape, vol_b.data.shape)
    assert vol_a.data.sum() == vol_b.data.sum()


def test_export_writes_video_and_stack_frames_as_image_folders(sample, tmp_path):
    """Autoscoper's CameraRootDir is a folder: a TIFF stack's frames become one."""
    from fluorotrack.io.images import open_frames

    imported = import_autoscoper(sample, tmp_path / "trial")
    (tmp_path / "trial" / "autoscoper.json").unlink()
    trial = load_trial(imported.trial)
    folder = trial.camera_settings["cam1"].images
    stack = tmp_path / "cam1_stack.tif"
    frames = [open_frames(folder).read(k) for k in range(trial.n_frames)]
    tifffile.imwrite(stack, np.stack(frames), photometric="minisblack")
    toml = imported.trial.read_text()
    imported.trial.write_text(toml.replace(f'images = "{folder}"', f'images = "{stack}"', 1))
    assert load_trial(imported.trial).camera_settings["cam1"].images == stack
    write_poses_csv(tmp_path / "poses.csv", [PoseRow(0, "bone", _random_poses(5, 1)[0], {})])
    exported = export_autoscoper(tmp_path / "poses.csv", tmp_path / "back", imported.trial)
    written = tmp_path / "back" / "images" / "cam1"
    assert sorted(p.name for p in written.iterdir()) == [
        f"cam1.{k:04d}.tif" for k in range(1, trial.n_frames + 1)]
    for k, frame in enumerate(frames):
        np.testing.assert_array_equal(tifffile.imread(written / f"cam1.{k + 1:04d}.tif"), frame)
    assert any("cam1" in note and "images/cam1" in note for note in exported.notes)
    again = load_trial(import_autoscoper(exported.cfg, tmp_path / "again").trial)
    assert Path(again.camera_settings["cam1"].images).resolve() == written.resolve()
    assert Path(again.camera_settings["cam2"].images).resolve() == Path(
        trial.camera_settings["cam2"].images).resolve()


def test_xmalab_points_and_rigid_bodies(sample, tmp_path):
    imported = import_autoscoper(sample, tmp_path / "trial")
    tf0, tf1 = _random_poses(3, 2)
    tf0[:3, 3] = tf1[:3, 3] = [2.0, 1.0, -5.0]  # in front of both cameras
    write_poses_csv(tmp_path / "r" / "poses.csv", [PoseRow(0, "bone", tf0, {}),
                                                   PoseRow(1, "bone", tf1, {})])
    result = export_xmalab(tmp_path / "r", tmp_path / "xma", imported.trial)
    text = result.points.read_text().splitlines()
    assert text[0] == "bone_cam1_X,bone_cam1_Y,bone_cam2_X,bone_cam2_Y"  # XMALab's layout
    assert text[3] == "NaN,NaN,NaN,NaN"
    trial = load_trial(imported.trial)
    model = trial.load_bones()["bone"]
    from fluorotrack.models.anatomy import mesh_centroid

    centroid = mesh_centroid(model.vertices, model.faces)
    back = read_points_csv(result.points, [H, H])["bone"]
    for frame, tf in ((0, tf0), (1, tf1)):
        world = tf[:3, :3] @ centroid + tf[:3, 3]
        for k, cam in enumerate(trial.cameras.values()):
            np.testing.assert_allclose(back[frame, k], cam.project(world[None])[0], atol=1e-9)
    # XMALab pixels: 1-based, y up
    u, v = trial.cameras["cam1"].project((tf0[:3, :3] @ centroid + tf0[:3, 3])[None])[0]
    x, y = (float(s) for s in text[1].split(",")[:2])
    assert abs(x - (u + 1)) < 1e-9 and abs(y - (H - v)) < 1e-9
    spaced = tmp_path / "spaced.csv"  # " , " separators (hand-edited files) read the same
    spaced.write_text(result.points.read_text().replace(",", " , "))
    np.testing.assert_allclose(read_points_csv(spaced, [H, H])["bone"], back)
    bodies = read_rigid_body_csv(result.rigid_bodies)
    np.testing.assert_allclose(bodies["bone"][0], tf0, atol=1e-12)
    assert np.all(np.isnan(bodies["bone"][2]))


def test_cli_import_and_export(sample, tmp_path, capsys):
    out = tmp_path / "trial"
    assert main(["import", "autoscoper", str(sample), "-o", str(out), "--bone-name",
                 "bone=b1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["bones"][0]["name"] == "b1"
    write_poses_csv(tmp_path / "res" / "poses.csv", [PoseRow(0, "b1", np.eye(4), {})])
    assert main(["export", "autoscoper", str(tmp_path / "res"), "-o", str(tmp_path / "a"),
                 "--trial", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["tracked"] == {"b1": 1}
    assert read_tra(tmp_path / "a" / "Tracking" / "task_bone.tra").shape == (3, 4, 4)
    assert main(["export", "autoscoper", str(tmp_path / "res"), "-o", str(tmp_path / "b")]) == 2
    assert "give --trial TRIAL" in capsys.readouterr().err
    assert main(["import", "autoscoper", str(tmp_path / "missing.cfg"), "-o",
                 str(tmp_path / "x")]) == 2
    assert "missing.cfg: no such Autoscoper configuration" in capsys.readouterr().err
    assert main(["import", "autoscoper", str(sample), "-o", str(tmp_path / "y"),
                 "--bone-name", "bone"]) == 2
    assert "expected OLD=NEW" in capsys.readouterr().err


def test_import_to_a_relative_folder(sample, tmp_path, monkeypatch):
    """``-o wrist`` from another folder: trial.toml's paths are relative to the trial."""
    monkeypatch.chdir(tmp_path)
    assert main(["import", "autoscoper", str(sample), "-o", "rel"]) == 0
    trial = load_trial(tmp_path / "rel")
    assert trial.bones["bone"].mesh.is_file() and "rel/rel" not in (
        tmp_path / "rel" / "trial.toml").read_text()


@pytest.mark.skipif(
    not WRIST.is_dir(), reason=f"real Autoscoper wrist sample not present at {WRIST.resolve()}"
)
def test_import_of_the_real_wrist_radius(tmp_path):
    result = import_autoscoper(WRIST / "wrist.cfg", tmp_path / "wrist",
                               AutoscoperImportOptions(volumes=("rad",)))
    trial = load_trial(result.trial)
    assert list(trial.bones) == ["rad"] and trial.n_frames == 3
    assert [n.split(".")[1] for n in trial.frames["cam1"].names] == ["0002", "0099", "0158"]
    assert all((c.width, c.height) == (1760, 1760) for c in trial.cameras.values())
    vertices, _ = read_mesh(trial.bones["rad"].mesh)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    # inside the stack's box [0, sx W] x [0, sy H] x [-sz D, 0] (meshing may go 0.1 mm out)
    assert np.all(lo > [-0.1, -0.1, -80.1]) and np.all(hi < [68 * 0.39625, 86 * 0.39625, 0.1])
    assert abs(result.bones[0].volume_ratio - 1) < 0.02
