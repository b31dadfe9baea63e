"""``fluorotrack init`` and ``register`` without an initial pose, on a ray-cast phantom trial."""

import json
import shutil

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.meshes import write_mesh
from fluorotrack.io.picks import Pick, write_picks_csv
from fluorotrack.io.poses import read_poses_csv
from fluorotrack.io.trial import write_trial


def _error_mm(tf, truth, centre):
    return float(np.linalg.norm((tf[:3, :3] - truth[:3, :3]) @ centre + tf[:3, 3] - truth[:3, 3]))


@pytest.fixture(scope="module")
def unposed_trial(tmp_path_factory, phantoms, lump):
    """One log-converted frame of the phantom moved 8 mm / 12 deg, no initial_pose."""
    root = tmp_path_factory.mktemp("unposed-trial")
    cams = phantoms.make_cameras()
    write_mesh(root / "meshes" / "lump.stl", lump.vertices, lump.faces)
    truth = params_to_transform(np.array([5.0, -4.0, 5.0, 0.1, 0.15, -0.1]), lump.centroid)
    images = phantoms.render_images(cams, {"lump": lump}, {"lump": truth}, seed=2)
    for c, img in images.items():
        log = np.clip(60000 - 15000 * -np.log(np.maximum(img, 1) / 50000.0), 0, 65535)
        write_tiff16(root / "images" / c / "0000.tif", log.astype(np.uint16))
    spec = {
        "name": "unposed",
        "cameras": {c: {"images": root / "images" / c, "projection": cam.P}
                    for c, cam in cams.items()},
        "bones": {"lump": {"mesh": root / "meshes" / "lump.stl"}},
        "init": {"orientation_deg": 30.0, "rotation_samples": 3000, "candidates": 4},
    }
    write_trial(root, spec)
    return root, truth, cams


def test_init_writes_poses_for_initial_and_overlays(unposed_trial, lump, tmp_path, capsys):
    root, truth, _ = unposed_trial
    out = tmp_path / "init"
    assert main(["init", str(root), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"]["0"]["method"] == "search"
    rows = read_poses_csv(out / "poses.csv")
    assert [(r.frame, r.bone) for r in rows] == [(0, "lump")]
    assert {"score", "confidence", "status", "method"} <= set(rows[0].extra)
    assert 0.0 <= rows[0].extra["confidence"] <= 1.0
    assert _error_mm(rows[0].tf_world_bone, truth, lump.centroid) < 0.3
    assert (out / "overlays" / "overlay_0000.png").stat().st_size > 1000
    search = json.loads((out / "frames.jsonl").read_text().splitlines()[0])["search"]
    # the cone's share of 3000 samples and the local orientations, of which 4 are kept
    assert search["candidates_kept"] == 4
    assert search["orientations_scanned"] > 50
    # register accepts the file as --initial
    assert main(["register", str(root), "-o", str(tmp_path / "reg"), "--initial",
                 str(out / "poses.csv")]) == 0
    reg = read_poses_csv(tmp_path / "reg" / "poses.csv")
    assert _error_mm(reg[0].tf_world_bone, truth, lump.centroid) < 0.3


def test_register_finds_a_bone_without_initial_pose(unposed_trial, lump, tmp_path, capsys):
    root, truth, _ = unposed_trial
    assert main(["register", str(root), "-o", str(tmp_path / "reg")]) == 0
    assert "no initial_pose: searching" in capsys.readouterr().err
    rows = read_poses_csv(tmp_path / "reg" / "poses.csv")
    assert _error_mm(rows[0].tf_world_bone, truth, lump.centroid) < 0.3


def _write_picks(path, lump, truth, cams, rows):
    picks = []
    for i in rows:
        point = lump.vertices[i]
        world = truth[:3, :3] @ point + truth[:3, 3]
        for c, cam in cams.items():
            picks.append(Pick(0, "lump", f"v{i}", point, c, cam.project(world[None])[0]))
    return write_picks_csv(path, picks)


def test_init_from_picks(unposed_trial, lump, tmp_path, capsys):
    root, truth, cams = unposed_trial
    picks = _write_picks(tmp_path / "picks.csv", lump, truth, cams, [3, 200, 400, 600])
    out = tmp_path / "init"
    assert main(["init", str(root), "-o", str(out), "--picks", str(picks),
                 "--no-overlays"]) == 0
    rows = read_poses_csv(out / "poses.csv")
    assert rows[0].extra["method"] == "picks"
    assert _error_mm(rows[0].tf_world_bone, truth, lump.centroid) < 0.3
    assert not (out / "overlays").exists()


def test_init_with_two_picks_is_a_one_line_error(unposed_trial, lump, tmp_path, capsys):
    root, truth, cams = unposed_trial
    picks = _write_picks(tmp_path / "picks.csv", lump, truth, cams, [3, 200])
    rc = main(["init", str(root), "-o", str(tmp_path / "o"), "--picks", str(picks)])
    errors = [x for x in capsys.readouterr().err.splitlines() if "error" in x]
    assert rc == 2 and len(errors) == 1
    assert "picks.csv: bone lump frame 0: 2 landmarks seen in two views, a pose needs 3" in (
        errors[0])


def _with_tries(root, tmp_path, line):
    trial = tmp_path / "trial"
    shutil.copytree(root, trial)
    toml = trial / "trial.toml"
    text = toml.read_text(encoding="utf-8")
    assert "[init]\n" in text
    toml.write_text(text.replace("[init]\n", f"[init]\n{line}\n", 1), encoding="utf-8")
    return trial


@pytest.mark.parametrize(("line", "message"), [
    ("tries = {drr_scan = 300}", "tries: {'drr_scan': 300} is not a list of tables"),
    ("tries = [{}]", "tries[0]: an empty table repeats the [init] settings"),
    ("tries = [{drr_scn = 300}]", "tries[0]: key(s) drr_scn cannot be tried"),
    ("tries = [{arrangement = 'meshes'}]", "tries[0]: key(s) arrangement cannot be tried"),
    ("tries = [{mask_mm = 4.0}, {drr_scan = -1}]", "tries[1]: drr_scan: must be 0 or more"),
    ("tries = [{limb_tube = 'wide'}]", "tries[0]: limb_tube: 'wide' is not a positive number"),
])
def test_init_with_bad_tries_is_a_one_line_error(unposed_trial, tmp_path, capsys, line,
                                                 message):
    trial = _with_tries(unposed_trial[0], tmp_path, line)
    rc = main(["init", str(trial), "-o", str(tmp_path / "o")])
    errors = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert rc == 2 and len(errors) == 1, errors
    assert str(trial / "trial.toml") in errors[0] and message in errors[0]


def test_init_records_every_try_in_frames_jsonl(unposed_trial, lump, tmp_path, capsys):
    root, truth, _ = unposed_trial
    trial = _with_tries(root, tmp_path, "tries = [{orientation_deg = 10.0, candidates = 2}]")
    out = tmp_path / "init"
    assert main(["init", str(trial), "-o", str(out), "--no-overlays"]) == 0
    line = json.loads((out / "frames.jsonl").read_text().splitlines()[0])
    tries = line["search"]["tries"]
    assert [t["settings"] for t in tries] == [{}, {"orientation_deg": 10.0, "candidates": 2}]
    assert [t["search"]["candidates_kept"] for t in tries] == [4, 2]
    best = max(range(2), key=lambda i: tries[i]["scores"]["lump"])
    assert line["search"]["chosen"] == {"lump": best} and tries[best]["chosen"] == ["lump"]
    assert line["scores"]["lump"] == tries[best]["scores"]["lump"]
    rows = read_poses_csv(out / "poses.csv")
    assert _error_mm(rows[0].tf_world_bone, truth, lump.centroid) < 0.3
