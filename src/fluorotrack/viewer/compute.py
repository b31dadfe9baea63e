"""The viewer's runs of registration and tracking ("register from here", "track from here").

The viewer calls the pipeline here, never the registration and tracking layers:
:func:`fluorotrack.pipeline.register.register_frame` with
:func:`fluorotrack.pipeline.track.tracking_registrar` (the registration settings of
``fluorotrack track``: the trial's ``[registration]`` table on top of
``registration.options.RECOMMENDED_SETTINGS`` when it names no similarity), and
:func:`fluorotrack.pipeline.track.track_frames` (the trial's ``[tracking]`` table, as
``fluorotrack track``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.io.poses import PoseRow, read_complete_frames
from fluorotrack.pipeline.register import register_frame
from fluorotrack.pipeline.track import TrackOptions, track_frames, tracking_registrar


class Computations:
    """Registration and tracking of one trial for the viewer (the registrar built once).

    Parameters
    ----------
    trial : Trial
        The loaded trial.
    """

    def __init__(self, trial: Any) -> None:
        self.trial = trial
        self._registrar: Any = None

    @property
    def registrar(self) -> Any:
        """The trial's registrar (built on first use: signed distance fields take a while)."""
        if self._registrar is None:
            self._registrar = tracking_registrar(self.trial)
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
        result = register_frame(self.registrar, self.trial, frame, initial)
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
        if reverse:
            frames = range(0 if stop is None else int(stop), frame + 1)
        else:
            frames = range(frame, (self.trial.n_frames - 1 if stop is None else int(stop)) + 1)
        poses_path = Path(out_dir) / "poses.csv"

        def forward(rec: dict[str, Any]) -> None:
            if on_rows is None:
                return
            k = int(rec["frame"])
            rows = [r for r in read_complete_frames(poses_path) if r.frame == k]
            on_rows(k, rows, rec)

        summary = track_frames(self.trial, out_dir, TrackOptions(reverse=reverse, overwrite=True),
                               frames=frames, initial=initial, on_frame=forward)
        return summary.to_json()
