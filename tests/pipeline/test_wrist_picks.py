"""The wrist sample's picks.csv (examples/autoscoper-wrist) gives every first pose of the README."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fluorotrack.io.meshes import read_mesh
from fluorotrack.io.picks import read_picks_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.pipeline.autoscoper_import import AutoscoperImportOptions, import_autoscoper
from fluorotrack.pipeline.initialize import picked_poses

ROOT = Path(__file__).resolve().parents[2]
WRIST = ROOT / ".." / "shared" / "data" / "autoscoper-wrist"
PICKS = ROOT / "examples" / "autoscoper-wrist" / "picks.csv"


@pytest.mark.skipif(
    not WRIST.is_dir(), reason=f"real Autoscoper wrist sample not present at {WRIST.resolve()}"
)
def test_wrist_picks_place_both_bones_in_every_frame(tmp_path):
    result = import_autoscoper(WRIST / "wrist.cfg", tmp_path / "wrist",
                               AutoscoperImportOptions(volumes=("rad", "uln")))
    trial = load_trial(result.trial)
    poses = picked_poses(trial, PICKS)
    assert sorted(poses) == [0, 1, 2]
    assert all(sorted(p) == ["rad", "uln"] for p in poses.values())
    for pick in read_picks_csv(PICKS):
        vertices, _ = read_mesh(trial.bones[pick.bone].mesh)
        gap = np.linalg.norm(vertices - pick.model_point, axis=1).min()
        if pick.landmark == "tip":  # a vertex of the mesh
            assert gap < 1e-3
        else:  # on the shaft's axis, inside the bone
            assert 2.0 < gap < 10.0
        # each landmark's picked pixel is where its first pose projects it, to 12 px
        # (a regression guard: today's worst is the radius tip's rigid-fit residual)
        tf = poses[pick.frame][pick.bone]
        world = tf[:3, :3] @ pick.model_point + tf[:3, 3]
        uv = trial.cameras[pick.camera].project(world[None])[0]
        assert np.linalg.norm(uv - pick.uv) < 12.0
