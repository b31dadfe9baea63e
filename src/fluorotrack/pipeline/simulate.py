"""Simulate a trial: the simulator with the demo meshes as its default bone models."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fluorotrack.simulate.trial import SimulationOptions

#: Keys of the simulator's summary that ``fluorotrack simulate --json`` prints.
SHORT_KEYS = ("preset", "output", "frames", "bones", "max_penetration_mm", "seconds_per_frame",
              "calibration", "fov", "seed")


@dataclass
class SimulationRun:
    """What :func:`simulate_trial` wrote.

    Attributes
    ----------
    summary : dict
        The simulator's summary (also in ``simulation.json``) with ``output`` added.
    """

    summary: dict[str, Any]

    @property
    def output(self) -> Path:
        """The trial folder."""
        return Path(self.summary["output"])

    def to_json(self) -> dict[str, Any]:
        """Return the short summary: :data:`SHORT_KEYS` and ``seconds_total``."""
        short = {k: self.summary[k] for k in SHORT_KEYS if k in self.summary}
        short["seconds_total"] = self.summary["seconds"]["total"]
        return short


def simulate_trial(
    out_dir: str | os.PathLike[str],
    options: SimulationOptions,
    *,
    progress: Callable[[int], None] | None = None,
) -> SimulationRun:
    """Render a simulated trial into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Trial folder (created).
    options : SimulationOptions
        Preset and settings; without ``options.meshes`` the demo vertebrae of the real CT
        (:func:`fluorotrack.pipeline.meshes.demo_meshes`, cached under
        ``cache_dir()/simulate/meshes``) are the bone models.
    progress : callable, optional
        Called with ``1`` after each frame and each calibration placement.
    """
    from fluorotrack.data import cache_dir
    from fluorotrack.pipeline.meshes import demo_meshes
    from fluorotrack.simulate.presets import get_preset
    from fluorotrack.simulate.trial import simulate

    mesh_paths = None
    if options.meshes is None and get_preset(options.preset).moving:
        mesh_paths = demo_meshes(cache_dir() / "simulate" / "meshes")
    return SimulationRun(simulate(out_dir, options, progress=progress, mesh_paths=mesh_paths))
