"""The ``pathlength`` similarity as an objective term with its analytic gradient.

:class:`PathLengthTerm` wraps a :class:`~.similarity.PathLengthSimilarity` (its ROIs, its
prepared frame parts, its blur and measure) and returns the sum of its bone scores ``S_i``
and the derivative of that sum with respect to each bone's six pose parameters, in the
parametrisation of the objective terms (``registration.objective``): ``p = [t, w]`` at
``p = 0`` of ``compose(params_to_transform(p, c_i), tf_i)``, ``c_i`` the bone's centroid in
world coordinates, t in mm, w a rotation vector in rad.

Derivation (docs/registration.md, "Analytic gradient of `pathlength`"):

1. The path-length image ``T`` of a camera is a sum over the triangles covering each pixel
   centre of ``s * z(p)``, ``z`` the depth plane of the triangle. With the coverage fixed
   (it changes only where a pixel centre crosses an edge, where ``T`` is continuous: the
   planes of neighbouring triangles agree on their shared edge and a silhouette edge has
   path length 0) ``T`` is differentiable in the projected corners and their depths
   (:func:`~._pathlength_kernels.path_length_adjoint`).
2. The Gaussian blur and the Sobel derivatives are linear, separable correlations with
   OpenCV's reflect-101 border (:func:`render_parts`); their adjoint
   (:func:`parts_adjoint`) sends d/d part back to d/dT.
3. Each camera term is the mean over parts of Pearson correlations
   ``r = a . p / (|a| |p|)`` (``p`` the centred part, ``a`` the centred frame part):
   ``dr/d part = (a / |a| - r p / |p|) / |p|`` (centred).
4. Projected corners and depths depend on the world vertices through the camera's
   ``P`` and the distance to the source; the vertices through the pose
   (``dX/dt = I``, ``dX/dw = -[X - c]_x``).

The two-density model (``shell_mm > 0``) has no gradient here; :func:`has_gradient` says
so and the finite-difference path serves it.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np

from fluorotrack.registration import _kernels, _pathlength_kernels
from fluorotrack.registration.contours import project
from fluorotrack.registration.similarity import PathLengthSimilarity

#: ``max_tilt_deg`` of the terms the solver uses (:class:`PathLengthTerm`): the exact
#: gradient's spikes at edge-on triangles stop L-BFGS-B's line search at its first step.
SOLVER_MAX_TILT_DEG = 85.0


def has_gradient(similarity: PathLengthSimilarity) -> bool:
    """Return whether :class:`PathLengthTerm` can differentiate this similarity.

    Parameters
    ----------
    similarity : PathLengthSimilarity
        The similarity of a frame.

    Returns
    -------
    bool
        False for the two-density model (``shell_mm > 0``).
    """
    return similarity.shell_mm <= 0


_DERIVATIVE = np.array([-1.0, 0.0, 1.0])
_SMOOTH = np.array([1.0, 2.0, 1.0])


@lru_cache(maxsize=64)
def gaussian_kernel(sigma: float) -> np.ndarray:
    """Return the 1-D kernel ``cv2.GaussianBlur`` uses for a float image and ``sigma``.

    Parameters
    ----------
    sigma : float
        Standard deviation, px (> 0).

    Returns
    -------
    (K,) array of float64
        ``getGaussianKernel`` of OpenCV's own size for non-8-bit images,
        ``round(8 sigma + 1) | 1``.
    """
    size = int(np.round(sigma * 8.0 + 1.0)) | 1
    return cv2.getGaussianKernel(size, sigma, cv2.CV_64F).ravel()


def _separable(image: np.ndarray, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
    return cv2.sepFilter2D(image, cv2.CV_64F, kernelX=kx, kernelY=ky)


def _separable_adjoint(grad: np.ndarray, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
    rows = _pathlength_kernels.correlate_rows_adjoint(np.ascontiguousarray(grad), ky)
    return _pathlength_kernels.correlate_cols_adjoint(rows, kx)


def _part_kernels(measure: str) -> list[tuple[np.ndarray, np.ndarray]]:
    if measure == "intensity":
        return [(np.ones(1), np.ones(1))]
    return [(_DERIVATIVE, _SMOOTH), (_SMOOTH, _DERIVATIVE)]  # Sobel x, Sobel y


def render_parts(image: np.ndarray, sigma: float, measure: str) -> list[np.ndarray]:
    """Return the parts of a path-length image that the score correlates (float64).

    Parameters
    ----------
    image : (H, W) array of float64
        Path-length image ``T``.
    sigma : float
        Gaussian blur, px (0: none).
    measure : {"gradient", "intensity"}
        ``"gradient"``: the x and y Sobel derivatives of the blurred image (as
        ``cv2.Sobel(..., ksize=3)``); ``"intensity"``: the blurred image.

    Returns
    -------
    list of (H, W) arrays of float64
    """
    if sigma > 0:
        g = gaussian_kernel(float(sigma))
        image = _separable(image, g, g)
    if measure == "intensity":
        return [image]
    return [_separable(image, kx, ky) for kx, ky in _part_kernels(measure)]


def parts_adjoint(grads: list[np.ndarray], sigma: float, measure: str) -> np.ndarray:
    """Apply the adjoint of :func:`render_parts`: d(value)/dT from d/d(each part).

    Parameters
    ----------
    grads : list of (H, W) arrays of float64
        Derivatives with respect to the parts, in :func:`render_parts`' order.
    sigma, measure
        As for :func:`render_parts`.

    Returns
    -------
    (H, W) array of float64
    """
    if measure == "intensity":
        total = np.asarray(grads[0], dtype=np.float64)
    else:
        total = sum(_separable_adjoint(gp, kx, ky)
                    for gp, (kx, ky) in zip(grads, _part_kernels(measure), strict=True))
    if sigma > 0:
        g = gaussian_kernel(float(sigma))
        total = _separable_adjoint(total, g, g)
    return total


class PathLengthTerm:
    """Sum of ``PathLengthSimilarity`` scores of a frame's bones, value and gradient.

    Parameters
    ----------
    similarity : PathLengthSimilarity
        The frame's similarity (ROIs fixed by the initial poses, shell_mm = 0).
    bones : sequence of int, optional
        Indices of the bones this term scores (default all); the others get zero
        gradient rows.
    max_tilt_deg : float, optional
        None (default): the exact gradient. Else a triangle tilted more than this from
        the image plane (near edge-on, at the silhouette) moves its corners with the depth
        slope of this tilt instead of its own: its exact slope is large but holds only
        while a pixel centre stays inside the thin triangle, so the exact gradient has
        spikes that mislead a line search (docs/registration.md).
    """

    def __init__(self, similarity: PathLengthSimilarity,
                 bones: Sequence[int] | None = None, *,
                 max_tilt_deg: float | None = None) -> None:
        if not has_gradient(similarity):
            raise ValueError("PathLengthTerm: the two-density model (shell_mm > 0) has no "
                             "analytic gradient; use finite differences")
        self.similarity = similarity
        self.max_tilt_deg = max_tilt_deg
        self.n_bones = len(similarity.bones)
        self.bones = list(range(self.n_bones)) if bones is None else [int(b) for b in bones]
        self._frame_parts = []
        for views in similarity.views:
            per_cam = {}
            for c, view in views.items():
                shape = (view.roi.height, view.roi.width)
                parts = []
                for a, na in view.parts:
                    a64 = a.astype(np.float64).reshape(shape)
                    parts.append((a64 - a64.mean(), float(na)))
                per_cam[c] = parts
            self._frame_parts.append(per_cam)

    def _camera(self, i: int, c: str, tf: np.ndarray, grad: np.ndarray | None) -> float:
        """One camera's term of bone ``i``; adds its gradient to ``grad`` (6,) when given."""
        sim = self.similarity
        bone = sim.bones[i]
        roi = sim.views[i][c].roi
        P, source = sim._P[c], np.asarray(sim._source[c], dtype=np.float64)
        pts = bone.vertices @ tf[:3, :3].T + tf[:3, 3]
        uv = project(P, pts)
        rel = pts - source
        dist = np.linalg.norm(rel, axis=1)
        depth = dist - dist.mean()
        faces = np.ascontiguousarray(bone.faces, dtype=np.int64)
        image = np.zeros((roi.height, roi.width))
        _kernels.path_length_image(np.ascontiguousarray(uv[faces]),
                                   np.ascontiguousarray(depth[faces]), roi.x0, roi.y0, image)
        frame_parts = self._frame_parts[i][c]
        total = 0.0
        scale = 1.0 / len(frame_parts) if grad is not None else 0.0
        d_parts = []
        for part, (a, na) in zip(render_parts(image, sim.sigma, sim.measure), frame_parts,
                                 strict=True):
            d_part = np.zeros_like(part)
            total += _pathlength_kernels.correlation(a, na, np.ascontiguousarray(part), scale,
                                                     d_part)
            d_parts.append(d_part)
        weights = None
        if grad is not None:
            weights = parts_adjoint(d_parts, sim.sigma, sim.measure)
        if weights is not None and np.any(weights):
            self._add_pose_gradient(i, c, tf, uv, pts, rel, dist, weights, grad)
        return total / len(frame_parts)

    def _add_pose_gradient(self, i: int, c: str, tf: np.ndarray, uv: np.ndarray,
                           pts: np.ndarray, rel: np.ndarray, dist: np.ndarray,
                           weights: np.ndarray, grad: np.ndarray) -> None:
        """Chain rule from d/dT (``weights``) to the bone's six parameters."""
        sim = self.similarity
        bone = sim.bones[i]
        roi = sim.views[i][c].roi
        P = sim._P[c]
        per_vertex = np.zeros((len(pts), 3))
        max_slope = np.inf
        if self.max_tilt_deg is not None:
            # focal length (px) of P = s K [R | t]: |P_0 x P_2| / |P_2|^2
            focal = np.linalg.norm(np.cross(P[0, :3], P[2, :3])) / np.dot(P[2, :3], P[2, :3])
            mm_per_px = float(np.mean(dist)) / focal
            max_slope = np.tan(np.radians(self.max_tilt_deg)) * mm_per_px
        _pathlength_kernels.path_length_adjoint(
            np.ascontiguousarray(uv), np.ascontiguousarray(dist - dist.mean()),
            np.ascontiguousarray(bone.faces, dtype=np.int64), roi.x0, roi.y0,
            np.ascontiguousarray(weights), per_vertex, max_slope,
        )
        g_depth = per_vertex[:, 2] - per_vertex[:, 2].mean()  # the depths are centred
        w = pts @ P[2, :3] + P[2, 3]
        du = (P[0, :3][None, :] - uv[:, :1] * P[2, :3][None, :]) / w[:, None]
        dv = (P[1, :3][None, :] - uv[:, 1:] * P[2, :3][None, :]) / w[:, None]
        g_pts = (per_vertex[:, :1] * du + per_vertex[:, 1:2] * dv
                 + g_depth[:, None] * rel / dist[:, None])
        centre = tf[:3, :3] @ bone.centroid + tf[:3, 3]
        grad[:3] += g_pts.sum(axis=0)
        grad[3:] += np.cross(pts - centre, g_pts).sum(axis=0)

    def camera_scores(self, bone_index: int, tf_world_bone: np.ndarray) -> dict[str, float]:
        """Per-camera correlations of one bone (as ``PathLengthSimilarity.camera_scores``)."""
        tf = np.asarray(tf_world_bone, dtype=np.float64)
        return {c: self._camera(bone_index, c, tf, None)
                for c in self.similarity.views[bone_index]}

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Sum of ``S_i`` over the term's bones at the given world-from-bone poses."""
        return float(sum(sum(self.camera_scores(i, poses[i]).values()) for i in self.bones))

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Sum of ``S_i`` and its ``(n_bones, 6)`` gradient (rows of other bones are 0)."""
        grad = np.zeros((self.n_bones, 6))
        total = 0.0
        for i in self.bones:
            tf = np.asarray(poses[i], dtype=np.float64)
            for c in self.similarity.views[i]:
                total += self._camera(i, c, tf, grad[i])
        return float(total), grad
