"""Session fixtures shared by every layer's tests: the real CT and the demo vertebra meshes.

``real_ct`` fetches the CT through the data cache (``FLUOROTRACK_CACHE`` or
``~/.cache/fluorotrack``); it skips only when the fetch fails (offline), with the
DataFetchError's message as the reason. ``demo_meshes`` builds the four demo vertebrae once
into ``cache_dir()/"test-meshes"/<version>`` and re-uses them in later runs.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fluorotrack.data import CTPaths, cache_dir, fetch_ct
from fluorotrack.errors import DataFetchError
from fluorotrack.pipeline.meshes import DEMO_VERSION
from fluorotrack.pipeline.meshes import demo_meshes as build_demo_meshes


@pytest.fixture(scope="session")
def volume_checks():
    """The helpers of ``tests/bone_volume_checks.py`` (nibabel sampling of bone volumes)."""
    import importlib.util

    # --import-mode=importlib: the tests folder is not on sys.path, so load it by path.
    path = Path(__file__).with_name("bone_volume_checks.py")
    spec = importlib.util.spec_from_file_location("bone_volume_checks", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def real_ct() -> CTPaths:
    """The real CT (``ct``, ``mask``, ``structures`` paths), fetched and verified once."""
    try:
        return fetch_ct(quiet=True)
    except DataFetchError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def demo_meshes_dir(real_ct: CTPaths) -> Path:
    """Folder holding T11, T12, L1, L2 ``.stl`` + ``.frame.json`` and ``demo-meshes.json``."""
    folder = cache_dir() / "test-meshes" / DEMO_VERSION.replace("/", "-")
    build_demo_meshes(folder)
    return folder


@pytest.fixture(scope="session")
def demo_meshes(demo_meshes_dir: Path) -> dict[str, Path]:
    """Bone name -> mesh path of the four demo vertebrae (CT world mm, LPS)."""
    return build_demo_meshes(demo_meshes_dir)


@pytest.fixture(scope="session")
def simulated_trial(demo_meshes_dir: Path):
    """Factory ``simulated_trial(preset="spine4-static", **overrides) -> Path`` of a trial folder.

    Renders a small trial (binning 8, i.e. 336 x 276 pixels, unless overridden) with the
    simulator into ``cache_dir()/"test-trials"/<preset>-<key>``, the key hashing the preset,
    the settings, the simulator's code version and the meshes' manifest, so later runs and
    other tests re-use it.
    Overrides are :class:`fluorotrack.simulate.trial.SimulationOptions` fields or fields of
    its geometry / formation / motion settings (``frames=2``, ``binning=4``, ``markers=True``,
    ``tilt_deg=3``, ``photons=5e4``, ``fov="thorax"``, ``seed=1``...). Treat the folder as
    read-only.
    """
    import hashlib
    import json
    import os
    import shutil

    from fluorotrack.simulate.trial import (
        SimulationOptions,
        code_version,
        simulate,
        with_overrides,
    )

    def make(preset: str = "spine4-static", **overrides) -> Path:
        settings = {"binning": 8, **overrides}
        options = with_overrides(
            SimulationOptions(preset=preset, meshes=str(demo_meshes_dir)), **settings
        )
        # The meshes' manifest carries their code hash: new meshes give a new trial.
        manifest = (demo_meshes_dir / "demo-meshes.json").read_bytes()
        text = json.dumps(
            [options.to_dict(), code_version(), hashlib.sha256(manifest).hexdigest()],
            sort_keys=True, default=str,
        )
        key = hashlib.sha256(text.encode()).hexdigest()[:16]
        folder = cache_dir() / "test-trials" / f"{preset}-{key}"
        if not (folder / "simulation.json").is_file():
            tmp = folder.with_name(f".{folder.name}.tmp{os.getpid()}")
            shutil.rmtree(tmp, ignore_errors=True)
            simulate(tmp, options)
            try:
                os.replace(tmp, folder)
            except OSError:  # another process finished the same trial first
                shutil.rmtree(tmp, ignore_errors=True)
        return folder

    return make
