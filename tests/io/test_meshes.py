import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.io.meshes import (
    FRAME_FORMAT,
    frame_file_for,
    load_bone_model,
    read_frame_file,
    read_mesh,
    write_frame_file,
    write_mesh,
)


def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    return np.asarray(mesh.vertices) + [100.0, -20.0, 5.0], np.asarray(mesh.faces)


@pytest.mark.parametrize(("suffix", "tol"), [(".ply", 1e-4), (".obj", 1e-8)])
def test_indexed_round_trip(tmp_path: Path, suffix: str, tol: float):
    v, f = sphere()
    back_v, back_f = read_mesh(write_mesh(tmp_path / f"m{suffix}", v, f))
    np.testing.assert_allclose(back_v, v, atol=tol)
    np.testing.assert_array_equal(back_f, f)


def test_stl_round_trip_merges_corners(tmp_path: Path):
    v, f = sphere()
    back_v, back_f = read_mesh(write_mesh(tmp_path / "m.stl", v, f))
    assert back_v.shape == v.shape
    assert back_f.shape == f.shape
    assert back_v.dtype == np.float64 and back_f.dtype == np.int64
    # same triangles, possibly renumbered
    tri_in = np.sort(np.round(v[f], 3).reshape(len(f), -1), axis=0)
    tri_out = np.sort(np.round(back_v[back_f], 3).reshape(len(f), -1), axis=0)
    np.testing.assert_allclose(tri_out, tri_in, atol=1e-3)
    assert trimesh.Trimesh(back_v, back_f, process=False).is_watertight


def test_read_mesh_errors(tmp_path: Path):
    with pytest.raises(InputError, match="no such mesh"):
        read_mesh(tmp_path / "none.stl")
    with pytest.raises(InputError, match="unsupported mesh format"):
        read_mesh(tmp_path / "m.vtk")
    (tmp_path / "bad.ply").write_text("garbage")
    with pytest.raises(InputError, match="bad.ply"):
        read_mesh(tmp_path / "bad.ply")


def rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tf = np.eye(4)
    tf[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    tf[:3, 3] = rng.normal(0, 50, 3)
    return tf


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), with_landmarks=st.booleans())
def test_frame_file_round_trip(tmp_path_factory, seed, with_landmarks):
    path = tmp_path_factory.mktemp("f") / "L1.frame.json"
    tf = rigid(seed)
    landmarks = {"tip": [1.0, 2.0, 3.0], "base": np.array([-1.0, 0.5, 9.25])}
    write_frame_file(
        path,
        bone="L1",
        tf_model_anat=tf,
        method="landmarks" if with_landmarks else "inertia",
        landmarks=landmarks if with_landmarks else None,
        extra={"source": "test", "faces": np.int64(8000)},
    )
    doc = read_frame_file(path)
    assert doc["format"] == FRAME_FORMAT
    np.testing.assert_array_equal(doc["tf_model_anat"], tf)
    np.testing.assert_array_equal(doc["origin"], tf[:3, 3])
    assert doc["source"] == "test" and doc["faces"] == 8000
    if with_landmarks:
        np.testing.assert_array_equal(doc["landmarks"]["base"], landmarks["base"])
    else:
        assert doc["landmarks"] is None


def test_frame_file_errors(tmp_path: Path):
    path = tmp_path / "x.frame.json"
    with pytest.raises(InputError, match="no such frame file"):
        read_frame_file(path)
    path.write_text("{")
    with pytest.raises(InputError, match="invalid JSON"):
        read_frame_file(path)
    path.write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError, match="format"):
        read_frame_file(path)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    path.write_text(
        json.dumps(
            {"format": FRAME_FORMAT, "bone": "a", "method": "x", "tf_model_anat": bad.tolist()}
        )
    )
    with pytest.raises(InputError, match="not a rigid transform"):
        read_frame_file(path)
    with pytest.raises(InputError, match="not a rigid transform"):
        write_frame_file(path, bone="a", tf_model_anat=bad, method="inertia")


def test_frame_file_for():
    assert frame_file_for("meshes/L1.stl") == Path("meshes/L1.frame.json")


def test_load_bone_model_uses_frame_file(tmp_path: Path):
    v, f = sphere()
    mesh = write_mesh(tmp_path / "L1.ply", v, f)
    tf = rigid(3)
    write_frame_file(frame_file_for(mesh), bone="L1", tf_model_anat=tf, method="landmarks")
    bone = load_bone_model(mesh, "lumbar1")
    assert bone.name == "lumbar1"
    assert bone.is_closed
    np.testing.assert_array_equal(bone.tf_model_anat, tf)
    assert bone.extra["frame_method"] == "landmarks"
    assert bone.extra["frame_file"] == frame_file_for(mesh)


def test_load_bone_model_without_frame_file_uses_inertia(tmp_path: Path):
    box = trimesh.creation.box(extents=[30.0, 20.0, 10.0])
    mesh = write_mesh(tmp_path / "box.stl", np.asarray(box.vertices) + [5.0, 6.0, 7.0], box.faces)
    bone = load_bone_model(mesh, "box")
    assert bone.extra["frame_file"] is None and bone.extra["frame_method"] == "inertia"
    np.testing.assert_allclose(bone.centroid, [5.0, 6.0, 7.0], atol=1e-6)
    rot = bone.tf_model_anat[:3, :3]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
    # the principal axes of a box are its edges
    np.testing.assert_allclose(np.abs(rot).max(axis=0), 1.0, atol=1e-6)
