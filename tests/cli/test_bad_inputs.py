"""Bad inputs on the command line, one table: each case's exit status and one-line message.

Every case of issue 20 is here (and a few more): operating-system errors, silent wrong
results, mixed or lost output, and the malformed files. A case builds its inputs in a
fresh copy of ``examples/tiny-trial`` and returns the command line to run; the table says
which exit status and which words the one error line (or the result) must show.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.io.run_folder import LOCK_NAME

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"
ROOT = os.geteuid() == 0


def _edit_toml(trial: Path, old: str, new: str) -> None:
    path = trial / "trial.toml"
    text = path.read_text(encoding="utf-8")
    assert old in text, old
    path.write_text(text.replace(old, new, 1), encoding="utf-8")


def _track(trial: Path, out: Path, *extra: str) -> list[str]:
    return ["track", str(trial), "-o", str(out), "--frames", "0:1", *extra]


def _run_ok(argv: list[str]) -> None:
    assert main(argv) == 0, argv


# -- case builders: (trial copy, scratch folder) -> argv ----------------------------------
def out_is_a_file(t: Path, s: Path) -> list[str]:
    (s / "out").write_text("x")
    return ["register", str(t), "-o", str(s / "out"), "--frames", "0"]


def out_under_a_file(t: Path, s: Path) -> list[str]:
    (s / "out").write_text("x")
    return _track(t, s / "out" / "sub")


def out_read_only(t: Path, s: Path) -> list[str]:
    (s / "ro").mkdir()
    (s / "ro").chmod(0o555)
    return _track(t, s / "ro" / "run")


def trial_toml_unreadable(t: Path, s: Path) -> list[str]:
    (t / "trial.toml").chmod(0)
    return ["info", str(t)]


def trial_toml_not_utf8(t: Path, s: Path) -> list[str]:
    (t / "trial.toml").write_bytes(b"name = \"\xff\xfe\"\n")
    return ["info", str(t)]


def trial_toml_is_a_folder(t: Path, s: Path) -> list[str]:
    (t / "trial.toml").unlink()
    (t / "trial.toml").mkdir()
    return ["info", str(t / "trial.toml")]


def image_folder_unreadable(t: Path, s: Path) -> list[str]:
    (t / "images" / "cam1").chmod(0)
    return ["info", str(t)]


def image_folder_empty(t: Path, s: Path) -> list[str]:
    shutil.rmtree(t / "images" / "cam1")
    (t / "images" / "cam1").mkdir()
    return ["info", str(t)]


def initial_is_a_folder(t: Path, s: Path) -> list[str]:
    return _track(t, s / "run", "--initial", str(s))


def initial_garbage(t: Path, s: Path) -> list[str]:
    (s / "init.csv").write_bytes(os.urandom(300))
    return ["register", str(t), "-o", str(s / "run"), "--initial", str(s / "init.csv")]


def same_projection_twice(t: Path, s: Path) -> list[str]:
    import re

    text = (t / "trial.toml").read_text()
    blocks = re.findall(r"projection = \[\n(?:.*\n)*?\]\n", text)
    assert len(blocks) == 2
    (t / "trial.toml").write_text(text.replace(blocks[1], blocks[0]))
    return ["register", str(t), "-o", str(s / "run"), "--frames", "0"]


def source_inside_bone(t: Path, s: Path) -> list[str]:
    # move the bone onto camera cam1's source at (0, -1000, 0)
    _edit_toml(t, "[0.0, 1.0, 0.0, -0.5]", "[0.0, 1.0, 0.0, -1000.0]")
    return ["register", str(t), "-o", str(s / "run"), "--frames", "0"]


def register_into_a_track_run(t: Path, s: Path) -> list[str]:
    _run_ok(_track(t, s / "run"))
    return ["register", str(t), "-o", str(s / "run"), "--frames", "0"]


def register_twice(t: Path, s: Path) -> list[str]:
    _run_ok(["register", str(t), "-o", str(s / "run"), "--frames", "0"])
    return ["register", str(t), "-o", str(s / "run"), "--frames", "0"]


def resume_a_register_run(t: Path, s: Path) -> list[str]:
    _run_ok(["register", str(t), "-o", str(s / "run"), "--frames", "0"])
    return _track(t, s / "run", "--resume")


def track_over_a_register_run(t: Path, s: Path) -> list[str]:
    _run_ok(["register", str(t), "-o", str(s / "run"), "--frames", "0"])
    return _track(t, s / "run")


def resume_after_mesh_changed(t: Path, s: Path) -> list[str]:
    _run_ok(_track(t, s / "run"))
    mesh = t / "meshes" / "ellipsoid.stl"
    data = bytearray(mesh.read_bytes())
    data[100] ^= 1
    mesh.write_bytes(bytes(data))
    return _track(t, s / "run", "--resume")


def resume_after_images_changed(t: Path, s: Path) -> list[str]:
    _run_ok(_track(t, s / "run"))
    image = sorted((t / "images" / "cam1").iterdir())[2]
    image.write_bytes(image.read_bytes())
    os.utime(image, ns=(10**9, 10**9))
    return _track(t, s / "run", "--resume")


def resume_after_trial_changed(t: Path, s: Path) -> list[str]:
    _run_ok(_track(t, s / "run"))
    _edit_toml(t, 'name = "tiny"', 'name = "tiny2"')
    return _track(t, s / "run", "--resume")


def folder_locked_by_a_live_run(t: Path, s: Path) -> list[str]:
    (s / "run").mkdir()
    holder = {"command": "track", "pid": os.getpid(), "host": socket.gethostname()}
    (s / "run" / LOCK_NAME).write_text(json.dumps(holder))
    return _track(t, s / "run", "--overwrite")


def garbage_stl(t: Path, s: Path) -> list[str]:
    (t / "meshes" / "ellipsoid.stl").write_bytes(np.random.default_rng(0).bytes(3000))
    return ["info", str(t)]


def truncated_tiff_stack(t: Path, s: Path) -> list[str]:
    import cv2
    import tifffile

    for cam in ("cam1", "cam2"):
        folder = t / "images" / cam
        for f in sorted(folder.iterdir()):
            tifffile.imwrite(t / "images" / f"{cam}.tif",
                             cv2.imread(str(f), cv2.IMREAD_UNCHANGED), append=True)
        shutil.rmtree(folder)
        _edit_toml(t, f'"images/{cam}"', f'"images/{cam}.tif"')
    stack = t / "images" / "cam2.tif"
    stack.write_bytes(stack.read_bytes()[:-3000])  # into the last page's data
    return ["info", str(t)]


def bone_name_with_newline(t: Path, s: Path) -> list[str]:
    _edit_toml(t, "[bones.ellipsoid]", '[bones."ellip\\nsoid"]')
    return ["info", str(t)]


def bone_name_with_comma(t: Path, s: Path) -> list[str]:
    _edit_toml(t, "[bones.ellipsoid]", '[bones."L1,L2"]')
    return ["register", str(t), "-o", str(s / "run")]


def simulate_too_many_frames(t: Path, s: Path) -> list[str]:
    return ["simulate", "--preset", "spine4-static", "-o", str(s / "sim"),
            "--frames", "100000000"]


def frames_out_of_range(t: Path, s: Path) -> list[str]:
    return _track(t, s / "run")[:-2] + ["--frames", "5:9"]


def missing_trial(t: Path, s: Path) -> list[str]:
    return ["track", str(s / "nowhere"), "-o", str(s / "run")]


def invalid_toml(t: Path, s: Path) -> list[str]:
    (t / "trial.toml").write_text("name = [unclosed\n")
    return ["info", str(t)]


@dataclass(frozen=True)
class Case:
    """One bad input: how to build it, and what the command must answer."""

    build: Callable[[Path, Path], list[str]]
    words: tuple[str, ...]  # in the one error line, in this order
    status: int = 2
    needs_non_root: bool = False


CASES = [
    Case(out_is_a_file, ("out: is a file, not a folder",)),
    Case(out_under_a_file, ("sub: cannot be created", "out is a file")),
    Case(out_read_only, ("run: cannot be created", "Permission denied"), needs_non_root=True),
    Case(trial_toml_unreadable, ("trial.toml", "Permission denied"), needs_non_root=True),
    Case(trial_toml_not_utf8, ("trial.toml",)),
    Case(trial_toml_is_a_folder, ("trial.toml",)),
    Case(image_folder_unreadable, ("cam1", "Permission denied"), needs_non_root=True),
    Case(image_folder_empty, ("[cameras.cam1] images",)),
    Case(initial_is_a_folder, ("scratch: is a folder, not a poses.csv file",)),
    Case(initial_garbage, ("init.csv",)),
    Case(same_projection_twice, ("cameras cam1 and cam2", "nearly parallel rays")),
    Case(source_inside_bone, ("source of camera cam1 is inside bone ellipsoid",)),
    Case(register_into_a_track_run, ("run: already holds a `track` run", "--overwrite")),
    Case(register_twice, ("run: already holds a `register` run", "--overwrite")),
    Case(resume_a_register_run, ("holds a `register` run, not a `track` run",)),
    Case(track_over_a_register_run, ("already holds a `register` run",)),
    Case(resume_after_mesh_changed, ("cannot resume", "mesh of ellipsoid")),
    Case(resume_after_images_changed, ("cannot resume", "images of cam1", "0002")),
    Case(resume_after_trial_changed, ("cannot resume", "the trial file")),
    Case(folder_locked_by_a_live_run, ("in use by `fluorotrack track`", f"pid {os.getpid()}")),
    Case(garbage_stl, ("ellipsoid.stl: not an STL file",)),
    Case(truncated_tiff_stack, ("cam2.tif: TIFF stack is truncated",)),
    Case(bone_name_with_newline, ("[bones]", "'\\n'")),
    Case(bone_name_with_comma, ("[bones]", "','")),
    Case(simulate_too_many_frames, ("--frames: expected 1-5000 frames",)),
    Case(frames_out_of_range, ("--frames",)),
    Case(missing_trial, ("nowhere",)),
    Case(invalid_toml, ("trial.toml",)),
]


@pytest.mark.parametrize("case", CASES, ids=[c.build.__name__ for c in CASES])
def test_bad_input(case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    if case.needs_non_root and ROOT:
        pytest.skip("root reads and writes whatever the permissions say")
    trial = Path(shutil.copytree(EXAMPLE, tmp_path / "trial"))
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    try:
        argv = case.build(trial, scratch)
        capsys.readouterr()
        status = main([*argv, "--json"])
    finally:
        for path in (scratch / "ro", trial / "trial.toml", trial / "images" / "cam1"):
            if path.exists():
                path.chmod(0o755)
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert status == case.status, err
    assert len(lines) == 1, err
    position = 0
    for word in case.words:
        found = lines[0].find(word, position)
        assert found >= 0, f"{word!r} not in {lines[0]!r}"
        position = found + len(word)
    doc = json.loads(out.splitlines()[-1])
    assert set(doc) >= {"error", "file"} and doc["error"] in lines[0]


def test_initial_pose_far_outside_both_views_is_never_ok(tmp_path, capsys):
    trial = Path(shutil.copytree(EXAMPLE, tmp_path / "trial"))
    _edit_toml(trial, "[1.0, 0.0, 0.0, 1.0]", "[1.0, 0.0, 0.0, 1000000.0]")
    assert main(["register", str(trial), "-o", str(tmp_path / "run"), "--frames", "0"]) == 0
    record = json.loads((tmp_path / "run" / "frames.jsonl").read_text())
    assert record["status"] == {"ellipsoid": "flagged"}  # fluorotrack-frame/2: per bone
    assert record["unmeasurable"] == ["ellipsoid"]
    assert "outside every view" in record["problems"]["ellipsoid"][0]
    assert main(_track(trial, tmp_path / "t", "--json")) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status_counts"]["ellipsoid"]["failed"] == 1


def test_track_resume_json_of_a_finished_run_is_valid_json(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_track(EXAMPLE, out)) == 0
    capsys.readouterr()
    assert main(_track(EXAMPLE, out, "--resume", "--json")) == 0

    def no_constants(name: str) -> None:
        raise AssertionError(f"{name} in --json output")

    summary = json.loads(capsys.readouterr().out, parse_constant=no_constants)
    assert summary["resumed"] == 1 and summary["seconds_per_frame"] is None


def test_shipped_example_tracks(tmp_path, capsys):
    assert main(["track", str(EXAMPLE), "-o", str(tmp_path / "run"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status_counts"]["ellipsoid"]["failed"] == 0
    assert summary["status_counts"]["ellipsoid"]["ok"] >= 2


def test_mesh_symlink_without_suffix_is_read(tmp_path):
    trial = Path(shutil.copytree(EXAMPLE, tmp_path / "trial"))
    (trial / "meshes" / "ellipsoid-mesh").symlink_to("ellipsoid.stl")
    _edit_toml(trial, '"meshes/ellipsoid.stl"', '"meshes/ellipsoid-mesh"')
    assert main(["info", str(trial)]) == 0


def test_a_second_run_on_a_folder_in_use_is_refused(tmp_path, capsys):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    code = "import sys; from fluorotrack.cli import main; sys.exit(main(sys.argv[1:]))"
    first = subprocess.Popen([sys.executable, "-c", code, "track", str(EXAMPLE), "-o", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / LOCK_NAME).exists():
            assert first.poll() is None and time.monotonic() < deadline, "no lock appeared"
            time.sleep(0.01)
        first.send_signal(signal.SIGSTOP)  # hold it mid-run, however fast the machine
        capsys.readouterr()
        for argv in (["register", str(EXAMPLE), "-o", str(out), "--overwrite"],
                     ["track", str(EXAMPLE), "-o", str(out), "--resume"],
                     ["track", str(EXAMPLE), "-o", str(out), "--overwrite"]):
            assert main(argv) == 2
            assert f"in use by `fluorotrack track` (pid {first.pid}" in capsys.readouterr().err
    finally:
        first.send_signal(signal.SIGCONT)
        _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err  # the first run was not disturbed
    assert len((out / "frames.jsonl").read_text().splitlines()) == 3
    assert not (out / LOCK_NAME).exists()


def test_output_on_a_read_only_file_system(tmp_path, capsys):
    """As root, permissions do not stop writes; a read-only mount does (skipped if none)."""
    import subprocess

    mount = tmp_path / "ro"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(mount)],
                          capture_output=True)
    if made.returncode != 0:
        pytest.skip("cannot mount a read-only file system here")
    try:
        assert main(_track(EXAMPLE, mount / "run", "--json")) == 2
        out, err = capsys.readouterr()
        assert "run: cannot be created (Read-only file system)" in err
        assert json.loads(out)["error"].endswith("cannot be created (Read-only file system)")
        assert main(["register", str(EXAMPLE), "-o", str(mount), "--frames", "0"]) == 2
        assert "ro: cannot write there (Read-only file system)" in capsys.readouterr().err
    finally:
        subprocess.run(["umount", str(mount)], check=False)


def test_stale_lock_of_a_killed_run_is_taken_over_with_a_note(tmp_path, capsys):
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "run"
    out.mkdir()
    (out / LOCK_NAME).write_text(json.dumps({"command": "track", "pid": dead.pid,
                                             "host": socket.gethostname(), "since": "then"}))
    assert main(_track(EXAMPLE, out)) == 0
    err = capsys.readouterr().err
    assert f"took over the lock of a run that is gone (pid {dead.pid}" in " ".join(err.split())
    assert not (out / LOCK_NAME).exists()
