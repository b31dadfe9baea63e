"""``fluorotrack import``: open another tool's trial as a fluorotrack trial.

Usage::

    fluorotrack import autoscoper TRIAL.cfg -o TRIAL_DIR [--bone-name rad=radius]
        [--volume rad --volume uln] [--threshold HU] [--intercept -1024] [--faces 8000]
        [--intensity linear-dark]

Writes ``TRIAL_DIR/trial.toml`` (cameras from the MayaCam files, the image folders, one bone
per volume with its NIfTI volume and mesh) and ``TRIAL_DIR/autoscoper.json``; the work is
:func:`fluorotrack.pipeline.autoscoper_import.import_autoscoper`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fluorotrack.cli._common import console, emit_json, info
from fluorotrack.errors import InputError

NAME = "import"
HELP = "open another tool's trial (an Autoscoper .cfg) as a fluorotrack trial"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``import``."""
    sub = parser.add_subparsers(dest="source", metavar="SOURCE", required=True)
    auto = sub.add_parser(
        "autoscoper", help="an Autoscoper trial configuration (.cfg 1.0, 1.1, 1.2)",
        description="an Autoscoper trial configuration (.cfg 1.0, 1.1, 1.2)",
    )  # fmt: skip
    auto.add_argument("cfg", type=Path, metavar="CFG", help="the Autoscoper .cfg")
    auto.add_argument("-o", "--output", type=Path, required=True, metavar="TRIAL_DIR",
                      help="trial folder to write")
    auto.add_argument("--bone-name", action="append", default=[], metavar="OLD=NEW",
                      help="rename a volume's bone (default: the volume file's name up to "
                      "_dcm_cropped, e.g. rad); repeat")
    auto.add_argument("--volume", action="append", default=None, metavar="NAME",
                      help="import only this volume (its Autoscoper name); repeat")
    auto.add_argument("--threshold", type=float, default=None, metavar="HU",
                      help="mesh the voxels >= HU (largest region, holes filled) where the cfg "
                      "has no MeshFile (default: the partial volume's non-zero voxels)")
    auto.add_argument("--intercept", type=float, default=None, metavar="HU",
                      help="HU = stored value + this (default -1024)")
    auto.add_argument("--intensity", default=None, metavar="MODE",
                      help="every camera's intensity for the drr similarity (log, linear, "
                      "auto, or log-dark, log-bright, linear-dark, linear-bright)")
    auto.add_argument("--faces", type=int, default=8000, metavar="N",
                      help="faces per mesh made from a volume (default 8000)")
    auto.add_argument("--json", action="store_true",
                      help="print one JSON object on stdout (human text goes to stderr)")


def _renames(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        old, sep, new = item.partition("=")
        if not sep or not old.strip() or not new.strip():
            raise InputError(f"--bone-name {item}: expected OLD=NEW, e.g. rad=radius")
        out[old.strip()] = new.strip()
    return out


def run(args: argparse.Namespace) -> int:
    """Run ``import``."""
    from rich.table import Table

    from fluorotrack.pipeline.autoscoper_import import (
        DEFAULT_INTERCEPT,
        AutoscoperImportOptions,
        import_autoscoper,
    )

    if args.faces < 100:
        raise InputError(f"--faces: must be at least 100, got {args.faces}")
    options = AutoscoperImportOptions(
        bone_names=_renames(args.bone_name),
        threshold_hu=args.threshold,
        intercept=DEFAULT_INTERCEPT if args.intercept is None else args.intercept,
        target_faces=args.faces,
        volumes=None if args.volume is None else tuple(args.volume),
        intensity=args.intensity,
    )
    info(f"importing the Autoscoper trial {args.cfg} into {args.output}")
    result = import_autoscoper(args.cfg, args.output, options)
    table = Table(title=f"bones of {result.trial}", title_justify="left")
    for col in ("bone", "volume", "mesh from", "voxels meshed", "faces", "volume ratio"):
        table.add_column(col, justify="left" if col in ("bone", "volume", "mesh from",
                                                         "voxels meshed") else "right")
    for bone in result.bones:
        ratio = "" if bone.volume_ratio is None else f"{bone.volume_ratio:.4f}"
        table.add_row(bone.name, bone.source.name, bone.mesh_source, bone.threshold or "-",
                      str(bone.n_faces), ratio)
    console.print(table)
    info(f"cfg version {result.version}, {len(result.cameras)} cameras, {result.n_frames} "
         f"frames; wrote {result.trial}"
         + (f" and the Autoscoper poses {result.tracked}" if result.tracked else ""))
    if args.json:
        emit_json(result.to_json())
    return 0
