"""``fluorotrack register``: register the bones of chosen frames, each frame independently."""

from __future__ import annotations

import argparse
from pathlib import Path

from fluorotrack.cli._common import ConsoleReporter, emit_json, info

NAME = "register"
HELP = "register every bone in chosen frames independently (edge matching, Ito et al. 2015)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "-o", "--output", type=Path, required=True, metavar="OUT",
        help="output folder: OUT/poses.csv (score, status columns) and OUT/frames.jsonl",
    )  # fmt: skip
    parser.add_argument(
        "--frames", default=None, metavar="A:B",
        help="frames A to B-1 (Python slice, 0-based, negative from the end: -3: is the "
        "last three; 'K' for one frame; default: all)",
    )  # fmt: skip
    parser.add_argument(
        "--initial", type=Path, default=None, metavar="POSES.csv",
        help="initial poses, one row per frame and bone (default: the trial's initial_pose "
        "for every frame)",
    )  # fmt: skip
    parser.add_argument(
        "--picks", type=Path, default=None, metavar="PICKS.csv",
        help="landmarks picked on the meshes and in two or more views (fluorotrack-picks/1, "
        "3 or more per bone and frame): those bones start, in those frames, from the rigid "
        "fit of the triangulated landmarks; the other bones from --initial or the trial",
    )  # fmt: skip
    parser.add_argument(
        "--no-axis-scan", action="store_true",
        help="start picked bones from their picks as they are (default: each is first "
        "scanned about and along its long axis at the coarse level, docs/registration.md)",
    )  # fmt: skip
    parser.add_argument(
        "--similarity", choices=("paper", "gaussian", "gradient", "pathlength", "drr"),
        default=None,
        help="similarity mode with its own defaults (default: the trial's [registration] "
        "table, else registration.options.recommended_settings: drr when every bone has a "
        "volume, else pathlength; penalty in the last stage)",
    )  # fmt: skip
    parser.add_argument(
        "--optimizer", choices=("analytic", "fd", "auto"), default=None,
        help="analytic: BFGS on analytic gradients (the drr similarity with every bone's "
        "volume); fd: BFGS on finite differences; auto: analytic where it applies (default: "
        "the trial's [registration] optimizer, else auto in the drr default with volumes, "
        "else fd)",
    )  # fmt: skip
    parser.add_argument(
        "--no-penalty", action="store_true", help="leave out the penetration penalty of Eq. 2"
    )
    parser.add_argument(
        "--overwrite", action="store_true",
        help="replace the results already in OUT (of register, track or another run)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Register the chosen frames and write poses.csv and frames.jsonl."""
    from fluorotrack.pipeline.register import RegisterOptions, register_trial

    options = RegisterOptions(frames=args.frames, initial=args.initial, picks=args.picks,
                              axis_scan=not args.no_axis_scan,
                              similarity=args.similarity, use_penalty=not args.no_penalty,
                              optimizer=args.optimizer, overwrite=args.overwrite)
    run_ = register_trial(args.trial, args.output, options, reporter=ConsoleReporter())
    summary = run_.to_json()
    info(
        f"{summary['converged']}/{summary['frames']} frames converged, "
        f"{summary['seconds_per_frame']:.2f} s/frame, "
        f"{summary['evaluations_per_second']:.0f} evaluations/s -> {run_.poses}"
    )
    if args.json:
        emit_json(summary)
    return 0
