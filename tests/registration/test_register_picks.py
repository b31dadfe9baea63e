"""``fluorotrack register --picks``: starting poses from landmarks picked in two views."""

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.geometry.transforms import compose, params_to_transform
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.meshes import write_mesh
from fluorotrack.io.picks import Pick, write_picks_csv
from fluorotrack.io.poses import PoseRow, read_poses_csv, write_poses_csv
from fluorotrack.io.trial import load_trial, write_trial
from fluorotrack.pipeline.initialize import default_registrar
from fluorotrack.pipeline.register import initial_poses
from fluorotrack.registration.axis_scan import about_axis, long_axis, scan_long_axis


def _error_mm(tf, truth, centre):
    return float(np.linalg.norm((tf[:3, :3] - truth[:3, :3]) @ centre + tf[:3, 3] - truth[:3, 3]))


@pytest.fixture(scope="module")
def moved_trial(tmp_path_factory, phantoms, lump):
    """One log-converted frame of the phantom moved 8 mm / 12 deg, no initial_pose."""
    root = tmp_path_factory.mktemp("picks-trial")
    cams = phantoms.make_cameras()
    write_mesh(root / "meshes" / "lump.stl", lump.vertices, lump.faces)
    truth = params_to_transform(np.array([5.0, -4.0, 5.0, 0.1, 0.15, -0.1]), lump.centroid)
    images = phantoms.render_images(cams, {"lump": lump}, {"lump": truth}, seed=2)
    for c, img in images.items():
        log = np.clip(60000 - 15000 * -np.log(np.maximum(img, 1) / 50000.0), 0, 65535)
        write_tiff16(root / "images" / c / "0000.tif", log.astype(np.uint16))
    spec = {
        "name": "picks",
        "cameras": {c: {"images": root / "images" / c, "projection": cam.P}
                    for c, cam in cams.items()},
        "bones": {"lump": {"mesh": root / "meshes" / "lump.stl"}},
    }
    write_trial(root, spec)
    return root, truth, cams


def _write_picks(path, lump, truth, cams, rows, *, jitter_px=0.0, seed=0):
    rng = np.random.default_rng(seed)
    picks = []
    for i in rows:
        point = lump.vertices[i]
        world = truth[:3, :3] @ point + truth[:3, 3]
        for c, cam in cams.items():
            uv = cam.project(world[None])[0] + rng.normal(0.0, jitter_px, 2)
            picks.append(Pick(0, "lump", f"v{i}", point, c, uv))
    return write_picks_csv(path, picks)


def test_register_starts_from_the_picks(moved_trial, lump, tmp_path):
    root, truth, cams = moved_trial
    # picked by hand to a few pixels: the start is off, the registration does the rest
    picks = _write_picks(tmp_path / "picks.csv", lump, truth, cams, [3, 200, 400, 600],
                         jitter_px=4.0)
    start = initial_poses(load_trial(root), [0], None, picks=picks)[0]["lump"]
    assert 0.1 < _error_mm(start, truth, lump.centroid) < 5.0
    assert main(["register", str(root), "-o", str(tmp_path / "reg"), "--picks",
                 str(picks)]) == 0
    rows = read_poses_csv(tmp_path / "reg" / "poses.csv")
    assert [(r.frame, r.bone) for r in rows] == [(0, "lump")]
    assert _error_mm(rows[0].tf_world_bone, truth, lump.centroid) < 0.3


def test_picks_take_precedence_over_initial_rows(moved_trial, lump, tmp_path):
    root, truth, cams = moved_trial
    picks = _write_picks(tmp_path / "picks.csv", lump, truth, cams, [3, 200, 400])
    far = compose(params_to_transform(np.array([30.0, 0, 0, 0, 0, 0]), lump.centroid), truth)
    initial = tmp_path / "initial.csv"
    write_poses_csv(initial, [PoseRow(0, "lump", far)])
    start = initial_poses(load_trial(root), [0], initial, picks=picks)[0]["lump"]
    assert _error_mm(start, truth, lump.centroid) < 1e-6
    assert _error_mm(initial_poses(load_trial(root), [0], initial)[0]["lump"], truth,
                     lump.centroid) > 29.0


def test_register_picks_of_an_unknown_bone_is_a_one_line_error(moved_trial, lump, tmp_path,
                                                               capsys):
    root, truth, cams = moved_trial
    picks = tmp_path / "picks.csv"
    write_picks_csv(picks, [Pick(0, "ulna", "tip", np.zeros(3), c, np.array([10.0, 20.0]))
                            for c in cams])
    rc = main(["register", str(root), "-o", str(tmp_path / "reg"), "--picks", str(picks)])
    errors = [x for x in capsys.readouterr().err.splitlines() if "error" in x]
    assert rc == 2 and len(errors) == 1
    assert "picks.csv: bone(s) ulna are not in" in errors[0]


def test_axis_scan_turns_a_picked_bone_back_about_its_long_axis(moved_trial, lump):
    root, truth, _ = moved_trial
    trial = load_trial(root)
    registrar = default_registrar(trial)
    prepared = registrar.prepare(trial.read_frame(0), frame=0)
    centre, axis = long_axis(lump.vertices)
    assert abs(abs(axis @ np.linalg.svd(lump.vertices - centre)[2][0]) - 1) < 1e-9
    start = about_axis(truth, centre, axis, 30.0, 4.0)
    starts, chosen = scan_long_axis(registrar, prepared, {"lump": start}, ["lump"])
    assert (chosen["lump"].roll_deg, chosen["lump"].shift_mm) == (-30.0, -4.0)
    assert chosen["lump"].score > chosen["lump"].start_score
    assert _error_mm(starts["lump"], truth, lump.centroid) < 1e-6
    # a start that scores best is kept
    kept, chosen = scan_long_axis(registrar, prepared, {"lump": truth}, ["lump"])
    assert (chosen["lump"].roll_deg, chosen["lump"].shift_mm) == (0.0, 0.0)
    assert np.array_equal(kept["lump"], truth)
