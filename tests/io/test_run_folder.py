"""Output folders: preparation, the lock, the owner and the fingerprint (``io.run_folder``)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.run_folder import (
    LOCK_NAME,
    RUN_NAME,
    OutputLock,
    RunFolder,
    fingerprint_changes,
    prepare_output_folder,
    trial_fingerprint,
)
from fluorotrack.io.trial import load_trial

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"


def test_prepare_output_folder_names_the_problem(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="afile: is a file, not a folder"):
        prepare_output_folder(tmp_path / "afile")
    with pytest.raises(InputError, match=r"afile/sub: cannot be created, .*afile is a file"):
        prepare_output_folder(tmp_path / "afile" / "sub")
    assert prepare_output_folder(tmp_path / "new" / "deep").is_dir()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_prepare_output_folder_read_only(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(InputError, match="ro: cannot write there"):
            prepare_output_folder(ro)
    finally:
        ro.chmod(0o755)


def test_lock_refuses_a_second_run_and_is_released(tmp_path: Path) -> None:
    with OutputLock(tmp_path, "track"):
        holder = json.loads((tmp_path / LOCK_NAME).read_text())
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        with pytest.raises(InputError, match=rf"in use by `fluorotrack track` \(pid {os.getpid()}"):
            OutputLock(tmp_path, "register").acquire()
    assert not (tmp_path / LOCK_NAME).exists()
    with OutputLock(tmp_path, "register"):  # free again
        pass


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path: Path) -> None:
    stale = {"command": "track", "pid": _dead_pid(), "host": socket.gethostname()}
    (tmp_path / LOCK_NAME).write_text(json.dumps(stale))
    with OutputLock(tmp_path, "track") as lock:
        assert lock.stale == stale
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()


def test_lock_of_a_zombie_is_stale(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        proc_stat = Path(f"/proc/{proc.pid}/stat")
        while proc_stat.exists() and proc_stat.read_text().rsplit(")", 1)[-1].split()[0] != "Z":
            pass
        stale = {"command": "track", "pid": proc.pid, "host": socket.gethostname()}
        (tmp_path / LOCK_NAME).write_text(json.dumps(stale))
        with OutputLock(tmp_path, "track") as lock:
            assert lock.stale == stale
    finally:
        proc.wait()


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (json.dumps({"command": "track", "pid": 1, "host": "elsewhere"}), "on elsewhere"),
        ("{not json", "cannot be read"),
    ],
)
def test_lock_that_cannot_be_judged_stale_is_refused(tmp_path, content, needle) -> None:
    (tmp_path / LOCK_NAME).write_text(content)
    with pytest.raises(InputError, match=needle):
        OutputLock(tmp_path, "track").acquire()
    assert (tmp_path / LOCK_NAME).read_text() == content


def _copy_example(tmp_path: Path) -> Path:
    return Path(shutil.copytree(EXAMPLE, tmp_path / "trial"))


def test_fingerprint_lists_what_changed(tmp_path: Path) -> None:
    root = _copy_example(tmp_path)
    before = trial_fingerprint(load_trial(root), {"a": 1}, code="c1")
    assert fingerprint_changes(before, trial_fingerprint(load_trial(root), {"a": 1}, code="c1")) \
        == []
    mesh = root / "meshes" / "ellipsoid.stl"
    data = bytearray(mesh.read_bytes())
    data[100] ^= 0xFF
    mesh.write_bytes(bytes(data))
    image = sorted((root / "images" / "cam2").iterdir())[1]
    os.utime(image, ns=(0, 10**9))
    after = trial_fingerprint(load_trial(root), {"a": 2}, code="c2")
    changes = fingerprint_changes(before, after)
    assert changes[:2] == ["the code version", "the options"]
    assert any(c.startswith("mesh of ellipsoid") for c in changes)
    assert f"images of cam2 (1 file(s) changed: {image.name})" in changes
    assert not any("cam1" in c for c in changes)


def test_run_folder_owner_and_resume_checks(tmp_path: Path) -> None:
    out = tmp_path / "out"
    fp = {"code": "1", "images": {"cam1": {"stamps": ["a:1:1"], "digest": "x", "files": 1}}}
    with RunFolder(out, "register", fp):
        (out / "poses.csv").write_text("rows\n")
    assert json.loads((out / RUN_NAME).read_text())["command"] == "register"
    with pytest.raises(InputError, match=r"already holds a `register` run; use --overwrite"):
        RunFolder(out, "track", fp).__enter__()
    with pytest.raises(InputError, match=r"holds a `register` run, not a `track` run"):
        RunFolder(out, "track", fp, resume=True).__enter__()
    changed = {**fp, "images": {"cam1": {"stamps": ["a:2:1"], "digest": "y", "files": 1}}}
    with pytest.raises(InputError, match=r"cannot resume.*images of cam1 \(1 file\(s\) changed"):
        RunFolder(out, "register", changed, resume=True).__enter__()
    assert not (out / LOCK_NAME).exists()  # every refusal released the lock
    with RunFolder(out, "register", fp, resume=True) as run:
        assert run.resuming
    with RunFolder(out, "track", changed, overwrite=True) as run:
        assert not run.resuming and not (out / "poses.csv").exists()
    assert json.loads((out / RUN_NAME).read_text())["command"] == "track"


def test_results_without_owner_are_not_replaced_or_resumed(tmp_path: Path) -> None:
    (tmp_path / "frames.jsonl").write_text("{}\n")
    with pytest.raises(InputError, match=r"already holds results \(frames.jsonl\)"):
        RunFolder(tmp_path, "register", {}).__enter__()
    with pytest.raises(InputError, match=r"no run.json"):
        RunFolder(tmp_path, "track", {}, resume=True).__enter__()


def test_failed_new_run_leaves_no_owner(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), RunFolder(tmp_path, "register", {}):
        raise RuntimeError("registration failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_lock_without_hard_links(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_links(src, dst):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    with OutputLock(tmp_path, "track"):
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
        with pytest.raises(InputError, match="in use"):
            OutputLock(tmp_path, "track").acquire()
    assert not (tmp_path / LOCK_NAME).exists()
