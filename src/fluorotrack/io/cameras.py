"""Cameras TOML: the ``[cameras.NAME]`` tables of projection, image size and trapezoid.

One reader (:func:`read_cameras_toml`) and one writer (:func:`cameras_table`,
:func:`dumps_cameras_toml`, :func:`write_cameras_toml`) of the camera block that
``fluorotrack calibrate`` writes (``cameras.toml``), ``fluorotrack convert`` reads and writes,
the simulator writes as its truth (``truth/cameras.toml``) and a ``trial.toml`` holds::

    [cameras.cam1]
    projection = [[...], [...], [...]]    # 3 x 4, world mm -> pixels
    width = 672                            # optional, pixels
    height = 552                           # optional
    trapezoid = [[...], [...], [...]]     # optional 3 x 3 homography, raw -> corrected pixels

Matrices are written one row a line at full float precision (``repr``).
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError


@dataclass(frozen=True)
class CameraEntry:
    """One ``[cameras.NAME]`` table.

    Attributes
    ----------
    name : str
    projection : (3, 4) ndarray
    width, height : int or None
        Image size in pixels, when known.
    trapezoid : (3, 3) ndarray or None
        Raw -> corrected pixels homography (trapezoid correction).
    """

    name: str
    projection: np.ndarray
    width: int | None = None
    height: int | None = None
    trapezoid: np.ndarray | None = None


def cameras_table(entries: Mapping[str, CameraEntry] | list[CameraEntry]) -> dict[str, Any]:
    """Return the ``{"cameras": {NAME: {...}}}`` TOML document of ``entries`` (plain lists).

    Keys in the order projection, width, height, trapezoid; sizes and trapezoid only when set.
    """
    items = entries.values() if isinstance(entries, Mapping) else entries
    doc: dict[str, Any] = {}
    for cam in items:
        table: dict[str, Any] = {"projection": np.asarray(cam.projection, float).tolist()}
        if cam.width is not None:
            table["width"] = int(cam.width)
        if cam.height is not None:
            table["height"] = int(cam.height)
        if cam.trapezoid is not None:
            table["trapezoid"] = np.asarray(cam.trapezoid, float).tolist()
        doc[cam.name] = table
    return {"cameras": doc}


def dumps_cameras_toml(entries: Mapping[str, CameraEntry] | list[CameraEntry], *,
                       header: str = "") -> str:
    """Return cameras TOML text: ``header`` (comment lines, ``#`` added) then the tables."""
    from fluorotrack.io.toml_text import dumps_toml

    comment = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    text = comment + dumps_toml(cameras_table(entries))
    tomllib.loads(text)  # the block must stay valid TOML
    return text


def write_cameras_toml(path: str | os.PathLike[str],
                       entries: Mapping[str, CameraEntry] | list[CameraEntry], *,
                       header: str = "") -> Path:
    """Write :func:`dumps_cameras_toml` to ``path`` atomically (folder created); return it."""
    from fluorotrack.io._files import atomic_write_text

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, dumps_cameras_toml(entries, header=header))
    return path


def _matrix(path: Path, name: str, key: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        m = np.zeros(0)
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise InputError(f"{path}: [cameras.{name}] {key}: must be a finite "
                         f"{shape[0]}x{shape[1]} array")
    return m


def read_cameras_toml(path: str | os.PathLike[str]) -> dict[str, CameraEntry]:
    """Read the ``[cameras.NAME]`` tables of a cameras TOML file.

    Raises
    ------
    InputError
        A missing file, invalid TOML, no camera table, or a malformed key (named with the
        file and the table).
    """
    from fluorotrack.io.toml_text import read_toml

    path = Path(path)
    return cameras_from_doc(read_toml(path), path)


def cameras_from_doc(doc: Mapping[str, Any], path: Path) -> dict[str, CameraEntry]:
    """Return the camera entries of a parsed cameras TOML document (``path`` names errors)."""
    cams = doc.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise InputError(f"{path}: [cameras]: no [cameras.NAME] tables")
    out: dict[str, CameraEntry] = {}
    for name, table in cams.items():
        if not isinstance(table, dict) or "projection" not in table:
            raise InputError(f"{path}: [cameras.{name}] projection: missing")
        P = _matrix(path, name, "projection", table["projection"], (3, 4))
        size = []
        for key in ("width", "height"):
            value = table.get(key)
            if value is not None and (not isinstance(value, int) or value <= 0):
                raise InputError(f"{path}: [cameras.{name}] {key}: must be a positive integer")
            size.append(value)
        trapezoid = None
        if "trapezoid" in table:
            trapezoid = _matrix(path, name, "trapezoid", table["trapezoid"], (3, 3))
        out[name] = CameraEntry(name, P, size[0], size[1], trapezoid)
    return out
