"""Open an Autoscoper trial (``.cfg``) as a fluorotrack trial.

:func:`import_autoscoper` reads the configuration (:mod:`fluorotrack.io.autoscoper_cfg`) and
writes ``OUT/trial.toml`` with

- one camera per ``mayaCam_csv`` (``cam1``, ``cam2``, ...; the MayaCam file is copied to
  ``OUT/calibration/``) whose ``images`` is the ``CameraRootDir`` (frames in the order of the
  number in their names, ``xr_rad_uln_cam01_UND.0002.tif`` before ``...0099.tif``);
- one bone per ``VolumeFile``, named like Autoscoper names the volume (``rad_dcm_cropped.tif``
  is ``rad``; ``bone_names`` renames), with ``volume = volumes/<bone>.nii.gz``: the TIFF
  partial volume with its ``VoxelSize`` and ``VolumeFlip`` in Autoscoper's volume coordinates
  (:mod:`fluorotrack.models.tiff_volume`), values converted to HU (``value + intercept``);
  and ``mesh = meshes/<bone>.stl``: the ``MeshFile`` when the cfg gives one (Autoscoper
  meshes are in the volume's coordinates), else a mesh of the volume thresholded.

Because volume, mesh and Autoscoper's volume frame share one coordinate system, a bone's
``tf_world_bone`` *is* the pose Autoscoper writes to a ``.tra`` file. ``OUT/autoscoper.json``
records the source (cfg, volume files, voxel sizes, flips, names, threshold) so that
:mod:`fluorotrack.pipeline.autoscoper_export` can write the trial back.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError

#: Name of the import record beside ``trial.toml``.
RECORD_NAME = "autoscoper.json"
#: HU = stored value + this, for Autoscoper's unsigned partial volumes (CT stored as
#: HU + 1024, so the zero voxels outside the bone are air).
DEFAULT_INTERCEPT = -1024.0
#: Record format.
RECORD_FORMAT = "fluorotrack-autoscoper-import/1"


@dataclass(frozen=True)
class AutoscoperImportOptions:
    """Settings of :func:`import_autoscoper`.

    Attributes
    ----------
    bone_names : mapping of str to str
        Renames, Autoscoper volume name -> bone name (``{"rad": "radius"}``).
    threshold_hu : float or None
        Mesh the voxels with ``HU >= threshold_hu`` (largest connected region, holes
        filled). None: mesh the partial volume's support (its non-zero voxels, the bone as
        it was cut out of the CT; Autoscoper's own crop rule).
    intercept : float
        HU = stored value + intercept.
    target_faces : int
        Faces per mesh made from a volume.
    volumes : tuple of str, optional
        Import only these volumes (Autoscoper names, before renaming); default all.
    intensity : str, optional
        Written as every camera's ``intensity`` (how the ``drr`` similarity reads the
        frames, e.g. ``"linear-dark"`` for radiographs in transmitted intensity with the bone
        dark); default none (the registration's own choice).
    """

    bone_names: Mapping[str, str] = field(default_factory=dict)
    threshold_hu: float | None = None
    intercept: float = DEFAULT_INTERCEPT
    target_faces: int = 8000
    volumes: tuple[str, ...] | None = None
    intensity: str | None = None


@dataclass(frozen=True)
class ImportedBone:
    """What the import did for one volume.

    Attributes
    ----------
    name : str
        Bone name in the trial.
    volume_name : str
        Autoscoper's name of the volume.
    source : Path
        The TIFF volume.
    volume : Path
        The NIfTI written.
    mesh : Path
        The mesh of the trial.
    mesh_source : str
        ``"MeshFile"`` or ``"threshold"``.
    threshold : str
        How the voxels were chosen (``"HU >= 200"`` or ``"value > 0 (support)"``); empty for a
        MeshFile.
    n_faces : int
        Faces of the mesh.
    volume_ratio : float or None
        Mesh volume / voxel volume of the mask (None for a MeshFile).
    """

    name: str
    volume_name: str
    source: Path
    volume: Path
    mesh: Path
    mesh_source: str
    threshold: str
    n_faces: int
    volume_ratio: float | None

    def to_json(self) -> dict[str, Any]:
        """Return a JSON-ready dict."""
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class AutoscoperImportResult:
    """The trial written by :func:`import_autoscoper`.

    Attributes
    ----------
    trial : Path
        ``OUT/trial.toml``.
    cfg : Path
        The configuration read.
    version : str
        Its version.
    cameras : dict of str to Path
        Camera name -> image folder.
    n_frames : int
        Frames per camera.
    bones : list of ImportedBone
        One per volume, in the cfg's order.
    record : Path
        ``OUT/autoscoper.json``.
    tracked : Path or None
        ``OUT/tracked/poses.csv``: the poses of the ``.tra`` files Autoscoper would load with
        the cfg (``<TrackingFolder>/<task>_<volume>.tra``), when there are any.
    """

    trial: Path
    cfg: Path
    version: str
    cameras: dict[str, Path]
    n_frames: int
    bones: list[ImportedBone]
    record: Path
    tracked: Path | None = None

    def to_json(self) -> dict[str, Any]:
        """Return a JSON-ready dict."""
        return {
            "trial": str(self.trial),
            "cfg": str(self.cfg),
            "version": self.version,
            "cameras": {k: str(v) for k, v in self.cameras.items()},
            "n_frames": self.n_frames,
            "bones": [b.to_json() for b in self.bones],
            "record": str(self.record),
            "tracked": None if self.tracked is None else str(self.tracked),
        }


def bone_names_for(volume_names: list[str], renames: Mapping[str, str], cfg: Path) -> list[str]:
    """Return the bone name of each volume after ``renames`` (old -> new); check uniqueness.

    Raises
    ------
    InputError
        A rename of an unknown volume, or two volumes with the same name.
    """
    unknown = sorted(set(renames) - set(volume_names))
    if unknown:
        raise InputError(
            f"{cfg}: --bone-name {unknown[0]}=...: no volume {unknown[0]!r} (volumes: "
            f"{', '.join(volume_names)})"
        )
    names = [renames.get(v, v) for v in volume_names]
    for name in names:
        if not name or any(c in name for c in "/\\ .") or names.count(name) > 1:
            raise InputError(
                f"{cfg}: bone name {name!r} is empty, not a plain name, or used twice; rename "
                "with --bone-name OLD=NEW"
            )
    return names


def _mask(data: np.ndarray, options: AutoscoperImportOptions) -> tuple[np.ndarray, str]:
    from fluorotrack.models.segmentation import clean_mask

    if options.threshold_hu is None:
        # The support: keep every piece (a partial volume may hold two bones, mc2_mc3).
        return clean_mask(data > 0, keep_largest=False, holes=True), "value > 0 (support)"
    hu = data.astype(np.float64) + options.intercept
    mask = hu >= options.threshold_hu
    if not mask.any():
        raise InputError(
            f"no voxel at or above {options.threshold_hu:g} HU (values span "
            f"{hu.min():g}..{hu.max():g} HU)"
        )
    return clean_mask(mask, keep_largest=True, holes=True), f"HU >= {options.threshold_hu:g}"


def _write_nifti(volume: Any, path: Path, intercept: float) -> Path:
    from fluorotrack.models.volume import Volume, write_bone_volume

    hu = np.rint(volume.data.astype(np.float64) + intercept)
    dtype = np.int16 if hu.min() >= -32768 and hu.max() <= 32767 else np.float32
    return write_bone_volume(path, Volume(data=hu.astype(dtype), affine=volume.affine))


def read_tracking(path: Path, n_frames: int) -> np.ndarray:
    """Read one of Autoscoper's ``.tra`` files (row order, else column order).

    Returns
    -------
    (n_frames, 4, 4) ndarray
        NaN for untracked frames and frames beyond the file.
    """
    from fluorotrack.io.autoscoper import read_tra

    try:
        tfs = read_tra(path, order="row")
    except InputError as row_error:
        try:
            tfs = read_tra(path, order="column")
        except InputError:
            raise row_error from None
    out = np.full((n_frames, 4, 4), np.nan)
    out[: min(n_frames, len(tfs))] = tfs[:n_frames]
    return out


def _check_exists(cfg: Path, what: str, path: Path, *, folder: bool = False) -> None:
    ok = path.is_dir() if folder else path.is_file()
    if not ok:
        raise InputError(f"{cfg}: {what} {path}: no such {'folder' if folder else 'file'}")


def _checked_config(cfg: Path, options: AutoscoperImportOptions) -> Any:
    """Read the cfg; check its cameras, image folders, volumes and meshes exist; pick volumes."""
    from fluorotrack.io.autoscoper_cfg import read_autoscoper_cfg

    config = read_autoscoper_cfg(cfg)
    if len(config.cameras) < 2:
        raise InputError(f"{cfg}: {len(config.cameras)} camera; fluorotrack needs two or more")
    for cam in config.cameras:
        _check_exists(cfg, "mayaCam_csv", cam)
    for folder in config.camera_dirs:
        _check_exists(cfg, "CameraRootDir", folder, folder=True)
    available = [v.name for v in config.volumes]
    if options.volumes is not None:
        missing = [v for v in options.volumes if v not in available]
        if missing or not options.volumes:
            raise InputError(
                f"{cfg}: no volume {missing[0] if missing else '(none chosen)'!r} (volumes: "
                f"{', '.join(available)})"
            )
        config = replace(config, volumes=[v for v in config.volumes if v.name in options.volumes])
    for vol in config.volumes:
        _check_exists(cfg, "VolumeFile", vol.path)
        if vol.mesh is not None:
            _check_exists(cfg, "MeshFile", vol.mesh)
    return config


def _import_bone(name: str, vol: Any, out: Path, options: AutoscoperImportOptions
                 ) -> ImportedBone:
    """Write one volume as NIfTI and its mesh (the cfg's MeshFile, or thresholded)."""
    from fluorotrack.io.meshes import read_mesh, write_mesh
    from fluorotrack.models.tiff_volume import read_tiff_volume
    from fluorotrack.pipeline.meshes import build_bone_model

    volume = read_tiff_volume(vol.path, vol.voxel_size, vol.flip)
    nifti = _write_nifti(volume, out / "volumes" / f"{name}.nii.gz", options.intercept)
    if vol.mesh is not None:
        vertices, faces = read_mesh(vol.mesh)
        mesh_path = write_mesh(out / "meshes" / f"{name}{vol.mesh.suffix.lower()}",
                               vertices, faces)
        stale = mesh_path.with_suffix("").with_suffix(".frame.json")
        if stale.exists():
            stale.unlink()
        return ImportedBone(name, vol.name, vol.path, nifti, mesh_path, "MeshFile", "",
                            int(len(faces)), None)
    try:
        mask, rule = _mask(volume.data, options)
    except InputError as exc:
        raise InputError(f"{vol.path}: {exc}") from None
    built = build_bone_model(
        mask, volume.affine, name, out / "meshes", target_faces=options.target_faces,
        provenance={"source": str(vol.path), "threshold": rule},
    )
    return ImportedBone(
        name, vol.name, vol.path, nifti, built.mesh_path, "threshold", rule,
        int(built.quality["n_faces"]), float(built.quality["volume_ratio"]),
    )


def _tracked_poses(config: Any, cfg: Path, bones: list[ImportedBone],
                   spec_bones: dict[str, Any], out: Path) -> Path | None:
    """Write the cfg's ``.tra`` poses as ``out/tracked/poses.csv`` (None when it has none).

    A bone's pose in frame 0 becomes its ``initial_pose`` in ``spec_bones``.
    """
    from fluorotrack.io.images import open_frames
    from fluorotrack.io.poses import PoseRow, write_poses_csv

    tracked_rows = []
    for bone, vol in zip(bones, config.volumes, strict=True):
        tra = config.path.parent / config.tracking_folder / f"{cfg.stem}_{vol.name}.tra"
        if tra.is_file():
            n = open_frames(config.camera_dirs[0]).n_frames
            for frame, tf in enumerate(read_tracking(tra, n)):
                if np.all(np.isfinite(tf)):
                    tracked_rows.append(PoseRow(frame, bone.name, tf, {}))
                    if frame == 0:
                        spec_bones[bone.name]["initial_pose"] = tf
    tracked = None
    if tracked_rows:
        tracked = out / "tracked" / "poses.csv"
        tracked.parent.mkdir(parents=True, exist_ok=True)
        write_poses_csv(tracked, sorted(tracked_rows, key=lambda r: (r.frame, r.bone)))
    return tracked


def _import_record(config: Any, cfg: Path, bones: list[ImportedBone],
                   options: AutoscoperImportOptions) -> dict[str, Any]:
    """Return ``autoscoper.json``: what the export needs to write the trial back."""
    return {
        "format": RECORD_FORMAT,
        "cfg": str(config.path),
        "version": config.version,
        "task": cfg.stem,
        "cameras": [str(c) for c in config.cameras],
        "camera_dirs": [str(d) for d in config.camera_dirs],
        "render_resolution": list(config.render_resolution),
        "optimization_offsets": list(config.optimization_offsets),
        "intercept": options.intercept,
        "volumes": [
            {
                "bone": b.name,
                "volume_name": b.volume_name,
                "file": str(v.path),
                "voxel_size": list(v.voxel_size),
                "flip": [int(f) for f in v.flip],
                "mesh_file": None if v.mesh is None else str(v.mesh),
                "threshold": b.threshold,
            }
            for b, v in zip(bones, config.volumes, strict=True)
        ],
    }


def import_autoscoper(
    cfg: str | os.PathLike[str],
    out: str | os.PathLike[str],
    options: AutoscoperImportOptions | None = None,
) -> AutoscoperImportResult:
    """Write a fluorotrack trial from an Autoscoper configuration.

    Parameters
    ----------
    cfg : path-like
        The Autoscoper ``.cfg`` (version 1.0, 1.1 or 1.2).
    out : path-like
        The trial folder to write (created; its ``trial.toml``, ``calibration/``,
        ``volumes/``, ``meshes/`` and ``autoscoper.json`` are replaced).
    options : AutoscoperImportOptions, optional
        Names, threshold, HU intercept, mesh size.

    Returns
    -------
    AutoscoperImportResult

    Raises
    ------
    InputError
        A malformed cfg, a missing camera file, image folder, volume or mesh, bad names, a
        threshold no voxel reaches, or a written trial that does not load.
    """
    from fluorotrack.io._files import atomic_write_json
    from fluorotrack.io.trial import load_trial, write_trial

    options = options or AutoscoperImportOptions()
    cfg = Path(cfg)
    out = Path(out).resolve()  # the trial.toml paths are relative to it, whatever the cwd
    config = _checked_config(cfg, options)
    names = bone_names_for([v.name for v in config.volumes], options.bone_names, cfg)

    out.mkdir(parents=True, exist_ok=True)
    spec_cameras: dict[str, Any] = {}
    for i, (cam, folder) in enumerate(zip(config.cameras, config.camera_dirs, strict=True)):
        name = f"cam{i + 1}"
        copy = out / "calibration" / f"{name}{cam.suffix or '.txt'}"
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(cam, copy)
        spec_cameras[name] = {"images": folder, "mayacam": copy, "intensity": options.intensity}

    bones: list[ImportedBone] = []
    spec_bones: dict[str, Any] = {}
    for name, vol in zip(names, config.volumes, strict=True):
        bones.append(_import_bone(name, vol, out, options))
        spec_bones[name] = {"mesh": bones[-1].mesh, "volume": bones[-1].volume}

    spec = {
        "name": cfg.stem,
        "description": f"imported from the Autoscoper configuration {cfg.resolve()}",
        "cameras": spec_cameras,
        "bones": spec_bones,
        # every volume has its own coordinates: at the identity poses the bones overlap by
        # chance (radius and ulna of the wrist sample by 7.4 mm), not as a CT's segmentation
        # left them, so no overlap may be forgiven there (penalty_relative)
        "registration": {"penalty_relative": False},
        # nor is their arrangement at the identity a rest arrangement: the search of
        # `fluorotrack init` looks for each bone alone (docs/initialization.md)
        "init": {"arrangement": "separate"},
    }
    tracked = _tracked_poses(config, cfg, bones, spec_bones, out)
    trial_path = write_trial(out, spec)
    trial = load_trial(trial_path)
    record = _import_record(config, cfg, bones, options)
    record_path = out / RECORD_NAME
    atomic_write_json(record_path, record)
    return AutoscoperImportResult(
        trial=trial_path,
        cfg=config.path,
        version=config.version,
        cameras={name: Path(spec_cameras[name]["images"]) for name in spec_cameras},
        n_frames=trial.n_frames,
        bones=bones,
        record=record_path,
        tracked=tracked,
    )
