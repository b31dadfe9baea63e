"""Parser fuzzing: trial.toml, poses.csv, MayaCam and XMALab files never end in a traceback.

Each parser is fed valid files with random edits (numbers turned into NaN, text, huge
values; separators, brackets and line ends inserted or deleted), arbitrary text and
arbitrary bytes. It must either read the file or raise
:class:`~fluorotrack.errors.FluorotrackError` (one line for the user); any other exception
is a bug. Values it does read must be finite.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fluorotrack.errors import FluorotrackError
from fluorotrack.geometry.camera import Camera
from fluorotrack.io.mayacam import read_mayacam, write_mayacam
from fluorotrack.io.poses import PoseRow, read_complete_frames, read_poses_csv, write_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.io.xmalab import (
    read_dlt_csv,
    read_frame_spec,
    read_rigid_body_csv,
    write_dlt_csv,
    write_frame_spec,
    write_rigid_body_csv,
)

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"
#: Examples per parser (raise FLUOROTRACK_FUZZ_EXAMPLES for a longer hunt; 1500 found the
#: stray-carriage-return and overflowing-MayaCam bugs fixed with this test).
FUZZ = settings(max_examples=int(os.environ.get("FLUOROTRACK_FUZZ_EXAMPLES", "150")),
                deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

TOKENS = st.sampled_from([
    "0", "1", "-1", "2.5", "1e308", "-1e-320", "1e999", "nan", "NaN", "inf", "-inf",
    "99999999999999999999", ",", ";", "\n", "\r\n", " ", "\t", '"', "'", "x", "[", "]", "{",
    "}", "=", "#", ".", "-", "e", "\x00", "\u00e9", "true", "[[", "]]", "format", "solid",
])


def _apply(text: str, edits: list[tuple[int, int, str]]) -> str:
    for position, deleted, inserted in edits:
        at = min(position, len(text))
        text = text[:at] + inserted + text[at + deleted:]
    return text


def mutated(text: str) -> st.SearchStrategy[str]:
    """Strategy: ``text`` with up to eight random deletions and insertions."""
    edit = st.tuples(st.integers(0, len(text)), st.integers(0, 30),
                     st.lists(TOKENS, max_size=6).map("".join))
    return st.lists(edit, min_size=1, max_size=8).map(lambda es: _apply(text, es))


def any_content(valid: str) -> st.SearchStrategy[bytes]:
    """Strategy: mostly edits of a valid file, sometimes arbitrary text or bytes."""
    return st.one_of(
        mutated(valid).map(lambda t: t.encode("utf-8", "surrogatepass")),
        mutated(valid).map(lambda t: t.encode("utf-8", "surrogatepass")),
        st.text(max_size=400).map(lambda t: t.encode("utf-8", "surrogatepass")),
        st.binary(max_size=400),
    )


def _reads_or_says_why(read: Callable[[], object]) -> object | None:
    try:
        return read()
    except FluorotrackError as exc:
        message = str(exc)
        assert message and "Traceback" not in message
        return None


def _finite(value: object) -> None:
    if isinstance(value, np.ndarray):
        assert np.all(np.isfinite(value))
    elif isinstance(value, dict):
        for v in value.values():
            _finite(v)
    elif isinstance(value, list | tuple):
        for v in value:
            _finite(v)


@pytest.fixture(scope="module")
def scratch():
    with tempfile.TemporaryDirectory() as folder:
        yield Path(folder)


@pytest.fixture(scope="module")
def trial_copy(scratch):
    return Path(shutil.copytree(EXAMPLE, scratch / "trial"))


# -- trial.toml -------------------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_trial_toml(trial_copy, data):
    valid = (EXAMPLE / "trial.toml").read_text(encoding="utf-8")
    (trial_copy / "trial.toml").write_bytes(data.draw(any_content(valid)))
    trial = _reads_or_says_why(lambda: load_trial(trial_copy))
    if trial is not None:
        for cam in trial.cameras.values():
            assert np.all(np.isfinite(cam.P))
        for bone in trial.bones.values():
            if bone.initial_pose is not None:
                assert np.all(np.isfinite(bone.initial_pose))


# -- poses.csv --------------------------------------------------------------------------------
def _valid_poses(path: Path) -> str:
    rng = np.random.default_rng(0)
    rows = []
    for frame in range(2):
        for bone in ("L1", "L2"):
            tf = np.eye(4)
            tf[:3, 3] = rng.normal(size=3) * 10
            rows.append(PoseRow(frame, bone, tf, {"score": 1.5, "status": "ok"}))
    write_poses_csv(path, rows, ["score", "status"])
    return path.read_text(encoding="utf-8")


@FUZZ
@given(data=st.data())
def test_poses_csv(scratch, data):
    path = scratch / "poses.csv"
    valid = _valid_poses(scratch / "valid-poses.csv")
    path.write_bytes(data.draw(any_content(valid)))
    for reader in (read_poses_csv, read_complete_frames):
        rows = _reads_or_says_why(lambda reader=reader: reader(path))
        for row in rows or []:
            assert np.all(np.isfinite(row.tf_world_bone))


# -- MayaCam 1.0 and 2.0 ----------------------------------------------------------------------
def _valid_mayacam(path: Path, version: int) -> str:
    K = np.array([[2000.0, 0, 512], [0, 2000.0, 512], [0, 0, 1]])
    P = K @ np.hstack([np.eye(3), [[0.0], [0.0], [1000.0]]])
    write_mayacam(path, Camera("c", P, 1024, 1024), version, approximate=True)
    return path.read_text(encoding="utf-8")


@FUZZ
@given(version=st.sampled_from([1, 2]), data=st.data())
def test_mayacam(scratch, version, data):
    path = scratch / "cam.txt"
    valid = _valid_mayacam(scratch / f"valid-{version}.txt", version)
    path.write_bytes(data.draw(any_content(valid)))
    cam = _reads_or_says_why(lambda: read_mayacam(path, "cam"))
    if cam is not None:
        assert np.all(np.isfinite(cam.P)) and cam.width > 0 and cam.height > 0


# -- XMALab: DLT, rigid bodies, frame specification ----------------------------------------------
def _valid_xmalab(folder: Path) -> dict[str, str]:
    K = np.array([[2000.0, 0, 512], [0, 2000.0, 512], [0, 0, 1]])
    P1 = K @ np.hstack([np.eye(3), [[0.0], [0.0], [1000.0]]])
    P2 = K @ np.hstack([[[0, 0, -1], [0, 1, 0], [1, 0, 0]], [[0.0], [0.0], [1000.0]]])
    dlt = write_dlt_csv(folder / "dlt.csv", [P1, P2], [1024, 1024])
    bodies = {"L1": np.tile(np.eye(4), (3, 1, 1))}
    rigid = folder / "rigid.csv"
    write_rigid_body_csv(rigid, bodies)
    spec = write_frame_spec(folder / "spec.csv", np.arange(12.0).reshape(4, 3), list("abcd"))
    return {"dlt": Path(dlt).read_text(), "rigid": rigid.read_text(),
            "spec": Path(spec).read_text()}


@FUZZ
@given(kind=st.sampled_from(["dlt", "rigid", "spec"]), data=st.data())
def test_xmalab(scratch, kind, data):
    valid = _valid_xmalab(scratch)[kind]
    path = scratch / f"fuzz-{kind}.csv"
    path.write_bytes(data.draw(any_content(valid)))
    read = {"dlt": lambda: read_dlt_csv(path, [1024, 1024]),
            "rigid": lambda: read_rigid_body_csv(path),
            "spec": lambda: read_frame_spec(path)}[kind]
    _finite(_reads_or_says_why(read))
