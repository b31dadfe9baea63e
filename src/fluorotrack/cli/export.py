"""``fluorotrack export``: hand a result to another tool in the form it loads.

Usage::

    fluorotrack export autoscoper RESULT -o DIR [--trial TRIAL]
    fluorotrack export xmalab RESULT -o DIR [--trial TRIAL]

``autoscoper`` writes ``DIR/<task>.cfg`` and ``DIR/Tracking/<task>_<volume>.tra`` (one per
bone, the pose of the volume in Autoscoper's convention; opening the cfg loads them);
``xmalab`` writes ``DIR/<trial>_2Dpoints.csv`` (each bone's centroid projected into every
view) and ``DIR/<trial>_rigidbodies.csv``. ``RESULT`` is a register/track output folder (or
its poses.csv); ``--trial`` names the trial when the result does not. The work is in
:mod:`fluorotrack.pipeline.autoscoper_export` and :mod:`fluorotrack.pipeline.xmalab_export`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fluorotrack.cli._common import emit_json, info

NAME = "export"
HELP = "hand a result to Autoscoper (.tra + .cfg) or XMALab (2-D points, rigid bodies)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``export``."""
    sub = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    for target, text in (
        ("autoscoper", "one .tra per bone and a .cfg that opens the trial with those poses"),
        ("xmalab", "2-D point CSV of the bone centroids and rigid-body CSV"),
    ):
        cmd = sub.add_parser(target, help=text, description=text)
        cmd.add_argument("result", type=Path, metavar="RESULT",
                         help="register/track output folder, or its poses.csv")
        cmd.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                         help="output folder")
        cmd.add_argument("--trial", type=Path, default=None, metavar="TRIAL",
                         help="the trial of the poses (default: the one the result names)")
        cmd.add_argument("--json", action="store_true",
                         help="print one JSON object on stdout (human text goes to stderr)")


def run(args: argparse.Namespace) -> int:
    """Run ``export``."""
    if args.target == "autoscoper":
        from fluorotrack.pipeline.autoscoper_export import export_autoscoper

        result = export_autoscoper(args.result, args.output, args.trial)
        for bone, path in result.tra.items():
            info(f"{bone}: {result.tracked[bone]}/{result.n_frames} frames -> {path}")
        for note in result.notes:
            info(f"note: {note}")
        info(f"open in Autoscoper: {result.cfg}" if result.cfg else "no .cfg (no bone volume)")
    else:
        from fluorotrack.pipeline.xmalab_export import export_xmalab

        result = export_xmalab(args.result, args.output, args.trial)
        info(f"{len(result.bones)} bones, {result.n_frames} frames -> {result.points} and "
             f"{result.rigid_bodies}")
    if args.json:
        emit_json(result.to_json())
    return 0
