"""XMALab files: DLT coefficients, rigid-body transformations and frame specifications.

Pixel convention
----------------
XMALab counts pixels from 1 with the y axis up: ``u_x = u + 1`` and ``v_x = H - v`` for a
fluorotrack pixel ``(u, v)`` (0-based, row downwards) in an image of height ``H``. The DLT
coefficients XMALab writes are those of ``P_x = A P`` with ``A = [[1, 0, 1], [0, -1, H],
[0, 0, 1]]``; every reader and writer here converts, so the image height is an argument.

DLT CSV
-------
11 rows, one column per camera, comma-separated, no header (XMALab's
``MergedDlts_Frame<k>.csv`` export): ``u_x = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y +
L11 Z + 1)``, ``v_x`` likewise with ``L5..L8``.

Rigid-body CSV
--------------
XMALab's "export rigid body transformations": one line per frame (frame 1 first), 16 values
per body, optionally a header line and optionally a leading ``Frame`` column (1-based).
Untracked frames hold ``NaN``. The 16 values of a body are its 4x4 transformation read
column by column (OpenGL/Maya order), as XMALab's header names them: ``<body>_R11,
<body>_R12, <body>_R13, <body>_01, <body>_R21, ..., <body>_03, <body>_TX, <body>_TY,
<body>_TZ, <body>_1`` (older XMALab versions wrote ``_TY`` twice; both spellings are read). So
values 0..2 are the first *column* of the rotation, values 12..14 the translation. The
transformation maps body (reference) coordinates to XMALab world (lab) coordinates, i.e. it
is ``tf_world_body`` in the units of the calibration (normally mm). Filtered exports append
``_<f>Hz`` to every column name; it is accepted and ignored.

Frame specification CSV
-----------------------
3D points of a calibration object or of bone beads: a header ``x,y,z`` or ``x,y,z,name``
then one point per line (mm, object or bone-model coordinates).
"""

from __future__ import annotations

import csv
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import dlt_from_projection, projection_from_dlt
from fluorotrack.io._files import atomic_writer

#: Column suffixes of one body in XMALab's rigid-body CSV, in file order.
RIGID_BODY_SUFFIXES = (
    "R11", "R12", "R13", "01", "R21", "R22", "R23", "02",
    "R31", "R32", "R33", "03", "TX", "TY", "TZ", "1",
)  # fmt: skip


def _pixel_flip(image_height: float) -> np.ndarray:
    """Return ``A`` with ``[u_x, v_x, 1] = A [u, v, 1]``."""
    h = float(image_height)
    return np.array([[1.0, 0.0, 1.0], [0.0, -1.0, h], [0.0, 0.0, 1.0]])


def _check_height(image_height: object, where: str) -> float:
    try:
        h = float(image_height)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{where}: image height must be a number, got {image_height!r}") from None
    if not math.isfinite(h) or h <= 0:
        raise InputError(f"{where}: image height must be positive, got {image_height!r}")
    return h


def projection_to_xmalab(P: np.ndarray, image_height: float) -> np.ndarray:
    """Express a fluorotrack ``P`` in XMALab pixels (1-based, y up).

    Parameters
    ----------
    P : (3, 4) array_like
        Projection matrix, fluorotrack pixels.
    image_height : float
        Image height ``H`` in pixels.

    Returns
    -------
    (3, 4) ndarray
        ``A P`` (same scale, same ``w``).
    """
    return _pixel_flip(image_height) @ np.asarray(P, dtype=np.float64)


def projection_from_xmalab(P_x: np.ndarray, image_height: float) -> np.ndarray:
    """Inverse of :func:`projection_to_xmalab`: ``u = u_x - 1``, ``v = H - v_x``.

    Parameters
    ----------
    P_x : (3, 4) array_like
        Projection matrix, XMALab pixels.
    image_height : float
        Image height ``H`` in pixels.

    Returns
    -------
    (3, 4) ndarray
    """
    h = float(image_height)
    a_inv = np.array([[1.0, 0.0, -1.0], [0.0, -1.0, h], [0.0, 0.0, 1.0]])
    return a_inv @ np.asarray(P_x, dtype=np.float64)


def _read_numeric_rows(path: Path, what: str) -> list[list[str]]:
    if not path.is_file():
        raise InputError(f"{path}: no such {what} file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    rows = []
    for line in text.splitlines():
        if line.strip() == "":
            continue
        cells = [cell.strip() for cell in line.split(",")]
        while len(cells) > 1 and cells[-1] == "":
            cells.pop()  # a trailing separator
        rows.append(cells)
    return rows


def _to_float(cell: str, path: Path, line_no: int) -> float:
    try:
        return float(cell)
    except ValueError:
        raise InputError(f"{path}: line {line_no}: {cell!r} is not a number") from None


def read_dlt_csv(
    path: str | os.PathLike[str], image_heights: int | Sequence[int]
) -> list[np.ndarray]:
    """Read an XMALab DLT CSV into one fluorotrack ``P`` per column.

    Parameters
    ----------
    path : path-like
        11 rows, one comma-separated column per camera.
    image_heights : int or sequence of int
        Image height of each camera (one value for all, or one per column).

    Returns
    -------
    list of (3, 4) ndarray
        ``P`` per camera in fluorotrack pixels (``P[2, 3] = 1``).

    Raises
    ------
    InputError
        Missing file, not 11 rows, ragged rows, non-numeric values or a wrong number of
        image heights.
    """
    path = Path(path)
    rows = _read_numeric_rows(path, "DLT")
    if len(rows) != 11:
        raise InputError(f"{path}: a DLT file has 11 rows (one per coefficient), found {len(rows)}")
    n_cols = len(rows[0])
    for i, row in enumerate(rows, start=1):
        if len(row) != n_cols:
            raise InputError(f"{path}: row {i} has {len(row)} values, row 1 has {n_cols}")
    values = np.array([[_to_float(c, path, i) for c in row] for i, row in enumerate(rows, start=1)])
    if not np.all(np.isfinite(values)):
        raise InputError(f"{path}: DLT coefficients must be finite")
    heights = [image_heights] * n_cols if np.isscalar(image_heights) else list(image_heights)  # type: ignore[list-item]
    if len(heights) != n_cols:
        raise InputError(f"{path}: {n_cols} cameras in the file, but {len(heights)} image heights")
    out = []
    for col in range(n_cols):
        h = _check_height(heights[col], f"{path}: column {col + 1}")
        out.append(projection_from_xmalab(projection_from_dlt(values[:, col]), h))
    return out


def read_dlt_column(path: str | os.PathLike[str], column: int, image_height: int) -> np.ndarray:
    """Read one camera (1-based ``column``) of an XMALab DLT CSV.

    Parameters
    ----------
    path : path-like
        The DLT CSV.
    column : int
        1-based column (camera) number.
    image_height : int
        That camera's image height, pixels.

    Returns
    -------
    (3, 4) ndarray
        ``P`` in fluorotrack pixels.
    """
    path = Path(path)
    rows = _read_numeric_rows(path, "DLT")
    n_cols = len(rows[0]) if rows else 0
    if not isinstance(column, int | np.integer) or not 1 <= int(column) <= max(n_cols, 1):
        raise InputError(f"{path}: column {column!r} out of range (1..{n_cols})")
    return read_dlt_csv(path, [image_height] * n_cols)[int(column) - 1]


def write_dlt_csv(
    path: str | os.PathLike[str],
    projections: Sequence[np.ndarray],
    image_heights: int | Sequence[int],
) -> Path:
    """Write fluorotrack projection matrices as an XMALab DLT CSV.

    Parameters
    ----------
    path : path-like
        Output file.
    projections : sequence of (3, 4) array_like
        One ``P`` per camera (fluorotrack pixels); each becomes one column.
    image_heights : int or sequence of int
        Image height per camera.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    projections = [np.asarray(P, dtype=np.float64) for P in projections]
    if not projections:
        raise ValueError(f"{path}: no cameras to write")
    heights = (
        [image_heights] * len(projections) if np.isscalar(image_heights) else list(image_heights)  # type: ignore[list-item]
    )
    if len(heights) != len(projections):
        raise ValueError(f"{path}: {len(projections)} cameras but {len(heights)} image heights")
    columns = []
    for P, h in zip(projections, heights, strict=True):
        h = _check_height(h, str(path))
        columns.append(dlt_from_projection(projection_to_xmalab(P, h)))
    table = np.column_stack(columns)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as fh:
        for row in table:
            fh.write(",".join(repr(float(x)) for x in row) + "\n")
    return path


_SUFFIX_RE = re.compile(
    r"^(?P<name>.+)_(?P<suffix>R11|R12|R13|01|R21|R22|R23|02|R31|R32|R33|03|TX|TY|TZ|1)"
    r"(?:_[^_]*Hz)?$"
)


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_rigid_body_csv(
    path: str | os.PathLike[str], *, names: Sequence[str] | None = None
) -> dict[str, np.ndarray]:
    """Read an XMALab rigid-body transformation CSV.

    Parameters
    ----------
    path : path-like
        The export (one or several bodies, with or without header and frame column).
    names : sequence of str, optional
        Body names to use instead of the header's (required count = bodies in the file).
        Without a header the default names are ``RigidBody001``, ``RigidBody002``, ...

    Returns
    -------
    dict of str to (F, 4, 4) ndarray
        ``tf_world_body`` per frame (frame 0 = XMALab frame 1); NaN where untracked.

    Raises
    ------
    InputError
        Missing file, a column count that is not a multiple of 16 (after an optional frame
        column), non-numeric values, or header names that do not follow XMALab's pattern.
    """
    path = Path(path)
    rows = _read_numeric_rows(path, "rigid-body")
    if not rows:
        raise InputError(f"{path}: empty rigid-body file")
    header: list[str] | None = None
    if not all(_is_number(c) for c in rows[0]):
        header, rows = rows[0], rows[1:]
    n_cols = len(header) if header is not None else len(rows[0]) if rows else 0
    frame_col = False
    if header is not None and header and header[0].lower() == "frame":
        frame_col = True
    elif header is None and n_cols % 16 == 1:
        frame_col = True
    n_values = n_cols - int(frame_col)
    if n_values <= 0 or n_values % 16 != 0:
        raise InputError(
            f"{path}: {n_values} value columns; XMALab writes 16 per rigid body"
            + (" (after the Frame column)" if frame_col else "")
        )
    n_bodies = n_values // 16
    if header is not None:
        found = []
        for b in range(n_bodies):
            cells = header[int(frame_col) + 16 * b : int(frame_col) + 16 * (b + 1)]
            matches = [_SUFFIX_RE.match(c) for c in cells]
            if not all(matches):
                bad = cells[[m is None for m in matches].index(True)]
                raise InputError(f"{path}: header column {bad!r} is not <body>_R11 ... <body>_1")
            found.append(matches[0].group("name"))  # type: ignore[union-attr]
        body_names = found
    else:
        body_names = [f"RigidBody{b + 1:03d}" for b in range(n_bodies)]
    if names is not None:
        if len(names) != n_bodies:
            raise InputError(f"{path}: {n_bodies} bodies in the file, {len(names)} names given")
        body_names = list(names)
    if len(set(body_names)) != len(body_names):
        raise InputError(f"{path}: duplicate body names {body_names}")
    first_line = 2 if header is not None else 1
    data = np.full((len(rows), n_values), np.nan)
    for i, row in enumerate(rows):
        line_no = first_line + i
        if len(row) != n_cols:
            raise InputError(f"{path}: line {line_no}: {len(row)} values, expected {n_cols}")
        cells = row[int(frame_col) :]
        data[i] = [_to_float(c, path, line_no) for c in cells]
    out = {}
    for b, name in enumerate(body_names):
        block = data[:, 16 * b : 16 * (b + 1)].reshape(-1, 4, 4)
        out[name] = np.ascontiguousarray(np.swapaxes(block, 1, 2))
    return out


def write_rigid_body_csv(
    path: str | os.PathLike[str],
    bodies: Mapping[str, np.ndarray],
    *,
    header: bool = True,
    frame_column: bool = False,
) -> Path:
    """Write rigid-body transformations in XMALab's CSV layout.

    Parameters
    ----------
    path : path-like
        Output file.
    bodies : mapping of str to (F, 4, 4) array_like
        ``tf_world_body`` per frame for each body (all with the same F); NaN rows for
        untracked frames are written as ``NaN``.
    header : bool
        Write XMALab's header line.
    frame_column : bool
        Write a leading 1-based ``Frame`` column.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    arrays = {name: np.asarray(tfs, dtype=np.float64) for name, tfs in bodies.items()}
    if not arrays:
        raise ValueError(f"{path}: no bodies to write")
    n_frames = {a.shape[0] for a in arrays.values()}
    if len(n_frames) != 1 or any(a.ndim != 3 or a.shape[1:] != (4, 4) for a in arrays.values()):
        raise ValueError(f"{path}: every body needs an (F, 4, 4) array with the same F")
    (n,) = n_frames
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as fh:
        writer = csv.writer(fh, lineterminator="\n")
        if header:
            cells = ["Frame"] if frame_column else []
            for name in arrays:
                cells += [f"{name}_{s}" for s in RIGID_BODY_SUFFIXES]
            writer.writerow(cells)
        for f in range(n):
            cells = [str(f + 1)] if frame_column else []
            for tfs in arrays.values():
                tf = tfs[f]
                if not np.all(np.isfinite(tf)):
                    cells += ["NaN"] * 16
                else:
                    cells += [repr(float(x)) for x in tf.T.ravel()]
            writer.writerow(cells)
    return path


def read_frame_spec(path: str | os.PathLike[str]) -> tuple[np.ndarray, list[str]]:
    """Read a frame-specification CSV (3D points, header ``x,y,z[,name]``).

    Parameters
    ----------
    path : path-like
        The CSV. A file without a header (numbers on the first line) is accepted too.

    Returns
    -------
    points : (N, 3) ndarray
        Point coordinates, mm.
    names : list of str
        The ``name`` column, or ``"1"``, ``"2"``, ... when there is none.

    Raises
    ------
    InputError
        Missing file, no points, a line without 3 coordinates, non-numeric or non-finite
        coordinates, or duplicate names.
    """
    path = Path(path)
    rows = _read_numeric_rows(path, "frame-specification")
    has_header = bool(rows) and not all(_is_number(c) for c in rows[0][:3])
    if has_header:
        head = [c.lower() for c in rows[0]]
        if head[:3] != ["x", "y", "z"] or len(head) > 4:
            raise InputError(f"{path}: header must be x,y,z or x,y,z,name, got {','.join(rows[0])}")
        rows = rows[1:]
    if not rows:
        raise InputError(f"{path}: no points")
    points = np.empty((len(rows), 3))
    names = []
    for i, row in enumerate(rows):
        line_no = i + 1 + int(has_header)
        if len(row) not in (3, 4):
            raise InputError(
                f"{path}: line {line_no}: expected x,y,z[,name], got {len(row)} values"
            )
        points[i] = [_to_float(c, path, line_no) for c in row[:3]]
        names.append(row[3] if len(row) == 4 else str(i + 1))
    if not np.all(np.isfinite(points)):
        raise InputError(f"{path}: coordinates must be finite")
    if len(set(names)) != len(names):
        raise InputError(f"{path}: duplicate point names")
    return points, names


def write_frame_spec(
    path: str | os.PathLike[str], points: np.ndarray, names: Sequence[str] | None = None
) -> Path:
    """Write a frame-specification CSV (header ``x,y,z`` or ``x,y,z,name``).

    Parameters
    ----------
    path : path-like
        Output file.
    points : (N, 3) array_like
        Coordinates, mm.
    names : sequence of str, optional
        One name per point (adds the ``name`` column).

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"{path}: points must be (N, 3) with N >= 1, got {pts.shape}")
    if names is not None and len(names) != len(pts):
        raise ValueError(f"{path}: {len(pts)} points but {len(names)} names")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["x", "y", "z"] + (["name"] if names is not None else []))
        for i, p in enumerate(pts):
            cells = [repr(float(v)) for v in p]
            if names is not None:
                cells.append(str(names[i]))
            writer.writerow(cells)
    return path
