"""``fluorotrack mesh``: bone surface models and anatomical frames from a CT.

Usage::

    fluorotrack mesh CT --labels LABELMAP --bone L1=31 --bone L2=vertebrae_L2 -o DIR
    fluorotrack mesh CT --threshold 250 --seed calcaneus=12.5,-40,88 -o DIR
    fluorotrack mesh --demo -o DIR          # T11, T12, L1, L2 of the real CT
    fluorotrack mesh rad.tif --spacing 0.396,0.396,0.625 --threshold 200 --seed 15,20,-40 -o D

A TIFF stack (an Autoscoper partial volume) is read in Autoscoper's volume coordinates and
needs ``--spacing``: a TIFF's resolution tags are a print size, never a voxel size.

Writes ``DIR/<bone>.stl`` (or ``--format ply|obj``) in the CT's world mm, the frame file
``DIR/<bone>.frame.json`` (principal axes of inertia, or ``--landmarks``), and a picture of
the meshes ``DIR/meshes.png`` (two views). Prints per bone: faces, volume, the ratio to the
label's voxel volume, the mean distance to the label boundary, and whether the mesh is
watertight.

Beside each mesh it writes the bone's CT volume ``DIR/<bone>.nii.gz`` (unless
``--no-volume``): the CT's own voxels and HU, cropped to the bone's voxels plus 10 mm, with a
geometry that maps them to the mesh's coordinates (what a trial's ``bones.NAME.volume``
names).

The landmarks file (``--landmarks``) is JSON::

    {"L1": {"recipe": "vertebra",
            "points": {"spinous_tip": [x, y, z], "body_anterior": [x, y, z],
                       "transverse_left": [x, y, z], "transverse_right": [x, y, z]}}}
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.cli._common import ConsoleReporter, console, emit_json, info
from fluorotrack.errors import InputError

NAME = "mesh"
HELP = "bone surface meshes and anatomical frames from a CT (label map or threshold)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mesh``."""
    parser.add_argument(
        "ct", nargs="?", type=Path, metavar="CT",
        help="CT volume (NIfTI, NRRD, MHA or a DICOM folder); not with --demo",
    )
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                        help="output folder")
    parser.add_argument("--demo", action="store_true",
                        help="mesh T11, T12, L1, L2 of the real CT (fetched and cached)")
    parser.add_argument("--labels", type=Path, metavar="LABELMAP",
                        help="label map on the CT's grid (one integer label per bone)")
    parser.add_argument("--bone", action="append", default=[], metavar="NAME=LABEL",
                        help="a bone and its label in --labels, a number or a structure name "
                        "of --structures (repeat)")
    parser.add_argument("--structures", type=Path, metavar="CSV",
                        help="label names (columns structure,id); default: structures.csv "
                        "beside the label map")
    parser.add_argument("--threshold", type=float, metavar="HU",
                        help="lower HU threshold (with --seed)")
    parser.add_argument("--upper", type=float, metavar="HU",
                        help="upper HU threshold (optional, with --threshold)")
    parser.add_argument("--seed", action="append", default=[], metavar="[NAME=]X,Y,Z",
                        help="a point (world mm) in the bone, with --threshold (repeat for "
                        "several bones; name them then)")
    parser.add_argument("--faces", type=int, default=8000, metavar="N",
                        help="faces per mesh after decimation (default 8000)")
    parser.add_argument("--format", dest="fmt", choices=("stl", "ply", "obj"), default="stl",
                        help="mesh file format (default stl)")
    parser.add_argument("--axes", choices=("principal", "vertebra"), default="principal",
                        help="sign/order rule of the inertia frame: generic principal axes, "
                        "or vertebra (x anterior, y left, z cranial in an LPS CT)")
    parser.add_argument("--landmarks", type=Path, metavar="JSON",
                        help="named landmarks per bone (world mm) and their recipe")
    parser.add_argument("--no-volume", action="store_true",
                        help="do not write the bone's CT volume <bone>.nii.gz beside its mesh")
    parser.add_argument("--spacing", metavar="SX,SY,SZ",
                        help="voxel size in mm of a TIFF-stack CT (columns, rows, pages); "
                        "required for one, as a TIFF holds no voxel size")


def _parse_spacing(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    from fluorotrack.models.tiff_volume import check_spacing

    try:
        values = [float(c) for c in text.split(",")]
    except ValueError:
        raise InputError(f"--spacing {text}: expected SX,SY,SZ in mm") from None
    return check_spacing(values, f"--spacing {text}")


def _parse_bones(items: list[str], structures: Path | None) -> dict[str, int]:
    names: dict[str, int] | None = None
    bones: dict[str, int] = {}
    for item in items:
        name, sep, label = item.partition("=")
        name, label = name.strip(), label.strip()
        if not sep or not name or not label:
            raise InputError(f"--bone {item}: expected NAME=LABEL, e.g. L1=31 or L1=vertebrae_L1")
        try:
            bones[name] = int(label)
            continue
        except ValueError:
            pass
        if names is None:
            if structures is None or not structures.is_file():
                raise InputError(f"--bone {item}: label {label!r} is not an integer and no "
                                 "structures CSV names it (--structures)")
            from fluorotrack.models.segmentation import read_structures

            names = read_structures(structures)
        if label not in names:
            raise InputError(f"{structures}: no structure {label!r} (for --bone {item})")
        bones[name] = names[label]
    return bones


def _parse_seeds(items: list[str]) -> dict[str, np.ndarray]:
    seeds: dict[str, np.ndarray] = {}
    for item in items:
        name, sep, coords = item.rpartition("=")
        if not sep:
            name, coords = "bone", item
        try:
            xyz = np.array([float(c) for c in coords.split(",")])
        except ValueError:
            xyz = np.zeros(0)
        if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
            raise InputError(f"--seed {item}: expected [NAME=]X,Y,Z in world mm")
        if name in seeds:
            raise InputError(f"--seed {item}: bone {name!r} given twice; name the seeds")
        seeds[name] = xyz
    return seeds


def _report(results: dict[str, Any]) -> None:
    from rich.table import Table

    table = Table(title="bone models", title_justify="left")
    for col in ("bone", "faces", "volume mm^3", "volume ratio", "mean dist mm", "watertight",
                "frame"):
        table.add_column(col, justify="left" if col in ("bone", "frame") else "right")
    for name, res in results.items():
        q = res.quality
        table.add_row(
            name,
            str(q["n_faces"]),
            f"{q['volume_mm3']:.0f}",
            f"{q['volume_ratio']:.4f}",
            f"{q['mean_boundary_distance_mm']:.3f}",
            "yes" if q["watertight"] else "NO",
            res.method,
        )
    console.print(table)


def run(args: argparse.Namespace) -> int:
    """Run ``mesh``."""
    from fluorotrack.io.meshes import read_landmark_file
    from fluorotrack.models.anatomy import VERTEBRA_REFERENCE_LPS
    from fluorotrack.pipeline.meshes import MeshOptions, mesh_bones, mesh_demo

    if args.faces < 100:
        raise InputError(f"--faces: must be at least 100, got {args.faces}")
    landmarks = read_landmark_file(args.landmarks) if args.landmarks is not None else {}
    reporter = ConsoleReporter()
    if args.demo:
        if args.ct is not None or args.labels or args.threshold is not None or args.landmarks:
            raise InputError("--demo: takes no CT, --labels, --threshold or --landmarks")
        run_ = mesh_demo(args.output, target_faces=args.faces, fmt=args.fmt,
                         volumes=not args.no_volume, reporter=reporter)
    else:
        if args.ct is None:
            raise InputError("CT: give a CT volume, or --demo")
        if not args.ct.exists():
            raise InputError(f"{args.ct}: no such file or folder")
        spacing = _parse_spacing(args.spacing)
        if (args.labels is None) == (args.threshold is None):
            raise InputError("mesh: give either --labels with --bone, or --threshold with --seed")
        bones, seeds = {}, {}
        if args.labels is not None:
            structures = args.structures or args.labels.parent / "structures.csv"
            bones = _parse_bones(args.bone, structures)
            if not bones:
                raise InputError("--labels: give at least one --bone NAME=LABEL")
        else:
            seeds = _parse_seeds(args.seed)
            if not seeds:
                raise InputError("--threshold: give at least one --seed [NAME=]X,Y,Z")
        options = MeshOptions(
            labels=args.labels, bones=bones, threshold=args.threshold, upper=args.upper,
            seeds=seeds, landmarks=landmarks, target_faces=args.faces, fmt=args.fmt,
            reference=VERTEBRA_REFERENCE_LPS if args.axes == "vertebra" else None,
            spacing=spacing, volumes=not args.no_volume,
        )
        run_ = mesh_bones(args.ct, args.output, options, landmarks_source=args.landmarks,
                          reporter=reporter)
    _report(run_.results)
    info(f"wrote {len(run_.results)} meshes, frame files, {len(run_.volumes)} bone volumes "
         f"and {run_.png}")
    if args.json:
        emit_json(run_.to_json())
    return 0
