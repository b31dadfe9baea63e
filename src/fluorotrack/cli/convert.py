"""``fluorotrack convert``: pose and camera files between fluorotrack, Autoscoper and XMALab.

Pose formats: ``poses`` (fluorotrack poses.csv), ``tra`` (Autoscoper, one bone per file),
``xmalab-rb`` (XMALab rigid-body CSV, several bodies). Camera formats: ``cameras-toml``
(``[cameras.NAME] projection = 3x4``, optional ``width``/``height``; a trial.toml is read as
well), ``xmalab-dlt`` (11-row DLT CSV, one column per camera), ``mayacam`` (MayaCam 2.0, or
1.0 with ``--mayacam-version 1``; version detected on read).

Formats follow the suffix where it is unambiguous (``.tra``, ``.toml``, ``.txt``); a
``.csv`` input is recognised by its content, a ``.csv`` output needs ``--to`` for poses.
Several inputs (one ``.tra`` or MayaCam file per bone or camera) may be given before the
output. An output with ``{bone}`` or ``{camera}`` in its name is written once per bone or
camera.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fluorotrack.cli._common import ConsoleReporter, emit_json, info
from fluorotrack.pipeline.convert import FORMATS

NAME = "convert"
HELP = "convert poses (poses.csv, .tra, XMALab) and cameras (TOML, XMALab DLT, MayaCam)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``convert``.

    Long because: it is one ``add_argument`` call per option, in the order ``--help`` shows
    them.
    """
    parser.add_argument(
        "inputs",
        nargs="+",
        type=Path,
        metavar="INPUT",
        help="input file(s); several .tra or MayaCam files are allowed",
    )
    parser.add_argument(
        "output", type=Path, metavar="OUTPUT", help="output file; may contain {bone} or {camera}"
    )
    parser.add_argument("--from", dest="src", choices=FORMATS, help="input format")
    parser.add_argument("--to", dest="dst", choices=FORMATS, help="output format")
    parser.add_argument(
        "--bone",
        action="append",
        default=None,
        metavar="NAME",
        help="bone(s) to write, or names of the input bones (.tra, XMALab); repeat in input order",
    )
    parser.add_argument(
        "--camera",
        action="append",
        default=None,
        metavar="NAME",
        help="camera(s) to write, or names of the input cameras (DLT columns, "
        "MayaCam files); repeat in input order",
    )
    parser.add_argument(
        "--image-size",
        action="append",
        default=None,
        metavar="WxH",
        help="image size per camera (one for all or one per camera); needed "
        "for DLT input and for writing a DLT or MayaCam without sizes",
    )
    parser.add_argument(
        "--image-height",
        action="append",
        type=int,
        default=None,
        metavar="H",
        help="image height per camera (enough for DLT <-> P)",
    )
    parser.add_argument(
        "--order",
        choices=("row", "column"),
        default="row",
        help=".tra value order (default row, Autoscoper's default)",
    )
    parser.add_argument(
        "--length-scale",
        type=float,
        default=1.0,
        metavar="MM",
        help="mm per length unit of the .tra / MayaCam file (10 for cm)",
    )
    parser.add_argument(
        "--n-frames",
        type=int,
        default=None,
        help="frames to write to .tra / XMALab (pads untracked frames with NaN)",
    )
    parser.add_argument(
        "--mayacam-version",
        type=int,
        choices=(1, 2),
        default=2,
        help="MayaCam version to write (default 2)",
    )
    parser.add_argument(
        "--approximate",
        action="store_true",
        help="allow MayaCam 1.0 for cameras with fx != fy or skew",
    )
    parser.add_argument(
        "--no-header", action="store_true", help="XMALab rigid-body output without its header line"
    )
    parser.add_argument(
        "--frame-column",
        action="store_true",
        help="XMALab rigid-body output with a leading 1-based Frame column",
    )


def run(args: argparse.Namespace) -> int:
    """Convert; print what was written."""
    from fluorotrack.pipeline.convert import ConvertOptions, convert_files

    options = ConvertOptions(
        inputs=list(args.inputs), output=args.output, src=args.src, dst=args.dst,
        bone=args.bone, camera=args.camera, image_size=args.image_size,
        image_height=args.image_height, order=args.order, length_scale=args.length_scale,
        n_frames=args.n_frames, mayacam_version=args.mayacam_version,
        approximate=args.approximate, no_header=args.no_header, frame_column=args.frame_column,
    )
    result = convert_files(options, reporter=ConsoleReporter())
    if args.json:
        emit_json(result.to_json())
    else:
        for path in result.written:
            info(f"{result.summary['from']} -> {result.summary['to']}: wrote {path}")
    return 0
