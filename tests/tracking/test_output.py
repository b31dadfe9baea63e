import json

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.poses import PoseRow, read_poses_csv
from fluorotrack.tracking.output import TrackOutput, read_frame_records


def _frame(k, bones=("A", "B"), failed=()):
    rows, status = [], {}
    for i, b in enumerate(bones):
        if b in failed:
            status[b] = "failed"
            continue
        tf = np.eye(4)
        tf[:3, 3] = [k + 0.1 * i, 1.0 / 3.0, -k]
        rows.append(PoseRow(k, b, tf, {"score": 1.5 + k / 7, "status": "ok",
                                       "predictor": "template"}))
        status[b] = "ok"
    return rows, {"frame": k, "status": status}


SETTINGS = {"trial": "t", "frames": [0, 1, 2, 3]}


def test_append_and_resume_roundtrip(tmp_path):
    with TrackOutput(tmp_path, SETTINGS) as out:
        assert out.state.records == []
        for k in range(3):
            out.append(*_frame(k, failed=("B",) if k == 1 else ()))
    rows = read_poses_csv(tmp_path / "poses.csv")
    assert [(r.frame, r.bone) for r in rows] == [(0, "A"), (0, "B"), (1, "A"), (2, "A"), (2, "B")]
    with TrackOutput(tmp_path, SETTINGS, resume=True) as out:
        assert [r["frame"] for r in out.state.records] == [0, 1, 2]
        assert len(out.state.rows) == 5
        np.testing.assert_array_equal(out.state.poses()[(2, "B")], _frame(2)[0][1].tf_world_bone)
        assert out.state.rows[2].extra["score"] == 1.5 + 1 / 7  # exact round trip
        out.append(*_frame(3))
    assert [r["frame"] for r in read_frame_records(tmp_path / "frames.jsonl")] == [0, 1, 2, 3]


def test_existing_run_needs_resume_or_overwrite(tmp_path):
    with TrackOutput(tmp_path, SETTINGS) as out:
        out.append(*_frame(0))
    with pytest.raises(InputError, match="--resume"):
        TrackOutput(tmp_path, SETTINGS)
    with pytest.raises(InputError, match="other settings"):
        TrackOutput(tmp_path, {**SETTINGS, "frames": [0, 1]}, resume=True)
    with TrackOutput(tmp_path, SETTINGS, overwrite=True) as out:
        assert out.state.records == []
    assert read_poses_csv(tmp_path / "poses.csv") == []
    (tmp_path / "track.json").unlink()  # not a tracking run any more: never deleted silently
    with pytest.raises(InputError, match="track.json: missing"):
        TrackOutput(tmp_path, SETTINGS, resume=True)
    assert (tmp_path / "poses.csv").exists()
    with TrackOutput(tmp_path / "new", SETTINGS, resume=True) as out:  # nothing to resume
        assert out.state.records == []


@pytest.mark.parametrize("cut", ["rows_only", "half_row", "half_line"])
def test_resume_cuts_an_unfinished_frame(tmp_path, cut):
    with TrackOutput(tmp_path, SETTINGS) as out:
        for k in range(2):
            out.append(*_frame(k))
    rows, rec = _frame(2)
    poses = tmp_path / "poses.csv"
    frames = tmp_path / "frames.jsonl"
    if cut == "rows_only":  # killed between the rows and the jsonl line
        with TrackOutput(tmp_path, SETTINGS, resume=True) as out:
            out._poses.append(rows)
    elif cut == "half_row":  # killed while writing the rows
        with open(poses, "a") as fh:
            fh.write("2,A,1.0,0.0,")
    else:  # killed while writing the jsonl line, after the rows
        with TrackOutput(tmp_path, SETTINGS, resume=True) as out:
            out._poses.append(rows)
        with open(frames, "a") as fh:
            fh.write(json.dumps(rec)[:10])
    with TrackOutput(tmp_path, SETTINGS, resume=True) as out:
        assert [r["frame"] for r in out.state.records] == [0, 1]
        assert {r.frame for r in out.state.rows} == {0, 1}
    assert {r.frame for r in read_poses_csv(poses)} == {0, 1}
    assert frames.read_text().endswith("\n")
    assert len(frames.read_text().splitlines()) == 2


def test_corrupt_jsonl_line_is_an_input_error(tmp_path):
    with TrackOutput(tmp_path, SETTINGS) as out:
        out.append(*_frame(0))
    with open(tmp_path / "frames.jsonl", "a") as fh:
        fh.write("not json\n")
    with pytest.raises(InputError, match="frames.jsonl: line 2"):
        TrackOutput(tmp_path, SETTINGS, resume=True)
