"""Linear trapezoidal correction: the homography that undoes a tilted flat detector.

A flat panel whose normal is not parallel to the X-ray axis (the central ray, from the
source through the panel's centre) images a square as a trapezoid. The camera is still an
exact pinhole camera, so the DLT's ``P`` of the raw images already absorbs the tilt: the
intrinsics ``K`` of ``P = K [R | t]`` then have their principal point away from the image
centre (the foot of the perpendicular from the source onto the tilted panel).

The correction estimated here maps the raw image to the image that an *untilted* panel
would record: a panel normal to the central ray, through the raw panel's centre, with the
same pixel pitch. That is a rotation of the image plane about the source,

    H = K' Q^T K^-1,

with ``Q`` the smallest rotation taking the camera's principal axis to the central ray
``d = K^-1 [c_u, c_v, 1]`` (``c`` the image centre) and
``K' = [[f', 0, c_u], [0, f', c_v], [0, 0, 1]]``, ``f' = sqrt(f_x f_y) |d|`` (the
source-to-panel-centre distance in pixels). ``H`` fixes the image centre and has unit scale
there; the corrected camera is ``H P``, square-pixelled with its principal point at the
image centre. The tilt angle is the angle between principal axis and central ray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fluorotrack.geometry.camera import decompose_projection, normalize_projection
from fluorotrack.geometry.transforms import rotation_from_rotvec

__all__ = ["TrapezoidCorrection", "trapezoid_correction"]


@dataclass(frozen=True, eq=False)
class TrapezoidCorrection:
    """Result of :func:`trapezoid_correction`.

    Parameters
    ----------
    homography : (3, 3) ndarray
        Raw pixel (u, v) -> corrected pixel, ``H[2, 2] = 1`` (the trial's ``trapezoid``).
    projection : (3, 4) ndarray
        ``P`` of the corrected images, ``||P[2, :3]|| = 1``.
    tilt_deg : float
        Angle between the detector normal and the central ray, degrees.
    """

    homography: np.ndarray
    projection: np.ndarray
    tilt_deg: float


def trapezoid_correction(P: np.ndarray, width: int, height: int) -> TrapezoidCorrection:
    """Return the homography to an untilted detector, and the corrected camera.

    Parameters
    ----------
    P : (3, 4) array_like
        Projection matrix of the raw images (world mm -> raw pixels).
    width, height : int
        Image size, pixels.

    Returns
    -------
    TrapezoidCorrection

    Examples
    --------
    >>> import numpy as np
    >>> K = np.array([[4000.0, 0, 500], [0, 4000, 400], [0, 0, 1]])
    >>> P = K @ np.hstack([np.eye(3), [[0], [0], [1000.0]]])
    >>> c = trapezoid_correction(P, 1001, 801)
    >>> round(c.tilt_deg, 6), np.allclose(c.homography, np.eye(3))
    (0.0, True)
    """
    K, _, _ = decompose_projection(P)
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0, 1.0])
    d = np.linalg.solve(K, centre)
    d_unit = d / np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    tilt = math.acos(float(np.clip(d_unit @ z, -1.0, 1.0)))
    axis = np.cross(z, d_unit)
    norm = np.linalg.norm(axis)
    Q = np.eye(3) if norm < 1e-15 else rotation_from_rotvec(axis / norm * tilt)
    focal = math.sqrt(K[0, 0] * K[1, 1]) * float(np.linalg.norm(d))
    K_new = np.array([[focal, 0.0, centre[0]], [0.0, focal, centre[1]], [0.0, 0.0, 1.0]])
    H = K_new @ Q.T @ np.linalg.inv(K)
    H /= H[2, 2]
    P_new = normalize_projection(H @ np.asarray(P, dtype=np.float64))
    if P_new[2, :3] @ np.asarray(P, dtype=np.float64)[2, :3] < 0:
        P_new = -P_new
    return TrapezoidCorrection(homography=H, projection=P_new, tilt_deg=math.degrees(tilt))
