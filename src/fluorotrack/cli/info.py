"""``fluorotrack info``: summary of a trial and what it lacks."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.markup import escape
from rich.table import Table

from fluorotrack.cli._common import console, emit_json, info

NAME = "info"
HELP = "summarise a trial: cameras, frames, image sizes, bones, truth and what is missing"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``info``."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "--check-frames",
        action="store_true",
        help="decode every frame of every camera (default: the first and the last only)",
    )


def _print(summary: dict[str, Any]) -> None:
    rate = summary["frame_rate"]
    info(
        f"[bold]{escape(summary['name'])}[/bold]  {escape(summary['trial'])}\n"
        f"{summary['n_frames']} frames"
        + (f" at {rate:g} Hz" if rate else "")
        + (f" - {escape(summary['description'])}" if summary["description"] else "")
    )
    cams = Table(title="cameras", title_justify="left")
    for col in ("camera", "calibration", "image (WxH)", "frames", "source (mm)", "f (px)"):
        cams.add_column(col)
    for cam in summary["cameras"]:
        src = ", ".join(f"{round(x, 1) + 0.0:.1f}" for x in cam["source_position_mm"])
        cams.add_row(
            escape(cam["name"]),
            escape(cam["calibration"]),
            f"{cam['width']}x{cam['height']}",
            str(cam["n_frames"]),
            src,
            f"{cam['principal_distance_px']:.1f}",
        )
    console.print(cams)
    bones = Table(title="bones", title_justify="left")
    columns = ("bone", "mesh", "faces", "closed", "frame file", "volume", "initial pose",
               "landmarks")  # fmt: skip
    for col in columns:
        bones.add_column(col)
    for bone in summary["bones"]:
        bones.add_row(
            escape(bone["name"]),
            escape(bone["mesh"]),
            str(bone["faces"]),
            "yes" if bone["closed"] else "NO",
            escape(bone["frame_file"] or "-"),
            _volume_text(bone["volume"]),
            "yes" if bone["initial_pose"] else "-",
            str(bone["landmarks"]),
        )
    console.print(bones)
    truth = escape(summary["truth"] or "-")
    info(f"truth: {truth}    frames decoded: {summary['frames_checked']}")
    if summary["missing"]:
        info("[bold]missing:[/bold]")
        for line in summary["missing"]:
            info(f"  - {escape(line)}")
    else:
        info("nothing missing")


def _volume_text(volume: dict[str, Any] | None) -> str:
    if volume is None:
        return "-"
    size = "x".join(str(n) for n in volume["shape"])
    return escape(f"{volume['file']} ({size})")


def run(args: argparse.Namespace) -> int:
    """Load the trial, print its summary; exit 2 on the first problem."""
    from fluorotrack.pipeline.info import trial_info

    summary = trial_info(args.trial, check_frames=args.check_frames)
    if args.json:
        emit_json(summary)
    else:
        _print(summary)
    return 0
