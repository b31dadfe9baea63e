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
import re
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.cli._common import emit_json, info
from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text

NAME = "convert"
HELP = "convert poses (poses.csv, .tra, XMALab) and cameras (TOML, XMALab DLT, MayaCam)"

POSE_FORMATS = ("poses", "tra", "xmalab-rb")
CAMERA_FORMATS = ("cameras-toml", "xmalab-dlt", "mayacam")
FORMATS = POSE_FORMATS + CAMERA_FORMATS
_SUFFIX = {".tra": "tra", ".toml": "cameras-toml", ".txt": "mayacam"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``convert``.

    Longer than 80 lines because it is one ``add_argument`` call per option, in the order
    ``--help`` shows them.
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


def _sniff_csv(path: Path) -> str:
    from fluorotrack.io.poses import POSES_HEADER

    if not path.is_file():
        raise InputError(f"{path}: no such file")
    lines = [ln for ln in path.read_text(encoding="utf-8-sig").splitlines() if ln.strip()]
    if lines and lines[0].replace(" ", "").startswith(",".join(POSES_HEADER[:3])):
        return "poses"
    if len(lines) == 11:
        return "xmalab-dlt"
    return "xmalab-rb"


def _input_format(args: argparse.Namespace) -> str:
    if args.src:
        return args.src
    suffixes = {p.suffix.lower() for p in args.inputs}
    if len(suffixes) != 1:
        raise InputError(f"{args.inputs[0]}: inputs of several types; give --from")
    (suffix,) = suffixes
    if suffix == ".csv":
        kinds = {_sniff_csv(p) for p in args.inputs}
        if len(kinds) != 1:
            raise InputError(f"{args.inputs[0]}: inputs of several types; give --from")
        return kinds.pop()
    if suffix in _SUFFIX:
        return _SUFFIX[suffix]
    raise InputError(f"{args.inputs[0]}: unknown format {suffix!r}; give --from")


def _output_format(args: argparse.Namespace, src: str) -> str:
    if args.dst:
        return args.dst
    suffix = args.output.suffix.lower()
    if suffix in _SUFFIX:
        return _SUFFIX[suffix]
    if suffix == ".csv":
        if src in CAMERA_FORMATS:
            return "xmalab-dlt"
        raise InputError(f"{args.output}: .csv output: give --to poses or --to xmalab-rb")
    raise InputError(f"{args.output}: unknown format {suffix!r}; give --to")


def _names(given: list[str] | None, count: int, defaults: list[str], what: str) -> list[str]:
    if given is None:
        return defaults
    if len(given) != count:
        raise InputError(f"--{what}: {count} {what}s in the input, {len(given)} names given")
    return list(given)


# --- poses -----------------------------------------------------------------------------------


def _read_poses(args: argparse.Namespace, fmt: str) -> dict[str, dict[int, np.ndarray]]:
    from fluorotrack.io.autoscoper import read_tra
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.xmalab import read_rigid_body_csv

    if fmt == "poses":
        if len(args.inputs) != 1:
            raise InputError(f"{args.inputs[1]}: give one poses.csv")
        return poses_by_bone(read_poses_csv(args.inputs[0]))
    if fmt == "tra":
        names = _names(args.bone, len(args.inputs), [p.stem for p in args.inputs], "bone")
        out = {}
        for name, path in zip(names, args.inputs, strict=True):
            tfs = read_tra(path, order=args.order, length_scale=args.length_scale)
            out[name] = {k: tf for k, tf in enumerate(tfs) if np.all(np.isfinite(tf))}
        return out
    out = {}
    for path in args.inputs:
        bodies = read_rigid_body_csv(path)
        names = _names(args.bone, len(bodies), list(bodies), "bone")
        for name, tfs in zip(names, bodies.values(), strict=True):
            out[name] = {k: tf for k, tf in enumerate(tfs) if np.all(np.isfinite(tf))}
    return out


def _select(items: dict[str, Any], wanted: list[str] | None, what: str, source: Path) -> dict:
    if wanted is None:
        return items
    missing = [w for w in wanted if w not in items]
    if missing:
        raise InputError(f"{source}: no {what} {', '.join(missing)} (has {', '.join(items)})")
    return {w: items[w] for w in wanted}


def _dense(frames: dict[int, np.ndarray], n_frames: int) -> np.ndarray:
    out = np.full((n_frames, 4, 4), np.nan)
    for k, tf in frames.items():
        if k < n_frames:
            out[k] = tf
    return out


def _per_item_paths(output: Path, names: list[str], key: str) -> list[Path]:
    pattern = "{" + key + "}"
    if pattern in str(output):
        return [Path(str(output).replace(pattern, name)) for name in names]
    if len(names) != 1:
        raise InputError(
            f"{output}: {len(names)} {key}s to write; choose one with --{key} NAME "
            f"or put {pattern} in the output name"
        )
    return [output]


def _write_poses(
    args: argparse.Namespace, fmt: str, poses: dict[str, dict[int, np.ndarray]], src_fmt: str
) -> list[Path]:
    from fluorotrack.io.autoscoper import write_tra
    from fluorotrack.io.poses import rows_from_poses, write_poses_csv
    from fluorotrack.io.xmalab import write_rigid_body_csv

    # --bone selects bones of a poses.csv; for .tra and XMALab inputs it names them
    selected = _select(poses, args.bone, "bone", args.inputs[0]) if src_fmt == "poses" else poses
    if not selected:
        raise InputError(f"{args.inputs[0]}: no poses to write")
    last = max((max(f) for f in selected.values() if f), default=-1)
    n_frames = args.n_frames if args.n_frames is not None else last + 1
    if n_frames <= 0:
        raise InputError(f"{args.inputs[0]}: no solved frames; give --n-frames")
    if fmt == "poses":
        return [write_poses_csv(args.output, rows_from_poses(selected))]
    if fmt == "xmalab-rb":
        dense = {name: _dense(frames, n_frames) for name, frames in selected.items()}
        path = write_rigid_body_csv(
            args.output, dense, header=not args.no_header, frame_column=args.frame_column
        )
        return [path]
    names = list(selected)
    paths = _per_item_paths(args.output, names, "bone")
    return [
        write_tra(
            p, _dense(selected[n], n_frames), order=args.order, length_scale=args.length_scale
        )
        for n, p in zip(names, paths, strict=True)
    ]


# --- cameras ---------------------------------------------------------------------------------


def _sizes(args: argparse.Namespace, count: int) -> list[tuple[int | None, int | None]]:
    if args.image_size:
        sizes = []
        for text in args.image_size:
            match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
            if not match:
                raise InputError(f"--image-size: expected WxH (e.g. 1760x1760), got {text!r}")
            sizes.append((int(match.group(1)), int(match.group(2))))
    elif args.image_height:
        sizes = [(None, h) for h in args.image_height]
    else:
        return [(None, None)] * count
    if len(sizes) == 1:
        sizes = sizes * count
    if len(sizes) != count:
        raise InputError(f"--image-size: {count} cameras, {len(sizes)} sizes given")
    return sizes


Cam = tuple[np.ndarray, int | None, int | None]


def _read_cameras_toml(path: Path, trapezoids: dict[str, np.ndarray]) -> dict[str, Cam]:
    import tomllib

    from fluorotrack.io.trial import TRIAL_FORMAT, load_trial

    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None
    if doc.get("format") == TRIAL_FORMAT:
        trial = load_trial(path)
        for n, settings in trial.camera_settings.items():
            if settings.trapezoid is not None:
                trapezoids[n] = settings.trapezoid
        return {n: (np.array(c.P), c.width, c.height) for n, c in trial.cameras.items()}
    from fluorotrack.io.cameras import cameras_from_doc

    out: dict[str, Cam] = {}
    for name, cam in cameras_from_doc(doc, path).items():
        out[name] = (cam.projection, cam.width, cam.height)
        if cam.trapezoid is not None:
            trapezoids[name] = cam.trapezoid
    return out


def _read_cameras(
    args: argparse.Namespace, fmt: str, trapezoids: dict[str, np.ndarray]
) -> dict[str, Cam]:
    from fluorotrack.io.mayacam import read_mayacam
    from fluorotrack.io.xmalab import read_dlt_csv

    if fmt == "cameras-toml":
        cams: dict[str, Cam] = {}
        for path in args.inputs:
            cams.update(_read_cameras_toml(path, trapezoids))
        sizes = _sizes(args, len(cams)) if (args.image_size or args.image_height) else None
        if sizes is not None:
            cams = {
                n: (P, w if w is not None else sw, h if h is not None else sh)
                for (n, (P, w, h)), (sw, sh) in zip(cams.items(), sizes, strict=True)
            }
        return cams
    if fmt == "mayacam":
        names = _names(args.camera, len(args.inputs), [p.stem for p in args.inputs], "camera")
        out = {}
        for name, path in zip(names, args.inputs, strict=True):
            cam = read_mayacam(path, name, length_scale=args.length_scale)
            out[name] = (np.array(cam.P), cam.width, cam.height)
        return out
    if len(args.inputs) != 1:
        raise InputError(f"{args.inputs[1]}: give one DLT file")
    path = args.inputs[0]
    n_cols = len(path.read_text().splitlines()[0].split(",")) if path.is_file() else 0
    sizes = _sizes(args, n_cols)
    if any(h is None for _, h in sizes):
        raise InputError(f"{path}: XMALab DLT pixels depend on the image height; give --image-size")
    projections = read_dlt_csv(path, [h for _, h in sizes])
    names = _names(args.camera, n_cols, [f"cam{i + 1}" for i in range(n_cols)], "camera")
    return {name: (P, w, h) for name, P, (w, h) in zip(names, projections, sizes, strict=True)}


def _write_cameras(
    args: argparse.Namespace,
    fmt: str,
    cams: dict[str, Cam],
    src_fmt: str,
    trapezoids: dict[str, np.ndarray],
) -> list[Path]:
    from fluorotrack.geometry.camera import Camera
    from fluorotrack.io.mayacam import write_mayacam
    from fluorotrack.io.xmalab import write_dlt_csv

    # --camera selects cameras of a TOML; for DLT and MayaCam inputs it names them
    selected = cams
    if src_fmt == "cameras-toml":
        selected = _select(cams, args.camera, "camera", args.inputs[0])
    if fmt == "cameras-toml":
        from fluorotrack.io.cameras import CameraEntry, dumps_cameras_toml

        entries = [CameraEntry(name, P, w, h, trapezoids.get(name))
                   for name, (P, w, h) in selected.items()]
        args.output.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.output, dumps_cameras_toml(entries))
        return [args.output]
    if fmt == "xmalab-dlt":
        missing = [n for n, (_, _, h) in selected.items() if h is None]
        if missing:
            raise InputError(f"camera {missing[0]}: image height unknown; give --image-size")
        path = write_dlt_csv(
            args.output, [P for P, _, _ in selected.values()], [h for _, _, h in selected.values()]
        )
        return [path]
    names = list(selected)
    paths = _per_item_paths(args.output, names, "camera")
    written = []
    for name, path in zip(names, paths, strict=True):
        P, w, h = selected[name]
        if w is None or h is None:
            raise InputError(f"camera {name}: image size unknown; give --image-size WxH")
        written.append(
            write_mayacam(
                path,
                Camera(name, P, int(w), int(h)),
                args.mayacam_version,
                length_scale=args.length_scale,
                approximate=args.approximate,
            )
        )
    return written


def run(args: argparse.Namespace) -> int:
    """Convert; print what was written."""
    src = _input_format(args)
    dst = _output_format(args, src)
    if (src in POSE_FORMATS) != (dst in POSE_FORMATS):
        raise InputError(f"{args.output}: cannot convert {src} (input) to {dst}")
    summary: dict[str, Any] = {"from": src, "to": dst, "inputs": [str(p) for p in args.inputs]}
    if src in POSE_FORMATS:
        poses = _read_poses(args, src)
        written = _write_poses(args, dst, poses, src)
        summary["bones"] = {name: len(frames) for name, frames in poses.items()}
    else:
        trapezoids: dict[str, np.ndarray] = {}
        cams = _read_cameras(args, src, trapezoids)
        written = _write_cameras(args, dst, cams, src, trapezoids)
        summary["cameras"] = list(cams)
        dropped = [n for n in trapezoids if n in cams] if dst != "cameras-toml" else []
        if dropped:
            summary["notes"] = [
                f"camera {n}: trapezoid not stored in {dst}; the projection applies to "
                "trapezoid-corrected images"
                for n in dropped
            ]
            for note in summary["notes"]:
                info(note)
    summary["outputs"] = [str(p) for p in written]
    if args.json:
        emit_json(summary)
    else:
        for path in written:
            info(f"{src} -> {dst}: wrote {path}")
    return 0
