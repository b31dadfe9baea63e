"""frames.jsonl: one FrameRecord type for register and track; version-1 files still read."""

import json

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.frame_records import (
    FRAME_FORMAT,
    FrameRecord,
    dumps_record,
    read_frame_records,
)

EYE = np.eye(4).tolist()

#: A line as `fluorotrack register` wrote it before version 2 (flat, one status per frame).
REGISTER_V1 = {
    "frame": 3, "status": "unconverged", "objective": 1.5, "initial_objective": -10.0,
    "scores": {"T11": 0.34, "L1": 0.43}, "camera_scores": {"T11": {"cam1": 0.18}},
    "penetration": {"T11|L1": 0.0}, "iterations": 21, "evaluations": 1288, "seconds": 12.6,
    "converged": False, "message": "stopped", "stages": [{"step": 2.0, "iterations": 6}],
    "poses": {"T11": EYE, "L1": EYE},
}

#: A line as `fluorotrack track` wrote it before version 2 (no format key).
TRACK_V1 = {
    "frame": 0, "status": {"T11": "ok", "L1": "failed"}, "scores": {"T11": 0.46, "L1": None},
    "predictor": {"T11": "initial", "L1": "initial"}, "prediction": {},
    "reason": {"L1": "penetrates"}, "support": {"T11": 0.81}, "edge_pixels": {"cam1": 3099},
    "registration": {"objective": -7513.9, "iterations": 45, "evaluations": 2499,
                     "seconds": 9.7, "converged": True, "message": "no decrease"},
    "landmarks": {"T11": [[1.0, 2.0, 3.0]]}, "first": True, "seconds_total": 11.0,
}


def test_register_v1_line_reads_with_a_status_per_bone():
    rec = FrameRecord.from_json(REGISTER_V1)
    assert rec.frame == 3
    assert rec.status == {"T11": "unconverged", "L1": "unconverged"}
    assert rec.scores == {"T11": 0.34, "L1": 0.43}
    assert rec.registration["evaluations"] == 1288
    assert rec.registration["stages"] == [{"step": 2.0, "iterations": 6}]
    assert "poses" not in rec.registration and "status" not in rec.registration
    assert rec.poses == {"T11": EYE, "L1": EYE}
    assert rec.seconds == 12.6


def test_track_v1_line_reads_unchanged_but_for_the_format():
    rec = FrameRecord.from_json(TRACK_V1)
    assert rec.status == TRACK_V1["status"]
    assert rec.registration == TRACK_V1["registration"]
    assert rec.extra["predictor"] == TRACK_V1["predictor"]
    assert rec.seconds == 11.0
    assert rec.to_json() == {"format": FRAME_FORMAT, **TRACK_V1}


def test_version_2_round_trip_and_unknown_format():
    for doc in (REGISTER_V1, TRACK_V1):
        line = dumps_record(doc)
        back = json.loads(line)
        assert back["format"] == FRAME_FORMAT
        assert FrameRecord.from_json(back) == FrameRecord.from_json(doc)
        assert isinstance(back["status"], dict)
    with pytest.raises(InputError, match="unknown frame record format"):
        FrameRecord.from_json({**TRACK_V1, "format": "fluorotrack-frame/9"})
    with pytest.raises(InputError, match="not a frame record"):
        FrameRecord.from_json({"status": "ok"})


def test_old_files_of_both_schemas_read(tmp_path):
    path = tmp_path / "frames.jsonl"
    path.write_text(json.dumps(REGISTER_V1) + "\n" + json.dumps(TRACK_V1) + "\n{\"fra")
    recs = read_frame_records(path)  # the cut-off last line is left out
    assert [r["frame"] for r in recs] == [3, 0]
    assert all(r["format"] == FRAME_FORMAT for r in recs)
    assert recs[0]["status"] == {"T11": "unconverged", "L1": "unconverged"}
    assert recs[0]["registration"]["iterations"] == 21
    assert recs[1]["status"] == {"T11": "ok", "L1": "failed"}


def test_from_result_is_what_register_writes():
    from fluorotrack.registration.solve import FrameResult

    res = FrameResult(frame=2, poses={"A": np.eye(4)}, scores={"A": 0.5}, objective=1.0,
                      penetration={}, iterations=3, evaluations=40, seconds=0.5,
                      converged=True, message="converged")
    doc = FrameRecord.from_result(res).to_json()
    assert doc["format"] == FRAME_FORMAT
    assert doc["status"] == {"A": "ok"}
    assert doc["registration"]["evaluations"] == 40
    assert doc["poses"] == {"A": EYE}
    assert FrameRecord.from_json(doc).seconds == 0.5


def test_register_lines_carry_the_per_bone_status():
    # The registration's own form with per-bone verdicts: each bone keeps its status, a bone
    # with geometry problems is flagged (what poses.csv says per row).
    doc = {**REGISTER_V1, "status": "flagged", "bone_status": {"T11": "ok", "L1": "worse"},
           "problems": {"T11": ["outside every view"]}, "unmeasurable": ["T11"]}
    rec = FrameRecord.from_json(doc)
    assert rec.status == {"T11": "flagged", "L1": "worse"}
    assert rec.extra["problems"] == {"T11": ["outside every view"]}
    assert "bone_status" in rec.registration
