"""The viewer session: nudges in the anatomical frame, contours, series, background runs."""

from __future__ import annotations

import numpy as np
import pytest

from fluorotrack.geometry.transforms import rotation_angle_deg
from fluorotrack.io.picks import read_picks_csv
from fluorotrack.io.poses import read_poses_csv
from fluorotrack.viewer.session import nudge_pose, raw_to_shown, shown_to_raw


def test_picked_pixels_are_stored_before_the_trapezoid_correction():
    h = np.array([[1.02, 0.01, -3.0], [0.005, 0.98, 2.0], [1e-5, -2e-5, 1.0]])
    raw = np.array([400.25, 311.5])
    shown = raw_to_shown(h, raw)
    p = h @ [*raw, 1.0]
    np.testing.assert_allclose(shown, p[:2] / p[2])
    np.testing.assert_allclose(shown_to_raw(h, shown), raw, atol=1e-9)
    np.testing.assert_array_equal(shown_to_raw(None, shown), shown)


def test_nudges_move_along_and_about_the_anatomical_axes():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    anat = np.eye(4)
    anat[:3, :3], anat[:3, 3] = q, [4.0, -2.0, 7.0]
    q2, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q2 *= np.sign(np.linalg.det(q2))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = q2, [10.0, 20.0, 30.0]
    origin = (pose @ anat)[:3, 3]
    axes = (pose @ anat)[:3, :3]
    for i, axis in enumerate("xyz"):
        moved = nudge_pose(pose, anat, f"t{axis}", 2.5)
        np.testing.assert_allclose((moved @ anat)[:3, 3] - origin, 2.5 * axes[:, i], atol=1e-12)
        np.testing.assert_allclose(moved[:3, :3], pose[:3, :3], atol=1e-12)
        turned = nudge_pose(pose, anat, f"r{axis}", 3.0)
        np.testing.assert_allclose((turned @ anat)[:3, 3], origin, atol=1e-12)  # about the origin
        assert rotation_angle_deg(pose[:3, :3].T @ turned[:3, :3]) == pytest.approx(3.0)
        np.testing.assert_allclose((turned @ anat)[:3, i], axes[:, i], atol=1e-12)  # its own axis


@pytest.mark.slow
def test_frame_state_contours_follow_a_nudge_and_the_file_records_it(session, result_dir):
    before = session.frame_state(1)
    assert set(before["contours"]) == {"cam1", "cam2"}
    assert all(len(before["contours"]["cam1"][b]) > 40 for b in session.bones)
    after = session.nudge(1, "L1", "tx", 2.0)
    for cam in ("cam1", "cam2"):
        old = np.array(before["contours"][cam]["L1"]).reshape(-1, 2)
        new = np.array(after["contours"][cam]["L1"]).reshape(-1, 2)
        assert np.linalg.norm(new.mean(axis=0) - old.mean(axis=0)) > 0.5  # px (0.78 px/mm)
        np.testing.assert_array_equal(after["contours"][cam]["T11"], before["contours"][cam]["T11"])
    rows = {(r.frame, r.bone): r for r in read_poses_csv(result_dir / "poses.csv")}
    assert rows[(1, "L1")].extra["status"] == "corrected"
    assert (result_dir / "poses.replaced.csv").read_text().count("\n1,L1,") == 1


@pytest.mark.slow
def test_a_bone_without_a_row_is_shown_at_its_nearest_pose_and_can_be_written(session):
    state = session.frame_state(4)
    assert state["bones"]["L2"]["source"] in ("frame 3", "frame 5")
    assert state["bones"]["L2"]["status"] is None
    assert 4 in session.series()["flagged"] and 3 in session.series()["flagged"]
    session.nudge(4, "L2", "rz", 0.5)
    assert session.frame_state(4)["bones"]["L2"]["source"] == "result"
    assert 4 not in session.series()["flagged"]


@pytest.mark.slow
def test_series_hold_scores_and_joint_angles_of_consecutive_bones(session):
    series = session.series()
    assert [j["name"] for j in series["joints"]] == ["T12 rel. T11", "L1 rel. T12", "L2 rel. L1"]
    l2 = series["joints"][2]["angles_deg"]
    assert l2[4] == [None, None, None] and all(v is not None for v in l2[0])
    assert series["scores"]["T11"][0] == 0.5


@pytest.mark.slow
def test_landmark_candidates_project_near_the_bone(session):
    names = session.landmark_candidates("L1")
    assert {"+x", "-x", "+y", "-y", "+z", "-z"} <= set(names)
    where = session.projected_landmarks(0, "L1")
    seg = np.array(session.frame_state(0)["contours"]["cam1"]["L1"]).reshape(-1, 2)
    lo, hi = seg.min(axis=0) - 3, seg.max(axis=0) + 3
    for uv in where["cam1"].values():
        assert np.all(uv >= lo) and np.all(uv <= hi)
    picks = session.add_pick(0, "L1", "+x", "cam1", 100.0, 50.25)
    picks = session.add_pick(0, "L1", "+x", "cam1", 101.0, 50.25)  # moved, not added
    assert [(p["u"], p["v"]) for p in picks] == [(101.0, 50.25)]
    assert session.picks_path.read_text().count("\n") == 2
    stored = read_picks_csv(session.picks_path)
    assert stored[0].uv.tolist() == [101.0, 50.25]  # no trapezoid: stored as shown
    with pytest.raises(LookupError):
        session.add_pick(0, "L1", "nonsense", "cam1", 1.0, 1.0)


@pytest.mark.slow
def test_register_from_here_recovers_a_displaced_bone(session, result_dir, truth_pose):
    for _ in range(2):
        session.nudge(2, "T12", "tx", 1.0)
    displaced = session.result.pose(2, "T12")
    job = session.jobs.wait(session.register_from_here(2), timeout=600)
    assert job.state == "done", job.error
    rows = {(r.frame, r.bone): r for r in read_poses_csv(result_dir / "poses.csv")}
    centre = session.bones["T12"].centroid
    true = truth_pose(2, "T12")

    def error(tf):  # distance of the bone's centroid from its true place, mm
        return np.linalg.norm((tf[:3, :3] - true[:3, :3]) @ centre + tf[:3, 3] - true[:3, 3])

    assert error(displaced) == pytest.approx(2.0, abs=1e-6)
    assert error(rows[(2, "T12")].tf_world_bone) < 0.5 * error(displaced)
    assert rows[(2, "T12")].extra["status"] in ("ok", "unconverged")
    replaced = (result_dir / "poses.replaced.csv").read_text()
    assert replaced.count(",register,") == 4  # every bone of the frame registered


@pytest.mark.slow
def test_track_from_here_backward_writes_the_frames_it_tracked(quick_session, result_dir,
                                                                truth_pose):
    session = quick_session
    job = session.jobs.wait(session.track_from_here(1, reverse=True), timeout=900)
    assert job.state == "done", job.error
    assert job.result["frames"] == [1, 0]
    rows = {(r.frame, r.bone): r for r in read_poses_csv(result_dir / "poses.csv")}
    tracked = [rows[(k, b)] for k in (0, 1) for b in session.bones
               if rows[(k, b)].extra.get("predictor") in ("initial", "velocity", "previous")]
    assert tracked  # rows written by this run (the test result has no predictor column)
    for row in tracked:
        centre, true = session.bones[row.bone].centroid, truth_pose(row.frame, row.bone)
        tf = row.tf_world_bone
        err = np.linalg.norm((tf[:3, :3] - true[:3, :3]) @ centre + tf[:3, 3] - true[:3, 3])
        assert err < 10.0, (row.frame, row.bone, err)  # near the bone (336 px views, 2 stages)
    replaced = (result_dir / "poses.replaced.csv").read_text()
    assert replaced.count(",track,") == len(tracked)
    assert (result_dir / ".viewer-runs" / "track-1-backward" / "frames.jsonl").is_file()


@pytest.mark.slow
def test_the_result_folder_is_locked_while_viewed(session, viewer_trial, result_dir):
    from fluorotrack.errors import InputError
    from fluorotrack.io.run_folder import LOCK_NAME, OutputLock
    from fluorotrack.viewer.session import ViewerSession

    assert (result_dir / LOCK_NAME).is_file()
    with pytest.raises(InputError, match="in use by `fluorotrack view`"):
        OutputLock(result_dir, "track").acquire()  # what register / track would meet
    session.close()
    assert not (result_dir / LOCK_NAME).exists()
    again = ViewerSession(viewer_trial, result_dir, prefetch=0)
    again.close()
