import math

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.evaluation.errors import anatomical_errors, compute_errors, summarize_errors


def rx(deg):
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def ry(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def rz(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def tf(rot, trans):
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = trans
    return out


# A bone whose anatomical frame is rotated and offset in its model (mesh) coordinates, and a
# true pose that rotates and moves it in the world: the error must not depend on either.
TF_MODEL_ANAT = tf(rz(30.0) @ rx(-20.0), [12.0, -4.0, 55.0])
TF_WORLD_BONE_TRUE = tf(ry(40.0) @ rz(-75.0), [3.0, 100.0, -20.0])


def estimated_pose(rot_err, d_anat):
    """Pose whose anatomical frame is the true one moved by d_anat then rotated by rot_err."""
    tf_world_anat_true = TF_WORLD_BONE_TRUE @ TF_MODEL_ANAT
    tf_world_anat_est = tf_world_anat_true @ tf(rot_err, d_anat)
    return tf_world_anat_est @ np.linalg.inv(TF_MODEL_ANAT)


def test_one_mm_along_x_two_degrees_about_y():
    est = estimated_pose(ry(2.0), [1.0, 0.0, 0.0])
    # independent check of the construction: the origin moved by 1 mm along the true x axis
    tf_world_anat_true = TF_WORLD_BONE_TRUE @ TF_MODEL_ANAT
    origin_true = tf_world_anat_true[:3, 3]
    origin_est = (est @ TF_MODEL_ANAT)[:3, 3]
    np.testing.assert_allclose(origin_est - origin_true, tf_world_anat_true[:3, 0], atol=1e-12)
    d, r, angle = anatomical_errors(TF_WORLD_BONE_TRUE, est, TF_MODEL_ANAT)
    np.testing.assert_allclose(d, [1.0, 0.0, 0.0], atol=1e-9)
    # (theta about x, phi about y, psi about z)
    np.testing.assert_allclose(r, [0.0, 2.0, 0.0], atol=1e-9)
    assert angle == pytest.approx(2.0, abs=1e-9)


def test_general_error_follows_yxz_sequence():
    # R_err = Ry(phi) Rx(theta) Rz(psi): intrinsic y, then x, then z
    est = estimated_pose(ry(2.0) @ rx(-1.5) @ rz(0.7), [0.3, -0.2, 1.1])
    d, r, _ = anatomical_errors(TF_WORLD_BONE_TRUE, est, TF_MODEL_ANAT)
    np.testing.assert_allclose(d, [0.3, -0.2, 1.1], atol=1e-9)
    np.testing.assert_allclose(r, [-1.5, 2.0, 0.7], atol=1e-9)


def _trial_like(n_frames=6, seed=0):
    rng = np.random.default_rng(seed)
    truth, result, status = {}, {}, {}
    expected = {}
    for bone in ("A", "B", "C"):
        truth[bone], result[bone] = {}, {}
        for k in range(n_frames):
            truth[bone][k] = TF_WORLD_BONE_TRUE
            d = rng.normal(0, 0.5, 3)
            angles = rng.normal(0, 0.5, 3)  # theta, phi, psi
            result[bone][k] = estimated_pose(ry(angles[1]) @ rx(angles[0]) @ rz(angles[2]), d)
            expected[(bone, k)] = np.concatenate([d, angles])
            status[(k, bone)] = "ok"
    return truth, result, status, expected


def test_summary_against_numpy():
    truth, result, status, expected = _trial_like()
    del result["B"][3]  # a failed frame: the tracker writes no row for it
    status[(3, "B")] = "failed"
    status[(4, "C")] = "failed"  # a failed frame that still has a pose is evaluated
    table = compute_errors(truth, result, {b: TF_MODEL_ANAT for b in truth}, status=status)
    assert len(table.bones) == 17
    assert table.missing == {"A": [], "B": [3], "C": []}
    assert table.failed == {"A": [], "B": [3], "C": [4]}
    summary = summarize_errors(table, unarticulated=["C"])
    rows = np.array([v for (b, k), v in expected.items() if not (b == "B" and k == 3)])
    trans = np.abs(rows[:, :3]).ravel()
    rot = np.abs(rows[:, 3:]).ravel()
    assert summary["translation_mean_mm"] == pytest.approx(trans.mean(), abs=1e-9)
    assert summary["translation_sd_mm"] == pytest.approx(trans.std(ddof=1), abs=1e-9)
    assert summary["rotation_mean_deg"] == pytest.approx(rot.mean(), abs=1e-9)
    assert summary["rotation_sd_deg"] == pytest.approx(rot.std(ddof=1), abs=1e-9)
    assert summary["worst_mm"] == pytest.approx(np.linalg.norm(rows[:, :3], axis=1).max())
    assert summary["missing"] == 1
    assert summary["failed"] == 2
    c_rows = np.array([v for (b, k), v in expected.items() if b == "C"])
    c = summary["bones"]["C"]
    assert c["articulated"] is False
    assert summary["bones"]["A"]["articulated"] is True
    assert c["dy_mean_mm"] == pytest.approx(np.abs(c_rows[:, 1]).mean(), abs=1e-9)
    assert c["psi_sd_deg"] == pytest.approx(np.abs(c_rows[:, 5]).std(ddof=1), abs=1e-9)
    assert summary["groups"]["unarticulated"]["bones"] == ["C"]
    assert summary["groups"]["articulated"]["n"] == 11


def test_single_bone_is_unarticulated_and_bad_names_rejected():
    truth, result, status, _ = _trial_like()
    one = {"A": truth["A"]}
    table = compute_errors(one, result, {"A": TF_MODEL_ANAT})
    summary = summarize_errors(table)
    assert summary["bones"]["A"]["articulated"] is False
    assert list(summary["groups"]) == ["unarticulated"]
    with pytest.raises(InputError, match="Z"):
        summarize_errors(table, unarticulated=["Z"])
    with pytest.raises(InputError, match="none of the truth bones"):
        compute_errors(one, {"X": result["A"]}, {"A": TF_MODEL_ANAT})
