"""The group search for large motion (tracking.group_motion): range, wiring, options."""

from types import SimpleNamespace

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.io.trial import load_trial
from fluorotrack.tracking.group_motion import (
    GroupOptions,
    arranged_poses,
    group_frame,
    measured_motion,
    search_range,
)
from fluorotrack.tracking.loop import Tracker
from fluorotrack.tracking.options import TrackingOptions


def _pose(tx, ty=0.0, tz=0.0, rz=0.0):
    return params_to_transform(np.array([tx, ty, tz, 0.0, 0.0, rz]), np.zeros(3))


CENTRES = {"A": np.zeros(3), "B": np.array([0.0, 0.0, 30.0])}


def test_measured_motion_is_the_largest_last_step_per_frame():
    goods = {"A": [(3, _pose(0.0)), (5, _pose(8.0))],  # 8 mm over a gap of 2: 4 per frame
             "B": [(4, _pose(0.0, rz=0.0)), (5, _pose(1.0, rz=np.radians(6.0)))]}
    mm, deg = measured_motion(goods, CENTRES)
    assert mm == pytest.approx(4.0)
    assert deg == pytest.approx(6.0)
    assert measured_motion({"A": [(0, _pose(0.0))], "B": []}, CENTRES) is None


def test_search_range_follows_the_measured_motion():
    opts = GroupOptions(group=True)
    assert search_range((2.5, 1.0), 1, opts) is None  # small: no search
    assert search_range(None, 1, opts) == (15.0, 15.0)  # nothing measured: the floors
    radius, cone = search_range((10.0, 9.0), 1, opts)
    assert radius == pytest.approx(20.0) and cone == pytest.approx(18.0)
    radius, cone = search_range((10.0, 9.0), 2, opts)  # a failed frame between
    assert radius == pytest.approx(40.0) and cone == pytest.approx(36.0)
    assert search_range((10.0, 40.0), 1, opts)[1] == 45.0  # the widest cone


class _Registrar:
    """Records the starts it is given; returns them as its result."""

    def __init__(self):
        self.bones = {n: SimpleNamespace(centroid=c) for n, c in CENTRES.items()}
        self.starts = []

    def register(self, prepared, initial, *, frame=0):
        self.starts.append({n: np.array(t) for n, t in initial.items()})
        return SimpleNamespace(poses=dict(initial))


def test_group_frame_registers_from_the_found_poses_where_motion_is_large():
    reg = _Registrar()
    found = {"A": _pose(21.0), "B": _pose(20.0)}
    calls = []

    def search(registrar, raw, poses, *, radius_mm, cone_deg):
        calls.append((dict(poses), radius_mm, cone_deg))
        return SimpleNamespace(poses=found, score=1.5, record={"moved_mm": 10.0})

    goods = {"A": [(0, _pose(0.0)), (1, _pose(10.0))], "B": [(0, _pose(0.0)), (1, _pose(9.0))]}
    start = {"A": _pose(0.0), "B": _pose(0.0)}
    out = group_frame(reg, search, GroupOptions(group=True), 2, goods, start, {}, None)
    predicted, predictor, info, result = out
    assert predictor == {"A": "group", "B": "group"}
    (given, radius, cone), = calls
    np.testing.assert_array_equal(given["A"], goods["A"][-1][1])  # centred on the last poses
    assert radius == pytest.approx(20.0) and cone == 15.0
    assert len(reg.starts) == 1 and reg.starts[0]["A"][0, 3] == 21.0
    assert info["A"]["group"]["radius_mm"] == pytest.approx(20.0)
    # nothing found within the range: constant velocity from the last two good frames
    empty = SimpleNamespace(poses=found, score=float("nan"), record={"reason": "none"})
    out = group_frame(reg, lambda *a, **k: empty, GroupOptions(group=True), 2, goods, start,
                      {}, None)
    assert out[1] == {"A": "velocity", "B": "velocity"}
    assert reg.starts[-1]["A"][0, 3] == pytest.approx(20.0)
    assert "found nothing" in out[2]["A"]["reason"]
    # small measured motion, the option off, or no search: not run
    slow = {"A": [(0, _pose(0.0)), (1, _pose(1.0))], "B": [(0, _pose(0.0)), (1, _pose(2.0))]}
    assert group_frame(reg, search, GroupOptions(group=True), 2, slow, start, {}, None) is None
    assert group_frame(reg, search, GroupOptions(), 2, goods, start, {}, None) is None
    assert group_frame(reg, None, GroupOptions(group=True), 2, goods, start, {}, None) is None
    assert len(calls) == 1


def test_group_options_are_checked_and_need_the_search(trial_factory):
    opts = TrackingOptions.from_mapping({"group": True, "group_first_mm": 12.0})
    assert opts.group.group and opts.to_dict()["group_first_mm"] == 12.0
    assert TrackingOptions().group.group is False
    with pytest.raises(InputError, match="group_factor must be positive"):
        TrackingOptions.from_mapping({"group_factor": 0})
    with pytest.raises(InputError, match="group must be true or false"):
        TrackingOptions.from_mapping({"group": "yes"})
    folder, _ = trial_factory(4)
    with pytest.raises(InputError, match=r"group = true needs the group search"):
        Tracker(load_trial(folder), options=opts)


class _Killed(Exception):
    pass


def test_group_run_tracks_and_resumes_bit_identical(trial_factory, tmp_path):
    """The synthetic trial (steps up to ~4 mm: above ``group_min_mm``) with the group
    search: close to the truth, and an interrupted then resumed run writes the same poses."""
    from fluorotrack.initialization.near import search_near
    from fluorotrack.io.poses import read_poses_csv
    from fluorotrack.tracking.loop import frame_order

    folder, truth = trial_factory(4)
    opts = TrackingOptions.from_mapping({"group": True, "template_px": 15})
    full = tmp_path / "full"
    summary = Tracker(load_trial(folder), options=opts, group_search=search_near).run(
        full, frame_order(0, 4))
    assert summary.predictor_counts["E"]["group"] >= 2
    poses = {(r.frame, r.bone): r.tf_world_bone for r in read_poses_csv(full / "poses.csv")}
    assert sorted(poses) == [(k, "E") for k in range(4)]
    for k in range(4):
        assert np.linalg.norm(poses[(k, "E")][:3, 3] - truth[k][:3, 3]) < 0.5

    def stop_at_2(rec):
        if rec["frame"] == 2 and not rec.get("resumed"):
            raise _Killed

    part = tmp_path / "part"
    with pytest.raises(_Killed):
        Tracker(load_trial(folder), options=opts, group_search=search_near).run(
            part, frame_order(0, 4), on_frame=stop_at_2)
    Tracker(load_trial(folder), options=opts, group_search=search_near).run(
        part, frame_order(0, 4), resume=True)
    assert (part / "poses.csv").read_bytes() == (full / "poses.csv").read_bytes()


def test_a_suspect_bone_enters_the_group_where_its_ok_neighbour_puts_it():
    # A and B ok together in frame 0 (B 30 mm above A); in frame 1 A is ok, B only
    # low-score and 12 mm off: B enters the group at A's frame-1 pose times their frame-0
    # relation
    a0, b0 = _pose(0.0), _pose(0.0, tz=30.0)
    a1, b1_wrong = _pose(5.0, rz=np.radians(4.0)), _pose(17.0, tz=30.0)
    goods = {"A": [(0, a0), (1, a1)], "B": [(0, b0), (1, b1_wrong)]}
    pairs = {"A": {"B": (0, 30.0)}, "B": {"A": (0, 30.0)}}
    poses, placed = arranged_poses(goods, pairs)
    assert placed == {}  # neither was ok with the other in frame 1: no ok neighbour
    pairs_1 = {"A": {"B": (0, 30.0), "C": (1, 20.0)}, "B": {"A": (0, 30.0)},
               "C": {"A": (1, 20.0)}}
    goods_1 = {**goods, "C": [(1, _pose(5.0, tz=-20.0))]}
    poses, placed = arranged_poses(goods_1, pairs_1)
    assert placed == {"B": "A"}
    np.testing.assert_allclose(poses["B"], a1 @ np.linalg.inv(a0) @ b0, atol=1e-12)
    np.testing.assert_array_equal(poses["A"], a1)  # ok bones keep their last pose
