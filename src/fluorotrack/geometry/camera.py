"""Pinhole cameras for X-ray views: P, the 11-parameter DLT, K R t, calibration from points.

An X-ray view is modelled as an ideal perspective projection of a point source onto a flat
detector. The 3x4 projection matrix ``P`` maps world mm to pixels:

    [u w, v w, w]^T = P [X, Y, Z, 1]^T,   u = column (right), v = row (down),

with (0, 0) the centre of the top-left pixel. ``P`` is defined up to a non-zero scale.

Sign rule
---------
fluorotrack keeps the sign of ``P`` such that points in front of the source (the imaged
side, between source and detector) have ``w > 0``. :func:`estimate_projection` and
:func:`refine_projection` return ``P`` with that sign (fixed by the calibration points,
which were imaged) and with ``||P[2, :3]|| = 1``, so that ``w`` is the depth of a point
along the principal axis in mm. :func:`normalize_projection` applies the same rule.

DLT
---
The 11 DLT coefficients ``L1..L11`` are ``P / P[2, 3]`` read row-major without the last
entry: ``u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)`` and similarly ``v``
with ``L5..L8``. Dividing by ``P[2, 3] = w(origin)`` keeps the sign rule exactly when the
world origin lies in front of the source (true for the usual isocentre origin); otherwise
the DLT form has ``w < 0`` for imaged points (pixels are unaffected). A camera whose
principal plane passes through the world origin (``P[2, 3] = 0``) has no DLT form.

K, R, t
-------
``P ∝ K [R | t]`` with ``K`` upper triangular, positive diagonal, ``K[2, 2] = 1`` (``K[0, 0]``
and ``K[1, 1]`` are the source-to-detector distance in pixels, ``K[:2, 2]`` the principal
point, ``K[0, 1]`` the skew), ``R`` in SO(3) and ``x_cam = R X + t``: camera x along +u,
y along +v, z along the principal axis towards the detector. The source position is
``C = -R^T t``. For a non-mirrored image (``det P[:, :3] > 0`` under the sign rule) imaged
points have ``z_cam > 0``. A mirrored image (viewed from behind the detector) cannot be
written with a positive-diagonal ``K`` and a proper ``R`` while keeping ``z_cam > 0``:
:func:`decompose_projection` then still returns a positive-diagonal ``K`` and ``R`` in
SO(3) (a decomposition of ``-P``) and imaged points have ``z_cam < 0``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import least_squares

from fluorotrack.errors import CalibrationError, InputError
from fluorotrack.geometry._checks import as_array

__all__ = [
    "Camera",
    "camera_centre",
    "decompose_projection",
    "dlt_from_projection",
    "estimate_projection",
    "normalize_projection",
    "project_points",
    "projection_from_dlt",
    "projection_from_krt",
    "refine_projection",
    "reprojection_errors",
]

_MIN_POINTS = 6
_COPLANAR_RATIO = 1e-3
"""Smallest allowed ratio of the third to the first singular value of the centred points."""
_DEGENERATE_RATIO = 1e-8
"""Smallest allowed ratio of the second-smallest to the largest singular value of the
normalised DLT system (below it the solution is not unique)."""


def _as_projection(P: np.ndarray, name: str = "P") -> np.ndarray:
    arr = as_array(P, name, (3, 4), max_ndim=2)
    if np.linalg.matrix_rank(arr[:, :3]) < 3:
        raise InputError(f"{name}: P[:, :3] is singular (not a finite projective camera)")
    return arr


def project_points(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Project world points to pixels.

    Parameters
    ----------
    P : (3, 4) array_like
        Projection matrix, world mm to pixels.
    points : (N, 3) array_like
        World points, mm (any leading shape ``(..., 3)`` is accepted).

    Returns
    -------
    (N, 2) ndarray
        ``(u, v)`` pixels. A point on the source's principal plane (``w = 0``) gives NaN.
        Points behind the source project like their mirror image through the source; test
        ``w > 0`` (see the module's sign rule) where that matters.
    """
    P = as_array(P, "P", (3, 4), max_ndim=2)
    pts = as_array(points, "points", (3,), min_ndim=1)
    h = pts @ P[:, :3].T + P[:, 3]
    w = h[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[..., :2] / w
    uv[np.broadcast_to(w == 0, uv.shape)] = np.nan
    return uv


def normalize_projection(P: np.ndarray, points_in_front: np.ndarray | None = None) -> np.ndarray:
    """Scale ``P`` so that ``||P[2, :3]|| = 1`` and imaged points have ``w > 0``.

    Parameters
    ----------
    P : (3, 4) array_like
    points_in_front : (N, 3) array_like, optional
        Points known to be imaged (e.g. calibration beads). The sign is chosen so that most
        of them have ``w > 0``. Without them the sign of ``P`` is kept.

    Returns
    -------
    (3, 4) ndarray
        Then ``w`` of a point is its depth along the principal axis in mm.
    """
    P = _as_projection(P)
    out = P / np.linalg.norm(P[2, :3])
    if points_in_front is not None:
        pts = as_array(points_in_front, "points_in_front", (None, 3), max_ndim=2)
        w = pts @ out[2, :3] + out[2, 3]
        if np.count_nonzero(w < 0) > np.count_nonzero(w > 0):
            out = -out
    return out


def dlt_from_projection(P: np.ndarray) -> np.ndarray:
    """Return the 11 DLT coefficients of a projection matrix.

    Parameters
    ----------
    P : (3, 4) array_like

    Returns
    -------
    (11,) ndarray
        ``(P / P[2, 3]).ravel()[:11]`` (see the module docstring for the sign).

    Raises
    ------
    InputError
        If ``P[2, 3]`` is zero relative to ``P`` (world origin on the principal plane).
    """
    P = _as_projection(P)
    scale = np.linalg.norm(P[2, :3])
    if abs(P[2, 3]) <= 1e-12 * max(scale, 1e-300):
        raise InputError(
            "P: the world origin lies on the camera's principal plane (P[2, 3] = 0); "
            "no 11-parameter DLT exists"
        )
    return (P / P[2, 3]).ravel()[:11].copy()


def projection_from_dlt(L: np.ndarray) -> np.ndarray:
    """Projection matrix of 11 DLT coefficients, with ``P[2, 3] = 1``.

    Parameters
    ----------
    L : (11,) array_like
        ``L1..L11`` (see the module docstring).

    Returns
    -------
    (3, 4) ndarray
    """
    coeffs = as_array(L, "DLT coefficients", (11,), max_ndim=1)
    return np.append(coeffs, 1.0).reshape(3, 4)


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RQ decomposition of ``P`` into intrinsics and pose: ``P ∝ K [R | t]``.

    Parameters
    ----------
    P : (3, 4) array_like

    Returns
    -------
    K : (3, 3) ndarray
        Upper triangular, positive diagonal, ``K[2, 2] = 1``; pixels.
    R : (3, 3) ndarray
        Rotation world -> camera, ``det R = +1``.
    t : (3,) ndarray
        Translation, mm: ``x_cam = R X + t``.

    Notes
    -----
    The overall sign of ``P`` is chosen so that ``det P[:, :3] > 0`` (see the module
    docstring for mirrored images).
    """
    P = _as_projection(P)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    k_raw, r_raw = scipy.linalg.rq(P[:, :3])
    signs = np.sign(np.diag(k_raw))
    signs[signs == 0] = 1.0
    k_raw = k_raw * signs[None, :]
    rot = signs[:, None] * r_raw
    scale = k_raw[2, 2]
    K = k_raw / scale
    t = np.linalg.solve(K, P[:, 3] / scale)
    if np.linalg.det(rot) < 0:  # only for a numerically singular P[:, :3]
        raise InputError("P: cannot be decomposed into K [R | t] (P[:, :3] is degenerate)")
    return K, rot, t


def projection_from_krt(K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Projection matrix ``K [R | t]``.

    Parameters
    ----------
    K : (3, 3) array_like
        Intrinsics, pixels.
    R : (3, 3) array_like
        Rotation world -> camera.
    t : (3,) array_like
        Translation, mm (``x_cam = R X + t``).

    Returns
    -------
    (3, 4) ndarray
        Imaged points (``z_cam > 0``) have ``w = K[2, 2] z_cam > 0`` when ``K[2, 2] > 0``.
    """
    K = as_array(K, "K", (3, 3), max_ndim=2)
    R = as_array(R, "R", (3, 3), max_ndim=2)
    t = as_array(t, "t", (3,), max_ndim=1)
    return K @ np.column_stack([R, t])


def camera_centre(P: np.ndarray) -> np.ndarray:
    """World position of the camera centre (the X-ray source), mm: ``P [C, 1] = 0``.

    Parameters
    ----------
    P : (3, 4) array_like

    Returns
    -------
    (3,) ndarray
    """
    P = _as_projection(P)
    return -np.linalg.solve(P[:, :3], P[:, 3])


def _normalizer(points: np.ndarray) -> np.ndarray:
    """Hartley similarity: centroid to the origin, mean distance sqrt(dim)."""
    dim = points.shape[1]
    centroid = points.mean(axis=0)
    mean_dist = np.linalg.norm(points - centroid, axis=1).mean()
    s = np.sqrt(dim) / mean_dist if mean_dist > 0 else 1.0
    T = np.eye(dim + 1)
    T[:dim, :dim] *= s
    T[:dim, dim] = -s * centroid
    return T


def _check_correspondences(points_world: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, ...]:
    pts = as_array(points_world, "points_world", (None, 3), max_ndim=2)
    pix = as_array(uv, "uv", (None, 2), max_ndim=2)
    if pts.shape[0] != pix.shape[0]:
        raise InputError(
            f"points_world and uv: {pts.shape[0]} 3D points but {pix.shape[0]} image points"
        )
    n = pts.shape[0]
    if n < _MIN_POINTS:
        raise CalibrationError(
            f"camera calibration: {n} point correspondences, at least {_MIN_POINTS} "
            "non-coplanar points are needed"
        )
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] == 0 or sv[2] < _COPLANAR_RATIO * sv[0]:
        kind = "collinear or coincident" if sv[1] < _COPLANAR_RATIO * sv[0] else "coplanar"
        raise CalibrationError(
            f"camera calibration: the {n} 3D points are {kind} (thickness ratio "
            f"{sv[2] / sv[0] if sv[0] > 0 else 0.0:.1e}); a DLT needs points spread in 3D, "
            "e.g. several placements of a planar object"
        )
    sv2 = np.linalg.svd(pix - pix.mean(axis=0), compute_uv=False)
    if sv2[0] == 0 or sv2[1] < 1e-6 * sv2[0]:
        raise CalibrationError(
            f"camera calibration: the {n} image points are collinear or coincident"
        )
    return pts, pix


def _residual_normalised(p11: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    P = np.append(p11, 1.0).reshape(3, 4)
    h = X @ P.T
    return (h[:, :2] / h[:, 2:3] - x).ravel()


def _jacobian_normalised(p11: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    P = np.append(p11, 1.0).reshape(3, 4)
    h = X @ P.T
    w = h[:, 2:3]
    uv = h[:, :2] / w
    n = X.shape[0]
    J = np.zeros((n, 2, 12))
    J[:, 0, 0:4] = X / w
    J[:, 1, 4:8] = X / w
    J[:, 0, 8:12] = -uv[:, 0:1] * X / w
    J[:, 1, 8:12] = -uv[:, 1:2] * X / w
    return J.reshape(2 * n, 12)[:, :11]


def _refine_normalised(Pn: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """LM refinement of a projection in normalised coordinates, gauge ``Pn[2, 3] = 1``."""
    if abs(Pn[2, 3]) < 1e-9 * np.linalg.norm(Pn):
        # w of the points' centroid is zero: the points straddle the source's principal
        # plane, which imaged points cannot do.
        raise CalibrationError(
            "camera calibration: the points lie on both sides of the X-ray source "
            "(their centroid is on the source plane); check the correspondences"
        )
    p0 = (Pn / Pn[2, 3]).ravel()[:11]
    sol = least_squares(
        _residual_normalised,
        p0,
        jac=_jacobian_normalised,
        args=(X, x),
        method="lm",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=200,
    )
    return np.append(sol.x, 1.0).reshape(3, 4)


def _normalised_data(pts: np.ndarray, pix: np.ndarray) -> tuple[np.ndarray, ...]:
    T3 = _normalizer(pts)
    T2 = _normalizer(pix)
    X = np.column_stack([pts, np.ones(len(pts))]) @ T3.T
    x = (np.column_stack([pix, np.ones(len(pix))]) @ T2.T)[:, :2]
    return T3, T2, X, x


def estimate_projection(
    points_world: np.ndarray, uv: np.ndarray, *, refine: bool = True
) -> np.ndarray:
    """Estimate ``P`` from 3D-2D correspondences (normalised DLT, then Levenberg-Marquardt).

    Parameters
    ----------
    points_world : (N, 3) array_like
        Known world positions (e.g. calibration beads), mm; at least 6, not coplanar.
    uv : (N, 2) array_like
        Their measured pixel positions.
    refine : bool
        Refine the linear solution by minimising the reprojection error (pixels) with
        :func:`scipy.optimize.least_squares` (``method="lm"``).

    Returns
    -------
    (3, 4) ndarray
        ``P`` under the module's sign rule, ``||P[2, :3]|| = 1``.

    Raises
    ------
    CalibrationError
        Fewer than 6 points, coplanar / collinear 3D points, collinear image points, or a
        linear system without a unique solution.

    References
    ----------
    Hartley R, Zisserman A. Multiple View Geometry in Computer Vision, 2nd ed., 2004,
    algorithm 7.1 (the Gold Standard algorithm).
    """
    pts, pix = _check_correspondences(points_world, uv)
    T3, T2, X, x = _normalised_data(pts, pix)
    n = len(pts)
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = X
    A[0::2, 8:12] = -x[:, 0:1] * X
    A[1::2, 4:8] = X
    A[1::2, 8:12] = -x[:, 1:2] * X
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] < _DEGENERATE_RATIO * sv[0]:
        raise CalibrationError(
            f"camera calibration: the {n} correspondences do not determine a unique "
            "camera (degenerate configuration)"
        )
    Pn = vt[-1].reshape(3, 4)
    if refine:
        Pn = _refine_normalised(Pn, X, x)
    P = np.linalg.solve(T2, Pn @ T3)
    if np.linalg.matrix_rank(P[:, :3]) < 3:
        raise CalibrationError("camera calibration: the estimated P[:, :3] is singular")
    return normalize_projection(P, pts)


def refine_projection(P: np.ndarray, points_world: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Refine ``P`` by minimising the reprojection error (Levenberg-Marquardt).

    Parameters
    ----------
    P : (3, 4) array_like
        Initial projection matrix.
    points_world : (N, 3) array_like
        World points, mm (at least 6, not coplanar).
    uv : (N, 2) array_like
        Measured pixels.

    Returns
    -------
    (3, 4) ndarray
        Under the module's sign rule, ``||P[2, :3]|| = 1``.
    """
    P = _as_projection(P)
    pts, pix = _check_correspondences(points_world, uv)
    T3, T2, X, x = _normalised_data(pts, pix)
    Pn = T2 @ P @ np.linalg.inv(T3)
    Pn = _refine_normalised(Pn, X, x)
    return normalize_projection(np.linalg.solve(T2, Pn @ T3), pts)


def reprojection_errors(P: np.ndarray, points_world: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Distances between projected points and measured pixels.

    Parameters
    ----------
    P : (3, 4) array_like
    points_world : (N, 3) array_like
    uv : (N, 2) array_like

    Returns
    -------
    (N,) ndarray
        Pixels.
    """
    pts = as_array(points_world, "points_world", (None, 3), max_ndim=2)
    pix = as_array(uv, "uv", (None, 2), max_ndim=2)
    if pts.shape[0] != pix.shape[0]:
        raise InputError(
            f"points_world and uv: {pts.shape[0]} 3D points but {pix.shape[0]} image points"
        )
    return np.linalg.norm(project_points(P, pts) - pix, axis=1)


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated X-ray view.

    Parameters
    ----------
    name : str
        Camera name (``"cam1"``).
    P : (3, 4) array_like
        Projection matrix world mm -> pixels (stored as a read-only float64 copy).
    width, height : int
        Image size in pixels (columns, rows).
    """

    name: str
    P: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        P = _as_projection(self.P, f"camera {self.name}: P").copy()
        P.setflags(write=False)
        object.__setattr__(self, "P", P)
        for key in ("width", "height"):
            value = getattr(self, key)
            ok = isinstance(value, int | np.integer) and not isinstance(value, bool)
            if not ok or int(value) <= 0:
                raise InputError(
                    f"camera {self.name}: {key} must be a positive integer, got {value!r}"
                )
            object.__setattr__(self, key, int(value))

    def __repr__(self) -> str:
        return f"Camera(name={self.name!r}, width={self.width}, height={self.height})"

    def __reduce__(self) -> tuple:
        # Rebuild through __init__ so that an unpickled camera is validated and read-only.
        return (type(self), (self.name, np.array(self.P), self.width, self.height))

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points (N, 3) mm to pixels (N, 2); see :func:`project_points`."""
        return project_points(self.P, points)

    @functools.cached_property
    def source_position(self) -> np.ndarray:
        """World position of the X-ray source (camera centre), mm, (3,)."""
        centre = camera_centre(self.P)
        centre.setflags(write=False)
        return centre

    def krt(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Intrinsics and pose ``(K, R, t)``; see :func:`decompose_projection`."""
        return decompose_projection(self.P)

    def ray_directions(self, uv: np.ndarray) -> np.ndarray:
        """Return unit directions of the rays from the source through pixels.

        Parameters
        ----------
        uv : (N, 2) array_like
            Pixels.

        Returns
        -------
        (N, 3) ndarray
            World unit vectors pointing from the source towards the imaged side (``w``
            increases along them under the module's sign rule).
        """
        pix = as_array(uv, "uv", (2,), min_ndim=1)
        hom = np.concatenate([pix, np.ones((*pix.shape[:-1], 1))], axis=-1)
        d = np.linalg.solve(self.P[:, :3], hom.reshape(-1, 3).T).T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d.reshape(*pix.shape[:-1], 3)
