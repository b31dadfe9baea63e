"""Holding an occluded bone at its prediction (tracking.hold) on a two-bone phantom."""

import json

import numpy as np
import pytest

from fluorotrack.io.poses import read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.tracking.hold import HELD_REASON, collapsed, image_correlation, register_holding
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
    # one registration per frame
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


def _towards(tf, other, mm):
    """``tf`` moved ``mm`` towards the origin of ``other`` (along the stack)."""
    moved = np.array(tf, dtype=np.float64, copy=True)
    step = np.asarray(other)[:3, 3] - moved[:3, 3]
    moved[:3, 3] += mm * step / np.linalg.norm(step)
    return moved


def test_a_held_bone_stays_an_obstacle_its_neighbour_cannot_enter(stacked):
    folder, truth = stacked
    tracker = Tracker(load_trial(folder))
    registrar = tracker.registrar
    prepared = registrar.prepare(tracker.raw_images(1), frame=1)
    bones = tracker.bones
    # B held 16 mm off its image towards A, 4 mm into A's true place (the gap is 12 mm)
    held_b = _towards(truth["B"][1], truth["A"][1], 16.0)
    free = registrar.register(prepared, {"A": truth["A"][1], "B": truth["B"][1]}, frame=1)
    # A's image pulls A into the held B's place (the test can fail)
    assert penetration_depth(bones["A"], free.poses["A"], bones["B"], held_b) > 2.0
    starts = {"A": truth["A"][1], "B": held_b}
    res = register_holding(registrar, prepared, starts, ("B",), frame=1)
    assert np.array_equal(res.poses["B"], held_b) and res.bone_status["B"] == "lost"
    depth = penetration_depth(bones["A"], res.poses["A"], bones["B"], res.poses["B"])
    assert depth < 0.6, depth


def test_image_correlation_tells_an_occluder_from_a_moved_bone(stacked):
    folder, truth = stacked
    tracker = Tracker(load_trial(folder))
    bone, cams = tracker.bones["B"], tracker.cameras
    then = (tracker.corrected(1), truth["B"][1])
    # the bone moved (about 1.7 mm and 1.3 deg a frame) and its prediction follows it: its
    # pixels moved with it, above the default hold_max_correlation (0.5)
    assert image_correlation(bone, cams, (tracker.corrected(0), truth["B"][0]),
                             then) > 0.8
    assert image_correlation(bone, cams, then, (tracker.corrected(4), truth["B"][4])) > 0.6
    # where the box hides it (flat, 3 px beyond its silhouette; the search reaches past it)
    for k in OCCLUDED:
        assert image_correlation(bone, cams, then, (tracker.corrected(k), truth["B"][k])) < 0.4
    # a bone that showed no texture then: nothing to compare
    flat = {c: np.full_like(img, 1000) for c, img in then[0].items()}
    assert np.isnan(image_correlation(bone, cams, (flat, then[1]), then))


class _Registrar:
    bones = {"A": None, "B": None}


def test_a_collapsed_bone_whose_images_did_not_change_is_not_held(monkeypatch):
    """The score collapsed at the prediction too, but the bone's pixels look as before."""
    import fluorotrack.tracking.hold as hold

    calls = []
    monkeypatch.setattr(hold, "scores_at", lambda *a: {"A": 0.5, "B": 0.05})
    monkeypatch.setattr(hold, "register_holding",
                        lambda *a, **k: calls.append(a[3]) or "held result")
    failed = BoneStatus(FAILED, "score 0.05 below 0.5 x reference 0.5")
    verdicts = {"A": (BoneStatus(OK), np.eye(4), 0.5), "B": (failed, np.eye(4), 0.05)}
    frame = type("Frame", (), {"prepared": None, "predicted": {}, "k": 3, "result": None})()

    def run(look):
        held: dict[str, str] = {}
        out = hold.hold_collapsed(_Registrar(), frame, verdicts, {"A": 0.5, "B": 0.5}, held,
                                  classify_frame=lambda f: dict(verdicts), fail_ratio=0.5,
                                  appearance=lambda n: look, max_correlation=0.5)
        return held, out

    held, out = run(0.9)  # a hard frame, the bone in view: left to recovery
    assert held == {} and calls == [] and out["B"][0].reason == failed.reason
    held, out = run(float("nan"))  # no evidence either way: not held
    assert held == {} and calls == []
    held, out = run(0.1)  # the images changed around it: held, the others registered again
    assert list(held) == ["B"] and calls == [("B",)] and frame.result == "held result"
    assert "image correlation 0.10 below 0.5" in held["B"]
    assert out["B"][0].reason.startswith(HELD_REASON)


class _DivergingWithHeld:
    """A registrar whose first registration with a held (fixed) bone in ``frames`` puts the
    free bones 5 mm / 6 deg off (the fixed ones are returned as given)."""

    def __init__(self, inner, frames):
        self._inner, self._frames, self.calls = inner, set(frames), []

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def register(self, prepared, initial, *, frame=0, fixed=()):
        from dataclasses import replace

        from fluorotrack.geometry.transforms import params_to_transform

        result = self._inner.register(prepared, initial, frame=frame, fixed=fixed)
        self.calls.append((frame, tuple(fixed)))
        if fixed and frame in self._frames and sum(
                1 for c in self.calls if c[0] == frame and c[1]) == 1:
            off = params_to_transform(np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.1]), np.zeros(3))
            names = list(result.poses)
            poses = {n: result.poses[n] if n in fixed else off @ result.poses[n] for n in names}
            sim = self._inner.similarity(prepared, [initial[n] for n in names])
            result = replace(result, poses=poses, scores={
                n: float(sim.score(i, poses[n])) for i, n in enumerate(names)})
        return result


def test_recovery_runs_in_a_held_frame_with_the_held_bone_fixed(stacked, tmp_path):
    """B is held in frame 2 and the registration with it fixed leaves A 5 mm off: recovery
    re-finds A there with B still fixed (it was skipped in frames with a held bone)."""
    folder, truth = stacked
    trial = load_trial(folder)
    options = TrackingOptions.from_mapping({"predictor": "velocity", "hold": True,
                                            "recovery": "flagged"})

    def tracker():
        inner = Tracker(trial, options=options).registrar
        return Tracker(trial, options=options, registrar=_DivergingWithHeld(inner, (2,)))

    run = tracker()
    summary = run.run(tmp_path / "run", frame_order(0, 5))
    recs = {r["frame"]: r for r in _records(tmp_path / "run")}
    assert list(recs[2]["hold"]["held"]) == ["B"]
    assert recs[2]["status"]["B"] == FAILED and recs[2]["reason"]["B"].startswith(HELD_REASON)
    rec = recs[2]["recovery"]["A"]  # A, 5 mm off beside the held B, was re-found
    assert rec["kept"] != "registered" and rec["status"] == OK
    assert "B" not in recs[2]["recovery"]  # a held bone is not re-found
    assert recs[2]["predictor"]["A"] == "recovered"
    frame_2 = [c for c in run.registrar.calls if c[0] == 2]
    assert all(c[1] == ("B",) for c in frame_2[1:])  # every registration after holding fixed B
    assert 2 in summary.recovered_frames["A"] and summary.failed_frames["A"] == []
    poses = {(r.frame, r.bone): r.tf_world_bone
             for r in read_poses_csv(tmp_path / "run" / "poses.csv")}
    assert (2, "B") not in poses
    dist, _ = pose_jump(truth["A"][2], poses[(2, "A")], np.zeros(3))
    assert dist < 0.5, dist
    # interrupted in the held and recovered frame, then resumed: the same bytes
    cut = tmp_path / "cut"

    def stop_at(rec):
        if rec["frame"] == 2 and not rec.get("resumed"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        tracker().run(cut, frame_order(0, 5), on_frame=stop_at)
    tracker().run(cut, frame_order(0, 5), resume=True)
    assert (cut / "poses.csv").read_bytes() == (tmp_path / "run" / "poses.csv").read_bytes()
