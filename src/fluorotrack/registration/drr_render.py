"""DRRs for registration: splatting a bone's attenuation points into a region of interest.

This renderer is the registration's own; it shares no code with the simulator's ray caster
(:mod:`fluorotrack.imaging.drr`), so that images rendered by one and registered by the other
do not commit the inverse crime.

Splatting
---------
A bone's attenuation is a set of weighted points in its model frame
(:class:`~fluorotrack.models.bone_volume.BoneAttenuation`: ``w_n`` = attenuation x volume,
mm^2). At pose ``tf`` each point ``X_n = tf p_n`` is projected with the camera's ``P``
(normalised so that its third row gives the depth ``z`` along the principal axis, mm) to
``(u_n, v_n)``; its contribution ``w_n fx fy / z_n^2`` (the pixel's footprint at that depth
is ``z^2 / (fx fy)`` mm^2) is spread **bilinearly** over the four nearest pixel centres. The
splatted image is then blurred by a Gaussian of ``sigma`` px (``cv2.GaussianBlur``). With
points spaced no wider than a pixel, the result approximates the line integral of the
attenuation (the bone's share of ``-log`` transmission), smoothed by ``sigma``; the
detector's obliquity (``cos^3`` of the ray angle, < 1 % over a bone) is ignored.

Every step is differentiable in the pose almost everywhere: the bilinear weights are
piecewise linear in ``(u, v)``, the projection is smooth, and the blur is linear, so the
next issue's analytic gradients follow by the chain rule (the derivative of a bilinear
splat is a splat of the weight's derivative).

Measured (``benchmarks/bench_register.py`` and docs/registration.md): splatting is chosen over
ray casting because its cost depends on the number of points, not on the pixels, and
coarse pyramid levels simply use a coarser point grid.

Bones without a volume are rendered as their mesh's path length (:func:`mesh_path_length`,
uniform density) so that they still take part in the sum of DRRs.
"""

from __future__ import annotations

import cv2
import numba
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.models.bone import BoneModel
from fluorotrack.registration import _kernels
from fluorotrack.registration.contours import Roi, project


@numba.njit(cache=True, inline="always")
def project_point(M, x, y, z, x0, y0):  # noqa: ANN001, ANN202
    """Project a model point through ``M`` (3x4, depth row): ``(u, v, d)``.

    ``u, v`` in the pixels of a canvas whose pixel ``(0, 0)`` is the image's ``(x0, y0)``,
    ``d`` the depth (mm); a point with ``d <= 1e-6`` is behind the source (``u, v`` = 0).
    """
    d = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
    if d <= 1e-6:
        return 0.0, 0.0, d
    u = (M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]) / d - x0
    v = (M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]) / d - y0
    return u, v, d


@numba.njit(cache=True, inline="always")
def splat_cell(u, v, w, h):  # noqa: ANN001, ANN202
    """Return the bilinear cell ``(iu, iv, fu, fv, hit)`` of a point on a ``w x h`` canvas.

    ``iu, iv`` its top-left pixel, ``fu, fv`` the fractions; ``hit`` is False when none of the
    cell's four pixels lies on the canvas. The one edge rule of the renderer and of the
    analytic gradient (:mod:`.drr_gradient`): a corner off the canvas is dropped, the others
    kept.
    """
    iu = int(np.floor(u))
    iv = int(np.floor(v))
    hit = not (iu < -1 or iv < -1 or iu >= w or iv >= h)
    return iu, iv, u - iu, v - iv, hit


@numba.njit(cache=True, inline="always")
def splat_point(out, iu, iv, fu, fv, a):  # noqa: ANN001, ANN202
    """Add ``a`` bilinearly to the cell's pixels of ``out`` that lie on it."""
    h, w = out.shape
    if iv >= 0:
        if iu >= 0:
            out[iv, iu] += a * (1.0 - fu) * (1.0 - fv)
        if iu + 1 < w:
            out[iv, iu + 1] += a * fu * (1.0 - fv)
    if iv + 1 < h:
        if iu >= 0:
            out[iv + 1, iu] += a * (1.0 - fu) * fv
        if iu + 1 < w:
            out[iv + 1, iu + 1] += a * fu * fv


@numba.njit(cache=True, inline="always")
def cell_values(W, iu, iv):  # noqa: ANN001, ANN202
    """Return ``W`` at the cell's four pixels, 0 off the canvas (:func:`splat_point`'s)."""
    h, w = W.shape
    w00 = w01 = w10 = w11 = 0.0
    if iv >= 0:
        if iu >= 0:
            w00 = W[iv, iu]
        if iu + 1 < w:
            w01 = W[iv, iu + 1]
    if iv + 1 < h:
        if iu >= 0:
            w10 = W[iv + 1, iu]
        if iu + 1 < w:
            w11 = W[iv + 1, iu + 1]
    return w00, w01, w10, w11


@numba.njit(cache=True)
def _splat(points, weights, M, area, x0, y0, out):  # noqa: ANN001, ANN202
    """Bilinear splat of weighted points through ``M`` (3x4, depth row) into ``out``."""
    h, w = out.shape
    for n in range(points.shape[0]):
        u, v, d = project_point(M, points[n, 0], points[n, 1], points[n, 2], x0, y0)
        if d <= 1e-6:
            continue
        iu, iv, fu, fv, hit = splat_cell(u, v, w, h)
        if hit:
            splat_point(out, iu, iv, fu, fv, weights[n] * area / (d * d))


def depth_projection(camera: Camera) -> tuple[np.ndarray, float]:
    """Return ``P`` scaled so that its third row gives the depth (mm), and ``fx fy`` (px^2).

    Parameters
    ----------
    camera : Camera

    Returns
    -------
    P : (3, 4) array of float
        ``[u z, v z, z] = P X`` with ``z`` the depth along the principal axis (mm, > 0 in
        front of the source).
    area : float
        ``fx * fy``: a pixel covers ``z^2 / area`` mm^2 at depth ``z``.
    """
    P = np.asarray(camera.P, dtype=np.float64)
    P = P / np.linalg.norm(P[2, :3])  # the sign rule keeps w > 0 for imaged points
    K, _, _ = camera.krt()
    return P, float(abs(K[0, 0] * K[1, 1]) / K[2, 2] ** 2)


def splat_drr(
    points: np.ndarray,
    weights: np.ndarray,
    tf_world_bone: np.ndarray,
    P_depth: np.ndarray,
    area: float,
    roi: Roi,
    *,
    sigma: float = 0.0,
) -> np.ndarray:
    """Render the line integral of a bone's attenuation points over a region of interest.

    Parameters
    ----------
    points : (N, 3) float64 array
        Model-frame points.
    weights : (N,) float64 array
        Attenuation x volume per point, mm^2.
    tf_world_bone : (4, 4) array
        Pose.
    P_depth : (3, 4) array
        Projection from :func:`depth_projection`.
    area : float
        ``fx fy`` from :func:`depth_projection`.
    roi : Roi
        Pixels rendered (full-image pixel coordinates).
    sigma : float, optional
        Gaussian blur after splatting, px.

    Returns
    -------
    (roi.height, roi.width) float32 array
    """
    M = np.ascontiguousarray(P_depth @ np.asarray(tf_world_bone, dtype=np.float64))
    out = np.zeros((roi.height, roi.width), dtype=np.float64)
    _splat(points, weights, M, area, float(roi.x0), float(roi.y0), out)
    out32 = out.astype(np.float32)
    if sigma > 0:
        out32 = cv2.GaussianBlur(out32, (0, 0), sigmaX=sigma, sigmaY=sigma)
    return out32


def mesh_path_length(
    bone: BoneModel,
    tf_world_bone: np.ndarray,
    P: np.ndarray,
    source: np.ndarray,
    roi: Roi,
    *,
    density: float = 1.0,
    sigma: float = 0.0,
) -> np.ndarray:
    """Render ``density`` x the length of each pixel's ray inside the closed mesh (mm).

    Parameters
    ----------
    bone : BoneModel
        Closed, outward-oriented mesh.
    tf_world_bone : (4, 4) array
        Pose.
    P : (3, 4) array
        Projection.
    source : (3,) array
        X-ray source position, world mm.
    roi : Roi
        Pixels rendered.
    density : float, optional
        Attenuation per mm.
    sigma : float, optional
        Gaussian blur, px.

    Returns
    -------
    (roi.height, roi.width) float32 array
    """
    tf = np.asarray(tf_world_bone, dtype=np.float64)
    pts = bone.vertices @ tf[:3, :3].T + tf[:3, 3]
    uv = project(np.asarray(P, dtype=np.float64), pts)
    depth = np.linalg.norm(pts - source, axis=1)
    depth -= depth.mean()
    out = np.zeros((roi.height, roi.width))
    _kernels.path_length_image(
        np.ascontiguousarray(uv[bone.faces]), np.ascontiguousarray(depth[bone.faces]),
        roi.x0, roi.y0, out,
    )
    out32 = (out * density).astype(np.float32)
    if sigma > 0:
        out32 = cv2.GaussianBlur(out32, (0, 0), sigmaX=sigma, sigmaY=sigma)
    return out32
