"""The demo's orchestration: finished steps re-used, changed settings re-run, gaps reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fluorotrack.errors import InputError
from fluorotrack.pipeline.demo import QUICK, DemoSettings
from fluorotrack.pipeline.steps import Step, StepStore, StepUnavailable, run_steps, step_key


class Counter:
    """Step actions that write a file and count their calls."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.calls: list[str] = []

    def writer(self, name: str, text: str = "x"):
        def action():
            self.calls.append(name)
            path = self.root / f"{name}.txt"
            path.write_text(text)
            return {"text": text}, [path]

        return action


def _pipeline(c: Counter, *, a_setting: int = 1) -> list[Step]:
    return [
        Step("a", "write a", c.writer("a"), {"n": a_setting}),
        Step("b", "write b", c.writer("b"), {}, ["a"]),
        Step("c", "write c", c.writer("c"), {}, ["b"]),
    ]


def test_second_run_reuses_every_finished_step(tmp_path: Path) -> None:
    c = Counter(tmp_path)
    lines: list[str] = []
    first = run_steps(_pipeline(c), StepStore(tmp_path / "steps.json"), log=lines.append)
    assert [o.status for o in first.values()] == ["done"] * 3
    assert c.calls == ["a", "b", "c"]
    second = run_steps(_pipeline(c), StepStore(tmp_path / "steps.json"), log=lines.append)
    assert [o.status for o in second.values()] == ["reused"] * 3
    assert c.calls == ["a", "b", "c"]
    assert second["b"].data == {"text": "x"}
    assert sum("reused" in line for line in lines) == 3
    doc = json.loads((tmp_path / "steps.json").read_text())
    assert doc["format"] == "fluorotrack-demo-steps/1"
    assert set(doc["steps"]) == {"a", "b", "c"}
    assert doc["steps"]["a"]["outputs"] == [str(tmp_path / "a.txt")]


def test_changed_setting_reruns_the_step_and_those_after_it(tmp_path: Path) -> None:
    c = Counter(tmp_path)
    run_steps(_pipeline(c), StepStore(tmp_path / "steps.json"), log=lambda s: None)
    c.calls.clear()
    out = run_steps(_pipeline(c, a_setting=2), StepStore(tmp_path / "steps.json"),
                    log=lambda s: None)
    assert c.calls == ["a", "b", "c"]
    assert all(o.status == "done" for o in out.values())


def test_missing_output_or_force_reruns(tmp_path: Path) -> None:
    c = Counter(tmp_path)
    run_steps(_pipeline(c), StepStore(tmp_path / "steps.json"), log=lambda s: None)
    (tmp_path / "b.txt").unlink()
    c.calls.clear()
    out = run_steps(_pipeline(c), StepStore(tmp_path / "steps.json"), log=lambda s: None)
    # b's key is unchanged (same settings, same upstream key): only b runs again.
    assert c.calls == ["b"]
    assert [o.status for o in out.values()] == ["reused", "done", "reused"]
    c.calls.clear()
    run_steps(_pipeline(c), StepStore(tmp_path / "steps.json"), force=True, log=lambda s: None)
    assert c.calls == ["a", "b", "c"]


def test_unavailable_and_failed_steps_skip_only_their_dependants(tmp_path: Path) -> None:
    c = Counter(tmp_path)

    def unavailable():
        raise StepUnavailable("`fluorotrack nothing` is not available in this version")

    def broken():
        raise InputError("some.csv: bad row 3")

    steps = [
        Step("a", "a", c.writer("a")),
        Step("gone", "gone", unavailable, {}, ["a"]),
        Step("after-gone", "after", c.writer("after-gone"), {}, ["gone"]),
        Step("broken", "broken", broken, {}, ["a"]),
        Step("after-broken", "after", c.writer("after-broken"), {}, ["broken"]),
        Step("independent", "independent", c.writer("independent"), {}, ["a"]),
    ]
    lines: list[str] = []
    out = run_steps(steps, StepStore(tmp_path / "steps.json"), log=lines.append)
    assert {n: o.status for n, o in out.items()} == {
        "a": "done", "gone": "unavailable", "after-gone": "skipped", "broken": "failed",
        "after-broken": "skipped", "independent": "done",
    }  # fmt: skip
    assert out["broken"].message == "some.csv: bad row 3"
    assert out["after-gone"].message == "needs gone"
    assert any("not available in this version" in line for line in lines)
    # Nothing is recorded for steps that did not finish: a later run tries them again.
    doc = json.loads((tmp_path / "steps.json").read_text())
    assert set(doc["steps"]) == {"a", "independent"}


def test_step_key_depends_on_settings_and_upstream() -> None:
    k = step_key("s", {"x": 1}, ["u"])
    assert k == step_key("s", {"x": 1}, ["u"])
    assert k != step_key("s", {"x": 2}, ["u"])
    assert k != step_key("s", {"x": 1}, ["v"])
    assert k != step_key("t", {"x": 1}, ["u"])


def test_corrupt_store_starts_afresh(tmp_path: Path) -> None:
    path = tmp_path / "steps.json"
    path.write_text("{ not json")
    assert StepStore(path).records == {}


def test_settings_are_checked() -> None:
    with pytest.raises(InputError, match="binning"):
        DemoSettings(binning=3)
    with pytest.raises(InputError, match="dynamic_frames"):
        DemoSettings(dynamic_frames=0)
    assert QUICK.binning == 8
    assert "672 x 552" in DemoSettings().describe()


def _tiny_trial(root: Path) -> Path:
    """A one-bone, two-camera, one-frame trial (an icosphere, flat images)."""
    import numpy as np
    import trimesh

    from fluorotrack.geometry.camera import projection_from_krt
    from fluorotrack.io.images import write_tiff16
    from fluorotrack.io.meshes import write_mesh
    from fluorotrack.io.trial import write_trial

    sphere = trimesh.creation.icosphere(subdivisions=2)
    mesh = write_mesh(root / "meshes" / "A.stl", sphere.vertices * 10.0, sphere.faces)
    k = np.array([[1600.0, 0, 64], [0, 1600.0, 64], [0, 0, 1]])
    cams = {}
    for name, yaw in (("cam1", -0.6), ("cam2", 0.6)):
        c, s = np.cos(yaw), np.sin(yaw)
        r = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
        cams[name] = projection_from_krt(k, r, np.array([0.0, 0.0, 800.0]))
        write_tiff16(root / "images" / name / "0000.tif", np.full((128, 128), 1000, np.uint16))
    return write_trial(root, {
        "name": "tiny",
        "cameras": {n: {"images": root / "images" / n, "projection": P}
                    for n, P in cams.items()},
        "bones": {"A": {"mesh": mesh, "initial_pose": np.eye(4)}},
    })


def test_calibrated_trial_replaces_only_the_cameras(tmp_path: Path) -> None:
    import numpy as np

    from fluorotrack.io.trial import load_trial
    from fluorotrack.pipeline.demo_steps import _camera_check, write_calibrated_trial

    toml = _tiny_trial(tmp_path / "trial")
    true = load_trial(toml)
    shift = np.array([[1, 0, 0.5], [0, 1, 0], [0, 0, 1]])  # 0.5 px along u in cam2
    # `fluorotrack calibrate --json` writes "trapezoid": null for an untilted camera
    calibrated = {"cam1": {"projection": true.cameras["cam1"].P.tolist(), "trapezoid": None},
                  "cam2": {"projection": (shift @ true.cameras["cam2"].P).tolist(),
                           "trapezoid": np.eye(3).tolist()}}
    cams_json = tmp_path / "cameras.json"
    cams_json.write_text(json.dumps({"cameras": calibrated}))
    out = write_calibrated_trial(toml, cams_json)
    assert out == toml.with_name("trial.calibrated.toml")
    cal = load_trial(out)
    assert list(cal.cameras) == ["cam1", "cam2"]
    np.testing.assert_allclose(cal.cameras["cam1"].P / cal.cameras["cam1"].P[2, 3],
                               true.cameras["cam1"].P / true.cameras["cam1"].P[2, 3])
    assert cal.camera_settings["cam2"].trapezoid is not None
    assert cal.camera_settings["cam1"].trapezoid is None
    assert cal.frames["cam1"].path == true.frames["cam1"].path
    assert cal.bones["A"].mesh == true.bones["A"].mesh
    diff = _camera_check(toml, out)
    assert diff["cam1"] == pytest.approx(0.0, abs=1e-9)
    assert diff["cam2"] == pytest.approx(0.5, abs=1e-6)
    cams_json.write_text(json.dumps({"cameras": {"cam1": calibrated["cam1"]}}))
    with pytest.raises(InputError, match="no calibrated camera for cam2"):
        write_calibrated_trial(toml, cams_json)


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory, demo_meshes_dir: Path):
    """The demo at its smoke setting (--quick), meshes seeded from the session cache."""
    import shutil

    from fluorotrack.pipeline.demo import run_demo

    out = tmp_path_factory.mktemp("demo")
    shutil.copytree(demo_meshes_dir, out / "meshes")
    lines: list[str] = []
    run = run_demo(out, QUICK, log=lines.append)
    return run, lines


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_quick_demo_end_to_end(quick_demo) -> None:
    from fluorotrack.pipeline.demo_steps import command_available

    run, lines = quick_demo
    status = {n: o.status for n, o in run.outcomes.items()}
    assert status["mesh"] == "reused" or status["mesh"] == "done"
    assert "failed" not in status.values(), [(n, o.message) for n, o in run.outcomes.items()
                                             if o.status == "failed"]
    for name in ("fetch", "simulate-calibration", "simulate-static", "simulate-dynamic",
                 "simulate-single"):
        assert run.outcomes[name].ok, name
    # A step is "unavailable" exactly when its command is not in this version.
    command_of = {"calibrate": "calibrate", "register-static": "register",
                  "register-single": "register", "track-dynamic": "track"}
    for step, command in command_of.items():
        assert (status[step] == "unavailable") == (not command_available(command)), step
    html = run.index.read_text(encoding="utf-8")
    assert "fluorotrack demo" in html
    if status["evaluate-dynamic"] == "done":
        assert "Table 2" in run.tables["dynamic"]
        assert "Table 2" in html
    if status["report-dynamic"] == "done":
        report = run.out_dir / "reports" / "spine4-dynamic" / "index.html"
        assert report.is_file()
        assert "reports/spine4-dynamic/index.html" in html
    if status["calibrate"] == "done":
        diff = run.outcomes["cameras-dynamic"].data["camera_difference_px"]
        assert max(diff.values()) < 2.0
        trial = run.out_dir / "trials" / "spine4-dynamic" / "trial.calibrated.toml"
        assert trial.is_file()
    doc = json.loads((run.out_dir / "demo.json").read_text())
    assert doc["settings"] == QUICK.to_dict()


@pytest.mark.slow
def test_quick_demo_rerun_reuses_everything(quick_demo) -> None:
    from fluorotrack.pipeline.demo import run_demo

    run, _ = quick_demo
    lines: list[str] = []
    again = run_demo(run.out_dir, QUICK, log=lines.append)
    for name, first in run.outcomes.items():
        if first.ok:
            assert again.outcomes[name].status == "reused", name
        else:
            assert again.outcomes[name].status == first.status, name
    assert again.seconds < 30
