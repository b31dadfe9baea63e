"""Hand fluorotrack poses back to Autoscoper: one ``.tra`` per bone and a ``.cfg``.

Convention (Autoscoper's own; sources in ``docs/interop.md``):

- A ``.tra`` line is one frame (line 1 = frame 0, every frame of the trial), 16 values
  separated by commas: the 4x4 pose in **row order** (``m00 m01 m02 m03 m10 ... m33``), as
  Autoscoper's "save tracking results" writes with its "rows" option and as it reads the
  files it finds on opening a trial. Untracked frames are 16 ``NaN``. mm.
- The pose is that of the *volume*: it maps Autoscoper's volume coordinates
  (:mod:`fluorotrack.models.tiff_volume`) to the calibration's world, i.e. the ``xcframe``
  Autoscoper renders each volume with.
- On opening ``DIR/<task>.cfg`` Autoscoper loads ``DIR/Tracking/<task>_<volume>.tra`` for
  every volume (``AutoscoperMainWindow::openTrial``), ``<volume>`` being the volume file's stem
  up to ``_dcm_cropped``. :func:`export_autoscoper` writes exactly those names, so the written
  ``.cfg`` opens the trial with the poses.

For a trial made by :func:`fluorotrack.pipeline.autoscoper_import.import_autoscoper` the bone
model *is* in the volume's coordinates, so the ``.tra`` holds ``tf_world_bone`` unchanged and
the ``.cfg`` points at the original TIFF volumes (and the trial's meshes, ``MeshFile``). For
another trial, a bone with a ``volume`` is written as a TIFF stack ``volumes/<bone>.tif``
(uint16, HU + 1024) with the flips that keep its frame right-handed and its mesh mapped into
that volume's coordinates (``meshes/<bone>.stl``, ``MeshFile``), and its ``.tra`` holds
``tf_world_bone @ tf_model_volume``; bones without a volume cannot be opened in Autoscoper
and are left out of the ``.cfg`` (their ``.tra`` is still written, the pose of the mesh).
Such a trial's cameras whose frames are a video, TIFF stack or DICOM file are written as
image folders ``images/<camera>/`` (Autoscoper's ``CameraRootDir`` is a folder).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError

#: HU offset of the uint16 TIFF stacks written for volumes not imported from Autoscoper.
TIFF_HU_OFFSET = 1024.0


def _image_folder(images: Path, out: Path, camera: str, notes: list[str]) -> Path:
    """Return a camera's frames as the image folder Autoscoper's ``CameraRootDir`` needs.

    A folder is used as it is. A video, multi-page TIFF or DICOM file is written frame by
    frame to ``out/images/<camera>/<camera>.NNNN.tif`` (1-based, zero-padded: Autoscoper
    orders the folder by name), values and type unchanged (a colour video's frames as the
    grey levels fluorotrack reads).
    """
    images = Path(images)
    if images.is_dir():
        return images
    import tifffile

    from fluorotrack.io.images import open_frames

    source = open_frames(images)
    folder = out / "images" / camera
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(source.n_frames):
        tifffile.imwrite(folder / f"{camera}.{k + 1:04d}.tif", source.read(k),
                         photometric="minisblack")
    notes.append(f"{camera}: {source.n_frames} frames of {images.name} written to "
                 f"{folder.relative_to(out)}/ (Autoscoper reads image folders)")
    return folder


@dataclass(frozen=True)
class AutoscoperExportResult:
    """What :func:`export_autoscoper` wrote.

    Attributes
    ----------
    cfg : Path or None
        The ``.cfg`` (None when no bone has a volume).
    tra : dict of str to Path
        Bone -> its ``.tra``.
    n_frames : int
        Lines per ``.tra``.
    tracked : dict of str to int
        Bone -> frames with a pose.
    notes : list of str
        What could not be carried over.
    """

    cfg: Path | None
    tra: dict[str, Path]
    n_frames: int
    tracked: dict[str, int]
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Return a JSON-ready dict."""
        return {
            "cfg": None if self.cfg is None else str(self.cfg),
            "tra": {k: str(v) for k, v in self.tra.items()},
            "n_frames": self.n_frames,
            "tracked": dict(self.tracked),
            "notes": list(self.notes),
        }


def result_poses(result: str | os.PathLike[str]) -> Path:
    """Return the ``poses.csv`` of a result folder (or the file itself)."""
    result = Path(result)
    path = result / "poses.csv" if result.is_dir() else result
    if not path.is_file():
        raise InputError(f"{result}: no poses.csv (give a register/track output folder)")
    return path


def result_trial(result: str | os.PathLike[str], trial: str | os.PathLike[str] | None) -> Path:
    """Return the trial of a result: ``trial`` when given, else the one ``track.json`` names."""
    if trial is not None:
        return Path(trial)
    settings = Path(result) / "track.json"
    if settings.is_file():
        try:
            named = json.loads(settings.read_text(encoding="utf-8")).get("trial")
        except (ValueError, AttributeError):
            named = None
        if isinstance(named, str) and named:
            return Path(named)
    raise InputError(f"{result}: which trial? give --trial TRIAL (no track.json names one)")


def pose_series(
    poses_csv: Path, bones: list[str], n_frames: int
) -> dict[str, np.ndarray]:
    """Return ``{bone: (n_frames, 4, 4)}``, NaN where a frame has no pose.

    Raises
    ------
    InputError
        A pose for a frame outside the trial, or no pose of any trial bone.
    """
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv

    by_bone = poses_by_bone(read_poses_csv(poses_csv))
    out: dict[str, np.ndarray] = {}
    for bone in bones:
        tfs = np.full((n_frames, 4, 4), np.nan)
        for frame, tf in by_bone.get(bone, {}).items():
            if not 0 <= frame < n_frames:
                raise InputError(f"{poses_csv}: frame {frame} of {bone} is outside the trial "
                                 f"(0..{n_frames - 1})")
            tfs[frame] = tf
        if bone in by_bone:
            out[bone] = tfs
    if not out:
        raise InputError(f"{poses_csv}: no pose of any bone of the trial ({', '.join(bones)})")
    return out


def volume_as_tiff_stack(volume: Any) -> tuple[np.ndarray, tuple[bool, bool, bool], np.ndarray]:
    """Lay out a bone volume as an Autoscoper TIFF stack.

    Parameters
    ----------
    volume : Volume
        Values in HU; affine (voxels -> model mm) with orthogonal axes.

    Returns
    -------
    pages : (D, H, W) uint16
        ``HU + 1024`` clipped to 0..65535, page ``p`` = ``data[:, :, p].T``.
    flip : (bool, bool, bool)
        ``VolumeFlip`` (x flipped when the volume's affine is left-handed).
    tf_model_volume : (4, 4) ndarray
        Rigid map from Autoscoper's volume coordinates to the model's.

    Raises
    ------
    InputError
        An affine whose axes are not orthogonal (it cannot be a TIFF stack).
    """
    from fluorotrack.models.tiff_volume import autoscoper_affine

    linear = volume.affine[:3, :3]
    spacing = np.linalg.norm(linear, axis=0)
    rotation = linear / spacing
    if np.max(np.abs(rotation.T @ rotation - np.eye(3))) > 1e-6:
        raise InputError("volume: oblique (sheared) voxel grid; Autoscoper needs a box grid")
    flip = (bool(np.linalg.det(rotation) < 0), False, False)
    aut = autoscoper_affine(volume.shape, tuple(spacing), flip)
    tf = volume.affine @ np.linalg.inv(aut)
    u, _, vt = np.linalg.svd(tf[:3, :3])
    tf[:3, :3] = u @ vt
    tf[3] = [0.0, 0.0, 0.0, 1.0]
    stored = np.clip(np.rint(volume.data.astype(np.float64) + TIFF_HU_OFFSET), 0, 65535)
    pages = np.ascontiguousarray(stored.astype(np.uint16).transpose(2, 1, 0))
    return pages, flip, tf


def _volume_as_autoscoper(bone: str, spec: Any, out: Path) -> tuple[Any, np.ndarray]:
    """Write a bone's volume as ``out/volumes/<bone>.tif`` and its mesh in that volume's frame.

    Returns the cfg's volume entry and ``tf_model_volume`` (Autoscoper's volume coordinates to
    the model's): a pose of the model times it is the volume's pose.
    """
    import tifffile

    from fluorotrack.io.autoscoper_cfg import AutoscoperVolume
    from fluorotrack.io.meshes import read_mesh, write_mesh
    from fluorotrack.models.volume import read_bone_volume

    pages, flip, tf_model_volume = volume_as_tiff_stack(read_bone_volume(spec.volume))
    tif = out / "volumes" / f"{bone}.tif"
    tif.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(tif, pages, photometric="minisblack")
    spacing = np.linalg.norm(read_bone_volume(spec.volume).affine[:3, :3], axis=0)
    vertices, faces = read_mesh(spec.mesh)
    inv = np.linalg.inv(tf_model_volume)
    mesh = write_mesh(out / "meshes" / f"{bone}.stl",
                      vertices @ inv[:3, :3].T + inv[:3, 3], faces)
    volume = AutoscoperVolume(path=tif, voxel_size=tuple(float(s) for s in spacing),
                              flip=flip, mesh=mesh)
    return volume, tf_model_volume


def export_autoscoper(
    result: str | os.PathLike[str],
    out: str | os.PathLike[str],
    trial: str | os.PathLike[str] | None = None,
) -> AutoscoperExportResult:
    """Write ``OUT/<task>.cfg`` and ``OUT/Tracking/<task>_<volume>.tra`` from a result.

    Parameters
    ----------
    result : path-like
        A register/track output folder (its ``poses.csv``) or a poses.csv.
    out : path-like
        Output folder (created).
    trial : path-like, optional
        The trial the poses belong to (default: the one the result's ``track.json`` names).

    Returns
    -------
    AutoscoperExportResult

    Raises
    ------
    InputError
        No poses, no trial, a pose outside the trial's frames, a volume that is not a box
        grid.
    """
    from fluorotrack.io.autoscoper import write_tra
    from fluorotrack.io.autoscoper_cfg import (
        AutoscoperConfig,
        AutoscoperVolume,
        write_autoscoper_cfg,
    )
    from fluorotrack.io.meshes import read_mesh, write_mesh
    from fluorotrack.io.trial import load_trial
    from fluorotrack.pipeline.autoscoper_import import RECORD_NAME

    poses_csv = result_poses(result)
    loaded = load_trial(result_trial(result, trial))
    out = Path(out)
    series = pose_series(poses_csv, list(loaded.bones), loaded.n_frames)
    record_path = loaded.root / RECORD_NAME
    record = json.loads(record_path.read_text(encoding="utf-8")) if record_path.is_file() else {}
    imported = {v["bone"]: v for v in record.get("volumes", [])}
    task = str(record.get("task") or loaded.name)
    tracking = out / "Tracking"
    notes: list[str] = []
    tra: dict[str, Path] = {}
    volumes: list[AutoscoperVolume] = []
    for bone, tfs in series.items():
        spec = loaded.bones[bone]
        if bone in imported:
            entry = imported[bone]
            volume_name = entry["volume_name"]
            vertices, faces = read_mesh(spec.mesh)
            mesh = write_mesh(out / "meshes" / f"{bone}.stl", vertices, faces)
            volumes.append(AutoscoperVolume(
                path=Path(entry["file"]), voxel_size=tuple(entry["voxel_size"]),
                flip=tuple(bool(f) for f in entry["flip"]), mesh=mesh,
            ))
            poses = tfs
        elif spec.volume is not None:
            volume_name = bone
            volume, tf_model_volume = _volume_as_autoscoper(bone, spec, out)
            volumes.append(volume)
            poses = tfs @ tf_model_volume
        else:
            volume_name = bone
            poses = tfs
            notes.append(f"{bone}: no volume, left out of the .cfg; its .tra is the mesh's pose")
        tra[bone] = write_tra(tracking / f"{task}_{volume_name}.tra", poses)
    cfg_path = None
    if volumes:
        cameras = [Path(c) for c in record.get("cameras", [])]
        dirs = [Path(d) for d in record.get("camera_dirs", [])]
        if not cameras:
            from fluorotrack.io.mayacam import write_mayacam

            for name, camera in loaded.cameras.items():
                cameras.append(write_mayacam(out / "calibration" / f"{name}.txt", camera))
                dirs.append(_image_folder(loaded.camera_settings[name].images, out, name,
                                          notes))
            if any(s.trapezoid is not None for s in loaded.camera_settings.values()):
                notes.append("trapezoid correction is not carried over (MayaCam has none)")
        config = AutoscoperConfig(
            path=out / f"{task}.cfg",
            version="1.2",
            cameras=cameras,
            camera_dirs=dirs,
            volumes=volumes,
            render_resolution=tuple(record.get("render_resolution", (512, 512))),
            optimization_offsets=tuple(record.get("optimization_offsets", (0.1,) * 6)),
        )
        cfg_path = write_autoscoper_cfg(out / f"{task}.cfg", config)
    tracked = {b: int(np.all(np.isfinite(t), axis=(1, 2)).sum()) for b, t in series.items()}
    return AutoscoperExportResult(cfg=cfg_path, tra=tra, n_frames=loaded.n_frames,
                                  tracked=tracked, notes=notes)
