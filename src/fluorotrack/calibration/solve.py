"""Calibration of each camera from bead images: detect, match, DLT, refine, evaluate.

Per camera (see docs/calibration.md):

1. Detect beads in every placement's image (:func:`fluorotrack.imaging.beads.detect_beads`).
2. Reference clicks of all placements, snapped to the nearest detection, give the world
   positions (placement pose x object layout) of at least 6 non-coplanar beads: a first
   ``P`` by normalised DLT + Levenberg-Marquardt
   (:func:`fluorotrack.geometry.camera.estimate_projection`).
3. Every model bead of every placement is projected, paired one-to-one with a detection
   within a gate (Hungarian), ``P`` is re-estimated on all pairs; pairs whose residual is
   above ``max(outlier_sigma * robust SD, min_outlier_px)`` are rejected and the gate
   shrinks to ``max(final_gate_px, 3 x that cutoff)``; repeated until the pairs stop
   changing.
4. Optionally the trapezoid correction of a tilted detector
   (:mod:`fluorotrack.calibration.trapezoid`).

Then the calibration error as the paper reports it: beads seen by two cameras are
triangulated (:func:`fluorotrack.geometry.triangulation.triangulate`) and compared with
their known world positions (mean +- SD mm), plus a k-fold hold-out figure: the bead
instances are split into ``holdout_folds`` seeded folds; each fold is triangulated with
cameras fitted without it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.calibration.layout import CalibrationLayout, read_references
from fluorotrack.calibration.matching import match_projected, min_spacing_px, snap_references
from fluorotrack.calibration.trapezoid import trapezoid_correction
from fluorotrack.errors import CalibrationError, InputError
from fluorotrack.geometry.camera import (
    Camera,
    decompose_projection,
    estimate_projection,
    project_points,
    reprojection_errors,
)
from fluorotrack.geometry.homography import apply_homography
from fluorotrack.geometry.triangulation import triangulate
from fluorotrack.imaging.beads import detect_beads
from fluorotrack.io.images import open_frames

__all__ = [
    "CalibrationOptions",
    "CalibrationResult",
    "CameraCalibration",
    "calibrate",
    "load_image",
]

#: Beads of ``bead_diameter_mm`` are searched at radii within these factors of the radius
#: that the first camera estimate predicts.
_RADIUS_RANGE = (0.6, 1.6)
#: Radius range (px) searched when the bead size in pixels cannot be predicted.
_DEFAULT_RADIUS_PX = (1.5, 12.0)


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


def load_image(path: Path) -> np.ndarray:
    """Read one calibration image (a file holding one frame), in its native dtype."""
    frames = open_frames(path)
    if frames.n_frames != 1:
        raise InputError(f"{path}: expected one image per placement, found {frames.n_frames}")
    return np.asarray(frames.read(0))


def _predicted_radius_range(
    P: np.ndarray, world: np.ndarray, diameter_mm: float
) -> tuple[float, float]:
    """Range of projected bead radii (px) of beads of ``diameter_mm`` at ``world``."""
    K, R, t = decompose_projection(P)
    depth = world @ R[2] + t[2]
    focal = math.sqrt(K[0, 0] * K[1, 1])
    radii = 0.5 * diameter_mm * focal / depth[depth > 0]
    if len(radii) == 0:
        return _DEFAULT_RADIUS_PX
    lo = max(0.8, _RADIUS_RANGE[0] * float(radii.min()))
    return lo, max(lo, _RADIUS_RANGE[1] * float(radii.max()))


class _CameraData:
    """Images, detections and reference clicks of one camera."""

    def __init__(self, layout: CalibrationLayout, cam: str) -> None:
        self.cam = cam
        self.images: dict[int, np.ndarray] = {}
        shape = None
        first = None
        for k, pl in enumerate(layout.placements):
            path = pl.images.get(cam)
            if path is None:
                continue
            img = load_image(path)
            if shape is None:
                shape, first = img.shape, path
            elif img.shape != shape:
                raise InputError(
                    f"{path}: image is {img.shape[1]}x{img.shape[0]} px but {first} is "
                    f"{shape[1]}x{shape[0]}; all images of camera {cam} must have one size"
                )
            self.images[k] = img
        assert shape is not None  # read_calibration checks every camera has an image
        self.height, self.width = int(shape[0]), int(shape[1])
        self.detections: dict[int, np.ndarray] = {}

    def detect(self, radius_px: tuple[float, float], threshold: float) -> None:
        self.detections = {
            k: np.asarray(detect_beads(img, radius_px=radius_px, threshold=threshold))
            for k, img in self.images.items()
        }


def _references(
    layout: CalibrationLayout, cam: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[Path]]:
    """Return (placement idx, bead idx) (N, 2), world (N, 3) and clicks (N, 2) of a camera."""
    inst, world, clicks, files = [], [], [], []
    for k, pl in enumerate(layout.placements):
        path = pl.references.get(cam)
        if path is None:
            continue
        obj = layout.objects[pl.object]
        index = {n: i for i, n in enumerate(obj.bead_names)}
        pts = layout.world_beads(pl)
        files.append(path)
        for name, uv in read_references(path).items():
            if name not in index:
                raise InputError(
                    f"{path}: bead {name!r} is not a bead of object {pl.object!r} "
                    f"({obj.path.name} names: {', '.join(obj.bead_names[:6])}, ...)"
                )
            inst.append((k, index[name]))
            world.append(pts[index[name]])
            clicks.append(uv)
    return (
        np.asarray(inst, dtype=np.int64).reshape(-1, 2),
        np.asarray(world, dtype=np.float64).reshape(-1, 3),
        np.asarray(clicks, dtype=np.float64).reshape(-1, 2),
        files,
    )


def _detect_near(
    image: np.ndarray,
    points: np.ndarray,
    half: float,
    radius_px: tuple[float, float],
    threshold: float,
) -> np.ndarray:
    """Detect beads only in windows of half-size ``half`` around ``points``."""
    h, w = image.shape
    found = []
    n = int(math.ceil(half))
    for u, v in points:
        u0, u1 = max(int(u) - n, 0), min(int(u) + n + 1, w)
        v0, v1 = max(int(v) - n, 0), min(int(v) + n + 1, h)
        if u1 - u0 < 8 or v1 - v0 < 8:
            continue
        uv = np.asarray(detect_beads(image[v0:v1, u0:u1], radius_px=radius_px,
                                     threshold=threshold))
        found.append(uv + [u0, v0])
    if not found:
        return np.zeros((0, 2))
    return np.unique(np.vstack(found).round(6), axis=0)


def _initial_projection(
    layout: CalibrationLayout, data: _CameraData, options: CalibrationOptions
) -> tuple[np.ndarray, int]:
    """First ``P`` of a camera from its (snapped) reference clicks."""
    inst, world, clicks, files = _references(layout, data.cam)
    if not files:
        raise CalibrationError(
            f"camera {data.cam}: no reference clicks; add references/{data.cam}/<placement>.csv "
            "(name,u,v of >= 4 beads per placement, >= 6 non-coplanar in all) to "
            f"{layout.path}"
        )
    if len(inst) < 6:
        raise CalibrationError(
            f"camera {data.cam}: only {len(inst)} reference beads in {len(files)} file(s); "
            "click at least 6 beads, not all in one plane (e.g. 4 in each of 2 placements)"
        )
    radius = options.bead_radius_px or _DEFAULT_RADIUS_PX
    snapped = clicks.copy()
    for k in np.unique(inst[:, 0]):
        rows = np.flatnonzero(inst[:, 0] == k)
        img = data.images.get(int(k))
        if img is None:
            raise InputError(
                f"{layout.placements[k].references[data.cam]}: reference clicks for camera "
                f"{data.cam} but placement {layout.placements[k].name} has no image for it"
            )
        det = _detect_near(img, clicks[rows], options.snap_gate_px + 3.0 * radius[1], radius,
                           options.detection_threshold)
        snapped[rows] = snap_references(clicks[rows], det, options.snap_gate_px)
    try:
        P = estimate_projection(world, snapped)
    except CalibrationError as exc:
        raise CalibrationError(
            f"camera {data.cam}: the {len(inst)} reference beads do not determine a camera "
            f"({exc}); click beads of placements that are not all in one plane or line"
        ) from None
    return P, len(inst)


def _fit_camera(
    layout: CalibrationLayout,
    data: _CameraData,
    P0: np.ndarray,
    options: CalibrationOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Match and re-estimate until stable; return P, observations, uv, n_rejected, rounds."""
    worlds = {k: layout.world_beads(layout.placements[k]) for k in data.detections}
    P = P0
    gate = options.initial_gate_px
    previous: set[tuple[int, int]] | None = None
    n_rejected = 0
    rounds = 0
    obs = np.zeros((0, 2), dtype=np.int64)
    uv = np.zeros((0, 2))
    for rounds in range(1, options.max_iterations + 1):
        inst_list, uv_list = [], []
        for k, det in data.detections.items():
            proj = project_points(P, worlds[k])
            cap = 0.45 * min_spacing_px(proj)
            pairs = match_projected(proj, det, min(gate, max(cap, options.final_gate_px)))
            for b, j in pairs:
                inst_list.append((k, b))
                uv_list.append(det[j])
        if len(inst_list) < 6:
            raise CalibrationError(
                f"camera {data.cam}: only {len(inst_list)} beads matched the object layouts; "
                "check the reference clicks (bead names, u = column, v = row) and the "
                "objects' bead files and units"
            )
        inst = np.asarray(inst_list, dtype=np.int64)
        pix = np.asarray(uv_list, dtype=np.float64)
        world = np.array([worlds[k][b] for k, b in inst])
        try:
            P_all = estimate_projection(world, pix)
        except CalibrationError as exc:
            raise CalibrationError(
                f"camera {data.cam}: the matched beads do not determine a camera ({exc}); "
                "image the objects in placements that are not all coplanar"
            ) from None
        res = reprojection_errors(P_all, world, pix)
        # Residuals are 2D distances: median = 1.1774 SD (per axis) for Gaussian errors.
        robust_sd = float(np.median(res)) / 1.1774
        cutoff = max(options.outlier_sigma * robust_sd, options.min_outlier_px)
        keep = res <= cutoff
        if np.count_nonzero(keep) < 6:
            keep = np.ones(len(res), dtype=bool)
        n_rejected = int(np.count_nonzero(~keep))
        P = estimate_projection(world[keep], pix[keep]) if n_rejected else P_all
        obs, uv = inst[keep], pix[keep]
        current = {(int(a), int(b)) for a, b in obs}
        new_gate = max(options.final_gate_px, 3.0 * cutoff)
        if current == previous and new_gate >= gate:
            break
        previous = current
        gate = min(gate, new_gate) if rounds > 1 else new_gate
    return P, obs, uv, n_rejected, rounds


def _triangulate_instances(
    projections: dict[str, np.ndarray],
    tables: dict[str, dict[tuple[int, int], np.ndarray]],
    instances: list[tuple[int, int]],
) -> np.ndarray:
    names = list(projections)
    uv = np.full((len(names), len(instances), 2), np.nan)
    for c, name in enumerate(names):
        for i, key in enumerate(instances):
            if key in tables[name]:
                uv[c, i] = tables[name][key]
    return triangulate([projections[n] for n in names], uv)


def calibrate(
    layout: CalibrationLayout,
    options: CalibrationOptions | None = None,
    *,
    progress: Callable[[str], None] | None = None,
) -> CalibrationResult:
    """Calibrate every camera of a calibration folder.

    Parameters
    ----------
    layout : CalibrationLayout
        From :func:`fluorotrack.calibration.layout.read_calibration`.
    options : CalibrationOptions, optional
    progress : callable, optional
        Called with a short message after each step (per camera).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError
        Unreadable images, images of one camera with different sizes, unknown bead names.
    CalibrationError
        Too few reference clicks, coplanar references only, too few beads found or matched,
        or matched beads that do not determine a camera.
    """
    options = options or CalibrationOptions()
    t0 = time.perf_counter()
    say = progress or (lambda _msg: None)
    cameras: dict[str, CameraCalibration] = {}
    detections: dict[str, dict[str, np.ndarray]] = {}
    notes: list[str] = []
    for cam in layout.cameras:
        data = _CameraData(layout, cam)
        P0, n_refs = _initial_projection(layout, data, options)
        radius = options.bead_radius_px or _DEFAULT_RADIUS_PX
        if options.bead_radius_px is None and layout.bead_diameter_mm is not None:
            world = np.vstack([layout.world_beads(layout.placements[k]) for k in data.images])
            radius = _predicted_radius_range(P0, world, layout.bead_diameter_mm)
        data.detect(radius, options.detection_threshold)
        n_found = sum(len(d) for d in data.detections.values())
        if n_found < 6:
            raise CalibrationError(
                f"camera {cam}: only {n_found} beads found in {len(data.images)} image(s); "
                "check that beads are dark on a brighter background and set the bead radius "
                "in pixels (--bead-radius-px)"
            )
        P, obs, uv, n_rej, rounds = _fit_camera(layout, data, P0, options)
        trap, P_use = None, P
        correction = trapezoid_correction(P, data.width, data.height)
        tilt = correction.tilt_deg
        if options.trapezoid and tilt >= options.min_tilt_deg:
            trap, P_use = correction.homography, correction.projection
        world_obs = np.array(
            [layout.world_beads(layout.placements[k])[b] for k, b in obs], dtype=np.float64
        )
        uv_use = uv if trap is None else apply_homography(trap, uv)
        residuals = reprojection_errors(P_use, world_obs, uv_use)
        cameras[cam] = CameraCalibration(
            name=cam, width=data.width, height=data.height, projection_raw=P,
            projection=P_use, trapezoid=trap, tilt_deg=tilt, observations=obs, uv=uv,
            residuals_px=residuals, n_rejected=n_rej, n_references=n_refs, iterations=rounds,
        )
        detections[cam] = {layout.placements[k].name: d for k, d in data.detections.items()}
        say(
            f"{cam}: {len(obs)} beads, reprojection RMS {cameras[cam].reprojection_rms_px:.3f} "
            f"px, tilt {tilt:.2f} deg"
        )

    # 3D reconstruction error of beads seen by two or more cameras.
    tables = {
        n: {(int(k), int(b)): c.uv[i] for i, (k, b) in enumerate(c.observations)}
        for n, c in cameras.items()
    }
    counts: dict[tuple[int, int], int] = {}
    for table in tables.values():
        for key in table:
            counts[key] = counts.get(key, 0) + 1
    instances = sorted(k for k, n in counts.items() if n >= 2)
    known = np.array(
        [layout.world_beads(layout.placements[k])[b] for k, b in instances], dtype=np.float64
    ).reshape(-1, 3)
    raw = {n: c.projection_raw for n, c in cameras.items()}
    if len(cameras) < 2:
        notes.append("one camera only: no 3D reconstruction error")
        tri = np.zeros((0, 3))
        known = known[:0]
        instances = []
    elif not instances:
        notes.append("no bead was matched in two cameras: no 3D reconstruction error")
        tri = np.zeros((0, 3))
    else:
        tri = _triangulate_instances(raw, tables, instances)

    holdout = _holdout(layout, cameras, tables, instances, known, options, notes)
    say(f"calibration error from {len(instances)} beads")
    return CalibrationResult(
        layout=layout, cameras=cameras, bead_points=known, bead_triangulated=tri,
        bead_instances=np.asarray(instances, dtype=np.int64).reshape(-1, 2),
        holdout_errors_mm=holdout, detections=detections, options=options,
        seconds=time.perf_counter() - t0, notes=notes,
    )


def _holdout(
    layout: CalibrationLayout,
    cameras: dict[str, CameraCalibration],
    tables: dict[str, dict[tuple[int, int], np.ndarray]],
    instances: list[tuple[int, int]],
    known: np.ndarray,
    options: CalibrationOptions,
    notes: list[str],
) -> np.ndarray:
    """3D errors of each fold's beads, triangulated with cameras fitted without the fold."""
    folds = options.holdout_folds
    if folds < 2 or len(instances) < folds:
        if folds >= 2:
            notes.append(f"hold-out skipped: {len(instances)} beads for {folds} folds")
        return np.zeros(0)
    rng = np.random.default_rng(options.seed)
    order = rng.permutation(len(instances))
    errors = []
    for f, fold in enumerate(np.array_split(order, folds)):
        held = {instances[i] for i in fold}
        projections = {}
        try:
            for name, cam in cameras.items():
                keep = [i for i, key in enumerate(map(tuple, cam.observations.tolist()))
                        if key not in held]
                world = np.array(
                    [layout.world_beads(layout.placements[k])[b]
                     for k, b in cam.observations[keep]], dtype=np.float64,
                )
                projections[name] = estimate_projection(world, cam.uv[keep])
        except CalibrationError as exc:
            notes.append(f"hold-out fold {f + 1}: cameras could not be fitted without it ({exc})")
            continue
        held_list = [instances[i] for i in fold]
        tri = _triangulate_instances(projections, tables, held_list)
        errors.append(np.linalg.norm(tri - known[fold], axis=1))
    return np.concatenate(errors) if errors else np.zeros(0)
