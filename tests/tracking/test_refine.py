"""Temporal refinement: the neighbours' fit, a planted outlier re-solved, resume."""

import json
import shutil

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.io.poses import read_poses_csv, write_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order
from fluorotrack.tracking.refine import RefineOptions, neighbour_fit, refine_run, refine_steps
from fluorotrack.tracking.status import pose_jump

CENTRE = np.array([1.0, -2.0, 0.5])


def _pose(k, accel=0.0):
    """A bone (centroid ``CENTRE``) at constant velocity (plus ``accel`` k^2 in x), turning."""
    start = params_to_transform(np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0]), np.zeros(3))
    c0 = start[:3, :3] @ CENTRE + start[:3, 3]
    p = np.array([0.8 * k + accel * k * k, -0.3 * k, 0.1, 0.0, 0.0, 0.02 * k])
    return params_to_transform(p, c0) @ start


def _close(a, b, mm=1e-6, deg=1e-6):
    dist, angle = pose_jump(a, b, CENTRE)
    return dist < mm and angle < deg


def test_neighbour_fit_interpolates_extrapolates_and_fits_a_parabola():
    track = {k: _pose(k) for k in range(6)}
    assert _close(neighbour_fit(track, 2, CENTRE, 1), track[2])
    assert _close(neighbour_fit({k: t for k, t in track.items() if k != 3}, 3, CENTRE, 1),
                  track[3])  # gap of two frames
    assert _close(neighbour_fit(track, 0, CENTRE, 1), track[0])  # extrapolated from 1 and 2
    assert _close(neighbour_fit(track, 5, CENTRE, 1), track[5])
    curved = {k: _pose(k, accel=0.2) for k in range(7)}
    assert not _close(neighbour_fit(curved, 3, CENTRE, 1), curved[3], mm=0.1)
    assert _close(neighbour_fit(curved, 3, CENTRE, 2), curved[3], mm=1e-3, deg=1e-3)
    assert neighbour_fit({}, 0, CENTRE, 1) is None
    np.testing.assert_array_equal(neighbour_fit({4: track[4]}, 0, CENTRE, 1), track[4])


def test_options_and_steps():
    opts = TrackingOptions.from_mapping({"refine": True, "refine_weight": 2.0})
    assert opts.refine.refine and opts.to_dict()["refine_weight"] == 2.0
    assert not TrackingOptions().refine.refine  # off by default
    for bad in ({"refine_window": 0}, {"refine_mm": 0}, {"refine": "yes"},
                {"refine_sweeps": 1.5}):
        with pytest.raises(InputError):
            TrackingOptions.from_mapping(bad)
    assert refine_steps([2, 0, 1], 1) == [("outliers", 0, 0), ("outliers", 0, 1),
                                         ("outliers", 0, 2), ("prior", 0, 0),
                                         ("prior", 0, 1), ("prior", 0, 2)]


class _Killed(Exception):
    pass


@pytest.fixture(scope="module")
def planted(trial_factory, tmp_path_factory):
    """A tracked run of frames 0-5 whose frame 3 was moved 3 mm off (still ``ok``)."""
    folder, truth = trial_factory(16)
    trial = load_trial(folder)
    tracker = Tracker(trial)
    base = tmp_path_factory.mktemp("refine-planted")
    summary = tracker.run(base / "tracked", frame_order(0, 6))
    rows = read_poses_csv(base / "tracked" / "poses.csv")
    shift = params_to_transform(np.array([3.0, 0.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(3))
    for r in rows:
        if r.frame == 3:
            r.tf_world_bone = shift @ r.tf_world_bone
    write_poses_csv(base / "tracked" / "poses.csv", rows, ("score", "status", "predictor"))
    return trial, truth, tracker, summary, base


def test_a_planted_outlier_is_re_solved_and_kept(planted, tmp_path):
    trial, truth, tracker, summary, base = planted
    out = tmp_path / "run"
    shutil.copytree(base, out)
    result = refine_run(tracker, out, range(6), RefineOptions(refine=True), summary)
    steps = [json.loads(line) for line in (out / "refine.jsonl").read_text().splitlines()]
    assert [(s["pass"], s["frame"]) for s in steps] == [
        (p, k) for p in ("outliers", "prior") for k in range(6)]
    entry = steps[3]["outliers"]["E"]
    assert entry["reason"] == "off its neighbours' fit" and entry["distance_mm"] > 2.5
    assert entry["kept"] == "resolved"
    assert entry["objective_resolved"] > entry["objective_tracked"]
    rows = {r.frame: r for r in read_poses_csv(out / "poses.csv")}
    assert sorted(rows) == list(range(6))
    dist, _ = pose_jump(rows[3].tf_world_bone, truth[3], np.zeros(3))
    assert dist < 0.5
    assert rows[3].extra["refine"] == "recovered"
    assert {rows[k].extra["refine"] for k in (1, 2, 4)} == {"refined"}
    assert rows[0].extra["refine"] == rows[5].extra["refine"] == ""  # one side: no prior
    for k in range(6):
        assert pose_jump(rows[k].tf_world_bone, truth[k], np.zeros(3))[0] < 0.5
    assert 3 in result.flagged_frames["E"] and result.recovered_frames["E"] == [3]
    assert result.refined_frames["E"] == [1, 2, 3, 4] and result.failed_frames["E"] == []
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in records] == list(range(6))
    resolved = records[3]["refine"]["steps"][0]["outliers"]["E"]
    assert resolved["kept"] == "resolved" and resolved["score_tracked"] is not None
    assert resolved["score_resolved"] == records[3]["refine"]["steps"][1]["refined"]["E"][
        "score_before"]
    assert records[2]["refine"]["steps"][1]["refined"]["E"]["score_after"] == \
        records[2]["scores"]["E"]
    assert records[0]["refine"]["steps"][1]["skipped"] == "no neighbours"
    track = json.loads((out / "track.json").read_text())
    assert track["trial"] == json.loads((out / "tracked" / "track.json").read_text())["trial"]
    assert track["refine_counts"]["E"] == {
        "flagged": len(result.flagged_frames["E"]), "recovered": 1, "refined": 4, "failed": 0}
    doc = json.loads((out / "refine.json").read_text())
    assert doc["outcome"]["E"]["recovered"] == [3]
    assert set(doc["outcome"]["E"]) == {"flagged", "recovered", "refined", "failed"}
    with pytest.raises(InputError, match="other settings"):
        refine_run(tracker, out, range(6), RefineOptions(refine=True, refine_weight=3.0),
                   summary, resume=True)


def test_a_pass_interrupted_and_resumed_writes_the_same_bytes(planted, tmp_path):
    trial, _, tracker, summary, base = planted
    full, cut = tmp_path / "full", tmp_path / "cut"
    shutil.copytree(base, full)
    shutil.copytree(base, cut)
    options = RefineOptions(refine=True)
    refine_run(tracker, full, range(6), options, summary)
    seen = []

    def stop(rec):
        seen.append(rec)
        if len(seen) == 8:  # in the prior's sweep
            raise _Killed

    with pytest.raises(_Killed):
        refine_run(Tracker(trial), cut, range(6), options, summary, on_step=stop)
    with open(cut / "refine.jsonl", "a") as f:
        f.write('{"format": "fluorotrack-refine/1", "pass": "pri')  # a cut-off line
    assert not (cut / "poses.csv").exists()
    resumed = []
    refine_run(Tracker(trial), cut, range(6), options, summary, resume=True,
               on_step=resumed.append)
    assert sum(1 for r in resumed if r.get("resumed")) == 8
    assert (cut / "poses.csv").read_bytes() == (full / "poses.csv").read_bytes()


def test_a_re_solve_that_ends_further_from_the_fit_is_not_kept(planted, tmp_path, monkeypatch):
    """The objective prefers a pose 6 mm away from the neighbours: the tracked pose stays."""
    import fluorotrack.tracking.refine as refine

    trial, _, tracker, summary, base = planted
    out = tmp_path / "run"
    shutil.copytree(base, out)
    register = tracker.registrar.register
    away = params_to_transform(np.array([0.0, 6.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(3))

    def pushed(prepared, initial, **kwargs):
        res = register(prepared, initial, **kwargs)
        res.poses = {b: away @ tf for b, tf in res.poses.items()}
        return res

    monkeypatch.setattr(tracker.registrar, "register", pushed)
    monkeypatch.setattr(refine, "frame_objective",
                        lambda reg, prep, starts, result: 2.0 if hasattr(result, "scores")
                        else 1.0)  # the re-solve (a FrameResult) always scores higher
    refine_run(tracker, out, range(6), RefineOptions(refine=True, refine_sweeps=0), summary)
    steps = [json.loads(line) for line in (out / "refine.jsonl").read_text().splitlines()]
    entry = steps[3]["outliers"]["E"]
    assert entry["kept"] == "tracked" and entry["why"] == "further from the fit"
    assert entry["resolved_distance_mm"] > entry["distance_mm"]
    tracked = {r.frame: r for r in read_poses_csv(out / "tracked" / "poses.csv")}
    rows = {r.frame: r for r in read_poses_csv(out / "poses.csv")}
    np.testing.assert_array_equal(rows[3].tf_world_bone, tracked[3].tf_world_bone)
