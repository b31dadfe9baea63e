"""Image formation: from line integrals to a 16-bit fluoroscopy frame.

1. Beer-Lambert: the expected quanta per pixel are ``photons * exp(-L)`` (``L`` the line
   integral of attenuation).
2. Focal-spot and detector blur: a Gaussian of ``blur_mm`` (sigma at the detector) on the
   expected quanta.
3. Poisson quantum noise (seeded).
4. Fluoroscopy processing: the log of the quanta, ``-log(max(n, 0.5) / photons)``, windowed
   linearly to 0..65535 so that the window's dense end is black: bone is dark, soft tissue
   grey, air white (saturated, as on a fluoroscope whose automatic brightness control
   exposes for the anatomy). The window is fixed for a whole trial (see
   :func:`window_for`), so grey values compare between frames.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class FormationSettings:
    """Image formation parameters.

    Parameters
    ----------
    photons : float
        Unattenuated quanta per (binned) pixel.
    blur_mm : float
        Gaussian sigma of the combined focal-spot and detector blur at the detector, mm.
    window_percentiles : tuple of float
        Percentiles of the rest frame's line integrals over the object (pixels whose line
        integral exceeds 5 % of the maximum; air is left out and saturates white) that set
        the window's ends.
    window_margin : float
        Fraction of the window added beyond both ends (room for moving bones and markers).
    """

    photons: float = 2.0e4
    blur_mm: float = 0.2
    window_percentiles: tuple[float, float] = (2.0, 99.9)
    window_margin: float = 0.1

    def to_dict(self) -> dict:
        """Return the settings as a plain dict."""
        d = asdict(self)
        d["window_percentiles"] = list(self.window_percentiles)
        return d


def window_for(line_integrals: np.ndarray, settings: FormationSettings) -> tuple[float, float]:
    """Return the window ``(low, high)`` of line integrals mapped to white and black."""
    values = np.asarray(line_integrals, dtype=np.float64)
    obj = values[values > 0.05 * values.max()] if values.max() > 0 else values.ravel()
    lo, hi = np.percentile(obj, settings.window_percentiles)
    pad = settings.window_margin * (hi - lo)
    lo, hi = max(lo - pad, 0.0), hi + pad
    if hi <= lo:
        hi = lo + 1.0
    return float(lo), float(hi)


def form_image(
    line_integrals: np.ndarray,
    *,
    settings: FormationSettings,
    pitch_mm: float,
    window: tuple[float, float],
    rng: np.random.Generator,
) -> np.ndarray:
    """Turn line integrals into a 16-bit frame (bone dark).

    Parameters
    ----------
    line_integrals : (H, W) array of float
    settings : FormationSettings
    pitch_mm : float
        Detector pixel pitch (binned), mm.
    window : (float, float)
        Line integrals mapped to 65535 (white) and 0 (black).
    rng : numpy.random.Generator
        Source of the quantum noise.

    Returns
    -------
    (H, W) array of uint16
    """
    expected = settings.photons * np.exp(-np.asarray(line_integrals, dtype=np.float64))
    sigma_px = settings.blur_mm / pitch_mm
    if sigma_px > 0.05:
        expected = cv2.GaussianBlur(expected, (0, 0), sigmaX=sigma_px, sigmaY=sigma_px,
                                    borderType=cv2.BORDER_REFLECT)
    counts = rng.poisson(expected).astype(np.float64)
    measured = -np.log(np.maximum(counts, 0.5) / settings.photons)
    lo, hi = window
    grey = (hi - measured) / (hi - lo)
    return np.clip(np.rint(grey * 65535.0), 0, 65535).astype(np.uint16)
