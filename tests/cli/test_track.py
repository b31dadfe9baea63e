"""``fluorotrack track``: the command line, and a run killed with SIGKILL then resumed."""

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.io.poses import read_poses_csv

N = 12
HELPERS = Path(__file__).parents[1] / "tracking" / "synthetic_trial.py"


def _helpers():
    spec = importlib.util.spec_from_file_location("tracking_synthetic_trial", HELPERS)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def trial_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("track-trial")
    _helpers().write_synthetic_trial(folder, N, registration={"steps": [1.0, 0.25]})
    return folder


def _command(*args):
    code = "import sys; from fluorotrack.cli import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", code, "track", *map(str, args)]


def _poses(out):
    return {(r.frame, r.bone): r.tf_world_bone for r in read_poses_csv(out / "poses.csv")}


def _lines(path):
    return path.read_text().count("\n") if path.exists() else 0


@pytest.fixture(scope="module")
def uninterrupted(trial_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("track-full")
    done = subprocess.run(_command(trial_dir, "-o", out, "--json"), capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return out, json.loads(done.stdout)


def test_json_summary(uninterrupted):
    out, summary = uninterrupted
    assert summary["frames"] == N and summary["done"] == N and summary["resumed"] == 0
    assert summary["status_counts"]["E"]["ok"] == N
    counts = summary["predictor_counts"]["E"]
    assert counts["initial"] == 1 and counts["template"] + counts["velocity"] + counts[
        "previous"] == N - 1
    # templates gave a pose in most frames; registration from it and from the fall-back
    # decided which start was kept (both objectives recorded)
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    both = [r for r in records if "objective_template" in r["prediction"].get("E", {})]
    assert len(both) >= N - 3
    assert summary["seconds_per_frame"] > 0
    assert (out / "track.json").exists() and _lines(out / "frames.jsonl") == N


def test_kill_9_then_resume_gives_identical_poses(trial_dir, uninterrupted, tmp_path):
    full, _ = uninterrupted
    out = tmp_path / "run"
    proc = subprocess.Popen(_command(trial_dir, "-o", out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while _lines(out / "frames.jsonl") < N // 3 and proc.poll() is None:
        assert time.monotonic() < deadline, "the run did not reach a third of the frames"
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    killed_at = _lines(out / "frames.jsonl")
    assert N // 3 <= killed_at < N
    done = subprocess.run(_command(trial_dir, "-o", out, "--resume", "--json"),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["resumed"] >= N // 3 and summary["done"] == N
    a, b = _poses(full), _poses(out)
    assert sorted(a) == sorted(b) == [(k, "E") for k in range(N)]
    for key in a:
        np.testing.assert_array_equal(b[key], a[key])


def test_input_errors_exit_2(trial_dir, uninterrupted, tmp_path, capsys):
    full, _ = uninterrupted
    assert main(["track", str(trial_dir), "-o", str(full)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["track", str(trial_dir), "-o", str(tmp_path), "--frames", "5:2"]) == 2
    assert "--frames" in capsys.readouterr().err
    assert main(["track", str(tmp_path / "nowhere"), "-o", str(tmp_path)]) == 2
    assert main(["track", str(trial_dir), "-o", str(full), "--resume", "--frames", "0:4"]) == 2
    assert "other settings" in capsys.readouterr().err


def test_no_template_and_initial_poses(trial_dir, uninterrupted, tmp_path, capsys):
    full, _ = uninterrupted
    code = main(["track", str(trial_dir), "-o", str(tmp_path), "--frames", "6:9", "--reverse",
                 "--initial", str(full / "poses.csv"), "--no-template", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["predictor_counts"]["E"]["template"] == 0
    assert summary["done"] == 3
    rows = read_poses_csv(tmp_path / "poses.csv")
    assert [r.frame for r in rows] == [8, 7, 6]
    assert main(["track", str(trial_dir), "-o", str(tmp_path / "x"), "--initial",
                 str(tmp_path / "poses.csv")]) == 2
    assert "no pose of E in frame 0" in capsys.readouterr().err


def test_direction_both(trial_dir, uninterrupted, tmp_path, capsys):
    full, _ = uninterrupted
    code = main(["track", str(trial_dir), "-o", str(tmp_path), "--frames", "3:6",
                 "--direction", "both", "--initial", str(full / "poses.csv"),
                 "--no-template", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 3 and summary["failed_frames"]["E"] == []
    assert set(summary) >= {"flagged_frames", "recovered_frames"}
    rows = read_poses_csv(tmp_path / "poses.csv")
    assert [r.frame for r in rows] == [3, 4, 5]
    assert {r.extra["direction"] for r in rows} <= {"forward", "backward"}
    assert json.loads((tmp_path / "directions.json").read_text())["frames"] == [3, 6]


def test_refine_kill_9_during_the_pass_then_resume_gives_identical_poses(trial_dir, tmp_path):
    full, out = tmp_path / "full", tmp_path / "run"
    args = ("--frames", "0:6", "--refine")
    done = subprocess.run(_command(trial_dir, "-o", full, *args, "--json"),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["refined_frames"]["E"] == [1, 2, 3, 4]  # both sides' neighbours
    assert (full / "tracked" / "frames.jsonl").is_file()
    assert _lines(full / "refine.jsonl") == 12  # 6 outlier steps, 6 prior steps
    proc = subprocess.Popen(_command(trial_dir, "-o", out, *args), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while _lines(out / "refine.jsonl") < 8 and proc.poll() is None:  # in the prior's sweep
        assert time.monotonic() < deadline, "the run did not reach the prior's sweep"
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert 8 <= _lines(out / "refine.jsonl") < 12 and not (out / "poses.csv").exists()
    again = subprocess.run(_command(trial_dir, "-o", out, *args, "--resume"),
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert (out / "poses.csv").read_bytes() == (full / "poses.csv").read_bytes()
    assert main(["track", str(trial_dir), "-o", str(full), "--frames", "0:6"]) == 2


def test_direction_both_then_refine(trial_dir, uninterrupted, tmp_path, capsys):
    full, _ = uninterrupted
    code = main(["track", str(trial_dir), "-o", str(tmp_path), "--frames", "3:6",
                 "--direction", "both", "--initial", str(full / "poses.csv"),
                 "--no-template", "--refine", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["refined_frames"]["E"] == [4] and summary["failed_frames"]["E"] == []
    assert (tmp_path / "tracked" / "directions.json").is_file()
    rows = read_poses_csv(tmp_path / "poses.csv")
    assert [r.frame for r in rows] == [3, 4, 5] and rows[1].extra["refine"] == "refined"
    track = json.loads((tmp_path / "track.json").read_text())
    forward = json.loads((tmp_path / "tracked" / "forward" / "track.json").read_text())
    assert track["trial"] == forward["trial"] and track["refine_counts"]["E"]["refined"] == 1
    frames = [json.loads(line) for line in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert [f["frame"] for f in frames] == [3, 4, 5]
    assert [s["pass"] for s in frames[1]["refine"]["steps"]] == ["outliers", "prior"]
