"""``fluorotrack init``: find every bone's pose in chosen frames, without a hand-placed start."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "init"
HELP = "find the bones' poses without a starting pose (group search or picked landmarks)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "-o", "--output", type=Path, required=True, metavar="OUT",
        help="output folder: OUT/poses.csv (score, confidence; for --initial), "
        "OUT/frames.jsonl, OUT/overlays/*.png",
    )  # fmt: skip
    parser.add_argument(
        "--frame", default="0", metavar="K",
        help="frame to initialise (0-based; 'A:B' for several; default 0)",
    )  # fmt: skip
    parser.add_argument(
        "--picks", type=Path, default=None, metavar="PICKS.csv",
        help="landmarks picked in both views (fluorotrack-picks/1, 3 or more per bone): "
        "those bones start from the picks instead of the search",
    )  # fmt: skip
    parser.add_argument(
        "--orientation-deg", type=float, default=None, metavar="DEG",
        help="search only orientations within DEG of the reference (default: the trial's "
        "[init] orientation_deg, else 180 = the whole sphere)",
    )  # fmt: skip
    parser.add_argument("--no-overlays", action="store_true", help="write no overlay PNGs")


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from fluorotrack.cli._common import ConsoleReporter, emit_json, info
    from fluorotrack.pipeline.initialize import InitTrialOptions, init_trial

    options = InitTrialOptions(frames=args.frame, picks=args.picks,
                               orientation_deg=args.orientation_deg,
                               overlays=not args.no_overlays)
    result = init_trial(args.trial, args.output, options, reporter=ConsoleReporter())
    for k, r in result.results.items():
        parts = ", ".join(f"{b} {r.scores[b]:.3f} ({r.confidence[b]:.2f})" for b in r.poses)
        info(f"frame {k} [{r.method}, {r.seconds['total']:.1f} s]: score (confidence) {parts}")
    info(f"poses -> {result.poses}")
    if args.json:
        emit_json(result.to_json())
    return 0
