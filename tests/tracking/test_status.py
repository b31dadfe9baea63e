import numpy as np
import pytest

from fluorotrack.geometry.transforms import make_transform, rotation_from_rotvec
from fluorotrack.tracking.status import (
    FAILED,
    LOW_SCORE,
    OK,
    StatusRules,
    classify,
    pose_jump,
)

C = np.array([10.0, -5.0, 3.0])


def _classify(score, tf, history=(1.6, 1.5, 1.7), last=None, edges=(1000, 1000), frame=5):
    return classify(score, tf, centre_model=C, history=list(history), last_good=last,
                    frame=frame, edge_pixels=list(edges))


def test_ok_low_and_failed_by_score_ratio():
    tf = np.eye(4)
    assert _classify(1.55, tf).status == OK
    s = _classify(1.1, tf)
    assert s.status == LOW_SCORE and "reference" in s.reason
    assert _classify(0.7, tf).status == FAILED
    assert _classify(0.01, tf, history=()).status == FAILED
    assert _classify(0.5, tf, history=()).status == OK


def test_blank_view_or_missing_pose_fails():
    tf = np.eye(4)
    s = _classify(1.6, tf, edges=(1000, 3))
    assert s.status == FAILED and "edges" in s.reason
    assert _classify(1.6, None).status == FAILED
    assert _classify(float("nan"), tf).status == FAILED


def test_pose_jump_limits_scale_with_gap():
    last = (np.eye(4), 4)
    far = make_transform(np.eye(3), [30.0, 0, 0])
    assert _classify(1.6, far, last=last).status == FAILED
    assert _classify(1.6, far, last=(np.eye(4), 3)).status == OK  # 2 frames of gap
    turn = make_transform(rotation_from_rotvec(np.array([0, 0, np.radians(40)])), [0, 0, 0])
    # rotating about the world origin also moves the centroid: both limits checked
    d, a = pose_jump(np.eye(4), turn, C)
    assert a == pytest.approx(40.0)
    assert d == pytest.approx(2 * np.linalg.norm(C[:2]) * np.sin(np.radians(20)))
    s = _classify(1.6, turn, last=last)
    assert s.status == FAILED and "jump" in s.reason


def test_rules_are_validated():
    with pytest.raises(ValueError):
        StatusRules(low_ratio=0.4, fail_ratio=0.5)
    with pytest.raises(ValueError):
        StatusRules(max_rotation_deg=0)
