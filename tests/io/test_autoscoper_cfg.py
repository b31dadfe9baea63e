"""Autoscoper trial configurations: versions 1.0/1.1/1.2, errors, write -> read."""

from __future__ import annotations

from pathlib import Path

import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.autoscoper_cfg import (
    AutoscoperConfig,
    AutoscoperVolume,
    read_autoscoper_cfg,
    write_autoscoper_cfg,
)

WRIST = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "autoscoper-wrist"

V12 = """# a comment
Version 1.2

mayaCam_csv Calibration/cam01.txt
mayaCam_csv Calibration/cam02.txt
CameraRootDir Images/cam01/
CameraRootDir Images/cam02/

VolumeFile Volumes/radius_dcm_cropped.tif
VolumeFlip 0 1 0
VoxelSize 0.5 0.5 0.625
MeshFile Models/radius.stl
VolumeFile Volumes/ulna.tif
VoxelSize 0.4 0.4 1.0

RenderResolution 640 480
OptimizationOffsets 0.1 0.2 0.3 0.4 0.5 0.6
SomethingNew 12
"""


def test_version_1_2_relative_paths_and_per_volume_keys(tmp_path):
    cfg = tmp_path / "task.cfg"
    cfg.write_text(V12)
    config = read_autoscoper_cfg(cfg)
    assert config.version == "1.2"
    assert config.cameras == [tmp_path / "Calibration" / "cam01.txt",
                              tmp_path / "Calibration" / "cam02.txt"]
    assert config.camera_dirs[1] == tmp_path / "Images" / "cam02"
    rad, uln = config.volumes
    assert rad.name == "radius" and uln.name == "ulna"
    assert rad.flip == (False, True, False) and uln.flip == (False, False, False)
    assert rad.voxel_size == (0.5, 0.5, 0.625) and uln.voxel_size == (0.4, 0.4, 1.0)
    assert rad.mesh == tmp_path / "Models" / "radius.stl" and uln.mesh is None
    assert config.render_resolution == (640, 480)
    assert config.optimization_offsets == (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    assert config.unknown_keys == ["SomethingNew"]


def test_version_1_0_absolute_paths_and_defaults(tmp_path):
    cfg = tmp_path / "old.cfg"
    cfg.write_text(
        f"mayaCam_csv {tmp_path}/a.txt\nmayaCam_csv {tmp_path}/b.txt\n"
        f"CameraRootDir {tmp_path}/ia/\nCameraRootDir {tmp_path}/ib/\n"
        f"VolumeFile {tmp_path}/v.tif\nVoxelSize 1 1 1\n"
    )
    config = read_autoscoper_cfg(cfg)
    assert config.version == "1.0"
    assert config.cameras[0] == tmp_path / "a.txt"
    assert config.render_resolution == (512, 512)
    assert config.optimization_offsets == (0.1,) * 6


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("Version 2.0\n", "Version '2.0' is not one of"),
        ("mayaCam_csv a\nCameraRootDir x/\nVoxelSize 1 1 1\n", "VoxelSize before any VolumeFile"),
        ("mayaCam_csv a\nCameraRootDir x/\nVolumeFile v.tif\n", "VolumeFile without VoxelSize"),
        ("mayaCam_csv a\nmayaCam_csv b\nCameraRootDir x/\nVolumeFile v.tif\nVoxelSize 1 1 1\n",
         "2 mayaCam_csv but 1 CameraRootDir"),
        ("mayaCam_csv a\nCameraRootDir x/\nVolumeFile v.tif\nVoxelSize 1 0 1\n",
         "VoxelSize must be positive"),
        ("mayaCam_csv a\nCameraRootDir x/\nVolumeFile v.tif\nVoxelSize 1 1\n",
         "VoxelSize needs 3 numbers"),
        ("mayaCam_csv a\nCameraRootDir x/\nVolumeFile v.tif\nVoxelSize 1 1 1\nVolumeFlip 0 2 0\n",
         "VolumeFlip values must be 0 or 1"),
        ("Version 1.1\nmayaCam_csv a\nCameraRootDir x/\nVolumeFile v.tif\nVoxelSize 1 1 1\n"
         "MeshFile m.stl\n", "MeshFile needs Version 1.2"),
        ("mayaCam_csv a\nCameraRootDir x/\n", "no VolumeFile"),
    ],
)
def test_errors_name_the_file_and_line(tmp_path, text, message):
    cfg = tmp_path / "bad.cfg"
    cfg.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_autoscoper_cfg(cfg)
    assert str(cfg) in str(info.value)


def test_write_then_read_gives_the_same_trial(tmp_path):
    config = AutoscoperConfig(
        path=tmp_path / "x.cfg",
        version="1.2",
        cameras=[tmp_path / "cal" / "c1.txt", tmp_path / "cal" / "c2.txt"],
        camera_dirs=[tmp_path / "img" / "c1", tmp_path / "img" / "c2"],
        volumes=[
            AutoscoperVolume(tmp_path / "vol" / "rad_dcm_cropped.tif", (0.39625, 0.39625, 0.625),
                             (True, False, True), tmp_path / "mesh" / "rad.stl"),
            AutoscoperVolume(tmp_path / "vol" / "uln.tif", (0.3, 0.3, 0.3)),
        ],
        render_resolution=(512, 256),
        optimization_offsets=(0.1, 0.1, 0.1, 0.2, 0.2, 0.2),
    )
    out = write_autoscoper_cfg(tmp_path / "sub" / "task.cfg", config)
    assert "../cal/c1.txt" in out.read_text()
    back = read_autoscoper_cfg(out)
    assert back.version == "1.2"
    assert back.cameras == config.cameras and back.camera_dirs == config.camera_dirs
    assert back.volumes == config.volumes
    assert back.render_resolution == (512, 256)
    assert back.optimization_offsets == config.optimization_offsets


@pytest.mark.skipif(
    not WRIST.is_dir(), reason=f"real Autoscoper wrist sample not present at {WRIST.resolve()}"
)
def test_the_real_wrist_configuration():
    config = read_autoscoper_cfg(WRIST / "wrist.cfg")
    assert config.version == "1.1"
    assert [v.name for v in config.volumes] == ["rad", "mc2_mc3", "mc3", "uln"]
    assert all(v.voxel_size == (0.39625, 0.39625, 0.625) for v in config.volumes)
    assert all(p.is_file() for p in config.cameras)
    assert all(d.is_dir() for d in config.camera_dirs)
    assert all(v.path.is_file() for v in config.volumes)
    assert config.render_resolution == (512, 512)
