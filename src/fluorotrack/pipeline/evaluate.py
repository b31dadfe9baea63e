"""Errors of a result against truth poses or bead markers (``fluorotrack evaluate``)."""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text, atomic_writer, json_safe
from fluorotrack.pipeline.progress import SILENT, Reporter

#: Marker diameter used when neither the options nor the trial's [simulation] give one.
DEFAULT_BEAD_DIAMETER_MM = 1.5


@dataclass(frozen=True)
class EvaluateOptions:
    """What ``fluorotrack evaluate`` lets a user choose.

    Attributes
    ----------
    truth : Path or None
        Truth poses.csv (None: the trial's ``truth`` key), unless ``markers``.
    markers : bool
        Truth from the bone beads (``markers/<bone>.csv``) detected in the frames.
    unarticulated : tuple of str
        Bones imaged alone (the paper's unarticulated column).
    bead_diameter_mm : float or None
        Bone bead diameter for marker truth (None: the trial's ``[simulation]``
        ``marker_diameter_mm``, else :data:`DEFAULT_BEAD_DIAMETER_MM`).
    gate_px : float
        Largest distance between a predicted and a detected bead (marker truth).
    paper_table : int or None
        1 or 2: also the paper's Table 1 (static) or 2 (dynamic) next to ours.
    """

    truth: Path | None = None
    markers: bool = False
    unarticulated: tuple[str, ...] = ()
    bead_diameter_mm: float | None = None
    gate_px: float = 30.0
    paper_table: int | None = None


@dataclass
class Result:
    """A tracking result read from its folder.

    Attributes
    ----------
    poses_path : Path
        The poses.csv.
    rows : list of PoseRow
        Its rows.
    poses : dict of str to dict of int to (4, 4) array
        ``tf_world_bone`` per bone and frame.
    status : dict of (int, str) to str
        Status per (frame, bone): the ``status`` column, and ``frames.jsonl`` statuses
        (which also name the failed bones that have no row).
    scores : dict of str to dict of int to float
        Score per bone and frame (``score`` column, else ``frames.jsonl`` ``scores``).
    """

    poses_path: Path
    rows: list[Any]
    poses: dict[str, dict[int, np.ndarray]]
    status: dict[tuple[int, str], str] = field(default_factory=dict)
    scores: dict[str, dict[int, float]] = field(default_factory=dict)


def load_result(path: Path) -> Result:
    """Read a result folder (``poses.csv`` and, when present, ``frames.jsonl``) or a CSV.

    Raises
    ------
    InputError
        If there is no poses.csv or it cannot be read.
    """
    from fluorotrack.io.poses import poses_by_bone, read_complete_frames

    path = Path(path)
    poses_path = path / "poses.csv" if path.is_dir() else path
    if not poses_path.is_file():
        raise InputError(f"{poses_path}: no poses.csv (give a result folder or a poses.csv)")
    rows = read_complete_frames(poses_path)
    result = Result(poses_path=poses_path, rows=rows, poses=poses_by_bone(rows))
    for r in rows:
        if "status" in r.extra and str(r.extra["status"]).strip():
            result.status[(r.frame, r.bone)] = str(r.extra["status"])
        score = r.extra.get("score")
        if isinstance(score, float) and np.isfinite(score):
            result.scores.setdefault(r.bone, {})[r.frame] = score
    records_path = poses_path.parent / "frames.jsonl"
    if records_path.is_file():
        from fluorotrack.io.frame_records import FrameRecord, read_frame_records

        for doc in read_frame_records(records_path):
            rec = FrameRecord.from_json(doc)
            for bone, st in rec.status.items():
                # a row's own status wins; the record adds the failed bones, which have none
                result.status.setdefault((rec.frame, bone), st)
            for bone, sc in rec.scores.items():
                if sc is not None and np.isfinite(float(sc)):
                    result.scores.setdefault(bone, {}).setdefault(rec.frame, float(sc))
    return result


def load_truth(
    trial: Any, options: EvaluateOptions, result: Result, *, reporter: Reporter = SILENT
) -> tuple[dict[str, dict[int, np.ndarray]], Path | None, Any]:
    """Return the truth poses, the truth file (None for markers) and the marker truth."""
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    if options.markers:
        from fluorotrack.evaluation.markers import marker_truth
        from fluorotrack.io.xmalab import read_frame_spec

        beads = {}
        for name, spec in trial.bones.items():
            if spec.markers is not None:
                beads[name] = read_frame_spec(spec.markers)[0]
        if not beads:
            raise InputError(f"{trial.path}: no bone has a `markers` file (needed by --markers)")
        initial = {n: s.initial_pose for n, s in trial.bones.items() if s.initial_pose is not None}
        diameter = options.bead_diameter_mm
        if diameter is None:
            diameter = float(trial.simulation.get("marker_diameter_mm", DEFAULT_BEAD_DIAMETER_MM))
        trapezoids = {c: s.trapezoid for c, s in trial.camera_settings.items()}
        with reporter.progress("marker truth", trial.n_frames) as advance:
            truth = marker_truth(
                trial.frames, trial.n_frames, trial.cameras, beads, initial,
                bead_diameter_mm=diameter, gate_px=options.gate_px, trapezoids=trapezoids,
                result_poses=result.poses, progress=advance,
            )  # fmt: skip
        return truth.poses, None, truth
    truth_path = options.truth if options.truth is not None else trial.truth
    if truth_path is None:
        raise InputError(f"{trial.path}: no `truth` key; give --truth FILE or --markers")
    truth_path = Path(truth_path)
    return poses_by_bone(read_poses_csv(truth_path)), truth_path, None


def _write_frames_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with atomic_writer(path) as fh:
        columns = ["frame", "bone", "status", "dx", "dy", "dz", "theta", "phi", "psi",
                   "distance_mm", "angle_deg"]  # fmt: skip
        writer = csv.DictWriter(fh, columns, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})


@dataclass
class Evaluation:
    """What :func:`evaluate` computed.

    Attributes
    ----------
    summary : dict
        :func:`~fluorotrack.evaluation.errors.summarize_errors` plus ``truth``, ``result``
        and (marker truth) ``marker_fit``.
    table : ErrorTable
        Per-frame errors.
    markdown : str
        The tables as printed.
    truth : dict of str to dict of int to (4, 4) array
        The truth poses used.
    """

    summary: dict[str, Any]
    table: Any
    markdown: str
    truth: dict[str, dict[int, np.ndarray]]
    out_dir: Path | None = None

    def to_json(self) -> dict[str, Any]:
        """Return the summary as plain JSON values (``fluorotrack evaluate --json``)."""
        return json_safe(self.summary)


def evaluate(trial: Any, result: Result, options: EvaluateOptions, out_dir: Path, *,
             reporter: Reporter = SILENT) -> Evaluation:
    """Compute, write and return the evaluation of ``result`` (a loaded trial and result).

    Writes ``evaluation.md``, ``evaluation.csv`` (per bone / group / all),
    ``evaluation_frames.csv`` (per frame and bone) and ``evaluation.json`` into ``out_dir``.
    """
    from fluorotrack.evaluation.errors import compute_errors, summarize_errors
    from fluorotrack.evaluation.tables import (
        errors_csv,
        errors_markdown,
        paper_comparison_markdown,
    )

    truth, truth_path, markers = load_truth(trial, options, result, reporter=reporter)
    bones = trial.load_bones()
    unknown = [b for b in truth if b not in bones]
    if unknown:
        raise InputError(
            f"{truth_path or 'markers'}: bones {', '.join(unknown)} are not bones of the trial"
        )
    table = compute_errors(
        truth, result.poses, {b: bones[b].tf_model_anat for b in truth}, status=result.status
    )
    summary = summarize_errors(table, unarticulated=list(options.unarticulated))
    summary["truth"] = str(truth_path) if truth_path is not None else "markers"
    summary["result"] = str(result.poses_path)
    if markers is not None:
        summary["marker_fit"] = markers.summary()
    markdown = errors_markdown(summary, title=f"Registration errors: {trial.name}")
    if markers is not None:
        fit = summary["marker_fit"]
        markdown += (
            f"- Marker truth: fit residual RMS {fit['residual_rms_mm']:.3f} mm "
            f"(max {fit['residual_max_mm']:.3f} mm), bead reprojection RMS "
            f"{fit['reprojection_rms_px']:.3f} px\n"
        )
        unfitted = {b: e["unfitted"] for b, e in fit["bones"].items() if e["unfitted"]}
        markdown += (
            f"- Frames without a marker fit (fewer than 3 consistent beads): "
            f"{sum(len(v) for v in unfitted.values())}"
            + "".join(f"; {b}: {v}" for b, v in unfitted.items())
            + "\n"
        )
    if options.paper_table:
        markdown += "\n" + paper_comparison_markdown(summary, table=options.paper_table)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "evaluation.md", markdown)
    atomic_write_text(out_dir / "evaluation.csv", errors_csv(summary))
    _write_frames_csv(out_dir / "evaluation_frames.csv", table.rows())
    atomic_write_text(out_dir / "evaluation.json", json.dumps(json_safe(summary), indent=2))
    return Evaluation(summary=summary, table=table, markdown=markdown, truth=truth,
                      out_dir=out_dir)


def evaluate_result(
    trial_path: str | os.PathLike[str],
    result_path: str | os.PathLike[str],
    options: EvaluateOptions | None = None,
    *,
    reporter: Reporter = SILENT,
) -> Evaluation:
    """Evaluate a result folder (or poses.csv) of a trial; write the files beside it.

    Parameters
    ----------
    trial_path : path-like
        Trial folder or its ``trial.toml``.
    result_path : path-like
        Result folder (``poses.csv``, ``frames.jsonl``) or a ``poses.csv``; the evaluation
        files go into the folder (or the CSV's folder).
    options : EvaluateOptions, optional
    reporter : Reporter
        Receives the progress of marker truth.
    """
    from fluorotrack.io.trial import load_trial

    result_path = Path(result_path)
    trial = load_trial(trial_path)
    result = load_result(result_path)
    out_dir = result_path if result_path.is_dir() else result_path.parent
    return evaluate(trial, result, options or EvaluateOptions(), out_dir, reporter=reporter)
