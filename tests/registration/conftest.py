"""Synthetic phantoms and fixtures for the registration tests.

The images are radiographs ray-cast (fluorotrack.imaging.drr) through voxelised meshes,
with noise: they are made independently of the contour renderer under test.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import trimesh

from fluorotrack.geometry.camera import Camera
from fluorotrack.imaging.drr import RayGeometry, render_drr
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import SignedDistanceField
from fluorotrack.models.volume import Volume


def look_at_camera(name, source, target, up, *, sdd=1500.0, pixel=1.0, size=(320, 320)):
    source = np.asarray(source, float)
    z = np.asarray(target, float) - source
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    t = -R @ source
    w, h = size
    f = sdd / pixel
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    P = K @ np.hstack([R, t[:, None]])
    return Camera(name, P / P[2, 3], w, h)


def make_cameras(size=(320, 320), pixel=1.0):
    return {
        "cam1": look_at_camera("cam1", (0, -1000, 0), (0, 0, 0), (0, 0, 1), size=size,
                               pixel=pixel),
        "cam2": look_at_camera("cam2", (1000, 0, 80), (0, 0, 0), (0, 0, 1), size=size,
                               pixel=pixel),
    }


def lumpy_mesh(scale=(22.0, 15.0, 10.0), subdivisions=3, seed=0):
    """A smooth, asymmetric, star-shaped closed mesh (no symmetry to confuse the pose)."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = sphere.vertices.copy()
    bump = 1.0 + 0.08 * np.sin(2.0 * v[:, 0] + 1.0) * np.cos(1.5 * v[:, 1])
    v = v * bump[:, None] * np.asarray(scale)
    return v, sphere.faces.copy()


def make_bone(name="lump", offset=(0.0, 0.0, 0.0), **kw):
    """A lumpy body with two small satellite lumps (like a vertebral body and processes).

    The parts are disjoint closed meshes; the satellites make rotations visible.
    """
    v, f = lumpy_mesh(**kw)
    parts_v, parts_f, n = [v], [f], len(v)
    satellites = (((36.0, 9.0, 4.0), (8.0, 5.0, 4.0)), ((-8.0, -6.0, 24.0), (5.0, 4.0, 7.0)))
    for centre, size in satellites:
        sv, sf = lumpy_mesh(scale=size, subdivisions=2, seed=1)
        parts_v.append(sv + np.asarray(centre))
        parts_f.append(sf + n)
        n += len(sv)
    v = np.concatenate(parts_v) + np.asarray(offset)
    f = np.concatenate(parts_f)
    frame = np.eye(4)
    frame[:3, 3] = trimesh.Trimesh(v, f, process=False).center_mass
    return BoneModel(name, v, f, frame)


def _density(bone, spacing=0.5):
    """Attenuation volume of a bone (1/mm) with partial-volume edges, in its model frame."""
    cached = bone.extra.get("test_density")
    if cached is None:
        sdf = SignedDistanceField.from_mesh(bone.vertices, bone.faces, spacing=spacing, margin=2.0)
        mu = (np.clip(0.5 - sdf.values / spacing, 0.0, 1.0) * 0.05).astype(np.float32)
        affine = np.diag([spacing, spacing, spacing, 1.0])
        affine[:3, 3] = sdf.origin
        cached = (mu, affine)
        bone.extra["test_density"] = cached
    return cached


def rays_of(cam, sdd=1500.0):
    M = np.asarray(cam.P)[:, :3]
    inv = np.linalg.inv(M)
    centre = inv @ np.array([(cam.width - 1) / 2, (cam.height - 1) / 2, 1.0])
    inv = inv * (sdd / np.linalg.norm(centre))
    return RayGeometry(cam.source_position, inv, cam.width, cam.height)


def render_images(cameras, bones, poses, *, seed=0, noise=0.01):
    """16-bit radiographs by ray casting voxelised bones (independent of the contour code)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, cam in cameras.items():
        line = np.zeros((cam.height, cam.width))
        for bname, bone in bones.items():
            mu, affine = _density(bone)
            render_drr(mu, affine, rays_of(cam), tf_world_volume=poses[bname], out=line)
        img = np.exp(-line) + rng.normal(0.0, noise, line.shape)
        out[name] = np.clip(img * 50000.0, 0, 65535).astype(np.uint16)
    return out


def perturb(tf, centre, rng, mm=2.0, deg=2.0):
    from fluorotrack.geometry.transforms import compose, params_to_transform

    d = rng.normal(size=3)
    d *= mm / np.linalg.norm(d)
    a = rng.normal(size=3)
    a *= np.radians(deg) / np.linalg.norm(a)
    return compose(params_to_transform(np.concatenate([d, a]), centre), tf)


def log_converted(images):
    """16-bit frames log-converted as the ``pathlength`` mode assumes (linear in the line
    integral, bone dark), as the simulator writes them."""
    return {c: np.clip(60000 - 15000 * -np.log(np.maximum(im, 1) / 50000.0), 0, 65535
                       ).astype(np.uint16) for c, im in images.items()}


def hu_volume(bone, spacing=1.0, texture=120.0):
    """The bone's CT in HU on a grid of ``spacing`` mm (model coordinates): a dense 1.5 mm
    cortex (1100), an interior of 350 plus a sine texture of amplitude ``texture`` (0: uniform)
    and soft tissue (40) around it."""
    sdf = SignedDistanceField.from_mesh(bone.vertices, bone.faces, spacing=spacing, margin=4.0)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in sdf.shape], indexing="ij"), -1)
    pts = sdf.origin + spacing * idx
    interior = 350.0 + texture * np.sin(pts[..., 0] / 3.0) * np.cos(pts[..., 1] / 4.0)
    inside = np.where(sdf.values > -1.5, 1100.0, interior)
    hu = np.where(sdf.values <= 0, inside, 40.0)
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = sdf.origin
    return Volume(data=hu.astype(np.float32), affine=affine)


@pytest.fixture(scope="session")
def phantoms():
    """The phantom helpers, for tests (importlib import mode: no sibling imports)."""
    return types.SimpleNamespace(
        look_at_camera=look_at_camera, make_cameras=make_cameras, make_bone=make_bone,
        render_images=render_images, perturb=perturb, rays_of=rays_of,
        log_converted=log_converted, hu_volume=hu_volume,
    )


@pytest.fixture(scope="session")
def cameras():
    return make_cameras()


@pytest.fixture(scope="session")
def lump():
    return make_bone()
