"""Regenerate ``examples/tiny-trial`` and the broken variants under ``examples/broken``.

The tiny trial is a hand-sized, fully specified ``fluorotrack-trial/1``: two cameras with
3x4 projection matrices, three 80 x 64 PNG frames per camera showing the dark silhouette of
one ellipsoidal "bone", the bone's mesh, its first pose, landmarks, bead markers and the
true poses. Every file is small enough to commit. Run from the repository root::

    .venv/bin/python examples/make_tiny_trial.py

The output is deterministic; the committed files are what this script writes.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import trimesh

from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.io.mayacam import write_mayacam
from fluorotrack.io.meshes import write_mesh
from fluorotrack.io.poses import PoseRow, write_poses_csv
from fluorotrack.io.trial import write_trial
from fluorotrack.io.xmalab import write_frame_spec

HERE = Path(__file__).resolve().parent
TRIAL = HERE / "tiny-trial"
BROKEN = HERE / "broken"
WIDTH, HEIGHT = 80, 64
N_FRAMES = 3


def look_at(source: np.ndarray, target: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, ...]:
    """Return ``(R, t)`` of a camera at ``source`` looking at ``target`` (x right, y down)."""
    z = target - source
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ source


def make_cameras() -> dict[str, Camera]:
    """Two quasi-orthogonal views of the origin, 1 m source-to-isocentre."""
    K = np.array([[400.0, 0.0, (WIDTH - 1) / 2], [0.0, 400.0, (HEIGHT - 1) / 2], [0.0, 0.0, 1.0]])
    up = np.array([0.0, 0.0, 1.0])
    cams = {}
    for name, source in (("cam1", [0.0, -1000.0, 0.0]), ("cam2", [1000.0, 0.0, 50.0])):
        R, t = look_at(np.array(source), np.zeros(3), up)
        cams[name] = Camera(name, projection_from_krt(K, R, t), WIDTH, HEIGHT)
    return cams


def make_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Return a closed ellipsoid, 24 x 16 x 12 mm, 320 triangles."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    vertices = np.asarray(sphere.vertices) * [12.0, 8.0, 6.0]
    return np.round(vertices, 4), np.asarray(sphere.faces)


def pose(frame: int) -> np.ndarray:
    """Return the true tf_world_bone of each frame: a small translation and turn about z."""
    angle = np.deg2rad(10.0 * frame)
    tf = np.eye(4)
    tf[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    tf[:3, 3] = [2.0 * frame, 1.0 * frame, -1.0 * frame]
    return tf


def render(camera: Camera, vertices: np.ndarray, faces: np.ndarray, tf: np.ndarray) -> np.ndarray:
    """Render an 8-bit image: bright background, dark bone silhouette (as in a radiograph)."""
    world = vertices @ tf[:3, :3].T + tf[:3, 3]
    uv = camera.project(world)
    image = np.full((HEIGHT, WIDTH), 200, np.uint8)
    shift = 4  # sub-pixel polygon filling
    for tri in uv[faces]:
        pts = np.round((tri + 0.5) * (1 << shift) - 0.5).astype(np.int32)
        cv2.fillConvexPoly(image, pts, 80, lineType=cv2.LINE_AA, shift=shift)
    return image


def build_trial() -> None:
    """Write examples/tiny-trial."""
    if TRIAL.exists():
        shutil.rmtree(TRIAL)
    cameras = make_cameras()
    vertices, faces = make_mesh()
    write_mesh(TRIAL / "meshes" / "ellipsoid.stl", vertices, faces)
    for name, camera in cameras.items():
        for k in range(N_FRAMES):
            folder = TRIAL / "images" / name
            folder.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / f"{k:04d}.png"), render(camera, vertices, faces, pose(k)))
    write_poses_csv(
        TRIAL / "truth" / "poses.csv",
        [PoseRow(k, "ellipsoid", pose(k)) for k in range(N_FRAMES)],
    )
    beads = np.array([[10.0, 0.0, 0.0], [0.0, 6.0, 0.0], [0.0, 0.0, 5.0], [-9.0, -3.0, 0.0]])
    write_frame_spec(TRIAL / "markers" / "ellipsoid.csv", beads, ["b1", "b2", "b3", "b4"])
    initial = pose(0)
    initial[:3, 3] += [1.0, -0.5, 0.5]  # a hand-placed first pose, off by about 1.2 mm
    initial = np.round(initial, 9) + 0.0
    spec = {
        "name": "tiny",
        "description": "Hand-sized example: one ellipsoid seen by two cameras, three frames.",
        "frame_rate": 30.0,
        "truth": "truth/poses.csv",
        "cameras": {
            name: {
                "images": f"images/{name}",
                "projection": np.round(cam.P, 9),
                "canny_low": 20.0,
                "canny_high": 40.0,
            }
            for name, cam in cameras.items()
        },
        "bones": {
            "ellipsoid": {
                "mesh": "meshes/ellipsoid.stl",
                "initial_pose": initial,
                "landmarks": vertices[[0, 1, 2, 3, 4, 5]],
                "markers": "markers/ellipsoid.csv",
            }
        },
        "registration": {},
        "tracking": {},
    }
    write_trial(TRIAL, spec)


def broken_variants() -> None:
    """Write examples/broken/<case>/trial.toml, each with one mistake."""
    if BROKEN.exists():
        shutil.rmtree(BROKEN)
    good = (TRIAL / "trial.toml").read_text(encoding="utf-8")
    up = "../../tiny-trial/"
    base = (
        good.replace('"images/', f'"{up}images/')
        .replace('"meshes/', f'"{up}meshes/')
        .replace('"markers/', f'"{up}markers/')
        .replace('"truth/', f'"{up}truth/')
    )
    cases = {
        "unknown-key": base.replace("frame_rate = 30.0", "frame_rate = 30.0\nframerate = 30.0"),
        "missing-mesh": base.replace("meshes/ellipsoid.stl", "meshes/missing.stl"),
        "projection-shape": base.replace(
            "[cameras.cam2]", "[cameras.cam2]\nprojection = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]", 1
        ),
        "one-camera": _drop_table(base, "[cameras.cam2]"),
        "frame-counts": base.replace(f'"{up}images/cam2"', f'"{up}images/cam2/0000.png"'),
        "corrupt-image": base.replace(f'"{up}images/cam2"', '"images/cam2"'),
        "two-calibrations": base.replace(
            "[cameras.cam2]", '[cameras.cam2]\nmayacam = "cam2-mayacam.txt"', 1
        ),
        "mayacam-size": _replace_projection(base, "cam2", 'mayacam = "cam2-mayacam.txt"'),
    }
    if "projection-shape" in cases:  # the original projection must go for a clean 2x3 case
        cases["projection-shape"] = _replace_projection(
            base, "cam2", "projection = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]"
        )
    for case, text in cases.items():
        folder = BROKEN / case
        folder.mkdir(parents=True)
        (folder / "trial.toml").write_text(text, encoding="utf-8")
    # a copy of cam2's frames whose last frame is cut short
    corrupt = BROKEN / "corrupt-image" / "images" / "cam2"
    corrupt.mkdir(parents=True)
    for src in sorted((TRIAL / "images" / "cam2").iterdir()):
        shutil.copy(src, corrupt / src.name)
    last = sorted(corrupt.iterdir())[-1]
    last.write_bytes(last.read_bytes()[:40])
    # a MayaCam file that states another image size than the frames have
    cam2 = make_cameras()["cam2"]
    for case in ("two-calibrations", "mayacam-size"):
        write_mayacam(BROKEN / case / "cam2-mayacam.txt", Camera("cam2", cam2.P, 100, 100))


def _drop_table(text: str, header: str) -> str:
    out, skipping = [], False
    for line in text.splitlines(keepends=True):
        if line.startswith("["):
            skipping = line.strip() == header
        if not skipping:
            out.append(line)
    return "".join(out)


def _replace_projection(text: str, camera: str, new_line: str) -> str:
    out, inside, skipping = [], False, False
    for line in text.splitlines(keepends=True):
        if line.startswith("["):
            inside = line.strip() == f"[cameras.{camera}]"
        if inside and line.startswith("projection ="):
            out.append(new_line + "\n")
            skipping = not line.rstrip().endswith("]]")
            continue
        if skipping:
            skipping = not line.rstrip().endswith("]")
            continue
        out.append(line)
    return "".join(out)


if __name__ == "__main__":
    build_trial()
    broken_variants()
