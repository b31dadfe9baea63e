"""``fluorotrack track``: register every frame of a trial, predicting motion between frames."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "track"
HELP = "track the bones of a trial through its frames (poses.csv + frames.jsonl)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument("-o", "--output", type=Path, required=True,
                        help="output folder (poses.csv, frames.jsonl, track.json)")
    parser.add_argument("--frames", metavar="A:B", default=None,
                        help="frame range, B excluded, negative from the end (-3: is the last "
                        "three; default: all frames)")
    parser.add_argument("--reverse", action="store_true",
                        help="track backwards, from the last frame of the range to the first "
                        "(= --direction backward)")
    parser.add_argument("--direction", choices=("forward", "backward", "both"),
                        default="forward",
                        help="forward (default), backward, or both: two runs (OUTPUT/forward, "
                        "OUTPUT/backward) compared per frame, the better pose kept in "
                        "OUTPUT/poses.csv, their disagreement in OUTPUT/directions.json")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in OUTPUT after its last complete frame")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a run already in OUTPUT")
    parser.add_argument("--predictor", choices=("template", "velocity", "previous"),
                        default=None,
                        help="motion prediction between frames (default: the trial's "
                        "[tracking] predictor, else template)")
    parser.add_argument("--no-template", action="store_true",
                        help="no template matching: constant-velocity prediction only "
                        "(same as --predictor velocity)")
    parser.add_argument("--optimizer", choices=("analytic", "fd"), default=None,
                        help="registration of each frame: analytic (joint L-BFGS-B on "
                        "analytic gradients) or fd (BFGS on finite differences); default: "
                        "the trial's [registration] optimizer, else fd")
    parser.add_argument("--refine", action="store_true", default=None,
                        help="after tracking, the temporal refinement: outliers re-solved "
                        "from their neighbours, every frame again with a smoothness prior "
                        "(OUTPUT/tracked holds the tracking run, OUTPUT/refine.jsonl the "
                        "steps; default: the trial's [tracking] refine, else off)")
    parser.add_argument("--initial", type=Path, default=None, metavar="POSES_CSV",
                        help="take the first tracked frame's starting poses from this "
                        "poses.csv (e.g. a forward run's, to track backwards with --reverse)")


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from rich.table import Table

    from fluorotrack.cli._common import ConsoleReporter, console, emit_json, info
    from fluorotrack.pipeline.track import TrackOptions, track_trial

    options = TrackOptions(
        frames=args.frames, reverse=args.reverse, resume=args.resume, overwrite=args.overwrite,
        predictor="velocity" if args.no_template else args.predictor, initial=args.initial,
        direction=args.direction,
        optimizer=args.optimizer, refine=args.refine,
    )
    summary = track_trial(args.trial, args.output, options, reporter=ConsoleReporter())
    grid = Table(title="tracking", show_edge=False)
    for col in ("bone", "ok", "low-score", "failed", "template", "velocity", "previous",
                "recovered"):
        grid.add_column(col, justify="left" if col == "bone" else "right")
    for bone, counts in summary.status_counts.items():
        used = summary.predictor_counts[bone]
        grid.add_row(bone, *(str(counts[s]) for s in ("ok", "low-score", "failed")),
                     *(str(used[p]) for p in ("template", "velocity", "previous", "recovered")))
    console.print(grid)
    if summary.resumed:
        info(f"{summary.resumed} frame(s) were already complete (resumed)")
    timing = (f"{summary.seconds_per_frame:.2f} s per frame; "
              if summary.seconds_per_frame == summary.seconds_per_frame else "")
    info(f"{timing}poses in {args.output / 'poses.csv'}")
    if args.json:
        emit_json(summary.to_json())
    return 0
