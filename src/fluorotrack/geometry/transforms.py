"""Rigid transforms as (..., 4, 4) homogeneous matrices, batched over leading dimensions.

Conventions
-----------
``tf_A_B`` maps points expressed in frame B to frame A: ``p_A = tf_A_B @ [p_B, 1]``. Frames
chain right to left, ``tf_world_anat = compose(tf_world_bone, tf_bone_anat)``. All lengths
are mm; rotation vectors (axis times angle) are in radians, as optimisers use them.

The six pose parameters used by optimisers, ``[tx, ty, tz, rx, ry, rz]``, describe the map
``x -> R (x - c) + c + t`` with ``R = rotation_from_rotvec([rx, ry, rz])`` and a fixed centre
``c`` (typically the bone centroid in world coordinates), so a rotation parameter turns the
bone about ``c`` without moving it and the translation parameters are decoupled from the
rotation (see :func:`params_to_transform`). Rotations use
:class:`scipy.spatial.transform.Rotation` underneath.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry._checks import as_array

__all__ = [
    "apply_transform",
    "compose",
    "invert_transform",
    "make_transform",
    "params_to_transform",
    "rotation_angle_deg",
    "rotation_from_rotvec",
    "rotvec_from_rotation",
    "transform_to_params",
]


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Build homogeneous transforms from rotations and translations.

    Parameters
    ----------
    rotation : (..., 3, 3) array_like
        Rotation matrices.
    translation : (..., 3) array_like
        Translations, mm. Leading dimensions broadcast against those of ``rotation``.

    Returns
    -------
    (..., 4, 4) ndarray
        ``[[R, t], [0, 0, 0, 1]]``.

    Examples
    --------
    >>> make_transform(np.eye(3), [1.0, 2.0, 3.0])[:3, 3]
    array([1., 2., 3.])
    """
    rot = as_array(rotation, "rotation", (3, 3))
    trans = as_array(translation, "translation", (3,))
    lead = np.broadcast_shapes(rot.shape[:-2], trans.shape[:-1])
    tf = np.zeros((*lead, 4, 4))
    tf[..., :3, :3] = rot
    tf[..., :3, 3] = trans
    tf[..., 3, 3] = 1.0
    return tf


def invert_transform(tf: np.ndarray) -> np.ndarray:
    """Invert rigid transforms: ``tf_B_A = invert_transform(tf_A_B)``.

    Parameters
    ----------
    tf : (..., 4, 4) array_like
        Rigid transforms (the rotation block must be orthonormal; it is transposed).

    Returns
    -------
    (..., 4, 4) ndarray
    """
    tf = as_array(tf, "tf", (4, 4))
    rot_t = np.swapaxes(tf[..., :3, :3], -1, -2)
    trans = -np.einsum("...ij,...j->...i", rot_t, tf[..., :3, 3])
    return make_transform(rot_t, trans)


def compose(*tfs: np.ndarray) -> np.ndarray:
    """Chain transforms: ``compose(a, b, c) = a @ b @ c`` (broadcast over leading dims).

    Parameters
    ----------
    *tfs : (..., 4, 4) array_like
        At least one transform; ``compose(tf_world_bone, tf_bone_anat)`` is ``tf_world_anat``.

    Returns
    -------
    (..., 4, 4) ndarray
    """
    if not tfs:
        raise InputError("compose: needs at least one transform")
    out = as_array(tfs[0], "tf", (4, 4))
    for i, tf in enumerate(tfs[1:], start=1):
        out = out @ as_array(tf, f"tf #{i}", (4, 4))
    return np.array(out, dtype=np.float64, copy=True)


def apply_transform(tf: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points with rigid (or affine) transforms.

    Parameters
    ----------
    tf : (4, 4) or (F, 4, 4) array_like
        Transform(s) ``tf_A_B``.
    points : (N, 3) or (3,) array_like
        Points in frame B, mm. A batch ``(F, N, 3)`` pairs with ``tf`` of shape ``(F, 4, 4)``.

    Returns
    -------
    ndarray
        Points in frame A: ``(N, 3)`` for one transform, ``(F, N, 3)`` for ``F`` transforms,
        ``(3,)`` (or ``(F, 3)``) for a single point.
    """
    tf = as_array(tf, "tf", (4, 4))
    pts = as_array(points, "points", (3,), min_ndim=1)
    single = pts.ndim == 1
    if single:
        pts = pts[None, :]
    rot = tf[..., :3, :3]
    out = pts @ np.swapaxes(rot, -1, -2) + tf[..., None, :3, 3]
    return out[..., 0, :] if single else out


def rotation_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices from rotation vectors (axis times angle, radians).

    Parameters
    ----------
    rotvec : (..., 3) array_like

    Returns
    -------
    (..., 3, 3) ndarray
    """
    rv = as_array(rotvec, "rotvec", (3,), min_ndim=1)
    mats = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix()
    return mats.reshape(*rv.shape[:-1], 3, 3)


def _rotation_block(rot: np.ndarray, name: str) -> np.ndarray:
    arr = as_array(rot, name, (None, None))
    if arr.shape[-2:] == (4, 4):
        return arr[..., :3, :3]
    if arr.shape[-2:] != (3, 3):
        raise InputError(f"{name}: expected shape (..., 3, 3) or (..., 4, 4), got {arr.shape}")
    return arr


def rotvec_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """Rotation vectors (radians, angle in [0, pi]) of rotation matrices.

    Parameters
    ----------
    rotation : (..., 3, 3) or (..., 4, 4) array_like
        Rotation matrices, or transforms whose rotation block is used. Slightly
        non-orthonormal input is projected onto the nearest rotation.

    Returns
    -------
    (..., 3) ndarray
    """
    rot = _rotation_block(rotation, "rotation")
    rv = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec()
    return rv.reshape(*rot.shape[:-2], 3)


def rotation_angle_deg(rotation: np.ndarray) -> float | np.ndarray:
    """Angle of rotation matrices in degrees, in [0, 180].

    Computed through the quaternion (accurate for small angles, unlike
    ``arccos((trace - 1) / 2)``). Use ``rotation_angle_deg(R_a.T @ R_b)`` for the angle
    between two orientations.

    Parameters
    ----------
    rotation : (..., 3, 3) or (..., 4, 4) array_like
        Rotations, or transforms whose rotation block is used.

    Returns
    -------
    float or ndarray
        A float for a single matrix, else an array of the leading shape.
    """
    rot = _rotation_block(rotation, "rotation")
    angle = Rotation.from_matrix(rot.reshape(-1, 3, 3)).magnitude()
    angle = np.degrees(angle).reshape(rot.shape[:-2])
    return float(angle) if angle.ndim == 0 else angle


def params_to_transform(params: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Build transforms from six optimiser parameters about a fixed centre.

    Parameters
    ----------
    params : (..., 6) array_like
        ``[tx, ty, tz, rx, ry, rz]``: translation of the centre (mm) and a rotation vector
        (radians) of a rotation about the centre.
    centre : (3,) array_like
        The centre of rotation ``c``, mm, in the frame the transform maps into.

    Returns
    -------
    (..., 4, 4) ndarray
        The transform ``x -> R (x - c) + c + t``. ``params = 0`` gives the identity.

    Notes
    -----
    To perturb a pose ``tf_world_bone`` about the bone centroid ``c_world``, use
    ``compose(params_to_transform(p, c_world), tf_world_bone)``.
    """
    prm = as_array(params, "params", (6,), min_ndim=1)
    c = as_array(centre, "centre", (3,), max_ndim=1)
    rot = rotation_from_rotvec(prm[..., 3:])
    trans = prm[..., :3] + c - rot @ c
    return make_transform(rot, trans)


def transform_to_params(tf: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Six parameters of rigid transforms about a centre (inverse of :func:`params_to_transform`).

    Parameters
    ----------
    tf : (..., 4, 4) array_like
        Rigid transforms.
    centre : (3,) array_like
        The centre of rotation, mm.

    Returns
    -------
    (..., 6) ndarray
        ``[tx, ty, tz, rx, ry, rz]``, rotation vectors with angle in [0, pi].
    """
    tf = as_array(tf, "tf", (4, 4))
    c = as_array(centre, "centre", (3,), max_ndim=1)
    rv = rotvec_from_rotation(tf[..., :3, :3])
    trans = tf[..., :3, 3] - c + tf[..., :3, :3] @ c
    return np.concatenate([trans, rv], axis=-1)


def rotation_problem(rot: np.ndarray, *,
                     tolerance: float | None = None) -> str | None:
    """Return why a 3x3 matrix is not a proper rotation, or None when it is one.

    Parameters
    ----------
    rot : (3, 3) array
    tolerance : float, optional
        Largest ``max |R^T R - I|`` (default
        :data:`~fluorotrack.geometry.tolerances.ROTATION_TOLERANCE`).

    Returns
    -------
    str or None
        ``"not orthonormal"`` or ``"a reflection"`` (``det R <= 0``), else None.
    """
    from fluorotrack.geometry.tolerances import ROTATION_TOLERANCE

    tol = ROTATION_TOLERANCE if tolerance is None else tolerance
    rot = np.asarray(rot, dtype=np.float64)
    if np.max(np.abs(rot.T @ rot - np.eye(3))) > tol:
        return "not orthonormal"
    if np.linalg.det(rot) <= 0:
        return "a reflection"
    return None


def rigidity_problem(tf: np.ndarray) -> str | None:
    """Return why a 4x4 matrix is not a rigid transform, or None: the one check of the package.

    The last row must be ``[0, 0, 0, 1]`` within
    :data:`~fluorotrack.geometry.tolerances.LAST_ROW_TOLERANCE` and the rotation block pass
    :func:`rotation_problem`.

    Returns
    -------
    str or None
        ``"last row is not [0, 0, 0, 1]"``, the rotation's problem, or None.
    """
    from fluorotrack.geometry.tolerances import LAST_ROW_TOLERANCE

    tf = np.asarray(tf, dtype=np.float64)
    if np.max(np.abs(tf[3] - [0.0, 0.0, 0.0, 1.0])) > LAST_ROW_TOLERANCE:
        return "last row is not [0, 0, 0, 1]"
    return rotation_problem(tf[:3, :3])

