"""Intrinsic Euler angles of the 12 rotation sequences; the paper's default is y-x-z.

Definition
----------
For an intrinsic sequence ``"abc"`` and angles ``(alpha, beta, gamma)`` the rotation is

    R = R_a(alpha) @ R_b(beta) @ R_c(gamma)

i.e. rotate by ``alpha`` about axis ``a``, then by ``beta`` about the *new* (moving) axis
``b``, then by ``gamma`` about the newest axis ``c``. This is scipy's upper-case
(intrinsic) convention: ``Rotation.from_euler("YXZ", ...)`` for ``"yxz"``. Sequence names
in fluorotrack are lower case and always intrinsic (scipy's lower case means extrinsic;
upper-case names are accepted here and mean the same intrinsic sequence).

For the paper's y-x-z sequence (Ito et al. 2015) applied to a bone's anatomical frame
(x anteroposterior, y mediolateral, z dorsoplantar) the three angles are

- ``phi`` about y: plantarflexion / dorsiflexion,
- ``theta`` about x: inversion / eversion,
- ``psi`` about z: adduction / abduction,

returned in sequence order ``(phi, theta, psi)``. For a joint, apply it to the relative
rotation ``R_prox.T @ R_dist`` of the two anatomical frames.

Ranges and gimbal lock
----------------------
Tait-Bryan sequences (three different axes): first and third angles in (-180, 180], the
middle one in [-90, 90]. Proper Euler sequences (first axis = third axis): the middle angle
in [0, 180]. At gimbal lock (middle angle +-90 degrees for Tait-Bryan, 0 or 180 for proper
Euler) only the sum or difference of the first and third angles is defined; the third angle
is then set to zero and the first carries the whole rotation, silently (no warning). The
lock is declared when the middle angle is within about 1e-7 rad of the singular value
(scipy's threshold); the returned angles then reproduce the rotation to about 1e-7 rad
(matrix entries to ~1e-7), and to machine precision everywhere else.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry._checks import as_array

__all__ = ["PAPER_SEQUENCE", "SEQUENCES", "euler_from_matrix", "matrix_from_euler"]

SEQUENCES: tuple[str, ...] = (
    "xyz",
    "xzy",
    "yxz",
    "yzx",
    "zxy",
    "zyx",
    "xyx",
    "xzx",
    "yxy",
    "yzy",
    "zxz",
    "zyz",
)
"""The 12 intrinsic sequences: six Tait-Bryan, then six proper Euler."""

PAPER_SEQUENCE = "yxz"
"""Ito et al. 2015: phi about y, theta about x, psi about z."""


def _scipy_seq(seq: str) -> str:
    if not isinstance(seq, str) or seq.lower() not in SEQUENCES:
        raise InputError(
            f"Euler sequence: {seq!r} is not one of the intrinsic sequences {', '.join(SEQUENCES)}"
        )
    return seq.upper()


def matrix_from_euler(
    angles: np.ndarray, seq: str = PAPER_SEQUENCE, degrees: bool = True
) -> np.ndarray:
    """Rotation matrices from intrinsic Euler angles.

    Parameters
    ----------
    angles : (..., 3) array_like
        Angles in sequence order; for ``"yxz"`` that is ``(phi, theta, psi)``.
    seq : str
        One of :data:`SEQUENCES` (intrinsic).
    degrees : bool
        Angles in degrees (default) or radians.

    Returns
    -------
    (..., 3, 3) ndarray
        ``R_a(angles[0]) @ R_b(angles[1]) @ R_c(angles[2])`` for ``seq = "abc"``.

    Examples
    --------
    >>> R = matrix_from_euler([30.0, 0.0, 0.0])  # 30 degrees about y
    >>> np.round(R[0], 3)
    array([0.866, 0.   , 0.5  ])
    """
    name = _scipy_seq(seq)
    ang = as_array(angles, "angles", (3,), min_ndim=1)
    mats = Rotation.from_euler(name, ang.reshape(-1, 3), degrees=degrees).as_matrix()
    return mats.reshape(*ang.shape[:-1], 3, 3)


def euler_from_matrix(
    rotation: np.ndarray, seq: str = PAPER_SEQUENCE, degrees: bool = True
) -> np.ndarray:
    """Intrinsic Euler angles of rotation matrices.

    Parameters
    ----------
    rotation : (..., 3, 3) or (..., 4, 4) array_like
        Rotation matrices, or transforms whose rotation block is used. Slightly
        non-orthonormal input is projected onto the nearest rotation.
    seq : str
        One of :data:`SEQUENCES` (intrinsic); default the paper's ``"yxz"``.
    degrees : bool
        Return degrees (default) or radians.

    Returns
    -------
    (..., 3) ndarray
        Angles in sequence order (for ``"yxz"``: ``phi`` about y, ``theta`` about x, ``psi``
        about z). Ranges and the gimbal-lock rule are in the module docstring: at gimbal
        lock the third angle is zero.
    """
    name = _scipy_seq(seq)
    rot = as_array(rotation, "rotation", (None, None))
    if rot.shape[-2:] == (4, 4):
        rot = rot[..., :3, :3]
    elif rot.shape[-2:] != (3, 3):
        raise InputError(f"rotation: expected shape (..., 3, 3) or (..., 4, 4), got {rot.shape}")
    with warnings.catch_warnings():
        # Gimbal lock is documented above (third angle set to zero); scipy's warning is not
        # actionable for a caller that asked for angles of a valid rotation.
        warnings.filterwarnings("ignore", message=re.escape("Gimbal lock detected"))
        ang = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_euler(name, degrees=degrees)
    return ang.reshape(*rot.shape[:-2], 3)
