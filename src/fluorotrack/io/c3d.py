"""C3D export of bone kinematics: named 3D markers per frame, via ezc3d.

Bones are exported as virtual markers (their anatomical origin and a point on each
anatomical axis, see :func:`fluorotrack.report.exports.bone_markers`), which is what motion
analysis packages (Visual3D, OpenSim, Mokka) read. Coordinates are world mm, stored as
float32 as C3D requires; a marker absent in a frame is written as NaN with residual -1.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError


@dataclass(frozen=True)
class C3DMarkers:
    """Markers read from a C3D file.

    Attributes
    ----------
    labels : list of str
        Marker names, in file order.
    points : (F, M, 3) array of float
        Positions per frame and marker (NaN where absent), in ``units``.
    rate : float
        Frames per second.
    first_frame : int
        Index of the first frame (C3D counts from 1 by convention; we store what was given).
    units : str
        Length unit of ``points`` (``"mm"`` for files written here).
    """

    labels: list[str]
    points: np.ndarray
    rate: float
    first_frame: int
    units: str

    def as_dict(self) -> dict[str, np.ndarray]:
        """Return ``{label: (F, 3) positions}``."""
        return {name: self.points[:, m] for m, name in enumerate(self.labels)}


def write_c3d(
    path: str | os.PathLike[str],
    markers: Mapping[str, np.ndarray],
    rate: float,
    *,
    first_frame: int = 1,
    units: str = "mm",
) -> Path:
    """Write markers to a C3D file.

    Parameters
    ----------
    path : path-like
        Output ``.c3d`` file; its folder is created.
    markers : mapping of str to (F, 3) array
        Positions of each marker per frame; NaN rows are written as missing.
    rate : float
        Frames per second (> 0).
    first_frame : int
        Number of the first frame stored in the header (C3D frames start at 1).
    units : str
        Length unit written to ``POINT:UNITS``.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    InputError
        For no markers, markers of different lengths or shapes other than (F, 3), or a
        non-positive rate.
    """
    path = Path(path)
    if not markers:
        raise InputError(f"{path}: no markers to write")
    if not rate > 0:
        raise InputError(f"{path}: frame rate must be positive, got {rate}")
    labels = [str(k) for k in markers]
    arrays = [np.asarray(v, dtype=np.float64) for v in markers.values()]
    n_frames = arrays[0].shape[0]
    for name, arr in zip(labels, arrays, strict=True):
        if arr.ndim != 2 or arr.shape != (n_frames, 3):
            raise InputError(f"{path}: marker {name} must be ({n_frames}, 3), got {arr.shape}")
    points = np.ones((4, len(labels), n_frames))
    points[:3] = np.stack(arrays, axis=1).transpose(2, 1, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    job = (str(path), labels, points, float(rate), int(first_frame), units)
    if "SimpleITK" in sys.modules:
        # Once SimpleITK's SWIG module is loaded, ezc3d's SWIG wrappers no longer convert
        # size vectors and c3d.write() raises TypeError; write from a fresh interpreter.
        with multiprocessing.get_context("spawn").Pool(1) as pool:
            pool.apply(_write_points, job)
    else:
        _write_points(*job)
    return path


def _write_points(
    path: str, labels: list[str], points: np.ndarray, rate: float, first_frame: int, units: str
) -> None:
    """Write homogeneous ``points`` (4, M, F) with ezc3d (absent markers: NaN, residual -1)."""
    import ezc3d

    n_frames = points.shape[2]
    absent = ~np.all(np.isfinite(points[:3]), axis=0)
    points[:3, absent] = np.nan
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c3d["header"]["points"]["first_frame"] = int(first_frame)
    c3d["data"]["points"] = points
    residuals = np.where(absent, -1.0, 0.0)[None]
    c3d["data"]["meta_points"] = {
        "residuals": residuals,
        "camera_masks": np.zeros((7, len(labels), n_frames), dtype=bool),
    }
    c3d.write(path)


def read_c3d(path: str | os.PathLike[str]) -> C3DMarkers:
    """Read the 3D points of a C3D file.

    Raises
    ------
    InputError
        If the file does not exist or is not a readable C3D file.
    """
    import ezc3d

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such C3D file")
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises plain RuntimeError/ValueError on bad files
        raise InputError(f"{path}: not a readable C3D file ({exc})") from exc
    point = c3d["parameters"]["POINT"]
    labels = [str(x) for x in point["LABELS"]["value"]]
    pts = np.asarray(c3d["data"]["points"], dtype=np.float64)[:3].transpose(2, 1, 0)
    units_value = point["UNITS"]["value"] if "UNITS" in point else []
    return C3DMarkers(
        labels=labels,
        points=np.ascontiguousarray(pts),
        rate=float(point["RATE"]["value"][0]),
        first_frame=int(c3d["header"]["points"]["first_frame"]),
        units=str(units_value[0]) if len(units_value) else "",
    )
