import json

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.pipeline.evaluate import load_result


def test_load_result_reads_failed_status(synthetic_trial):
    result = load_result(synthetic_trial / "result")
    assert result.status[(3, "B")] == "failed"
    assert 3 not in result.poses["B"]
    assert result.scores["B"][2] == pytest.approx(1.4)


def test_evaluate_command_matches_hand_computed_errors(synthetic_trial, capsys):
    rc = main(["evaluate", str(synthetic_trial), str(synthetic_trial / "result"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    a = out["bones"]["A"]
    # hand-built error of A: 1 mm along x, 2 deg about y, every frame
    assert a["dx_mean_mm"] == pytest.approx(1.0, abs=1e-6)
    assert a["dy_mean_mm"] == pytest.approx(0.0, abs=1e-6)
    assert a["dz_mean_mm"] == pytest.approx(0.0, abs=1e-6)
    assert a["phi_mean_deg"] == pytest.approx(2.0, abs=1e-6)
    assert a["theta_mean_deg"] == pytest.approx(0.0, abs=1e-6)
    assert a["psi_mean_deg"] == pytest.approx(0.0, abs=1e-6)
    assert a["worst_mm"] == pytest.approx(1.0, abs=1e-6)
    assert a["worst_deg"] == pytest.approx(2.0, abs=1e-6)
    assert out["bones"]["B"]["translation_mean_mm"] == pytest.approx(0.0, abs=1e-6)
    # pooled over 5 frames of A (|1|, 0, 0) and 4 frames of B (0, 0, 0): 5 / 27 of a mm
    assert out["translation_mean_mm"] == pytest.approx(5.0 / 27.0, abs=1e-6)
    assert out["rotation_mean_deg"] == pytest.approx(10.0 / 27.0, abs=1e-6)
    expected_sd = np.std(np.r_[np.ones(5), np.zeros(22)], ddof=1)
    assert out["translation_sd_mm"] == pytest.approx(expected_sd, abs=1e-6)
    assert out["missing"] == 1 and out["failed"] == 1
    assert out["bones"]["B"]["missing_frames"] == [3]
    for name in ("evaluation.md", "evaluation.csv", "evaluation.json", "evaluation_frames.csv"):
        assert (synthetic_trial / "result" / name).is_file()
    md = (synthetic_trial / "result" / "evaluation.md").read_text()
    assert "| dx (mm) | 1.00 (0.00) | 0.00 (0.00) |" in md


def test_evaluate_bad_inputs(synthetic_trial, capsys, tmp_path):
    rc = main(["evaluate", str(synthetic_trial), str(tmp_path)])
    assert rc == 2
    assert "no poses.csv" in capsys.readouterr().err
    rc = main(["evaluate", str(synthetic_trial), str(synthetic_trial / "result"),
               "--unarticulated", "Z"])
    assert rc == 2
    assert "Z not among the truth bones" in capsys.readouterr().err


def test_load_result_reads_register_output(synthetic_trial, tmp_path):
    # `fluorotrack register` writes one status string per frame in frames.jsonl and the
    # per-bone status in poses.csv; evaluate must read both layouts.
    import shutil

    out = tmp_path / "register-out"
    out.mkdir()
    shutil.copy(synthetic_trial / "result" / "poses.csv", out / "poses.csv")
    lines = [json.dumps({"frame": k, "status": "unconverged" if k == 1 else "ok"})
             for k in range(4)]
    (out / "frames.jsonl").write_text("\n".join(lines) + "\n", encoding="utf-8")
    result = load_result(out)
    assert result.status[(0, "A")] == "ok"
    assert result.status[(1, "A")] == "ok"  # the row's own status wins
    assert (3, "B") not in result.status  # no row, no made-up status
