"""The calibration folder ``fluorotrack-calibration/1``: objects, placements, images, clicks.

Layout (see docs/calibration.md)::

    calibration/
      calibration.toml
      objects/<object>.csv             XMALab frame-spec: x,y,z[,name]; object coordinates
      images/<cam>/<placement>.tif     one image per placement per camera (beads dark)
      references/<cam>/<placement>.csv optional: name,u,v of >= 4 beads (0-based pixels)

:func:`read_calibration` reads and checks the folder; nothing is estimated here. Object
coordinates are in ``units`` (``mm``, ``cm`` or ``m``; converted to mm on reading);
``tf_world_object`` is always in world mm.
"""

from __future__ import annotations

import csv
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io.xmalab import read_frame_spec

__all__ = [
    "FORMAT",
    "UNITS_MM",
    "BeadObject",
    "CalibrationLayout",
    "Placement",
    "read_calibration",
    "read_references",
]

#: Value of the ``format`` key of ``calibration.toml``.
FORMAT = "fluorotrack-calibration/1"

#: Millimetres per unit of the object files.
UNITS_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


@dataclass(frozen=True, eq=False)
class BeadObject:
    """A calibration object: bead centres in its own frame.

    Parameters
    ----------
    name : str
        Object name (``lframe``).
    path : Path
        Its frame-spec CSV.
    points : (N, 3) ndarray
        Bead centres, object frame, mm.
    bead_names : list of str
        One name per bead (the CSV's ``name`` column, or ``"1"``, ``"2"``, ...).
    """

    name: str
    path: Path
    points: np.ndarray
    bead_names: list[str]


@dataclass(frozen=True, eq=False)
class Placement:
    """One pose of an object, imaged by some cameras.

    Parameters
    ----------
    name : str
        Placement name (``lframe_00``).
    object : str
        Name of the object placed.
    tf_world_object : (4, 4) ndarray
        Where the object stood, world mm.
    images : dict of str to Path
        Image file per camera.
    references : dict of str to Path
        Reference-click CSV per camera (may be empty).
    """

    name: str
    object: str
    tf_world_object: np.ndarray
    images: dict[str, Path]
    references: dict[str, Path] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class CalibrationLayout:
    """A read and checked calibration folder.

    Parameters
    ----------
    path : Path
        The ``calibration.toml``.
    cameras : list of str
        Camera names, in file order (possibly restricted by the caller).
    units : str
        Units of the object files as read (``mm``, ``cm`` or ``m``).
    bead_diameter_mm : float or None
        Diameter of the beads, if stated.
    objects : dict of str to BeadObject
    placements : list of Placement
    """

    path: Path
    cameras: list[str]
    units: str
    bead_diameter_mm: float | None
    objects: dict[str, BeadObject]
    placements: list[Placement]

    @property
    def root(self) -> Path:
        """The calibration folder."""
        return self.path.parent

    def world_beads(self, placement: Placement) -> np.ndarray:
        """Return the world positions (N, 3) mm of a placement's beads."""
        obj = self.objects[placement.object]
        tf = placement.tf_world_object
        return obj.points @ tf[:3, :3].T + tf[:3, 3]


def read_references(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read reference-bead clicks: a CSV with header ``name,u,v`` (0-based pixels).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    dict of str to (2,) ndarray
        Pixel position of each named bead, in file order.

    Raises
    ------
    InputError
        A missing file, a missing column, a number that is not one, or a repeated name.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InputError(f"{path}: cannot read reference clicks ({exc.strerror})") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{path}: empty reference-click file (expected header name,u,v)")
    header = [c.strip().lower() for c in rows[0]]
    if not {"name", "u", "v"} <= set(header):
        raise InputError(f"{path}: header must have columns name,u,v, got {','.join(header)}")
    i_name, i_u, i_v = header.index("name"), header.index("u"), header.index("v")
    out: dict[str, np.ndarray] = {}
    for line_no, row in enumerate(rows[1:], start=2):
        try:
            name = row[i_name].strip()
            uv = np.array([float(row[i_u]), float(row[i_v])])
        except (IndexError, ValueError):
            raise InputError(f"{path}: line {line_no}: expected name,u,v") from None
        if name in out:
            raise InputError(f"{path}: line {line_no}: bead {name!r} clicked twice")
        if not np.all(np.isfinite(uv)):
            raise InputError(f"{path}: line {line_no}: u, v must be finite numbers")
        out[name] = uv
    return out


def _rigid(value: object, where: str) -> np.ndarray:
    try:
        tf = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: tf_world_object must be a 4x4 matrix of numbers") from None
    if tf.shape != (4, 4) or not np.all(np.isfinite(tf)):
        raise InputError(f"{where}: tf_world_object must be a finite 4x4 matrix")
    from fluorotrack.geometry.transforms import rigidity_problem

    if rigidity_problem(tf) is not None:
        raise InputError(f"{where}: tf_world_object is not a rigid transform (rotation + mm)")
    return tf


def _file(root: Path, rel: object, where: str) -> Path:
    if not isinstance(rel, str) or not rel:
        raise InputError(f"{where}: expected a relative file path string")
    path = (root / rel).resolve() if not Path(rel).is_absolute() else Path(rel)
    if not path.is_file():
        raise InputError(f"{where}: file {path} does not exist")
    return path


def _bead_objects(path: Path, doc: Mapping[str, object],
                  objects: Mapping[str, str | os.PathLike[str]] | None,
                  scale: float) -> dict[str, BeadObject]:
    """Read the ``[objects]`` of ``calibration.toml`` (and the overriding bead files), in mm."""
    table = doc.get("objects", {})
    if not isinstance(table, dict):
        raise InputError(f"{path}: [objects] must be a table")
    sources: dict[str, Path] = {}
    for name, entry in table.items():
        if not isinstance(entry, dict) or "beads" not in entry:
            raise InputError(f"{path}: objects.{name} needs a beads = \"objects/...csv\" key")
        sources[name] = _file(path.parent, entry["beads"], f"{path}: objects.{name}.beads")
    for name, override in (objects or {}).items():
        override = Path(override)
        if not override.is_file():
            raise InputError(f"{override}: bead file for object {name!r} does not exist")
        sources[name] = override
    bead_objects = {}
    for name, src in sources.items():
        pts, names = read_frame_spec(src)
        if len(pts) == 0:
            raise InputError(f"{src}: object {name!r} has no beads")
        if len(set(names)) != len(names):
            raise InputError(f"{src}: bead names must be unique")
        bead_objects[name] = BeadObject(name, src, np.asarray(pts, float) * scale, list(names))
    return bead_objects


def _placements(path: Path, doc: Mapping[str, object], cams: list[str], file_cams: list[str],
                bead_objects: Mapping[str, BeadObject]) -> list[Placement]:
    """Read the ``[[placements]]`` of ``calibration.toml`` (images of the cameras ``cams``)."""
    raw = doc.get("placements")
    if not isinstance(raw, list) or not raw:
        raise InputError(f"{path}: no [[placements]] (each image set of an object is one)")
    placements: list[Placement] = []
    seen: set[str] = set()
    for k, entry in enumerate(raw):
        where = f"{path}: placements[{k}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: must be a table")
        name = entry.get("name", f"placement_{k:02d}")
        if not isinstance(name, str) or name in seen:
            raise InputError(f"{where}: name must be a unique string, got {name!r}")
        seen.add(name)
        where = f"{path}: placement {name}"
        obj = entry.get("object")
        if obj not in bead_objects:
            raise InputError(f"{where}: unknown object {obj!r} (objects: {sorted(bead_objects)})")
        if "tf_world_object" not in entry:
            raise InputError(f"{where}: tf_world_object (4x4, world mm) is missing")
        tf = _rigid(entry["tf_world_object"], where)
        images_tab = entry.get("images", {})
        refs_tab = entry.get("references", {})
        if not isinstance(images_tab, dict) or not isinstance(refs_tab, dict):
            raise InputError(f"{where}: images and references must be tables {{cam = \"...\"}}")
        for cam in list(images_tab) + list(refs_tab):
            if cam not in file_cams:
                raise InputError(f"{where}: camera {cam!r} is not in cameras = {file_cams}")
        images = {c: _file(path.parent, images_tab[c], f"{where}: images.{c}") for c in cams
                  if c in images_tab}
        refs = {c: _file(path.parent, refs_tab[c], f"{where}: references.{c}") for c in cams
                if c in refs_tab}
        placements.append(Placement(name, obj, tf, images, refs))
    return placements


def read_calibration(
    folder: str | os.PathLike[str],
    *,
    objects: Mapping[str, str | os.PathLike[str]] | None = None,
    cameras: Sequence[str] | None = None,
    units: str | None = None,
) -> CalibrationLayout:
    """Read a ``fluorotrack-calibration/1`` folder.

    Parameters
    ----------
    folder : path-like
        The folder, or its ``calibration.toml``.
    objects : mapping of str to path-like, optional
        Bead files that replace (or add) objects of the folder, by name.
    cameras : sequence of str, optional
        Use only these cameras (default: all of ``cameras`` in the file).
    units : {"mm", "cm", "m"}, optional
        Units of the object files, overriding the file's ``units``.

    Returns
    -------
    CalibrationLayout

    Raises
    ------
    InputError
        A missing or malformed file, an unknown object or camera, a missing image.
    """
    folder = Path(folder)
    path = folder if folder.suffix == ".toml" else folder / "calibration.toml"
    if not path.is_file():
        raise InputError(f"{path}: no calibration.toml (expected a {FORMAT} folder)")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{path}: not a readable TOML file ({exc})") from None
    if doc.get("format") != FORMAT:
        raise InputError(f"{path}: format must be {FORMAT!r}, got {doc.get('format')!r}")
    unit = units if units is not None else doc.get("units", "mm")
    if unit not in UNITS_MM:
        raise InputError(f"{path}: units must be one of {', '.join(UNITS_MM)}, got {unit!r}")
    diameter = doc.get("bead_diameter_mm")
    if diameter is not None and (
        not isinstance(diameter, int | float) or isinstance(diameter, bool) or diameter <= 0
    ):
        raise InputError(f"{path}: bead_diameter_mm must be a positive number")

    file_cams = doc.get("cameras")
    if (
        not isinstance(file_cams, list)
        or not file_cams
        or not all(isinstance(c, str) and c for c in file_cams)
    ):
        raise InputError(f"{path}: cameras must be a non-empty list of camera names")
    if cameras:
        unknown = [c for c in cameras if c not in file_cams]
        if unknown:
            raise InputError(
                f"{path}: camera {unknown[0]!r} is not in cameras = {file_cams}"
            )
        cams = list(cameras)
    else:
        cams = list(file_cams)

    bead_objects = _bead_objects(path, doc, objects, UNITS_MM[unit])

    placements = _placements(path, doc, cams, file_cams, bead_objects)
    for cam in cams:
        if not any(cam in p.images for p in placements):
            raise InputError(f"{path}: camera {cam!r} has no image in any placement")
    return CalibrationLayout(
        path=path,
        cameras=cams,
        units=unit,
        bead_diameter_mm=float(diameter) if diameter is not None else None,
        objects=bead_objects,
        placements=placements,
    )
