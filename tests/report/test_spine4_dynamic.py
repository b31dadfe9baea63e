"""Evaluation and report on a simulated spine4-dynamic trial (real CT, 4 vertebrae)."""

import json

import numpy as np
import pytest

from fluorotrack.cli import main
from fluorotrack.geometry.transforms import rotation_from_rotvec
from fluorotrack.io.poses import PoseRow, poses_by_bone, read_poses_csv, write_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.report.plots import bone_colour

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dynamic(simulated_trial, tmp_path_factory):
    """The trial and a "result": truth with a seeded error applied in each anatomical frame."""
    folder = simulated_trial("spine4-dynamic", frames=6, markers=True, calibration=False)
    trial = load_trial(folder)
    bones = trial.load_bones()
    rng = np.random.default_rng(8)
    rows, applied = [], []
    for r in read_poses_csv(trial.truth):
        anat = bones[r.bone].tf_model_anat
        err = np.eye(4)
        err[:3, :3] = rotation_from_rotvec(np.radians(rng.normal(0.0, 0.3, 3)))
        err[:3, 3] = rng.normal(0.0, 0.3, 3)
        tf = r.tf_world_bone @ anat @ err @ np.linalg.inv(anat)
        rows.append(PoseRow(r.frame, r.bone, tf, {"score": 1.3, "status": "ok"}))
        applied.append(err[:3, 3])
    result = tmp_path_factory.mktemp("result")
    write_poses_csv(result / "poses.csv", rows, extra_columns=("score", "status"))
    return folder, trial, result, np.array(applied)


def test_evaluate_against_truth_file_and_markers(dynamic, capsys):
    folder, trial, result, applied = dynamic
    assert main(["evaluate", str(folder), str(result), "--json"]) == 0
    by_file = json.loads(capsys.readouterr().out)
    # the translation error is the applied offset itself (it is expressed in the true frame)
    assert by_file["translation_mean_mm"] == pytest.approx(np.abs(applied).mean(), abs=1e-6)
    assert by_file["missing"] == 0 and by_file["n"] == 24
    assert main(["evaluate", str(folder), str(result), "--markers", "--json"]) == 0
    by_markers = json.loads(capsys.readouterr().out)
    fit = by_markers["marker_fit"]
    assert fit["residual_rms_mm"] < 0.3  # 1.5 mm beads are 1.6 px wide at binning 8
    assert by_markers["n"] >= 20  # nearly every bone-frame has a marker fit
    # marker truth agrees with the simulator's truth to well under the errors measured
    assert by_markers["translation_mean_mm"] == pytest.approx(
        by_file["translation_mean_mm"], abs=0.1
    )
    assert by_markers["rotation_mean_deg"] == pytest.approx(by_file["rotation_mean_deg"], abs=0.1)


def test_report_overlays_on_the_vertebrae(dynamic, tmp_path, capsys):
    import cv2

    folder, trial, result, _ = dynamic
    out = tmp_path / "report"
    assert main(["report", str(folder), str(result), "-o", str(out), "--zero-frame", "0",
                 "--joint", "L1L2=L1:L2", "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert len(written["overlays"]) == 6
    for rel in ("index.html", "plots/joint_L1L2.png", "plots/errors.png", "plots/scores.svg",
                "exports/bones.c3d", "exports/joints.mot", "exports/L1.tra"):
        assert (out / rel).is_file(), rel
    rgb = cv2.cvtColor(cv2.imread(str(out / "overlays" / "overlay_0000.png")), cv2.COLOR_BGR2RGB)
    truth = poses_by_bone(read_poses_csv(trial.truth))
    bones = trial.load_bones()
    offset = 0
    for cam_name, cam in trial.cameras.items():
        for i, name in enumerate(trial.bones):
            colour = np.array([int(bone_colour(i)[k : k + 2], 16) for k in (1, 3, 5)])
            hit = np.all(np.abs(rgb[:, offset : offset + cam.width].astype(int) - colour) < 40,
                         axis=2)
            hit[:25] = False  # titles
            v, u = np.nonzero(hit)
            assert len(u) > 50, (cam_name, name)
            uv = cam.project(bones[name].vertices @ truth[name][0][:3, :3].T
                             + truth[name][0][:3, 3])
            # the bone's contour pixels lie on its projection (bar its name label and where
            # other bones' lines blend into its colour)
            inside = ((u >= uv[:, 0].min() - 6) & (u <= uv[:, 0].max() + 6)
                      & (v >= uv[:, 1].min() - 6) & (v <= uv[:, 1].max() + 6))
            assert inside.mean() > 0.8, (cam_name, name, inside.mean())
        offset += cam.width + 4
