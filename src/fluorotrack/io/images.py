"""Fluoroscopy frames: folders of images, multi-page TIFFs and videos, read lazily.

:func:`open_frames` returns a :class:`FrameSource` that knows how many frames there are and
their size without decoding them; :meth:`FrameSource.read` decodes one frame as a 2D
grayscale array in its native dtype (``uint8``, ``uint16`` or ``float32``).

Supported sources:

- a folder of single-frame images (``.tif``, ``.tiff``, ``.png``, ``.dcm``), ordered by
  *natural* name order (``f2.png`` before ``f10.png``);
- a TIFF file: every page is a frame (one page = one frame);
- a DICOM file (``.dcm``), possibly multi-frame;
- a video (``.avi``, ``.mp4``, ``.mov``, ``.mkv``, ``.wmv``, ``.mpg``, ``.mpeg``) read with
  OpenCV and converted to grayscale. Lossy video codecs change pixel values: prefer image
  folders or TIFF stacks for measurement.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import cv2
import numpy as np
import tifffile

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_path

#: Suffixes of single-frame images accepted in a frame folder.
IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".dcm")
#: Suffixes read as videos.
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".wmv", ".mpg", ".mpeg")


def _natural_key(name: str) -> list[object]:
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", name)]


def _to_native(image: np.ndarray, source: Path) -> np.ndarray:
    """Return ``image`` as 2D grayscale in uint8, uint16 or float32."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[0] in (3, 4) and image.shape[-1] not in (3, 4):
        image = np.moveaxis(image, 0, -1)  # planar (separate) RGB as TIFF stores it
    if image.ndim == 3 and image.shape[-1] in (3, 4):
        rgb = image[..., :3]
        if np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2]):
            image = rgb[..., 0]
        else:
            if rgb.dtype not in (np.uint8, np.uint16, np.float32):
                rgb = rgb.astype(np.float32)
            image = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    elif image.ndim == 3 and image.shape[0] == 1:
        image = image[0]
    if image.ndim != 2:
        raise InputError(f"{source}: not a grayscale image (shape {image.shape})")
    if image.dtype == np.bool_:
        return image.astype(np.uint8) * 255
    if image.dtype in (np.uint8, np.uint16, np.float32):
        return np.ascontiguousarray(image)
    if np.issubdtype(image.dtype, np.integer):
        lo, hi = (int(image.min()), int(image.max())) if image.size else (0, 0)
        if lo >= 0 and hi <= np.iinfo(np.uint16).max:
            return image.astype(np.uint16)
    return image.astype(np.float32)


def _read_tiff_page(path: Path, page: int) -> np.ndarray:
    try:
        return tifffile.imread(path, key=page)
    except Exception as exc:  # tifffile raises many types for corrupt files
        raise InputError(f"{path}: cannot read TIFF page {page}: {exc}") from None


def _read_single(path: Path) -> np.ndarray:
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        image = _read_tiff_page(path, 0)
    elif suffix == ".dcm":
        image = _read_dicom(path)
        if image.ndim == 3 and image.shape[0] == 1:
            image = image[0]
    else:
        try:
            raw = np.fromfile(path, dtype=np.uint8)
        except OSError as exc:
            raise InputError(f"{path}: cannot read image: {exc.strerror}") from None
        image = _imdecode_quietly(raw) if raw.size else None
        if image is None:
            raise InputError(f"{path}: cannot read image (corrupt or not a {suffix} file)")
        if image.ndim == 3:
            image = image[..., ::-1] if image.shape[-1] == 3 else image[..., [2, 1, 0, 3]]
    return _to_native(image, path)


def _imdecode_quietly(raw: np.ndarray) -> np.ndarray | None:
    """``cv2.imdecode`` without OpenCV's own warning lines on stderr for corrupt files."""
    logging = cv2.utils.logging
    level = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_ERROR)
    try:
        return cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    finally:
        logging.setLogLevel(level)


def _read_dicom(path: Path) -> np.ndarray:
    import SimpleITK as sitk

    try:
        return sitk.GetArrayFromImage(sitk.ReadImage(str(path)))
    except RuntimeError:
        raise InputError(f"{path}: cannot read DICOM image") from None


class FrameSource:
    """A sequence of frames of one camera, decoded on demand.

    Attributes
    ----------
    path : Path
        The folder, TIFF, DICOM or video file.
    n_frames : int
        Number of frames.
    shape : tuple of int
        ``(H, W)`` of every frame.
    names : list of str
        One name per frame: the file name for folders, ``<file>#<k>`` for stacks and videos.
    """

    path: Path
    n_frames: int
    shape: tuple[int, int]
    names: list[str]

    def read(self, k: int) -> np.ndarray:
        """Return frame ``k`` (0-based) as a 2D grayscale array in its native dtype.

        Parameters
        ----------
        k : int
            Frame index, ``0 <= k < n_frames``.

        Returns
        -------
        (H, W) array of uint8, uint16 or float32
            The frame.

        Raises
        ------
        IndexError
            ``k`` out of range.
        InputError
            The frame cannot be decoded, or its size differs from :attr:`shape`.
        """
        k = int(k)
        if not 0 <= k < self.n_frames:
            raise IndexError(f"{self.path}: frame {k} out of range (0..{self.n_frames - 1})")
        image = self._read(k)
        if image.shape != self.shape:
            raise InputError(
                f"{self._frame_file(k)}: frame is {image.shape[1]}x{image.shape[0]}, "
                f"but the sequence is {self.shape[1]}x{self.shape[0]} (W x H)"
            )
        return image

    def __len__(self) -> int:
        return self.n_frames

    def _frame_file(self, k: int) -> Path:
        return self.path

    def _read(self, k: int) -> np.ndarray:  # overridden by each kind of source
        raise TypeError(f"{type(self).__name__} cannot read frames")

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(path={str(self.path)!r}, n_frames={self.n_frames}, "
            f"shape={self.shape})"
        )


class FolderFrames(FrameSource):
    """Frames stored one per file in a folder (natural name order)."""

    def __init__(self, path: Path, files: list[Path]) -> None:
        self.path = path
        self.files = files
        self.n_frames = len(files)
        self.names = [f.name for f in files]
        self.shape = _image_shape(files[0])

    def _frame_file(self, k: int) -> Path:
        return self.files[k]

    def _read(self, k: int) -> np.ndarray:
        return _read_single(self.files[k])


class _TiffComplaints(logging.Handler):
    """Collects tifffile's warnings (a broken page chain is logged, not raised)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = re.sub(r"^<[^>]*>\s*", "", record.getMessage())  # drop "<tifffile.X @8>"
        self.messages.append(" ".join(text.split()))


class TiffStackFrames(FrameSource):
    """Frames stored as the pages of one TIFF file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        complaints = _TiffComplaints()
        logger = logging.getLogger("tifffile")
        logger.addHandler(complaints)
        try:
            with tifffile.TiffFile(path) as tif:
                n = len(tif.pages)
                page = tif.pages[0]
                page_shape = (page.imagelength, page.imagewidth)
                size = tif.filehandle.size
                cut = next((k for k, pg in enumerate(tif.pages)
                            if max((o + c for o, c in zip(pg.dataoffsets, pg.databytecounts,
                                                          strict=False)), default=0) > size), None)
        except Exception as exc:
            raise InputError(f"{path}: cannot read TIFF: {exc}") from None
        finally:
            logger.removeHandler(complaints)
        if n == 0:
            raise InputError(f"{path}: TIFF has no pages")
        if cut is not None or complaints.messages:
            where = f"page {cut}" if cut is not None else f"the page after page {n - 1}"
            why = f" ({complaints.messages[0]})" if complaints.messages else ""
            raise InputError(f"{path}: TIFF stack is truncated or corrupt at {where} of "
                             f"{size} bytes{why}; {n} page(s) could be indexed")
        self.n_frames = n
        self.names = [f"{path.name}#{k}" for k in range(n)] if n > 1 else [path.name]
        self.shape = (int(page_shape[0]), int(page_shape[1]))

    def _read(self, k: int) -> np.ndarray:
        return _to_native(_read_tiff_page(self.path, k), self.path)


class DicomFrames(FrameSource):
    """Frames of one (possibly multi-frame) DICOM file."""

    def __init__(self, path: Path) -> None:
        import SimpleITK as sitk

        self.path = path
        reader = sitk.ImageFileReader()
        reader.SetFileName(str(path))
        try:
            reader.ReadImageInformation()
        except RuntimeError:
            raise InputError(f"{path}: cannot read DICOM header") from None
        size = reader.GetSize()
        self.shape = (int(size[1]), int(size[0]))
        self.n_frames = int(size[2]) if len(size) > 2 else 1
        self.names = (
            [f"{path.name}#{k}" for k in range(self.n_frames)] if self.n_frames > 1 else [path.name]
        )
        self._cache: np.ndarray | None = None

    def _read(self, k: int) -> np.ndarray:
        if self._cache is None:
            # SimpleITK decodes the whole file; keep it for the next frames
            self._cache = _read_dicom(self.path)
        data = self._cache
        if data.ndim == 3:
            data = data[k]
        return _to_native(data, self.path)


class VideoFrames(FrameSource):
    """Frames of a video file, read with OpenCV and converted to grayscale."""

    def __init__(self, path: Path) -> None:
        self.path = path
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise InputError(f"{path}: cannot open video")
            n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
            width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        finally:
            cap.release()
        if n <= 0 or width <= 0 or height <= 0:
            raise InputError(f"{path}: video reports no frames")
        self.n_frames = n
        self.shape = (height, width)
        self.names = [f"{path.name}#{k}" for k in range(n)]
        self._cap: cv2.VideoCapture | None = None
        self._next = 0

    def close(self) -> None:
        """Release the video file (reopened by the next :meth:`read`)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def _read(self, k: int) -> np.ndarray:
        # one open capture, read forwards; seek only when frames are read out of order
        if self._cap is None:
            self._cap = cv2.VideoCapture(str(self.path))
            self._next = 0
        if k != self._next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, k)
        ok, frame = self._cap.read()
        self._next = k + 1 if ok else -1
        if not ok or frame is None:
            raise InputError(f"{self.path}: cannot decode video frame {k}")
        if frame.ndim == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        return _to_native(frame, self.path)


def _image_shape(path: Path) -> tuple[int, int]:
    """Return ``(H, W)`` of one image file, reading only its header where possible."""
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        try:
            with tifffile.TiffFile(path) as tif:
                page = tif.pages[0]
                return int(page.imagelength), int(page.imagewidth)
        except Exception as exc:
            raise InputError(f"{path}: cannot read TIFF: {exc}") from None
    if suffix == ".dcm":
        return DicomFrames(path).shape
    image = _read_single(path)
    return int(image.shape[0]), int(image.shape[1])


def open_frames(path: str | os.PathLike[str]) -> FrameSource:
    """Open a sequence of frames without decoding them.

    Parameters
    ----------
    path : path-like
        A folder of images (``.tif``/``.tiff``/``.png``/``.dcm``, natural name order), a TIFF
        (each page a frame), a DICOM file or a video file.

    Returns
    -------
    FrameSource
        Lazy access to the frames.

    Raises
    ------
    InputError
        Missing path, an empty folder, a folder mixing image suffixes, or an unreadable
        header. Pixel data are decoded only by :meth:`FrameSource.read`.
    """
    path = Path(path)
    if path.is_dir():
        files = [
            p
            for p in path.iterdir()
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
        ]
        if not files:
            raise InputError(f"{path}: folder has no images ({', '.join(IMAGE_SUFFIXES)})")
        suffixes = {p.suffix.lower().replace(".tiff", ".tif") for p in files}
        if len(suffixes) > 1:
            raise InputError(f"{path}: folder mixes image types {sorted(suffixes)}")
        files.sort(key=lambda p: _natural_key(p.name))
        return FolderFrames(path, files)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        return TiffStackFrames(path)
    if suffix == ".dcm":
        return DicomFrames(path)
    if suffix in VIDEO_SUFFIXES:
        return VideoFrames(path)
    if suffix == ".png":
        return FolderFrames(path, [path])
    raise InputError(
        f"{path}: unsupported frame source (a folder, .tif/.tiff, .dcm, .png or a video "
        f"{'/'.join(VIDEO_SUFFIXES)})"
    )


def write_tiff16(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write a 2D image as a 16-bit grayscale TIFF (zlib-compressed).

    Parameters
    ----------
    path : path-like
        Output file; its folder is created if needed.
    image : (H, W) array
        Integer images must lie in ``0..65535``; float images are rounded and clipped to
        that range.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"{path}: write_tiff16 needs a 2D image, got shape {image.shape}")
    if np.issubdtype(image.dtype, np.floating):
        if not np.all(np.isfinite(image)):
            raise ValueError(f"{path}: image has non-finite values")
        data = np.clip(np.rint(image), 0, 65535).astype(np.uint16)
    elif np.issubdtype(image.dtype, np.integer) or image.dtype == np.bool_:
        if image.size and (int(image.min()) < 0 or int(image.max()) > 65535):
            raise ValueError(f"{path}: integer image values outside 0..65535")
        data = image.astype(np.uint16)
    else:
        raise ValueError(f"{path}: unsupported image dtype {image.dtype}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, data, photometric="minisblack", compression="zlib")
    return path
