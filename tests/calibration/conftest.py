"""Fixtures of the calibration tests: synthetic folders (helpers in synthetic_calibration.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest


def _load_helpers() -> ModuleType:
    # --import-mode=importlib: test folders are not on sys.path, so load the helpers by path.
    path = Path(__file__).with_name("synthetic_calibration.py")
    spec = importlib.util.spec_from_file_location("calibration_synthetic", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def synth() -> ModuleType:
    """The synthetic-calibration helpers (cameras, objects, renderer, folder writer)."""
    return _load_helpers()


@pytest.fixture(scope="session")
def calib_folder(synth, tmp_path_factory) -> Path:
    """An untilted synthetic calibration folder (read-only for tests)."""
    return synth.write_folder(tmp_path_factory.mktemp("calib") / "calibration")


@pytest.fixture(scope="session")
def tilted_folder(synth, tmp_path_factory) -> Path:
    """The same objects seen by panels tilted 4 degrees."""
    return synth.write_folder(tmp_path_factory.mktemp("calib_tilt") / "calibration",
                              tilt_deg=4.0, seed=1)


@pytest.fixture(scope="session")
def calibrated(calib_folder):
    """The calibration of ``calib_folder`` with default options."""
    from fluorotrack.calibration.layout import read_calibration
    from fluorotrack.calibration.solve import calibrate

    return calibrate(read_calibration(calib_folder))
