"""The optional ``[bones.NAME] volume`` key: loading, writing, ``info`` and its errors."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from fluorotrack.cli import main
from fluorotrack.errors import InputError
from fluorotrack.io.trial import load_trial, write_trial
from fluorotrack.models.volume import (
    Volume,
    read_bone_volume,
    read_volume,
    stored_frame,
    write_bone_volume,
)

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"
MESH_LINE = 'mesh = "meshes/ellipsoid.stl"'


def _trial_with(tmp_path: Path, volume_line: str) -> Path:
    folder = tmp_path / "trial"
    shutil.copytree(EXAMPLE, folder)
    path = folder / "trial.toml"
    text = path.read_text()
    assert MESH_LINE in text
    path.write_text(text.replace(MESH_LINE, f"{MESH_LINE}\n{volume_line}"))
    return folder


def _write_volume(path: Path, shape=(24, 20, 16), origin=(-12.0, -10.0, -8.0)) -> Volume:
    """A HU volume around the example's ellipsoid (model coordinates near the origin)."""
    data = np.full(shape, -1000, dtype=np.int16)
    data[4:-4, 4:-4, 4:-4] = 700
    affine = np.diag([1.0, 1.0, 1.0, 1.0])
    affine[:3, 3] = origin
    volume = Volume(data=data, affine=affine)
    write_bone_volume(path, volume)
    return volume


@pytest.mark.parametrize("suffix", [".nii.gz", ".nrrd", ".mha"])
def test_volume_key_loads(tmp_path, suffix):
    folder = _trial_with(tmp_path, f'volume = "volumes/ellipsoid{suffix}"')
    written = _write_volume(folder / "volumes" / f"ellipsoid{suffix}")
    trial = load_trial(folder)
    spec = trial.bones["ellipsoid"]
    assert spec.volume == (folder / "volumes" / f"ellipsoid{suffix}").resolve()
    back = read_bone_volume(spec.volume)
    np.testing.assert_array_equal(back.data, written.data)
    np.testing.assert_allclose(back.affine, written.affine)
    # NIfTI files state RAS: the file's affine is the mesh's frame, ITK's LPS is flipped
    itk = read_volume(spec.volume)
    np.testing.assert_allclose(stored_frame(spec.volume) @ itk.affine, written.affine)
    if suffix == ".nii.gz":
        np.testing.assert_allclose(itk.affine[0, 3], -written.affine[0, 3])


def test_old_trials_have_no_volume():
    assert load_trial(EXAMPLE).bones["ellipsoid"].volume is None


def test_write_trial_writes_volume(tmp_path):
    folder = _trial_with(tmp_path, "")
    _write_volume(folder / "volumes" / "ellipsoid.nii.gz")
    spec = {
        "cameras": {
            name: {"images": f"images/{name}", "projection": cam.P}
            for name, cam in load_trial(EXAMPLE).cameras.items()
        },
        "bones": {
            "ellipsoid": {
                "mesh": folder / "meshes" / "ellipsoid.stl",
                "volume": folder / "volumes" / "ellipsoid.nii.gz",
            }
        },
    }
    path = write_trial(folder, spec)
    assert 'volume = "volumes/ellipsoid.nii.gz"' in path.read_text()
    assert load_trial(folder).bones["ellipsoid"].volume.name == "ellipsoid.nii.gz"


def _expect(folder: Path, *fragments: str) -> None:
    with pytest.raises(InputError) as info:
        load_trial(folder)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str((folder / "trial.toml").resolve()))
    assert "[bones.ellipsoid] volume" in message
    for fragment in fragments:
        assert fragment in message, message


def test_missing_volume(tmp_path):
    _expect(_trial_with(tmp_path, 'volume = "volumes/none.nii.gz"'), "no such file", "none.nii")


def test_volume_not_3d(tmp_path):
    folder = _trial_with(tmp_path, 'volume = "volumes/flat.nii.gz"')
    (folder / "volumes").mkdir()
    flat = sitk.GetImageFromArray(np.zeros((8, 8), np.int16))
    sitk.WriteImage(flat, str(folder / "volumes" / "flat.nii.gz"))
    _expect(folder, "flat.nii.gz", "not a 3-D volume")


def test_volume_singular_affine(tmp_path):
    folder = _trial_with(tmp_path, 'volume = "volumes/flat.mha"')
    (folder / "volumes").mkdir()
    header = (
        "ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\nElementSpacing = 1 1 1\n"
        "Offset = 0 0 0\nTransformMatrix = 1 0 0 1 0 0 0 0 1\nElementType = MET_SHORT\n"
        "ElementDataFile = LOCAL\n"
    )
    (folder / "volumes" / "flat.mha").write_bytes(header.encode() + bytes(128))
    _expect(folder, "flat.mha", "singular")


def test_volume_does_not_overlap_mesh(tmp_path):
    folder = _trial_with(tmp_path, 'volume = "volumes/far.nrrd"')
    _write_volume(folder / "volumes" / "far.nrrd", origin=(500.0, 0.0, 0.0))
    _expect(folder, "far.nrrd", "does not overlap the mesh ellipsoid.stl")


def test_volume_not_a_volume_file(tmp_path):
    folder = _trial_with(tmp_path, 'volume = "meshes/ellipsoid.stl"')
    _expect(folder, "unsupported volume format")


def test_info_shows_volume(tmp_path, capsys):
    folder = _trial_with(tmp_path, 'volume = "volumes/ellipsoid.nii.gz"')
    _write_volume(folder / "volumes" / "ellipsoid.nii.gz")
    assert main(["info", str(folder), "--json"]) == 0
    import json

    summary = json.loads(capsys.readouterr().out)
    volume = summary["bones"][0]["volume"]
    assert volume["file"] == "volumes/ellipsoid.nii.gz"
    assert volume["shape"] == [24, 20, 16] and volume["spacing_mm"] == [1.0, 1.0, 1.0]
    assert not any("volume" in m for m in summary["missing"])
    assert main(["info", str(folder)]) == 0  # the text table shows it too


def test_info_says_when_volume_missing(capsys):
    assert main(["info", str(EXAMPLE), "--json"]) == 0
    import json

    summary = json.loads(capsys.readouterr().out)
    assert summary["bones"][0]["volume"] is None
    assert any("[bones.ellipsoid] volume: not given" in m for m in summary["missing"])


def test_camera_intensity_key(tmp_path):
    folder = tmp_path / "trial"
    shutil.copytree(EXAMPLE, folder)
    path = folder / "trial.toml"
    text = path.read_text()
    path.write_text(text.replace("canny_low = 20.0", 'canny_low = 20.0\nintensity = "linear"', 1))
    trial = load_trial(folder)
    assert trial.camera_settings["cam1"].intensity == "linear"
    assert trial.camera_settings["cam2"].intensity is None
    path.write_text(text.replace("canny_low = 20.0", 'canny_low = 20.0\nintensity = "raw"', 1))
    with pytest.raises(InputError, match=r"\[cameras.cam1\] intensity: must be one of log"):
        load_trial(folder)
