import json
import tomllib

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.io.mayacam import read_mayacam
from fluorotrack.io.meshes import write_mesh
from fluorotrack.io.trial import load_trial
from fluorotrack.io.xmalab import read_dlt_csv


def test_calibrate_writes_everything_and_json(calib_folder, tmp_path, capsys, synth):
    out = tmp_path / "out"
    rc = main(["calibrate", str(calib_folder), "-o", str(out), "--json", "--holdout-folds", "3"])
    assert rc == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert set(summary["cameras"]) == {"cam1", "cam2"}
    for cam in summary["cameras"].values():
        assert np.asarray(cam["projection"]).shape == (3, 4)
        assert cam["reprojection_rms_px"] < 0.1
    assert summary["bead_error_mean_mm"] < 0.02
    assert summary["bead_error_sd_mm"] > 0
    assert summary["holdout"]["folds"] == 3
    assert "calibration error" in captured.err

    # cameras.toml: a [cameras.*] block that a trial accepts as is (plus images).
    block = (out / "cameras.toml").read_text()
    doc = tomllib.loads(block)
    for name, cam in summary["cameras"].items():
        np.testing.assert_allclose(doc["cameras"][name]["projection"], cam["projection"])
        assert "trapezoid" not in doc["cameras"][name]
    trial = tmp_path / "trial"
    trial.mkdir()
    write_mesh(trial / "bone.stl", np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10.0]]),
               np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    text = block
    for name in doc["cameras"]:
        text = text.replace(f"[cameras.{name}]\n",
                            f"[cameras.{name}]\nimages = \"{calib_folder}/images/{name}\"\n")
    (trial / "trial.toml").write_text(
        'format = "fluorotrack-trial/1"\nname = "t"\n' + text
        + '\n[bones.b]\nmesh = "bone.stl"\n'
    )
    loaded = load_trial(trial)
    for name, cam in summary["cameras"].items():
        np.testing.assert_allclose(loaded.cameras[name].P, np.asarray(cam["projection"]))

    # XMALab DLT and MayaCam 2.0 of the raw images.
    heights = [summary["cameras"][n]["height"] for n in ("cam1", "cam2")]
    dlt = read_dlt_csv(out / "dlt.csv", heights)
    world = np.random.default_rng(0).uniform(-50, 50, (20, 3))
    for P, name in zip(dlt, ("cam1", "cam2"), strict=True):
        raw = np.asarray(summary["cameras"][name]["projection_raw"])
        maya = read_mayacam(out / "mayacam" / f"{name}.txt", name)
        for other in (P, maya.P):
            a = other @ np.c_[world, np.ones(20)].T
            b = raw @ np.c_[world, np.ones(20)].T
            np.testing.assert_allclose(a[:2] / a[2], b[:2] / b[2], atol=1e-3)

    # Report and one overlay per image.
    report = json.loads((out / "report.json").read_text())
    assert report["bead_error_mean_mm"] == summary["bead_error_mean_mm"]
    md = (out / "report.md").read_text()
    assert "Calibration error" in md and "cam1" in md
    pngs = sorted(p.relative_to(out).as_posix() for p in out.glob("overlays/*/*.png"))
    assert pngs == sorted(f"overlays/{c}/{p[0]}.png" for c in ("cam1", "cam2")
                          for p in synth.PLACEMENTS)


def test_tilted_folder_writes_trapezoid(tilted_folder, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["calibrate", str(tilted_folder), "-o", str(out), "--json", "--no-overlays",
                 "--holdout-folds", "0", "--cam", "cam1"]) == 0
    summary = json.loads(capsys.readouterr().out)
    doc = tomllib.loads((out / "cameras.toml").read_text())
    assert list(doc["cameras"]) == ["cam1"]
    assert np.asarray(doc["cameras"]["cam1"]["trapezoid"]).shape == (3, 3)
    assert summary["cameras"]["cam1"]["tilt_deg"] == pytest.approx(4.0, abs=0.3)
    assert not (out / "overlays").exists()


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["--object", "bar"], "NAME=CSV"),
        (["--holdout-folds", "1"], "--holdout-folds"),
        (["--bead-radius-px", "5", "2"], "--bead-radius-px"),
        (["--cam", "cam7"], "camera 'cam7'"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(calib_folder, tmp_path, capsys, args, text):
    rc = main(["calibrate", str(calib_folder), "-o", str(tmp_path / "o"), *args])
    assert rc == 2  # argparse usage errors too (``--object bar``)
    err = capsys.readouterr().err
    assert text in err


def test_missing_folder(tmp_path, capsys):
    assert main(["calibrate", str(tmp_path / "nope"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fluorotrack calibrate: error:") and "no calibration.toml" in err
    assert "\n" not in err
