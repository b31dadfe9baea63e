"""``fluorotrack view``: serves the page on loopback, stops on Ctrl+C, bad input exits 2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from fluorotrack.cli import main

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def test_view_is_listed_and_documents_its_host(capsys):
    with pytest.raises(SystemExit):
        main(["view", "--help"])
    text = capsys.readouterr().out
    assert "--host" in text and "127.0.0.1" in text and "--port" in text


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fluorotrack view: error:" in err[0]
    assert main(["view", "examples/tiny-trial", "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


def test_view_serves_the_trial_on_loopback_until_interrupted(simulated_trial, tmp_path):
    trial = simulated_trial("spine4-dynamic", frames=6, markers=True, calibration=False)
    env = dict(os.environ, PYTHONWARNINGS="error")
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from fluorotrack.cli import main; sys.exit(main())",
         "view", str(trial), str(tmp_path / "res"),
         "--port", "0", "--json"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()
        doc = json.loads(line)
        assert doc["url"].startswith("http://127.0.0.1:")
        with urllib.request.urlopen(doc["url"] + "api/meta", timeout=30) as resp:
            meta = json.loads(resp.read())
        assert meta["n_frames"] == 6 and meta["result"] == str(tmp_path / "res" / "poses.csv")
        with urllib.request.urlopen(doc["url"], timeout=30) as resp:
            assert b"viewer.js" in resp.read()
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-2000:]
