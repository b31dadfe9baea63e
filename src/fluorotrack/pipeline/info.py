"""What a trial holds and lacks (``fluorotrack info``): cameras, frames, bones, truth."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError


def _rel(path: Path | None, root: Path) -> str | None:
    if path is None:
        return None
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _check_frames(trial: Any, every: bool) -> int:
    """Decode frames; return how many were read. Errors name trial, camera and file."""
    count = 0
    for name, source in trial.frames.items():
        indices = range(source.n_frames) if every else sorted({0, source.n_frames - 1})
        for k in indices:
            try:
                source.read(k)
            except InputError as exc:
                raise InputError(f"{trial.path}: [cameras.{name}] images: {exc}") from None
            count += 1
    return count


def _bone_summary(trial: Any, name: str, spec: Any) -> dict[str, Any]:
    from fluorotrack.io.meshes import frame_file_for, read_mesh
    from fluorotrack.models.bone import edge_face_adjacency

    try:
        vertices, faces = read_mesh(spec.mesh)
    except InputError as exc:
        raise InputError(f"{trial.path}: [bones.{name}] mesh: {exc}") from None
    _, edge_faces = edge_face_adjacency(faces)
    frame_file = frame_file_for(spec.mesh)
    return {
        "name": name,
        "mesh": _rel(spec.mesh, trial.root),
        "vertices": int(vertices.shape[0]),
        "faces": int(faces.shape[0]),
        "closed": bool(np.all(edge_faces[:, 1] >= 0)),
        "frame_file": _rel(frame_file, trial.root) if frame_file.is_file() else None,
        "initial_pose": spec.initial_pose is not None,
        "landmarks": 0 if spec.landmarks is None else int(spec.landmarks.shape[0]),
        "markers": _rel(spec.markers, trial.root),
        "volume": _volume_summary(spec.volume, trial.root),
    }


def _volume_summary(path: Path | None, root: Path) -> dict[str, Any] | None:
    """Return the volume's file, grid size and voxel size (header only), or None."""
    if path is None:
        return None
    from fluorotrack.models.volume import read_volume_geometry

    shape, affine = read_volume_geometry(path)
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    return {
        "file": _rel(path, root),
        "shape": list(shape),
        "spacing_mm": [float(s) for s in spacing],
    }


def summarise(trial: Any, *, check_frames: bool = False) -> dict[str, Any]:
    """Return the JSON summary of a loaded trial (decodes some frames and reads meshes).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    check_frames : bool
        Decode every frame instead of the first and last of each camera.

    Returns
    -------
    dict
        ``trial``, ``name``, ``frame_rate``, ``n_frames``, ``cameras``, ``bones``, ``truth``,
        ``frames_checked`` and ``missing`` (list of human-readable gaps).
    """
    cameras = []
    for name, cam in trial.cameras.items():
        K, _, _ = cam.krt()
        settings = trial.camera_settings[name]
        cameras.append(
            {
                "name": name,
                "calibration": settings.calibration,
                "images": _rel(settings.images, trial.root),
                "width": cam.width,
                "height": cam.height,
                "n_frames": trial.frames[name].n_frames,
                "source_position_mm": [float(x) for x in cam.source_position],
                "principal_distance_px": float(0.5 * (K[0, 0] + K[1, 1])),
                "principal_point_px": [float(K[0, 2]), float(K[1, 2])],
                "trapezoid": settings.trapezoid is not None,
                "canny": [settings.canny_low, settings.canny_high],
            }
        )
    bones = [_bone_summary(trial, name, spec) for name, spec in trial.bones.items()]
    checked = _check_frames(trial, check_frames)
    missing = []
    if trial.frame_rate is None:
        missing.append("frame_rate: not given (time axes in frames)")
    if trial.truth is None:
        missing.append("truth: no true poses (evaluate needs them or bead markers)")
    for bone in bones:
        name = bone["name"]
        if not bone["initial_pose"]:
            missing.append(f"[bones.{name}] initial_pose: not given (tracking needs frame 0)")
        if bone["frame_file"] is None:
            missing.append(
                f"[bones.{name}]: no frame file beside the mesh (the inertia frame is used)"
            )
        if bone["landmarks"] == 0:
            missing.append(f"[bones.{name}] landmarks: not given (no template prediction)")
        if bone["volume"] is None:
            missing.append(
                f"[bones.{name}] volume: not given (the drr similarity uses this bone's "
                "edges and path length instead)"
            )
        if not bone["closed"]:
            missing.append(f"[bones.{name}] mesh: not closed (penetration depth unreliable)")
    return {
        "trial": str(trial.path),
        "name": trial.name,
        "description": trial.description,
        "frame_rate": trial.frame_rate,
        "n_frames": trial.n_frames,
        "cameras": cameras,
        "bones": bones,
        "truth": _rel(trial.truth, trial.root),
        "frames_checked": checked,
        "missing": missing,
    }


def trial_info(trial_path: str | os.PathLike[str], *, check_frames: bool = False
               ) -> dict[str, Any]:
    """Load a trial and return :func:`summarise` of it (the ``fluorotrack info --json`` object).

    Parameters
    ----------
    trial_path : path-like
        Trial folder or its ``trial.toml``.
    check_frames : bool
        Decode every frame of every camera (default: the first and the last only).

    Raises
    ------
    InputError
        The first problem of the trial, naming the file and the key.
    """
    from fluorotrack.io.trial import load_trial

    return summarise(load_trial(trial_path), check_frames=check_frames)
