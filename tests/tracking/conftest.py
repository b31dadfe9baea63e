"""Fixtures of the tracking tests: a tiny synthetic biplanar scene and trial."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fluorotrack.geometry.transforms import apply_transform
from fluorotrack.models.bone import BoneModel


def load_helpers():
    path = Path(__file__).with_name("synthetic_trial.py")
    spec = importlib.util.spec_from_file_location("tracking_synthetic_trial", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def helpers():
    return load_helpers()


@pytest.fixture(scope="session")
def scene(helpers):
    rng = np.random.default_rng(7)
    cameras = helpers.make_cameras()
    blobs = rng.uniform(-14, 14, size=(20, 3))
    sizes = rng.uniform(1.0, 3.0, 20)
    weights = rng.uniform(300.0, 1500.0, 20)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=16.0)
    bone = BoneModel("B", sphere.vertices, sphere.faces, np.eye(4))
    return {"cameras": cameras, "blobs": blobs, "sizes": sizes, "weights": weights,
            "bone": bone}


@pytest.fixture(scope="session")
def images_at(scene, helpers):
    """Return ``f(tf) -> {cam: image}`` of the scene's blobs moved by ``tf``."""

    def render(tf):
        out = {}
        for name, cam in scene["cameras"].items():
            uv = cam.project(apply_transform(tf, scene["blobs"]))
            out[name] = helpers.blob_image(cam, uv, scene["sizes"], scene["weights"],
                                           np.full((cam.height, cam.width), 3000.0))
        return out

    return render


@pytest.fixture(scope="session")
def trial_factory(helpers, tmp_path_factory):
    """Return ``f(n_frames, blank=(), **kw) -> (trial folder, truth poses)``, cached."""
    cache = {}

    def make(n_frames=10, blank=(), **kwargs):
        key = (n_frames, tuple(blank), tuple(sorted(kwargs.items())))
        if key not in cache:
            folder = tmp_path_factory.mktemp("trial")
            truth = helpers.write_synthetic_trial(folder, n_frames, blank=blank, **kwargs)
            cache[key] = (folder, truth)
        return cache[key]

    return make
