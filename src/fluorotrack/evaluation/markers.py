"""Marker-based truth, as in the paper's accuracy experiment.

Each bone carries metal beads whose model coordinates are known (``markers/<bone>.csv``, an
XMALab frame-spec CSV). In each frame:

1. every bead of every bone is predicted in every view from a pose (which serves only to
   find the beads; the truth pose is fitted to the beads alone). Up to three predictions are
   tried in turn until one finds all of a bone's beads, and the fit with the most beads
   (then the lowest residual) is kept: the evaluated result's pose of this frame, the
   constant-velocity extrapolation of the bone's fits in the two previous frames, and its
   latest fit (the trial's ``initial_pose`` before the first fit);
2. beads are detected within ``gate_px`` of the predictions
   (:func:`fluorotrack.imaging.beads.detect_beads`, on the predictions' bounding box) and
   mapped to corrected pixels where the camera has a trapezoid correction;
3. predictions and detections are matched one to one by least total distance
   (:func:`scipy.optimize.linear_sum_assignment`) within ``gate_px``, beads matched in two
   views or more are triangulated with the trial cameras, and each bone's pose is the Kabsch
   fit (:func:`fluorotrack.geometry.rigid_fit.fit_rigid`) of its beads' model coordinates to
   them, dropping the worst bead while a residual exceeds ``max_residual_mm``;
4. the matching and fit are repeated once with predictions from that fit and the tighter
   ``refine_gate_px``, which removes the wrong matches a poor first prediction allows.

The fit residuals (mm) and bead reprojection errors (px) are reported. A bone with fewer
than three consistent beads gets no truth pose in that frame (listed in ``unfitted``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera
from fluorotrack.geometry.homography import apply_homography
from fluorotrack.geometry.rigid_fit import fit_rigid
from fluorotrack.geometry.transforms import apply_transform, invert_transform
from fluorotrack.geometry.triangulation import reprojection_rms, triangulate
from fluorotrack.imaging.beads import detect_beads


@dataclass(frozen=True)
class MarkerFit:
    """The marker-based pose of one bone in one frame.

    Attributes
    ----------
    frame : int
        Frame index.
    bone : str
        Bone name.
    tf_world_bone : (4, 4) array of float
        Fitted pose (model to world mm).
    n_beads : int
        Beads triangulated and used in the fit.
    residuals_mm : (n_beads,) array of float
        Distances between fitted and triangulated bead positions.
    rms_mm : float
        RMS of ``residuals_mm``.
    reprojection_px : (n_beads,) array of float
        RMS reprojection error of each triangulated bead over the views that saw it.
    """

    frame: int
    bone: str
    tf_world_bone: np.ndarray
    n_beads: int
    residuals_mm: np.ndarray
    rms_mm: float
    reprojection_px: np.ndarray


@dataclass
class MarkerTruth:
    """Marker-based truth of a trial.

    Attributes
    ----------
    poses : dict of str to dict of int to (4, 4) array
        ``tf_world_bone`` per bone and frame (frames without a fit are absent).
    fits : list of MarkerFit
        One per fitted (frame, bone).
    unfitted : dict of str to list of int
        Per bone, the frames where fewer than three beads could be triangulated.
    """

    poses: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    fits: list[MarkerFit] = field(default_factory=list)
    unfitted: dict[str, list[int]] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Return the fit residual statistics per bone and overall (mm, px)."""
        out: dict[str, Any] = {"bones": {}}
        everything = [f for f in self.fits]
        for bone in self.poses:
            fits = [f for f in everything if f.bone == bone]
            out["bones"][bone] = _residual_stats(fits) | {
                "frames": len(fits),
                "unfitted": list(self.unfitted.get(bone, [])),
            }
        out.update(_residual_stats(everything))
        return out


def _residual_stats(fits: Sequence[MarkerFit]) -> dict[str, float]:
    res = np.concatenate([f.residuals_mm for f in fits]) if fits else np.zeros(0)
    rep = np.concatenate([f.reprojection_px for f in fits]) if fits else np.zeros(0)
    nan = float("nan")
    return {
        "residual_rms_mm": float(np.sqrt(np.mean(res**2))) if res.size else nan,
        "residual_max_mm": float(res.max()) if res.size else nan,
        "reprojection_rms_px": float(np.sqrt(np.mean(rep**2))) if rep.size else nan,
    }


def bead_radius_px(camera: Camera, points_world: np.ndarray, diameter_mm: float) -> np.ndarray:
    """Return the expected image radius (pixels) of beads of ``diameter_mm`` at ``points_world``.

    Uses the pinhole magnification ``f / depth`` with ``f`` the mean focal length of ``K``
    and ``depth`` the distance from the source along the principal axis.
    """
    k, r, t = camera.krt()
    depth = (np.asarray(points_world, dtype=np.float64) @ r.T + t)[:, 2]
    focal = 0.5 * (k[0, 0] + k[1, 1])
    return 0.5 * diameter_mm * focal / np.abs(depth)


def match_beads(
    predicted: np.ndarray, detected: np.ndarray, gate_px: float
) -> np.ndarray:
    """Match predicted bead pixels to detections, one to one, within a gate.

    Parameters
    ----------
    predicted : (M, 2) array of float
        Predicted pixels (NaN rows are never matched).
    detected : (N, 2) array of float
        Detected bead centres.
    gate_px : float
        Largest accepted distance between a prediction and its detection.

    Returns
    -------
    (M, 2) array of float
        The matched detection of each prediction, NaN where none.
    """
    predicted = np.asarray(predicted, dtype=np.float64)
    detected = np.asarray(detected, dtype=np.float64).reshape(-1, 2)
    out = np.full(predicted.shape, np.nan)
    if detected.shape[0] == 0 or predicted.shape[0] == 0:
        return out
    dist = np.linalg.norm(predicted[:, None, :] - detected[None, :, :], axis=2)
    big = 1e6 * (gate_px + 1.0)
    cost = np.where(np.isfinite(dist) & (dist <= gate_px), dist, big)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] < big
    out[rows[ok]] = detected[cols[ok]]
    return out


def _detect_near(
    image: np.ndarray, uv: np.ndarray, radius_px: tuple[float, float], gate_px: float
) -> np.ndarray:
    """Detect beads only within ``gate_px`` of the predicted pixels ``uv``.

    The search runs on the bounding box of the predictions (plus a margin for the
    detector's support), which is much faster than the whole frame.
    """
    image = np.asarray(image)
    height, width = image.shape
    finite = uv[np.all(np.isfinite(uv), axis=1)]
    if finite.size == 0:
        return np.zeros((0, 2))
    margin = gate_px + 4.0 * radius_px[1]
    lo = np.clip(np.floor(finite.min(axis=0) - margin), 0, [width, height]).astype(int)
    hi = np.clip(np.ceil(finite.max(axis=0) + margin) + 1, 0, [width, height]).astype(int)
    if np.any(hi - lo < 3):
        return np.zeros((0, 2))
    crop = image[lo[1] : hi[1], lo[0] : hi[0]]
    vv, uu = np.mgrid[lo[1] : hi[1], lo[0] : hi[0]]
    near = np.zeros(crop.shape, dtype=bool)
    for u, v in finite:
        near |= (uu - u) ** 2 + (vv - v) ** 2 <= gate_px**2
    found = detect_beads(crop, radius_px=radius_px, dark=True, mask=near)
    return np.asarray(found, dtype=np.float64).reshape(-1, 2) + lo


def fit_marker_frame(
    frame: int,
    images: Mapping[str, np.ndarray],
    cameras: Mapping[str, Camera],
    beads_model: Mapping[str, np.ndarray],
    predicted_poses: Mapping[str, np.ndarray],
    *,
    bead_diameter_mm: float,
    gate_px: float = 30.0,
    refine_gate_px: float = 3.0,
    max_residual_mm: float = 0.5,
    trapezoids: Mapping[str, np.ndarray | None] | None = None,
) -> tuple[dict[str, MarkerFit], list[str]]:
    """Fit the marker-based pose of every bone in one frame.

    Parameters
    ----------
    frame : int
        Frame index (stored in the fits).
    images : mapping of camera name to (H, W) array
        The frame's image in each view (raw detector pixels).
    cameras : mapping of camera name to Camera
        Calibrated cameras (their ``P`` maps to corrected pixels when a trapezoid is given).
    beads_model : mapping of bone name to (M, 3) array
        Bead centres in each bone's model coordinates, mm.
    predicted_poses : mapping of bone name to (4, 4) array
        Pose used to predict where each bead projects.
    bead_diameter_mm : float
        Bead diameter, which sets the radius range searched by the detector.
    gate_px : float
        Largest distance between a predicted and a detected bead (first pass).
    refine_gate_px : float
        The same in the second pass, whose predictions come from the first pass's fit.
    max_residual_mm : float
        Largest fit residual of a bead kept in the fit.
    trapezoids : mapping of camera name to (3, 3) array or None, optional
        Raw-to-corrected homography per camera.

    Returns
    -------
    fits : dict of str to MarkerFit
        The bones that could be fitted.
    unfitted : list of str
        The bones with fewer than three triangulated beads.
    """
    trapezoids = trapezoids or {}
    names = [b for b in beads_model if b in predicted_poses]
    cams = list(cameras)
    projections = [cameras[c].P for c in cams]

    def predict(poses: Mapping[str, np.ndarray]) -> np.ndarray:
        if not names:
            return np.zeros((0, 3))
        return np.concatenate(
            [apply_transform(np.asarray(poses[b], dtype=np.float64), beads_model[b]) for b in names]
        )

    first = predict(predicted_poses)
    detections = {}
    for cam_name in cams:
        camera = cameras[cam_name]
        radius = bead_radius_px(camera, first, bead_diameter_mm)
        r_lo = max(0.5, 0.6 * float(radius.min()))
        r_hi = max(r_lo, 1.6 * float(radius.max()))
        homography = trapezoids.get(cam_name)
        predicted_uv = camera.project(first)
        raw_uv = (
            predicted_uv
            if homography is None
            else apply_homography(np.linalg.inv(homography), predicted_uv)
        )
        detected = _detect_near(images[cam_name], raw_uv, (r_lo, r_hi), gate_px)
        if homography is not None and len(detected):
            detected = apply_homography(homography, detected)
        detections[cam_name] = detected

    def match_and_fit(
        poses: Mapping[str, np.ndarray], gate: float
    ) -> tuple[dict[str, MarkerFit], list[str]]:
        world = predict(poses)
        uv = np.stack(
            [match_beads(cameras[c].project(world), detections[c], gate) for c in cams]
        ) if names else np.zeros((len(cams), 0, 2))
        fits: dict[str, MarkerFit] = {}
        unfitted: list[str] = []
        start = 0
        for bone in names:
            count = len(beads_model[bone])
            uv_b = uv[:, start : start + count]
            start += count
            fit = _robust_fit(frame, bone, beads_model[bone], uv_b, projections, max_residual_mm)
            if fit is None:
                unfitted.append(bone)
            else:
                fits[bone] = fit
        return fits, unfitted

    coarse, _ = match_and_fit(predicted_poses, gate_px)
    refined_poses = {
        b: coarse[b].tf_world_bone if b in coarse else predicted_poses[b] for b in names
    }
    return match_and_fit(refined_poses, refine_gate_px)


def _robust_fit(
    frame: int,
    bone: str,
    model: np.ndarray,
    uv: np.ndarray,
    projections: Sequence[np.ndarray],
    max_residual_mm: float,
) -> MarkerFit | None:
    """Triangulate one bone's matched beads and fit its pose, dropping inconsistent beads.

    While the largest fit residual exceeds ``max_residual_mm`` and more than three beads
    remain, the worst bead is dropped and the fit repeated; None when fewer than three beads
    are triangulated or the last fit is still inconsistent.
    """
    points = triangulate(projections, uv)
    ok = np.all(np.isfinite(points), axis=1)
    while ok.sum() >= 3:
        try:
            fit = fit_rigid(model[ok], points[ok])
        except InputError:
            return None
        residuals = np.asarray(fit.residuals, dtype=np.float64)
        if residuals.max() <= max_residual_mm:
            return MarkerFit(
                frame=int(frame),
                bone=bone,
                tf_world_bone=fit.tf_dst_src,
                n_beads=int(ok.sum()),
                residuals_mm=residuals,
                rms_mm=float(fit.rms),
                reprojection_px=np.asarray(
                    reprojection_rms(projections, points[ok], uv[:, ok]), dtype=np.float64
                ),
            )
        if ok.sum() == 3:
            return None
        ok[np.flatnonzero(ok)[int(np.argmax(residuals))]] = False
    return None


def _candidate_poses(
    bone: str,
    k: int,
    fitted: Mapping[int, np.ndarray],
    result_poses: Mapping[str, Mapping[int, np.ndarray]],
    latest: np.ndarray,
) -> list[np.ndarray]:
    """Poses to predict a bone's beads from in frame ``k``, in order of preference."""
    out = []
    if k in result_poses.get(bone, {}):
        out.append(np.asarray(result_poses[bone][k], dtype=np.float64))
    if (k - 1) in fitted and (k - 2) in fitted:
        # constant velocity: the last step repeated
        out.append(fitted[k - 1] @ invert_transform(fitted[k - 2]) @ fitted[k - 1])
    out.append(latest)
    return out


def _improvable(fit: MarkerFit | None, n_model_beads: int) -> bool:
    """Return True while a bone has no fit yet or a fit that misses some of its beads."""
    return fit is None or fit.n_beads < n_model_beads


def marker_truth(
    frames: Mapping[str, Any],
    n_frames: int,
    cameras: Mapping[str, Camera],
    beads_model: Mapping[str, np.ndarray],
    initial_poses: Mapping[str, np.ndarray],
    *,
    bead_diameter_mm: float,
    gate_px: float = 30.0,
    refine_gate_px: float = 3.0,
    max_residual_mm: float = 0.5,
    trapezoids: Mapping[str, np.ndarray | None] | None = None,
    result_poses: Mapping[str, Mapping[int, np.ndarray]] | None = None,
    progress: Any = None,
) -> MarkerTruth:
    """Marker-based truth poses of every bone over a trial.

    Parameters
    ----------
    frames : mapping of camera name to frame source
        Objects with ``read(k) -> (H, W) array`` (:class:`fluorotrack.io.images.FrameSource`).
    n_frames : int
        Frames to process, ``0 .. n_frames - 1``.
    cameras, beads_model, bead_diameter_mm, gate_px, refine_gate_px, max_residual_mm, trapezoids
        As in :func:`fit_marker_frame`.
    initial_poses : mapping of bone name to (4, 4) array
        Prediction of each bone's pose until it has been fitted once.
    result_poses : mapping of bone name to mapping of frame to (4, 4) array, optional
        Poses of the evaluated result, the first prediction tried (only to find and match
        the beads).
    progress : callable, optional
        Called once per frame (e.g. the ``advance`` of :func:`fluorotrack.cli._common.progress`).

    Returns
    -------
    MarkerTruth

    Raises
    ------
    InputError
        If a bone with beads has no initial pose.
    """
    missing = [b for b in beads_model if b not in initial_poses]
    if missing:
        raise InputError(
            f"bones {', '.join(missing)}: no initial_pose to predict the beads from "
            "(set initial_pose in trial.toml)"
        )
    result_poses = result_poses or {}
    latest = {b: np.asarray(initial_poses[b], dtype=np.float64) for b in beads_model}
    truth = MarkerTruth(
        poses={b: {} for b in beads_model}, unfitted={b: [] for b in beads_model}
    )
    for k in range(n_frames):
        candidates = {b: _candidate_poses(b, k, truth.poses[b], result_poses, latest[b])
                      for b in beads_model}  # fmt: skip
        images = {c: frames[c].read(k) for c in cameras}
        best: dict[str, MarkerFit] = {}
        for layer in range(max(len(c) for c in candidates.values())):
            todo = {
                b: c[layer]
                for b, c in candidates.items()
                if layer < len(c) and _improvable(best.get(b), len(beads_model[b]))
            }
            if not todo:
                break
            fits, _ = fit_marker_frame(
                k, images, cameras, {b: beads_model[b] for b in todo}, todo,
                bead_diameter_mm=bead_diameter_mm, gate_px=gate_px,
                refine_gate_px=refine_gate_px, max_residual_mm=max_residual_mm,
                trapezoids=trapezoids,
            )  # fmt: skip
            for bone, fit in fits.items():
                if _improvable(best.get(bone), len(beads_model[bone])) and (
                    bone not in best or (fit.n_beads, -fit.rms_mm)
                    > (best[bone].n_beads, -best[bone].rms_mm)
                ):
                    best[bone] = fit
        for bone in beads_model:
            if bone in best:
                truth.poses[bone][k] = best[bone].tf_world_bone
                truth.fits.append(best[bone])
                latest[bone] = best[bone].tf_world_bone
            else:
                truth.unfitted[bone].append(k)
        if progress is not None:
            progress()
    return truth
