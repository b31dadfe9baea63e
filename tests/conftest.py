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
from fluorotrack.models.demo import DEMO_VERSION
from fluorotrack.models.demo import demo_meshes as build_demo_meshes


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
