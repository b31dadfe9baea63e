"""Landmarks that the template predictor follows, per bone.

A trial may list landmarks per bone (``[bones.NAME] landmarks``, model points, mm): they are
used as given. Otherwise :func:`select_landmarks` picks them automatically, once, in the
first tracked frame, by this rule:

1. Candidates are model points of the bone: its mesh vertices and the nodes inside the
   mesh of its signed distance field grid (:func:`fluorotrack.models.sdf.bone_sdf`), half
   of at most ``max_candidates`` from each, evenly sub-sampled; they are projected into
   every view through the first good frame's registered pose. X-rays see through the bone,
   so internal structure (trabecular texture, cortical walls seen edge-on) counts as much
   as the outline.
2. In each view, a candidate's *distinctiveness* is the Shi-Tomasi corner response
   (smallest eigenvalue of the structure tensor over a block of half the template side,
   :func:`~fluorotrack.imaging.templates.corner_response`) at its projection, divided by the
   99th percentile of that response inside the bone's projected silhouette; it is then
   multiplied by ``1 - f``, ``f`` the fraction of the template window covered by *other*
   bones' silhouettes (a template that sees another bone would follow that bone too).
   Candidates whose template leaves the image, or whose projection lies inside another
   bone's silhouette, score 0.
3. A candidate's score is the smallest of its per-view scores, so a landmark must be
   distinctive in *both* views. A 3D feature (a dense spot, a corner of the bone) projects
   onto distinctive pixels in both views only near its true position, so the minimum over
   views favours model points at real features: their two templates follow the same
   feature, which keeps the pair epipolar-consistent.
4. Landmarks are taken greedily by decreasing score; a candidate whose projection is within
   one template side of an already chosen landmark in any view is skipped. At most
   ``n_landmarks`` are taken; candidates scoring below ``min_score`` are never taken.

The result is deterministic for given images and poses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.geometry.transforms import apply_transform
from fluorotrack.imaging.templates import corner_response
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.sdf import bone_sdf


def silhouette_mask(bone: BoneModel, tf_world_bone: np.ndarray, camera: Camera) -> np.ndarray:
    """Return the bone's projected silhouette in ``camera`` as a boolean image.

    Parameters
    ----------
    bone : BoneModel
        The bone.
    tf_world_bone : (4, 4) array_like
        Its pose.
    camera : Camera
        The view.

    Returns
    -------
    (height, width) bool ndarray
        True on pixels covered by the projection of any of the mesh's triangles.
    """
    uv = camera.project(apply_transform(np.asarray(tf_world_bone, float), bone.vertices))
    mask = np.zeros((camera.height, camera.width), dtype=np.uint8)
    shift = 4  # sub-pixel bits of cv2.fillPoly
    pts = np.round(uv * (1 << shift)).astype(np.int64)
    lim = np.iinfo(np.int32).max // 2
    pts = np.clip(pts, -lim, lim).astype(np.int32)
    # One call per triangle: a single cv2.fillPoly over all of them would apply an
    # even-odd rule where front and back faces overlap.
    for tri in pts[bone.faces]:
        cv2.fillConvexPoly(mask, tri, 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


def _candidates(bone: BoneModel, max_candidates: int) -> np.ndarray:
    half = max(1, max_candidates // 2)
    step = max(1, int(np.ceil(bone.vertices.shape[0] / half)))
    surface = bone.vertices[::step]
    sdf = bone_sdf(bone)
    ijk = np.argwhere(sdf.values <= 0.0)
    step = max(1, int(np.ceil(ijk.shape[0] / half)))
    inner = sdf.origin + sdf.spacing * ijk[::step].astype(np.float64)
    return np.concatenate([surface, inner], axis=0)


def select_landmarks(
    bone: BoneModel,
    tf_world_bone: np.ndarray,
    cameras: Mapping[str, Camera],
    images: Mapping[str, np.ndarray],
    template_px: Mapping[str, int],
    *,
    others: Mapping[str, tuple[BoneModel, np.ndarray]] | None = None,
    n_landmarks: int = 8,
    max_candidates: int = 4000,
    min_score: float = 0.05,
) -> np.ndarray:
    """Pick landmarks on a bone whose projections are distinctive in every view.

    The rule is in the module docstring.

    Parameters
    ----------
    bone : BoneModel
        The bone.
    tf_world_bone : (4, 4) array_like
        Its registered pose in the frame of ``images``.
    cameras : mapping of str to Camera
        The views.
    images : mapping of str to (H, W) array
        The frame's image per camera (the same pixel frame as the camera).
    template_px : mapping of str to int
        Template side per camera, px.
    others : mapping of str to (BoneModel, (4, 4) array), optional
        The other bones of the trial and their poses (their silhouettes lower the score).
    n_landmarks : int, optional
        Most landmarks returned.
    max_candidates : int, optional
        Most mesh vertices considered.
    min_score : float, optional
        Smallest score accepted.

    Returns
    -------
    (K, 3) ndarray
        Landmarks in model coordinates (mesh vertices or interior points), mm, best
        first (``K <= n_landmarks``; may be fewer than three when the bone shows too
        little structure).
    """
    tf = np.asarray(tf_world_bone, dtype=np.float64)
    responses = {n: _response(images[n], template_px[n]) for n in cameras}
    own = {n: silhouette_mask(bone, tf, cam) for n, cam in cameras.items()}
    other = {n: _union([silhouette_mask(b, t, cam) for b, t in (others or {}).values()],
                       own[n].shape) for n, cam in cameras.items()}
    return _select(bone, tf, cameras, responses, own, other, template_px,
                   n_landmarks=n_landmarks, max_candidates=max_candidates, min_score=min_score)


def select_landmarks_for_bones(
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, np.ndarray],
    cameras: Mapping[str, Camera],
    images: Mapping[str, np.ndarray],
    template_px: Mapping[str, int],
    *,
    names: Sequence[str] | None = None,
    n_landmarks: int = 8,
    max_candidates: int = 4000,
    min_score: float = 0.05,
) -> dict[str, np.ndarray]:
    """Pick landmarks for several bones of one frame (:func:`select_landmarks` for each).

    The corner response of each image and each bone's silhouette are computed once.

    Parameters
    ----------
    bones : mapping of str to BoneModel
        Bone models (at least those in ``poses``).
    poses : mapping of str to (4, 4) array
        Registered poses of the bones in view in this frame: each lowers the score of the
        other bones' candidates it covers.
    cameras, images, template_px
        As in :func:`select_landmarks`.
    names : sequence of str, optional
        Bones to pick landmarks for (default: every bone in ``poses``).
    n_landmarks, max_candidates, min_score
        As in :func:`select_landmarks`.

    Returns
    -------
    dict of str to (K, 3) ndarray
        Landmarks per bone of ``names``.
    """
    responses = {n: _response(images[n], template_px[n]) for n in cameras}
    masks = {b: {n: silhouette_mask(bones[b], poses[b], cam) for n, cam in cameras.items()}
             for b in poses if b in bones}
    out = {}
    for name in poses if names is None else names:
        bone = bones[name]
        tf = np.asarray(poses[name], dtype=np.float64)
        own = masks[name]
        other = {n: _union([masks[b][n] for b in masks if b != name], own[n].shape)
                 for n in cameras}
        out[name] = _select(bone, tf, cameras, responses, own, other, template_px,
                            n_landmarks=n_landmarks, max_candidates=max_candidates,
                            min_score=min_score)
    return out


def _response(image: np.ndarray, size: int) -> np.ndarray:
    return corner_response(image, block_size=max(3, int(size) // 2), sigma=1.0)


def _union(masks: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    out = np.zeros(shape, dtype=np.float32)
    for m in masks:
        out[m] = 1.0
    return out


def _select(
    bone: BoneModel,
    tf: np.ndarray,
    cameras: Mapping[str, Camera],
    responses: Mapping[str, np.ndarray],
    own: Mapping[str, np.ndarray],
    other: Mapping[str, np.ndarray],
    template_px: Mapping[str, int],
    *,
    n_landmarks: int,
    max_candidates: int,
    min_score: float,
) -> np.ndarray:
    candidates = _candidates(bone, max_candidates)
    points = apply_transform(tf, candidates)
    score = np.full(candidates.shape[0], np.inf)
    uv_views: list[np.ndarray] = []
    for name, cam in cameras.items():
        size = int(template_px[name])
        r = size // 2
        uv = cam.project(points)
        uv_views.append(uv)
        response = responses[name]
        inside = response[own[name]]
        norm = float(np.percentile(inside, 99.0)) if inside.size else 0.0
        if norm <= 0:
            return np.zeros((0, 3))
        covered = cv2.boxFilter(other[name], -1, (size, size), normalize=True,
                                borderType=cv2.BORDER_CONSTANT)
        iu = np.round(uv[:, 0]).astype(np.int64)
        iv = np.round(uv[:, 1]).astype(np.int64)
        h, w = response.shape
        ok = (iu - r >= 0) & (iv - r >= 0) & (iu + r <= w - 1) & (iv + r <= h - 1)
        view_score = np.zeros(candidates.shape[0])
        ok[ok] &= other[name][iv[ok], iu[ok]] == 0
        view_score[ok] = (
            np.minimum(response[iv[ok], iu[ok]] / norm, 1.0) * (1.0 - covered[iv[ok], iu[ok]])
        )
        score = np.minimum(score, view_score)
    order = np.argsort(-score, kind="stable")
    chosen: list[int] = []
    for idx in order:
        if score[idx] < min_score or len(chosen) >= n_landmarks:
            break
        too_close = False
        for uv, name in zip(uv_views, cameras, strict=True):
            if chosen:
                d = np.linalg.norm(uv[chosen] - uv[idx], axis=1)
                if np.any(d < template_px[name]):
                    too_close = True
                    break
        if not too_close:
            chosen.append(int(idx))
    return candidates[chosen].copy()
