"""The result folder as the viewer edits it: corrections replace rows, replaced rows are kept.

``RESULT/poses.csv`` (contract ``fluorotrack-poses/1``) keeps one row per (frame, bone).
A correction made in the viewer replaces the row of that frame and bone:

- a pose nudged by hand gets the status :data:`CORRECTED` (``"corrected"``);
- a pose that "register from here" or "track from here" found gets the status of that run
  (``ok``, ``unconverged``, ``low-score``, ...).

The row it replaces is not lost: it is appended to ``RESULT/poses.replaced.csv``
(:data:`REPLACED_HEADER`: the poses.csv columns up to ``status``, then ``replaced_by``, the
viewer action that replaced it, ``replaced_at``, UTC ISO time, and ``extra``, the row's
other extra values as JSON), so every earlier pose of a (frame, bone) is kept in the order
it was replaced; unlike poses.csv, a (frame, bone) may appear there several times.
``poses.csv`` is rewritten atomically (a temporary file, fsync, rename) after each change;
``frames.jsonl`` is only read.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import os
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.io.frame_records import read_frame_records
from fluorotrack.io.poses import POSES_HEADER, PoseRow, read_poses_csv, write_poses_csv

#: Status of a pose set by hand in the viewer (documented in ``docs/conventions.md``).
CORRECTED = "corrected"

#: Statuses that do not flag a frame on the timeline.
GOOD_STATUSES = ("ok", CORRECTED)

POSES_NAME = "poses.csv"
REPLACED_NAME = "poses.replaced.csv"
FRAMES_NAME = "frames.jsonl"

#: Header of ``poses.replaced.csv``: the poses.csv matrix columns, the replaced row's score
#: and status, the viewer action that replaced it, when, and its other extra values (JSON).
REPLACED_HEADER = (*POSES_HEADER, "score", "status", "replaced_by", "replaced_at", "extra")


def _cell(value: object) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value).replace("\n", " ")


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


class EditableResult:
    """The poses of a result folder, editable row by row.

    Parameters
    ----------
    folder : path-like
        The result folder (``poses.csv``, optionally ``frames.jsonl``). A folder without a
        ``poses.csv`` starts empty; it and the file are created on the first change.
    bones : sequence of str
        Bone names in trial order (the row order of the file).
    """

    def __init__(self, folder: str | os.PathLike[str], bones: Iterable[str]) -> None:
        self.folder = Path(folder)
        self.bone_order = list(bones)
        self.path = self.folder / POSES_NAME
        self.replaced_path = self.folder / REPLACED_NAME
        self._lock = threading.RLock()
        self.rows: dict[tuple[int, str], PoseRow] = {}
        self.columns: list[str] = ["score", "status"]
        if self.path.is_file():
            rows = read_poses_csv(self.path)
            for row in rows:
                self.rows[(row.frame, row.bone)] = row
            header = self.path.read_text(encoding="utf-8").split("\n", 1)[0].split(",")
            self.columns = header[14:] or self.columns
            for col in ("score", "status"):
                if col not in self.columns:
                    self.columns.append(col)
        self.records: dict[int, dict[str, Any]] = {}
        frames_path = self.folder / FRAMES_NAME
        if frames_path.is_file():
            for rec in read_frame_records(frames_path):
                self.records[int(rec["frame"])] = rec

    # -- reading ---------------------------------------------------------------------------
    def pose(self, frame: int, bone: str) -> np.ndarray | None:
        """Return ``tf_world_bone`` of a bone in a frame, or None when it has no row."""
        row = self.rows.get((int(frame), bone))
        return None if row is None else row.tf_world_bone.copy()

    def poses(self, frame: int) -> dict[str, np.ndarray]:
        """Return the poses of every bone that has a row in ``frame``."""
        return {b: r.tf_world_bone.copy() for (f, b), r in self.rows.items() if f == frame}

    def nearest_pose(self, frame: int, bone: str) -> tuple[int, np.ndarray] | None:
        """Return ``(frame, pose)`` of the bone's row nearest to ``frame`` (earlier on ties)."""
        frames = [f for (f, b) in self.rows if b == bone]
        if not frames:
            return None
        best = min(frames, key=lambda f: (abs(f - frame), f))
        return best, self.rows[(best, bone)].tf_world_bone.copy()

    def status(self, frame: int, bone: str) -> str | None:
        """Return the row's ``status``, else the frames.jsonl status (``failed``), else None."""
        row = self.rows.get((int(frame), bone))
        if row is not None:
            value = row.extra.get("status")
            return str(value) if value not in (None, "") else "ok"
        rec = self.records.get(int(frame))
        if rec is not None and isinstance(rec.get("status"), Mapping):
            value = rec["status"].get(bone)
            return None if value is None else str(value)
        return None

    def score(self, frame: int, bone: str) -> float | None:
        """Return the row's ``score`` when it is a finite number, else None."""
        row = self.rows.get((int(frame), bone))
        value = None if row is None else row.extra.get("score")
        if isinstance(value, float) and np.isfinite(value):
            return value
        return None

    def flagged(self, n_frames: int) -> list[int]:
        """Frames where some bone has no row or a status other than ok / corrected."""
        out = []
        for k in range(n_frames):
            for bone in self.bone_order:
                status = self.status(k, bone)
                if status is None or status not in GOOD_STATUSES:
                    out.append(k)
                    break
        return out

    # -- writing ---------------------------------------------------------------------------
    def replace(self, rows: Iterable[PoseRow], action: str) -> None:
        """Put ``rows`` into ``poses.csv``; the rows they replace go to ``poses.replaced.csv``.

        Parameters
        ----------
        rows : iterable of PoseRow
            New rows (their ``extra`` holds at least ``status``).
        action : str
            Recorded as ``replaced_by`` of each replaced row (``nudge``, ``register``,
            ``track``, ``undo``).
        """
        rows = list(rows)
        with self._lock:
            old = [self.rows[(r.frame, r.bone)] for r in rows if (r.frame, r.bone) in self.rows]
            if old:
                self._append_replaced(old, action)
            for row in rows:
                self.rows[(row.frame, row.bone)] = row
                for key in row.extra:
                    if key not in self.columns:
                        self.columns.append(key)
            self._write()

    def _append_replaced(self, rows: list[PoseRow], action: str) -> None:
        new = not self.replaced_path.is_file() or self.replaced_path.stat().st_size == 0
        stamp = _now()
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        if new:
            writer.writerow(REPLACED_HEADER)
        for row in rows:
            rest = {k: v for k, v in row.extra.items() if k not in ("score", "status")}
            writer.writerow(
                [str(row.frame), row.bone]
                + [repr(float(x)) for x in row.tf_world_bone[:3, :].ravel()]
                + [_cell(row.extra.get("score", "")), _cell(row.extra.get("status", "")),
                   action, stamp, json.dumps(rest, sort_keys=True) if rest else ""]
            )
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.replaced_path, "a", encoding="utf-8", newline="") as fh:
            fh.write(buffer.getvalue())
            fh.flush()
            os.fsync(fh.fileno())

    def _write(self) -> None:
        order = {b: i for i, b in enumerate(self.bone_order)}
        rows = sorted(self.rows.values(),
                      key=lambda r: (r.frame, order.get(r.bone, len(order)), r.bone))
        self.folder.mkdir(parents=True, exist_ok=True)
        write_poses_csv(self.path, rows, self.columns)  # atomic (io._files)

