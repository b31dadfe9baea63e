import json
from pathlib import Path

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.io.autoscoper import read_tra
from fluorotrack.io.mayacam import read_mayacam
from fluorotrack.io.poses import poses_by_bone, read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.io.xmalab import read_dlt_csv, read_rigid_body_csv

TINY = Path(__file__).resolve().parents[2] / "examples" / "tiny-trial"
TRUTH = TINY / "truth" / "poses.csv"


def run(capsys, *argv):
    code = main(["convert", *map(str, argv), "--json"])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if code == 0 else None), err


def truth():
    return poses_by_bone(read_poses_csv(TRUTH))["ellipsoid"]


def test_poses_tra_xmalab_round_trip(capsys, tmp_path):
    code, summary, _ = run(capsys, TRUTH, tmp_path / "e.tra")
    assert code == 0 and summary["from"] == "poses" and summary["to"] == "tra"
    tfs = read_tra(tmp_path / "e.tra")
    assert tfs.shape == (3, 4, 4)
    for k, tf in truth().items():
        np.testing.assert_array_equal(tfs[k], tf)
    code, summary, _ = run(
        capsys,
        tmp_path / "e.tra",
        tmp_path / "rb.csv",
        "--to",
        "xmalab-rb",
        "--bone",
        "ellipsoid",
        "--frame-column",
    )
    assert code == 0 and summary["bones"] == {"ellipsoid": 3}
    bodies = read_rigid_body_csv(tmp_path / "rb.csv")
    np.testing.assert_array_equal(bodies["ellipsoid"][2], truth()[2])
    code, summary, _ = run(capsys, tmp_path / "rb.csv", tmp_path / "back.csv", "--to", "poses")
    assert code == 0 and summary["from"] == "xmalab-rb"
    back = poses_by_bone(read_poses_csv(tmp_path / "back.csv"))["ellipsoid"]
    for k, tf in truth().items():
        np.testing.assert_array_equal(back[k], tf)


def test_tra_column_order_padding_and_pattern(capsys, tmp_path):
    code, summary, _ = run(
        capsys, TRUTH, tmp_path / "{bone}.tra", "--order", "column", "--n-frames", "5"
    )
    assert code == 0 and summary["outputs"] == [str(tmp_path / "ellipsoid.tra")]
    tfs = read_tra(tmp_path / "ellipsoid.tra", order="column")
    assert tfs.shape == (5, 4, 4) and np.all(np.isnan(tfs[3:]))
    # untracked frames give no row when converted back
    code, _, _ = run(
        capsys, tmp_path / "ellipsoid.tra", tmp_path / "p.csv", "--to", "poses", "--order", "column"
    )
    assert code == 0
    assert sorted(poses_by_bone(read_poses_csv(tmp_path / "p.csv"))["ellipsoid"]) == [0, 1, 2]


def test_camera_round_trips(capsys, tmp_path):
    trial = load_trial(TINY)
    pts = np.random.default_rng(0).normal(0, 20, (8, 3))
    code, summary, _ = run(capsys, TINY / "trial.toml", tmp_path / "cams.toml")
    assert code == 0 and summary["cameras"] == ["cam1", "cam2"]
    code, _, _ = run(capsys, tmp_path / "cams.toml", tmp_path / "dlt.csv")
    assert code == 0
    for P, cam in zip(read_dlt_csv(tmp_path / "dlt.csv", 64), trial.cameras.values(), strict=True):
        np.testing.assert_allclose(P / P[2, 3], cam.P / cam.P[2, 3], rtol=1e-12)
    code, _, _ = run(
        capsys, tmp_path / "dlt.csv", tmp_path / "from-dlt.toml", "--image-size", "80x64"
    )
    assert code == 0
    code, summary, _ = run(capsys, tmp_path / "from-dlt.toml", tmp_path / "mc_{camera}.txt")
    assert code == 0 and len(summary["outputs"]) == 2
    for name, cam in trial.cameras.items():
        back = read_mayacam(tmp_path / f"mc_{name}.txt", name)
        assert (back.width, back.height) == (80, 64)
        np.testing.assert_allclose(back.project(pts), cam.project(pts), atol=1e-8)
    code, summary, _ = run(
        capsys,
        tmp_path / "mc_cam1.txt",
        tmp_path / "mc_cam2.txt",
        tmp_path / "again.toml",
        "--camera",
        "c1",
        "--camera",
        "c2",
    )
    assert code == 0 and summary["cameras"] == ["c1", "c2"]
    code, _, _ = run(
        capsys,
        tmp_path / "again.toml",
        tmp_path / "one.txt",
        "--camera",
        "c2",
        "--mayacam-version",
        "1",
    )
    assert code == 0
    back = read_mayacam(tmp_path / "one.txt", "c2")
    np.testing.assert_allclose(back.project(pts), trial.cameras["cam2"].project(pts), atol=1e-8)


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["{tiny}/truth/poses.csv", "x.csv"], "give --to poses or --to xmalab-rb"),
        (["{tiny}/trial.toml", "x.tra"], "cannot convert cameras-toml"),
        (["{tiny}/trial.toml", "x.txt"], "2 cameras to write"),
        (["{tiny}/truth/poses.csv", "x.tra", "--bone", "femur"], "no bone femur"),
        (["{tmp}/dlt.csv", "x.toml"], "give --image-size"),
        (["{tmp}/none.tra", "x.csv", "--to", "poses"], "no such .tra file"),
        (["{tiny}/trial.toml", "x.toml", "--image-size", "80by64"], "expected WxH"),
    ],
)
def test_convert_errors(capsys, tmp_path, argv, fragment):
    (tmp_path / "dlt.csv").write_text("1,2\n" * 11)
    argv = [a.format(tiny=TINY, tmp=tmp_path) for a in argv]
    argv[1] = str(tmp_path / argv[1])
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and fragment in err, err


def test_trapezoid_is_kept_in_toml_and_noted_elsewhere(capsys, tmp_path):
    P = load_trial(TINY).cameras["cam1"].P.tolist()
    H = [[1.0, 0.01, -2.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]
    (tmp_path / "c.toml").write_text(
        f"[cameras.a]\nprojection = {P}\ntrapezoid = {H}\nwidth = 80\nheight = 64\n"
    )
    code, summary, _ = run(capsys, tmp_path / "c.toml", tmp_path / "d.toml")
    assert code == 0 and "notes" not in summary
    assert "trapezoid" in (tmp_path / "d.toml").read_text()
    code, summary, _ = run(capsys, tmp_path / "c.toml", tmp_path / "dlt.csv")
    assert code == 0 and "trapezoid not stored in xmalab-dlt" in summary["notes"][0]
