"""The options of a calibration and what it found.

:class:`CalibrationOptions` are the settings of
:func:`~fluorotrack.calibration.solve.calibrate`; :class:`CameraCalibration` holds one
camera's projection, trapezoid and residuals, :class:`CalibrationResult` all cameras with
the bead errors and the hold-out figure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fluorotrack.calibration.layout import CalibrationLayout
from fluorotrack.geometry.camera import Camera, reprojection_errors


@dataclass(frozen=True)
class CalibrationOptions:
    """Settings of :func:`calibrate`.

    Parameters
    ----------
    bead_radius_px : (float, float), optional
        Radius range of the beads in the images, pixels. Default: predicted from
        ``bead_diameter_mm`` and the cameras estimated from the reference clicks.
    detection_threshold : float
        Blob response threshold of the detector, robust SDs.
    snap_gate_px : float
        Largest distance from a reference click to the detection it snaps to.
    initial_gate_px : float
        Pairing gate of the first matching round (capped at 45 % of the smallest spacing of
        a placement's projected beads, so that neighbours are not confused).
    final_gate_px : float
        Smallest pairing gate.
    outlier_sigma : float
        Pairs beyond this many robust SDs of the residuals are rejected ...
    min_outlier_px : float
        ... but never those within this distance.
    max_iterations : int
        Matching rounds at most.
    trapezoid : bool
        Estimate the trapezoid correction of tilted detectors.
    min_tilt_deg : float
        Apply the correction only when the detector tilt is at least this. Untilted
        simulated panels calibrate to 0.06-0.22 deg (the principal point is the least
        determined part of ``P``), so smaller tilts are calibration noise and resampling
        the frames would cost more than it gains.
    holdout_folds : int
        Folds of the hold-out figure (0 = none).
    seed : int
        Seed of the fold split.
    """

    bead_radius_px: tuple[float, float] | None = None
    detection_threshold: float = 6.0
    snap_gate_px: float = 8.0
    initial_gate_px: float = 15.0
    final_gate_px: float = 2.0
    outlier_sigma: float = 4.0
    min_outlier_px: float = 0.5
    max_iterations: int = 15
    trapezoid: bool = True
    min_tilt_deg: float = 0.5
    holdout_folds: int = 5
    seed: int = 0


@dataclass(eq=False)
class CameraCalibration:
    """One calibrated camera.

    Attributes
    ----------
    name : str
    width, height : int
        Image size, pixels.
    projection_raw : (3, 4) ndarray
        ``P`` of the raw images.
    projection : (3, 4) ndarray
        ``P`` of the images a trial uses: the corrected ones when ``trapezoid`` is set.
    trapezoid : (3, 3) ndarray or None
        Raw -> corrected homography, or None when not applied.
    tilt_deg : float
        Detector tilt found (angle between detector normal and central ray).
    observations : (N, 2) ndarray of int
        ``(placement index, bead index)`` of each bead used (inliers).
    uv : (N, 2) ndarray
        Their detected raw pixels.
    residuals_px : (N,) ndarray
        Reprojection errors through ``projection`` (in corrected pixels when corrected).
    n_rejected : int
        Pairs rejected as outliers in the last round.
    n_references : int
        Reference clicks used for the first estimate.
    iterations : int
        Matching rounds run.
    """

    name: str
    width: int
    height: int
    projection_raw: np.ndarray
    projection: np.ndarray
    trapezoid: np.ndarray | None
    tilt_deg: float
    observations: np.ndarray
    uv: np.ndarray
    residuals_px: np.ndarray
    n_rejected: int
    n_references: int
    iterations: int

    @property
    def reprojection_rms_px(self) -> float:
        """RMS reprojection error of the beads used, pixels."""
        return float(np.sqrt(np.mean(self.residuals_px**2)))

    @property
    def camera(self) -> Camera:
        """The camera of the (corrected) images a trial uses."""
        return Camera(self.name, self.projection, self.width, self.height)

    @property
    def camera_raw(self) -> Camera:
        """The camera of the raw images (for XMALab, MayaCam, Autoscoper)."""
        return Camera(self.name, self.projection_raw, self.width, self.height)


@dataclass(eq=False)
class CalibrationResult:
    """Cameras and the calibration error.

    Attributes
    ----------
    layout : CalibrationLayout
    cameras : dict of str to CameraCalibration
    bead_points : (B, 3) ndarray
        Known world positions of the beads triangulated, mm.
    bead_triangulated : (B, 3) ndarray
        Their triangulated positions, mm.
    bead_instances : (B, 2) ndarray of int
        ``(placement index, bead index)`` of each.
    holdout_errors_mm : (H,) ndarray
        3D errors of beads triangulated with cameras fitted without their fold.
    detections : dict of str to dict of str to ndarray
        Detected bead centres per camera and placement, raw pixels.
    options : CalibrationOptions
    seconds : float
    notes : list of str
        Things a user should know (folds that could not be fitted, ...).
    """

    layout: CalibrationLayout
    cameras: dict[str, CameraCalibration]
    bead_points: np.ndarray
    bead_triangulated: np.ndarray
    bead_instances: np.ndarray
    holdout_errors_mm: np.ndarray
    detections: dict[str, dict[str, np.ndarray]]
    options: CalibrationOptions
    seconds: float
    notes: list[str] = field(default_factory=list)

    @property
    def bead_errors_mm(self) -> np.ndarray:
        """3D reconstruction error of each triangulated bead, mm."""
        return np.linalg.norm(self.bead_triangulated - self.bead_points, axis=1)

    def summary(self) -> dict[str, Any]:
        """Return the figures as plain JSON-ready values (the ``--json`` output)."""
        err = self.bead_errors_mm
        hold = self.holdout_errors_mm

        def stats(values: np.ndarray) -> dict[str, float | int | None]:
            if len(values) == 0:
                return {"n": 0, "mean_mm": None, "sd_mm": None, "max_mm": None}
            return {
                "n": int(len(values)),
                "mean_mm": float(values.mean()),
                "sd_mm": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
                "max_mm": float(values.max()),
            }

        cams = {}
        for name, cam in self.cameras.items():
            raw_res = reprojection_errors(
                cam.projection_raw, self._world(cam.observations), cam.uv
            )
            cams[name] = {
                "projection": cam.projection.tolist(),
                "projection_raw": cam.projection_raw.tolist(),
                "trapezoid": None if cam.trapezoid is None else cam.trapezoid.tolist(),
                "tilt_deg": cam.tilt_deg,
                "width": cam.width,
                "height": cam.height,
                "reprojection_rms_px": cam.reprojection_rms_px,
                "reprojection_max_px": float(cam.residuals_px.max()),
                "reprojection_rms_raw_px": float(np.sqrt(np.mean(raw_res**2))),
                "n_beads": int(len(cam.observations)),
                "n_rejected": cam.n_rejected,
                "n_references": cam.n_references,
                "iterations": cam.iterations,
                "source_position_mm": cam.camera_raw.source_position.tolist(),
            }
        placements = {}
        for k, pl in enumerate(self.layout.placements):
            entry = {}
            for name, cam in self.cameras.items():
                if pl.name in self.detections.get(name, {}):
                    entry[name] = {
                        "detected": int(len(self.detections[name][pl.name])),
                        "matched": int(np.count_nonzero(cam.observations[:, 0] == k)),
                        "beads": int(len(self.layout.objects[pl.object].points)),
                    }
            placements[pl.name] = entry
        all_stats = stats(err)
        return {
            "cameras": cams,
            "bead_error_mean_mm": all_stats["mean_mm"],
            "bead_error_sd_mm": all_stats["sd_mm"],
            "bead_error_max_mm": all_stats["max_mm"],
            "n_beads_3d": all_stats["n"],
            "holdout": {"folds": self.options.holdout_folds, "seed": self.options.seed,
                        **stats(hold)},
            "placements": placements,
            "seconds": self.seconds,
            "notes": list(self.notes),
        }

    def _world(self, observations: np.ndarray) -> np.ndarray:
        pts = [self.layout.world_beads(self.layout.placements[p])[b] for p, b in observations]
        return np.asarray(pts, dtype=np.float64).reshape(-1, 3)
