"""``fluorotrack calibrate``: cameras of a biplanar system from images of bead objects."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from fluorotrack.errors import InputError

NAME = "calibrate"
HELP = "calibrate the cameras from images of bead objects (DLT, trapezoid correction)"


def _object_override(text: str) -> tuple[str, str]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=CSV, got {text!r}")
    return name, path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's options."""
    parser.add_argument("folder", type=Path,
                        help="calibration folder (fluorotrack-calibration/1, see docs)")
    parser.add_argument("-o", "--output", type=Path, required=True,
                        help="output folder (cameras.toml, dlt.csv, mayacam/, report, PNGs)")
    parser.add_argument("--object", dest="objects", action="append", default=[],
                        type=_object_override, metavar="NAME=CSV",
                        help="bead file (XMALab frame-spec x,y,z[,name]) replacing an object's")
    parser.add_argument("--cam", dest="cams", action="append", default=[], metavar="NAME",
                        help="calibrate only this camera (repeatable; default: all)")
    parser.add_argument("--units", choices=("mm", "cm", "m"),
                        help="units of the object files (default: the folder's, else mm)")
    parser.add_argument("--no-trapezoid", action="store_true",
                        help="do not estimate the trapezoid correction of tilted detectors")
    parser.add_argument("--min-tilt", type=float, metavar="DEG",
                        help="apply the trapezoid correction from this detector tilt "
                             "(default 0.5 deg: smaller tilts are calibration noise)")
    parser.add_argument("--bead-radius-px", type=float, nargs=2, metavar=("MIN", "MAX"),
                        help="bead radius range in pixels (default: from bead_diameter_mm)")
    parser.add_argument("--holdout-folds", type=int, default=5, metavar="K",
                        help="folds of the hold-out error (0 = none; default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the hold-out folds")
    parser.add_argument("--no-overlays", action="store_true",
                        help="do not write the PNG per image")


def run(args: argparse.Namespace) -> int:
    """Calibrate, write the outputs, print the figures."""
    from fluorotrack.calibration.solve import CalibrationOptions
    from fluorotrack.cli._common import ConsoleReporter, emit_json, info
    from fluorotrack.pipeline.calibrate import calibrate_folder

    if args.holdout_folds < 0 or args.holdout_folds == 1:
        raise InputError(f"--holdout-folds: expected 0 or at least 2, got {args.holdout_folds}")
    if args.bead_radius_px is not None and not 0 < args.bead_radius_px[0] <= args.bead_radius_px[1]:
        raise InputError(f"--bead-radius-px: need 0 < MIN <= MAX, got {args.bead_radius_px}")
    names = [n for n, _ in args.objects]
    if len(set(names)) != len(names):
        raise InputError("--object: the same object given twice")
    options = CalibrationOptions(
        bead_radius_px=tuple(args.bead_radius_px) if args.bead_radius_px else None,
        trapezoid=not args.no_trapezoid,
        holdout_folds=args.holdout_folds,
        seed=args.seed,
    )
    if args.min_tilt is not None:
        if args.min_tilt < 0:
            raise InputError(f"--min-tilt: expected a tilt >= 0 degrees, got {args.min_tilt}")
        options = dataclasses.replace(options, min_tilt_deg=args.min_tilt)
    run_ = calibrate_folder(args.folder, args.output, options, objects=dict(args.objects),
                            cameras=args.cams, units=args.units, overlays=not args.no_overlays,
                            reporter=ConsoleReporter())
    summary, paths = run_.summary, run_.paths
    for name, cam in summary["cameras"].items():
        trap = f", trapezoid for {cam['tilt_deg']:.2f} deg tilt" if cam["trapezoid"] else ""
        info(f"{name}: {cam['n_beads']} beads, reprojection RMS "
             f"{cam['reprojection_rms_px']:.3f} px{trap}")
    if summary["bead_error_mean_mm"] is not None:
        hold = summary["holdout"]
        hold_text = (f"; hold-out {hold['mean_mm']:.3f} +- {hold['sd_mm']:.3f} mm"
                     if hold["n"] else "")
        info(f"calibration error {summary['bead_error_mean_mm']:.3f} +- "
             f"{summary['bead_error_sd_mm']:.3f} mm over {summary['n_beads_3d']} beads"
             f"{hold_text}")
    for note in summary["notes"]:
        info(f"note: {note}")
    info(f"wrote {paths['cameras']}, {paths['dlt']}, {paths['report_md']}")
    if args.json:
        emit_json(run_.to_json())
    return 0
