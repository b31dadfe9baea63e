"""Durable, resumable output of the temporal refinement (:mod:`.refine`).

Layout of a refined run's folder ``OUT`` (``track --refine``):

``OUT/tracked/``
    The tracking run the pass refines: an ordinary one-direction run, or with
    ``--direction both`` the two runs and their merge (:mod:`.directions`).
``OUT/refine.jsonl``
    One :data:`REFINE_FORMAT` record per step of the pass, in the pass's fixed order
    (:func:`~.refine.refine_steps`): ``pass`` (``outliers`` or ``prior``), ``sweep``,
    ``frame``, the frame's ``poses`` (bone: 4 x 4, floats written exactly), ``status``,
    ``scores``, what the step tried and kept (``outliers``: per bone re-solved, ``refined``:
    per bone moved by the prior), ``seconds``. Each line is flushed and fsynced; the line
    is the step's commit mark. On resume a cut-off last line is dropped and the pass goes on
    after the last whole one.
``OUT/refine.json``
    The pass's settings (a resume must match them) and, once it ends, ``outcome``: per bone
    the frames ``flagged`` (by tracking, or found off its neighbours' fit), ``recovered`` (an
    outlier's re-solve kept), ``refined`` (moved by the prior) and left ``failed``.
``OUT/poses.csv``
    Written when the pass ends (atomically): the tracked rows with every step's poses in
    place, extra columns :data:`REFINE_COLUMNS` (``refine``: ``recovered``, ``refined`` or
    empty for a pose the pass left as tracked).
``OUT/frames.jsonl``, ``OUT/track.json``
    Written when the pass ends: per frame the tracked record with the final statuses and
    scores and a ``refine`` record (:func:`refined_records`); the tracked run's
    ``track.json`` with ``refine`` (the pass's settings), the refined ``outcome`` and
    ``refine_counts`` (per bone, how many frames each outcome list holds). So the folder
    reads as a tracking run's (``evaluate``, ``report``, ``view``, ``export``).

The folder is locked while the pass writes (:class:`~fluorotrack.io.run_folder.OutputLock`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_path, atomic_write_json, atomic_write_text, dumps_json
from fluorotrack.io.frame_records import (
    FRAME_FORMAT,
    dumps_record,
    read_frame_records,
    read_json_lines,
)
from fluorotrack.io.poses import PoseRow, write_poses_csv
from fluorotrack.io.run_folder import OutputLock

#: Format tag of ``refine.jsonl`` lines and of ``refine.json``.
REFINE_FORMAT = "fluorotrack-refine/1"

#: Extra columns of a refined run's ``poses.csv``.
REFINE_COLUMNS = ("score", "status", "predictor", "refine")

TRACKED_NAME = "tracked"
STEPS_NAME = "refine.jsonl"
SETTINGS_NAME = "refine.json"
FRAMES_NAME = "frames.jsonl"
SETTINGS_TRACKED = "track.json"
#: ``track.json``'s format tag (:mod:`.output`'s).
TRACK_FORMAT = "fluorotrack-track/1"

#: Keys of a step's record left out of its entry in the frame's ``refine`` record.
_FRAME_KEYS = ("format", "frame", "poses", "status", "scores")


def refined_records(tracked: Sequence[dict[str, Any]], steps: Sequence[dict[str, Any]],
                    final: Mapping[str, Mapping[int, tuple[str, Any]]]
                    ) -> list[dict[str, Any]]:
    """Return the refined run's ``frames.jsonl`` records, in frame order.

    Each is the tracked frame's record (a bare one where the tracked folder has none, as
    with ``--direction both``) with the final ``status`` and ``scores``, and ``refine``:
    the tracked ``status`` and ``scores`` and the frame's steps (what was re-solved or
    refined, the objectives and scores before and after, seconds).
    """
    by_frame = {int(r["frame"]): r for r in tracked}
    frames = sorted({k for per in final.values() for k in per})
    out = []
    for k in frames:
        rec = dict(by_frame.get(k) or {"format": FRAME_FORMAT, "frame": k,
                                         "status": {}, "scores": {}})
        rec["refine"] = {
            "tracked_status": rec.get("status"), "tracked_scores": rec.get("scores"),
            "steps": [{key: v for key, v in s.items() if key not in _FRAME_KEYS}
                      for s in steps if int(s["frame"]) == k]}
        rec["status"] = {b: per[k][0] for b, per in final.items() if k in per}
        rec["scores"] = {b: per[k][1] for b, per in final.items() if k in per}
        out.append(rec)
    return out


def read_steps(path: Path) -> list[dict[str, Any]]:
    """Return the whole lines of a ``refine.jsonl`` (a cut-off last line is left out)."""
    out = []
    for no, rec in read_json_lines(path):
        if not isinstance(rec, dict) or rec.get("format") != REFINE_FORMAT:
            raise InputError(f"{path}: line {no} is not a {REFINE_FORMAT} record")
        out.append(rec)
    return out


class RefineOutput:
    """The refinement's files in ``folder``, opened for appending steps (module docstring).

    Parameters
    ----------
    folder : path-like
        The run's folder (``OUT``).
    settings : dict
        The pass's settings (JSON-serialisable), stored in ``refine.json``.
    resume : bool
        Keep the whole steps already there (their settings must equal ``settings``);
        otherwise the folder's earlier steps are replaced.

    Attributes
    ----------
    steps : list of dict
        The steps already complete (empty unless resuming).
    """

    def __init__(self, folder: str | os.PathLike[str], settings: dict[str, Any], *,
                 resume: bool) -> None:
        self.folder = Path(folder)
        self.steps_path = self.folder / STEPS_NAME
        self.settings_path = self.folder / SETTINGS_NAME
        self.settings = {"format": REFINE_FORMAT, **json.loads(dumps_json(settings))}
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock = OutputLock(self.folder, "track").acquire()
        try:
            self.steps = self._open(resume)
        except BaseException:
            self._lock.release()
            raise
        self._file = open(self.steps_path, "a", encoding="utf-8", newline="")

    def _open(self, resume: bool) -> list[dict[str, Any]]:
        if resume and self.settings_path.exists():
            try:
                saved = json.loads(self.settings_path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError) as exc:
                raise InputError(f"{self.settings_path}: unreadable ({exc})") from None
            saved.pop("outcome", None)
            if saved != self.settings:
                keys = sorted(k for k in set(saved) | set(self.settings)
                              if saved.get(k) != self.settings.get(k))
                raise InputError(f"{self.settings_path}: the refinement there has other "
                                 f"settings ({', '.join(keys)}); resume with the same options")
            steps = read_steps(self.steps_path)
            atomic_write_text(self.steps_path, "".join(dumps_json(s) + "\n" for s in steps))
            return steps
        atomic_write_json(self.settings_path, self.settings)
        atomic_write_text(self.steps_path, "")
        return []

    def append(self, step: dict[str, Any]) -> dict[str, Any]:
        """Write one step's line (flushed, fsynced); return the step as read back."""
        line = dumps_json(step)
        self._file.write(line + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        return json.loads(line)

    def finish(self, rows: Sequence[PoseRow], outcome: dict[str, Any],
               steps: Sequence[dict[str, Any]],
               final: Mapping[str, Mapping[int, tuple[str, Any]]]) -> None:
        """Write the refined ``poses.csv``, ``frames.jsonl``, ``track.json`` and the outcome.

        Parameters
        ----------
        rows : sequence of PoseRow
            The refined poses.
        outcome : dict
            Per bone, the frames ``flagged``, ``recovered``, ``refined``, ``failed``.
        steps : sequence of dict
            Every step's record, in the pass's order.
        final : mapping
            Per bone and frame, the final ``(status, score)``.
        """
        with atomic_path(self.folder / "poses.csv") as tmp:
            write_poses_csv(tmp, rows, REFINE_COLUMNS)
        tracked = self.folder / TRACKED_NAME
        records = refined_records(read_frame_records(tracked / FRAMES_NAME), steps, final)
        atomic_write_text(self.folder / FRAMES_NAME,
                          "".join(dumps_record(rec) for rec in records))
        doc = {"format": TRACK_FORMAT}
        for name in (SETTINGS_TRACKED, f"forward/{SETTINGS_TRACKED}"):
            if (tracked / name).is_file():
                doc = json.loads((tracked / name).read_text(encoding="utf-8"))
                break
        counts = {b: {key: len(v) for key, v in entry.items()} for b, entry in outcome.items()}
        settings = {k: v for k, v in self.settings.items() if k != "format"}
        atomic_write_json(self.folder / SETTINGS_TRACKED, {
            **doc, "tracked": TRACKED_NAME, "refine": settings, "outcome": outcome,
            "refine_counts": counts})
        atomic_write_json(self.settings_path, {**self.settings, "outcome": outcome})

    def close(self) -> None:
        """Close the steps file and release the lock."""
        try:
            if not self._file.closed:
                self._file.close()
        finally:
            self._lock.release()

    def __enter__(self) -> RefineOutput:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
