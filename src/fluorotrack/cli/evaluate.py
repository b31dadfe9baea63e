"""``fluorotrack evaluate``: registration errors of a result against truth, as in the paper."""

from __future__ import annotations

import argparse
from pathlib import Path

from fluorotrack.cli._common import ConsoleReporter, console, emit_json, info
from fluorotrack.pipeline.evaluate import DEFAULT_BEAD_DIAMETER_MM

NAME = "evaluate"
HELP = "compare a tracked result with truth poses or bead markers; print the error tables"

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


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from fluorotrack.pipeline.evaluate import EvaluateOptions, evaluate_result

    options = EvaluateOptions(
        truth=args.truth, markers=args.markers, unarticulated=tuple(args.unarticulated),
        bead_diameter_mm=args.bead_diameter, gate_px=args.gate, paper_table=args.paper_table,
    )
    evaluation = evaluate_result(args.trial, args.result, options, reporter=ConsoleReporter())
    out_dir = evaluation.out_dir
    if args.json:
        emit_json(evaluation.to_json())
    else:
        # tables must not be re-wrapped to the terminal width, nor read as rich markup
        console.print(evaluation.markdown, soft_wrap=True, markup=False)
        info(f"written: {out_dir / 'evaluation.md'}, .csv, .json, evaluation_frames.csv")
    return 0
