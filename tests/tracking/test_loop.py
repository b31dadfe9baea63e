import json

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.io.poses import read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.tracking.loop import (
    Tracker,
    TrackingOptions,
    frame_order,
    parse_frames,
    track_trial,
)

N = 8


class Killed(Exception):
    pass


def _poses(out):
    return {(r.frame, r.bone): r.tf_world_bone for r in read_poses_csv(out / "poses.csv")}


def _records(out):
    return [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def full_run(trial_factory, tmp_path_factory):
    folder, truth = trial_factory(N)
    out = tmp_path_factory.mktemp("full")
    summary = track_trial(load_trial(folder), out)
    return folder, truth, out, summary


def test_every_frame_tracked_close_to_truth(full_run):
    folder, truth, out, summary = full_run
    assert summary.done == N and summary.status_counts["E"]["ok"] == N
    assert summary.predictor_counts["E"]["initial"] == 1
    assert summary.predictor_counts["E"]["template"] >= N - 3
    poses = _poses(out)
    assert sorted(poses) == [(k, "E") for k in range(N)]
    for k in range(N):
        assert np.linalg.norm(poses[(k, "E")][:3, 3] - truth[k][:3, 3]) < 0.5
    recs = _records(out)
    assert [r["frame"] for r in recs] == list(range(N))
    assert recs[0]["first"] and len(recs[0]["landmarks"]["E"]) >= 3
    assert all(r["status"] == {"E": "ok"} for r in recs)
    rows = read_poses_csv(out / "poses.csv")
    assert {r.extra["predictor"] for r in rows} <= {"initial", "template", "velocity"}
    assert all(r.extra["status"] == "ok" and r.extra["score"] > 0 for r in rows)


def test_interrupted_then_resumed_run_is_identical(full_run, tmp_path):
    folder, _, out_full, _ = full_run
    trial = load_trial(folder)

    def stop_at_4(rec):
        if rec["frame"] == 4 and not rec.get("resumed"):
            raise Killed

    with pytest.raises(Killed):
        Tracker(trial).run(tmp_path, frame_order(0, N), on_frame=stop_at_4)
    assert len(_records(tmp_path)) == 5
    # a half-written next frame (rows written, process killed before its jsonl line)
    with open(tmp_path / "poses.csv", "a") as fh:
        fh.write("5,E,1.0,0.0,0.0,0.0,0.0,1.0,0.0,0.0,0.0,0.0,1.0,0.0,1.2,ok,template\n")
    seen = []
    summary = Tracker(load_trial(folder)).run(tmp_path, frame_order(0, N), resume=True,
                                              on_frame=seen.append)
    assert summary.resumed == 5 and summary.done == N
    assert sum(bool(r.get("resumed")) for r in seen) == 5
    full, resumed = _poses(out_full), _poses(tmp_path)
    assert sorted(full) == sorted(resumed)
    for key in full:
        np.testing.assert_array_equal(resumed[key], full[key])
    strip = ("seconds_total", "registration")
    a = [{k: v for k, v in r.items() if k not in strip} for r in _records(out_full)]
    b = [{k: v for k, v in r.items() if k not in strip} for r in _records(tmp_path)]
    assert a == b


def test_blank_frames_fail_and_tracking_recovers(trial_factory, tmp_path):
    folder, truth = trial_factory(16, blank=(6, 7))
    start = {"E": params_to_transform(np.array([0.5, -0.4, 0.3, 0.0, 0.01, 0.0]), np.zeros(3))
             @ truth[3]}
    summary = track_trial(load_trial(folder), tmp_path, frames=(3, 12), initial=start)
    assert summary.failed_frames["E"] == [6, 7]
    recs = {r["frame"]: r for r in _records(tmp_path)}
    for k in (6, 7):
        assert recs[k]["status"]["E"] == "failed"
        assert "edges" in recs[k]["reason"]["E"]
    assert recs[8]["prediction"]["E"]["from_frame"] == 5  # predicted across the gap
    assert recs[8]["predictor"]["E"] in ("template", "velocity")
    poses = _poses(tmp_path)
    assert (6, "E") not in poses and (7, "E") not in poses  # never a made-up pose
    for k in range(8, 12):
        assert recs[k]["status"]["E"] == "ok"
        assert np.linalg.norm(poses[(k, "E")][:3, 3] - truth[k][:3, 3]) < 0.5


def test_reverse_run_from_forward_poses(full_run, tmp_path):
    folder, truth, out_full, _ = full_run
    trial = load_trial(folder)
    start = {"E": _poses(out_full)[(5, "E")]}
    summary = Tracker(trial).run(tmp_path, frame_order(0, 6, reverse=True), initial=start)
    assert summary.status_counts["E"]["ok"] == 6
    assert [r["frame"] for r in _records(tmp_path)] == [5, 4, 3, 2, 1, 0]
    poses = _poses(tmp_path)
    for k in range(6):
        assert np.linalg.norm(poses[(k, "E")][:3, 3] - truth[k][:3, 3]) < 0.5


def test_velocity_only_run_uses_no_templates(trial_factory, tmp_path):
    folder, _ = trial_factory(N)
    opts = TrackingOptions.from_mapping({"predictor": "velocity", "template_px": 15})
    summary = Tracker(load_trial(folder), options=opts).run(tmp_path, frame_order(0, 4))
    assert summary.predictor_counts["E"]["template"] == 0
    recs = _records(tmp_path)
    assert "landmarks" not in recs[0]
    good = 0
    for rec in recs:
        expected = "initial" if rec is recs[0] else ("previous" if good < 2 else "velocity")
        assert rec["predictor"]["E"] == expected
        good += rec["status"]["E"] != "failed"


def test_parse_frames_and_order():
    assert parse_frames(None, 10) == (0, 10)
    assert parse_frames("2:5", 10) == (2, 5)
    assert parse_frames(":4", 10) == (0, 4)
    assert parse_frames("7:", 10) == (7, 10)
    assert parse_frames("3", 10) == (3, 4)
    assert parse_frames("5:99", 10) == (5, 10)
    for bad in ("a:b", "1:2:3", "-1:4", "6:6", "12:"):
        with pytest.raises(InputError, match="--frames"):
            parse_frames(bad, 10)
    assert frame_order(2, 5) == [2, 3, 4]
    assert frame_order(2, 5, reverse=True) == [4, 3, 2]


def test_tracking_options_from_table():
    opts = TrackingOptions.from_mapping({"predictor": "previous", "min_correlation": 0.8,
                                         "low_ratio": 0.9})
    assert opts.predictor == "previous"
    assert opts.template.min_correlation == 0.8 and opts.status.low_ratio == 0.9
    assert TrackingOptions.from_mapping(opts.to_dict()) == opts
    with pytest.raises(InputError, match="unknown key"):
        TrackingOptions.from_mapping({"templat_px": 15})
    with pytest.raises(InputError, match="predictor"):
        TrackingOptions.from_mapping({"predictor": "magic"})
    with pytest.raises(InputError, match="template_px"):
        TrackingOptions.from_mapping({"template_px": 14})


def test_divergence_is_never_ok(helpers, tmp_path):
    # Registration crippled (one iteration of 0.01 mm steps) and each frame started from the
    # last result: the poses stay behind the moving bone. Every pose more than 3 mm from the
    # truth must be flagged (failed, or low-score with its reason), never ``ok``.
    folder = tmp_path / "trial"
    truth = helpers.write_synthetic_trial(
        folder, 10, registration={"max_iterations": 1, "steps": [0.01]},
        tracking={"predictor": "previous"},
    )
    track_trial(load_trial(folder), tmp_path / "out")
    recs = {r["frame"]: r for r in _records(tmp_path / "out")}
    poses = _poses(tmp_path / "out")
    flagged = 0
    for k in range(10):
        status = recs[k]["status"]["E"]
        if (k, "E") in poses:
            err = np.linalg.norm(poses[(k, "E")][:3, 3] - truth[k][:3, 3])
            assert err <= 3.0 or status != "ok", (k, err)
        flagged += status != "ok"
        assert status == "ok" or recs[k]["reason"]["E"]
    assert flagged >= 5
