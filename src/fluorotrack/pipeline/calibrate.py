"""Calibrate the cameras of a biplanar system from a calibration folder (``calibrate``)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluorotrack.calibration.solve import CalibrationOptions
from fluorotrack.pipeline.progress import SILENT, Reporter


@dataclass
class CalibrationRun:
    """What :func:`calibrate_folder` computed and wrote.

    Attributes
    ----------
    result : CalibrationResult
    paths : dict
        :func:`fluorotrack.calibration.report.write_outputs`'s paths (``cameras``, ``dlt``,
        ``report_md``, ...).
    output : Path
    """

    result: Any
    paths: dict[str, Any]
    output: Path
    summary: dict[str, Any] = field(init=False)

    def __post_init__(self) -> None:
        self.summary = self.result.summary()

    def to_json(self) -> dict[str, Any]:
        """Return the summary ``fluorotrack calibrate --json`` prints (with ``output``)."""
        return {**self.summary, "output": str(self.output)}


def calibrate_folder(
    folder: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    options: CalibrationOptions | None = None,
    *,
    objects: Mapping[str, str] | None = None,
    cameras: list[str] | None = None,
    units: str | None = None,
    overlays: bool = True,
    reporter: Reporter = SILENT,
) -> CalibrationRun:
    """Calibrate the cameras from a ``fluorotrack-calibration/1`` folder; write the outputs.

    Parameters
    ----------
    folder : path-like
        The calibration folder.
    out_dir : path-like
        Output folder: ``cameras.toml``, ``dlt.csv``, ``mayacam/``, report, PNGs.
    options : CalibrationOptions, optional
    objects : mapping of str to str, optional
        Bead files replacing objects' (name -> XMALab frame-spec CSV).
    cameras : list of str, optional
        Calibrate only these cameras (default: all).
    units : str, optional
        Units of the object files (default: the folder's, else mm).
    overlays : bool
        Also write one PNG per image.
    reporter : Reporter
        Receives the calibration's progress lines.
    """
    from fluorotrack.calibration.layout import read_calibration
    from fluorotrack.calibration.report import write_outputs
    from fluorotrack.calibration.solve import calibrate

    layout = read_calibration(folder, objects=dict(objects or {}), cameras=cameras or None,
                              units=units)
    reporter.message(f"calibrating {', '.join(layout.cameras)} from {len(layout.placements)} "
                     f"placements of {layout.path}")
    result = calibrate(layout, options or CalibrationOptions(), progress=reporter.message)
    paths = write_outputs(result, out_dir, overlays=overlays)
    return CalibrationRun(result, paths, Path(out_dir))
