import cv2
import numpy as np
import pytest

from fluorotrack.geometry.transforms import make_transform, rotation_from_rotvec
from fluorotrack.registration.contours import occluding_contour_segments
from fluorotrack.tracking.status import (
    FAILED,
    LOW_SCORE,
    OK,
    StatusRules,
    classify,
    contour_support,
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


def test_reference_is_the_first_frames_not_a_running_median():
    tf = np.eye(4)
    # a slow decline: the running median would follow it, the first frames' does not
    history = [1.6, 1.6, 1.6, 1.6, 1.6, 1.2, 1.1, 1.0, 0.95, 0.9]
    assert _classify(0.75, tf, history=history).status == FAILED


def test_suspect_rules_give_low_score_with_reasons():
    tf = np.eye(4)
    s = classify(1.6, tf, centre_model=C, history=[1.6], last_good=(tf, 4), frame=5,
                 edge_pixels=[1000, 1000], support=0.2, support_history=[0.8, 0.7])
    assert s.status == LOW_SCORE and "support" in s.reason
    moved = make_transform(np.eye(3), [12.0, 0, 0])
    s = classify(1.6, moved, centre_model=C, history=[1.6], last_good=(moved, 4), frame=5,
                 edge_pixels=[1000, 1000], predicted=tf)
    assert s.status == LOW_SCORE and "from the prediction" in s.reason
    # the correction limit scales with the frames since the last good one
    s = classify(1.6, moved, centre_model=C, history=[1.6], last_good=(moved, 3), frame=5,
                 edge_pixels=[1000, 1000], predicted=tf)
    assert s.status == OK
    s = classify(1.6, tf, centre_model=C, history=[1.6], last_good=(tf, 4), frame=5,
                 edge_pixels=[1000, 1000], predicted=tf.copy())
    assert s.status == LOW_SCORE and "unrefined" in s.reason
    s = classify(1.6, tf, centre_model=C, history=[1.6], last_good=(tf, 4), frame=5,
                 edge_pixels=[1000, 1000], penetration={"L1": 2.5, "T11": 0.0})
    assert s.status == LOW_SCORE and "penetrates L1" in s.reason and "T11" not in s.reason
    s = classify(1.6, tf, centre_model=C, history=[1.6], last_good=(tf, 4), frame=5,
                 edge_pixels=[1000, 1000], support=0.75, support_history=[0.8, 0.7],
                 penetration={"L1": 0.5})
    assert s.status == OK


def test_contour_support_drops_when_the_pose_is_off(helpers):
    cameras = helpers.make_cameras(256, 4000.0)
    bone = helpers.ellipsoid_bone()
    tf = np.eye(4)
    edges = {}
    for name, cam in cameras.items():
        img = np.zeros((cam.height, cam.width), np.uint8)
        for (u0, v0), (u1, v1) in occluding_contour_segments(bone, tf, cam):
            cv2.line(img, (round(u0), round(v0)), (round(u1), round(v1)), 255, 1)
        edges[name] = img
    at = [contour_support(bone, tf, cam, edges[n]) for n, cam in cameras.items()]
    off = make_transform(np.eye(3), [3.0, 2.0, -3.0])
    away = [contour_support(bone, off, cam, edges[n]) for n, cam in cameras.items()]
    assert min(at) > 0.95
    assert max(away) < 0.5
