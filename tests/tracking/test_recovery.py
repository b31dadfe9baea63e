import json
from dataclasses import replace

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.io.poses import read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.registration.solve import RegistrationOptions, registrar_from_trial
from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order
from fluorotrack.tracking.options import registration_table
from fluorotrack.tracking.recovery import constant_acceleration, hypotheses
from fluorotrack.tracking.status import pose_jump


def _shift(x_mm, rz=0.0):
    return params_to_transform(np.array([x_mm, 0.0, 0.0, 0.0, 0.0, rz]), np.zeros(3))


def test_constant_acceleration_follows_a_speeding_bone():
    centre = np.zeros(3)
    # x = k^2: steps 1, 3, 5 -> next step 7 (x = 16 at frame 4)
    good = [(1, _shift(1.0)), (2, _shift(4.0)), (3, _shift(9.0))]
    tf = constant_acceleration(good, 4, centre)
    np.testing.assert_allclose(tf[:3, 3], [16.0, 0, 0], atol=1e-9)
    assert constant_acceleration(good[1:], 4, centre) is None  # too few frames
    assert constant_acceleration(good, 6, centre) is None  # unequal gap


def test_hypotheses_previous_velocity_neighbours_and_duplicates():
    centres = {"A": np.zeros(3), "B": np.array([0.0, 30.0, 0.0])}
    good_a = [(3, _shift(0.0)), (4, _shift(1.0)), (5, _shift(2.0))]
    good_b = [(4, _shift(1.0)), (5, _shift(2.0) @ params_to_transform(
        np.array([0.0, 30.0, 0.0, 0, 0, 0]), np.zeros(3)))]
    b_now = _shift(7.0) @ params_to_transform(np.array([0.0, 30.0, 0.0, 0, 0, 0]), np.zeros(3))
    out = dict(hypotheses("A", 6, good_a, histories={"A": good_a, "B": good_b},
                          ok_now={"B": b_now}, centres=centres))
    # constant steps: the acceleration hypothesis is the velocity one, dropped as the same start
    assert list(out) == ["previous", "velocity", "neighbours:B"]
    np.testing.assert_allclose(out["previous"][:3, 3], [2.0, 0, 0])
    np.testing.assert_allclose(out["velocity"][:3, 3], [3.0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(out["neighbours:B"][:3, 3], [7.0, 0, 0], atol=1e-9)
    kept = hypotheses("A", 6, good_a, histories={"A": good_a}, ok_now={}, centres=centres,
                      tried=[_shift(3.05)])
    assert [label for label, _ in kept] == ["previous"]
    assert hypotheses("A", 6, [], histories={}, ok_now={}, centres=centres) == []


def test_recovery_option_is_checked():
    assert TrackingOptions.from_mapping({"recovery": "failed"}).recovery == "failed"
    assert TrackingOptions().to_dict()["recovery"] == "failed"  # the default since the demo timing
    with pytest.raises(InputError, match="recovery"):
        TrackingOptions.from_mapping({"recovery": "sometimes"})


class _DivergingRegistrar:
    """A registrar whose first registration of some frames lands 5 mm / 6 deg off."""

    def __init__(self, inner, frames):
        self._inner, self._frames, self.calls = inner, set(frames), []

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def register(self, prepared, initial, *, frame=0):
        result = self._inner.register(prepared, initial, frame=frame)
        self.calls.append(frame)
        if frame in self._frames and self.calls.count(frame) == 1:
            off = params_to_transform(np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.1]),
                                      np.zeros(3))
            names = list(result.poses)
            poses = {n: off @ result.poses[n] for n in names}
            sim = self._inner.similarity(prepared, [initial[n] for n in names])
            result = replace(result, poses=poses, scores={
                n: float(sim.score(i, poses[n])) for i, n in enumerate(names)})
        return result


def _records(out):
    return [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


def test_a_diverged_frame_is_flagged_and_recovered(trial_factory, tmp_path):
    folder, truth = trial_factory(16)  # steps the velocity predictor follows
    trial = load_trial(folder)
    options = RegistrationOptions.from_mapping(registration_table(trial))
    registrar = _DivergingRegistrar(registrar_from_trial(trial, options), frames=(5,))
    # one registration per frame (the template predictor registers twice)
    tracker = Tracker(trial, registrar=registrar,
                      options=TrackingOptions.from_mapping({"predictor": "velocity",
                                                               "recovery": "flagged"}))
    summary = tracker.run(tmp_path, frame_order(0, 8))
    recs = {r["frame"]: r for r in _records(tmp_path)}
    rec = recs[5]["recovery"]["E"]
    assert rec["from_status"] in ("failed", "low-score")
    assert rec["kept"] in ("previous", "velocity", "acceleration")
    assert rec["objectives"][rec["kept"]] > rec["objectives"]["registered"]
    assert recs[5]["predictor"]["E"] == "recovered"
    assert summary.flagged_frames["E"] == [5] and summary.recovered_frames["E"] == [5]
    assert summary.failed_frames["E"] == []
    poses = {(r.frame, r.bone): r.tf_world_bone for r in read_poses_csv(tmp_path / "poses.csv")}
    for k in range(8):
        dist, _ = pose_jump(truth[k], poses[(k, "E")], np.zeros(3))
        assert dist < 0.5, (k, dist)
    saved = json.loads((tmp_path / "track.json").read_text())
    assert saved["outcome"]["E"] == {"flagged": [5], "recovered": [5], "failed": []}
    # the outcome is not a setting: the finished run resumes (nothing left to do)
    again = Tracker(trial, registrar=registrar, options=tracker.options).run(
        tmp_path, frame_order(0, 8), resume=True)
    assert again.resumed == 8 and again.recovered_frames == summary.recovered_frames
    # interrupted before the recovered frame, then resumed: the same bytes
    cut = tmp_path / "cut"

    def stop_at_3(rec):
        if rec["frame"] == 3 and not rec.get("resumed"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Tracker(trial, registrar=_DivergingRegistrar(registrar._inner, frames=(5,)),
                options=tracker.options).run(cut, frame_order(0, 8), on_frame=stop_at_3)
    Tracker(trial, registrar=_DivergingRegistrar(registrar._inner, frames=(5,)),
            options=tracker.options).run(cut, frame_order(0, 8), resume=True)
    assert (cut / "poses.csv").read_bytes() == (tmp_path / "poses.csv").read_bytes()
