"""Rigid motions of an articulated chain of bones, with physically possible truth.

A motion gives, per frame, one world motion ``M`` per bone; the bone's pose is
``tf_world_bone = M @ tf_world_rest`` (``tf_world_rest`` = the CT-to-world shift, so ``M``
acts in world coordinates). The bones form a chain in the order given (e.g. T11, T12,
L1, L2); the last bone is the root: it follows the global motion ``G`` alone, and each
bone above follows its lower neighbour plus a small rotation ``J`` about the joint centre
between them (the midpoint of the two centroids at rest) and a constant distraction of
``joint_gap_mm`` along the line of the centroids, so that the joints open and close without
crushing the discs: ``M_root = G``, ``M_k = M_{k+1} @ J_k``.

Kinds:

* ``static``: independent poses (the paper's 5 positions): a global placement of up to
  ``static_mm`` / ``static_deg`` per axis about the isocentre, plus joint angles up to
  ``joint_deg``.
* ``dynamic``: a smooth trajectory: a global sinusoidal sway (one period over the trial) and
  a flexion-extension of every joint, with smaller lateral bending and axial rotation.
* ``fast``: a random walk whose steps are ``fast_mm`` translation and ``fast_deg``
  rotation per frame (several times a registration's capture range), pulled back towards
  the isocentre so the bones stay in the field.

:func:`make_motion` then checks every frame with the meshes and shrinks the joint angles of
a frame (halving, up to 6 times, then none) until no pair of bones interpenetrates by more
than ``max_penetration_mm`` (or than the rest pose does, if that is more). A ``dynamic``
trajectory uses one factor for all its frames (the smallest needed), so it stays smooth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import rotation_from_rotvec, rotvec_from_rotation

MOTION_KINDS = ("static", "dynamic", "fast")


@dataclass(frozen=True)
class MotionSettings:
    """Amplitudes of the motions (mm, degrees).

    Parameters
    ----------
    static_mm, static_deg : float
        Largest global offset per axis in ``static`` poses.
    joint_deg : float
        Largest joint angle (flexion; lateral bending and axial rotation use half).
    joint_gap_mm : float
        Distraction of every joint (the upper bone moved away from the lower one along the
        line of their centroids), constant over the trial: the CT's neighbouring vertebrae
        touch (facets, smoothed label boundaries), so without it any rotation would make
        them interpenetrate.
    dynamic_mm, dynamic_deg : float
        Global sway amplitude of ``dynamic``.
    fast_mm, fast_deg : tuple of float
        Range of the per-frame step of ``fast``.
    max_penetration_mm : float
        Largest interpenetration accepted between two bones.
    """

    static_mm: float = 10.0
    static_deg: float = 10.0
    joint_deg: float = 3.0
    joint_gap_mm: float = 1.5
    dynamic_mm: float = 8.0
    dynamic_deg: float = 6.0
    fast_mm: tuple[float, float] = (6.0, 10.0)
    fast_deg: tuple[float, float] = (5.0, 8.0)
    max_penetration_mm: float = 0.3


def _rigid(rotvec: np.ndarray, translation: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """X -> R (x - c) + c + t."""
    tf = np.eye(4)
    r = rotation_from_rotvec(np.asarray(rotvec, dtype=np.float64))
    tf[:3, :3] = r
    tf[:3, 3] = centre - r @ centre + translation
    return tf


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _global_and_joints(
    kind: str, n_frames: int, n_joints: int, settings: MotionSettings, rng: np.random.Generator
) -> tuple[list[np.ndarray], np.ndarray]:
    """Return per-frame global (rotvec deg, translation mm) pairs and joint angles (deg)."""
    joint_scale = settings.joint_deg * np.array([1.0, 0.5, 0.5])  # flexion, lateral, axial
    globals_: list[np.ndarray] = []
    if kind == "static":
        joints = rng.uniform(-1, 1, size=(n_frames, n_joints, 3)) * joint_scale
        for _ in range(n_frames):
            rv = rng.uniform(-1, 1, 3) * settings.static_deg
            tr = rng.uniform(-1, 1, 3) * settings.static_mm
            globals_.append(np.concatenate([rv, tr]))
    elif kind == "dynamic":
        s = np.linspace(0.0, 2 * np.pi, n_frames)
        phase = rng.uniform(0, 2 * np.pi, size=6)
        amp = np.array([settings.dynamic_deg] * 3 + [settings.dynamic_mm] * 3)
        amp = amp * np.array([1.0, 0.6, 0.8, 1.0, 0.6, 0.8])
        for t in s:
            globals_.append(amp * np.sin(t + phase))
        jphase = rng.uniform(0, 2 * np.pi, size=(n_joints, 3))
        joints = joint_scale * np.sin(s[:, None, None] * np.array([1.0, 1.0, 2.0]) + jphase)
    elif kind == "fast":
        joints = rng.uniform(-1, 1, size=(n_frames, n_joints, 3)) * joint_scale
        rv = np.zeros(3)
        tr = np.zeros(3)
        for f in range(n_frames):
            if f > 0:
                step_mm = rng.uniform(*settings.fast_mm)
                step_deg = rng.uniform(*settings.fast_deg)
                d = _random_unit(rng)
                if np.linalg.norm(tr) > 15.0:  # pull back towards the isocentre
                    d = -tr / np.linalg.norm(tr) + 0.5 * d
                    d /= np.linalg.norm(d)
                tr = tr + step_mm * d
                a = _random_unit(rng)
                if np.linalg.norm(rv) > 12.0:
                    a = -rv / np.linalg.norm(rv) + 0.5 * a
                    a /= np.linalg.norm(a)
                # compose the rotation step (world frame) with the current rotation
                r_new = rotation_from_rotvec(np.deg2rad(step_deg) * a) @ rotation_from_rotvec(
                    np.deg2rad(rv)
                )
                rv = np.rad2deg(rotvec_from_rotation(r_new))
            globals_.append(np.concatenate([rv, tr]))
    else:
        raise InputError(f"motion: expected one of {', '.join(MOTION_KINDS)}, got {kind!r}")
    return globals_, joints


def chain_motions(
    centroids: np.ndarray,
    global_params: np.ndarray,
    joint_angles_deg: np.ndarray,
    *,
    joint_axes: np.ndarray | None = None,
    joint_gap_mm: float = 0.0,
) -> np.ndarray:
    """World motions of a chain of bones for one frame.

    Parameters
    ----------
    centroids : (B, 3) array
        Rest centroids (world mm), top to bottom; the last bone is the root.
    global_params : (6,) array
        Global rotation vector (degrees) about the world origin and translation (mm).
    joint_angles_deg : (B - 1, 3) array
        Angles of joint k (between bones k and k + 1) about the joint axes.
    joint_axes : (3, 3) array, optional
        Rows: flexion, lateral bending and axial axes (default world x, y, z).
    joint_gap_mm : float
        Distraction of each joint along the line from the lower to the upper centroid.

    Returns
    -------
    (B, 4, 4) array
        ``M`` per bone.
    """
    axes = np.eye(3) if joint_axes is None else np.asarray(joint_axes, dtype=np.float64)
    n = len(centroids)
    g = _rigid(np.deg2rad(global_params[:3]), global_params[3:], np.zeros(3))
    out = np.empty((n, 4, 4))
    out[n - 1] = g
    for k in range(n - 2, -1, -1):
        centre = 0.5 * (centroids[k] + centroids[k + 1])
        rv = np.deg2rad(joint_angles_deg[k]) @ axes
        axis = centroids[k] - centroids[k + 1]
        gap = joint_gap_mm * axis / max(np.linalg.norm(axis), 1e-12)
        out[k] = out[k + 1] @ _rigid(rv, gap, centre)
    return out


def make_motion(
    kind: str,
    n_frames: int,
    centroids: np.ndarray,
    *,
    seed: int,
    settings: MotionSettings | None = None,
    penetration: Callable[[np.ndarray], float] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Generate per-frame world motions of a chain of bones.

    Parameters
    ----------
    kind : {"static", "dynamic", "fast"}
    n_frames : int
    centroids : (B, 3) array
        Rest centroids in world mm, top to bottom.
    seed : int
    settings : MotionSettings, optional
    penetration : callable, optional
        ``penetration(motions (B, 4, 4)) -> mm``, the deepest interpenetration of any
        pair; joint angles are shrunk until it is within ``max_penetration_mm``.

    Returns
    -------
    motions : (F, B, 4, 4) array
        World motion of each bone per frame.
    depths : (F,) array
        Interpenetration per frame, mm (0 without a ``penetration`` function).
    info : dict
        ``joint_scale`` per frame (1 = as drawn) and the rest-pose penetration.
    """
    if n_frames < 1:
        raise InputError(f"frames: need at least 1, got {n_frames}")
    settings = settings or MotionSettings()
    centroids = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    n_bones = len(centroids)
    globals_, joints = _global_and_joints(kind, n_frames, max(n_bones - 1, 0), settings, rng)
    motions = np.empty((n_frames, n_bones, 4, 4))
    depths = np.zeros(n_frames)
    scales = np.ones(n_frames)
    rest = 0.0
    if penetration is not None and n_bones > 1:
        rest = float(penetration(np.tile(np.eye(4), (n_bones, 1, 1))))
    limit = max(settings.max_penetration_mm, rest)

    def frame(f: int, scale: float) -> tuple[np.ndarray, float]:
        m = chain_motions(centroids, globals_[f], joints[f] * scale,
                          joint_gap_mm=settings.joint_gap_mm)
        if penetration is None or n_bones < 2:
            return m, 0.0
        return m, float(penetration(m))

    for f in range(n_frames):
        scale = 1.0
        for attempt in range(8):
            m, depth = frame(f, scale)
            if depth <= limit or scale == 0.0:
                break
            scale = 0.0 if attempt >= 6 else scale * 0.5
        motions[f], depths[f], scales[f] = m, depth, scale
    if kind == "dynamic" and np.ptp(scales) > 0:
        # one factor for the whole trajectory, so that it stays smooth
        scale = float(scales.min())
        for _ in range(8):
            results = [frame(f, scale) for f in range(n_frames)]
            if all(d <= limit for _, d in results) or scale == 0.0:
                break
            scale = scale * 0.5 if scale > 1 / 64 else 0.0
        for f, (m, d) in enumerate(results):
            motions[f], depths[f], scales[f] = m, d, scale
    return motions, depths, {"joint_scale": scales.tolist(), "rest_penetration_mm": rest}


def perturb_pose(
    tf_world_bone: np.ndarray,
    centre_model: np.ndarray,
    error_mm: float,
    error_deg: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Return a pose moved by exactly ``error_mm`` and rotated by ``error_deg`` about its centroid.

    Parameters
    ----------
    tf_world_bone : (4, 4) array
    centre_model : (3,) array
        Bone centroid in model coordinates (the rotation centre).
    error_mm, error_deg : float
        Size of the translation and rotation error (random directions).
    rng : numpy.random.Generator

    Returns
    -------
    (4, 4) array
    """
    c_world = tf_world_bone[:3, :3] @ centre_model + tf_world_bone[:3, 3]
    err = _rigid(np.deg2rad(error_deg) * _random_unit(rng), error_mm * _random_unit(rng), c_world)
    return err @ tf_world_bone
