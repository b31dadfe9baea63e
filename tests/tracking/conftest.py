"""A tiny synthetic biplanar scene: two orthogonal cameras and a 'bone' textured by blobs."""

import numpy as np
import pytest
import trimesh

from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.geometry.transforms import apply_transform
from fluorotrack.models.bone import BoneModel

SIZE = 200
FOCAL = 2000.0  # px at 1000 mm: 2 px per mm at the isocentre


def make_cameras(size=SIZE, focal=FOCAL):
    K = np.array([[focal, 0, (size - 1) / 2], [0, focal, (size - 1) / 2], [0, 0, 1.0]])
    r1 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    r2 = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
    t = np.array([0.0, 0.0, 1000.0])
    return {
        "cam1": Camera("cam1", projection_from_krt(K, r1, t), size, size),
        "cam2": Camera("cam2", projection_from_krt(K, r2, t), size, size),
    }


def render(cameras, blobs_world, *, sigma=2.0, amplitude=1500.0, background=3000.0):
    images = {}
    for name, cam in cameras.items():
        uv = cam.project(blobs_world)
        vv, uu = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
        img = np.full((cam.height, cam.width), background)
        for u, v in uv:
            img -= amplitude * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sigma**2))
        images[name] = np.clip(img, 0, 65535).astype(np.uint16)
    return images


@pytest.fixture(scope="session")
def scene():
    rng = np.random.default_rng(7)
    cameras = make_cameras()
    blobs = rng.uniform(-14, 14, size=(24, 3))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=16.0)
    tf_anat = np.eye(4)
    bone = BoneModel("B", sphere.vertices, sphere.faces, tf_anat)
    return {"cameras": cameras, "blobs": blobs, "bone": bone}


def images_at(scene, tf):
    return render(scene["cameras"], apply_transform(tf, scene["blobs"]))
