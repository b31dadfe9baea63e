"""Triangulation of points seen in two or more calibrated views.

The linear step solves, for each point, the equations ``(u P_3 - P_1) . [X, 1] = 0`` and
``(v P_3 - P_2) . [X, 1] = 0`` of every view that sees it, each row scaled to a unit normal
so that its residual is the distance (mm) from ``X`` to a plane containing the view's ray;
it is solved by SVD, batched over points. The refinement minimises the reprojection error
in pixels with a Levenberg-Marquardt iteration, three unknowns per point, vectorised over
all points (points are independent, so the normal equations are 3x3 per point).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry._checks import as_array

__all__ = ["reprojection_rms", "triangulate"]

_PARALLEL_RATIO = 1e-9
"""A point whose smallest-to-largest singular value ratio of the linear system is below
this (its rays are parallel to machine precision) is not determined: NaN."""


def _check_inputs(
    projections: Sequence[np.ndarray], uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if len(projections) == 0:
        raise InputError("projections: at least one camera is needed")
    Ps = np.stack(
        [
            as_array(getattr(P, "P", P), f"projections[{i}]", (3, 4), max_ndim=2)
            for i, P in enumerate(projections)
        ]
    )
    pix = as_array(uv, "uv", (None, None, 2), max_ndim=3, finite=False)
    if pix.shape[0] != Ps.shape[0]:
        raise InputError(f"uv: {pix.shape[0]} views of image points but {Ps.shape[0]} projections")
    if np.any(np.isinf(pix)):
        raise InputError("uv: contains infinite values (use NaN for a point not seen)")
    # Scale each P so that w is the depth in mm; pixel equations are unchanged.
    Ps = Ps / np.linalg.norm(Ps[:, 2, :3], axis=1)[:, None, None]
    visible = np.all(np.isfinite(pix), axis=2)  # (V, N)
    return Ps, pix, visible


def _linear(Ps: np.ndarray, pix: np.ndarray, visible: np.ndarray) -> np.ndarray:
    n_views, n_points = visible.shape
    uv = np.where(visible[..., None], pix, 0.0)
    # rows (V, N, 2, 4): u P3 - P1, v P3 - P2
    rows = uv[..., None] * Ps[:, None, 2:3, :] - Ps[:, None, 0:2, :]
    norms = np.linalg.norm(rows[..., :3], axis=-1, keepdims=True)
    rows = np.where(visible[..., None, None], rows / np.where(norms > 0, norms, 1.0), 0.0)
    A = np.moveaxis(rows, 0, 1).reshape(n_points, 2 * n_views, 4)
    a3, b = A[..., :3], -A[..., 3]
    out = np.full((n_points, 3), np.nan)
    ok = np.count_nonzero(visible, axis=0) >= 2
    if not np.any(ok):
        return out
    u_, s, vt = np.linalg.svd(a3[ok], full_matrices=False)
    determined = s[:, -1] > _PARALLEL_RATIO * s[:, 0]
    coef = np.einsum("nki,nk->ni", u_, b[ok]) / np.where(s > 0, s, 1.0)
    sol = np.einsum("nij,ni->nj", vt, coef)
    sol[~determined] = np.nan
    out[ok] = sol
    return out


def _residuals(
    Ps: np.ndarray, pix: np.ndarray, visible: np.ndarray, X: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel residuals (N, V, 2) and their Jacobians (N, V, 2, 3); zero where not seen."""
    h = np.einsum("vij,nj->nvi", Ps[:, :, :3], X) + Ps[None, :, :, 3]  # (N, V, 3)
    w = h[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = h[..., :2] / w
        jac = (Ps[None, :, 0:2, :3] - proj[..., None] * Ps[None, :, 2:3, :3]) / w[..., None]
    vis = visible.T[..., None]
    res = np.where(vis, proj - np.moveaxis(pix, 0, 1), 0.0)
    jac = np.where(vis[..., None], jac, 0.0)
    return res, jac


def _refine(
    Ps: np.ndarray, pix: np.ndarray, visible: np.ndarray, X0: np.ndarray, max_iter: int = 50
) -> np.ndarray:
    """Levenberg-Marquardt on the pixel reprojection error, independently per point."""
    good = np.all(np.isfinite(X0), axis=1)
    X = X0[good].copy()
    vis = visible[:, good]
    px = pix[:, good]
    if X.shape[0] == 0:
        return X0
    lam = np.full(X.shape[0], 1e-3)
    res, jac = _residuals(Ps, px, vis, X)
    cost = np.sum(res**2, axis=(1, 2))
    active = np.ones(X.shape[0], dtype=bool)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        J = jac[idx].reshape(idx.size, -1, 3)
        r = res[idx].reshape(idx.size, -1)
        JtJ = np.einsum("nki,nkj->nij", J, J)
        g = np.einsum("nki,nk->ni", J, r)
        diag = np.einsum("nii->ni", JtJ)
        damp = lam[idx, None] * np.maximum(diag, 1e-12 * diag.max(axis=1, keepdims=True))
        A = JtJ + damp[:, :, None] * np.eye(3)
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        X_new = X[idx] + step
        res_new, jac_new = _residuals(Ps, px[:, idx], vis[:, idx], X_new)
        cost_new = np.sum(res_new**2, axis=(1, 2))
        better = cost_new < cost[idx]
        upd = idx[better]
        X[upd] = X_new[better]
        res[upd] = res_new[better]
        jac[upd] = jac_new[better]
        cost[upd] = cost_new[better]
        lam[idx] = np.where(better, np.maximum(lam[idx] * 0.1, 1e-12), lam[idx] * 10.0)
        tiny = np.linalg.norm(step, axis=1) <= 1e-13 * (1.0 + np.linalg.norm(X[idx], axis=1))
        stop = tiny | (cost[idx] == 0) | (lam[idx] > 1e10) | ~np.isfinite(cost_new)
        active[idx[stop]] = False
    out = X0.copy()
    out[good] = X
    return out


def triangulate(
    projections: Sequence[np.ndarray], uv: np.ndarray, *, refine: bool = True
) -> np.ndarray:
    """Triangulate points from their pixels in two or more views.

    Parameters
    ----------
    projections : sequence of (3, 4) array_like or Camera
        One projection matrix per view (world mm -> pixels); a
        :class:`~fluorotrack.geometry.camera.Camera` stands for its ``P``.
    uv : (n_views, N, 2) array_like
        Pixel positions of each point in each view; NaN where a view does not see a point.
    refine : bool
        Refine the linear solution by minimising the pixel reprojection error
        (Levenberg-Marquardt, per point).

    Returns
    -------
    (N, 3) ndarray
        World points, mm. A NaN row for a point seen in fewer than two views, or whose
        rays are parallel to machine precision (e.g. two identical cameras).

    Notes
    -----
    Nearly parallel rays make the depth along the rays ill-conditioned: an image error of
    ``e`` pixels moves the point by about ``e * depth / (f * sin(angle))`` mm. Check
    :func:`reprojection_rms` and the angle between the views where that matters.
    """
    Ps, pix, visible = _check_inputs(projections, uv)
    X = _linear(Ps, pix, visible)
    if refine:
        X = _refine(Ps, pix, visible, X)
    return X


def reprojection_rms(
    projections: Sequence[np.ndarray], points: np.ndarray, uv: np.ndarray
) -> np.ndarray:
    """Root-mean-square reprojection distance of each point over the views that see it.

    Parameters
    ----------
    projections : sequence of (3, 4) array_like or Camera
    points : (N, 3) array_like
        World points, mm; NaN rows allowed (give NaN).
    uv : (n_views, N, 2) array_like
        Measured pixels, NaN where not seen.

    Returns
    -------
    (N,) ndarray
        Pixels; NaN for a NaN point or a point seen in no view.
    """
    Ps, pix, visible = _check_inputs(projections, uv)
    pts = as_array(points, "points", (None, 3), max_ndim=2, finite=False)
    if pts.shape[0] != pix.shape[1]:
        raise InputError(f"points: {pts.shape[0]} points but uv has {pix.shape[1]}")
    finite = np.all(np.isfinite(pts), axis=1)
    res, _ = _residuals(Ps, pix, visible, np.where(finite[:, None], pts, 0.0))
    count = np.count_nonzero(visible, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.sqrt(np.sum(res**2, axis=(1, 2)) / count)
    rms[(count == 0) | ~finite] = np.nan
    return rms
