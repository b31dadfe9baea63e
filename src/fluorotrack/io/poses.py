"""``poses.csv``: one row per solved (frame, bone), contract ``fluorotrack-poses/1``.

The file is plain CSV with a header line::

    frame,bone,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23[,extra columns...]

``m00..m23`` are the top three rows of ``tf_world_bone`` (row-major, mm); the fourth row is
always ``0, 0, 0, 1`` and is not stored. Frames are 0-based. A frame that was not solved for a
bone has no row: nothing is ever made up. Extra columns (``score``, ``status``, ...) follow
the matrix; their values are read back as ``float`` when they parse as a number, else as
``str`` (an empty cell reads as ``""``).

Writers print floats with :func:`repr`, which round-trips exactly. :class:`PoseCsvAppender`
writes one frame at a time and flushes and fsyncs after each, so that a tracking run killed
half-way leaves a file that :func:`read_complete_frames` reads up to the last complete frame.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import rotation_problem
from fluorotrack.io._files import atomic_writer

#: Version of the poses.csv contract documented in ``docs/conventions.md``.
POSES_FORMAT = "fluorotrack-poses/1"

#: The fixed leading columns of every poses.csv.
POSES_HEADER: list[str] = ["frame", "bone"] + [f"m{r}{c}" for r in range(3) for c in range(4)]



@dataclass
class PoseRow:
    """One row of a poses.csv: the pose of one bone in one frame.

    Parameters
    ----------
    frame : int
        0-based frame index.
    bone : str
        Bone name, as in the trial.
    tf_world_bone : (4, 4) array of float
        Maps bone-model (mesh) coordinates, mm, to world mm.
    extra : dict of str to str or float
        Values of the extra columns (``score``, ``status``, ...).
    """

    frame: int
    bone: str
    tf_world_bone: np.ndarray
    extra: dict[str, str | float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.frame = int(self.frame)
        self.tf_world_bone = np.asarray(self.tf_world_bone, dtype=np.float64)
        if self.tf_world_bone.shape != (4, 4):
            raise ValueError(
                f"PoseRow {self.bone}@{self.frame}: tf_world_bone must be (4, 4), "
                f"got {self.tf_world_bone.shape}"
            )


def _format_value(value: object) -> str:
    if isinstance(value, str):
        return value.replace("\r", " ").replace("\n", " ")  # one line per row
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))
    raise TypeError(f"poses.csv: cannot write a value of type {type(value).__name__}")


def _parse_extra(text: str) -> str | float:
    if text.strip() == "":
        return text
    try:
        return float(text)
    except ValueError:
        return text


#: Characters a bone or camera name may not hold: CSV separators and quotes, the ``A|B``
#: pair separator of penetration keys, and path separators.
FORBIDDEN_NAME_CHARS = ',"|/\\'


def name_problem(name: str) -> str | None:
    """Return why ``name`` cannot name a bone or camera (None when it can).

    A name is written unquoted in ``poses.csv`` rows, in ``frames.jsonl`` keys such as
    ``"A|B"`` and in file names, so it must be non-empty, printable, without surrounding
    spaces and without any of :data:`FORBIDDEN_NAME_CHARS`.
    """
    if not isinstance(name, str) or name == "":
        return "is empty"
    if name != name.strip():
        return "has leading or trailing spaces"
    bad = sorted({ch for ch in name if ch in FORBIDDEN_NAME_CHARS or not ch.isprintable()})
    if bad:
        return f"holds {', '.join(repr(ch) for ch in bad)} (not allowed in a name)"
    return None


def _row_cells(row: PoseRow, extra_columns: Sequence[str]) -> list[str]:
    problem = name_problem(row.bone)
    if problem:
        raise InputError(f"poses.csv: bone name {row.bone!r} {problem}")
    tf = row.tf_world_bone
    cells = [str(row.frame), row.bone]
    cells += [repr(float(x)) for x in tf[:3, :].ravel()]
    for name in extra_columns:
        cells.append(_format_value(row.extra[name]) if name in row.extra else "")
    return cells


def _check_columns(extra_columns: Sequence[str]) -> list[str]:
    columns = [str(c) for c in extra_columns]
    for name in columns:
        if name in POSES_HEADER:
            raise ValueError(f"poses.csv: extra column {name!r} clashes with the fixed header")
        if name == "" or any(ch in name for ch in ',"\n\r'):
            raise ValueError(f"poses.csv: invalid extra column name {name!r}")
    if len(set(columns)) != len(columns):
        raise ValueError(f"poses.csv: duplicate extra columns in {columns}")
    return columns


def _lines(rows: Iterable[PoseRow], extra_columns: Sequence[str]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    for row in rows:
        writer.writerow(_row_cells(row, extra_columns))
    return buffer.getvalue()


def _header_line(extra_columns: Sequence[str]) -> str:
    return ",".join(POSES_HEADER + list(extra_columns)) + "\n"


def write_poses_csv(
    path: str | os.PathLike[str], rows: Iterable[PoseRow], extra_columns: Sequence[str] = ()
) -> Path:
    """Write pose rows to a poses.csv (overwriting it).

    Parameters
    ----------
    path : path-like
        Output file; its folder is created if needed.
    rows : iterable of PoseRow
        Rows in the order to write (by convention sorted by frame, then bone).
    extra_columns : sequence of str
        Extra columns after the matrix, in this order. Keys of ``row.extra`` not listed are
        appended in first-seen order, so that no value is lost. Missing values are left empty.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    rows = list(rows)
    columns = list(extra_columns)
    for row in rows:
        for key in row.extra:
            if key not in columns:
                columns.append(key)
    columns = _check_columns(columns)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as fh:
        fh.write(_header_line(columns))
        fh.write(_lines(rows, columns))
    return path


def _parse_header(path: Path, header: list[str]) -> list[str]:
    if header[: len(POSES_HEADER)] != POSES_HEADER:
        raise InputError(
            f"{path}: not a poses.csv ({POSES_FORMAT}): the header must start with "
            f"{','.join(POSES_HEADER)}"
        )
    return header[len(POSES_HEADER) :]


def _parse_row(path: Path, line_no: int, cells: list[str], extra_columns: list[str]) -> PoseRow:
    expected = len(POSES_HEADER) + len(extra_columns)
    if len(cells) != expected:
        raise InputError(f"{path}: line {line_no}: {len(cells)} values, expected {expected}")
    try:
        frame = int(cells[0])
    except ValueError:
        raise InputError(f"{path}: line {line_no}: frame {cells[0]!r} is not an integer") from None
    if frame < 0:
        raise InputError(f"{path}: line {line_no}: frame {frame} is negative (frames are 0-based)")
    bone = cells[1]
    if bone == "":
        raise InputError(f"{path}: line {line_no}: empty bone name")
    try:
        values = np.array([float(x) for x in cells[2:14]], dtype=np.float64)
    except ValueError:
        raise InputError(f"{path}: line {line_no}: matrix entries must be numbers") from None
    if not np.all(np.isfinite(values)):
        raise InputError(f"{path}: line {line_no}: matrix entries must be finite")
    tf = np.eye(4)
    tf[:3, :] = values.reshape(3, 4)
    rot = tf[:3, :3]
    if rotation_problem(rot) is not None:
        raise InputError(
            f"{path}: line {line_no}: the rotation of {bone}@{frame} is not a proper rotation"
        )
    extra = {name: _parse_extra(text) for name, text in zip(extra_columns, cells[14:], strict=True)}
    return PoseRow(frame=frame, bone=bone, tf_world_bone=tf, extra=extra)


def _cells(path: Path, line_no: int, line: str) -> list[str]:
    """Split one CSV line; a stray carriage return or quote is the file's fault."""
    try:
        return next(csv.reader([line.rstrip("\r")]))
    except csv.Error as exc:
        raise InputError(f"{path}: line {line_no}: not a CSV row ({exc})") from None


def _read(path: Path, *, tolerate_truncation: bool) -> tuple[list[PoseRow], list[str], int]:
    """Parse ``path``; return rows, extra columns and the byte length of the part kept."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a poses.csv file")
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        data = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (UTF-8)") from None
    parts = data.split("\n")
    complete, tail = parts[:-1], parts[-1]
    if not tolerate_truncation and tail.strip() != "":
        complete, tail = parts, ""
    if not complete:
        if tolerate_truncation:
            return [], [], 0
        raise InputError(f"{path}: empty file (no header line)")
    extra_columns = _parse_header(path, _cells(path, 1, complete[0]))
    offset = len(complete[0].encode("utf-8")) + 1
    rows: list[PoseRow] = []
    ends: list[int] = []  # byte offset after each row's line
    kept = offset
    for line_no, line in enumerate(complete[1:], start=2):
        offset += len(line.encode("utf-8")) + 1
        if line.strip() == "":
            continue
        cells = _cells(path, line_no, line)
        rows.append(_parse_row(path, line_no, cells, extra_columns))
        ends.append(offset)
    if ends:
        kept = ends[-1]
    if tolerate_truncation and tail != "" and rows:
        # The interrupted write may have begun with complete lines of the same frame: drop
        # that frame whole unless the cut line visibly starts another frame.
        cut_frame = tail.split(",", 1)[0] if "," in tail else None
        last = rows[-1].frame
        if cut_frame is None or cut_frame == str(last):
            n_keep = len(rows)
            while n_keep > 0 and rows[n_keep - 1].frame == last:
                n_keep -= 1
            rows = rows[:n_keep]
            kept = ends[n_keep - 1] if n_keep > 0 else len(complete[0].encode("utf-8")) + 1
    seen: set[tuple[int, str]] = set()
    for row in rows:
        key = (row.frame, row.bone)
        if key in seen:
            raise InputError(f"{path}: bone {row.bone} appears twice in frame {row.frame}")
        seen.add(key)
    return rows, extra_columns, kept


def read_poses_csv(path: str | os.PathLike[str]) -> list[PoseRow]:
    """Read a poses.csv.

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    list of PoseRow
        Rows in file order.

    Raises
    ------
    InputError
        Missing file, wrong header, a malformed or non-rigid row, or a (frame, bone) pair
        given twice.
    """
    rows, _, _ = _read(Path(path), tolerate_truncation=False)
    return rows


def read_complete_frames(path: str | os.PathLike[str]) -> list[PoseRow]:
    """Read the complete frames of a poses.csv that may have been cut off mid-write.

    A trailing line without its newline (or one that does not parse) marks an interrupted
    write: it is dropped together with the other rows of its frame. A missing file or one
    without a complete header reads as no rows. Used to resume tracking. (A write cut exactly
    at a line end cannot be told from a frame whose other bones were not solved; each frame is
    written in one call, which makes that case unlikely.)

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    list of PoseRow
        Rows of every complete frame, in file order.
    """
    path = Path(path)
    if not path.exists():
        return []
    rows, _, _ = _read(path, tolerate_truncation=True)
    return rows


def poses_by_bone(rows: Iterable[PoseRow]) -> dict[str, dict[int, np.ndarray]]:
    """Group rows as ``{bone: {frame: tf_world_bone}}`` (bones in first-seen order).

    Parameters
    ----------
    rows : iterable of PoseRow
        Rows, e.g. from :func:`read_poses_csv`.

    Returns
    -------
    dict
        Per bone, the (4, 4) pose of each solved frame, frames sorted.
    """
    grouped: dict[str, dict[int, np.ndarray]] = {}
    for row in rows:
        grouped.setdefault(row.bone, {})[row.frame] = row.tf_world_bone
    return {bone: dict(sorted(frames.items())) for bone, frames in grouped.items()}


class PoseCsvAppender:
    """Append frames to a poses.csv, durably, one frame at a time.

    If the file exists its header must match (same extra columns): a cut-off trailing frame
    is removed and new rows go after the complete ones (resume). Otherwise the file is created
    with its header. Each :meth:`append` writes its rows in one write, then flushes and fsyncs.

    Parameters
    ----------
    path : path-like
        The poses.csv.
    extra_columns : sequence of str
        Extra columns after the matrix.
    overwrite : bool
        Start a new file even if one exists.

    Attributes
    ----------
    existing : list of PoseRow
        The complete rows already in the file when it was opened (empty for a new file).

    Examples
    --------
    >>> with PoseCsvAppender(path, ["score", "status"]) as out:  # doctest: +SKIP
    ...     out.append([PoseRow(0, "L1", tf, {"score": 1.7, "status": "ok"})])
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        extra_columns: Sequence[str] = (),
        *,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        self.extra_columns = _check_columns(extra_columns)
        self.existing: list[PoseRow] = []
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() and not overwrite and self.path.stat().st_size > 0:
            rows, columns, kept = _read(self.path, tolerate_truncation=True)
            if kept == 0:
                self._fh = open(self.path, "w", encoding="utf-8", newline="")
                self._write(_header_line(self.extra_columns))
            else:
                if columns != self.extra_columns:
                    raise InputError(
                        f"{self.path}: existing extra columns {columns} differ from "
                        f"{self.extra_columns}; remove the file or use another output"
                    )
                self.existing = rows
                with open(self.path, "r+b") as raw:
                    raw.truncate(kept)
                self._fh = open(self.path, "a", encoding="utf-8", newline="")
        else:
            self._fh = open(self.path, "w", encoding="utf-8", newline="")
            self._write(_header_line(self.extra_columns))

    def _write(self, text: str) -> None:
        self._fh.write(text)
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, rows: Iterable[PoseRow]) -> None:
        """Write the rows of one frame, then flush and fsync.

        Parameters
        ----------
        rows : iterable of PoseRow
            Rows to add; their ``extra`` keys must be among the appender's extra columns.
        """
        rows = list(rows)
        for row in rows:
            unknown = [k for k in row.extra if k not in self.extra_columns]
            if unknown:
                raise ValueError(f"{self.path}: extra values {unknown} have no column")
        if rows:
            self._write(_lines(rows, self.extra_columns))

    def close(self) -> None:
        """Close the file."""
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> PoseCsvAppender:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def rows_from_poses(
    poses: dict[str, dict[int, np.ndarray]],
) -> list[PoseRow]:
    """Turn ``{bone: {frame: tf}}`` into rows sorted by frame, then bone order.

    NaN poses (untracked frames, as Autoscoper writes them) give no row.

    Parameters
    ----------
    poses : dict
        Per bone, the (4, 4) pose of each frame.

    Returns
    -------
    list of PoseRow
        One row per finite pose.
    """
    order = {bone: i for i, bone in enumerate(poses)}
    rows = [
        PoseRow(frame=frame, bone=bone, tf_world_bone=tf)
        for bone, frames in poses.items()
        for frame, tf in frames.items()
        if np.all(np.isfinite(tf))
    ]
    rows.sort(key=lambda r: (r.frame, order[r.bone]))
    return rows
