"""One rigid-transform check: a pose accepted in trial.toml is accepted in poses.csv and the
other readers, and a matrix beyond the tolerance is rejected by all of them."""

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.tolerances import ROTATION_TOLERANCE
from fluorotrack.geometry.transforms import rigidity_problem, rotation_problem
from fluorotrack.io.meshes import read_frame_file, write_frame_file
from fluorotrack.io.poses import PoseRow, read_poses_csv, write_poses_csv


def _pose(deviation: float) -> np.ndarray:
    """A rotation about z scaled along x so that max |R^T R - I| is about ``deviation``."""
    c, s = np.cos(0.3), np.sin(0.3)
    tf = np.eye(4)
    tf[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag(
        [np.sqrt(1 + deviation), 1, 1])
    tf[:3, 3] = [10.0, -5.0, 300.0]
    return tf


def _trial_accepts(tmp_path, tf) -> bool:
    import trimesh

    from fluorotrack.geometry.camera import projection_from_krt
    from fluorotrack.io.images import write_tiff16
    from fluorotrack.io.meshes import write_mesh
    from fluorotrack.io.trial import load_trial

    root = tmp_path / "trial"
    sphere = trimesh.creation.icosphere(subdivisions=1)
    write_mesh(root / "A.stl", sphere.vertices * 10.0, sphere.faces)
    k = np.array([[1000.0, 0, 32], [0, 1000.0, 32], [0, 0, 1]])
    lines = ['format = "fluorotrack-trial/1"', 'name = "t"']
    for name, yaw in (("cam1", -0.6), ("cam2", 0.6)):
        r = np.array([[np.cos(yaw), 0, -np.sin(yaw)], [0, 1, 0], [np.sin(yaw), 0, np.cos(yaw)]])
        P = projection_from_krt(k, r, np.array([0.0, 0.0, 800.0]))
        write_tiff16(root / name / "0000.tif", np.zeros((64, 64), np.uint16))
        lines += [f"[cameras.{name}]", f'images = "{name}"',
                  f"projection = {[[float(x) for x in row] for row in P]}"]
    lines += ["[bones.A]", 'mesh = "A.stl"',
              f"initial_pose = {[[float(repr_x) for repr_x in row] for row in tf]}"]
    (root / "trial.toml").write_text("\n".join(lines) + "\n")
    try:
        load_trial(root / "trial.toml")
    except InputError as exc:
        assert "initial_pose" in str(exc)
        return False
    return True


def _poses_csv_accepts(tmp_path, tf) -> bool:
    path = tmp_path / "poses.csv"
    write_poses_csv(path, [PoseRow(0, "A", tf)])
    try:
        read_poses_csv(path)
    except InputError as exc:
        assert "not a proper rotation" in str(exc)
        return False
    return True


def _frame_file_accepts(tmp_path, tf) -> bool:
    path = tmp_path / "A.frame.json"
    try:
        write_frame_file(path, bone="A", tf_model_anat=tf, method="inertia")
        read_frame_file(path)
    except InputError as exc:
        assert "not a rigid transform" in str(exc)
        return False
    return True


@pytest.mark.parametrize("deviation", [0.0, 1e-7, 5e-6, 0.5 * ROTATION_TOLERANCE])
def test_a_pose_accepted_in_trial_toml_is_accepted_everywhere(tmp_path, deviation):
    tf = _pose(deviation)
    assert _trial_accepts(tmp_path, tf)
    assert _poses_csv_accepts(tmp_path, tf)
    assert _frame_file_accepts(tmp_path, tf)
    assert rigidity_problem(tf) is None


@pytest.mark.parametrize("deviation", [3 * ROTATION_TOLERANCE, 0.1])
def test_a_pose_beyond_the_tolerance_is_rejected_everywhere(tmp_path, deviation):
    tf = _pose(deviation)
    assert rigidity_problem(tf) == "not orthonormal"
    assert not _trial_accepts(tmp_path, tf)
    assert not _poses_csv_accepts(tmp_path, tf)
    assert not _frame_file_accepts(tmp_path, tf)


def test_reflections_and_bad_last_rows():
    assert rotation_problem(np.diag([1.0, 1.0, -1.0])) == "a reflection"
    tf = np.eye(4)
    tf[3, 0] = 1e-6
    assert rigidity_problem(tf) == "last row is not [0, 0, 0, 1]"
