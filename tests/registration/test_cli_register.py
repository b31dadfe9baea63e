import json

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.meshes import write_mesh
from fluorotrack.io.poses import PoseRow, read_poses_csv, write_poses_csv
from fluorotrack.io.trial import write_trial


@pytest.fixture(scope="module")
def tiny_trial(tmp_path_factory, phantoms, lump):
    """Two frames of the phantom (the bone shifted by 1 mm in frame 1), 320 x 320 px."""
    root = tmp_path_factory.mktemp("tiny-trial")
    cams = phantoms.make_cameras(pixel=0.5)
    write_mesh(root / "meshes" / "lump.stl", lump.vertices, lump.faces)
    truth = [np.eye(4), np.eye(4)]
    truth[1][:3, 3] = [1.0, 0.0, 0.0]
    for k, tf in enumerate(truth):
        images = phantoms.render_images(cams, {"lump": lump}, {"lump": tf}, seed=k)
        for c, img in images.items():
            write_tiff16(root / "images" / c / f"{k:04d}.tif", img)
    rng = np.random.default_rng(0)
    initial = phantoms.perturb(np.eye(4), lump.centroid, rng, mm=1.5, deg=1.0)
    spec = {
        "name": "tiny",
        "cameras": {
            c: {"images": root / "images" / c, "projection": cam.P} for c, cam in cams.items()
        },
        "bones": {"lump": {"mesh": root / "meshes" / "lump.stl", "initial_pose": initial}},
        "registration": {"min_contour_px": 10.0, "steps": [1.0, 0.5]},
    }
    write_trial(root, spec)
    return root, truth, initial


def test_register_writes_poses_and_frames(tiny_trial, tmp_path, capsys):
    root, truth, _ = tiny_trial
    out = tmp_path / "out"
    rc = main(["register", str(root), "-o", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 2 and summary["seconds_per_frame"] > 0
    rows = read_poses_csv(out / "poses.csv")
    assert [(r.frame, r.bone) for r in rows] == [(0, "lump"), (1, "lump")]
    assert all(r.extra["status"] in ("ok", "unconverged") for r in rows)
    assert all(isinstance(r.extra["score"], float) for r in rows)
    lines = (out / "frames.jsonl").read_text().splitlines()
    assert [json.loads(x)["frame"] for x in lines] == [0, 1]
    for r in rows:
        err = np.linalg.norm(r.tf_world_bone[:3, 3] - truth[r.frame][:3, 3])
        assert err < 1.0  # from 1.5 mm (and 2.5 mm in frame 1, where the bone moved)


def test_register_from_initial_csv_and_frame_selection(tiny_trial, tmp_path):
    root, truth, initial = tiny_trial
    init = tmp_path / "init.csv"
    write_poses_csv(init, [PoseRow(1, "lump", truth[1])])
    out = tmp_path / "out"
    assert main(["register", str(root), "-o", str(out), "--frames", "1",
                 "--initial", str(init)]) == 0
    rows = read_poses_csv(out / "poses.csv")
    assert [r.frame for r in rows] == [1]
    assert np.linalg.norm(rows[0].tf_world_bone[:3, 3] - truth[1][:3, 3]) < 0.5


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--frames", "5"], "--frames"),
        (["--frames", "x:y"], "--frames"),
        (["--frames", "3:3"], "selects no frame"),
    ],
)
def test_register_bad_frames(tiny_trial, tmp_path, capsys, extra, needle):
    root, _, _ = tiny_trial
    rc = main(["register", str(root), "-o", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and len(err.splitlines()) == 1


def test_register_initial_missing_frame(tiny_trial, tmp_path, capsys):
    root, truth, _ = tiny_trial
    init = tmp_path / "init.csv"
    write_poses_csv(init, [PoseRow(0, "lump", truth[0])])
    rc = main(["register", str(root), "-o", str(tmp_path / "o"), "--initial", str(init)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "no pose for bone lump in frame 1" in err


def test_register_missing_trial(tmp_path, capsys):
    rc = main(["register", str(tmp_path / "nope"), "-o", str(tmp_path / "o")])
    assert rc == 2 and "nope" in capsys.readouterr().err


def test_register_gradient_mode_without_penalty(tiny_trial, tmp_path, capsys):
    root, truth, _ = tiny_trial
    out = tmp_path / "out"
    rc = main(["register", str(root), "-o", str(out), "--frames", "0:1",
               "--similarity", "gradient", "--no-penalty", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["options"]["similarity"] == "gradient"
    assert summary["options"]["use_penalty"] is False
    rows = read_poses_csv(out / "poses.csv")
    assert np.linalg.norm(rows[0].tf_world_bone[:3, 3] - truth[0][:3, 3]) < 1.0


def test_register_default_is_the_recommended_setting(tiny_trial, tmp_path, capsys):
    from fluorotrack.registration.solve import RECOMMENDED_SETTINGS

    root, _, _ = tiny_trial
    assert main(["register", str(root), "-o", str(tmp_path / "a"), "--frames", "0",
                 "--json"]) == 0
    options = json.loads(capsys.readouterr().out)["options"]
    for key, value in RECOMMENDED_SETTINGS.items():
        assert options[key] == value
    # the trial's own table still applies on top
    assert options["min_contour_px"] == 10.0
    # naming a mode gives that mode with the dataclass defaults (the paper's penalty)
    assert main(["register", str(root), "-o", str(tmp_path / "b"), "--frames", "0",
                 "--similarity", "paper", "--json"]) == 0
    options = json.loads(capsys.readouterr().out)["options"]
    assert options["similarity"] == "paper" and options["penalty_stages"] == "all"
    assert options["penalty_tolerance_mm"] == 0.0
