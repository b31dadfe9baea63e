"""Calibration objects (L-frame, bar, bead cube), their placements and bone markers.

Object coordinates are mm in the object's own frame; every bead is a steel sphere.

* ``lframe``: the paper's planar L-shaped frame: 8 beads on a 140 mm arm (x) and 5 on a
  100 mm arm (y), unequal arms so that the L has no symmetry.
* ``bar``: the paper's linear rigid bar: 9 beads over 200 mm at unequal spacings.
* ``cube``: an XMALab-style bead cube: 3 x 3 beads on each of three orthogonal faces of a
  60 mm cube (27 beads).

:func:`calibration_placements` puts them at known poses around the isocentre (as a
positioning stage would): three L-frame tilts, four bar orientations and one cube.
"""

from __future__ import annotations

import numpy as np

from fluorotrack.geometry.transforms import rotation_from_rotvec
from fluorotrack.models.bone import BoneModel


def calibration_objects() -> dict[str, tuple[np.ndarray, list[str]]]:
    """Return each object's bead coordinates (N, 3) mm and bead names."""
    lframe = [[x, 0.0, 0.0] for x in range(0, 141, 20)] + [
        [0.0, y, 0.0] for y in range(20, 101, 20)
    ]
    bar = [[x, 0.0, 0.0] for x in (0, 20, 45, 70, 100, 125, 150, 180, 200)]
    grid = [(a, b) for a in (10.0, 30.0, 50.0) for b in (10.0, 30.0, 50.0)]
    cube = (
        [[0.0, a, b] for a, b in grid] + [[a, 0.0, b] for a, b in grid]
        + [[a, b, 0.0] for a, b in grid]
    )
    out = {}
    for name, pts, prefix in (("lframe", lframe, "L"), ("bar", bar, "B"), ("cube", cube, "C")):
        arr = np.asarray(pts, dtype=np.float64)
        out[name] = (arr, [f"{prefix}{i + 1:02d}" for i in range(len(arr))])
    return out


def _placement(rotvec_deg: tuple[float, float, float], centre_world: tuple[float, float, float],
               points: np.ndarray) -> np.ndarray:
    """Pose that rotates the object and puts its bead centroid at ``centre_world``."""
    r = rotation_from_rotvec(np.deg2rad(np.asarray(rotvec_deg, dtype=np.float64)))
    tf = np.eye(4)
    tf[:3, :3] = r
    tf[:3, 3] = np.asarray(centre_world) - r @ points.mean(axis=0)
    return tf


def calibration_placements() -> list[tuple[str, str, np.ndarray]]:
    """Return ``(placement name, object name, tf_world_object)`` for every placement."""
    objects = calibration_objects()
    lf = objects["lframe"][0]
    bar = objects["bar"][0]
    cube = objects["cube"][0]
    # the L-frame's plane (object z = 0) is turned to face both beams (world +y and +x)
    return [
        ("lframe_00", "lframe", _placement((35.0, -35.0, 0.0), (0.0, 0.0, 0.0), lf)),
        ("lframe_01", "lframe", _placement((60.0, -20.0, 30.0), (10.0, -15.0, 30.0), lf)),
        ("lframe_02", "lframe", _placement((20.0, -55.0, -25.0), (-10.0, 15.0, -30.0), lf)),
        ("bar_00", "bar", _placement((0.0, 0.0, 45.0), (0.0, 0.0, 45.0), bar)),
        ("bar_01", "bar", _placement((0.0, -80.0, 40.0), (15.0, 10.0, 0.0), bar)),
        ("bar_02", "bar", _placement((0.0, 0.0, -45.0), (0.0, 0.0, -45.0), bar)),
        ("bar_03", "bar", _placement((50.0, 60.0, 10.0), (-15.0, -10.0, 10.0), bar)),
        ("cube_00", "cube", _placement((10.0, -15.0, 40.0), (0.0, 0.0, 0.0), cube)),
    ]


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(vertices)
    for c in range(3):
        np.add.at(vn, faces[:, c], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(norm > 0, norm, 1.0)


def bone_markers(bone: BoneModel, *, n: int = 4, radius_mm: float = 0.75,
                 seed: int = 0) -> np.ndarray:
    """Bead centres (n, 3) in model mm, sitting on the bone's surface, spread out.

    The beads are placed by farthest-point sampling of the mesh vertices (from a seeded
    start), each moved out along the vertex normal by its radius, so it touches the surface.

    Parameters
    ----------
    bone : BoneModel
    n : int
        Number of beads.
    radius_mm : float
        Bead radius (1-2 mm diameter beads: 0.5-1.0).
    seed : int

    Returns
    -------
    (n, 3) array
    """
    rng = np.random.default_rng(seed)
    v = bone.vertices
    chosen = [int(rng.integers(len(v)))]
    d = np.linalg.norm(v - v[chosen[0]], axis=1)
    for _ in range(n - 1):
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, np.linalg.norm(v - v[nxt], axis=1))
    normals = _vertex_normals(v, bone.faces)
    return v[chosen] + radius_mm * normals[chosen]
