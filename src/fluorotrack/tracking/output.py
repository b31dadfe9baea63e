"""Durable, resumable output of a tracking run: ``poses.csv``, ``frames.jsonl``, ``track.json``.

Layout of the output folder ``OUT``:

``track.json``
    The run's settings (trial, frame order, predictor, options), written at the start.
    A resumed run must have the same settings. When the run ends, its ``outcome`` is added:
    per bone, the frames ``flagged`` by the status rules, ``recovered`` and left ``failed``
    (:meth:`TrackOutput.write_outcome`; not compared on resume).
``poses.csv``
    One row per frame and tracked bone (:mod:`fluorotrack.io.poses`), extra columns
    ``score``, ``status``, ``predictor``. A bone whose status is ``failed`` has no row.
``frames.jsonl``
    One :class:`~fluorotrack.io.frame_records.FrameRecord` per finished frame, in tracking
    order: scores, statuses and reasons, predictors, registration diagnostics, and the
    landmarks chosen in that frame if any.

Each frame is written as its rows of ``poses.csv`` first, then its line of
``frames.jsonl``, each flushed and fsynced at once. The ``frames.jsonl`` line is the
commit mark: a frame is *complete* when its line is whole (ends with a newline) and
``poses.csv`` holds a row for every bone that line says is not ``failed``. On resume,
everything after the last complete frame (a cut-off line, rows of an unfinished frame) is
cut away before tracking continues.

The folder is locked while the run writes (:class:`fluorotrack.io.run_folder.OutputLock`);
given a fingerprint, it also holds ``run.json`` (:class:`~fluorotrack.io.run_folder.RunFolder`),
and a resume is refused when what the run depends on changed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_path, atomic_write_json, atomic_write_text, dumps_json
from fluorotrack.io.frame_records import dumps_record, read_frame_records
from fluorotrack.io.poses import (
    PoseCsvAppender,
    PoseRow,
    read_complete_frames,
    write_poses_csv,
)
from fluorotrack.io.run_folder import OutputLock, RunFolder

#: Key of ``track.json`` that the end of a run adds (not a setting).
OUTCOME_KEY = "outcome"

#: Format tag of ``track.json``.
TRACK_FORMAT = "fluorotrack-track/1"

#: Extra columns of the poses.csv that tracking writes.
EXTRA_COLUMNS = ("score", "status", "predictor")

POSES_NAME = "poses.csv"
FRAMES_NAME = "frames.jsonl"
SETTINGS_NAME = "track.json"


@dataclass
class ResumeState:
    """What an output folder already holds: its complete frames.

    Attributes
    ----------
    records : list of dict
        ``frames.jsonl`` records of the complete frames, in tracking order.
    rows : list of PoseRow
        Their ``poses.csv`` rows.
    """

    records: list[dict[str, Any]]
    rows: list[PoseRow]

    def poses(self) -> dict[tuple[int, str], np.ndarray]:
        """Return ``{(frame, bone): tf_world_bone}`` of the complete frames."""
        return {(r.frame, r.bone): r.tf_world_bone for r in self.rows}


class TrackOutput:
    """The output folder of a tracking run, opened for appending frames.

    Parameters
    ----------
    folder : path-like
        Output folder (created).
    settings : dict
        The run's settings (JSON-serialisable), stored in ``track.json``.
    resume : bool
        Continue a run in ``folder``: its settings must equal ``settings``; incomplete
        frames are cut away. A folder with no run starts one; a folder with a poses.csv or
        frames.jsonl but no ``track.json`` is an error. Without ``resume``, a folder that
        already holds a run is an error unless ``overwrite``.
    overwrite : bool
        Start afresh even if ``folder`` holds a run.
    fingerprint : dict, optional
        :func:`fluorotrack.io.run_folder.trial_fingerprint` of the run: the folder then
        records it in ``run.json``, a resume must match it, and results of another command
        are not replaced without ``overwrite``. Without it only the lock is taken.

    Attributes
    ----------
    state : ResumeState
        The complete frames already there (empty for a new run).
    stale_lock : dict or None
        The lock of a dead run that this one took over, if any.
    """

    def __init__(
        self,
        folder: str | os.PathLike[str],
        settings: dict[str, Any],
        *,
        resume: bool = False,
        overwrite: bool = False,
        fingerprint: dict[str, Any] | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.poses_path = self.folder / POSES_NAME
        self.frames_path = self.folder / FRAMES_NAME
        self.settings_path = self.folder / SETTINGS_NAME
        settings = {"format": TRACK_FORMAT, **json.loads(dumps_json(settings))}
        if self.folder.exists() and not self.folder.is_dir():
            raise InputError(f"{self.folder}: not a folder")
        if fingerprint is not None:
            self._run: RunFolder | OutputLock = RunFolder(
                self.folder, "track", fingerprint, resume=resume, overwrite=overwrite
            ).lock_folder()
            lock = self._run.lock
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._run = lock = OutputLock(self.folder, "track").acquire()
        self.stale_lock = lock.stale if lock is not None else None
        try:
            self._open(settings, resume=resume, overwrite=overwrite)
        except BaseException:
            self._run.release()
            raise

    def _open(self, settings: dict[str, Any], *, resume: bool, overwrite: bool) -> None:
        if resume and not overwrite and self.settings_path.exists():
            self._check_settings(settings)
        if isinstance(self._run, RunFolder):
            self._run.claim()
        existing = [p for p in (self.poses_path, self.frames_path) if p.exists()]
        if resume and self.settings_path.exists():
            self.state = self._cut_to_complete()
        else:
            if existing and resume and not overwrite:
                raise InputError(
                    f"{self.settings_path}: missing, so {existing[0].name} there is not a "
                    "tracking run that can be resumed; use --overwrite or another output folder"
                )
            if existing and not overwrite:
                raise InputError(
                    f"{existing[0]}: already holds a tracking run; use --resume to continue "
                    "it, --overwrite to replace it, or another output folder"
                )
            for p in existing:
                p.unlink()
            atomic_write_json(self.settings_path, settings)
            self.state = ResumeState([], [])
        self._poses = PoseCsvAppender(self.poses_path, EXTRA_COLUMNS)
        self._frames = open(self.frames_path, "a", encoding="utf-8", newline="")

    def _check_settings(self, settings: dict[str, Any]) -> None:
        try:
            saved = json.loads(self.settings_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{self.settings_path}: unreadable ({exc})") from None
        saved.pop(OUTCOME_KEY, None)
        if saved != settings:
            keys = sorted(k for k in set(saved) | set(settings) if saved.get(k) != settings.get(k))
            raise InputError(
                f"{self.settings_path}: the run there has other settings ({', '.join(keys)}); "
                "resume with the same trial and options, or use another output folder"
            )

    def _cut_to_complete(self) -> ResumeState:
        records = read_frame_records(self.frames_path)
        rows = read_complete_frames(self.poses_path)
        by_frame: dict[int, list[PoseRow]] = {}
        for row in rows:
            by_frame.setdefault(row.frame, []).append(row)
        kept: list[dict[str, Any]] = []
        for rec in records:
            frame = int(rec["frame"])
            solved = {b for b, s in rec["status"].items() if s != "failed"}
            have = {r.bone for r in by_frame.get(frame, [])}
            if not solved <= have:
                break
            kept.append(rec)
        kept_rows = []
        for rec in kept:
            frame = int(rec["frame"])
            solved = {b for b, s in rec["status"].items() if s != "failed"}
            kept_rows += [r for r in by_frame.get(frame, []) if r.bone in solved]
        with atomic_path(self.poses_path) as tmp:
            write_poses_csv(tmp, kept_rows, EXTRA_COLUMNS)
        atomic_write_text(self.frames_path, "".join(dumps_record(rec) for rec in kept))
        return ResumeState(kept, kept_rows)

    def append(self, rows: Sequence[PoseRow], record: dict[str, Any]) -> None:
        """Write one finished frame: its pose rows, then its ``frames.jsonl`` line.

        Parameters
        ----------
        rows : sequence of PoseRow
            The frame's rows (bones not failed), with the extra columns filled.
        record : dict
            The frame's record (JSON-serialisable, with ``frame`` and ``status``).
        """
        self._poses.append(rows)
        self._frames.write(dumps_record(record))
        self._frames.flush()
        os.fsync(self._frames.fileno())

    def write_outcome(self, outcome: dict[str, Any]) -> None:
        """Add the run's outcome (per bone: frames flagged, recovered, failed) to ``track.json``."""
        saved = json.loads(self.settings_path.read_text(encoding="utf-8"))
        atomic_write_json(self.settings_path, {**saved, OUTCOME_KEY: outcome})

    def close(self) -> None:
        """Close both files and release the folder's lock."""
        try:
            self._poses.close()
            if not self._frames.closed:
                self._frames.close()
        finally:
            self._run.release()

    def __enter__(self) -> TrackOutput:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

