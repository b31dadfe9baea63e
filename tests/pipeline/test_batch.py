"""``fluorotrack batch`` on Dask: a 2-worker local cluster, a killed batch resumed, and a
separately started ``dask scheduler`` + ``dask worker`` pair on loopback.

The trials are copies of ``examples/tiny-trial`` (one ellipsoid, two 80 x 64 views, three
frames); the broken one has a cut-off PNG. Every result is compared byte for byte with the
single command's ``poses.csv`` on the same trial.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from fluorotrack.errors import InputError
from fluorotrack.pipeline.batch import BatchOptions, local_cluster_size, run_batch
from fluorotrack.pipeline.batch_manifest import read_manifest
from fluorotrack.pipeline.register import RegisterOptions, register_trial
from fluorotrack.pipeline.track import TrackOptions, track_trial

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"


@pytest.fixture(scope="module")
def trials(tmp_path_factory) -> Path:
    """A folder with trials ``a``, ``b``, ``c`` (copies of tiny-trial) and ``broken``."""
    root = tmp_path_factory.mktemp("batch-trials")
    for name in ("a", "b", "c", "broken"):
        shutil.copytree(EXAMPLE, root / name)
    png = root / "broken" / "images" / "cam1" / "0001.png"
    png.write_bytes(png.read_bytes()[:200])
    return root


@pytest.fixture(scope="module")
def single(trials: Path, tmp_path_factory) -> dict[str, Any]:
    """poses.csv of the single commands (track frames 0:2, register frames 0:3), their folder."""
    out = tmp_path_factory.mktemp("batch-single")
    track_trial(trials / "a", out / "track", TrackOptions(frames="0:2"))
    register_trial(trials / "b", out / "register", RegisterOptions(frames="0:3"))
    return {"track": (out / "track" / "poses.csv").read_bytes(),
            "register": (out / "register" / "poses.csv").read_bytes(), "folder": out}


def _manifest(path: Path, rows: list[str]) -> Path:
    path.write_text("trial,command,frames\n" + "".join(r + "\n" for r in rows))
    return path


@pytest.mark.slow
def test_two_workers_run_three_trials_the_broken_one_reports_its_error(
        trials: Path, single: dict[str, Any], tmp_path: Path) -> None:
    manifest = _manifest(trials / "three.csv",
                         ["a,track,0:2", "b,register,0:3", "broken,track,0:2"])
    out = tmp_path / "out"
    run = run_batch(manifest, out, BatchOptions(workers=2, chunk_frames=2))
    assert run.workers == 2
    by_name = {o.trial: o for o in run.outcomes}
    assert [o.trial for o in run.outcomes] == ["a", "b", "broken"]
    assert by_name["a"].status == by_name["b"].status == "done"
    assert (by_name["a"].frames, by_name["b"].frames) == (2, 3)
    broken = by_name["broken"]
    assert broken.status == "failed"
    assert "\n" not in broken.error
    assert broken.error.startswith(str(trials / "broken" / "images" / "cam1" / "0001.png"))
    # The same files as the single commands, bit-identical poses, no chunk left behind.
    assert (out / "a" / "poses.csv").read_bytes() == single["track"]
    assert (out / "b" / "poses.csv").read_bytes() == single["register"]
    assert sorted(p.name for p in (out / "b").iterdir()) == ["frames.jsonl", "poses.csv",
                                                            "run.json"]
    assert {"track.json", "run.json", "frames.jsonl"} <= {p.name for p in (out / "a").iterdir()}
    ledger = json.loads((out / "batch.json").read_text())
    assert [t["status"] for t in ledger["trials"]] == ["done", "done", "failed"]
    # Rerun without --resume: refused; with it: the finished trials are skipped, no cluster.
    with pytest.raises(InputError, match="already holds a batch"):
        run_batch(manifest, out, BatchOptions(workers=1))


def _dask(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("dask")), *args]


@pytest.mark.slow
def test_killed_batch_resumes_skipping_finished_trials(
        trials: Path, single: dict[str, Any], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    manifest = _manifest(trials / "killed.csv", ["c,track,0:2"])
    out = tmp_path / "out"
    code = "import sys; from fluorotrack.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, "batch", str(manifest), "-o", str(out),
                             "--workers", "1"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    frames = out / "c" / "frames.jsonl"
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if frames.is_file() and frames.read_text().count("\n") == 1:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the batch ended before its first frame was seen"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client and its worker processes
        proc.wait()
    assert (out / ".fluorotrack.lock").exists()  # killed: its locks are left, stale
    run = run_batch(manifest, out, BatchOptions(workers=1, resume=True))
    (outcome,) = run.outcomes
    assert outcome.status == "done"
    assert outcome.resumed == 1
    assert (out / "c" / "poses.csv").read_bytes() == single["track"]
    from fluorotrack.cli import main

    capsys.readouterr()
    assert main(["batch", str(manifest), "-o", str(out), "--resume", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert [t["status"] for t in again["trials"]] == ["skipped"]
    assert again["workers"] == 0  # nothing left to run: no cluster was started


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_batch_on_a_separately_started_scheduler_and_worker(
        trials: Path, single: dict[str, Any], tmp_path: Path) -> None:
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    procs = []
    try:
        procs.append(subprocess.Popen(
            _dask("scheduler", "--host", "127.0.0.1", "--port", str(port),
                  "--dashboard-address", "127.0.0.1:0"),
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen(
            _dask("worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                  "--nworkers", "1", "--no-dashboard", "--death-timeout", "60"),
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(1, timeout=120)
        manifest = trials / "remote.csv"
        manifest.write_text("trial,command,frames,result,overlay_every\n"
                            "a,track,0:2,,\nb,register,0:3,,\n"
                            f"c,report,,{single['folder'] / 'track'},2\n")
        run = run_batch(manifest, tmp_path / "out", BatchOptions(scheduler=address))
        assert run.scheduler == address
        assert run.workers == 1
        assert [o.status for o in run.outcomes] == ["done", "done", "done"], run.outcomes
        assert (tmp_path / "out" / "c" / "index.html").is_file()
        assert (tmp_path / "out" / "a" / "poses.csv").read_bytes() == single["track"]
        assert (tmp_path / "out" / "b" / "poses.csv").read_bytes() == single["register"]
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_an_unreachable_scheduler_is_one_line(trials: Path, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("fluorotrack.pipeline.batch.CONNECT_TIMEOUT_S", 2.0)
    manifest = _manifest(trials / "one.csv", ["a,track,0:1"])
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(InputError, match="no Dask scheduler answers there"):
        run_batch(manifest, tmp_path / "out", BatchOptions(scheduler=address, workers=None))


@pytest.mark.parametrize(("text", "needle"), [
    ("trial\na\n", "no `command` column"),
    ("trial,command,speed\na,track,1\n", "unknown column(s) speed"),
    ("trial,command\na,fly\n", "line 2: command 'fly'"),
    ("trial,command,predictor\na,track,psychic\n", "predictor 'psychic' is not one of"),
    ("trial,command,similarity\na,track,paper\n", "column similarity does not apply to track"),
    ("trial,command\na,track\nx/a,register\n", "line 3: trial folder name 'a' is also on line 2"),
    ("trial,command\na,report\n", "needs a result"),
    ("trial,command\n", "no rows"),
])
def test_bad_manifests_are_one_line_naming_the_line(tmp_path: Path, text: str,
                                                    needle: str) -> None:
    path = tmp_path / "m.csv"
    path.write_text(text)
    with pytest.raises(InputError, match="m.csv") as err:
        read_manifest(path)
    assert needle in str(err.value)


def test_cli_bad_manifest_exits_2_with_one_line(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from fluorotrack.cli import main

    path = tmp_path / "m.csv"
    path.write_text("trial,command\na,fly\n")
    assert main(["batch", str(path), "-o", str(tmp_path / "out"), "--json"]) == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out)["error"].startswith(f"{path}: line 2: command 'fly'")


def test_manifest_paths_are_relative_to_the_manifest(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "m.csv"
    path.parent.mkdir()
    path.write_text("trial,command,frames,initial,reverse\n../t1,track,1:3,p.csv,yes\n")
    (item,) = read_manifest(path)
    assert item.name == "t1"
    assert item.trial == (tmp_path / "t1").resolve()
    assert item.options == TrackOptions(frames="1:3", reverse=True,
                                        initial=(path.parent / "p.csv").resolve())


def test_local_cluster_size_keeps_numba_threads_within_the_cores() -> None:
    assert local_cluster_size(None, tasks=10, cpus=8) == (8, 1)
    assert local_cluster_size(None, tasks=2, cpus=8) == (2, 4)
    assert local_cluster_size(3, tasks=10, cpus=8) == (3, 2)
    assert local_cluster_size(16, tasks=10, cpus=8) == (16, 1)
