"""What a tracking run did, per bone: statuses, predictors, frames flagged, recovered, failed.

Built from the run's ``frames.jsonl`` records alone (:func:`summarise`), so a resumed run
summarises exactly as an uninterrupted one. The ``outcome`` part (:meth:`TrackSummary.outcome`)
is also stored in ``track.json`` when the run ends.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from fluorotrack.tracking.status import FAILED, OK, STATUSES

#: Predictor names that appear per frame and bone in the output (``recovered``: the pose
#: came from a recovery hypothesis, named in the frame's ``recovery`` record; ``shift``: the
#: guess moved by the whole-bone search, :mod:`.motion_search`).
PREDICTOR_LABELS = ("initial", "template", "velocity", "previous", "shift", "group",
                    "recovered")


@dataclass
class TrackSummary:
    """What a run did, for the ``--json`` summary.

    Attributes
    ----------
    frames : int
        Frames in the run.
    done : int
        Frames finished (resumed ones included).
    resumed : int
        Frames already complete when the run started.
    status_counts : dict
        Per bone, ``{status: count}`` (final statuses, after recovery).
    predictor_counts : dict
        Per bone, ``{predictor: count}``.
    failed_frames : dict
        Per bone, frames whose final status is ``failed`` (left failed).
    flagged_frames : dict
        Per bone, frames whose status after the first registration was not ``ok``.
    recovered_frames : dict
        Per bone, flagged frames where a recovery hypothesis was kept and the final status
        is not ``failed``.
    seconds_per_frame : float
        Mean wall time per frame computed in this run (NaN when none was).
    output : str
        The output folder.
    """

    frames: int
    done: int
    resumed: int
    status_counts: dict[str, dict[str, int]]
    predictor_counts: dict[str, dict[str, int]]
    failed_frames: dict[str, list[int]]
    flagged_frames: dict[str, list[int]]
    recovered_frames: dict[str, list[int]]
    seconds_per_frame: float
    output: str

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return asdict(self)

    def outcome(self) -> dict[str, dict[str, list[int]]]:
        """Per bone, the frames ``flagged``, ``recovered`` and left ``failed``."""
        return {b: {"flagged": self.flagged_frames[b], "recovered": self.recovered_frames[b],
                    "failed": self.failed_frames[b]} for b in self.failed_frames}


def first_status(rec: dict[str, Any], bone: str) -> str:
    """Return the bone's status after the frame's first registration.

    That is before recovery and before collapsed bones were held (:mod:`.hold`).
    """
    recovery = (rec.get("recovery") or {}).get(bone)
    if recovery:
        return recovery["from_status"]
    before_hold = (rec.get("hold") or {}).get("first_status") or {}
    return before_hold.get(bone, rec["status"][bone])


def summarise(bones: Sequence[str], n_frames: int, records: Sequence[dict[str, Any]],
              resumed: int, seconds: Sequence[float], output: str) -> TrackSummary:
    """Count the records of a run into a :class:`TrackSummary`."""
    status_counts = {n: dict.fromkeys(STATUSES, 0) for n in bones}
    predictor_counts = {n: dict.fromkeys(PREDICTOR_LABELS, 0) for n in bones}
    failed: dict[str, list[int]] = {n: [] for n in bones}
    flagged: dict[str, list[int]] = {n: [] for n in bones}
    recovered: dict[str, list[int]] = {n: [] for n in bones}
    for rec in records:
        frame = int(rec["frame"])
        for n, s in rec["status"].items():
            status_counts[n][s] += 1
            predictor_counts[n][rec["predictor"][n]] += 1
            if s == FAILED:
                failed[n].append(frame)
            if first_status(rec, n) != OK:
                flagged[n].append(frame)
                kept = ((rec.get("recovery") or {}).get(n) or {}).get("kept")
                if kept not in (None, "registered") and s != FAILED:
                    recovered[n].append(frame)
    return TrackSummary(
        frames=n_frames, done=len(records), resumed=resumed,
        status_counts=status_counts, predictor_counts=predictor_counts,
        failed_frames=failed, flagged_frames=flagged, recovered_frames=recovered,
        seconds_per_frame=float(np.mean(seconds)) if seconds else float("nan"),
        output=output,
    )
