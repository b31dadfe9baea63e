import numpy as np

from fluorotrack.evaluation.errors import compute_errors
from fluorotrack.report.kinematics import relative_kinematics
from fluorotrack.report.plots import plot_errors, plot_joint, plot_scores


def test_plots_write_png_and_svg(tmp_path):
    poses_a = {k: np.eye(4) for k in (0, 1, 2, 4, 5)}
    for k, tf in poses_a.items():
        tf[:3, 3] = [k, 0, 0]
    poses_b = {k: np.eye(4) for k in range(6)}
    joint = relative_kinematics(poses_a, poses_b, np.eye(4), np.eye(4), name="j")
    files = plot_joint(joint, tmp_path / "joint", truth=joint, frame_rate=10.0)
    files += plot_scores({"A": {0: 1.0, 1: 1.2, 2: 0.5}}, {(0, "A"): "ok", (1, "A"): "low-score",
                                                           (3, "A"): "failed"}, tmp_path / "s")
    table = compute_errors({"A": poses_b}, {"A": poses_a}, {"A": np.eye(4)})
    files += plot_errors(table, tmp_path / "e")
    assert [p.suffix for p in files] == [".png", ".svg"] * 3
    for p in files:
        assert p.stat().st_size > 1000
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
