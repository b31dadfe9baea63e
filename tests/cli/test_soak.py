"""Soak: a ``track`` run killed with SIGKILL 20 times at random moments, then finished.

Each round starts ``fluorotrack track --resume`` on the same output folder and kills it
after a random delay drawn around its start-up and first frames (while it imports, takes
the lock, cuts the unfinished frame, registers or writes), so kills land at every stage.
The last round runs to the end. The result must be bit-identical to an uninterrupted run:
the same poses, and the same frames.jsonl records but for their timings. No kill may leave
a folder that a resume refuses.
"""

from __future__ import annotations

import importlib.util
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fluorotrack.io.poses import read_poses_csv

N_FRAMES = 6
KILLS = 20
HELPERS = Path(__file__).parents[1] / "tracking" / "synthetic_trial.py"
#: Record fields that hold wall times (they differ between any two runs).
TIMINGS = ("seconds", "seconds_total", "seconds_register")


def _helpers():
    spec = importlib.util.spec_from_file_location("tracking_synthetic_trial_soak", HELPERS)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _command(trial: Path, out: Path, *extra: str) -> list[str]:
    code = "import sys; from fluorotrack.cli import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", code, "track", str(trial), "-o", str(out), *extra]


def _without_timings(obj):
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in TIMINGS}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def _records(out: Path) -> list:
    lines = (out / "frames.jsonl").read_text(encoding="utf-8").splitlines()
    return [_without_timings(json.loads(line)) for line in lines]


def _poses(out: Path) -> dict:
    return {(r.frame, r.bone): r.tf_world_bone for r in read_poses_csv(out / "poses.csv")}


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    folder = tmp_path_factory.mktemp("soak-trial")
    _helpers().write_synthetic_trial(folder, N_FRAMES, size=160,
                                     registration={"steps": [1.0, 0.25]})
    return folder


def test_twenty_kills_then_resume_is_bit_identical(trial, tmp_path):
    full = tmp_path / "full"
    start = time.monotonic()
    proc = subprocess.Popen(_command(trial, full, "--json"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    first = None
    while proc.poll() is None:
        if first is None and (full / "frames.jsonl").exists() \
                and (full / "frames.jsonl").read_text().count("\n") >= 1:
            first = time.monotonic() - start
        time.sleep(0.01)
    _, err = proc.communicate()
    assert proc.returncode == 0, err
    total = time.monotonic() - start
    first = first or total
    per_frame = max((total - first) / max(N_FRAMES - 1, 1), 0.05)

    out = tmp_path / "killed"
    rng = np.random.default_rng(20)
    progress = []
    for _ in range(KILLS):
        victim = subprocess.Popen(_command(trial, out, "--resume"), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.3 * first, first + 1.5 * per_frame))
        if victim.poll() is None:
            victim.send_signal(signal.SIGKILL)
        _, err = victim.communicate(timeout=60)
        assert victim.returncode in (0, -signal.SIGKILL), err
        done = (out / "frames.jsonl").read_text().count("\n") \
            if (out / "frames.jsonl").exists() else 0
        progress.append(done)
    final = subprocess.run(_command(trial, out, "--resume", "--json"), capture_output=True,
                           text=True, timeout=300)
    assert final.returncode == 0, final.stderr
    summary = json.loads(final.stdout)
    assert summary["done"] == N_FRAMES
    assert progress == sorted(progress)  # a kill never loses a complete frame
    a, b = _poses(full), _poses(out)
    assert sorted(a) == sorted(b)
    for key in a:
        np.testing.assert_array_equal(b[key], a[key])
    assert _records(out) == _records(full)
    assert not (out / ".fluorotrack.lock").exists()
