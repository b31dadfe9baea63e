"""Fixtures of the viewer tests: a small simulated trial with a result, sessions, Chromium.

``viewer_trial``: spine4-dynamic, 6 frames, binning 8 (336 x 276 px), the same settings as
the report tests so the cached trial is shared. ``make_result(folder)`` writes a result
into ``folder``: the true poses with status ``ok``, except L1 in frame 3 (``low-score``)
and L2 in frame 4 (no row: failed), so frames 3 and 4 are flagged.

``chromium``: the path of Debian's Chromium. When it is missing and the tests run as
root, it is installed with apt-get (CI runs ``make test`` on a fresh machine); the tests
skip, with the reason, only when it cannot be installed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fluorotrack.io.poses import PoseRow, read_poses_csv, write_poses_csv

CHROMIUM = Path("/usr/bin/chromium")

#: Chromium flags of the browser tests (no network services, no sandbox as root).
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


@pytest.fixture(scope="session")
def viewer_trial(simulated_trial) -> Path:
    """Folder of the small simulated trial the viewer tests open."""
    return simulated_trial("spine4-dynamic", frames=6, markers=True, calibration=False)


#: Cheaper registration and tracking settings of :func:`quick_trial` (tests of the plumbing).
QUICK_SETTINGS = """
[registration]
similarity = "pathlength"
steps = [1.0, 0.5]
max_iterations = 10

[tracking]
predictor = "velocity"
"""


@pytest.fixture(scope="session")
def quick_trial(viewer_trial, tmp_path_factory) -> Path:
    """A copy of the test trial with two BFGS stages and constant-velocity prediction."""
    folder = tmp_path_factory.mktemp("quick") / "trial"
    shutil.copytree(viewer_trial, folder)
    with open(folder / "trial.toml", "a", encoding="utf-8") as fh:
        fh.write(QUICK_SETTINGS)
    return folder


def write_result(trial: Path, folder: Path) -> Path:
    """Write the test result (truth, one low-score row, one missing row) into ``folder``."""
    rows = []
    for r in read_poses_csv(trial / "truth" / "poses.csv"):
        if (r.frame, r.bone) == (4, "L2"):
            continue
        status = "low-score" if (r.frame, r.bone) == (3, "L1") else "ok"
        rows.append(PoseRow(r.frame, r.bone, r.tf_world_bone, {"score": 0.5, "status": status}))
    folder.mkdir(parents=True, exist_ok=True)
    write_poses_csv(folder / "poses.csv", rows, ("score", "status"))
    return folder


@pytest.fixture
def result_dir(viewer_trial, tmp_path) -> Path:
    """A fresh copy of the test result for one test."""
    return write_result(viewer_trial, tmp_path / "result")


@pytest.fixture
def quick_session(quick_trial, result_dir):
    """A :class:`ViewerSession` of :func:`quick_trial` (closed after the test)."""
    from fluorotrack.viewer.session import ViewerSession

    s = ViewerSession(quick_trial, result_dir, prefetch=0)
    yield s
    s.close()


@pytest.fixture
def session(viewer_trial, result_dir):
    """A :class:`ViewerSession` of the test trial and result (closed after the test)."""
    from fluorotrack.viewer.session import ViewerSession

    s = ViewerSession(viewer_trial, result_dir, prefetch=0)
    yield s
    s.close()


@pytest.fixture(scope="session")
def truth_pose(viewer_trial):
    """``truth_pose(frame, bone) -> (4, 4)``: the true poses of the test trial."""
    rows = {(r.frame, r.bone): r.tf_world_bone
            for r in read_poses_csv(viewer_trial / "truth" / "poses.csv")}

    def get(frame: int, bone: str) -> np.ndarray:
        return rows[(frame, bone)].copy()

    return get


def _install_chromium() -> str | None:
    """Install Debian's chromium with apt-get; return why it failed, or None."""
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        return "needs root and apt-get to install it"
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for cmd in (["apt-get", "update"], ["apt-get", "install", "-y", "chromium"]):
        try:
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return f"{' '.join(cmd)}: {exc}"
        if proc.returncode != 0:
            return f"{' '.join(cmd)} failed: {proc.stderr.strip()[-300:]}"
    return None


@pytest.fixture(scope="session")
def chromium() -> str:
    """Path of Debian's Chromium, installed when missing (root), else the tests skip."""
    if not CHROMIUM.exists():
        why = _install_chromium()
        if why is not None or not CHROMIUM.exists():
            pytest.skip(f"{CHROMIUM} is missing and could not be installed: {why}")
    return str(CHROMIUM)


@pytest.fixture(scope="session")
def browser(chromium):
    """A headless Chromium driven by Playwright (one per test session)."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="session")
def screenshot_dir(tmp_path_factory) -> Path:
    """Folder of the browser tests' screenshots (a pytest tmp folder, kept as artefacts)."""
    return tmp_path_factory.mktemp("viewer-screenshots")
