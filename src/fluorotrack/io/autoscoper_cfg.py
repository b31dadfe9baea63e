"""Autoscoper trial configurations (``.cfg``), versions 1.0, 1.1 and 1.2.

Autoscoper's own specification ("Configuration File Format", Autoscoper documentation,
``Documentation/file-specifications/config.md`` of BrownBiomechanics/Autoscoper; the reader
is ``xromm::Trial::parse`` in ``libautoscoper/src/Trial.cpp``): one ``key value`` pair per
line, ``#`` starts a comment line, the key ends at the first space.

============================  =================================================================
key                           value
============================  =================================================================
``Version``                   ``1.0``, ``1.1`` or ``1.2`` (missing: 1.0)
``mayaCam_csv``               a camera calibration (MayaCam 1.0 or 2.0), once per camera
``CameraRootDir``             the folder of that camera's radiographs, in the same order
``VolumeFile``                a volume (multi-page TIFF), once per volume
``VolumeFlip``                ``fx fy fz`` (0/1) flips of the volume's x, y, z (after its file)
``VoxelSize``                 ``sx sy sz`` mm of that volume (one per volume, required)
``MeshFile``                  (1.2) a mesh of that volume, in its volume coordinates
``RenderResolution``          ``W H`` of the DRR rendering (default 512 512)
``OptimizationOffsets``       six numbers (default 0.1 each)
``TrackingFolder``            folder of the ``.tra`` files Autoscoper loads (default Tracking)
``FilterFolder``              folder of the filter settings (default xParameters)
============================  =================================================================

Version 1.0 has absolute paths; from 1.1 on relative paths start at the ``.cfg``'s folder
(absolute ones are used as they are). Keys that follow a ``VolumeFile`` (flip, voxel size,
mesh) belong to it. Autoscoper ignores unknown keys with a message; so does this reader
(they are kept in :attr:`AutoscoperConfig.unknown_keys`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path, PureWindowsPath

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text

#: Configuration versions this reader knows.
VERSIONS = ("1.0", "1.1", "1.2")
#: Substring Autoscoper strips from a volume file's stem to name the volume
#: (``VolumeDockWidget::getVolumeName``): ``rad_dcm_cropped.tif`` is ``rad``.
VOLUME_NAME_SUFFIX = "_dcm_cropped"


@dataclass(frozen=True)
class AutoscoperVolume:
    """One ``VolumeFile`` entry with the keys that belong to it.

    Attributes
    ----------
    path : Path
        The volume file, resolved.
    voxel_size : tuple of float
        ``(sx, sy, sz)`` mm (TIFF column, row, page).
    flip : tuple of bool
        ``VolumeFlip`` along x, y, z.
    mesh : Path or None
        ``MeshFile`` (version 1.2), resolved.
    """

    path: Path
    voxel_size: tuple[float, float, float]
    flip: tuple[bool, bool, bool] = (False, False, False)
    mesh: Path | None = None

    @property
    def name(self) -> str:
        """Autoscoper's name of the volume: the file stem up to ``_dcm_cropped``."""
        stem = self.path.name.rsplit(".", 1)[0] if "." in self.path.name else self.path.name
        return stem.split(VOLUME_NAME_SUFFIX)[0] or stem


@dataclass(frozen=True)
class AutoscoperConfig:
    """A parsed Autoscoper ``.cfg``.

    Attributes
    ----------
    path : Path
        The configuration file.
    version : str
        ``"1.0"``, ``"1.1"`` or ``"1.2"``.
    cameras : list of Path
        The ``mayaCam_csv`` files, in order.
    camera_dirs : list of Path
        The ``CameraRootDir`` folders, in the cameras' order.
    volumes : list of AutoscoperVolume
        The volumes, in order.
    render_resolution : tuple of int
        ``(W, H)``.
    optimization_offsets : tuple of float
        Six values.
    tracking_folder, filter_folder : str
        Folder names relative to the ``.cfg``.
    unknown_keys : list of str
        Keys Autoscoper would ignore.
    """

    path: Path
    version: str
    cameras: list[Path]
    camera_dirs: list[Path]
    volumes: list[AutoscoperVolume]
    render_resolution: tuple[int, int] = (512, 512)
    optimization_offsets: tuple[float, ...] = (0.1,) * 6
    tracking_folder: str = "Tracking"
    filter_folder: str = "xParameters"
    unknown_keys: list[str] = field(default_factory=list)


def _numbers(path: Path, line_no: int, key: str, value: str, count: int) -> list[float]:
    cells = value.split()
    try:
        values = [float(c) for c in cells]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise InputError(
            f"{path}: line {line_no}: {key} needs {count} numbers, got {value.strip()!r}"
        )
    return values


def _resolve(path: Path, value: str) -> Path:
    text = value.strip().replace("\\", "/")
    if PureWindowsPath(text).drive or Path(text).is_absolute():
        return Path(text)
    # Relative: from the .cfg's folder (Autoscoper 1.1+; a 1.0 file with relative paths is
    # read the same way, Autoscoper itself would use its working folder).
    return (path.parent / text).resolve()


def _volume_key(path: Path, line_no: int, key: str, value: str, volumes: list[dict]) -> None:
    """Store a ``VolumeFlip``, ``VoxelSize`` or ``MeshFile`` line in the last volume's entry."""
    if not volumes:
        raise InputError(f"{path}: line {line_no}: {key} before any VolumeFile")
    current = volumes[-1]
    if key in current:
        raise InputError(
            f"{path}: line {line_no}: a second {key} for the volume of line "
            f"{current['line']}"
        )
    if key == "VolumeFlip":
        flips = _numbers(path, line_no, key, value, 3)
        if any(f not in (0.0, 1.0) for f in flips):
            raise InputError(f"{path}: line {line_no}: VolumeFlip values must be 0 or 1")
        current[key] = tuple(bool(f) for f in flips)
    elif key == "VoxelSize":
        size = _numbers(path, line_no, key, value, 3)
        if any(s <= 0 for s in size):
            raise InputError(f"{path}: line {line_no}: VoxelSize must be positive")
        current[key] = tuple(size)
    else:
        current[key] = _resolve(path, value)


def _checked_volumes(path: Path, volumes: list[dict], version: str) -> list[AutoscoperVolume]:
    """Return the volumes read, each with its ``VoxelSize`` (a ``MeshFile`` needs 1.2)."""
    if not volumes:
        raise InputError(f"{path}: no VolumeFile")
    out_volumes = []
    for vol in volumes:
        if "VoxelSize" not in vol:
            raise InputError(
                f"{path}: line {vol['line']}: VolumeFile without VoxelSize (a TIFF volume has "
                "no trustworthy voxel size of its own)"
            )
        if "MeshFile" in vol and version != "1.2":
            raise InputError(f"{path}: MeshFile needs Version 1.2, the file says {version}")
        out_volumes.append(
            AutoscoperVolume(
                path=vol["path"],
                voxel_size=vol["VoxelSize"],
                flip=vol.get("VolumeFlip", (False, False, False)),
                mesh=vol.get("MeshFile"),
            )
        )
    return out_volumes


def read_autoscoper_cfg(path: str | os.PathLike[str]) -> AutoscoperConfig:
    """Read an Autoscoper trial configuration.

    Parameters
    ----------
    path : path-like
        The ``.cfg`` file.

    Returns
    -------
    AutoscoperConfig
        Paths resolved (not checked for existence; the importer checks what it reads).

    Raises
    ------
    InputError
        Missing file, an unknown version, a ``VolumeFlip``/``VoxelSize``/``MeshFile`` before
        any ``VolumeFile`` or given twice for one volume, a volume without ``VoxelSize``,
        wrong numbers, or camera and folder counts that differ.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such Autoscoper configuration")
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    version = "1.0"
    raw: list[tuple[int, str, str]] = []
    for line_no, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        key, _, value = text.partition(" ")
        if key == "Version":
            parts = value.strip().split(".")
            version = ".".join(parts[:2]) if len(parts) >= 2 else value.strip()
            if version not in VERSIONS:
                raise InputError(
                    f"{path}: line {line_no}: Version {value.strip()!r} is not one of "
                    f"{', '.join(VERSIONS)}"
                )
            continue
        raw.append((line_no, key, value.strip()))

    cameras: list[Path] = []
    camera_dirs: list[Path] = []
    volumes: list[dict] = []
    unknown: list[str] = []
    render = (512, 512)
    offsets: tuple[float, ...] = (0.1,) * 6
    tracking, filters = "Tracking", "xParameters"
    for line_no, key, value in raw:
        if key == "mayaCam_csv":
            cameras.append(_resolve(path, value))
        elif key == "CameraRootDir":
            camera_dirs.append(_resolve(path, value))
        elif key == "VolumeFile":
            volumes.append({"path": _resolve(path, value), "line": line_no})
        elif key in ("VolumeFlip", "VoxelSize", "MeshFile"):
            _volume_key(path, line_no, key, value, volumes)
        elif key == "RenderResolution":
            w, h = _numbers(path, line_no, key, value, 2)
            if w <= 0 or h <= 0 or w != int(w) or h != int(h):
                raise InputError(f"{path}: line {line_no}: RenderResolution needs two positive "
                                 "integers")
            render = (int(w), int(h))
        elif key == "OptimizationOffsets":
            offsets = tuple(_numbers(path, line_no, key, value, 6))
        elif key == "TrackingFolder":
            tracking = value
        elif key == "FilterFolder":
            filters = value
        else:
            unknown.append(key)
    if not cameras:
        raise InputError(f"{path}: no mayaCam_csv (at least one camera is needed)")
    if len(cameras) != len(camera_dirs):
        raise InputError(
            f"{path}: {len(cameras)} mayaCam_csv but {len(camera_dirs)} CameraRootDir "
            "(one image folder per camera)"
        )
    out_volumes = _checked_volumes(path, volumes, version)
    return AutoscoperConfig(
        path=path.resolve(),
        version=version,
        cameras=cameras,
        camera_dirs=camera_dirs,
        volumes=out_volumes,
        render_resolution=render,
        optimization_offsets=offsets,
        tracking_folder=tracking,
        filter_folder=filters,
        unknown_keys=unknown,
    )


def _relative(target: Path, base: Path) -> str:
    return Path(os.path.relpath(Path(target).resolve(), base.resolve())).as_posix()


def write_autoscoper_cfg(path: str | os.PathLike[str], config: AutoscoperConfig) -> Path:
    """Write a configuration (version 1.2 when a volume has a mesh, else 1.1).

    Parameters
    ----------
    path : path-like
        Output ``.cfg``; every path in it is written relative to its folder, folders with a
        trailing ``/`` as Autoscoper's documentation asks.
    config : AutoscoperConfig
        What to write (``config.path`` and ``config.version`` are not used).

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    base = path.parent
    version = "1.2" if any(v.mesh is not None for v in config.volumes) else "1.1"
    lines = [f"Version {version}", ""]
    lines += [f"mayaCam_csv {_relative(c, base)}" for c in config.cameras]
    lines.append("")
    lines += [f"CameraRootDir {_relative(d, base)}/" for d in config.camera_dirs]
    lines.append("")
    for vol in config.volumes:
        lines.append(f"VolumeFile {_relative(vol.path, base)}")
        lines.append("VolumeFlip " + " ".join(str(int(f)) for f in vol.flip))
        lines.append("VoxelSize " + " ".join(repr(float(s)) for s in vol.voxel_size))
        if vol.mesh is not None:
            lines.append(f"MeshFile {_relative(vol.mesh, base)}")
    lines.append("")
    lines.append(f"TrackingFolder {config.tracking_folder}")
    lines.append(f"RenderResolution {config.render_resolution[0]} {config.render_resolution[1]}")
    lines.append("OptimizationOffsets " + " ".join(repr(float(o)) for o in
                                                   config.optimization_offsets))
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
