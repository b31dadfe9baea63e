"""Joint kinematics from bone poses: relative Euler angles, low-pass filtering, helical axes.

The motion of bone A with respect to bone B (e.g. calcaneus to talus: the subtalar joint)
is the transform ``tf_Banat_Aanat = inv(tf_world_B @ anat_B) @ (tf_world_A @ anat_A)``,
the pose of A's anatomical frame in B's. Its orientation is reported as y-x-z Euler angles
(``phi`` about y, ``theta`` about x, ``psi`` about z, the paper's convention) and its
translation as the position of A's origin in B's axes, mm.

Zeroing at a reference frame ``k`` (the paper zeroes at heel contact) replaces the relative
orientation ``R(t)`` by ``R(k)^T R(t)`` (the rotation of A since frame ``k``, in A's frame at
``k``) and the translation by ``p(t) - p(k)`` (in B's axes).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from fluorotrack.errors import InputError
from fluorotrack.geometry.euler import PAPER_SEQUENCE, euler_from_matrix
from fluorotrack.geometry.transforms import invert_transform, rotvec_from_rotation


@dataclass(frozen=True)
class JointKinematics:
    """Relative motion of one bone with respect to another, per frame.

    Attributes
    ----------
    name : str
        Joint name.
    moving, reference : str
        Bone A (moving) and bone B (reference).
    frames : (F,) array of int
        Frames where both bones have a pose.
    tf_ref_moving : (F, 4, 4) array of float
        Pose of A's anatomical frame in B's anatomical frame (not zeroed, not filtered).
    angles_deg : (F, 3) array of float
        ``theta`` (about x), ``phi`` (about y), ``psi`` (about z) of the y-x-z sequence,
        zeroed at ``zero_frame`` when one was given, filtered when ``cutoff_hz`` was given.
    translation_mm : (F, 3) array of float
        Position of A's origin in B's axes (minus its value at ``zero_frame``), mm.
    zero_frame : int or None
        Reference frame of the zeroing.
    cutoff_hz : float or None
        Cut-off of the Butterworth low-pass applied, or None.
    """

    name: str
    moving: str
    reference: str
    frames: np.ndarray
    tf_ref_moving: np.ndarray
    angles_deg: np.ndarray
    translation_mm: np.ndarray
    zero_frame: int | None = None
    cutoff_hz: float | None = None


def relative_kinematics(
    poses_moving: Mapping[int, np.ndarray],
    poses_reference: Mapping[int, np.ndarray],
    anat_moving: np.ndarray,
    anat_reference: np.ndarray,
    *,
    name: str = "joint",
    moving: str = "A",
    reference: str = "B",
    zero_frame: int | None = None,
    cutoff_hz: float | None = None,
    frame_rate: float | None = None,
    order: int = 4,
) -> JointKinematics:
    """Relative motion of bone A (moving) with respect to bone B (reference).

    Parameters
    ----------
    poses_moving, poses_reference : mapping of frame to (4, 4) array
        ``tf_world_bone`` per frame of A and of B.
    anat_moving, anat_reference : (4, 4) array
        ``tf_model_anat`` of A and of B.
    name, moving, reference : str
        Labels stored in the result.
    zero_frame : int, optional
        Frame at which angles and translations are zero.
    cutoff_hz : float, optional
        Apply a zero-phase Butterworth low-pass with this cut-off to angles and
        translations (each run of consecutive frames filtered separately).
    frame_rate : float, optional
        Frames per second; required with ``cutoff_hz``.
    order : int
        Butterworth order (the forward-backward pass doubles it).

    Returns
    -------
    JointKinematics

    Raises
    ------
    InputError
        If the bones share no frame, ``zero_frame`` is not among them, or filtering is
        asked for without a frame rate or with a cut-off at or above the Nyquist frequency.
    """
    common = sorted(set(int(k) for k in poses_moving) & set(int(k) for k in poses_reference))
    if not common:
        raise InputError(f"joint {name}: {moving} and {reference} have no frame in common")
    frames = np.array(common, dtype=np.int64)
    a = np.stack([poses_moving[k] for k in common]) @ np.asarray(anat_moving, dtype=np.float64)
    b = np.stack([poses_reference[k] for k in common]) @ np.asarray(
        anat_reference, dtype=np.float64
    )
    rel = invert_transform(b) @ a
    rot = rel[:, :3, :3]
    trans = rel[:, :3, 3].copy()
    if zero_frame is not None:
        if zero_frame not in common:
            raise InputError(
                f"--zero-frame: frame {zero_frame} has no pose of both {moving} and {reference}"
            )
        i0 = common.index(zero_frame)
        rot = np.swapaxes(rot[i0], -1, -2)[None] @ rot
        trans = trans - trans[i0]
    phi_theta_psi = euler_from_matrix(rot, seq=PAPER_SEQUENCE, degrees=True)
    angles = np.unwrap(phi_theta_psi[:, [1, 0, 2]], period=360.0, axis=0)
    if cutoff_hz is not None:
        angles = lowpass(angles, frames, cutoff_hz, frame_rate, order=order)
        trans = lowpass(trans, frames, cutoff_hz, frame_rate, order=order)
    return JointKinematics(
        name=name,
        moving=moving,
        reference=reference,
        frames=frames,
        tf_ref_moving=rel,
        angles_deg=angles,
        translation_mm=trans,
        zero_frame=zero_frame,
        cutoff_hz=cutoff_hz,
    )


def lowpass(
    values: np.ndarray,
    frames: np.ndarray,
    cutoff_hz: float,
    frame_rate: float | None,
    *,
    order: int = 4,
) -> np.ndarray:
    """Zero-phase Butterworth low-pass of a series sampled at (possibly gappy) frames.

    Parameters
    ----------
    values : (F, ...) array of float
        Samples, first axis along ``frames``.
    frames : (F,) array of int
        Sorted frame indices; a gap (missing frames) splits the series into runs, each
        filtered on its own (no interpolation across gaps).
    cutoff_hz : float
        Cut-off frequency, Hz.
    frame_rate : float
        Sampling rate, frames per second.
    order : int
        Filter order of :func:`scipy.signal.butter` (applied forward and backward with
        :func:`scipy.signal.filtfilt`).

    Returns
    -------
    (F, ...) array of float
        Filtered samples. Each run is extended by odd reflection over
        ``min(3 * (order + 1), len(run) - 1)`` samples at both ends
        (:func:`scipy.signal.filtfilt`); runs of fewer than 3 samples are left as they are.

    Raises
    ------
    InputError
        Without a positive frame rate, or for a cut-off not in ``(0, frame_rate / 2)``.
    """
    if frame_rate is None or not frame_rate > 0:
        raise InputError("--lowpass: the trial has no frame_rate; set frame_rate in trial.toml")
    nyquist = 0.5 * frame_rate
    if not 0 < cutoff_hz < nyquist:
        raise InputError(
            f"--lowpass: cut-off {cutoff_hz} Hz must be between 0 and the Nyquist frequency "
            f"{nyquist} Hz"
        )
    b, a = butter(order, cutoff_hz / nyquist)
    out = np.array(values, dtype=np.float64, copy=True)
    frames = np.asarray(frames)
    breaks = np.flatnonzero(np.diff(frames) != 1) + 1
    padlen = 3 * max(len(a), len(b))
    for run in np.split(np.arange(len(frames)), breaks):
        if len(run) >= 3:
            out[run] = filtfilt(b, a, out[run], axis=0, padlen=min(padlen, len(run) - 1))
    return out


@dataclass(frozen=True)
class HelicalAxes:
    """Finite helical axes of the motion between consecutive frames.

    Attributes
    ----------
    frames : (S, 2) array of int
        ``(from, to)`` frame of each step (consecutive available frames).
    angle_deg : (S,) array of float
        Rotation about the axis, degrees (``>= 0``).
    axis : (S, 3) array of float
        Unit direction of the axis (NaN where the angle is below ``min_angle_deg``).
    point : (S, 3) array of float
        Point of the axis closest to the origin of the frame the poses are expressed in.
    translation_mm : (S,) array of float
        Translation along the axis, mm (the whole displacement where the axis is undefined).
    """

    frames: np.ndarray
    angle_deg: np.ndarray
    axis: np.ndarray
    point: np.ndarray
    translation_mm: np.ndarray


def helical_axes(
    frames: np.ndarray, tfs: np.ndarray, *, min_angle_deg: float = 0.05
) -> HelicalAxes:
    """Finite helical axis of each step ``tfs[i] -> tfs[i + 1]``.

    The displacement of step ``i`` is ``D = tfs[i + 1] @ inv(tfs[i])`` (both poses in the
    same reference frame, e.g. :attr:`JointKinematics.tf_ref_moving`): a point ``x`` of the
    moving body goes to ``R x + t``. Its screw axis has direction ``n`` (the unit rotation
    vector), passes through ``s`` (the least-norm solution of ``(I - R) s = t - (n . t) n``)
    and carries a translation ``n . t`` along it.

    Parameters
    ----------
    frames : (F,) array of int
        Frame of each pose.
    tfs : (F, 4, 4) array of float
        Poses of the moving body.
    min_angle_deg : float
        Below this rotation the axis is undefined (NaN direction and point).

    Returns
    -------
    HelicalAxes
    """
    frames = np.asarray(frames, dtype=np.int64)
    tfs = np.asarray(tfs, dtype=np.float64)
    steps = max(len(frames) - 1, 0)
    angle = np.zeros(steps)
    axis = np.full((steps, 3), np.nan)
    point = np.full((steps, 3), np.nan)
    slide = np.zeros(steps)
    for i in range(steps):
        d = tfs[i + 1] @ invert_transform(tfs[i])
        rot, t = d[:3, :3], d[:3, 3]
        rv = rotvec_from_rotation(rot)
        theta = float(np.linalg.norm(rv))
        angle[i] = np.degrees(theta)
        if angle[i] < min_angle_deg:
            slide[i] = float(np.linalg.norm(t))
            continue
        n = rv / theta
        axis[i] = n
        slide[i] = float(n @ t)
        s, *_ = np.linalg.lstsq(np.eye(3) - rot, t - slide[i] * n, rcond=1e-10)
        point[i] = s - (s @ n) * n
    return HelicalAxes(
        frames=np.stack([frames[:-1], frames[1:]], axis=1) if steps else np.zeros((0, 2), int),
        angle_deg=angle,
        axis=axis,
        point=point,
        translation_mm=slide,
    )
