"""Frames for the browser: the fast 8-bit window equals the registration's ``to_8bit``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fluorotrack.imaging.edges import to_8bit
from fluorotrack.report.overlays import bone_region_window
from fluorotrack.viewer.frames import encode_view, window_8bit


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_window_8bit_equals_to_8bit(dtype):
    rng = np.random.default_rng(1)
    top = 255 if dtype == np.uint8 else 60000
    image = rng.integers(0, top, size=(37, 53)).astype(dtype)
    window = (float(np.percentile(image, 5)), float(np.percentile(image, 90)))
    np.testing.assert_array_equal(window_8bit(image, window), to_8bit(image, window=window))
    np.testing.assert_array_equal(window_8bit(image, None), to_8bit(image))
    np.testing.assert_array_equal(window_8bit(image, (3.0, 3.0)), to_8bit(image, (3.0, 3.0)))


def test_encode_view_and_bone_region_window():
    image = np.full((40, 60), 1000, dtype=np.uint16)
    image[10:20, 20:40] = np.arange(200, dtype=np.uint16).reshape(10, 20) * 10
    uv = np.array([[20.0, 10.0], [39.0, 19.0]])
    lo, hi = bone_region_window(image, uv)
    assert 0 <= lo < hi <= 1990
    assert bone_region_window(image, None) is None
    jpeg = encode_view(image, None, "jpeg", (lo, hi))
    png = encode_view(image, None, "png", (lo, hi))
    decoded = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(decoded, to_8bit(image, window=(lo, hi)))
    assert jpeg[:2] == b"\xff\xd8"


class _SlowTrial:
    """Two cameras whose frames take 50 ms to read; counts the reads."""

    def __init__(self) -> None:
        import threading

        self.cameras = {"a": None, "b": None}
        self.camera_settings = {}
        self.n_frames = 3
        self.reads = 0
        lock = threading.Lock()
        trial = self

        class Source:
            def read(self, k):
                import time

                with lock:
                    trial.reads += 1
                time.sleep(0.05)
                return np.full((16, 24), 100 * k, dtype=np.uint16)

        self.frames = {"a": Source(), "b": Source()}


def test_views_asked_at_once_are_encoded_once_and_cached():
    from concurrent.futures import ThreadPoolExecutor

    from fluorotrack.viewer.frames import FrameCache

    trial = _SlowTrial()
    cache = FrameCache(trial, prefetch=0, windows={"a": (0.0, 300.0), "b": (0.0, 300.0)})
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda cam: cache.get(1, cam), ["a", "b", "a", "b"]))
    assert trial.reads == 2  # one read per camera, not one per request
    assert got[0] == got[2] and got[1] == got[3]
    cache.get(1, "b")
    assert trial.reads == 2 and cache.hits >= 1
    cache.close()
