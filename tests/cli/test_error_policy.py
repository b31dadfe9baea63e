"""The command line's error policy: exit 2 and one line for expected failures, 1 for bugs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import fluorotrack.cli.info as info_command
from fluorotrack.cli import describe_failure, main
from fluorotrack.errors import InputError

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"


def _fails_with(monkeypatch: pytest.MonkeyPatch, exc: BaseException) -> None:
    def run(args: object) -> int:
        raise exc

    monkeypatch.setattr(info_command, "run", run)


def test_input_error_exits_2_with_json_error_object(monkeypatch, capsys):
    _fails_with(monkeypatch, InputError("trial.toml: [bones] is empty"))
    assert main(["info", str(EXAMPLE), "--json"]) == 2
    out, err = capsys.readouterr()
    assert err == "fluorotrack info: error: trial.toml: [bones] is empty\n"
    assert json.loads(out) == {"error": "trial.toml: [bones] is empty", "file": "trial.toml"}


def test_input_error_with_explicit_file(monkeypatch, capsys):
    _fails_with(monkeypatch, InputError("frame 3: image sizes differ", file="/x/cam1"))
    assert main(["info", str(EXAMPLE), "--json"]) == 2
    assert json.loads(capsys.readouterr().out)["file"] == "/x/cam1"


def test_os_error_names_the_file_and_the_cause(monkeypatch, capsys):
    _fails_with(monkeypatch, PermissionError(13, "Permission denied", "/ro/out/poses.csv"))
    assert main(["info", str(EXAMPLE), "--json"]) == 2
    out, err = capsys.readouterr()
    assert err == "fluorotrack info: error: /ro/out/poses.csv: Permission denied\n"
    assert json.loads(out) == {"error": "/ro/out/poses.csv: Permission denied",
                               "file": "/ro/out/poses.csv"}


def test_keyboard_interrupt_exits_2_and_says_so(monkeypatch, capsys):
    _fails_with(monkeypatch, KeyboardInterrupt())
    assert main(["info", str(EXAMPLE), "--json"]) == 2
    out, err = capsys.readouterr()
    assert "interrupted" in err
    assert json.loads(out)["interrupted"] is True


def test_unexpected_exception_exits_1_and_points_to_debug(monkeypatch, capsys):
    _fails_with(monkeypatch, AttributeError("'NoneType' object has no attribute 'x'"))
    assert main(["info", str(EXAMPLE), "--json"]) == 1
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and "AttributeError" in err and "--debug" in err
    assert "Traceback" not in err
    assert json.loads(out)["bug"] is True


def test_debug_shows_the_traceback(monkeypatch):
    _fails_with(monkeypatch, AttributeError("boom"))
    with pytest.raises(AttributeError, match="boom"):
        main(["info", str(EXAMPLE), "--debug"])


def test_message_is_one_line(monkeypatch, capsys):
    _fails_with(monkeypatch, InputError("a.csv: line 3\nhas two\n lines"))
    assert main(["info", str(EXAMPLE)]) == 2
    assert capsys.readouterr().err == "fluorotrack info: error: a.csv: line 3 has two lines\n"


@pytest.mark.parametrize(
    ("exc", "message", "file"),
    [
        (FileExistsError(17, "File exists", "out"), "out: File exists", "out"),
        (OSError(28, "No space left on device"), "No space left on device", None),
        (InputError("--frames: 5:3 is empty"), "--frames: 5:3 is empty", None),
        (InputError("P: cannot be decomposed"), "P: cannot be decomposed", None),
        (InputError("meshes/a.stl: not an STL"), "meshes/a.stl: not an STL", "meshes/a.stl"),
    ],
)
def test_describe_failure(exc, message, file):
    assert describe_failure(exc) == (message, file)


def test_sigterm_exits_2_with_interrupted(tmp_path):
    code = ("import sys, time; import fluorotrack.cli.info as m; from fluorotrack.cli import main\n"
            "def run(args):\n    print('ready', file=sys.stderr, flush=True); time.sleep(60)\n"
            "m.run = run\nsys.exit(main(['info', sys.argv[1], '--json']))\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(EXAMPLE)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stderr.readline().strip() == "ready"
    time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2, err
    assert "interrupted by SIGTERM" in err
    assert json.loads(out)["interrupted"] is True


def test_usage_error_exits_2_and_answers_json(capsys):
    assert main(["track", str(EXAMPLE), "--json"]) == 2
    out, err = capsys.readouterr()
    assert "fluorotrack track: error: the following arguments are required: -o/--output" in err
    assert json.loads(out) == {"error": "the following arguments are required: -o/--output",
                               "file": None}
