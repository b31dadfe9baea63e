"""A tiny synthetic two-bone trial (ellipsoids, two views, 5 frames) with truth and a result.

Bone A's result has a known error in every frame: 1 mm along its true anatomical x axis and
2 degrees about its true anatomical y axis. Bone B is exact except frame 3, which the
"tracker" reported failed (no row in poses.csv, a status in frames.jsonl).
"""

import json
import math

import cv2
import numpy as np
import pytest
import trimesh

from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.meshes import frame_file_for, write_frame_file, write_mesh
from fluorotrack.io.poses import PoseRow, write_poses_csv
from fluorotrack.io.trial import write_trial

SIZE = 256
N_FRAMES = 5


def rot_y(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def rot_z(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def make_tf(rot, trans):
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = trans
    return out


def camera(name, yaw_deg):
    r = rot_y(yaw_deg).T
    k = np.array([[1600.0, 0, SIZE / 2], [0, 1600.0, SIZE / 2], [0, 0, 1]])
    return Camera(name, projection_from_krt(k, r, np.array([0.0, 0.0, 800.0])), SIZE, SIZE)


CAMERAS = {"cam1": camera("cam1", -45.0), "cam2": camera("cam2", 45.0)}
# anatomical frames in model coordinates: rotated, origin at the (ellipsoid's) centroid
ANAT = {"A": make_tf(rot_z(20.0), [-12.0, 0.0, 0.0]), "B": make_tf(rot_z(-10.0), [12.0, 2.0, 0.0])}


def truth_pose(bone, k):
    if bone == "A":
        return make_tf(rot_z(3.0 * k), [0.5 * k, 0.0, 0.0])
    return make_tf(rot_y(-2.0 * k), [0.0, 0.3 * k, 0.0])


def result_pose_a(k):
    """Truth moved by 1 mm along the true anatomical x, rotated 2 deg about its y."""
    tf_world_anat = truth_pose("A", k) @ ANAT["A"]
    return tf_world_anat @ make_tf(rot_y(2.0), [1.0, 0.0, 0.0]) @ np.linalg.inv(ANAT["A"])


def _mesh(bone):
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts = sphere.vertices * np.array([10.0, 6.0, 5.0])
    tf = ANAT[bone]
    return verts @ tf[:3, :3].T + tf[:3, 3], sphere.faces


def _render(cam, meshes, poses):
    img = np.full((SIZE, SIZE), 3000.0)
    for bone, (verts, faces) in meshes.items():
        world = verts @ poses[bone][:3, :3].T + poses[bone][:3, 3]
        uv = cam.project(world)
        mask = np.zeros((SIZE, SIZE), np.uint8)
        for tri in faces:
            cv2.fillPoly(mask, [np.rint(uv[tri]).astype(np.int32)], 1)
        img[mask > 0] -= 1200.0
    return img.astype(np.uint16)


@pytest.fixture(scope="session")
def synthetic_trial(tmp_path_factory):
    root = tmp_path_factory.mktemp("trial")
    meshes = {b: _mesh(b) for b in ANAT}
    bones = {}
    for bone, (verts, faces) in meshes.items():
        mesh_path = write_mesh(root / "meshes" / f"{bone}.stl", verts, faces)
        write_frame_file(frame_file_for(mesh_path), bone=bone, tf_model_anat=ANAT[bone],
                         method="landmarks")
        bones[bone] = {"mesh": mesh_path, "initial_pose": truth_pose(bone, 0)}
    for k in range(N_FRAMES):
        poses = {b: truth_pose(b, k) for b in ANAT}
        for name, cam in CAMERAS.items():
            write_tiff16(root / "images" / name / f"{k:04d}.tif", _render(cam, meshes, poses))
    truth_rows = [PoseRow(k, b, truth_pose(b, k)) for k in range(N_FRAMES) for b in ANAT]
    write_poses_csv(root / "truth" / "poses.csv", truth_rows)
    write_trial(root, {
        "name": "synthetic",
        "frame_rate": 10.0,
        "truth": root / "truth" / "poses.csv",
        "cameras": {n: {"images": root / "images" / n, "projection": c.P}
                    for n, c in CAMERAS.items()},
        "bones": bones,
    })
    result = root / "result"
    rows, records = [], []
    for k in range(N_FRAMES):
        rows.append(PoseRow(k, "A", result_pose_a(k), {"score": 1.5, "status": "ok"}))
        status = {"A": "ok", "B": "ok"}
        if k == 3:
            status["B"] = "failed"
        else:
            rows.append(PoseRow(k, "B", truth_pose("B", k), {"score": 1.6 - 0.1 * k,
                                                             "status": "ok"}))
        records.append({"frame": k, "status": status})
    write_poses_csv(result / "poses.csv", rows, extra_columns=("score", "status"))
    (result / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return root
