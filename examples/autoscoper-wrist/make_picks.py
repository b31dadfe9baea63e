"""Write picks.csv (fluorotrack-picks/1) for the radius and ulna of the Autoscoper wrist sample.

Run from the repository root after ``fluorotrack import autoscoper ... -o wrist`` (README,
"Your Autoscoper trial"): ``.venv/bin/python examples/autoscoper-wrist/make_picks.py wrist``.
What was picked by looking at the radiographs is in ``landmarks.json`` beside this file; how
each landmark is placed on the mesh and in the two views is in this folder's README.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from fluorotrack.geometry.triangulation import triangulate
from fluorotrack.io.meshes import read_mesh
from fluorotrack.io.picks import Pick, write_picks_csv
from fluorotrack.io.trial import load_trial

HERE = Path(__file__).resolve().parent


def mesh_axis(vertices: np.ndarray, shaft_below_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Return a point and the distal unit direction of the shaft's axis of a partial volume.

    The axis is the line through the centres of 2 mm slabs (the volume's slices run along
    the bone) from ``shaft_below_mm`` under the distal end to 3 mm above the proximal cut.
    """
    z = vertices[:, 2]
    tops = np.arange(z.max() - shaft_below_mm, z.min() + 3.0, -2.0)
    centres = np.array([vertices[(z < t) & (z > t - 2.0)].mean(axis=0) for t in tops])
    point = centres.mean(axis=0)
    direction = np.linalg.svd(centres - point)[2][0]
    return point, direction if direction[2] > 0 else -direction


def epipolar_line(P_from: np.ndarray, P_to: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Return the line ``(a, b, c)`` in ``P_to``'s image of the pixel ``uv`` of ``P_from``."""
    centre = np.append(-np.linalg.solve(P_from[:, :3], P_from[:, 3]), 1.0)
    e = P_to @ centre
    cross = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
    return cross @ P_to @ np.linalg.pinv(P_from) @ np.append(uv, 1.0)


def meet(line: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Return where ``line`` crosses the line through the pixels ``p`` and ``q``."""
    x = np.cross(line, np.cross(np.append(p, 1.0), np.append(q, 1.0)))
    return x[:2] / x[2]


def bone_picks(frame: int, bone: str, spec: dict, vertices: np.ndarray,
               P: dict[str, np.ndarray]) -> list[Pick]:
    """Return the picks of one bone in one frame (tip + two shaft-axis points, both views)."""
    tip2 = np.array(spec["tip_cam2"], float)
    a2, b2 = np.array(spec["axis_cam2"], float)
    c1, d1 = np.array(spec["axis_cam1"], float)
    on_axis2 = [a2 + (tip2[1] + dv - a2[1]) / (b2[1] - a2[1]) * (b2 - a2)
                for dv in spec["axis_rows_below_tip"]]
    cam2 = [tip2, *on_axis2]
    cam1 = [meet(epipolar_line(P["cam2"], P["cam1"], uv), c1, d1) for uv in cam2]
    world = triangulate([P["cam1"], P["cam2"]], np.array([cam1, cam2]))
    along = world[1] - world[2]
    along /= np.linalg.norm(along)
    point, direction = mesh_axis(vertices, spec["shaft_below_mm"])
    tip = vertices[np.argmax((vertices - point) @ direction)]
    tip_along = (tip - point) @ direction
    model = [tip] + [point + (tip_along - (world[0] - w) @ along) * direction
                     for w in world[1:]]
    names = ["tip"] + [f"axis-{(world[0] - w) @ along:.0f}mm" for w in world[1:]]
    return [Pick(frame, bone, name, np.round(x, 3), cam, np.round(uv, 1))
            for name, x, u1, u2 in zip(names, model, cam1, cam2, strict=True)
            for cam, uv in (("cam1", u1), ("cam2", u2))]


def main(trial_dir: str) -> None:
    """Write ``picks.csv`` beside this file from ``landmarks.json`` and the trial's meshes."""
    trial = load_trial(trial_dir)
    P = {c: np.asarray(cam.P, float) for c, cam in trial.cameras.items()}
    marks = json.loads((HERE / "landmarks.json").read_text())
    picks: list[Pick] = []
    for frame, bones in sorted(marks["frames"].items(), key=lambda kv: int(kv[0])):
        for bone, spec in bones.items():
            vertices = read_mesh(trial.bones[bone].mesh)[0]
            picks += bone_picks(int(frame), bone, {**marks["bones"][bone], **spec}, vertices, P)
    write_picks_csv(HERE / "picks.csv", picks)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "wrist")
