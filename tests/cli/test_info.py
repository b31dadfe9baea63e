import json
from pathlib import Path

import pytest

from fluorotrack.cli import main

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
BROKEN = sorted(p.name for p in (EXAMPLES / "broken").iterdir() if p.is_dir())

#: case -> (key named in the message, words of the problem)
EXPECTED = {
    "unknown-key": ("framerate", "unknown key"),
    "missing-mesh": ("[bones.ellipsoid] mesh", "no such file"),
    "projection-shape": ("[cameras.cam2] projection", "must be 3x4, got 2x3"),
    "one-camera": ("[cameras]", "at least two cameras"),
    "frame-counts": ("[cameras.cam2] images", "1 frame, but cam1 has 3 frames"),
    "corrupt-image": ("[cameras.cam2] images", "0002.png: cannot read image"),
    "two-calibrations": ("[cameras.cam2] projection/dlt/mayacam", "only one"),
    "mayacam-size": ("[cameras.cam2] images", "calibration states 100x100"),
}


def test_every_broken_case_is_listed():
    assert set(BROKEN) == set(EXPECTED)


def test_info_example_human(capsys):
    assert main(["info", str(EXAMPLES / "tiny-trial")]) == 0
    out, err = capsys.readouterr()
    assert out == ""
    assert "tiny" in err and "cam1" in err and "80x64" in err and "ellipsoid" in err
    assert "[bones.ellipsoid]: no frame file" in err


def test_info_example_json(capsys):
    assert (
        main(["info", str(EXAMPLES / "tiny-trial" / "trial.toml"), "--json", "--check-frames"]) == 0
    )
    out, _ = capsys.readouterr()
    summary = json.loads(out)
    assert summary["n_frames"] == 3
    assert summary["frames_checked"] == 6
    assert [c["name"] for c in summary["cameras"]] == ["cam1", "cam2"]
    cam1 = summary["cameras"][0]
    assert (cam1["width"], cam1["height"], cam1["n_frames"]) == (80, 64, 3)
    assert cam1["principal_distance_px"] == pytest.approx(400.0)
    assert cam1["source_position_mm"] == pytest.approx([0.0, -1000.0, 0.0], abs=1e-9)
    (bone,) = summary["bones"]
    assert bone["faces"] == 320 and bone["closed"] and bone["initial_pose"]
    assert bone["landmarks"] == 6 and bone["markers"] == "markers/ellipsoid.csv"
    assert summary["truth"] == "truth/poses.csv"
    assert any("frame file" in m for m in summary["missing"])


@pytest.mark.parametrize("case", BROKEN)
def test_info_broken(capsys, case):
    folder = EXAMPLES / "broken" / case
    assert main(["info", str(folder)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    key, problem = EXPECTED[case]
    assert str(folder / "trial.toml") in lines[0]
    assert key in lines[0] and problem in lines[0], lines[0]


def test_info_missing_trial(capsys, tmp_path):
    assert main(["info", str(tmp_path / "nope")]) == 2
    assert "no such trial file" in capsys.readouterr().err
