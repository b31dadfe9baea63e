"""``fluorotrack simulate``: render a biplanar fluoroscopy trial with known truth from the CT."""

from __future__ import annotations

import argparse
from pathlib import Path

from fluorotrack.cli._common import emit_json, info, progress
from fluorotrack.errors import InputError

NAME = "simulate"
HELP = "render a simulated biplanar trial (images, truth, calibration) from the real CT"


def _pair(text: str) -> tuple[float, float]:
    try:
        mm, deg = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MM,DEG (e.g. 2,2), got {text!r}") from None
    if mm < 0 or deg < 0:
        raise argparse.ArgumentTypeError(f"initial error must be >= 0, got {text!r}")
    return mm, deg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's options."""
    from fluorotrack.simulate.presets import PRESETS

    parser.add_argument("--preset", required=True, choices=list(PRESETS),
                        help="what to simulate (spine4-static, spine4-dynamic, ...)")
    parser.add_argument("-o", "--output", required=True, type=Path, help="trial folder to write")
    parser.add_argument("--binning", type=int, default=2, choices=(1, 2, 4, 8),
                        help="detector binning of the 2688 x 2208 panels (default 2)")
    parser.add_argument("--frames", type=int, default=None,
                        help="number of frames, 1-5000 (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of motion, noise, errors")
    parser.add_argument("--initial-error", type=_pair, default=(2.0, 2.0), metavar="MM,DEG",
                        help="error of the initial poses (default 2,2)")
    parser.add_argument("--fov", choices=("limb", "thorax"), default=None,
                        help="tissue within a radius of the bones (limb, default) or whole CT")
    parser.add_argument("--tilt", type=float, default=0.0, metavar="DEG",
                        help="detector tilt (trapezoidal distortion), degrees")
    parser.add_argument("--separation", type=float, default=90.0, metavar="DEG",
                        help="azimuth between the two beams (default 90: quasi-orthogonal)")
    parser.add_argument("--sid", type=float, default=1300.0, metavar="MM",
                        help="source-to-image distance (default 1300)")
    parser.add_argument("--sod", type=float, default=1000.0, metavar="MM",
                        help="source-to-isocentre distance (default 1000)")
    parser.add_argument("--markers", action="store_true",
                        help="fix 4 steel beads (1.5 mm) on every moving bone")
    parser.add_argument("--photons", type=float, default=None,
                        help="unattenuated quanta per pixel (default 2e4)")
    parser.add_argument("--bone-gain", type=float, default=None,
                        help="factor on bone attenuation above 150 HU (default 3)")
    parser.add_argument("--bits", type=int, choices=(8, 16), default=None,
                        help="bit depth of the frames of a -real preset (default 16)")
    parser.add_argument("--no-calibration", action="store_true",
                        help="skip the calibration folder")
    parser.add_argument("--meshes", type=Path, default=None,
                        help="folder of <bone>.stl in CT mm (default: the demo meshes)")


#: Most frames ``--frames`` may ask for: each frame is rendered from the CT (seconds to
#: minutes) and stored per camera, so more is a typing error, not a trial.
MAX_FRAMES = 5000


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from fluorotrack.pipeline.simulate import simulate_trial
    from fluorotrack.simulate.presets import get_preset
    from fluorotrack.simulate.trial import SimulationOptions, n_steps, with_overrides

    if args.frames is not None and not 1 <= args.frames <= MAX_FRAMES:
        raise InputError(f"--frames: expected 1-{MAX_FRAMES} frames, got {args.frames}")
    if not 20.0 <= args.separation <= 160.0:
        raise InputError(f"--separation: expected 20-160 deg, got {args.separation}")
    overrides: dict = {"binning": args.binning, "seed": args.seed, "tilt_deg": args.tilt,
                       "separation_deg": args.separation, "sid_mm": args.sid, "sod_mm": args.sod,
                       "initial_error": args.initial_error, "markers": args.markers,
                       "calibration": not args.no_calibration}
    if args.frames is not None:
        overrides["frames"] = args.frames
    if args.fov is not None:
        overrides["fov"] = args.fov
    if args.photons is not None:
        if args.photons <= 0:
            raise InputError(f"--photons: must be > 0, got {args.photons}")
        overrides["photons"] = args.photons
    if args.bone_gain is not None:
        if args.bone_gain < 1:
            raise InputError(f"--bone-gain: must be >= 1, got {args.bone_gain}")
        overrides["bone_gain"] = args.bone_gain
    if args.meshes is not None:
        overrides["meshes"] = str(args.meshes)
    realistic = get_preset(args.preset).realistic
    if realistic:
        for flag, value in (("--photons", args.photons), ("--bone-gain", args.bone_gain),
                            ("--fov", args.fov)):
            if value is not None:
                raise InputError(f"{flag}: does not apply to {args.preset} (its field is the "
                                 "thorax, its contrast and noise physical, drawn by --seed)")
    if args.bits is not None:
        if not realistic:
            raise InputError(f"--bits: only for the -real presets (not {args.preset})")
        overrides["real_bits"] = args.bits
    options = with_overrides(SimulationOptions(preset=args.preset), **overrides)
    with progress(f"simulate {args.preset}", n_steps(options), unit="images") as advance:
        result = simulate_trial(args.output, options, progress=advance)
    summary = result.summary
    if args.json:
        emit_json(result.to_json())
    else:
        info(f"wrote {summary['output']}: preset {summary['preset']}, "
             f"{summary.get('frames', 0)} frames, max interpenetration "
             f"{summary.get('max_penetration_mm', 0.0):.3f} mm, "
             f"{summary['seconds']['total']:.1f} s")
    return 0
