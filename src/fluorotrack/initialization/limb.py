"""The axis of a limb that enters the field: an orientation prior for long bones.

Where the views show an image intensifier's round field and air around the subject (the
Autoscoper wrist), a forearm or shank runs out of the field at one side: the subject
crosses the field's rim there over a wide arc, wider than any finger's or toe's. In each
view the subject's pixels near that crossing (within :data:`REACH` of the field's diameter)
give a 2-D line by their principal axis, pointing from the rim into the field; the two
views' lines back-project to two planes through their sources, which meet in the limb's
3-D axis. The long bones of the limb (radius, ulna; tibia, fibula) lie along it, so the
search keeps the orientations whose long axis is within ``orientation_deg`` of that line
(either way along it, any roll about it; :func:`axis_orientations`), and starts the shift
search from the point of the line nearest to where the views' fields overlap.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.imaging.field import exposed_field
from fluorotrack.registration.drr_levels import full_scale

#: Subject pixels within this fraction of the field's diameter from the rim's crossing
#: give the limb's 2-D axis (a quarter: the forearm's part below the wrist on the
#: Autoscoper sample, the hand left out).
REACH = 0.25
#: Width of the band inside the field's rim where the subject's crossings are looked for,
#: as a fraction of the field's diameter.
RIM_BAND = 0.03
#: Opening of the subject's mask (radius, fraction of the field's diameter): what is
#: thinner goes (slivers of a darker screen band along the rim, fingers).
OPENING = 0.02
#: The tube the bones' centres are kept in, as a multiple of the limb's half-width: the
#: axis comes from the forearm near the rim, the bones' centres lie further in, and the
#: Autoscoper wrist's ulna sat 22.3 mm from the axis in frame 0 with a half-width of 21.2.
TUBE = 1.25
#: Size of the reduced images the axis is found on (longer side, px).
WORK_PX = 440


@dataclass
class LimbAxis:
    """The limb's 3-D axis and the 2-D lines it came from.

    Attributes
    ----------
    point : (3,) ndarray
        A point of the axis, world mm (nearest to the views' common centre).
    direction : (3,) ndarray
        Unit vector along the axis, from where the limb enters the field inwards.
    lines : dict of str to (point (2,), direction (2,))
        Per camera, the 2-D line in full-size pixels (point on the rim's crossing).
    radius_mm : float
        The limb's half-width near the rim (the smaller of the views', at ``point``): a
        bone of the limb has its centre within ``[init] limb_tube`` (default
        :data:`TUBE`) times this of the axis (:meth:`inside`).
    """

    point: np.ndarray
    direction: np.ndarray
    lines: dict[str, tuple[np.ndarray, np.ndarray]]
    radius_mm: float = float("inf")

    def inside(self, points: np.ndarray, tube: float = TUBE) -> np.ndarray:
        """Return which points (N, 3) lie within ``tube * radius_mm`` of the axis."""
        d = np.asarray(points, dtype=np.float64) - self.point
        along = d @ self.direction
        off = np.linalg.norm(d - along[:, None] * self.direction, axis=1)
        return off <= tube * self.radius_mm

    def to_json(self) -> dict[str, Any]:
        """Plain values, for frames.jsonl."""
        return {"point": self.point.round(2).tolist(),
                "direction": self.direction.round(4).tolist(),
                "radius_mm": round(float(self.radius_mm), 1),
                "lines": {c: [p.round(1).tolist(), d.round(4).tolist()]
                          for c, (p, d) in self.lines.items()}}


def subject_in_field(attenuation: np.ndarray, inside: np.ndarray) -> np.ndarray | None:
    """Return the subject's pixels in a round field whose brightness falls off to the rim.

    The air's level is taken per ring about the field's centre (its 10th percentile of
    attenuation, rings 2 % of the diameter wide: an image intensifier's vignetting is
    radial, and the subject covers a small part of each ring), and the subject is what
    Otsu's threshold puts above it (:func:`~.coarse.body_mask`'s single level took the
    darkened rim of the Autoscoper wrist's field for the subject); opened by
    :data:`OPENING`, its largest part.

    Returns
    -------
    (h, w) bool ndarray or None
        None where the field shows no air (no ring holds a tenth of air-like pixels).
    """
    ys, xs = np.nonzero(inside)
    cy, cx = ys.mean(), xs.mean()
    yy, xx = np.mgrid[: inside.shape[0], : inside.shape[1]]
    radius = np.hypot(yy - cy, xx - cx)
    diameter = 2.0 * np.sqrt(inside.sum() / np.pi)
    ring = np.minimum((radius / (0.02 * diameter)).astype(int), 10_000)
    field = inside.astype(bool)
    level = np.zeros(int(ring.max()) + 1)
    for r in np.unique(ring[field]):
        level[r] = np.percentile(attenuation[field & (ring == r)], 10.0)
    excess = np.where(field, attenuation - level[ring], 0.0)
    values = excess[field]
    hi = float(np.percentile(values, 99.5))
    if hi <= 0:
        return None
    u8 = np.round(255.0 * np.clip(excess / hi, 0.0, 1.0)).astype(np.uint8)
    cut, _ = cv2.threshold(u8[field].reshape(-1, 1), 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    subject = ((u8 > cut) & field).astype(np.uint8)
    if subject.mean() >= 0.9 * field.mean():
        return None
    # thin slivers along the rim (a darker band of the screen) and fingers go; the limb,
    # many times wider, stays, joined to the hand: the largest part is the subject
    k = max(int(round(OPENING * diameter)), 1)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    subject = cv2.morphologyEx(subject, cv2.MORPH_OPEN, disk)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(subject, connectivity=8)
    if n <= 1:
        return None
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def limb_line_2d(attenuation: np.ndarray, field: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Return the 2-D axis of the limb crossing the field's rim in one view, or None.

    Parameters
    ----------
    attenuation : (H, W) array
        The registration's attenuation image (subject bright, air dark).
    field : (H, W) bool array or None
        The exposed field (:func:`~fluorotrack.imaging.field.exposed_field`).

    Returns
    -------
    (point (2,), direction (2,), half_width) or None
        Full-size pixels: the crossing's centre, the unit direction into the field and the
        limb's half-width there (95th percentile of the subject's pixels' distances from
        the line, within :data:`REACH`); None without a field, without air, or without a
        crossing.
    """
    if field is None:
        return None
    h, w = attenuation.shape
    f = max(h, w) / WORK_PX
    size = (max(int(round(w / f)), 16), max(int(round(h / f)), 16))
    small = cv2.resize(np.asarray(attenuation, np.float32), size, interpolation=cv2.INTER_AREA)
    inside = (cv2.resize(field.astype(np.float32), size, interpolation=cv2.INTER_AREA)
              >= 0.999).astype(np.uint8)
    if not inside.any():
        return None
    subject = subject_in_field(small, inside)
    if subject is None:
        return None
    diameter = 2.0 * np.sqrt(inside.sum() / np.pi)
    band_px = max(int(round(RIM_BAND * diameter)), 2)
    rim = inside & ~cv2.erode(inside, np.ones((2 * band_px + 1,) * 2, np.uint8)).astype(bool)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(
        (rim & (subject > 0)).astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    widest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    crossing = centroids[widest]
    ys, xs = np.nonzero(subject > 0)
    pts = np.c_[xs, ys].astype(np.float64)
    near = pts[np.linalg.norm(pts - crossing, axis=1) <= REACH * diameter]
    if len(near) < 10:
        return None
    centre = near.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((near - centre).T))
    direction = vecs[:, -1]
    if np.dot(direction, centre - crossing) < 0:
        direction = -direction
    offsets = near - centre
    half = float(np.percentile(np.abs(offsets @ np.array([-direction[1], direction[0]])), 95))
    scale = np.array([w / size[0], h / size[1]])
    point = (crossing + 0.5) * scale - 0.5
    direction = direction * scale
    return point, direction / np.linalg.norm(direction), half * float(np.sqrt(scale.prod()))


def _plane(camera: Any, point: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, float]:
    """Plane (unit normal n, offset c: n.X = c) through the source and a 2-D line."""
    M = np.asarray(camera.P, dtype=np.float64)[:, :3]
    rays = np.linalg.solve(M, np.array([[*point, 1.0], [*(point + 100.0 * direction), 1.0]]).T).T
    n = np.cross(rays[0], rays[1])
    n /= np.linalg.norm(n)
    source = np.asarray(camera.source_position, dtype=np.float64)
    return n, float(n @ source)


def limb_axis(registrar: Any, images: Mapping[str, np.ndarray], near: np.ndarray
              ) -> LimbAxis:
    """Return the limb's 3-D axis from the first two views whose rims it crosses.

    Parameters
    ----------
    registrar : FrameRegistrar
        Its cameras, attenuation images and checked frames.
    images : mapping of str to (H, W) array
        The raw frame per camera.
    near : (3,) array
        The axis's point is taken nearest to this (the views' common centre), world mm.

    Returns
    -------
    LimbAxis

    Raises
    ------
    InputError
        When fewer than two views show a limb crossing the field's rim, or their planes
        are parallel.
    """
    lines = {}
    for c in registrar.cameras:
        raw = registrar.checked_frame(c, images[c])
        line = limb_line_2d(registrar.attenuation_image(c, images[c]),
                            exposed_field(raw, full_scale=full_scale(images[c])))
        if line is not None:
            lines[c] = line
    if len(lines) < 2:
        raise InputError("init: [init] limb_axis: fewer than two views show a limb crossing "
                         "the image intensifier's rim (no field, no air or no crossing)")
    (c1, (p1, u1, w1)), (c2, (p2, u2, w2)) = list(lines.items())[:2]
    n1, d1 = _plane(registrar.cameras[c1], p1, u1)
    n2, d2 = _plane(registrar.cameras[c2], p2, u2)
    direction = np.cross(n1, n2)
    if np.linalg.norm(direction) < 1e-6:
        raise InputError("init: [init] limb_axis: the views' limb lines are in one plane")
    direction /= np.linalg.norm(direction)
    # the point of both planes nearest to ``near`` (least squares with the two constraints)
    A = np.vstack([n1, n2])
    point = near - A.T @ np.linalg.solve(A @ A.T, A @ near - np.array([d1, d2]))
    P = np.asarray(registrar.cameras[c1].P, dtype=np.float64)
    a, b = (P @ np.r_[point, 1.0]), (P @ np.r_[point + 10.0 * direction, 1.0])
    if np.dot(b[:2] / b[2] - a[:2] / a[2], u1) < 0:
        direction = -direction
    radius = min(w / _px_per_mm(registrar.cameras[c], point)
                 for c, w in ((c1, w1), (c2, w2)))
    return LimbAxis(point, direction, {c: (p, u) for c, (p, u, _) in lines.items()}, radius)


def _px_per_mm(camera: Any, point: np.ndarray) -> float:
    """Full-size pixels per mm across the camera's ray at a world point."""
    ray = point - np.asarray(camera.source_position, dtype=np.float64)
    ray /= np.linalg.norm(ray)
    across = np.cross(ray, [1.0, 0.0, 0.0] if abs(ray[0]) < 0.9 else [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    P = np.asarray(camera.P, dtype=np.float64)
    a, b = P @ np.r_[point, 1.0], P @ np.r_[point + across, 1.0]
    return float(np.linalg.norm(a[:2] / a[2] - b[:2] / b[2]))


def long_axis(vertices: np.ndarray) -> np.ndarray:
    """Return the unit principal axis (largest spread) of a point set."""
    d = vertices - vertices.mean(axis=0)
    _, vecs = np.linalg.eigh(d.T @ d)
    return vecs[:, -1]


#: Vertices within this distance (mm) of an end of the long axis make that end's cap.
CAP_MM = 1.5
#: An end is a cut across the shaft when its cap's area is at least this many times the
#: other end's.
CUT_RATIO = 2.0


def _cap_area(vertices: np.ndarray, axis: np.ndarray, t: np.ndarray, end: float) -> float:
    """Area (mm^2) of the convex hull, across the axis, of the vertices near one end."""
    cap = vertices[np.abs(t - end) <= CAP_MM]
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    pts = np.c_[cap @ u, cap @ v].astype(np.float32)
    if len(pts) < 3:
        return 0.0
    return float(cv2.contourArea(cv2.convexHull(pts)))


def cut_end(vertices: np.ndarray, axis: np.ndarray) -> int:
    """Return which end of ``axis`` is a cut across the shaft: +1, -1, or 0 (neither).

    A partial CT volume cropped across a long bone's shaft (the Autoscoper wrist's radius
    and ulna) leaves a flat cap of the shaft's whole cross-section at the cut (radius:
    10 x 12 mm within :data:`CAP_MM` of the end), where the far end is a styloid's tip
    (7 x 5 mm). The cut end is the one whose cap is :data:`CUT_RATIO` times the other's:
    the shaft goes on out of the volume there, and so out of the field towards the rim.
    """
    t = (vertices - vertices.mean(axis=0)) @ axis
    hi, lo = _cap_area(vertices, axis, t, t.max()), _cap_area(vertices, axis, t, t.min())
    if hi >= CUT_RATIO * lo and hi > 0:
        return 1
    if lo >= CUT_RATIO * hi and lo > 0:
        return -1
    return 0


def axis_orientations(rotations: np.ndarray, model_axis: np.ndarray, world_axis: np.ndarray,
                      max_deg: float, *, cut: int = 0) -> np.ndarray:
    """Return the rotations putting ``model_axis`` within ``max_deg`` of ``world_axis``.

    Parameters
    ----------
    rotations : (K, 3, 3) array
        Candidate world orientations of the group.
    model_axis : (3,) array
        The group's long axis in its own frame.
    world_axis : (3,) array
        The limb's axis, world.
    max_deg : float
        Largest angle between the two lines.
    cut : int
        0: either way along the limb. +1 or -1 (:func:`cut_end`): the end
        ``cut * model_axis`` is a cut across the shaft and must point out of the field,
        against ``world_axis`` (the limb's direction from the rim inwards).

    Returns
    -------
    (K', 3, 3) ndarray
    """
    cos = np.einsum("kij,j,i->k", rotations, model_axis, world_axis)
    cos = np.abs(cos) if cut == 0 else -float(np.sign(cut)) * cos
    return rotations[cos >= np.cos(np.radians(max_deg)) - 1e-12]
