"""``fluorotrack report``: joint kinematics, plots, overlays, exports and ``index.html``."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from fluorotrack.cli._common import ConsoleReporter, emit_json, info, positive_int

NAME = "report"
HELP = "write joint angles, plots, contour overlays, exports and an index.html for a result"


def _joint(text: str) -> tuple[str, str, str]:
    name, sep, pair = text.partition("=")
    moving, sep2, reference = pair.partition(":")
    if not sep or not sep2 or not name or not moving or not reference:
        raise argparse.ArgumentTypeError(f"expected NAME=MOVING:REFERENCE, got {text!r}")
    if not re.fullmatch(r"[A-Za-z0-9_.+-]+", name):
        raise argparse.ArgumentTypeError(
            f"joint name {name!r}: use letters, digits and _ . + - only (it names files)"
        )
    return name, moving, reference


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "result", type=Path, help="result folder (with poses.csv, frames.jsonl) or a poses.csv"
    )
    parser.add_argument("-o", "--output", type=Path, required=True, help="report folder")
    parser.add_argument(
        "--joint", type=_joint, action="append", default=None, metavar="NAME=A:B",
        help="joint NAME: motion of bone A relative to bone B (repeatable; default: each "
        "bone relative to the one before it in the trial)",
    )  # fmt: skip
    parser.add_argument(
        "--zero-frame", type=int, default=None, metavar="K",
        help="frame at which joint angles and translations are zero",
    )  # fmt: skip
    parser.add_argument(
        "--lowpass", type=float, default=None, metavar="HZ",
        help="zero-phase Butterworth low-pass of the joint angles (cut-off in Hz)",
    )  # fmt: skip
    parser.add_argument("--gif", action="store_true", help="also write an animated GIF")
    parser.add_argument(
        "--overlay-crop", type=float, default=None, metavar="PX",
        help="cut each overlay view to the bones plus PX pixels (large frames, small bones)",
    )  # fmt: skip
    parser.add_argument(
        "--overlay-every", type=positive_int, default=1, metavar="N",
        help="draw the overlay of every N-th frame (default: every frame)",
    )  # fmt: skip
    parser.add_argument(
        "--truth", type=Path, default=None,
        help="truth poses.csv (default: the trial's `truth` key when it exists)",
    )  # fmt: skip
    parser.add_argument(
        "--unarticulated", nargs="+", default=[], metavar="BONE",
        help="bones imaged alone, for the error table",
    )  # fmt: skip
    parser.add_argument(
        "--paper-table", type=int, choices=(1, 2), default=None,
        help="show the paper's Table 1 (static) or 2 (dynamic) next to the error table",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from fluorotrack.pipeline.report import ReportOptions, build_report

    options = ReportOptions(
        joints=tuple(args.joint) if args.joint else None, zero_frame=args.zero_frame,
        lowpass_hz=args.lowpass, gif=args.gif, overlay_every=args.overlay_every,
        overlay_crop_px=args.overlay_crop,
        truth=args.truth, unarticulated=tuple(args.unarticulated), paper_table=args.paper_table,
    )
    report = build_report(args.trial, args.result, args.output, options,
                          reporter=ConsoleReporter())
    written = report.written
    if args.json:
        emit_json(report.to_json())
    else:
        if "c3d" not in written["exports"]:
            info("C3D export left out: ezc3d is not installed (pip install 'fluorotrack[c3d]')")
        info(f"report written: {written['index']}")
        info(f"  {len(written['plots'])} plot files, {len(written['overlays'])} overlays, "
             f"{len(written['exports'])} exports")  # fmt: skip
    return 0
