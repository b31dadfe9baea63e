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
from pathlib import Path

import numpy as np

from fluorotrack.calibration.layout import CalibrationLayout, read_references
from fluorotrack.calibration.matching import match_projected, min_spacing_px, snap_references
from fluorotrack.calibration.result import (
    CalibrationOptions,
    CalibrationResult,
    CameraCalibration,
)
from fluorotrack.calibration.trapezoid import trapezoid_correction
from fluorotrack.errors import CalibrationError, InputError
from fluorotrack.geometry.camera import (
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


def _calibrate_camera(layout: CalibrationLayout, cam: str, options: CalibrationOptions
                      ) -> tuple[CameraCalibration, dict[str, np.ndarray]]:
    """Calibrate one camera: detect its beads, fit its projection, correct its trapezoid.

    Returns the camera's calibration and its bead detections per placement name.
    """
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
    calibration = CameraCalibration(
        name=cam, width=data.width, height=data.height, projection_raw=P,
        projection=P_use, trapezoid=trap, tilt_deg=tilt, observations=obs, uv=uv,
        residuals_px=residuals, n_rejected=n_rej, n_references=n_refs, iterations=rounds,
    )
    return calibration, {layout.placements[k].name: d for k, d in data.detections.items()}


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
        cameras[cam], detections[cam] = _calibrate_camera(layout, cam, options)
        obs, tilt = cameras[cam].observations, cameras[cam].tilt_deg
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
