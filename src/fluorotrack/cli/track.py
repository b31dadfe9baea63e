"""``fluorotrack track``: register every frame of a trial, predicting motion between frames."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

NAME = "track"
HELP = "track the bones of a trial through its frames (poses.csv + frames.jsonl)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument("-o", "--output", type=Path, required=True,
                        help="output folder (poses.csv, frames.jsonl, track.json)")
    parser.add_argument("--frames", metavar="A:B", default=None,
                        help="frame range, B excluded (default: all frames)")
    parser.add_argument("--reverse", action="store_true",
                        help="track backwards, from the last frame of the range to the first")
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
    parser.add_argument("--initial", type=Path, default=None, metavar="POSES_CSV",
                        help="take the first tracked frame's starting poses from this "
                        "poses.csv (e.g. a forward run's, to track backwards with --reverse)")


def _initial_from(path: Path, frame: int, bones: list[str]) -> dict[str, Any]:
    from fluorotrack.errors import InputError
    from fluorotrack.io.poses import read_poses_csv

    rows = {r.bone: r.tf_world_bone for r in read_poses_csv(path) if r.frame == frame}
    missing = [b for b in bones if b not in rows]
    if missing:
        raise InputError(f"{path}: no pose of {', '.join(missing)} in frame {frame}")
    return rows


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from dataclasses import replace

    from rich.table import Table

    from fluorotrack.cli._common import console, emit_json, info, progress
    from fluorotrack.io.trial import load_trial
    from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order, parse_frames

    trial = load_trial(args.trial)
    table = (trial.options or {}).get("tracking", {})
    options = TrackingOptions.from_mapping(table, source=f"{trial.path}: [tracking]")
    predictor = "velocity" if args.no_template else args.predictor
    if predictor is not None:
        options = replace(options, predictor=predictor)
    start, stop = parse_frames(args.frames, trial.n_frames)
    order = frame_order(start, stop, reverse=args.reverse)
    tracker = Tracker(trial, options=options)
    initial = None
    if args.initial is not None:
        initial = _initial_from(args.initial, order[0], list(tracker.bones))
    elif args.resume and (args.output / "track.json").is_file() and any(
            s.initial_pose is None for s in trial.bones.values()):
        import json

        import numpy as np

        stored = json.loads((args.output / "track.json").read_text()).get("initial") or {}
        initial = {n: np.asarray(t, dtype=np.float64) for n, t in stored.items()}
    elif not args.resume and any(s.initial_pose is None for s in trial.bones.values()):
        from fluorotrack.pipeline.initialize import missing_initial_poses

        missing = [n for n, s in trial.bones.items() if s.initial_pose is None]
        info(f"bone(s) {', '.join(missing)} have no initial_pose: searching for them in "
             f"frame {order[0]} (fluorotrack init; docs/initialization.md)")
        initial = missing_initial_poses(trial, [order[0]])[order[0]]
    elif order[0] != 0 and not args.resume:
        info(f"[yellow]note:[/] starting at frame {order[0]} from the trial's initial_pose "
             "(given for frame 0); use --initial POSES_CSV to start from tracked poses")
    info(f"tracking {len(tracker.bones)} bone(s) through {len(order)} frame(s) of "
         f"{trial.name} ({options.predictor} prediction) into {args.output}")
    with progress("track", total=len(order)) as advance:
        summary = tracker.run(args.output, order, resume=args.resume,
                              overwrite=args.overwrite, initial=initial,
                              on_frame=lambda rec: advance(1))
    grid = Table(title="tracking", show_edge=False)
    for col in ("bone", "ok", "low-score", "failed", "template", "velocity", "previous"):
        grid.add_column(col, justify="left" if col == "bone" else "right")
    for bone, counts in summary.status_counts.items():
        used = summary.predictor_counts[bone]
        grid.add_row(bone, *(str(counts[s]) for s in ("ok", "low-score", "failed")),
                     *(str(used[p]) for p in ("template", "velocity", "previous")))
    console.print(grid)
    stale = tracker.stale_lock
    if stale:
        info(f"[yellow]note:[/] took over the lock of a run that is gone (pid {stale.get('pid')}, "
             f"since {stale.get('since')})")
    if summary.resumed:
        info(f"{summary.resumed} frame(s) were already complete (resumed)")
    timing = (f"{summary.seconds_per_frame:.2f} s per frame; "
              if summary.seconds_per_frame == summary.seconds_per_frame else "")
    info(f"{timing}poses in {args.output / 'poses.csv'}")
    if args.json:
        emit_json(summary.to_json())
    return 0
