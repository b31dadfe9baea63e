"""The viewer's calls into registration and tracking ("register from here", "track from here").

This is the only viewer module that imports the registration and tracking layers, so that
it can move onto ``fluorotrack.pipeline`` in one place. Both use the settings of
``fluorotrack register`` / ``fluorotrack track``: the trial's ``[registration]`` and
``[tracking]`` tables, on top of ``registration.solve.RECOMMENDED_SETTINGS`` when the
trial chooses no similarity.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.io.poses import PoseRow, read_complete_frames
from fluorotrack.registration.solve import (
    RECOMMENDED_SETTINGS,
    FrameRegistrar,
    RegistrationOptions,
    registrar_from_trial,
)
from fluorotrack.tracking.loop import Tracker, frame_order


def registration_options(trial: Any) -> RegistrationOptions:
    """Return the registration settings ``fluorotrack register`` uses for ``trial``."""
    table = dict((trial.options or {}).get("registration", {}) or {})
    if "similarity" not in table:
        table = {**RECOMMENDED_SETTINGS, **table}
    return RegistrationOptions.from_mapping(table, source=f"{trial.path}: [registration]")


class Computations:
    """Registration and tracking of one trial for the viewer (the registrar built once).

    Parameters
    ----------
    trial : Trial
        The loaded trial.
    """

    def __init__(self, trial: Any) -> None:
        self.trial = trial
        self._registrar: FrameRegistrar | None = None

    @property
    def registrar(self) -> FrameRegistrar:
        """The trial's registrar (built on first use: signed distance fields take a while)."""
        if self._registrar is None:
            self._registrar = registrar_from_trial(self.trial, registration_options(self.trial))
        return self._registrar

    def register(self, frame: int, initial: Mapping[str, np.ndarray]) -> list[PoseRow]:
        """Register every bone of one frame from ``initial``; return its poses.csv rows.

        Parameters
        ----------
        frame : int
            Frame index.
        initial : mapping of str to (4, 4) array
            Starting pose of every bone.

        Returns
        -------
        list of PoseRow
            One row per bone with ``score`` and ``status`` (``ok`` / ``unconverged``).
        """
        registrar = self.registrar
        prepared = registrar.prepare(self.trial.read_frame(frame), frame=frame)
        result = registrar.register(prepared, dict(initial), frame=frame)
        return [PoseRow(frame, b, result.poses[b],
                        {"score": float(result.scores[b]), "status": result.status})
                for b in result.poses]

    def track(
        self,
        frame: int,
        initial: Mapping[str, np.ndarray],
        out_dir: Path,
        *,
        reverse: bool = False,
        stop: int | None = None,
        on_rows: Callable[[int, list[PoseRow], dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """Track from ``frame`` (registered again from ``initial``) to the trial's end or start.

        Parameters
        ----------
        frame : int
            First frame of the run.
        initial : mapping of str to (4, 4) array
            Starting poses in ``frame``.
        out_dir : Path
            Folder of the run's own output (``poses.csv``, ``frames.jsonl``, ``track.json``).
        reverse : bool
            Track backwards, down to frame 0.
        stop : int, optional
            Last frame to track (included); default: the trial's last (first when reverse).
        on_rows : callable, optional
            ``on_rows(frame, rows, record)`` after each frame is written; may raise to stop
            the run.

        Returns
        -------
        dict
            The run's summary (``TrackSummary.to_json()``).
        """
        tracker = Tracker(self.trial)
        if reverse:
            first = 0 if stop is None else int(stop)
            order = frame_order(first, frame + 1, reverse=True)
        else:
            last = self.trial.n_frames - 1 if stop is None else int(stop)
            order = frame_order(frame, last + 1)
        poses_path = Path(out_dir) / "poses.csv"

        def forward(rec: dict[str, Any]) -> None:
            if on_rows is None:
                return
            k = int(rec["frame"])
            rows = [r for r in read_complete_frames(poses_path) if r.frame == k]
            on_rows(k, rows, rec)

        summary = tracker.run(out_dir, order, overwrite=True, initial=dict(initial),
                              on_frame=forward)
        return summary.to_json()
