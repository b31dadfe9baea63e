import json

import numpy as np
import pytest

from fluorotrack.cli import main


def test_report_command_writes_everything(synthetic_trial, tmp_path, capsys):
    out = tmp_path / "report"
    rc = main(["report", str(synthetic_trial), str(synthetic_trial / "result"), "-o", str(out),
               "--joint", "AB=A:B", "--zero-frame", "0", "--gif", "--paper-table", "1",
               "--json"])
    assert rc == 0
    written = json.loads(capsys.readouterr().out)
    index = (out / "index.html").read_text()
    for rel in ("plots/joint_AB.png", "plots/scores.png", "plots/errors.svg",
                "overlays/overlay_0000.png", "overlays/overlays.gif", "exports/bones.c3d",
                "exports/joints.mot", "exports/A.tra", "exports/joints.csv"):
        assert (out / rel).is_file(), rel
        assert rel.replace(".svg", ".png") in index or rel in index
    assert len(written["overlays"]) == 5
    assert written["evaluation"]["bones"]["A"]["dx_mean_mm"] == pytest.approx(1.0, abs=1e-6)
    assert "<table>" in index and "src=\"overlays/overlay_0000.png\"" in index
    assert "Comparison with Ito et al. (2015), Table 1" in index
    from fluorotrack.io.c3d import read_c3d
    from fluorotrack.io.opensim import read_mot

    c3d = read_c3d(out / "exports" / "bones.c3d")
    assert "B_origin" in c3d.labels
    origin_b = c3d.as_dict()["B_origin"]
    assert np.all(np.isnan(origin_b[3]))
    mot = read_mot(out / "exports" / "joints.mot")
    assert mot.columns["AB_theta"][0] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(mot.columns["AB_phi"][3])


def test_report_rejects_unknown_joint_bones(synthetic_trial, tmp_path, capsys):
    args = ["report", str(synthetic_trial), str(synthetic_trial / "result"), "-o",
            str(tmp_path / "r")]
    assert main(args + ["--joint", "x=A:Q"]) == 2
    assert "Q is not a bone of the trial" in capsys.readouterr().err
    assert main(args + ["--joint", "bad"]) == 2  # an argparse usage error
    assert "NAME=MOVING:REFERENCE" in capsys.readouterr().err
