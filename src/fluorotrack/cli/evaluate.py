"""``fluorotrack evaluate``: registration errors of a result against truth, as in the paper."""

from __future__ import annotations

import argparse
import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.cli._common import console, emit_json, info, progress, to_jsonable
from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text, atomic_writer

NAME = "evaluate"
HELP = "compare a tracked result with truth poses or bead markers; print the error tables"

#: Marker diameter used when neither --bead-diameter nor the trial's [simulation] gives one.
DEFAULT_BEAD_DIAMETER_MM = 1.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "result", type=Path, help="result folder (with poses.csv, frames.jsonl) or a poses.csv"
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--truth", type=Path, default=None,
        help="truth poses.csv (default: the trial's `truth` key)",
    )  # fmt: skip
    source.add_argument(
        "--markers", action="store_true",
        help="truth from the bone beads (markers/<bone>.csv) detected in the frames",
    )  # fmt: skip
    parser.add_argument(
        "--unarticulated", nargs="+", default=[], metavar="BONE",
        help="bones imaged alone (the paper's unarticulated column)",
    )  # fmt: skip
    parser.add_argument(
        "--bead-diameter", type=float, default=None, metavar="MM",
        help="bone bead diameter for --markers (default: the trial's [simulation] "
        f"marker_diameter_mm, else {DEFAULT_BEAD_DIAMETER_MM})",
    )  # fmt: skip
    parser.add_argument(
        "--gate", type=float, default=30.0, metavar="PX",
        help="largest distance between a predicted and a detected bead (--markers)",
    )  # fmt: skip
    parser.add_argument(
        "--paper-table", type=int, choices=(1, 2), default=None,
        help="also show the paper's Table 1 (static) or 2 (dynamic) next to ours",
    )  # fmt: skip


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
        from fluorotrack.tracking.output import read_frame_records

        for rec in read_frame_records(records_path):
            k = int(rec["frame"])
            status = rec.get("status")
            if isinstance(status, str):
                # `register` writes one status per frame; its rows carry the per-bone ones.
                for bone in result.poses:
                    if k in result.poses[bone]:
                        result.status.setdefault((k, bone), status)
                status = None
            for bone, st in (status or {}).items():
                result.status[(k, bone)] = str(st)
            for bone, sc in (rec.get("scores") or {}).items():
                if sc is not None and np.isfinite(float(sc)):
                    result.scores.setdefault(bone, {}).setdefault(k, float(sc))
    return result


def load_truth(
    trial: Any, args: argparse.Namespace, result: Result
) -> tuple[dict[str, dict[int, np.ndarray]], Path | None, Any]:
    """Return the truth poses, the truth file (None for markers) and the marker truth."""
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    if getattr(args, "markers", False):
        from fluorotrack.evaluation.markers import marker_truth
        from fluorotrack.io.xmalab import read_frame_spec

        beads = {}
        for name, spec in trial.bones.items():
            if spec.markers is not None:
                beads[name] = read_frame_spec(spec.markers)[0]
        if not beads:
            raise InputError(f"{trial.path}: no bone has a `markers` file (needed by --markers)")
        initial = {n: s.initial_pose for n, s in trial.bones.items() if s.initial_pose is not None}
        diameter = args.bead_diameter
        if diameter is None:
            diameter = float(trial.simulation.get("marker_diameter_mm", DEFAULT_BEAD_DIAMETER_MM))
        trapezoids = {c: s.trapezoid for c, s in trial.camera_settings.items()}
        with progress("marker truth", trial.n_frames) as advance:
            truth = marker_truth(
                trial.frames, trial.n_frames, trial.cameras, beads, initial,
                bead_diameter_mm=diameter, gate_px=args.gate, trapezoids=trapezoids,
                result_poses=result.poses, progress=advance,
            )  # fmt: skip
        return truth.poses, None, truth
    truth_path = args.truth if args.truth is not None else trial.truth
    if truth_path is None:
        raise InputError(f"{trial.path}: no `truth` key; give --truth FILE or --markers")
    truth_path = Path(truth_path)
    return poses_by_bone(read_poses_csv(truth_path)), truth_path, None


def json_clean(obj: Any) -> Any:
    """Return ``obj`` as plain JSON values with NaN and infinities replaced by None."""

    def clean(value: Any) -> Any:
        if isinstance(value, float):
            return value if np.isfinite(value) else None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, list):
            return [clean(v) for v in value]
        return value

    return clean(to_jsonable(obj))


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


def evaluate(trial: Any, result: Result, args: argparse.Namespace, out_dir: Path) -> Evaluation:
    """Compute, write and return the evaluation of ``result``.

    Writes ``evaluation.md``, ``evaluation.csv`` (per bone / group / all),
    ``evaluation_frames.csv`` (per frame and bone) and ``evaluation.json`` into ``out_dir``.
    """
    from fluorotrack.evaluation.errors import compute_errors, summarize_errors
    from fluorotrack.evaluation.tables import (
        errors_csv,
        errors_markdown,
        paper_comparison_markdown,
    )

    truth, truth_path, markers = load_truth(trial, args, result)
    bones = trial.load_bones()
    unknown = [b for b in truth if b not in bones]
    if unknown:
        raise InputError(
            f"{truth_path or 'markers'}: bones {', '.join(unknown)} are not bones of the trial"
        )
    table = compute_errors(
        truth, result.poses, {b: bones[b].tf_model_anat for b in truth}, status=result.status
    )
    summary = summarize_errors(table, unarticulated=args.unarticulated)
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
    if getattr(args, "paper_table", None):
        markdown += "\n" + paper_comparison_markdown(summary, table=args.paper_table)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "evaluation.md", markdown)
    atomic_write_text(out_dir / "evaluation.csv", errors_csv(summary))
    _write_frames_csv(out_dir / "evaluation_frames.csv", table.rows())
    atomic_write_text(out_dir / "evaluation.json", json.dumps(json_clean(summary), indent=2))
    return Evaluation(summary=summary, table=table, markdown=markdown, truth=truth)


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from fluorotrack.io.trial import load_trial

    trial = load_trial(args.trial)
    result = load_result(args.result)
    out_dir = args.result if args.result.is_dir() else args.result.parent
    evaluation = evaluate(trial, result, args, out_dir)
    if args.json:
        emit_json(json_clean(evaluation.summary))
    else:
        # tables must not be re-wrapped to the terminal width, nor read as rich markup
        console.print(evaluation.markdown, soft_wrap=True, markup=False)
        info(f"written: {out_dir / 'evaluation.md'}, .csv, .json, evaluation_frames.csv")
    return 0
