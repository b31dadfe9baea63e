"""The ``drr`` term with its analytic gradient: splat, blur, correlate, and their adjoints.

Model
-----
The finite-difference path's objective (:class:`~.drr_similarity.DrrSimilarity`): bone
``i``'s ROI in camera ``c`` holds its own DRR at its current pose plus its neighbours' at
*context* poses held fixed (:meth:`DrrTerm.set_context`). Each ROI has its own canvas,
padded by the blur's support plus 3 px so that a point leaving the canvas cannot reach the
ROI. With ``G_sigma`` the Gaussian and ``D_k`` the Sobel derivatives (both with zero borders
on the canvas) the model's parts over the ROI are
``q_ick = crop(D_k G_sigma (S_i(tf_i) + S_context))``; the value is ::

    v = sum_i sum_c (1 / K) sum_k r(a_ick, q_ick),   r(a, q) = <a, q~> / (|a| |q~|)

over the ROI's pixels in use (:mod:`.drr_masks`), ``a`` the frame's part centred over them
(the intensity candidate chosen at the initial poses), ``q~`` the part centred over them;
``K = 2`` for gradient correlation (x and y Sobel), ``K = 1`` and ``D = I`` for NCC.

Gradient
--------
Reverse mode, per camera:

1. ``dr/dq = m (a / (|a| |q~|) - r q~ / |q~|^2)`` (``m`` the pixels in use; the centring
   drops out because ``a`` has zero mean over them), into adjoint canvases ``A_k``;
2. the adjoint of a linear filter with zero borders is the correlation with the flipped
   kernel: ``D_k^T = -D_k`` (antisymmetric Sobel kernels), ``G^T = G`` (symmetric), so
   ``W = G_sigma sum_k -D_k A_k`` = ``dv/dS``;
3. the splat puts ``a_n = w_n fx fy / z_n^2`` at ``(u_n, v_n)`` with bilinear weights, so
   ``dv/d(point n)`` is a *gather*: ``b = bilinear(W, u, v)``, ``dv/du = a_n dbilinear/du``,
   ``dv/dz = -2 a_n b / z``; through the projection ``[u z, v z, z] = P X`` this is
   ``dv/dX = (dv/du (P_0 - u P_2) + dv/dv (P_1 - v P_2)) / z + dv/dz P_2``;
4. the pose: ``(sum_n f_n, sum_n (X_n - c_i) x f_n)``
   (:func:`~.objective.point_pose_gradient`); only bone ``i`` moves its ROI's terms.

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
from fluorotrack.registration.drr_render import _splat, cell_values, project_point, splat_cell
from fluorotrack.registration.drr_similarity import DrrSimilarity

#: Point blocks of the numba kernels (fixed, so results do not depend on the threads).
BLOCKS = 8


@numba.njit(cache=True, parallel=True)
def _splat_blocks(points, weights, M, area, x0, y0, out):  # noqa: ANN001, ANN202
    """Bilinear splat of world-from-model ``M`` points into ``out[block]`` (BLOCKS, H, W).

    Each block is the renderer's own splat (:func:`~.drr_render._splat`) of its share of points.
    """
    nb = out.shape[0]
    n = points.shape[0]
    chunk = (n + nb - 1) // nb
    for b in numba.prange(nb):
        lo, hi = b * chunk, min(n, (b + 1) * chunk)
        _splat(points[lo:hi], weights[lo:hi], M, area, x0, y0, out[b])


@numba.njit(cache=True, parallel=True)
def _gather_blocks(points, weights, M, P, R, t, centre, area, x0, y0, W, out):  # noqa: ANN001, ANN202
    """Pose gradient (6,) per block of ``sum_n W`` at each splatted point (module docstring).

    ``M`` = P_depth @ pose (model points to ``[u z, v z, z]``), ``P`` = P_depth[:, :3] (its
    world-point Jacobian), ``R, t`` the pose (model to world), ``centre`` the rotation centre
    (world), ``out`` (BLOCKS, 6). The splat's cells and edge rule (``W`` is 0 off the
    canvas), so this is its exact adjoint.
    """
    nb = out.shape[0]
    h, w = W.shape
    n = points.shape[0]
    chunk = (n + nb - 1) // nb
    for b in numba.prange(nb):
        acc = np.zeros(6)
        for k in range(b * chunk, min(n, (b + 1) * chunk)):
            x, y, z = points[k, 0], points[k, 1], points[k, 2]
            u, v, d = project_point(M, x, y, z, x0, y0)
            if d <= 1e-6:
                continue
            iu, iv, fu, fv, hit = splat_cell(u, v, w, h)
            if not hit:
                continue
            uf = u + x0
            vf = v + y0
            a = weights[k] * area / (d * d)
            w00, w01, w10, w11 = cell_values(W, iu, iv)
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
def _roi_correlation(part, r0, c0, a, m, na, scale, adjoint, grad):  # noqa: ANN001, ANN202
    """Pearson correlation ``r`` of ``a`` with ``part``'s ROI over the pixels ``m == 1``.

    ``a`` is the frame part, centred over those pixels and 0 elsewhere (norm ``na``); with
    ``grad``, adds ``scale * dr/dq`` (module docstring, step 1) to ``adjoint``'s ROI. Plain
    loops: no BLAS call (whose threads oversubscribe a loaded machine).
    """
    h, w = a.shape
    total = 0.0
    count = 0.0
    for y in range(h):
        for x in range(w):
            total += m[y, x] * part[r0 + y, c0 + x]
            count += m[y, x]
    if count <= 0.0:
        return 0.0
    mean = total / count
    qq = 0.0
    aq = 0.0
    for y in range(h):
        for x in range(w):
            q = part[r0 + y, c0 + x] - mean
            qq += m[y, x] * q * q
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
                adjoint[r0 + y, c0 + x] += m[y, x] * (
                    ca * a[y, x] - cq * (part[r0 + y, c0 + x] - mean))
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


def _centred(part: np.ndarray, roi: Roi, index: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray, float]:
    """Return a frame part on the ROI's grid (0 off the pixels in use), the mask, its norm."""
    values = np.asarray(part, dtype=np.float64).ravel()
    mask = np.zeros(roi.height * roi.width)
    if index is None:
        mask[:] = 1.0
        index = np.arange(roi.height * roi.width)
    mask[index] = 1.0
    a = np.zeros(roi.height * roi.width)
    a[index] = values - values.mean()  # centred in float64: dr/dq needs no centring term
    shape = (roi.height, roi.width)
    return a.reshape(shape), mask.reshape(shape), float(np.sqrt((a * a).sum()))


class _View:
    """Bone ``bone``'s ROI in one camera: its padded canvas, frame parts and context."""

    def __init__(self, bone: int, roi: Roi, pad: int, P: np.ndarray, area: float) -> None:
        self.bone = bone
        self.P = P
        self.jacobian = np.ascontiguousarray(P[:, :3])
        self.area = area
        self.x0 = roi.x0 - pad
        self.y0 = roi.y0 - pad
        self.shape = (roi.height + 2 * pad, roi.width + 2 * pad)
        self.r0 = self.c0 = pad
        self.frame_parts: list[tuple[np.ndarray, np.ndarray, float]] = []
        self.context: list[np.ndarray] = []
        self.last: tuple[bytes, list[np.ndarray]] | None = None  # (pose bytes, its parts)


class DrrTerm:
    """The ``drr`` similarity of a frame as a :class:`~.objective.Term` (module docstring).

    Parameters
    ----------
    similarity : DrrSimilarity
        Supplies the ROIs, the frame's parts of the intensity candidates, the bones'
        attenuation points, the cameras' depth projections, the blur and the measure. Every
        bone must have attenuation points (a CT volume).
    centroids : sequence of (3,) arrays
        Each bone's centroid in its own coordinates (the gradient's rotation centres).
    context : sequence of (4, 4) arrays
        Poses of the neighbours seen in each bone's ROIs (:meth:`set_context`).
    choose : bool, optional
        Choose each camera's intensity candidate at the ``context`` poses: the one whose
        summed correlation over the bones' ROIs is highest (as
        :class:`~.drr_similarity.DrrSimilarity` does), recorded in ``similarity.chosen``;
        False: use ``similarity.chosen``.
    """

    def __init__(self, similarity: DrrSimilarity, centroids: Sequence[np.ndarray],
                 context: Sequence[np.ndarray], *, choose: bool = True) -> None:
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
        self.views: dict[str, list[_View]] = {}
        for c in similarity.camera_names:
            P, area = similarity._depth[c]
            P = np.ascontiguousarray(P, dtype=np.float64)
            self.views[c] = [_View(i, v[c].roi, radius + 3, P, area)
                             for i, v in enumerate(similarity.views) if c in v]
        self.set_context(context)
        for c, views in self.views.items():
            if choose:
                similarity.chosen[c] = self._choose(similarity, c, views, context)
            for view in views:
                view.frame_parts = self._frame_parts(similarity, c, view, similarity.chosen[c])

    @staticmethod
    def _frame_parts(similarity: DrrSimilarity, c: str, view: _View, k: int
                     ) -> list[tuple[np.ndarray, np.ndarray, float]]:
        v = similarity.views[view.bone][c]
        return [_centred(a, v.roi, getattr(v, "index", None)) for a, _ in v.candidates[k]]

    def _choose(self, similarity: DrrSimilarity, c: str, views: list[_View],
                poses: Sequence[np.ndarray]) -> int:
        totals = np.zeros(len(similarity.candidate_names[c]))
        for view in views:
            parts = self._parts(view, poses[view.bone])
            for k in range(totals.size):
                for (a, m, na), part in zip(self._frame_parts(similarity, c, view, k), parts,
                                            strict=True):
                    totals[k] += _roi_correlation(part, view.r0, view.c0, a, m, na, 1.0,
                                                  part, False) / len(parts)
        return int(np.argmax(totals))

    def _blur(self, image: np.ndarray) -> np.ndarray:
        if self._kernel is None:
            return image
        return cv2.sepFilter2D(image, cv2.CV_64F, self._kernel, self._kernel,
                               borderType=cv2.BORDER_CONSTANT)

    def _splat(self, view: _View, bones: Sequence[tuple[int, np.ndarray]]) -> np.ndarray:
        blocks = np.zeros((BLOCKS, *view.shape))
        for i, tf in bones:
            M = np.ascontiguousarray(view.P @ np.asarray(tf, dtype=np.float64))
            _splat_blocks(self.points[i], self.weights[i], M, view.area, float(view.x0),
                          float(view.y0), blocks)
        canvas = blocks[0].copy()
        for b in range(1, BLOCKS):
            canvas += blocks[b]
        return self._blur(canvas)

    def set_context(self, poses: Sequence[np.ndarray]) -> None:
        """Render every bone's neighbours at ``poses`` into its ROIs (held fixed after)."""
        for views in self.views.values():
            for view in views:
                others = [(j, tf) for j, tf in enumerate(poses) if j != view.bone]
                blurred = self._splat(view, others)
                view.context = [_correlate(blurred, k) for k in self.filters]
                view.last = None

    def _parts(self, view: _View, tf: np.ndarray) -> list[np.ndarray]:
        """Return the model's filtered parts at ``tf``.

        The last pose's parts are kept: the solver asks for the value and then for the
        gradient at the same pose.
        """
        key = np.asarray(tf, dtype=np.float64).tobytes()
        if view.last is not None and view.last[0] == key:
            return view.last[1]
        blurred = self._splat(view, [(view.bone, tf)])
        parts = [_correlate(blurred, k) + ctx for k, ctx in zip(self.filters, view.context,
                                                                 strict=True)]
        view.last = (key, parts)
        return parts

    def _score(self, view: _View, tf: np.ndarray, grad: bool
               ) -> tuple[float, list[np.ndarray] | None]:
        """Return the bone's correlation in this view; with ``grad`` the adjoint parts."""
        parts = self._parts(view, tf)
        adjoints = [np.zeros(view.shape) for _ in parts] if grad else None
        scale = 1.0 / len(parts)
        score = 0.0
        for k, (a, m, na) in enumerate(view.frame_parts):
            adjoint = adjoints[k] if adjoints is not None else parts[k]
            score += scale * _roi_correlation(parts[k], view.r0, view.c0, a, m, na, scale,
                                              adjoint, grad)
        return score, adjoints

    def value(self, poses: Sequence[np.ndarray]) -> float:
        """Return the summed correlations of every bone and camera (module docstring)."""
        return float(sum(self._score(view, poses[view.bone], False)[0]
                         for views in self.views.values() for view in views))

    def camera_scores(self, poses: Sequence[np.ndarray]) -> list[dict[str, float]]:
        """Per bone, its correlation in each camera that sees it (each in [-1, 1])."""
        out: list[dict[str, float]] = [{} for _ in range(self.n_bones)]
        for c, views in self.views.items():
            for view in views:
                out[view.bone][c] = self._score(view, poses[view.bone], False)[0]
        return out

    def value_and_grad(self, poses: Sequence[np.ndarray]) -> tuple[float, np.ndarray]:
        """Return the value and its ``(n_bones, 6)`` gradient (:mod:`.objective`)."""
        grad = np.zeros((self.n_bones, 6))
        total = 0.0
        partial = np.zeros((BLOCKS, 6))
        for views in self.views.values():
            for view in views:
                i = view.bone
                tf = np.asarray(poses[i], dtype=np.float64)
                score, adjoints = self._score(view, tf, True)
                total += score
                back = np.zeros(view.shape)
                for kernel, adj in zip(self.filters, adjoints or [], strict=True):
                    back += adj if kernel is None else _correlate(adj, -kernel)
                back = self._blur(back)
                M = np.ascontiguousarray(view.P @ tf)
                centre = tf[:3, :3] @ self.centroids[i] + tf[:3, 3]
                _gather_blocks(self.points[i], self.weights[i], M, view.jacobian,
                               np.ascontiguousarray(tf[:3, :3]), np.ascontiguousarray(tf[:3, 3]),
                               centre, view.area, float(view.x0), float(view.y0), back, partial)
                for b in range(BLOCKS):
                    grad[i] += partial[b]
        return total, grad
