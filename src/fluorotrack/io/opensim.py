"""OpenSim motion files (``.mot``, Storage format version 1) of joint angles and translations.

Layout written (tab separated, as OpenSim's ``Storage`` reads it)::

    <name>
    version=1
    nRows=<F>
    nColumns=<C + 1>
    inDegrees=yes
    endheader
    time<TAB>col1<TAB>col2 ...
    0.000000<TAB>...

Values absent in a frame are written as ``NaN``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text


@dataclass(frozen=True)
class Motion:
    """The content of a ``.mot`` file.

    Attributes
    ----------
    name : str
        First header line.
    time : (F,) array of float
        Time of each row, seconds.
    columns : dict of str to (F,) array of float
        Every column but ``time``, in file order.
    in_degrees : bool
        Whether angles are in degrees (``inDegrees=yes``).
    """

    name: str
    time: np.ndarray
    columns: dict[str, np.ndarray]
    in_degrees: bool


def write_mot(
    path: str | os.PathLike[str],
    time: np.ndarray,
    columns: Mapping[str, np.ndarray],
    *,
    name: str | None = None,
    in_degrees: bool = True,
) -> Path:
    """Write an OpenSim ``.mot`` file.

    Parameters
    ----------
    path : path-like
        Output file; its folder is created.
    time : (F,) array of float
        Seconds.
    columns : mapping of str to (F,) array of float
        Named columns (angles in degrees when ``in_degrees``, translations in the model's
        length unit).
    name : str, optional
        Header name (default: the file stem).
    in_degrees : bool
        Value of ``inDegrees``.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    InputError
        If a column's length differs from ``time`` or a column name holds a tab or newline.
    """
    path = Path(path)
    time = np.asarray(time, dtype=np.float64).ravel()
    names = [str(k) for k in columns]
    data = [np.asarray(v, dtype=np.float64).ravel() for v in columns.values()]
    for col, arr in zip(names, data, strict=True):
        if arr.shape != time.shape:
            raise InputError(f"{path}: column {col} has {arr.size} values for {time.size} times")
        if any(ch in col for ch in "\t\r\n") or col == "":
            raise InputError(f"{path}: invalid column name {col!r}")
    table = np.column_stack([time, *data]) if data else time[:, None]
    lines = [
        name or path.stem,
        "version=1",
        f"nRows={time.size}",
        f"nColumns={len(names) + 1}",
        f"inDegrees={'yes' if in_degrees else 'no'}",
        "endheader",
        "\t".join(["time", *names]),
    ]
    lines += ["\t".join(_fmt(x) for x in row) for row in table]
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _fmt(value: float) -> str:
    return "NaN" if not np.isfinite(value) else repr(float(value))


def read_mot(path: str | os.PathLike[str]) -> Motion:
    """Read an OpenSim ``.mot`` / ``.sto`` file (Storage version 1).

    Raises
    ------
    InputError
        If the file is missing, has no ``endheader`` line, no ``time`` column, or rows whose
        length differs from the column header.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such motion file")
    lines = path.read_text(encoding="utf-8").splitlines()
    try:
        end = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader")
    except StopIteration:
        raise InputError(f"{path}: no 'endheader' line; not an OpenSim motion file") from None
    header = lines[:end]
    name = header[0].strip() if header and "=" not in header[0] else path.stem
    in_degrees = True
    for line in header:
        key, _, value = line.partition("=")
        if key.strip() == "inDegrees":
            in_degrees = value.strip().lower() == "yes"
    if end + 1 >= len(lines):
        raise InputError(f"{path}: no column header after 'endheader'")
    cols = lines[end + 1].split("\t") if "\t" in lines[end + 1] else lines[end + 1].split()
    cols = [c.strip() for c in cols]
    if not cols or cols[0] != "time":
        raise InputError(f"{path}: first column must be 'time', got {cols[:1]}")
    rows = []
    for n, line in enumerate(lines[end + 2 :], start=end + 3):
        if not line.strip():
            continue
        cells = line.split()
        if len(cells) != len(cols):
            raise InputError(f"{path}: line {n} has {len(cells)} values for {len(cols)} columns")
        try:
            rows.append([float(c) for c in cells])
        except ValueError as exc:
            raise InputError(f"{path}: line {n}: {exc}") from None
    table = np.array(rows, dtype=np.float64).reshape(-1, len(cols))
    return Motion(
        name=name,
        time=table[:, 0].copy(),
        columns={c: table[:, i + 1].copy() for i, c in enumerate(cols[1:])},
        in_degrees=in_degrees,
    )
