"""The arrangement rule (tracking.arrangement): a bone that left its neighbours is flagged."""

import numpy as np
import pytest

from fluorotrack.tracking.arrangement import check_arrangement, update_pairs
from fluorotrack.tracking.options import TrackingOptions
from fluorotrack.tracking.status import FAILED, LOW_SCORE, OK, BoneStatus


class _Bone:
    centroid = np.zeros(3)


BONES = {n: _Bone() for n in ("T11", "T12", "L1", "L2")}
#: a chain 36.5 mm apart along z
REST = {n: np.array([0.0, 0.0, 36.5 * (1.5 - i)]) for i, n in enumerate(BONES)}


def _pose(at):
    tf = np.eye(4)
    tf[:3, 3] = at
    return tf


def _pairs(frame=6):
    pairs = {n: {} for n in BONES}
    update_pairs(pairs, frame, REST)
    return pairs


def _verdicts(centres, status=None):
    status = status or {}
    return {n: (BoneStatus(*status.get(n, (OK,))), _pose(c), 0.5) for n, c in centres.items()}


def test_a_bone_in_a_wrong_place_is_flagged_its_neighbours_are_not():
    now = dict(REST)
    # 33 mm off, turned 1 rad about T12: still 36.5 mm from T12, 9 mm further from T11
    # (within the limit), 25 mm closer to L2: only the pair L1-L2 broke
    now["L1"] = REST["L1"] + np.array([36.5 * np.sin(1.0), 0.0, 36.5 * (1 - np.cos(1.0))])
    out = check_arrangement(_verdicts(now), BONES, _pairs(), 10.0)
    assert out["L1"][0] == BoneStatus(LOW_SCORE, "arrangement: centroid distance to L2 "
                                      "25.0 mm (from 36.5 in frame 6) changed by more than "
                                      "10 mm")
    # the neighbours it left are not blamed
    assert [out[n][0].status for n in ("T11", "T12", "L2")] == [OK, OK, OK]


def test_the_chain_moving_together_is_not_flagged():
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    now = {n: turn @ c + np.array([60.0, -25.0, 40.0]) for n, c in REST.items()}
    out = check_arrangement(_verdicts(now), BONES, _pairs(), 10.0)
    assert all(v[0].status == OK for v in out.values())
    # the limit: T11 9 mm further passes, 11 mm is flagged (and T12 is not)
    for dz, expected in ((9.0, OK), (11.0, LOW_SCORE)):
        moved = dict(REST)
        moved["T11"] = REST["T11"] + np.array([0.0, 0.0, dz])
        out = check_arrangement(_verdicts(moved), BONES, _pairs(), 10.0)
        assert out["T11"][0].status == expected and out["T12"][0].status == OK


def test_failed_bones_take_no_part_and_two_bones_alone_are_both_blamed():
    now = dict(REST)
    now["L1"] = REST["L1"] + np.array([0.0, 0.0, -40.0])  # past L2's place
    status = {"T12": (FAILED, "held at its prediction: score"), "L1": (LOW_SCORE, "score")}
    out = check_arrangement(_verdicts(now, status), BONES, _pairs(), 10.0)
    assert out["T12"][0] == BoneStatus(FAILED, "held at its prediction: score")
    # a low-score bone keeps its reason, the arrangement's is added
    assert out["L1"][0].status == LOW_SCORE
    assert out["L1"][0].reason.startswith("score; arrangement: centroid distance to L2")
    assert [out[n][0].status for n in ("T11", "L2")] == [OK, OK]
    # L1 and L2 alone: either may have moved
    two = {n: now[n] for n in ("L1", "L2")}
    out = check_arrangement(_verdicts(two), BONES, _pairs(), 10.0)
    assert [out[n][0].status for n in ("L1", "L2")] == [LOW_SCORE, LOW_SCORE]
    # no common ok frame: not compared
    assert check_arrangement(_verdicts(now), BONES, {n: {} for n in BONES},
                             10.0)["L1"][0].status == OK


def test_the_limit_is_a_tracking_key():
    options = TrackingOptions.from_mapping({"max_arrangement_mm": 25.0})
    assert options.status.max_arrangement_mm == 25.0
    assert options.to_dict()["max_arrangement_mm"] == 25.0
    with pytest.raises(Exception, match="max_arrangement_mm"):
        TrackingOptions.from_mapping({"max_arrangement_mm": 0.0})
