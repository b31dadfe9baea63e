"""Autoscoper ``.tra`` tracking files: one 4x4 pose per frame and line.

Each line holds the 16 entries of one frame's 4x4 transformation, comma-separated (Autoscoper
can also write spaces; both are read). *Row order* (Autoscoper's default export) lists the
matrix row by row, ``m00 m01 m02 m03 m10 ... m33``; *column order* lists it column by column.
An untracked frame is a line of ``NaN``. Line 1 is frame 0. Translations are in mm unless
the file was exported "in cm" (``length_scale=10``).

The pose maps the tracked volume's (bone's) coordinates to world coordinates, i.e. it is
``tf_world_bone`` when the bone model's coordinates are those of the volume Autoscoper
tracked.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text

#: The two layouts of the 16 values of a line.
ORDERS = ("row", "column")
_SEPARATORS = re.compile(r"[,\s]+")


def _check_order(order: str) -> str:
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    return order


def read_tra(
    path: str | os.PathLike[str], *, order: str = "row", length_scale: float = 1.0
) -> np.ndarray:
    """Read an Autoscoper ``.tra`` file.

    Parameters
    ----------
    path : path-like
        The file.
    order : {"row", "column"}
        Layout of the 16 values of a line.
    length_scale : float
        mm per length unit of the file (10 for a file exported in cm).

    Returns
    -------
    (F, 4, 4) ndarray
        One transform per line; all NaN for untracked frames (a line with any NaN).

    Raises
    ------
    InputError
        Missing file, a line without 16 numbers, or a tracked frame whose last row is not
        ``0 0 0 1`` (the message suggests the other order when that one fits).
    """
    _check_order(order)
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such .tra file")
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    rows = []
    for line_no, line in enumerate(lines, start=1):
        text = line.strip()
        if text == "":
            continue
        cells = [c for c in _SEPARATORS.split(text) if c]
        if len(cells) != 16:
            raise InputError(f"{path}: line {line_no}: {len(cells)} values, expected 16")
        try:
            values = np.array([float(c) for c in cells])
        except ValueError:
            raise InputError(f"{path}: line {line_no}: values must be numbers or NaN") from None
        tf = values.reshape(4, 4)
        if order == "column":
            tf = tf.T
        if np.any(np.isnan(tf)):
            rows.append(np.full((4, 4), np.nan))
            continue
        if np.max(np.abs(tf[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-6:
            other = "column" if order == "row" else "row"
            alt = tf.T
            hint = (
                f" (it reads as {other} order: use order={other!r})"
                if np.max(np.abs(alt[3] - [0.0, 0.0, 0.0, 1.0])) <= 1e-6
                else ""
            )
            raise InputError(
                f"{path}: line {line_no}: the last matrix row is not 0 0 0 1 in {order} order{hint}"
            )
        tf = tf.copy()
        tf[:3, 3] *= float(length_scale)
        rows.append(tf)
    if not rows:
        raise InputError(f"{path}: no frames")
    return np.stack(rows)


def write_tra(
    path: str | os.PathLike[str],
    tfs: np.ndarray,
    *,
    order: str = "row",
    length_scale: float = 1.0,
) -> Path:
    """Write an Autoscoper ``.tra`` file.

    Parameters
    ----------
    path : path-like
        Output file.
    tfs : (F, 4, 4) array_like
        One transform per frame; frames with any NaN are written as 16 ``NaN``.
    order : {"row", "column"}
        Layout of the 16 values of a line.
    length_scale : float
        mm per length unit of the file.

    Returns
    -------
    Path
        The file written.
    """
    _check_order(order)
    path = Path(path)
    arr = np.asarray(tfs, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ValueError(f"{path}: tfs must be (F, 4, 4), got {arr.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    for tf in arr:
        if np.any(~np.isfinite(tf)):
            lines.append(",".join(["NaN"] * 16))
            continue
        tf = tf.copy()
        tf[:3, 3] /= float(length_scale)
        values = tf.ravel() if order == "row" else tf.T.ravel()
        lines.append(",".join(repr(float(x)) for x in values))
    atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))
    return path
