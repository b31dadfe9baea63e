"""Biplanar X-ray geometry presets: two point sources and flat panels around an isocentre.

World frame (see docs/simulator.md): the isocentre is the world origin; world axes are those
of the CT's LPS frame (x to the patient's left, y posterior, z superior). Each camera looks
from its source through the isocentre; the beam direction of a camera at azimuth ``a`` and
elevation ``e`` is ``(sin a cos e, cos a cos e, sin e)``: azimuth 0 is antero-posterior,
azimuth 90 right-to-left lateral. Superior is up in both images (v grows downward, towards
the feet).

The panels are the paper's: 2688 x 2208 pixels of 0.16 mm (17 x 14 inch), read out with a
binning of 1, 2 or 4. A detector tilt rotates a panel about its own centre (cam1 about its
vertical axis, cam2 about its horizontal axis): the image of a plane square is then a
trapezoid, but the camera is still an exact pinhole (projective) camera, so a 3x4 P
describes it with no distortion term.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.imaging.drr import RayGeometry

#: Full-resolution panel, pixels (width, height), and pixel pitch, mm.
PANEL_PIXELS = (2688, 2208)
PANEL_PITCH_MM = 0.16
CAMERA_NAMES = ("cam1", "cam2")


@dataclass(frozen=True)
class BiplaneGeometry:
    """Settings of the two source/detector pairs.

    Parameters
    ----------
    sid_mm : float
        Source-to-image (detector centre) distance, mm.
    sod_mm : float
        Source-to-isocentre distance, mm.
    separation_deg : float
        Azimuth between the two beams (90 = orthogonal).
    azimuth_deg : float
        Azimuth of cam1's beam (0 = antero-posterior).
    elevation_deg : tuple of float
        Elevation of each beam above the horizontal plane (quasi-orthogonal systems are
        rarely exactly level).
    binning : int
        Detector binning, 1, 2 or 4 (or 8 for tiny test renders).
    tilt_deg : float
        Tilt of each panel about its centre (trapezoidal distortion); 0 = panel normal to
        the central ray.
    """

    sid_mm: float = 1300.0
    sod_mm: float = 1000.0
    separation_deg: float = 90.0
    azimuth_deg: float = 0.0
    elevation_deg: tuple[float, float] = (4.0, -3.0)
    binning: int = 2
    tilt_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.binning not in (1, 2, 4, 8, 16):
            raise InputError(f"binning: expected 1, 2, 4 (or 8, 16), got {self.binning}")
        if not 0 < self.sod_mm < self.sid_mm:
            raise InputError(
                f"geometry: need 0 < source-to-isocentre ({self.sod_mm}) < "
                f"source-to-image ({self.sid_mm}) distance"
            )
        if abs(self.tilt_deg) > 20:
            raise InputError(f"tilt: {self.tilt_deg} deg is beyond the supported 20 deg")

    @property
    def size(self) -> tuple[int, int]:
        """Binned detector size (width, height), pixels."""
        return PANEL_PIXELS[0] // self.binning, PANEL_PIXELS[1] // self.binning

    @property
    def pitch_mm(self) -> float:
        """Binned pixel pitch, mm."""
        return PANEL_PITCH_MM * self.binning

    def to_dict(self) -> dict:
        """Return the settings as a plain dict (for the trial's ``[simulation]`` table)."""
        d = asdict(self)
        d["elevation_deg"] = list(self.elevation_deg)
        return d


def _rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1 - np.cos(angle_rad)) * (k @ k)


def beam_direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Return the unit source-to-isocentre direction for an azimuth and elevation (degrees)."""
    a = np.deg2rad(azimuth_deg)
    e = np.deg2rad(elevation_deg)
    return np.array([np.sin(a) * np.cos(e), np.cos(a) * np.cos(e), np.sin(e)])


def camera_rays(geometry: BiplaneGeometry) -> dict[str, RayGeometry]:
    """Return the ray geometry of ``cam1`` and ``cam2`` for a preset.

    Parameters
    ----------
    geometry : BiplaneGeometry

    Returns
    -------
    dict of str to RayGeometry
        In camera order.
    """
    width, height = geometry.size
    pitch = geometry.pitch_mm
    up = np.array([0.0, 0.0, 1.0])
    out: dict[str, RayGeometry] = {}
    for c, name in enumerate(CAMERA_NAMES):
        d = beam_direction(
            geometry.azimuth_deg + c * geometry.separation_deg, geometry.elevation_deg[c]
        )
        source = -geometry.sod_mm * d
        centre = source + geometry.sid_mm * d
        down = -(up - np.dot(up, d) * d)
        down /= np.linalg.norm(down)
        right = np.cross(down, d)
        if geometry.tilt_deg:
            axis = down if c == 0 else right
            rot = _rotation_about(axis, np.deg2rad(geometry.tilt_deg))
            right = rot @ right
            down = rot @ down
        axis_u = right * pitch
        axis_v = down * pitch
        first = centre - 0.5 * (width - 1) * axis_u - 0.5 * (height - 1) * axis_v
        out[name] = RayGeometry.from_detector(source, first, axis_u, axis_v, width, height)
    return out


def cameras_from_rays(rays: dict[str, RayGeometry]) -> dict:
    """Return a :class:`fluorotrack.geometry.camera.Camera` per ray geometry (true P)."""
    from fluorotrack.geometry.camera import Camera

    return {
        name: Camera(name=name, P=r.projection(), width=r.width, height=r.height)
        for name, r in rays.items()
    }
