import json

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.io.poses import PoseRow, read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.tracking.directions import DISAGREE_DEG, DISAGREE_MM, merge_rows, track_both
from fluorotrack.tracking.loop import Tracker


def _row(frame, x, status="ok", score=1.0):
    tf = params_to_transform(np.array([x, 0.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(3))
    return PoseRow(frame, "A", tf, {"score": score, "status": status, "predictor": "velocity"})


def test_merge_keeps_the_better_pose_and_flags_disagreement():
    fwd = [_row(0, 0.0), _row(1, 1.0, "low-score", 0.9), _row(2, 2.0, score=0.5), _row(3, 3.0)]
    bwd = [_row(1, 1.1, "ok", 0.5), _row(2, 2.0 + 2 * DISAGREE_MM, score=0.8), _row(4, 4.0)]
    rows, table = merge_rows(fwd, bwd, {"A": np.zeros(3)})
    got = {r.frame: r for r in rows}
    assert sorted(got) == [0, 1, 2, 3, 4]
    assert got[0].extra["direction"] == "forward" and got[0].extra["disagreement_mm"] == ""
    assert got[1].extra["direction"] == "backward"  # ok beats low-score
    assert got[1].extra["status"] == "ok"
    assert got[1].extra["disagreement_mm"] == pytest.approx(0.1)
    # higher score kept, but the two directions disagree: low-score whatever the run said
    assert got[2].extra["direction"] == "backward" and got[2].extra["status"] == "low-score"
    assert got[4].extra["direction"] == "backward"
    entry = {e["frame"]: e for e in table["A"]}
    assert entry[3]["backward"] is None and entry[3]["forward"]["status"] == "ok"
    assert entry[2]["disagreement_mm"] == pytest.approx(2 * DISAGREE_MM)


def test_both_directions_merge_and_resume_identically(trial_factory, tmp_path):
    folder, truth = trial_factory(16)
    trial = load_trial(folder)
    summary = track_both(Tracker(trial), tmp_path, 0, 6)
    assert (tmp_path / "forward" / "poses.csv").is_file()
    back = [json.loads(line)["frame"] for line in
            (tmp_path / "backward" / "frames.jsonl").read_text().splitlines()]
    assert back == [5, 4, 3, 2, 1, 0]
    rows = read_poses_csv(tmp_path / "poses.csv")
    assert [r.frame for r in rows] == list(range(6))
    for r in rows:
        assert np.linalg.norm(r.tf_world_bone[:3, 3] - truth[r.frame][:3, 3]) < 0.5
        assert r.extra["direction"] in ("forward", "backward")
        assert float(r.extra["disagreement_mm"]) < DISAGREE_MM
        # (the ellipsoid's two runs differ by up to 5 deg in rotation: flagged)
        if float(r.extra["disagreement_deg"]) > DISAGREE_DEG:
            assert r.extra["status"] == "low-score"
    counts = summary.status_counts["E"]
    assert summary.failed_frames["E"] == [] and counts["ok"] + counts["low-score"] == 6
    assert summary.flagged_frames["E"] == [r.frame for r in rows if r.extra["status"] != "ok"]
    doc = json.loads((tmp_path / "directions.json").read_text())
    assert doc["outcome"]["E"]["failed"] == [] and len(doc["bones"]["E"]) == 6
    merged = (tmp_path / "poses.csv").read_bytes()
    again = track_both(Tracker(trial), tmp_path, 0, 6, resume=True)
    assert again.resumed == 12 and (tmp_path / "poses.csv").read_bytes() == merged
    single = tmp_path / "single"
    Tracker(trial).run(single, [0, 1])
    with pytest.raises(InputError, match="one-direction run"):
        track_both(Tracker(trial), single, 0, 2)


class _Killed(Exception):
    pass


def test_both_directions_interrupted_in_the_backward_run_resume_identically(
        trial_factory, tmp_path):
    folder, _ = trial_factory(16)
    trial = load_trial(folder)
    full = tmp_path / "full"
    track_both(Tracker(trial), full, 0, 5)
    seen = []

    def stop(rec):
        seen.append(rec["frame"])
        if len(seen) == 7:  # the forward run's 5 frames, then two backward frames
            raise _Killed

    cut = tmp_path / "cut"
    with pytest.raises(_Killed):
        track_both(Tracker(trial), cut, 0, 5, on_frame=stop)
    assert not (cut / "poses.csv").exists()
    summary = track_both(Tracker(trial), cut, 0, 5, resume=True)
    assert summary.resumed == 7
    for name in ("poses.csv", "directions.json", "forward/poses.csv", "backward/poses.csv"):
        assert (cut / name).read_bytes() == (full / name).read_bytes(), name
