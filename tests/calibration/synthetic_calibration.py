"""A synthetic calibration folder: two flat-panel cameras, an L-frame and a bar, rendered here.

Each camera is built from its physical detector (source, panel centre, pitch, tilt), so the
true P of the raw images and of an untilted panel are both known. Images are 16-bit X-ray
frames: a textured background times ``exp(-mu * chord)`` of every steel sphere, plus noise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tomli_w
from scipy import ndimage

from fluorotrack.geometry.camera import project_points
from fluorotrack.geometry.transforms import rotation_from_rotvec
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.xmalab import write_frame_spec

WIDTH, HEIGHT = 400, 340
PITCH_MM = 0.4
SID_MM, SOD_MM = 1300.0, 1000.0
BEAD_DIAMETER_MM = 2.0


def detector_projection(beam: np.ndarray, up: np.ndarray, *, tilt_deg: float = 0.0,
                        tilt_axis: str = "v") -> np.ndarray:
    """P of a panel normal to ``beam`` (through the isocentre) rotated by ``tilt_deg`` about
    its own centre (about its vertical axis ``v`` or horizontal axis ``u``)."""
    beam = beam / np.linalg.norm(beam)
    source = -SOD_MM * beam
    centre = source + SID_MM * beam
    ax_v = -(up - (up @ beam) * beam)
    ax_v /= np.linalg.norm(ax_v)
    ax_u = np.cross(ax_v, beam)
    axis = ax_v if tilt_axis == "v" else ax_u
    rot = rotation_from_rotvec(np.deg2rad(tilt_deg) * axis)
    a, b = rot @ ax_u * PITCH_MM, rot @ ax_v * PITCH_MM
    cu, cv = (WIDTH - 1) / 2, (HEIGHT - 1) / 2
    M = np.column_stack([a, b, centre - cu * a - cv * b - source])
    Minv = np.linalg.inv(M)
    P = np.hstack([Minv, -(Minv @ source)[:, None]])
    return P / np.linalg.norm(P[2, :3])


def cameras(tilt_deg: float = 0.0) -> dict[str, np.ndarray]:
    z = np.array([0.0, 0.0, 1.0])
    return {
        "cam1": detector_projection(np.array([0.0, 1.0, 0.05]), z, tilt_deg=tilt_deg),
        "cam2": detector_projection(np.array([1.0, 0.0, -0.04]), z, tilt_deg=tilt_deg,
                                    tilt_axis="u"),
    }


def objects() -> dict[str, tuple[np.ndarray, list[str]]]:
    lframe = [[x, 0.0, 0.0] for x in range(0, 121, 20)] + [[0.0, y, 0.0] for y in (20, 40, 60, 80)]
    bar = [[x, 0.0, 0.0] for x in (0, 20, 45, 70, 100, 125, 150)]
    out = {}
    for name, pts, prefix in (("lframe", lframe, "L"), ("bar", bar, "B")):
        arr = np.asarray(pts, dtype=np.float64)
        out[name] = (arr, [f"{prefix}{i + 1:02d}" for i in range(len(arr))])
    return out


def placement(rotvec_deg, centre, points) -> np.ndarray:
    rot = rotation_from_rotvec(np.deg2rad(np.asarray(rotvec_deg, dtype=np.float64)))
    tf = np.eye(4)
    tf[:3, :3] = rot
    tf[:3, 3] = np.asarray(centre, dtype=np.float64) - rot @ points.mean(axis=0)
    return tf


PLACEMENTS = [
    ("lframe_00", "lframe", (35.0, -35.0, 0.0), (0.0, 0.0, 0.0)),
    ("lframe_01", "lframe", (60.0, -20.0, 30.0), (10.0, -10.0, 25.0)),
    ("bar_00", "bar", (0.0, 0.0, 45.0), (0.0, 0.0, 40.0)),
    ("bar_01", "bar", (0.0, -80.0, 40.0), (10.0, 5.0, -25.0)),
    ("bar_02", "bar", (50.0, 60.0, 10.0), (-10.0, -10.0, -5.0)),
]


def render(P: np.ndarray, world: np.ndarray, rng: np.random.Generator, *, noise: float = 60.0,
           supersample: int = 3) -> np.ndarray:
    s = supersample
    chord = np.zeros((HEIGHT, WIDTH))
    uv = project_points(P, world)
    depth = world @ P[2, :3] + P[2, 3]
    focal = SID_MM / PITCH_MM
    for (u, v), d in zip(uv, depth, strict=True):
        r = 0.5 * BEAD_DIAMETER_MM * focal / d
        n = int(np.ceil(r)) + 2
        u0, v0 = int(round(u)) - n, int(round(v)) - n
        if u0 < 0 or v0 < 0 or u0 + 2 * n + 1 > WIDTH or v0 + 2 * n + 1 > HEIGHT:
            continue  # the simulated field of view leaves this bead out
        vv, uu = np.mgrid[0 : (2 * n + 1) * s, 0 : (2 * n + 1) * s]
        uu = u0 + (uu + 0.5) / s - 0.5
        vv = v0 + (vv + 0.5) / s - 0.5
        d2 = (uu - u) ** 2 + (vv - v) ** 2
        local = 2.0 * np.sqrt(np.clip(r * r - d2, 0.0, None)) * PITCH_MM * SOD_MM / SID_MM
        chord[v0 : v0 + 2 * n + 1, u0 : u0 + 2 * n + 1] += local.reshape(
            2 * n + 1, s, 2 * n + 1, s).mean(axis=(1, 3))
    chord = ndimage.gaussian_filter(chord, 0.5)
    bg = 30000.0 + 6000.0 * ndimage.gaussian_filter(rng.normal(size=(HEIGHT, WIDTH)), 8) * 8
    bg += 15.0 * np.arange(WIDTH)[None, :]
    img = bg * np.exp(-0.5 * chord) + rng.normal(0.0, noise, (HEIGHT, WIDTH))
    return np.clip(img, 0, 65535).astype(np.uint16)


def write_folder(folder: Path, *, tilt_deg: float = 0.0, seed: int = 0,
                 placements=PLACEMENTS, n_refs: int = 4, click_sigma_px: float = 0.7) -> Path:
    """Write a fluorotrack-calibration/1 folder; return it."""
    rng = np.random.default_rng(seed)
    cams = cameras(tilt_deg)
    objs = objects()
    doc = {"format": "fluorotrack-calibration/1", "units": "mm", "cameras": list(cams),
           "bead_diameter_mm": BEAD_DIAMETER_MM, "objects": {}, "placements": []}
    for name, (pts, names) in objs.items():
        write_frame_spec(folder / "objects" / f"{name}.csv", pts, names)
        doc["objects"][name] = {"beads": f"objects/{name}.csv"}
    for pname, obj, rotvec, centre in placements:
        pts, names = objs[obj]
        tf = placement(rotvec, centre, pts)
        world = pts @ tf[:3, :3].T + tf[:3, 3]
        entry = {"name": pname, "object": obj, "tf_world_object": tf.tolist(),
                 "images": {}, "references": {}}
        for cam, P in cams.items():
            rel = f"images/{cam}/{pname}.tif"
            write_tiff16(folder / rel, render(P, world, rng))
            entry["images"][cam] = rel
            if n_refs:
                pick = np.linspace(0, len(pts) - 1, n_refs).round().astype(int)
                clicks = project_points(P, world[pick]) + rng.normal(0, click_sigma_px,
                                                                     (n_refs, 2))
                rel_ref = f"references/{cam}/{pname}.csv"
                (folder / rel_ref).parent.mkdir(parents=True, exist_ok=True)
                rows = ["name,u,v"] + [f"{names[i]},{c[0]:.2f},{c[1]:.2f}"
                                       for i, c in zip(pick, clicks, strict=True)]
                (folder / rel_ref).write_text("\n".join(rows) + "\n", encoding="utf-8")
                entry["references"][cam] = rel_ref
        if not entry["references"]:
            del entry["references"]
        doc["placements"].append(entry)
    (folder / "calibration.toml").write_text(tomli_w.dumps(doc), encoding="utf-8")
    truth = {"cameras": {n: {"projection": P.tolist()} for n, P in cams.items()}}
    (folder / "truth.toml").write_text(tomli_w.dumps(truth), encoding="utf-8")
    return folder
