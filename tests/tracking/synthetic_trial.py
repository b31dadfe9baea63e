"""Synthetic biplanar scenes and trials for the tracking tests (no CT needed).

Loaded by path (the test suite runs in importlib mode): see ``load_helpers`` in
``tests/tracking/conftest.py`` and ``tests/cli/test_track.py``.

The 'bone' is an ellipsoid with three different radii (so every rotation shows), drawn in
two orthogonal views at 4 px/mm as a dark silhouette with darker blobs of random size and
weight inside that move with it (a non-repeating texture, like trabecular bone).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh

from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.geometry.transforms import apply_transform, params_to_transform
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.meshes import write_mesh
from fluorotrack.io.poses import PoseRow, write_poses_csv
from fluorotrack.io.trial import write_trial
from fluorotrack.models.bone import BoneModel
from fluorotrack.tracking.landmarks import silhouette_mask

RADII = (22.0, 15.0, 9.0)


def make_cameras(size=200, focal=2000.0):
    K = np.array([[focal, 0, (size - 1) / 2], [0, focal, (size - 1) / 2], [0, 0, 1.0]])
    r1 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    r2 = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
    t = np.array([0.0, 0.0, 1000.0])
    return {
        "cam1": Camera("cam1", projection_from_krt(K, r1, t), size, size),
        "cam2": Camera("cam2", projection_from_krt(K, r2, t), size, size),
    }


def blob_image(camera, uv, sizes, weights, background):
    vv, uu = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    img = np.array(background, dtype=np.float64, copy=True)
    for (u, v), sg, w in zip(uv, sizes, weights, strict=True):
        img -= w * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sg**2))
    return np.clip(img, 0, 65535).astype(np.uint16)


def ellipsoid_bone(name="E"):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return BoneModel(name, mesh.vertices * np.asarray(RADII), mesh.faces, np.eye(4))


def texture(seed, n_blobs=90):
    rng = np.random.default_rng(seed + 11)
    dirs = rng.normal(size=(n_blobs, 3))
    blobs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    blobs *= rng.uniform(0.2, 0.85, (n_blobs, 1)) * np.asarray(RADII)
    return blobs, rng.uniform(1.0, 3.0, n_blobs), rng.uniform(80.0, 300.0, n_blobs)


def motion(n_frames, *, amp_mm=6.0, amp_rad=0.08, seed=0):
    """Smooth known poses: one sine period over the trial, random phases per axis."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, 6)
    t = np.arange(n_frames) / max(n_frames - 1, 1)
    return [
        params_to_transform(
            np.concatenate([amp_mm * np.sin(2 * np.pi * tk + phase[:3]),
                            amp_rad * np.sin(2 * np.pi * tk + phase[3:])]),
            np.zeros(3),
        )
        for tk in t
    ]


def render_frame(cameras, bone, tex, tf, *, blank=False):
    blobs, sizes, weights = tex
    images = {}
    for name, cam in cameras.items():
        if blank:
            images[name] = np.full((cam.height, cam.width), 3000, np.uint16)
            continue
        mask = silhouette_mask(bone, tf, cam).astype(np.float32)
        background = 3000.0 - 900.0 * cv2.GaussianBlur(mask, (0, 0), 1.0)
        uv = cam.project(apply_transform(tf, blobs))
        images[name] = blob_image(cam, uv, sizes, weights, background)
    return images


def write_synthetic_trial(folder, n_frames=8, *, blank=(), seed=0, tracking=None,
                          registration=None, size=256, focal=4000.0,
                          initial_error=(0.8, -0.5, 0.6, 0.01, -0.01, 0.008)):
    """Write a one-bone trial (trial.toml, TIFF frames, mesh, truth) and return its truth."""
    folder = Path(folder)
    cameras = make_cameras(size, focal)
    bone = ellipsoid_bone()
    tex = texture(seed)
    truth = motion(n_frames, seed=seed)
    for k, tf in enumerate(truth):
        for name, img in render_frame(cameras, bone, tex, tf, blank=k in blank).items():
            write_tiff16(folder / "images" / name / f"{k:04d}.tif", img)
    write_mesh(folder / "meshes" / "E.stl", bone.vertices, bone.faces)
    write_poses_csv(folder / "truth" / "poses.csv",
                    [PoseRow(k, "E", tf) for k, tf in enumerate(truth)])
    initial = params_to_transform(np.asarray(initial_error), np.zeros(3)) @ truth[0]
    spec = {
        "name": "synthetic",
        "frame_rate": 15.0,
        "truth": "truth/poses.csv",
        "cameras": {n: {"images": f"images/{n}", "projection": c.P, "canny_low": 20.0,
                        "canny_high": 40.0} for n, c in cameras.items()},
        "bones": {"E": {"mesh": "meshes/E.stl", "initial_pose": initial}},
        # The paper's edge similarity: the phantom is a sharp-edged textured ellipsoid (the
        # recommended path-length mode, made for soft DRR edges, turns it 6-21 deg).
        "registration": {"similarity": "paper", **(registration or {})},
        "tracking": {"template_px": 15, **(tracking or {})},
    }
    write_trial(folder, spec)
    return truth


def write_stacked_trial(folder, n_frames=8, *, occluded=(), seed=0, tracking=None,
                        registration=None, size=288, focal=4000.0, gap_mm=4.0):
    """Write a two-bone trial: ellipsoids ``A`` (below) and ``B`` stacked along z.

    Both move with one smooth motion (:func:`motion`, the first frames of a 12-frame
    period). In the frames ``occluded`` an
    opaque box (``B``'s silhouette box dilated 3 px, filled with the 5th percentile grey:
    as dark as bone, so the frame's grey-level window does not change) hides
    ``B`` in both views, as an occluder in the beam would. Returns the truth
    ``{name: [tf per frame]}``.
    """
    folder = Path(folder)
    cameras = make_cameras(size, focal)
    half = RADII[2] + gap_mm / 2
    offsets = {"A": params_to_transform(np.array([0, 0, -half, 0, 0, 0.0]), np.zeros(3)),
               "B": params_to_transform(np.array([0, 0, half, 0, 0, 0.0]), np.zeros(3))}
    bones = {n: ellipsoid_bone(n) for n in offsets}
    textures = {"A": texture(seed), "B": texture(seed + 5)}
    # the first frames of a 12-frame period: about 1.7 mm and 1.3 deg between frames
    motions = motion(max(n_frames, 12), amp_mm=3.0, amp_rad=0.04, seed=seed)[:n_frames]
    truth = {n: [m @ off for m in motions] for n, off in offsets.items()}
    for k in range(n_frames):
        for name, cam in cameras.items():
            masks = {n: silhouette_mask(bones[n], truth[n][k], cam) for n in bones}
            both = np.maximum(masks["A"], masks["B"]).astype(np.float32)
            img = 3000.0 - 900.0 * cv2.GaussianBlur(both, (0, 0), 1.0)
            for n in bones:
                blobs, sizes, weights = textures[n]
                uv = cam.project(apply_transform(truth[n][k], blobs))
                img = blob_image(cam, uv, sizes, weights, img).astype(np.float64)
            img = np.clip(img, 0, 65535).astype(np.uint16)
            if k in occluded:
                v, u = np.nonzero(masks["B"])
                fill = np.percentile(img, 5)  # as dark as bone, not darker: the window stays
                img[max(v.min() - 3, 0):v.max() + 4, max(u.min() - 3, 0):u.max() + 4] = fill
            write_tiff16(folder / "images" / name / f"{k:04d}.tif", img)
    for n, bone in bones.items():
        write_mesh(folder / "meshes" / f"{n}.stl", bone.vertices, bone.faces)
    write_poses_csv(folder / "truth" / "poses.csv",
                    [PoseRow(k, n, truth[n][k]) for k in range(n_frames) for n in bones])
    error = params_to_transform(np.array([0.5, -0.4, 0.3, 0.01, -0.008, 0.006]), np.zeros(3))
    spec = {
        "name": "stacked",
        "frame_rate": 15.0,
        "truth": "truth/poses.csv",
        "cameras": {n: {"images": f"images/{n}", "projection": c.P, "canny_low": 20.0,
                        "canny_high": 40.0} for n, c in cameras.items()},
        "bones": {n: {"mesh": f"meshes/{n}.stl", "initial_pose": error @ truth[n][0]}
                  for n in bones},
        "registration": {"similarity": "paper", **(registration or {})},
        "tracking": {"template_px": 15, **(tracking or {})},
    }
    write_trial(folder, spec)
    return truth
