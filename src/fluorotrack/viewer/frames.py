"""Frames for the browser: windowed to 8 bits, JPEG-encoded, cached and prefetched.

Each view of a frame is read from the trial (:meth:`fluorotrack.io.trial.Trial.read_frame`
source of that camera), trapezoid-corrected when the camera has a correction (so that it
matches ``P`` and the contours drawn over it), windowed to 8 bits
(:func:`fluorotrack.imaging.edges.to_8bit`) with one window per camera for the whole trial,
so that scrubbing does not flicker (by default the 1st-99th percentile of the region the
bones cover in the first frame, as the report's overlays do; see
:func:`fluorotrack.report.overlays.bone_region_window`), and encoded by OpenCV (JPEG,
quality :data:`JPEG_QUALITY`; PNG on request).

Encoded images are kept in a least-recently-used cache bounded in bytes; after a frame is
asked for, a background thread encodes the next frames in both directions
(:data:`PREFETCH`) so that scrubbing and playing find them ready.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from functools import lru_cache
from typing import Any

import cv2
import numba
import numpy as np

from fluorotrack.imaging.edges import to_8bit, warp_trapezoid

#: JPEG quality of the views (OpenCV's 0..100).
JPEG_QUALITY = 90

#: Frames encoded ahead of (and behind) the last one asked for.
PREFETCH = 4

#: Default byte budget of the cache of encoded images.
CACHE_BYTES = 256 * 1024 * 1024

FORMATS = ("jpeg", "png")


@lru_cache(maxsize=16)
def _lut(dtype: str, lo: float, hi: float) -> np.ndarray:
    """Look-up table of :func:`~fluorotrack.imaging.edges.to_8bit` for every 8/16-bit value."""
    values = np.arange(np.iinfo(np.dtype(dtype)).max + 1, dtype=np.float32)
    scaled = (values - np.float32(lo)) * np.float32(255.0 / (hi - lo))
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)


def window_8bit(frame: np.ndarray, window: tuple[float, float] | None) -> np.ndarray:
    """Window a frame to ``uint8`` exactly as :func:`~fluorotrack.imaging.edges.to_8bit`.

    8- and 16-bit frames go through a look-up table applied by a numba kernel (2 ms at
    1344 x 1104 px instead of about 60 ms of float arithmetic on this machine); other types
    use ``to_8bit``.

    Parameters
    ----------
    frame : (H, W) array
        The frame.
    window : (lo, hi) or None
        Intensities mapped to 0 and 255 (None: the frame's 0.5th-99.5th percentiles).

    Returns
    -------
    (H, W) array of uint8
    """
    frame = np.asarray(frame)
    if (window is None or frame.dtype not in (np.uint8, np.uint16)
            or not float(window[1]) > float(window[0])):
        return to_8bit(frame, window=window)
    lut = _lut(frame.dtype.str, float(window[0]), float(window[1]))
    out = np.empty(frame.shape, dtype=np.uint8)
    _apply_lut(np.ascontiguousarray(frame), lut, out)
    return out


@numba.njit(cache=True, nogil=True)
def _apply_lut(image: np.ndarray, lut: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    height, width = image.shape
    for i in range(height):
        for j in range(width):
            out[i, j] = lut[image[i, j]]


def encode_view(image: np.ndarray, trapezoid: np.ndarray | None, fmt: str = "jpeg",
                window: tuple[float, float] | None = None) -> bytes:
    """Window one raw view to 8 bits and encode it.

    Parameters
    ----------
    image : (H, W) array
        Raw frame of one camera.
    trapezoid : (3, 3) array or None
        Raw-to-corrected homography of the camera.
    fmt : {"jpeg", "png"}
        Encoding.
    window : (lo, hi), optional
        Intensities mapped to 0 and 255 (default: the frame's 0.5th-99.5th percentiles).

    Returns
    -------
    bytes
        The encoded image.
    """
    frame = warp_trapezoid(image, trapezoid) if trapezoid is not None else np.asarray(image)
    gray = window_8bit(frame, window)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", gray, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise OSError(f"OpenCV could not encode a {fmt} image of shape {gray.shape}")
    return buf.tobytes()


class FrameCache:
    """Encoded views of a trial's frames, cached and prefetched.

    Parameters
    ----------
    trial : Trial
        The loaded trial (``frames``, ``camera_settings``, ``n_frames``).
    max_bytes : int, optional
        Byte budget of the cache.
    prefetch : int, optional
        Frames encoded ahead and behind in the background (0: none).
    windows : mapping of camera name to (lo, hi), optional
        Grey-level window per camera (absent: each frame's own percentiles).
    """

    def __init__(self, trial: Any, *, max_bytes: int = CACHE_BYTES,
                 prefetch: int = PREFETCH,
                 windows: dict[str, tuple[float, float] | None] | None = None) -> None:
        self.trial = trial
        self.windows = dict(windows or {})
        self.max_bytes = int(max_bytes)
        self.prefetch = int(prefetch)
        self._cache: OrderedDict[tuple[int, str, str], bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self._read_lock = threading.Lock()  # frame sources (video, TIFF) are not thread-safe
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-prefetch")
        self._pending: set[int] = set()
        self._inflight: dict[tuple[int, str], Future] = {}
        self.hits = 0
        self.misses = 0

    def _trapezoid(self, camera: str) -> np.ndarray | None:
        settings = self.trial.camera_settings.get(camera)
        return getattr(settings, "trapezoid", None)

    def _encode_frame(self, frame: int, fmt: str) -> dict[str, bytes]:
        with self._read_lock:
            raw = {c: self.trial.frames[c].read(frame) for c in self.trial.cameras}
        return {c: encode_view(img, self._trapezoid(c), fmt, self.windows.get(c))
                for c, img in raw.items()}

    def _store(self, frame: int, fmt: str, views: dict[str, bytes]) -> None:
        with self._lock:
            for cam, data in views.items():
                key = (frame, cam, fmt)
                if key in self._cache:
                    continue
                self._cache[key] = data
                self._bytes += len(data)
            while self._bytes > self.max_bytes and len(self._cache) > 1:
                _, old = self._cache.popitem(last=False)
                self._bytes -= len(old)

    def cached(self, frame: int, camera: str, fmt: str = "jpeg") -> bytes | None:
        """Return the encoded view when it is in the cache (and mark it recently used)."""
        key = (int(frame), camera, fmt)
        with self._lock:
            data = self._cache.get(key)
            if data is not None:
                self._cache.move_to_end(key)
            return data

    def get(self, frame: int, camera: str, fmt: str = "jpeg") -> bytes:
        """Return one encoded view, from the cache or encoded now (both views at once).

        Parameters
        ----------
        frame : int
            Frame index (checked by the caller).
        camera : str
            Camera name (checked by the caller).
        fmt : {"jpeg", "png"}
            Encoding.

        Returns
        -------
        bytes
        """
        data = self.cached(frame, camera, fmt)
        if data is not None:
            self.hits += 1
        else:
            self.misses += 1
            data = self._views(frame, fmt)[camera]
        if fmt == "jpeg" and self.prefetch > 0:
            self._schedule(frame)
        return data

    def _views(self, frame: int, fmt: str) -> dict[str, bytes]:
        """Encode a frame's views once, however many requests ask for them at the same time.

        The page asks for both views at once; the first request encodes both and the
        others (and a prefetch of the same frame) wait for that result.
        """
        key = (int(frame), fmt)
        with self._lock:
            future = self._inflight.get(key)
            owner = future is None
            if owner:
                future = Future()
                self._inflight[key] = future
        if not owner:
            return future.result()
        try:
            views = self._encode_frame(frame, fmt)
            self._store(frame, fmt, views)
            future.set_result(views)
            return views
        except BaseException as exc:
            future.set_exception(exc)
            raise
        finally:
            with self._lock:
                del self._inflight[key]

    def _schedule(self, frame: int) -> None:
        wanted = []
        for step in range(1, self.prefetch + 1):
            for k in (frame + step, frame - step):
                if 0 <= k < self.trial.n_frames:
                    wanted.append(k)
        for k in wanted:
            if all(self.cached(k, c) is not None for c in self.trial.cameras):
                continue
            with self._lock:
                if k in self._pending:
                    continue
                self._pending.add(k)
            self._pool.submit(self._prefetch_one, k)

    def _prefetch_one(self, frame: int) -> None:
        try:
            if not all(self.cached(frame, c) is not None for c in self.trial.cameras):
                self._views(frame, "jpeg")
        finally:
            with self._lock:
                self._pending.discard(frame)

    def clear(self) -> None:
        """Empty the cache (used by the benchmark to time cold frames)."""
        with self._lock:
            self._cache.clear()
            self._bytes = 0

    def close(self) -> None:
        """Stop the prefetch thread."""
        self._pool.shutdown(wait=False, cancel_futures=True)
