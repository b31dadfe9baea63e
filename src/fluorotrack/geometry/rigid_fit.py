"""Least-squares rigid (optionally similarity) fit of corresponding point sets.

Kabsch's rotation with Umeyama's scale: minimise ``sum_i w_i ||s R p_i + t - q_i||^2``.
The rotation comes from :meth:`scipy.spatial.transform.Rotation.align_vectors` on the
weighted centred points.

References
----------
Umeyama S. Least-squares estimation of transformation parameters between two point
patterns. IEEE TPAMI 13(4):376-380, 1991. doi:10.1109/34.88573
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry._checks import as_array
from fluorotrack.geometry.transforms import apply_transform, make_transform

__all__ = ["RigidFit", "fit_rigid"]

_COLLINEAR_RATIO = 1e-9
"""Smallest allowed ratio of the second to the first singular value of centred points."""


@dataclass(frozen=True, eq=False)
class RigidFit:
    """Result of :func:`fit_rigid`.

    Attributes
    ----------
    tf_dst_src : (4, 4) ndarray
        Maps source points onto destination points (rotation block ``scale * R``).
    residuals : (N,) ndarray
        ``||tf_dst_src(p_i) - q_i||``, mm.
    rms : float
        Root-mean-square of the residuals (unweighted), mm.
    scale : float
        The similarity scale (1.0 unless ``with_scale``).
    """

    tf_dst_src: np.ndarray
    residuals: np.ndarray
    rms: float
    scale: float


def _check_spread(centred: np.ndarray, name: str) -> None:
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] == 0 or sv[1] < _COLLINEAR_RATIO * sv[0]:
        raise InputError(
            f"{name}: points are collinear or coincident; a rigid fit needs 3 non-collinear points"
        )


def fit_rigid(
    points_src: np.ndarray,
    points_dst: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    with_scale: bool = False,
) -> RigidFit:
    """Fit the rigid (or similarity) transform mapping ``points_src`` onto ``points_dst``.

    Parameters
    ----------
    points_src : (N, 3) array_like
        Points in the source frame (e.g. marker positions in the bone model), mm.
    points_dst : (N, 3) array_like
        The same points in the destination frame (e.g. triangulated in world), mm.
    weights : (N,) array_like, optional
        Non-negative weights (e.g. inverse variances); at least 3 must be positive.
    with_scale : bool
        Also fit an isotropic scale (Umeyama); otherwise the scale is 1.

    Returns
    -------
    RigidFit
        ``tf_dst_src`` with residuals and RMS in mm.

    Raises
    ------
    InputError
        Fewer than 3 points, mismatched shapes, bad weights, or collinear points.

    Examples
    --------
    >>> src = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])
    >>> fit = fit_rigid(src, src + [1.0, 2.0, 3.0])
    >>> np.round(fit.tf_dst_src[:3, 3], 6)
    array([1., 2., 3.])
    """
    src = as_array(points_src, "points_src", (None, 3), max_ndim=2)
    dst = as_array(points_dst, "points_dst", (None, 3), max_ndim=2)
    if src.shape != dst.shape:
        raise InputError(
            f"points_src and points_dst: {src.shape[0]} and {dst.shape[0]} points differ"
        )
    n = src.shape[0]
    if n < 3:
        raise InputError(f"points_src: {n} points, a rigid fit needs at least 3")
    if weights is None:
        w = np.full(n, 1.0 / n)
    else:
        w = as_array(weights, "weights", (n,), max_ndim=1)
        if np.any(w < 0) or np.count_nonzero(w) < 3:
            raise InputError("weights: must be non-negative with at least 3 positive")
        w = w / w.sum()
    mu_src = w @ src
    mu_dst = w @ dst
    src_c = src - mu_src
    dst_c = dst - mu_dst
    used = w > 0
    _check_spread(src_c[used] * np.sqrt(w[used, None]), "points_src")
    _check_spread(dst_c[used] * np.sqrt(w[used, None]), "points_dst")
    rot, _ = Rotation.align_vectors(dst_c, src_c, weights=w)
    R = rot.as_matrix()
    scale = 1.0
    if with_scale:
        var_src = float(w @ np.sum(src_c**2, axis=1))
        scale = float(np.sum(w * np.einsum("ij,ij->i", dst_c, src_c @ R.T)) / var_src)
    tf = make_transform(scale * R, mu_dst - scale * R @ mu_src)
    residuals = np.linalg.norm(apply_transform(tf, src) - dst, axis=1)
    return RigidFit(
        tf_dst_src=tf,
        residuals=residuals,
        rms=float(np.sqrt(np.mean(residuals**2))),
        scale=scale,
    )
