"""The viewer's result: corrections in poses.csv, the rows they replace kept in order."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from fluorotrack.io.poses import PoseRow, read_poses_csv, write_poses_csv
from fluorotrack.viewer.result import CORRECTED, REPLACED_HEADER, EditableResult


def _pose(x: float) -> np.ndarray:
    tf = np.eye(4)
    tf[:3, 3] = [x, 2.0, 3.0]
    return tf


@pytest.fixture
def result(tmp_path):
    rows = [PoseRow(k, b, _pose(10 * k + i), {"score": 1.0 + k, "status": "ok", "predictor": "t"})
            for k in range(3) for i, b in enumerate(("A", "B"))]
    rows[3].extra["status"] = "low-score"  # frame 1, B
    write_poses_csv(tmp_path / "poses.csv", [r for r in rows if (r.frame, r.bone) != (2, "A")],
                    ("score", "status", "predictor"))
    return EditableResult(tmp_path, ["A", "B"])


def test_replacing_rows_keeps_the_earlier_ones_in_order(result, tmp_path):
    result.replace([PoseRow(1, "B", _pose(-1.0), {"score": float("nan"), "status": CORRECTED})],
                   "nudge")
    result.replace([PoseRow(1, "B", _pose(-2.0), {"score": 0.7, "status": "ok"})], "register")
    rows = {(r.frame, r.bone): r for r in read_poses_csv(tmp_path / "poses.csv")}
    assert len(rows) == 5  # one row per (frame, bone), frame 2 A still absent
    assert rows[(1, "B")].tf_world_bone[0, 3] == -2.0
    assert rows[(1, "B")].extra["status"] == "ok"
    assert rows[(0, "A")].extra["predictor"] == "t"  # other columns kept
    with open(tmp_path / "poses.replaced.csv", newline="") as fh:
        replaced = list(csv.DictReader(fh))
    assert tuple(replaced[0]) == REPLACED_HEADER
    assert [r["replaced_by"] for r in replaced] == ["nudge", "register"]
    assert [float(r["m03"]) for r in replaced] == [11.0, -1.0]  # the original first
    assert [r["status"] for r in replaced] == ["low-score", CORRECTED]
    assert replaced[0]["extra"] == '{"predictor": "t"}'


def test_a_new_row_for_a_missing_pose_replaces_nothing(result, tmp_path):
    assert 2 in result.flagged(3)
    result.replace([PoseRow(2, "A", _pose(5.0), {"score": 0.1, "status": CORRECTED})], "nudge")
    assert not (tmp_path / "poses.replaced.csv").exists()
    assert result.flagged(3) == [1]  # frame 1 still holds a low-score row
    assert EditableResult(tmp_path, ["A", "B"]).status(2, "A") == CORRECTED


def test_nearest_pose_and_status_of_a_missing_row(result):
    frame, tf = result.nearest_pose(2, "A")
    assert frame == 1 and tf[0, 3] == 10.0
    assert result.status(2, "A") is None
    assert result.score(1, "A") == 2.0
