import shutil
from pathlib import Path

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.mayacam import write_mayacam
from fluorotrack.io.trial import TRIAL_FORMAT, BoneSpec, CameraSettings, load_trial, write_trial
from fluorotrack.io.xmalab import write_dlt_csv

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"


@pytest.fixture(scope="module")
def example():
    return load_trial(EXAMPLE)


def test_example_trial_loads(example):
    assert example.path == EXAMPLE / "trial.toml"
    assert example.root == EXAMPLE
    assert example.name == "tiny"
    assert example.frame_rate == 30.0
    assert list(example.cameras) == ["cam1", "cam2"]
    assert example.n_frames == 3
    assert example.cameras["cam1"].width == 80 and example.cameras["cam1"].height == 64
    assert isinstance(example.camera_settings["cam1"], CameraSettings)
    assert example.camera_settings["cam2"].canny_high == 40.0
    assert example.camera_settings["cam1"].calibration == "projection"
    spec = example.bones["ellipsoid"]
    assert isinstance(spec, BoneSpec)
    assert spec.mesh == EXAMPLE / "meshes" / "ellipsoid.stl"
    assert spec.initial_pose.shape == (4, 4)
    assert spec.landmarks.shape == (6, 3)
    assert spec.markers == EXAMPLE / "markers" / "ellipsoid.csv"
    assert example.truth == EXAMPLE / "truth" / "poses.csv"
    assert example.options == {"registration": {}, "tracking": {}}
    images = example.read_frame(2)
    assert images["cam1"].shape == (64, 80) and images["cam1"].dtype == np.uint8


def test_folder_or_file(example):
    assert load_trial(EXAMPLE / "trial.toml").path == example.path


def test_example_images_match_projection(example):
    """The silhouette of the true pose lies where P projects the bone (dark pixels)."""
    from fluorotrack.io.meshes import read_mesh
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    vertices, _ = read_mesh(example.bones["ellipsoid"].mesh)
    truth = poses_by_bone(read_poses_csv(example.truth))["ellipsoid"]
    for k in range(example.n_frames):
        for name, cam in example.cameras.items():
            centre = truth[k][:3, 3]
            u, v = np.round(cam.project(centre[None])[0]).astype(int)
            image = example.frames[name].read(k)
            assert image[v, u] < 120  # the bone is dark
            assert image[0, 0] > 180  # the background is bright


def copy_example(tmp_path: Path) -> Path:
    dst = tmp_path / "trial"
    shutil.copytree(EXAMPLE, dst)
    return dst


def edit(folder: Path, old: str, new: str, count: int = 1) -> Path:
    path = folder / "trial.toml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, count))
    return path


def expect_error(path: Path, *fragments: str) -> str:
    with pytest.raises(InputError) as info:
        load_trial(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path.resolve()))
    for fragment in fragments:
        assert fragment in message, message
    return message


@pytest.mark.parametrize(
    ("old", "new", "fragments"),
    [
        ('name = "tiny"', 'name = "tiny"\ncolour = 1', ["colour: unknown key"]),
        ("canny_low = 20.0", "canny_low = 20.0\nfoo = 1", ["[cameras.cam1] foo: unknown key"]),
        ('markers = "', 'marker = 1\nmarkers = "', ["[bones.ellipsoid] marker: unknown key"]),
        ('format = "fluorotrack-trial/1"', 'format = "other/2"', ["format: must be"]),
        ('"meshes/ellipsoid.stl"', '"meshes/none.stl"', ["[bones.ellipsoid] mesh", "no such file"]),
        ('"images/cam2"', '"images/none"', ["[cameras.cam2] images", "no such file or folder"]),
        ('"truth/poses.csv"', '"truth/none.csv"', ["truth: no such file"]),
        ('"markers/ellipsoid.csv"', '"markers/x.csv"', ["[bones.ellipsoid] markers"]),
        ("[0.0, 1.0, 0.0, 1000.0],\n]", "]", ["[cameras.cam1] projection: must be 3x4, got 2x4"]),
        ("[0.0, 0.0, 1.0, 0.5],", "[0.0, 0.0, 2.0, 0.5],", ["initial_pose: not a rigid transform"]),
        (
            "[0.0, 0.0, 0.0, 1.0],\n]\nlandmarks",
            "[0.0, 0.0, 1.0, 1.0],\n]\nlandmarks",
            ["initial_pose: last row"],
        ),
        ("[0.0, 4.2058, 5.1039],", "[0.0, 4.2058],", ["[bones.ellipsoid] landmarks"]),
        ("frame_rate = 30.0", "frame_rate = -1", ["frame_rate: must be positive"]),
        ("canny_low = 20.0", "canny_low = 50.0", ["canny_low: 50 is above canny_high 40"]),
        (
            "canny_low = 20.0",
            "canny_low = 20.0\ntrapezoid = [[1, 0], [0, 1]]",
            ["[cameras.cam1] trapezoid: must be 3x3"],
        ),
        ('mesh = "', 'meshx = 1\nmesh = "', ["meshx: unknown key"]),
        ("format =", "format = = ", ["invalid TOML"]),
        (
            '"truth/poses.csv"',
            '"markers/ellipsoid.csv"',
            ["truth: ellipsoid.csv is not a poses.csv"],
        ),
        ('"markers/ellipsoid.csv"', '"truth/poses.csv"', ["[bones.ellipsoid] markers", "header"]),
    ],
)
def test_validation_errors(tmp_path, old, new, fragments):
    folder = copy_example(tmp_path)
    expect_error(edit(folder, old, new), *fragments)


def test_one_camera(tmp_path):
    folder = copy_example(tmp_path)
    text = (folder / "trial.toml").read_text()
    start = text.index("[cameras.cam2]")
    end = text.index("[bones.")
    (folder / "trial.toml").write_text(text[:start] + text[end:])
    expect_error(folder / "trial.toml", "[cameras]: at least two cameras are needed, found 1")


def test_frame_counts_differ(tmp_path):
    folder = copy_example(tmp_path)
    (folder / "images" / "cam2" / "0002.png").unlink()
    expect_error(folder / "trial.toml", "[cameras.cam2] images: 2 frames, but cam1 has 3 frames")


def test_missing_calibration_and_two_calibrations(tmp_path):
    folder = copy_example(tmp_path)
    path = edit(folder, "projection = [\n    [400.0", "projectionx = [\n    [400.0")
    expect_error(path, "projectionx: unknown key")
    folder2 = copy_example(tmp_path / "b")
    replace_projection(folder2, "cam2", "")
    expect_error(folder2 / "trial.toml", "[cameras.cam2] projection/dlt/mayacam: missing")
    path = edit(folder, "projectionx", "projection")
    path = edit(folder, "[cameras.cam2]", '[cameras.cam2]\ndlt = { file = "truth/poses.csv" }')
    expect_error(path, "give only one of them, got projection and dlt")


def test_no_bones(tmp_path):
    folder = copy_example(tmp_path)
    text = (folder / "trial.toml").read_text()
    start, end = text.index("[bones."), text.index("[registration]")
    (folder / "trial.toml").write_text(text[:start] + text[end:])
    expect_error(folder / "trial.toml", "[bones]: no bones")


def test_missing_trial_file(tmp_path):
    with pytest.raises(InputError, match="no such trial file"):
        load_trial(tmp_path)


def replace_projection(folder: Path, camera: str, new: str) -> Path:
    path = folder / "trial.toml"
    text = path.read_text()
    start = text.index("projection = [", text.index(f"[cameras.{camera}]"))
    end = text.index("],\n]", start) + 4
    path.write_text(text[:start] + new + "\n" + text[end:])
    return path


def test_dlt_and_mayacam_cameras(tmp_path, example):
    folder = copy_example(tmp_path)
    write_dlt_csv(
        folder / "calibration" / "dlt.csv",
        [example.cameras["cam1"].P, example.cameras["cam2"].P],
        [64, 64],
    )
    write_mayacam(folder / "calibration" / "cam2.txt", example.cameras["cam2"])
    replace_projection(folder, "cam1", 'dlt = { file = "calibration/dlt.csv", column = 1 }')
    path = replace_projection(folder, "cam2", 'mayacam = "calibration/cam2.txt"')
    trial = load_trial(path)
    assert trial.camera_settings["cam1"].calibration == "dlt:calibration/dlt.csv#1"
    assert trial.camera_settings["cam2"].calibration == "mayacam:calibration/cam2.txt"
    points = np.random.default_rng(1).normal(0, 20, (10, 3))
    for name in ("cam1", "cam2"):
        np.testing.assert_allclose(
            trial.cameras[name].project(points), example.cameras[name].project(points), atol=1e-6
        )
    path = edit(folder, "column = 1", "column = 3")
    expect_error(path, "[cameras.cam1] dlt", "column 3 out of range")


def test_mayacam_size_must_match_frames(tmp_path, example):
    from fluorotrack.geometry.camera import Camera

    folder = copy_example(tmp_path)
    cam = example.cameras["cam2"]
    write_mayacam(folder / "cam2.txt", Camera("cam2", cam.P, 100, 64))
    path = replace_projection(folder, "cam2", 'mayacam = "cam2.txt"')
    expect_error(path, "[cameras.cam2] images: frames are 80x64, but the calibration states 100x64")


def test_write_trial_round_trip(tmp_path, example):
    folder = copy_example(tmp_path)
    (folder / "trial.toml").unlink()
    pose = example.bones["ellipsoid"].initial_pose
    spec = {
        "name": "copy",
        "frame_rate": np.float64(15.0),
        "truth": folder / "truth" / "poses.csv",
        "cameras": {
            name: {"images": f"images/{name}", "projection": cam.P, "trapezoid": np.eye(3)}
            for name, cam in example.cameras.items()
        },
        "bones": {
            "ellipsoid": {
                "mesh": Path("meshes/ellipsoid.stl"),
                "initial_pose": pose,
                "landmarks": None,
            }
        },
        "registration": {"mu": 1000.0},
        "simulation": {"seed": np.int64(3), "preset": "tiny"},
    }
    path = write_trial(folder, spec)
    assert path == folder / "trial.toml"
    text = path.read_text()
    assert text.startswith(f'format = "{TRIAL_FORMAT}"')
    assert 'truth = "truth/poses.csv"' in text
    trial = load_trial(folder)
    assert trial.name == "copy" and trial.frame_rate == 15.0
    np.testing.assert_array_equal(trial.cameras["cam2"].P, example.cameras["cam2"].P)
    np.testing.assert_array_equal(trial.camera_settings["cam1"].trapezoid, np.eye(3))
    np.testing.assert_array_equal(trial.bones["ellipsoid"].initial_pose, pose)
    assert trial.bones["ellipsoid"].landmarks is None
    assert trial.options["registration"] == {"mu": 1000.0}
    assert trial.simulation == {"seed": 3, "preset": "tiny"}


def test_write_trial_validates(tmp_path):
    with pytest.raises(InputError, match="at least two cameras"):
        write_trial(tmp_path, {"name": "x", "cameras": {}, "bones": {}})


def test_corrupt_frame_is_named_when_read(tmp_path):
    folder = copy_example(tmp_path)
    bad = folder / "images" / "cam1" / "0001.png"
    bad.write_bytes(bad.read_bytes()[:30])
    trial = load_trial(folder)
    with pytest.raises(InputError, match="0001.png"):
        trial.read_frame(1)


WRIST = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "autoscoper-wrist"


@pytest.mark.skipif(
    not WRIST.is_dir(), reason=f"real Autoscoper wrist sample not present at {WRIST.resolve()}"
)
def test_real_wrist_trial_with_mayacam_cameras(tmp_path):
    """A trial on the real wrist radiographs and their MayaCam 2.0 calibration."""
    folder = copy_example(tmp_path)
    wrist = WRIST.resolve()
    spec = {
        "name": "wrist",
        "cameras": {
            f"cam{i}": {
                "images": str(wrist / "XMA_UND" / f"xr_data_wrist_cam0{i}"),
                "mayacam": str(wrist / "Calibration" / f"xr_calib_wrist_cam0{i}.txt"),
            }
            for i in (1, 2)
        },
        "bones": {"ellipsoid": {"mesh": "meshes/ellipsoid.stl"}},
    }
    (folder / "trial.toml").unlink()
    trial = load_trial(write_trial(folder, spec))
    assert trial.n_frames == 3
    assert trial.frames["cam2"].names[0] == "xr_rad_uln_cam02_UND.0002.tif"
    for cam in trial.cameras.values():
        assert (cam.width, cam.height) == (1760, 1760)
        u, v = cam.project(np.zeros((1, 3)))[0]  # the calibration origin is in view
        assert 0 < u < cam.width and 0 < v < cam.height
    assert trial.camera_settings["cam1"].calibration.startswith("mayacam:")
