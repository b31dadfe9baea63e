import json

import numpy as np
import pytest
import SimpleITK as sitk

from fluorotrack.cli import main
from fluorotrack.io.meshes import load_bone_model, read_frame_file
from fluorotrack.models.meshing import check_mesh
from fluorotrack.models.volume import read_bone_volume, read_volume


def run(capsys, *argv):
    code = main(["mesh", *map(str, argv), "--json"])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if code == 0 else None), err


def _write(path, data_ijk, spacing=(0.7, 0.7, 2.5), origin=(10.0, -20.0, 5.0)):
    image = sitk.GetImageFromArray(np.ascontiguousarray(data_ijk.transpose(2, 1, 0)))
    image.SetSpacing(spacing)
    image.SetOrigin(origin)
    sitk.WriteImage(image, str(path))
    return path


@pytest.fixture
def phantom(tmp_path):
    """CT (HU) and label map of two ellipsoid 'bones' on a 0.7 x 0.7 x 2.5 mm grid."""
    shape = (50, 36, 14)
    i, j, k = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    xyz = np.stack([i * 0.7, j * 0.7, k * 2.5], -1)
    ct = np.full(shape, -100, np.int16)
    labels = np.zeros(shape, np.uint8)
    centres = [np.array([9.0, 12.5, 16.0]), np.array([25.0, 12.5, 16.0])]
    for n, c in enumerate(centres):
        r = np.linalg.norm((xyz - c) / [1.0, 0.8, 1.2], axis=-1)
        ct[r <= 7.0] = 900
        labels[r <= 7.0] = 3 + n
    ct_path = _write(tmp_path / "ct.nii.gz", ct)
    lab_path = _write(tmp_path / "labels.nrrd", labels)
    world_centres = [c + np.array([10.0, -20.0, 5.0]) for c in centres]
    return ct_path, lab_path, world_centres


def test_mesh_from_labels(capsys, tmp_path, phantom):
    ct, labels, centres = phantom
    out = tmp_path / "out"
    (labels.parent / "structures.csv").write_text("structure,id\nbone_b,4\n")
    code, summary, err = run(capsys, ct, "--labels", labels, "--bone", "A=3",
                             "--bone", "B=bone_b", "--faces", "1500", "-o", out)
    assert code == 0, err
    assert [b["name"] for b in summary["bones"]] == ["A", "B"]
    assert (out / "meshes.png").stat().st_size > 10_000
    for bone, centre in zip(summary["bones"], centres, strict=True):
        q = bone["quality"]
        assert q["watertight"] and q["n_faces"] <= 1500
        assert abs(q["volume_ratio"] - 1) < 0.03 and q["mean_boundary_distance_mm"] < 0.35
        model = load_bone_model(out / f"{bone['name']}.stl", bone["name"])
        assert check_mesh(model.vertices, model.faces).watertight
        np.testing.assert_allclose(model.centroid, centre, atol=0.3)  # world mm
        assert read_frame_file(out / f"{bone['name']}.frame.json")["method"] == "inertia"
    assert "mean dist" in err and "A" in err


def test_mesh_writes_bone_volumes_on_the_mesh(capsys, tmp_path, phantom, volume_checks):
    """Each bone's CT volume lies beside its mesh, the mesh on the bone's boundary in it."""
    ct, labels, _ = phantom
    out = tmp_path / "vol"
    code, summary, err = run(capsys, ct, "--labels", labels, "--bone", "A=3", "--bone", "B=4",
                             "--faces", "1500", "-o", out)
    assert code == 0, err
    source = read_volume(ct)
    for bone in summary["bones"]:
        path = out / f"{bone['name']}.nii.gz"
        assert bone["volume"] == str(path)
        vol = read_bone_volume(path)
        # the plain CT: every voxel equals the source's at the same position
        offset = np.linalg.solve(source.affine, vol.affine)
        np.testing.assert_allclose(offset[:3, :3], np.eye(3), atol=1e-6)
        i, j, k = np.rint(offset[:3, 3]).astype(int)
        ni, nj, nk = vol.shape
        np.testing.assert_array_equal(vol.data, source.data[i:i + ni, j:j + nj, k:k + nk])
        inside, outside = volume_checks.boundary_contrast(path, out / f"{bone['name']}.stl", 1.0)
        assert np.isfinite(inside).all() and np.isfinite(outside).all()
        assert np.mean(inside > 400) > 0.95 and np.mean(outside < 400) > 0.95
        # control: a mesh 2 mm off loses the boundary on many vertices
        inside, outside = volume_checks.boundary_contrast(
            path, out / f"{bone['name']}.stl", 1.0, shift_mm=(2.0, 0.0, 0.0))
        assert np.mean((inside > 400) & (outside < 400)) < 0.8


def test_mesh_no_volume_and_threshold_volume(capsys, tmp_path, phantom):
    ct, labels, centres = phantom
    out = tmp_path / "novol"
    code, summary, err = run(capsys, ct, "--labels", labels, "--bone", "A=3", "--faces", "1000",
                             "--no-volume", "-o", out)
    assert code == 0, err
    assert summary["bones"][0]["volume"] is None and not (out / "A.nii.gz").exists()
    seed = ",".join(f"{c:g}" for c in centres[0])
    code, summary, err = run(capsys, ct, "--threshold", "400", "--seed", f"A={seed}",
                             "--faces", "1000", "-o", out)
    assert code == 0, err
    assert (out / "A.nii.gz").is_file()


def test_mesh_from_threshold_ply_and_landmarks(capsys, tmp_path, phantom):
    ct, _, centres = phantom
    seed = ",".join(f"{c:g}" for c in centres[1])
    lm = tmp_path / "lm.json"
    c = centres[1]
    lm.write_text(json.dumps({"B": {"recipe": "vertebra", "points": {
        "spinous_tip": (c + [0, 5, 0]).tolist(), "body_anterior": (c - [0, 5, 0]).tolist(),
        "transverse_right": (c - [5, 0, 0]).tolist(), "transverse_left": (c + [5, 0, 0]).tolist(),
    }}}))
    out = tmp_path / "thr"
    code, summary, err = run(capsys, ct, "--threshold", "400", "--seed", f"B={seed}",
                             "--format", "ply", "--landmarks", lm, "--faces", "1000", "-o", out)
    assert code == 0, err
    (bone,) = summary["bones"]
    assert bone["mesh"].endswith("B.ply") and bone["method"] == "landmarks"
    tf = np.array(bone["tf_model_anat"])
    np.testing.assert_allclose(tf[:3, 0], [0, -1, 0], atol=1e-9)  # anterior (LPS -y)
    np.testing.assert_allclose(tf[:3, 3], centres[1], atol=0.3)
    assert bone["quality"]["watertight"]


@pytest.mark.parametrize(
    "argv,message",
    [
        (["-o", "x"], "give a CT volume, or --demo"),
        (["{ct}", "-o", "x"], "either --labels"),
        (["{ct}", "--labels", "{lab}", "-o", "x"], "at least one --bone"),
        (["{ct}", "--labels", "{lab}", "--bone", "A", "-o", "x"], "NAME=LABEL"),
        (["{ct}", "--labels", "{lab}", "--bone", "A=femur", "-o", "x"], "--structures"),
        (["{ct}", "--labels", "{lab}", "--bone", "A=9", "-o", "x"], "label 9 of bone A is not in"),
        (["{ct}", "--threshold", "400", "-o", "x"], "at least one --seed"),
        (["{ct}", "--threshold", "400", "--seed", "1,2", "-o", "x"], "X,Y,Z"),
        (["{ct}", "--threshold", "400", "--seed", "0,0,0", "-o", "x"], "outside the CT"),
        (["--demo", "{ct}", "-o", "x"], "--demo: takes no CT"),
        (["{ct}", "--labels", "{lab}", "--bone", "A=3", "--faces", "5", "-o", "x"], "--faces"),
        (["missing.nii", "--labels", "{lab}", "--bone", "A=3", "-o", "x"], "missing.nii: no such"),
        (["{other}", "--labels", "{lab}", "--bone", "A=3", "-o", "x"], "not on the grid of the CT"),
    ],
)
def test_mesh_errors(capsys, tmp_path, phantom, argv, message):
    ct, lab, _ = phantom
    other = _write(tmp_path / "other.nii.gz", np.zeros((20, 20, 10), np.int16))
    argv = [a.format(ct=ct, lab=lab, other=other) for a in argv]
    argv = [str(tmp_path / a) if a in ("x", "missing.nii") else a for a in argv]
    code = main(["mesh", *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("fluorotrack mesh: error: ")
    assert message in err


@pytest.mark.slow
def test_mesh_demo_command(capsys, demo_meshes_dir):
    """Acceptance: the demo vertebrae of the real CT, their quality, and their picture."""
    code, summary, err = run(capsys, "--demo", "-o", demo_meshes_dir)
    assert code == 0, err
    assert [b["name"] for b in summary["bones"]] == ["T11", "T12", "L1", "L2"]
    for bone in summary["bones"]:
        q = bone["quality"]
        assert q["watertight"]
        assert abs(q["volume_ratio"] - 1.0) < 0.03
        assert q["mean_boundary_distance_mm"] < 0.5 * 0.703125
    png = demo_meshes_dir / "meshes.png"
    assert summary["png"] == str(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
