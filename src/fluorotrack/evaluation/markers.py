"""Marker-based truth, as in the paper's accuracy experiment.

Each bone carries metal beads whose model coordinates are known (``markers/<bone>.csv``, an
XMALab frame-spec CSV). In each frame:

1. beads are detected in every view (:func:`fluorotrack.imaging.beads.detect_beads`) and,
   where the camera has a trapezoid correction, mapped to corrected pixels;
2. every bead of every bone is predicted in every view from the bone's previous fitted pose
   (the trial's ``initial_pose`` on the first frame) and matched to a detection by a
   one-to-one assignment of least total distance (:func:`scipy.optimize.linear_sum_assignment`)
   within ``gate_px`` of the prediction;
3. beads matched in two views or more are triangulated with the trial cameras;
4. each bone's pose is the Kabsch fit of its beads' model coordinates to their triangulated
   positions (:func:`fluorotrack.geometry.rigid_fit.fit_rigid`); the fit residuals (mm) and
   the reprojection errors (px) are reported. A bone with fewer than three triangulated beads
   gets no truth pose in that frame.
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
from fluorotrack.geometry.transforms import apply_transform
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


def fit_marker_frame(
    frame: int,
    images: Mapping[str, np.ndarray],
    cameras: Mapping[str, Camera],
    beads_model: Mapping[str, np.ndarray],
    predicted_poses: Mapping[str, np.ndarray],
    *,
    bead_diameter_mm: float,
    gate_px: float = 15.0,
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
        Largest distance between a predicted and a detected bead.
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
    world_pred = {
        b: apply_transform(np.asarray(predicted_poses[b], dtype=np.float64), beads_model[b])
        for b in names
    }
    all_pred = np.concatenate([world_pred[b] for b in names]) if names else np.zeros((0, 3))
    counts = [len(world_pred[b]) for b in names]
    uv = np.full((len(cams), all_pred.shape[0], 2), np.nan)
    for c, cam_name in enumerate(cams):
        camera = cameras[cam_name]
        radius = bead_radius_px(camera, all_pred, bead_diameter_mm)
        r_lo = max(0.5, 0.6 * float(radius.min()))
        r_hi = max(r_lo, 1.6 * float(radius.max()))
        detected = detect_beads(images[cam_name], radius_px=(r_lo, r_hi), dark=True)
        homography = trapezoids.get(cam_name)
        if homography is not None and len(detected):
            detected = apply_homography(homography, detected)
        uv[c] = match_beads(camera.project(all_pred), detected, gate_px)
    projections = [cameras[c].P for c in cams]
    fits: dict[str, MarkerFit] = {}
    unfitted: list[str] = []
    start = 0
    for bone, count in zip(names, counts, strict=True):
        uv_b = uv[:, start : start + count]
        start += count
        points = triangulate(projections, uv_b)
        ok = np.all(np.isfinite(points), axis=1)
        if ok.sum() < 3:
            unfitted.append(bone)
            continue
        try:
            fit = fit_rigid(beads_model[bone][ok], points[ok])
        except InputError:
            unfitted.append(bone)
            continue
        fits[bone] = MarkerFit(
            frame=int(frame),
            bone=bone,
            tf_world_bone=fit.tf_dst_src,
            n_beads=int(ok.sum()),
            residuals_mm=np.asarray(fit.residuals, dtype=np.float64),
            rms_mm=float(fit.rms),
            reprojection_px=np.asarray(
                reprojection_rms(projections, points[ok], uv_b[:, ok]), dtype=np.float64
            ),
        )
    return fits, unfitted


def marker_truth(
    frames: Mapping[str, Any],
    n_frames: int,
    cameras: Mapping[str, Camera],
    beads_model: Mapping[str, np.ndarray],
    initial_poses: Mapping[str, np.ndarray],
    *,
    bead_diameter_mm: float,
    gate_px: float = 15.0,
    trapezoids: Mapping[str, np.ndarray | None] | None = None,
    progress: Any = None,
) -> MarkerTruth:
    """Marker-based truth poses of every bone over a trial.

    Parameters
    ----------
    frames : mapping of camera name to frame source
        Objects with ``read(k) -> (H, W) array`` (:class:`fluorotrack.io.images.FrameSource`).
    n_frames : int
        Frames to process, ``0 .. n_frames - 1``.
    cameras, beads_model, bead_diameter_mm, gate_px, trapezoids
        As in :func:`fit_marker_frame`.
    initial_poses : mapping of bone name to (4, 4) array
        Prediction of each bone's pose on the first frame; later frames are predicted from
        the bone's last fitted pose.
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
    predicted = {b: np.asarray(initial_poses[b], dtype=np.float64) for b in beads_model}
    truth = MarkerTruth(
        poses={b: {} for b in beads_model}, unfitted={b: [] for b in beads_model}
    )
    for k in range(n_frames):
        images = {c: frames[c].read(k) for c in cameras}
        fits, unfitted = fit_marker_frame(
            k,
            images,
            cameras,
            beads_model,
            predicted,
            bead_diameter_mm=bead_diameter_mm,
            gate_px=gate_px,
            trapezoids=trapezoids,
        )
        for bone, fit in fits.items():
            truth.poses[bone][k] = fit.tf_world_bone
            truth.fits.append(fit)
            predicted[bone] = fit.tf_world_bone
        for bone in unfitted:
            truth.unfitted[bone].append(k)
        if progress is not None:
            progress()
    return truth
