"""Exports of tracked poses and joint kinematics for other software.

Written by :func:`export_all` into one folder:

``poses.csv``
    The poses (``fluorotrack-poses/1``, :mod:`fluorotrack.io.poses`).
``<bone>.tra``
    Autoscoper pose per bone (:func:`fluorotrack.io.autoscoper.write_tra`; NaN rows for
    frames without a pose).
``bones.c3d``
    Virtual markers per bone (:func:`bone_markers`): the anatomical origin ``<bone>_origin``
    and the points ``<bone>_x``, ``<bone>_y``, ``<bone>_z`` at ``axis_length_mm`` along each
    anatomical axis, world mm. Needs ezc3d (``pip install fluorotrack[c3d]``); left out
    without it.
``joints.csv``
    One row per joint and frame: ``joint, frame, time_s, theta_deg, phi_deg, psi_deg,
    x_mm, y_mm, z_mm`` (:class:`~fluorotrack.report.kinematics.JointKinematics`).
``helical_axes.csv``
    One row per joint and frame step: ``joint, frame_from, frame_to, angle_deg, axis_x..z,
    point_x..z (mm, in the reference bone's anatomical frame), translation_mm``.
``joints.mot``
    OpenSim motion file: ``<joint>_theta``, ``_phi``, ``_psi`` (degrees) and ``_x``, ``_y``,
    ``_z`` (mm) over time, one row per frame of the trial (NaN where a joint has no value).
"""

from __future__ import annotations

import csv
import importlib.util
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from fluorotrack.io._files import atomic_writer
from fluorotrack.io.autoscoper import write_tra
from fluorotrack.io.c3d import write_c3d
from fluorotrack.io.opensim import write_mot
from fluorotrack.io.poses import PoseRow, write_poses_csv
from fluorotrack.models.bone import BoneModel
from fluorotrack.report.kinematics import JointKinematics, helical_axes


def pose_array(poses: Mapping[int, np.ndarray], n_frames: int) -> np.ndarray:
    """Return ``(n_frames, 4, 4)`` poses with NaN for frames that have none."""
    out = np.full((n_frames, 4, 4), np.nan)
    for k, tf in poses.items():
        if 0 <= int(k) < n_frames:
            out[int(k)] = tf
    return out


def bone_markers(
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, Mapping[int, np.ndarray]],
    n_frames: int,
    *,
    axis_length_mm: float = 20.0,
) -> dict[str, np.ndarray]:
    """Virtual markers of each bone: its anatomical origin and a point on each axis.

    Parameters
    ----------
    bones : mapping of str to BoneModel
        The bone models (for ``tf_model_anat``).
    poses : mapping of bone name to mapping of frame to (4, 4) array
        ``tf_world_bone`` per frame.
    n_frames : int
        Frames of the trial (rows of each marker).
    axis_length_mm : float
        Distance of the axis points from the origin.

    Returns
    -------
    dict of str to (n_frames, 3) array
        ``<bone>_origin``, ``<bone>_x``, ``<bone>_y``, ``<bone>_z`` in world mm, NaN in frames
        without a pose.
    """
    local = np.vstack([np.zeros(3), axis_length_mm * np.eye(3)])
    local_h = np.hstack([local, np.ones((4, 1))])
    out: dict[str, np.ndarray] = {}
    for name, bone in bones.items():
        if name not in poses:
            continue
        tfs = pose_array(poses[name], n_frames) @ bone.tf_model_anat
        world = np.einsum("fij,mj->fmi", tfs, local_h)[..., :3]
        for m, suffix in enumerate(("origin", "x", "y", "z")):
            out[f"{name}_{suffix}"] = world[:, m]
    return out


def _time(frames: np.ndarray, frame_rate: float | None) -> np.ndarray:
    return frames / frame_rate if frame_rate else frames.astype(np.float64)


def write_joints_csv(
    path: str | os.PathLike[str], joints: Sequence[JointKinematics], frame_rate: float | None
) -> Path:
    """Write joint angles and translations, one row per joint and frame."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(
            ["joint", "frame", "time_s", "theta_deg", "phi_deg", "psi_deg", "x_mm", "y_mm",
             "z_mm"]
        )  # fmt: skip
        for joint in joints:
            time = _time(joint.frames, frame_rate)
            for i, k in enumerate(joint.frames):
                values = [*joint.angles_deg[i], *joint.translation_mm[i]]
                writer.writerow(
                    [joint.name, int(k), repr(float(time[i]))] + [repr(float(v)) for v in values]
                )
    return path


def write_helical_csv(path: str | os.PathLike[str], joints: Sequence[JointKinematics]) -> Path:
    """Write the finite helical axes of every joint's frame steps."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(
            ["joint", "frame_from", "frame_to", "angle_deg", "axis_x", "axis_y", "axis_z",
             "point_x_mm", "point_y_mm", "point_z_mm", "translation_mm"]
        )  # fmt: skip
        for joint in joints:
            hx = helical_axes(joint.frames, joint.tf_ref_moving)
            for i in range(len(hx.angle_deg)):
                values = [hx.angle_deg[i], *hx.axis[i], *hx.point[i], hx.translation_mm[i]]
                writer.writerow(
                    [joint.name, int(hx.frames[i, 0]), int(hx.frames[i, 1])]
                    + [repr(float(v)) for v in values]
                )
    return path


def joints_mot_columns(
    joints: Sequence[JointKinematics], n_frames: int
) -> dict[str, np.ndarray]:
    """Columns of the OpenSim export: per joint three angles and three translations."""
    columns: dict[str, np.ndarray] = {}
    for joint in joints:
        full = np.full((n_frames, 6), np.nan)
        inside = joint.frames < n_frames
        full[joint.frames[inside]] = np.hstack([joint.angles_deg, joint.translation_mm])[inside]
        for c, suffix in enumerate(("theta", "phi", "psi", "x", "y", "z")):
            columns[f"{joint.name}_{suffix}"] = full[:, c]
    return columns


def export_all(
    out_dir: str | os.PathLike[str],
    rows: Sequence[PoseRow],
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, Mapping[int, np.ndarray]],
    joints: Sequence[JointKinematics],
    *,
    n_frames: int,
    frame_rate: float | None,
) -> dict[str, Path]:
    """Write every export (see the module docstring) into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created).
    rows : sequence of PoseRow
        The result rows, written back as ``poses.csv`` with their extra columns.
    bones : mapping of str to BoneModel
        Bone models.
    poses : mapping of bone name to mapping of frame to (4, 4) array
        ``tf_world_bone`` per bone and frame.
    joints : sequence of JointKinematics
        Joints to export (none: no ``joints.*`` and ``helical_axes.csv`` files).
    n_frames : int
        Frames of the trial.
    frame_rate : float or None
        Frames per second; without it, C3D and ``.mot`` files use 1 frame per second
        (time = frame index).

    Returns
    -------
    dict of str to Path
        Label of each file written (``"poses"``, ``"tra:<bone>"``, ``"c3d"``, ``"joints"``,
        ``"helical"``, ``"mot"``) and its path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    extra = list(dict.fromkeys(k for r in rows for k in r.extra))
    written["poses"] = write_poses_csv(out / "poses.csv", rows, extra_columns=extra)
    for name, frames in poses.items():
        written[f"tra:{name}"] = Path(write_tra(out / f"{name}.tra", pose_array(frames, n_frames)))
    markers = bone_markers(bones, poses, n_frames)
    if markers and importlib.util.find_spec("ezc3d") is not None:
        written["c3d"] = write_c3d(out / "bones.c3d", markers, frame_rate or 1.0)
    if joints:
        written["joints"] = write_joints_csv(out / "joints.csv", joints, frame_rate)
        written["helical"] = write_helical_csv(out / "helical_axes.csv", joints)
        written["mot"] = write_mot(
            out / "joints.mot",
            _time(np.arange(n_frames), frame_rate),
            joints_mot_columns(joints, n_frames),
            name="fluorotrack joints",
        )
    return written
