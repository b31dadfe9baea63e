"""Check registered poses of the wrist sample against the metal beads in its bones.

No truth comes with the sample, but each bone carries beads that both views show: from one
frame to another a bone and its beads move together, so the beads' rigid motion (their
triangulated positions fitted to each other, ``beads.json``) is the bone's true motion to
about 0.1-0.3 mm, whatever its pose. For every bone and pair of frames this prints how far
the motion the poses imply is from the beads' (at the bone's mesh centroid, mm, and as an
angle, deg). Each pose may still be off by a common amount: the check sees the frames'
disagreement, not an error shared by all.

``.venv/bin/python examples/autoscoper-wrist/bead_check.py wrist wrist/registered/poses.csv``
"""

from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path

import numpy as np

from fluorotrack.geometry.rigid_fit import fit_rigid
from fluorotrack.geometry.triangulation import triangulate
from fluorotrack.io.meshes import read_mesh
from fluorotrack.io.poses import poses_by_bone, read_poses_csv
from fluorotrack.io.trial import load_trial

HERE = Path(__file__).resolve().parent


def bead_positions(trial, beads: dict) -> dict[str, dict[int, np.ndarray]]:
    """Return ``{bone: {frame: (n, 3)}}`` world positions (NaN rows: bead not found)."""
    P = [np.asarray(trial.cameras[c].P, float) for c in ("cam1", "cam2")]
    out: dict[str, dict[int, np.ndarray]] = {}
    for frame, bones in beads["frames"].items():
        for bone, views in bones.items():
            uv = np.array([[p if p is not None else [np.nan, np.nan] for p in views[c]]
                           for c in ("cam1", "cam2")], float)
            world = np.full((uv.shape[1], 3), np.nan)
            seen = np.all(np.isfinite(uv), axis=(0, 2))
            world[seen] = triangulate(P, uv[:, seen])
            out.setdefault(bone, {})[int(frame)] = world
    return out


def motion_error(beads_a: np.ndarray, beads_b: np.ndarray, pose_a: np.ndarray,
                 pose_b: np.ndarray, centroid: np.ndarray) -> tuple[float, float, float]:
    """Return (beads' fit rms mm, error at the centroid mm, angle deg) of one frame pair."""
    both = np.all(np.isfinite(beads_a), axis=1) & np.all(np.isfinite(beads_b), axis=1)
    fit = fit_rigid(beads_a[both], beads_b[both]).tf_dst_src
    moved = beads_a[both] @ fit[:3, :3].T + fit[:3, 3]
    rms = float(np.sqrt(((moved - beads_b[both]) ** 2).sum(axis=1).mean()))
    error = np.linalg.inv(fit) @ pose_b @ np.linalg.inv(pose_a)
    x = pose_a[:3, :3] @ centroid + pose_a[:3, 3]
    shift = float(np.linalg.norm(error[:3, :3] @ x + error[:3, 3] - x))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1))))
    return rms, shift, angle


def main(trial_dir: str, poses_csv: str) -> None:
    """Print the check for every bone and pair of frames of ``poses_csv``."""
    trial = load_trial(trial_dir)
    beads = bead_positions(trial, json.loads((HERE / "beads.json").read_text()))
    poses = poses_by_bone(read_poses_csv(poses_csv))
    sys.stdout.write("bone  frames  beads' fit (mm rms)  poses vs beads: at the centroid (mm)"
                     "  angle (deg)\n")
    for bone, per_frame in beads.items():
        centroid = read_mesh(trial.bones[bone].mesh)[0].mean(axis=0)
        for a, b in itertools.combinations(sorted(per_frame), 2):
            if a not in poses.get(bone, {}) or b not in poses.get(bone, {}):
                continue
            rms, shift, angle = motion_error(per_frame[a], per_frame[b], poses[bone][a],
                                             poses[bone][b], centroid)
            sys.stdout.write(f"{bone:5} {a}-{b}     {rms:5.2f}                {shift:6.2f}"
                             f"                            {angle:6.2f}\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
