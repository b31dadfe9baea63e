"""Holding an occluded bone at its prediction (tracking.hold) on a two-bone phantom."""

import json

import numpy as np
import pytest

from fluorotrack.io.poses import read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.tracking.hold import HELD_REASON, collapsed
from fluorotrack.tracking.loop import Tracker
from fluorotrack.tracking.options import TrackingOptions, frame_order
from fluorotrack.tracking.status import FAILED, LOW_SCORE, OK, BoneStatus, pose_jump

OCCLUDED = (2, 3)


@pytest.fixture(scope="module")
def stacked(helpers, tmp_path_factory):
    folder = tmp_path_factory.mktemp("stacked")
    # 12 mm apart: the occluder box stays out of A's region of interest (its edges there
    # lower the edge similarity of A too)
    truth = helpers.write_stacked_trial(folder, 5, occluded=OCCLUDED, gap_mm=12.0)
    return folder, truth


def _records(out):
    return [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


def test_only_score_failures_collapse():
    verdicts = {"A": (BoneStatus(FAILED, "score 0.1 below 0.5 x reference 0.6"), None, 0.1),
                "B": (BoneStatus(FAILED, "no edges in a view (0 edge pixels, fewer than 50)"),
                      None, float("nan")),
                "C": (BoneStatus(LOW_SCORE, "score 0.4 below 0.8 x reference 0.6"), None, 0.4),
                "D": (BoneStatus(FAILED, "pose jump of 30.0 mm / 2.0 deg over 1 frame(s)"),
                      None, 0.5),
                "E": (BoneStatus(OK), None, 0.6)}
    assert collapsed(verdicts, {}) == ["A", "D"]
    assert collapsed(verdicts, {"A": "held", "D": "held"}) == []


def test_an_occluded_bone_is_held_and_its_neighbour_tracked(stacked, tmp_path):
    folder, truth = stacked
    trial = load_trial(folder)
    # one registration per frame; holding is opt-in
    options = TrackingOptions.from_mapping({"predictor": "velocity", "hold": True})
    summary = Tracker(trial, options=options).run(tmp_path / "run", frame_order(0, 5))
    recs = {r["frame"]: r for r in _records(tmp_path / "run")}
    for k in OCCLUDED:
        assert recs[k]["status"]["B"] == FAILED
        assert recs[k]["reason"]["B"].startswith(HELD_REASON)
        assert list(recs[k]["hold"]["held"]) == ["B"]
    assert summary.failed_frames == {"A": [], "B": list(OCCLUDED)}
    assert set(OCCLUDED) <= set(summary.flagged_frames["B"])
    poses = {(r.frame, r.bone): r.tf_world_bone
             for r in read_poses_csv(tmp_path / "run" / "poses.csv")}
    for k in range(5):  # the neighbour is never dragged
        dist, _ = pose_jump(truth["A"][k], poses[(k, "A")], np.zeros(3))
        assert dist < 0.5, (k, dist)
    assert recs[4]["status"]["B"] != FAILED  # back in the first frame after the occluder
    dist, _ = pose_jump(truth["B"][4], poses[(4, "B")], np.zeros(3))
    assert dist < 1.0
    # interrupted in a held frame, then resumed: the same bytes
    cut = tmp_path / "cut"

    def stop_at(rec):
        if rec["frame"] == OCCLUDED[0] and not rec.get("resumed"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Tracker(trial, options=options).run(cut, frame_order(0, 5), on_frame=stop_at)
    Tracker(trial, options=options).run(cut, frame_order(0, 5), resume=True)
    assert (cut / "poses.csv").read_bytes() == (tmp_path / "run" / "poses.csv").read_bytes()
