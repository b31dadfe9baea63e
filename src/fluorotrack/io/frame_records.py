"""``frames.jsonl``: one :class:`FrameRecord` per line, written by ``register`` and ``track``.

Format ``fluorotrack-frame/2`` (the ``format`` key of every line)::

    {"format": "fluorotrack-frame/2", "frame": 0,
     "status": {"L1": "ok", ...},            # per bone
     "scores": {"L1": 0.43, ...},            # S_i per bone (null when not finite)
     "registration": {"objective": ..., "initial_objective": ..., "camera_scores": {...},
                      "penetration": {...}, "iterations": ..., "evaluations": ...,
                      "seconds": ..., "converged": ..., "message": ..., "stages": [...]},
     "poses": {"L1": [[...4x4...]], ...},     # register only (track's poses are poses.csv)
     "problems": {...}, "unmeasurable": [...],  # register: geometry checks' verdicts
     ...}                                    # track's own keys: predictor, prediction,
                                             # reason, support, edge_pixels, landmarks,
                                             # first, seconds_total

Files of version 1 are still read (:meth:`FrameRecord.from_json`): ``register``'s lines held
the registration figures at the top level with one status string for the frame; ``track``'s
lines were version 2 without the ``format`` key.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluorotrack.errors import InputError

#: Format tag of every ``frames.jsonl`` line written now.
FRAME_FORMAT = "fluorotrack-frame/2"

_CORE = ("format", "frame", "status", "scores", "registration", "poses")
#: Per-bone verdicts of the registration's geometry checks, kept at the top level (beside
#: tracking's ``reason``) rather than under ``registration``.
_VERDICTS = ("problems", "unmeasurable")


@dataclass
class FrameRecord:
    """One line of ``frames.jsonl``: what registering or tracking one frame gave.

    Attributes
    ----------
    frame : int
    status : dict of str to str
        Status per bone (``ok``, ``unconverged``, ``low-score``, ``failed``).
    scores : dict of str to float or None
        Score S_i per bone.
    registration : dict
        The registration's diagnostics (:meth:`FrameResult.to_json` without ``frame``,
        ``status``, ``scores`` and ``poses``).
    poses : dict of str to (4, 4) list, optional
        Registered poses (``register`` writes them; ``track`` keeps them in poses.csv only).
    extra : dict
        Further top-level keys (tracking's predictor, reasons, landmarks, seconds, ...).
    """

    frame: int
    status: dict[str, str]
    scores: dict[str, float | None]
    registration: dict[str, Any] = field(default_factory=dict)
    poses: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_result(cls, result: Any, **extra: Any) -> FrameRecord:
        """Return the record of a registration's ``FrameResult`` (``register``'s lines)."""
        return cls.from_json(result.to_json()).with_extra(**extra)

    def with_extra(self, **extra: Any) -> FrameRecord:
        """Return this record with further top-level keys."""
        self.extra.update(extra)
        return self

    def to_json(self) -> dict[str, Any]:
        """Return the line's JSON object (keys in a fixed order, ``format`` first)."""
        doc: dict[str, Any] = {"format": FRAME_FORMAT, "frame": int(self.frame),
                               "status": dict(self.status), "scores": dict(self.scores)}
        doc.update(self.extra)
        doc["registration"] = dict(self.registration)
        if self.poses is not None:
            doc["poses"] = self.poses
        return doc

    @classmethod
    def from_json(cls, doc: dict[str, Any], *, source: str = "frames.jsonl") -> FrameRecord:
        """Read a line of any version (see the module's text).

        Raises
        ------
        InputError
            An object without ``frame`` or of an unknown ``format``.
        """
        if not isinstance(doc, dict) or "frame" not in doc:
            raise InputError(f"{source}: not a frame record")
        fmt = doc.get("format")
        if fmt is not None and fmt != FRAME_FORMAT:
            raise InputError(f"{source}: unknown frame record format {fmt!r} "
                             f"(this version reads {FRAME_FORMAT})")
        status = doc.get("status")
        if isinstance(status, str):  # a FrameResult's own form (register's version 1)
            bones = list(doc.get("poses") or doc.get("scores") or {})
            return cls(
                frame=int(doc["frame"]),
                status=_bone_statuses(doc, bones),
                scores=dict(doc.get("scores") or {}),
                registration={k: v for k, v in doc.items() if k not in _CORE + _VERDICTS},
                poses=doc.get("poses"),
                extra={k: doc[k] for k in _VERDICTS if k in doc},
            )
        return cls(
            frame=int(doc["frame"]),
            status={str(b): str(s) for b, s in (status or {}).items()},
            scores=dict(doc.get("scores") or {}),
            registration=dict(doc.get("registration") or {}),
            poses=doc.get("poses"),
            extra={k: v for k, v in doc.items() if k not in _CORE},
        )

    @property
    def seconds(self) -> float | None:
        """Wall seconds of the frame: tracking's ``seconds_total``, else the registration's."""
        value = self.extra.get("seconds_total", self.registration.get("seconds"))
        return float(value) if isinstance(value, int | float) else None


def _bone_statuses(doc: dict[str, Any], bones: list[str]) -> dict[str, str]:
    """Status per bone of a flat registration record (``FrameResult.to_json``).

    With ``bone_status`` (the registration's per-bone verdicts): ``flagged`` for a bone with
    ``problems``, else its own status (``FrameResult.status_of``). Without it, as version 1
    of ``register`` wrote: the frame's status for every bone.
    """
    if "bone_status" not in doc:
        return {b: str(doc["status"]) for b in bones}
    own = doc.get("bone_status") or {}
    problems = doc.get("problems") or {}
    fallback = "ok" if doc.get("converged", True) else "unconverged"
    return {b: "flagged" if problems.get(b) else str(own.get(b, fallback)) for b in bones}


def dumps_record(record: FrameRecord | dict[str, Any]) -> str:
    """Return the ``frames.jsonl`` line (with its newline) of a record or a record's dict.

    Valid JSON: NaN and infinities are written as ``null``
    (:func:`~fluorotrack.io._files.dumps_json`).
    """
    from fluorotrack.io._files import dumps_json

    if not isinstance(record, FrameRecord):
        record = FrameRecord.from_json(record)
    return dumps_json(record.to_json()) + "\n"


def read_frame_records(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read the whole lines of a ``frames.jsonl`` of any version; a cut-off last line is ignored.

    Parameters
    ----------
    path : path-like
        The file (missing: no records).

    Returns
    -------
    list of dict
        One record per complete line, as :meth:`FrameRecord.to_json` of the current version
        (version-1 lines are converted).

    Raises
    ------
    InputError
        A complete line that is not a JSON object with a ``frame``.
    """
    records = []
    for no, rec in read_json_lines(path, skip_blank=True):
        if not isinstance(rec, dict) or "frame" not in rec:
            raise InputError(f"{path}: line {no} is not a frame record")
        records.append(FrameRecord.from_json(rec, source=f"{path}: line {no}").to_json())
    return records


def read_json_lines(path: str | os.PathLike[str], *,
                    skip_blank: bool = False) -> list[tuple[int, Any]]:
    """Parse the whole lines of a JSON-lines file; the part after the last newline is ignored.

    The files written one fsynced line at a time (``frames.jsonl``, ``refine.jsonl``): a run
    killed while writing leaves a cut-off last line, which is not a record yet.

    Parameters
    ----------
    path : path-like
        The file (missing: no lines).
    skip_blank : bool, optional
        Leave out lines of only white space (otherwise they are errors).

    Returns
    -------
    list of (int, object)
        The line's number (from 1) and its parsed value, per complete line.

    Raises
    ------
    InputError
        A complete line that is not JSON.
    """
    path = Path(path)
    if not path.exists():
        return []
    lines = path.read_bytes().decode("utf-8", errors="replace").split("\n")[:-1]
    out = []
    for no, line in enumerate(lines, start=1):
        if skip_blank and not line.strip():
            continue
        try:
            out.append((no, json.loads(line)))
        except json.JSONDecodeError:
            raise InputError(f"{path}: line {no} is not JSON") from None
    return out
