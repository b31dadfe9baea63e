"""The whole-bone search for large motion (tracking.motion_search)."""

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import apply_transform, params_to_transform
from fluorotrack.tracking.motion_search import predict_by_shift, search_radius_px
from fluorotrack.tracking.options import TrackingOptions


@pytest.fixture(scope="module")
def ellipsoid(helpers):
    cameras = helpers.make_cameras(320, 4000.0)
    bone = helpers.ellipsoid_bone()
    tex = helpers.texture(0)
    return cameras, bone, tex


@pytest.mark.parametrize("step", [[8.0, -4.0, 3.0, 0.0, 0.0, 0.0],
                                  [-6.0, 5.0, -7.0, 0.03, -0.04, 0.05],  # 10.4 mm, ~4 deg
                                  [1.0, 0.5, -0.5, 0.0, 0.0, 0.0]])
def test_the_whole_bone_is_found_after_a_large_step(helpers, ellipsoid, step):
    cameras, bone, tex = ellipsoid
    tf0 = np.eye(4)
    tf1 = params_to_transform(np.array(step), np.zeros(3))
    img0 = helpers.render_frame(cameras, bone, tex, tf0)
    img1 = helpers.render_frame(cameras, bone, tex, tf1)
    radius = {c: search_radius_px(cam, np.zeros(3), None, gap=1, min_mm=3.0, first_mm=12.0)
              for c, cam in cameras.items()}
    assert all(40 <= r <= 60 for r in radius.values())  # 12 mm at 4 px/mm
    pred = predict_by_shift(cameras, bone, tf0, tf0, img0, img1,
                            radius, min_correlation=0.7, max_reprojection_px=3.0)
    assert pred.tf_world_bone is not None, pred.reason
    found = apply_transform(pred.tf_world_bone, bone.centroid)
    truth = apply_transform(tf1, bone.centroid)
    assert np.linalg.norm(found - truth) < 1.0
    assert pred.moved_mm == pytest.approx(np.linalg.norm(truth), abs=1.0)
    np.testing.assert_array_equal(pred.tf_world_bone[:3, :3], tf0[:3, :3])  # guess's rotation


def test_a_step_beyond_the_search_range_is_not_claimed(helpers, ellipsoid):
    cameras, bone, tex = ellipsoid
    tf1 = params_to_transform(np.array([14.0, 0.0, 0.0, 0, 0, 0]), np.zeros(3))
    img0 = helpers.render_frame(cameras, bone, tex, np.eye(4))
    img1 = helpers.render_frame(cameras, bone, tex, tf1)
    radius = dict.fromkeys(cameras, 8)  # 2 mm
    pred = predict_by_shift(cameras, bone, np.eye(4), np.eye(4),
                            img0, img1, radius, min_correlation=0.7, max_reprojection_px=3.0)
    if pred.tf_world_bone is not None:  # a found pose must then be within the window
        assert pred.moved_mm <= 2.0 * np.sqrt(3) + 0.5
    blank = helpers.render_frame(cameras, bone, tex, tf1, blank=True)
    none = predict_by_shift(cameras, bone, np.eye(4), np.eye(4),
                            img0, blank, radius, min_correlation=0.7, max_reprojection_px=3.0)
    assert none.tf_world_bone is None and none.reason


def test_search_range_follows_the_measured_motion(helpers):
    cam = helpers.make_cameras(320, 4000.0)["cam1"]
    last = np.zeros(3)
    slow = search_radius_px(cam, last, np.array([0.5, 0.0, 0.0]), gap=1, min_mm=3.0,
                            first_mm=12.0)
    fast = search_radius_px(cam, last, np.array([8.0, 0.0, 0.0]), gap=1, min_mm=3.0,
                            first_mm=12.0)
    assert slow == 12  # the floor: 3 mm at 4 px/mm
    assert fast == 48  # 1.5 x the 8 mm (32 px) step
    assert search_radius_px(cam, last, np.array([8.0, 0.0, 0.0]), gap=2, min_mm=3.0,
                            first_mm=12.0) == 96
    # a step measured over two frames counts per frame
    assert search_radius_px(cam, last, np.array([8.0, 0.0, 0.0]), gap=1, min_mm=3.0,
                            first_mm=12.0, step_gap=2) == 24


def test_shift_options_are_checked():
    default = TrackingOptions().shift
    assert default.shift is False and not default.applies("template")
    on = TrackingOptions.from_mapping({"shift": True}).shift
    assert on.applies("template") and on.applies("velocity") and not on.applies("previous")
    assert TrackingOptions.from_mapping({"shift_first_mm": 20.0}).to_dict()["shift_first_mm"] == 20
    with pytest.raises(InputError, match="shift"):
        TrackingOptions.from_mapping({"shift_min_mm": -1.0})
    with pytest.raises(InputError, match="hold"):
        TrackingOptions.from_mapping({"hold": "yes"})
