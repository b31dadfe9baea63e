"""The ``drr`` term with its analytic gradient: splat, blur, correlate, and their adjoints.

Model
-----
Per camera ``c`` all bones are splatted at their *current* poses into one canvas ``S_c``
that covers the union of the bones' ROIs plus a margin (the blur's support), so each ROI
sees its neighbours exactly where they are (no context lag, unlike the finite-difference
path of :class:`~.drr_similarity.DrrSimilarity`, whose neighbours are held at context poses
within one BFGS run). With ``G_sigma`` the Gaussian and ``D_k`` the Sobel derivatives
(both with zero borders on the canvas) the model's parts over bone ``i``'s ROI are
``q_ick = crop_i(D_k G_sigma S_c)``; the value is ::

    v = sum_i sum_c (1 / K) sum_k r(a_ick, q_ick),   r(a, q) = <a, q~> / (|a| |q~|)

with ``a`` the frame's centred parts over the ROI (the intensity candidate that
:class:`~.drr_similarity.DrrSimilarity` chose at the initial poses), ``q~ = q - mean(q)``;
``K = 2`` for gradient correlation (x and y Sobel), ``K = 1`` and ``D = I`` for NCC.

Gradient
--------
Reverse mode, per camera:

1. ``dr/dq = a / (|a| |q~|) - r q~ / |q~|^2`` (the centring drops out because ``a`` has
   zero mean), accumulated over the ROIs into adjoint canvases ``A_k``;
2. the adjoint of a linear filter with zero borders is the correlation with the flipped
   kernel: ``D_k^T = -D_k`` (antisymmetric Sobel kernels), ``G^T = G`` (symmetric), so
   ``W = G_sigma sum_k -D_k A_k`` = ``dv/dS``;
3. the splat puts ``a_n = w_n fx fy / z_n^2`` at ``(u_n, v_n)`` with bilinear weights, so
   ``dv/d(point n)`` is a *gather*: ``b = bilinear(W, u, v)``, ``dv/du = a_n dbilinear/du``,
   ``dv/dz = -2 a_n b / z``; through the projection ``[u z, v z, z] = P X`` this is
   ``dv/dX = (dv/du (P_0 - u P_2) + dv/dv (P_1 - v P_2)) / z + dv/dz P_2``;
4. the pose: ``(sum_n f_n, sum_n (X_n - c_i) x f_n)``
   (:func:`~.objective.point_pose_gradient`).

The bilinear weights are piecewise linear in ``(u, v)``, so the value is continuous and its
gradient jumps where a point crosses a pixel line; the jumps of one point are tiny against
the sum over many, and the central-difference test holds to 1e-3.

Parallelism and determinism
---------------------------
The numba kernels run over a fixed number of point blocks (:data:`BLOCKS`), each block into
its own canvas or partial sum, added in block order: results do not depend on the number of
threads. Everything is float64.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numba
import numpy as np

from fluorotrack.registration.contours import Roi
from fluorotrack.registration.drr_similarity import DrrSimilarity

#: Point blocks of the numba kernels (fixed, so results do not depend on the threads).
BLOCKS = 8


@numba.njit(cache=True, parallel=True)
def _splat_blocks(points, weights, M, area, x0, y0, out):  # noqa: ANN001, ANN202
    """Bilinear splat of world-from-model ``M`` points into ``out[block]`` (BLOCKS, H, W)."""
    nb, h, w = out.shape
    n = points.shape[0]
    chunk = (n + nb - 1) // nb
    for b in numba.prange(nb):
        for k in range(b * chunk, min(n, (b + 1) * chunk)):
            x, y, z = points[k, 0], points[k, 1], points[k, 2]
            d = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
            if d <= 1e-6:
                continue
            u = (M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]) / d - x0
            v = (M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]) / d - y0
            iu = int(np.floor(u))
            iv = int(np.floor(v))
            if iu < 0 or iv < 0 or iu + 1 >= w or iv + 1 >= h:
                continue
            fu = u - iu
            fv = v - iv
            a = weights[k] * area / (d * d)
            out[b, iv, iu] += a * (1.0 - fu) * (1.0 - fv)
            out[b, iv, iu + 1] += a * fu * (1.0 - fv)
            out[b, iv + 1, iu] += a * (1.0 - fu) * fv
            out[b, iv + 1, iu + 1] += a * fu * fv


@numba.njit(cache=True, parallel=True)
def _gather_blocks(points, weights, M, P, R, t, centre, area, x0, y0, W, out):  # noqa: ANN001, ANN202
    """Pose gradient (6,) per block of ``sum_n W`` at each splatted point (module docstring).

    ``M`` = P_depth @ pose (model points to ``[u z, v z, z]``), ``P`` = P_depth[:, :3] (its
    world-point Jacobian), ``R, t`` the pose (model to world), ``centre`` the rotation centre
    (world), ``out`` (BLOCKS, 6).
    """
    nb = out.shape[0]
    h, w = W.shape
    n = points.shape[0]
    chunk = (n + nb - 1) // nb
    for b in numba.prange(nb):
        acc = np.zeros(6)
        for k in range(b * chunk, min(n, (b + 1) * chunk)):
            x, y, z = points[k, 0], points[k, 1], points[k, 2]
            d = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
            if d <= 1e-6:
                continue
            uf = (M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]) / d
            vf = (M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]) / d
            u = uf - x0
            v = vf - y0
            iu = int(np.floor(u))
            iv = int(np.floor(v))
            if iu < 0 or iv < 0 or iu + 1 >= w or iv + 1 >= h:
                continue
            fu = u - iu
            fv = v - iv
            a = weights[k] * area / (d * d)
            w00 = W[iv, iu]
            w01 = W[iv, iu + 1]
            w10 = W[iv + 1, iu]
            w11 = W[iv + 1, iu + 1]
            bil = (w00 * (1.0 - fu) * (1.0 - fv) + w01 * fu * (1.0 - fv)
                   + w10 * (1.0 - fu) * fv + w11 * fu * fv)
            gu = a * ((w01 - w00) * (1.0 - fv) + (w11 - w10) * fv)
            gv = a * ((w10 - w00) * (1.0 - fu) + (w11 - w01) * fu)
            gd = -2.0 * a * bil / d
            fx = (gu * (P[0, 0] - uf * P[2, 0]) + gv * (P[1, 0] - vf * P[2, 0])) / d \
                + gd * P[2, 0]
            fy = (gu * (P[0, 1] - uf * P[2, 1]) + gv * (P[1, 1] - vf * P[2, 1])) / d \
                + gd * P[2, 1]
            fz = (gu * (P[0, 2] - uf * P[2, 2]) + gv * (P[1, 2] - vf * P[2, 2])) / d \
                + gd * P[2, 2]
            X0 = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0] - centre[0]
            X1 = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1] - centre[1]
            X2 = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2] - centre[2]
            acc[0] += fx
            acc[1] += fy
            acc[2] += fz
            acc[3] += X1 * fz - X2 * fy
            acc[4] += X2 * fx - X0 * fz
            acc[5] += X0 * fy - X1 * fx
        out[b, :] = acc


@numba.njit(cache=True)
def _roi_correlation(part, r0, c0, a, na, scale, adjoint, grad):  # noqa: ANN001, ANN202
    """Pearson correlation ``r`` of ``a`` (centred, norm ``na``) with ``part``'s ROI.

    With ``grad``, adds ``scale * dr/dq`` (module docstring, step 1) to ``adjoint``'s ROI.
    Plain loops: no BLAS call (whose threads oversubscribe a loaded machine).
    """
    h, w = a.shape
    total = 0.0
    for y in range(h):
        for x in range(w):
            total += part[r0 + y, c0 + x]
    mean = total / (h * w)
    qq = 0.0
    aq = 0.0
    for y in range(h):
        for x in range(w):
            q = part[r0 + y, c0 + x] - mean
            qq += q * q
            aq += a[y, x] * q
    if na <= 0.0 or qq <= 0.0:
        return 0.0
    nq = np.sqrt(qq)
    r = aq / (na * nq)
    if grad:
        ca = scale / (na * nq)
        cq = scale * r / qq
        for y in range(h):
            for x in range(w):
                adjoint[r0 + y, c0 + x] += ca * a[y, x] - cq * (part[r0 + y, c0 + x] - mean)
    return r


_SOBEL_X = np.array([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]])


def _filters(measure: str) -> list[np.ndarray | None]:
    if measure == "ncc":
        return [None]
    return [_SOBEL_X, np.ascontiguousarray(_SOBEL_X.T)]


def _correlate(image: np.ndarray, kernel: np.ndarray | None) -> np.ndarray:
    if kernel is None:
        return image
    return cv2.filter2D(image, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT)


def _centred(part: np.ndarray, roi: Roi) -> tuple[np.ndarray, float]:
    a = np.asarray(part, dtype=np.float64).reshape(roi.height, roi.width)
    a = np.ascontiguousarray(a - a.mean())  # centred in float64: dr/dq needs no centring
    return a, float(np.sqrt((a * a).sum()))


class _Camera:
    """One camera's canvas, projection and the ROIs of the bones it sees."""

    def __init__(self, P: np.ndarray, area: float, rois: list[tuple[int, Roi]], pad: int,
                 frame_parts: dict[int, list[tuple[np.ndarray, float]]]) -> None:
        self.P = P
        self.jacobian = np.ascontiguousarray(P[:, :3])
        self.area = area
        self.x0 = min(r.x0 for _, r in rois) - pad
        self.y0 = min(r.y0 for _, r in rois) - pad
        x1 = max(r.x0 + r.width for _, r in rois) + pad
        y1 = max(r.y0 + r.height for _, r in rois) + pad
        self.shape = (y1 - self.y0, x1 - self.x0)
        self.rois = [(i, (slice(r.y0 - self.y0, r.y0 - self.y0 + r.height),
                          slice(r.x0 - self.x0, r.x0 - self.x0 + r.width))) for i, r in rois]
        self.frame_parts = frame_parts


class DrrTerm:
    """The ``drr`` similarity of a frame as a :class:`~.objective.Term` (module docstring).

    Parameters
    ----------
    similarity : DrrSimilarity
        Supplies the ROIs, the frame's parts of the chosen intensity candidates, the bones'
        attenuation points, the cameras' depth projections, the blur and the measure. Every
        bone must have attenuation points (a CT volume).
    centroids : sequence of (3,) arrays
        Each bone's centroid in its own coordinates (the gradient's rotation centres).
    initial : sequence of (4, 4) arrays, optional
        Given: choose each camera's intensity candidate here, the one whose summed
        correlation over the bones' ROIs at these poses is highest (as
        :class:`~.drr_similarity.DrrSimilarity` does with its context), and record it in
        ``similarity.chosen``; otherwise use ``similarity.chosen``.
    """

    def __init__(self, similarity: DrrSimilarity, centroids: Sequence[np.ndarray], *,
                 initial: Sequence[np.ndarray] | None = None) -> None:
        if any(a is None for a in similarity.attenuations):
            raise ValueError("DrrTerm: every bone needs a CT volume (attenuation points)")
        self.n_bones = len(similarity.bones)
        self.centroids = [np.asarray(c, dtype=np.float64) for c in centroids]
        self.sigma = float(similarity.sigma)
        self.filters = _filters(similarity.measure)
        self.points = [np.ascontiguousarray(a.points, dtype=np.float64)
                       for a in similarity.attenuations]
        self.weights = [np.ascontiguousarray(a.weights, dtype=np.float64)
                        for a in similarity.attenuations]
        radius = int(np.ceil(4.0 * self.sigma)) if self.sigma > 0 else 0
        self._kernel = cv2.getGaussianKernel(2 * radius + 1, self.sigma, cv2.CV_64F) \
            if radius else None
        pad = radius + 3
        self.cameras: dict[str, _Camera] = {}
        for c in similarity.camera_names:
            rois = [(i, v[c].roi) for i, v in enumerate(similarity.views) if c in v]
            if not rois:
                continue
            P, area = similarity._depth[c]
            cam = _Camera(np.ascontiguousarray(P, dtype=np.float64), area, rois, pad, {})
            self.cameras[c] = cam
            if initial is not None:
                totals = []
                for k in range(len(similarity.candidate_names[c])):
                    cam.frame_parts = self._frame_parts(similarity, c, rois, k)
                    totals.append(sum(self._camera(cam, initial, False)[0].values()))
                similarity.chosen[c] = int(np.argmax(totals))
            cam.frame_parts = self._frame_parts(similarity, c, rois, similarity.chosen[c])

    @staticmethod
    def _frame_parts(similarity: DrrSimilarity, c: str, rois: list[tuple[int, Roi]], k: int
                     ) -> dict[int, list[tuple[np.ndarray, float]]]:
        return {i: [_centred(a, similarity.views[i][c].roi)
                    for a, _ in similarity.views[i][c].candidates[k]] for i, _ in rois}

    def _blur(self, image: np.ndarray) -> np.ndarray:
        if self._kernel is None:
            return image
        return cv2.sepFilter2D(image, cv2.CV_64F, self._kernel, self._kernel,
                               borderType=cv2.BORDER_CONSTANT)

    def _render(self, cam: _Camera, poses: Sequence[np.ndarray]) -> np.ndarray:
        blocks = np.zeros((BLOCKS, *cam.shape))
        for i, tf in enumerate(poses):
            M = np.ascontiguousarray(cam.P @ np.asarray(tf, dtype=np.float64))
            _splat_blocks(self.points[i], self.weights[i], M, cam.area, float(cam.x0),
                          float(cam.y0), blocks)
        canvas = blocks[0].copy()
        for b in range(1, BLOCKS):
            canvas += blocks[b]
        return self._blur(canvas)

    def _camera(self, cam: _Camera, poses: Sequence[np.ndarray], grad: bool
                ) -> tuple[dict[int, float], list[np.ndarray] | None]:
        """Per bone seen, its correlation in this camera; with ``grad`` the adjoints."""
        blurred = self._render(cam, poses)
        parts = [_correlate(blurred, k) for k in self.filters]
        adjoints = [np.zeros(cam.shape) for _ in parts] if grad else None
        scores: dict[int, float] = {}
        scale = 1.0 / len(parts)
        for i, (rows, cols) in cam.rois:
            scores[i] = 0.0
            for k, (a, na) in enumerate(cam.frame_parts[i]):
                adjoint = adjoints[k] if adjoints is not None else parts[k]
                scores[i] += scale * _roi_correlation(parts[k], rows.start, cols.start, a, na,
                                                      scale, adjoint, grad)
        return scores, adjoints

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Return the summed correlations of every bone and camera (module docstring)."""
        return float(sum(sum(self._camera(cam, poses, False)[0].values())
                         for cam in self.cameras.values()))

    def camera_scores(self, poses: Sequence[np.ndarray]) -> list[dict[str, float]]:
        """Per bone, its correlation in each camera that sees it (each in [-1, 1])."""
        out: list[dict[str, float]] = [{} for _ in range(self.n_bones)]
        for c, cam in self.cameras.items():
            for i, score in self._camera(cam, poses, False)[0].items():
                out[i][c] = score
        return out

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the value and its ``(n_bones, 6)`` gradient (:mod:`.objective`)."""
        grad = np.zeros((self.n_bones, 6))
        total = 0.0
        partial = np.zeros((BLOCKS, 6))
        for cam in self.cameras.values():
            scores, adjoints = self._camera(cam, poses, True)
            total += sum(scores.values())
            back = np.zeros(cam.shape)
            for kernel, adj in zip(self.filters, adjoints or [], strict=True):
                back += adj if kernel is None else _correlate(adj, -kernel)
            back = self._blur(back)
            for i, tf in enumerate(poses):
                tf = np.asarray(tf, dtype=np.float64)
                M = np.ascontiguousarray(cam.P @ tf)
                centre = tf[:3, :3] @ self.centroids[i] + tf[:3, 3]
                _gather_blocks(self.points[i], self.weights[i], M, cam.jacobian,
                               np.ascontiguousarray(tf[:3, :3]), np.ascontiguousarray(tf[:3, 3]),
                               centre, cam.area, float(cam.x0), float(cam.y0), back, partial)
                for b in range(BLOCKS):
                    grad[i] += partial[b]
        return total, grad
