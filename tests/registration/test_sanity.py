"""Geometry sanity before solving (``registration.sanity``) and its effect on a registration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera
from fluorotrack.io.trial import load_trial
from fluorotrack.registration.sanity import (
    check_geometry,
    ray_angle_deg,
)
from fluorotrack.registration.solve import RegistrationOptions, registrar_from_trial

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"


@pytest.fixture(scope="module")
def tiny():
    trial = load_trial(EXAMPLE)
    pose = np.asarray(trial.bones["ellipsoid"].initial_pose)
    return trial, trial.load_bones(), pose


def _moved(pose: np.ndarray, offset) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] += offset
    return out


def test_shipped_example_is_sane(tiny):
    trial, bones, pose = tiny
    assert check_geometry(trial.cameras, bones, {"ellipsoid": pose}) == []
    angle = ray_angle_deg(trial.cameras["cam1"], trial.cameras["cam2"], pose[:3, 3])
    assert 80 < angle < 100  # the example's views are about perpendicular


def test_same_projection_twice_has_no_second_viewpoint(tiny):
    trial, bones, pose = tiny
    cam = trial.cameras["cam1"]
    twin = {"cam1": cam, "cam2": Camera("cam2", np.array(cam.P), cam.width, cam.height)}
    problems = check_geometry(twin, bones, {"ellipsoid": pose})
    assert [(p.kind, p.fatal) for p in problems] == [("rays", True)]
    assert "cameras cam1 and cam2" in problems[0].reason and "0.0 deg" in problems[0].reason


def test_source_inside_the_bone(tiny):
    trial, bones, pose = tiny
    source = np.asarray(trial.cameras["cam1"].source_position)
    inside = _moved(pose, source - pose[:3, 3])
    problems = check_geometry(trial.cameras, bones, {"ellipsoid": inside})
    kinds = {p.kind for p in problems if p.fatal}
    assert "source" in kinds
    assert any("source of camera cam1 is inside bone ellipsoid" in p.reason for p in problems)


def test_bone_outside_every_view_is_fatal_outside_one_is_flagged(tiny):
    trial, bones, pose = tiny
    far = check_geometry(trial.cameras, bones, {"ellipsoid": _moved(pose, [1e6, 1e6, 1e6])})
    assert [(p.kind, p.fatal) for p in far] == [("outside", True)]
    assert "outside every view" in far[0].reason
    # 150 mm along cam2's optical axis: out of cam1's 200 mm field, still in cam2's
    side = _moved(pose, [150, 0, 0])
    one = [p for p in check_geometry(trial.cameras, bones, {"ellipsoid": side})]
    assert [(p.kind, p.fatal) for p in one] == [("outside", False)]
    assert "outside view cam1 " in one[0].reason


def test_registration_refuses_parallel_cameras(tiny):
    trial, _, pose = tiny
    cam = trial.cameras["cam1"]
    trial2 = type(trial)(**{**trial.__dict__, "cameras": {
        "cam1": cam, "cam2": Camera("cam2", np.array(cam.P), cam.width, cam.height)}})
    reg = registrar_from_trial(trial2, RegistrationOptions(steps=(1.0,), max_iterations=2))
    prepared = reg.prepare(trial2.read_frame(0), frame=0)
    with pytest.raises(InputError, match="camera geometry: cameras cam1 and cam2 .* parallel"):
        reg.register(prepared, {"ellipsoid": pose}, frame=0)


def test_registration_far_outside_both_views_is_flagged_not_ok(tiny):
    trial, _, pose = tiny
    reg = registrar_from_trial(trial, RegistrationOptions(steps=(1.0,), max_iterations=2))
    prepared = reg.prepare(trial.read_frame(0), frame=0)
    res = reg.register(prepared, {"ellipsoid": _moved(pose, [1e6, 0, 0])}, frame=0)
    assert res.status == "flagged" and res.unmeasurable == ["ellipsoid"]
    assert "outside every view" in res.problems["ellipsoid"][0]
    assert res.to_json()["problems"] == res.problems
