"""Convert pose and camera files between fluorotrack, Autoscoper and XMALab (``convert``).

Pose formats: ``poses`` (fluorotrack poses.csv), ``tra`` (Autoscoper, one bone per file),
``xmalab-rb`` (XMALab rigid-body CSV, several bodies). Camera formats: ``cameras-toml``
(``[cameras.NAME] projection = 3x4``, optional ``width``/``height``; a trial.toml is read as
well), ``xmalab-dlt`` (11-row DLT CSV, one column per camera), ``mayacam`` (MayaCam 2.0, or
1.0 with ``mayacam_version=1``; version detected on read). Formats follow the suffix where it
is unambiguous (``.tra``, ``.toml``, ``.txt``); a ``.csv`` input is recognised by its
content. An output with ``{bone}`` or ``{camera}`` in its name is written once per bone or
camera.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.pipeline.progress import SILENT, Reporter

POSE_FORMATS = ("poses", "tra", "xmalab-rb")
CAMERA_FORMATS = ("cameras-toml", "xmalab-dlt", "mayacam")
FORMATS = POSE_FORMATS + CAMERA_FORMATS
_SUFFIX = {".tra": "tra", ".toml": "cameras-toml", ".txt": "mayacam"}


@dataclass(frozen=True)
class ConvertOptions:
    """What ``fluorotrack convert`` converts, and how (one field per option of the command).

    Attributes
    ----------
    inputs : list of Path
        Input files (one ``.tra`` or MayaCam file per bone or camera, or one file).
    output : Path
        Output file; may contain ``{bone}`` or ``{camera}``.
    src, dst : str or None
        Input and output formats (:data:`FORMATS`); None: from the suffix or content.
    bone, camera : list of str or None
        Bones / cameras to write, or names of the input ones, in input order.
    image_size : list of str or None
        ``WxH`` per camera (one for all or one per camera).
    image_height : list of int or None
        Image height per camera (enough for DLT <-> P).
    order : str
        ``.tra`` value order, ``row`` or ``column``.
    length_scale : float
        mm per length unit of the .tra / MayaCam file.
    n_frames : int or None
        Frames to write to .tra / XMALab (untracked frames padded with NaN).
    mayacam_version : int
        MayaCam version to write.
    approximate : bool
        Allow MayaCam 1.0 for cameras with fx != fy or skew.
    no_header, frame_column : bool
        XMALab rigid-body output without its header line / with a 1-based Frame column.
    """

    inputs: list[Path] = field(default_factory=list)
    output: Path = Path("out")
    src: str | None = None
    dst: str | None = None
    bone: list[str] | None = None
    camera: list[str] | None = None
    image_size: list[str] | None = None
    image_height: list[int] | None = None
    order: str = "row"
    length_scale: float = 1.0
    n_frames: int | None = None
    mayacam_version: int = 2
    approximate: bool = False
    no_header: bool = False
    frame_column: bool = False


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


def _input_format(options: ConvertOptions) -> str:
    if options.src:
        return options.src
    suffixes = {p.suffix.lower() for p in options.inputs}
    if len(suffixes) != 1:
        raise InputError(f"{options.inputs[0]}: inputs of several types; give --from")
    (suffix,) = suffixes
    if suffix == ".csv":
        kinds = {_sniff_csv(p) for p in options.inputs}
        if len(kinds) != 1:
            raise InputError(f"{options.inputs[0]}: inputs of several types; give --from")
        return kinds.pop()
    if suffix in _SUFFIX:
        return _SUFFIX[suffix]
    raise InputError(f"{options.inputs[0]}: unknown format {suffix!r}; give --from")


def _output_format(options: ConvertOptions, src: str) -> str:
    if options.dst:
        return options.dst
    suffix = options.output.suffix.lower()
    if suffix in _SUFFIX:
        return _SUFFIX[suffix]
    if suffix == ".csv":
        if src in CAMERA_FORMATS:
            return "xmalab-dlt"
        raise InputError(f"{options.output}: .csv output: give --to poses or --to xmalab-rb")
    raise InputError(f"{options.output}: unknown format {suffix!r}; give --to")


def _names(given: list[str] | None, count: int, defaults: list[str], what: str) -> list[str]:
    if given is None:
        return defaults
    if len(given) != count:
        raise InputError(f"--{what}: {count} {what}s in the input, {len(given)} names given")
    return list(given)


# --- poses -----------------------------------------------------------------------------------


def _read_poses(options: ConvertOptions, fmt: str) -> dict[str, dict[int, np.ndarray]]:
    from fluorotrack.io.autoscoper import read_tra
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.xmalab import read_rigid_body_csv

    if fmt == "poses":
        if len(options.inputs) != 1:
            raise InputError(f"{options.inputs[1]}: give one poses.csv")
        return poses_by_bone(read_poses_csv(options.inputs[0]))
    if fmt == "tra":
        names = _names(options.bone, len(options.inputs), [p.stem for p in options.inputs], "bone")
        out = {}
        for name, path in zip(names, options.inputs, strict=True):
            tfs = read_tra(path, order=options.order, length_scale=options.length_scale)
            out[name] = {k: tf for k, tf in enumerate(tfs) if np.all(np.isfinite(tf))}
        return out
    out = {}
    for path in options.inputs:
        bodies = read_rigid_body_csv(path)
        names = _names(options.bone, len(bodies), list(bodies), "bone")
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
    options: ConvertOptions, fmt: str, poses: dict[str, dict[int, np.ndarray]], src_fmt: str
) -> list[Path]:
    from fluorotrack.io.autoscoper import write_tra
    from fluorotrack.io.poses import rows_from_poses, write_poses_csv
    from fluorotrack.io.xmalab import write_rigid_body_csv

    # --bone selects bones of a poses.csv; for .tra and XMALab inputs it names them
    selected = (_select(poses, options.bone, "bone", options.inputs[0]) if src_fmt == "poses"
                else poses)
    if not selected:
        raise InputError(f"{options.inputs[0]}: no poses to write")
    last = max((max(f) for f in selected.values() if f), default=-1)
    n_frames = options.n_frames if options.n_frames is not None else last + 1
    if n_frames <= 0:
        raise InputError(f"{options.inputs[0]}: no solved frames; give --n-frames")
    if fmt == "poses":
        return [write_poses_csv(options.output, rows_from_poses(selected))]
    if fmt == "xmalab-rb":
        dense = {name: _dense(frames, n_frames) for name, frames in selected.items()}
        path = write_rigid_body_csv(
            options.output, dense, header=not options.no_header, frame_column=options.frame_column
        )
        return [path]
    names = list(selected)
    paths = _per_item_paths(options.output, names, "bone")
    return [
        write_tra(
            p, _dense(selected[n], n_frames), order=options.order, length_scale=options.length_scale
        )
        for n, p in zip(names, paths, strict=True)
    ]


# --- cameras ---------------------------------------------------------------------------------


def _sizes(options: ConvertOptions, count: int) -> list[tuple[int | None, int | None]]:
    if options.image_size:
        sizes = []
        for text in options.image_size:
            match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
            if not match:
                raise InputError(f"--image-size: expected WxH (e.g. 1760x1760), got {text!r}")
            sizes.append((int(match.group(1)), int(match.group(2))))
    elif options.image_height:
        sizes = [(None, h) for h in options.image_height]
    else:
        return [(None, None)] * count
    if len(sizes) == 1:
        sizes = sizes * count
    if len(sizes) != count:
        raise InputError(f"--image-size: {count} cameras, {len(sizes)} sizes given")
    return sizes


Cam = tuple[np.ndarray, int | None, int | None]


def _read_cameras_toml(path: Path, trapezoids: dict[str, np.ndarray]) -> dict[str, Cam]:
    from fluorotrack.io.toml_text import read_toml
    from fluorotrack.io.trial import TRIAL_FORMAT, load_trial

    doc = read_toml(path)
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
    options: ConvertOptions, fmt: str, trapezoids: dict[str, np.ndarray]
) -> dict[str, Cam]:
    from fluorotrack.io.mayacam import read_mayacam
    from fluorotrack.io.xmalab import read_dlt_csv

    if fmt == "cameras-toml":
        cams: dict[str, Cam] = {}
        for path in options.inputs:
            cams.update(_read_cameras_toml(path, trapezoids))
        sizes = _sizes(options, len(cams)) if (options.image_size or options.image_height) else None
        if sizes is not None:
            cams = {
                n: (P, w if w is not None else sw, h if h is not None else sh)
                for (n, (P, w, h)), (sw, sh) in zip(cams.items(), sizes, strict=True)
            }
        return cams
    if fmt == "mayacam":
        names = _names(options.camera, len(options.inputs), [p.stem for p in options.inputs],
                       "camera")
        out = {}
        for name, path in zip(names, options.inputs, strict=True):
            cam = read_mayacam(path, name, length_scale=options.length_scale)
            out[name] = (np.array(cam.P), cam.width, cam.height)
        return out
    if len(options.inputs) != 1:
        raise InputError(f"{options.inputs[1]}: give one DLT file")
    path = options.inputs[0]
    n_cols = len(path.read_text().splitlines()[0].split(",")) if path.is_file() else 0
    sizes = _sizes(options, n_cols)
    if any(h is None for _, h in sizes):
        raise InputError(f"{path}: XMALab DLT pixels depend on the image height; give --image-size")
    projections = read_dlt_csv(path, [h for _, h in sizes])
    names = _names(options.camera, n_cols, [f"cam{i + 1}" for i in range(n_cols)], "camera")
    return {name: (P, w, h) for name, P, (w, h) in zip(names, projections, sizes, strict=True)}


def _write_cameras(
    options: ConvertOptions,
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
        selected = _select(cams, options.camera, "camera", options.inputs[0])
    if fmt == "cameras-toml":
        from fluorotrack.io.cameras import CameraEntry, write_cameras_toml

        entries = [CameraEntry(name, P, w, h, trapezoids.get(name))
                   for name, (P, w, h) in selected.items()]
        return [write_cameras_toml(options.output, entries)]
    if fmt == "xmalab-dlt":
        missing = [n for n, (_, _, h) in selected.items() if h is None]
        if missing:
            raise InputError(f"camera {missing[0]}: image height unknown; give --image-size")
        path = write_dlt_csv(
            options.output, [P for P, _, _ in selected.values()],
            [h for _, _, h in selected.values()]
        )
        return [path]
    names = list(selected)
    paths = _per_item_paths(options.output, names, "camera")
    written = []
    for name, path in zip(names, paths, strict=True):
        P, w, h = selected[name]
        if w is None or h is None:
            raise InputError(f"camera {name}: image size unknown; give --image-size WxH")
        written.append(
            write_mayacam(
                path,
                Camera(name, P, int(w), int(h)),
                options.mayacam_version,
                length_scale=options.length_scale,
                approximate=options.approximate,
            )
        )
    return written


@dataclass
class ConvertRun:
    """What :func:`convert_files` read and wrote.

    Attributes
    ----------
    summary : dict
        ``from``, ``to``, ``inputs``, ``bones`` (frames per bone) or ``cameras``, ``notes``
        (trapezoids a format cannot hold) and ``outputs``.
    written : list of Path
    """

    summary: dict[str, Any]
    written: list[Path]

    def to_json(self) -> dict[str, Any]:
        """Return :attr:`summary` (``fluorotrack convert --json``)."""
        return self.summary


def convert_files(options: ConvertOptions, *, reporter: Reporter = SILENT) -> ConvertRun:
    """Convert the inputs of ``options`` into its output; return what was written.

    Raises
    ------
    InputError
        An unknown or mismatched format, a missing name or size, or a bad input file.
    """
    src = _input_format(options)
    dst = _output_format(options, src)
    if (src in POSE_FORMATS) != (dst in POSE_FORMATS):
        raise InputError(f"{options.output}: cannot convert {src} (input) to {dst}")
    summary: dict[str, Any] = {"from": src, "to": dst, "inputs": [str(p) for p in options.inputs]}
    if src in POSE_FORMATS:
        poses = _read_poses(options, src)
        written = _write_poses(options, dst, poses, src)
        summary["bones"] = {name: len(frames) for name, frames in poses.items()}
    else:
        trapezoids: dict[str, np.ndarray] = {}
        cams = _read_cameras(options, src, trapezoids)
        written = _write_cameras(options, dst, cams, src, trapezoids)
        summary["cameras"] = list(cams)
        dropped = [n for n in trapezoids if n in cams] if dst != "cameras-toml" else []
        if dropped:
            summary["notes"] = [
                f"camera {n}: trapezoid not stored in {dst}; the projection applies to "
                "trapezoid-corrected images"
                for n in dropped
            ]
            for note in summary["notes"]:
                reporter.message(note)
    summary["outputs"] = [str(p) for p in written]
    return ConvertRun(summary, list(written))
