"""``picks.csv``: landmarks picked on a bone model and in the views (``fluorotrack-picks/1``).

Plain CSV with a header line and one row per landmark and camera::

    frame,bone,landmark,x,y,z,camera,u,v

``x, y, z`` are the landmark in the bone's model (mesh) coordinates, mm; ``u, v`` its pixel
in that camera's frame ``frame`` (fluorotrack pixels: ``u`` column, ``v`` row downward,
(0, 0) the centre of the top-left pixel; images as read, before trapezoid correction). A
landmark seen in two cameras has two rows with the same ``x, y, z``. ``fluorotrack init
--picks`` triangulates every landmark seen in two or more views and fits the bone's pose
to three or more of them (``docs/initialization.md``). Full layout:
``docs/file-formats.md``.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text

#: Version of the picks contract documented in ``docs/file-formats.md``.
PICKS_FORMAT = "fluorotrack-picks/1"
#: The header line of every picks.csv.
PICKS_HEADER: list[str] = ["frame", "bone", "landmark", "x", "y", "z", "camera", "u", "v"]
#: Largest disagreement (mm) between the model points of one landmark's rows.
MODEL_POINT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Pick:
    """One row: a model landmark and its pixel in one camera.

    Attributes
    ----------
    frame : int
        0-based frame index the pixels belong to.
    bone : str
        Bone name, as in the trial.
    landmark : str
        Landmark name, unique per bone.
    model_point : (3,) ndarray
        Model coordinates, mm.
    camera : str
        Camera name, as in the trial.
    uv : (2,) ndarray
        Pixel (u, v).
    """

    frame: int
    bone: str
    landmark: str
    model_point: np.ndarray
    camera: str
    uv: np.ndarray


@dataclass(frozen=True)
class BonePicks:
    """The picks of one bone in one frame, grouped by landmark.

    Attributes
    ----------
    bone : str
        Bone name.
    frame : int
        Frame index.
    landmarks : list of str
        Landmark names in file order.
    model_points : (N, 3) ndarray
        Model coordinates of each landmark, mm.
    pixels : dict of str to (N, 2) ndarray
        Per camera, the pixel of each landmark (NaN where that camera has no row).
    """

    bone: str
    frame: int
    landmarks: list[str]
    model_points: np.ndarray
    pixels: dict[str, np.ndarray]

    def seen_in(self, minimum: int = 2) -> np.ndarray:
        """Boolean mask of the landmarks with a pixel in at least ``minimum`` cameras."""
        if not self.pixels:
            return np.zeros(len(self.landmarks), dtype=bool)
        count = sum(np.all(np.isfinite(p), axis=1).astype(int) for p in self.pixels.values())
        return np.asarray(count >= minimum)


def _number(path: Path, line: int, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{path}: line {line}: {name} {text!r} is not a number") from None
    if not np.isfinite(value):
        raise InputError(f"{path}: line {line}: {name} must be finite")
    return value


def read_picks_csv(path: str | os.PathLike[str]) -> list[Pick]:
    """Read a picks.csv.

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    list of Pick
        In file order.

    Raises
    ------
    InputError
        Wrong header, a malformed row, a (frame, bone, landmark, camera) given twice, or
        one landmark with different model points in its rows.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or [c.strip() for c in rows[0]] != PICKS_HEADER:
        raise InputError(
            f"{path}: not a picks.csv ({PICKS_FORMAT}): the header must be {','.join(PICKS_HEADER)}"
        )
    picks: list[Pick] = []
    seen: set[tuple[int, str, str, str]] = set()
    model: dict[tuple[int, str, str], np.ndarray] = {}
    for line, cells in enumerate(rows[1:], start=2):
        if not cells or all(c.strip() == "" for c in cells):
            continue
        if len(cells) != len(PICKS_HEADER):
            raise InputError(
                f"{path}: line {line}: {len(cells)} values, expected {len(PICKS_HEADER)}"
            )
        cells = [c.strip() for c in cells]
        try:
            frame = int(cells[0])
        except ValueError:
            raise InputError(f"{path}: line {line}: frame {cells[0]!r} is not an integer") from None
        if frame < 0:
            raise InputError(f"{path}: line {line}: frame {frame} is negative (0-based)")
        bone, landmark, camera = cells[1], cells[2], cells[6]
        for name, value in (("bone", bone), ("landmark", landmark), ("camera", camera)):
            if value == "":
                raise InputError(f"{path}: line {line}: empty {name}")
        point = np.array([_number(path, line, k, cells[3 + i]) for i, k in enumerate("xyz")])
        uv = np.array([_number(path, line, k, cells[7 + i]) for i, k in enumerate("uv")])
        key = (frame, bone, landmark, camera)
        if key in seen:
            raise InputError(
                f"{path}: line {line}: landmark {landmark} of {bone} in camera {camera}, "
                f"frame {frame} is given twice"
            )
        seen.add(key)
        first = model.setdefault((frame, bone, landmark), point)
        if np.max(np.abs(first - point)) > MODEL_POINT_TOLERANCE:
            raise InputError(
                f"{path}: line {line}: landmark {landmark} of {bone} has another model point "
                "than in an earlier row"
            )
        picks.append(Pick(frame, bone, landmark, point, camera, uv))
    return picks


def group_picks(picks: Iterable[Pick], cameras: Iterable[str]) -> dict[tuple[int, str], BonePicks]:
    """Group picks by (frame, bone), landmarks in file order, pixels per camera.

    Parameters
    ----------
    picks : iterable of Pick
        From :func:`read_picks_csv`.
    cameras : iterable of str
        The trial's cameras (every one gets a pixel array, NaN where not picked).

    Returns
    -------
    dict of (int, str) to BonePicks
    """
    cams = list(cameras)
    grouped: dict[tuple[int, str], dict[str, tuple[np.ndarray, dict[str, np.ndarray]]]] = {}
    for p in picks:
        per = grouped.setdefault((p.frame, p.bone), {})
        entry = per.setdefault(p.landmark, (p.model_point, {}))
        entry[1][p.camera] = p.uv
    out: dict[tuple[int, str], BonePicks] = {}
    for (frame, bone), per in grouped.items():
        names = list(per)
        points = np.array([per[n][0] for n in names], dtype=np.float64).reshape(-1, 3)
        pixels = {
            c: np.array([per[n][1].get(c, (np.nan, np.nan)) for n in names], dtype=np.float64)
            for c in cams
        }
        out[(frame, bone)] = BonePicks(bone, frame, names, points, pixels)
    return out


def write_picks_csv(path: str | os.PathLike[str], picks: Iterable[Pick]) -> Path:
    """Write picks to a picks.csv (atomically, overwriting it).

    Parameters
    ----------
    path : path-like
        Output file; its folder is created if needed.
    picks : iterable of Pick
        Rows in the order to write.

    Returns
    -------
    Path
    """
    path = Path(path)
    lines = [",".join(PICKS_HEADER)]
    for p in picks:
        for name in (p.bone, p.landmark, p.camera):
            if name == "" or any(ch in name for ch in ',"\n\r'):
                raise ValueError(f"picks.csv: invalid name {name!r}")
        x, y, z = (repr(float(v)) for v in p.model_point)
        u, v = (repr(float(c)) for c in p.uv)
        lines.append(",".join([str(int(p.frame)), p.bone, p.landmark, x, y, z, p.camera, u, v]))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
