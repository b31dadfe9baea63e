"""``track --optimizer analytic|fd``: the run's registration uses and records the optimizer."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from fluorotrack.cli import main

HELPERS = Path(__file__).parent / "synthetic_trial.py"


@pytest.fixture(scope="module")
def trial_dir(tmp_path_factory):
    spec = importlib.util.spec_from_file_location("tracking_synthetic_trial", HELPERS)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    folder = tmp_path_factory.mktemp("optimizer-trial")
    module.write_synthetic_trial(folder, 3, registration={"steps": [1.0, 0.25]})
    return folder


def test_fd_run_records_its_optimizer(trial_dir, tmp_path):
    out = tmp_path / "fd"
    assert main(["track", str(trial_dir), "-o", str(out), "--frames", "0:2",
                 "--optimizer", "fd"]) == 0
    settings = json.loads((out / "track.json").read_text())
    assert settings["registration"]["optimizer"] == "fd"
    assert (out / "poses.csv").read_text().count("\n") == 1 + 2  # header + 2 frames


def test_analytic_is_refused_where_a_term_has_no_gradient(trial_dir, tmp_path, capsys):
    # the synthetic trial uses the paper's edge similarity (piecewise constant: no gradient)
    code = main(["track", str(trial_dir), "-o", str(tmp_path / "analytic"), "--frames", "0:2",
                 "--optimizer", "analytic"])
    assert code == 2
    err = capsys.readouterr().err
    assert "optimizer" in err and "paper" in err
