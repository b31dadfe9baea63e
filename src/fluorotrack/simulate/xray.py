"""Image formation of the ``-real`` presets: polychromatic beam, scatter, video detector.

A polychromatic beam through three materials, scatter, an image-intensifier-like detector
and video grey levels.

Every magnitude is documented, with its source or reasoning, in docs/simulator.md
("The -real presets"). The ray caster gives, per pixel, the equivalent thickness (mm) of
three materials: water-equivalent tissue ``w``, cortical bone ``b`` (ICRU-44, 1.92 g/cm3)
and steel ``s``. Then:

1. Beam: a tungsten-anode Kramers spectrum at ``kvp``, filtered by ``filter_al_mm`` of
   aluminium, in 2 keV bins; the detector integrates energy (weight ``E * N(E)``).
2. Primary: ``T = sum_E a_E exp(-mu_w(E) w - kappa_b(E) b - mu_s(E) s)``, so the effective
   attenuation falls along thick paths (beam hardening) and bone contrast is the physical one
   at the beam's energies, not a gain.
3. Scatter: ``S = k * G_sigma * [sqrt(T) (1 - T)]`` (photons scattered at mid-depth that
   escape, spread by a broad Gaussian), ``k`` set for a scatter-to-primary ratio over the
   tracked bones.
4. Quanta: the exposure (automatic brightness control, fixed per trial and camera) gives
   ``quanta_per_mm2`` behind the tracked bones; Poisson noise.
5. Detector: phosphor blur (Gaussian, applied after the noise, which it correlates), veiling
   glare (a fraction of the signal spread widely), electronic noise, vignetting (brightness
   falling off to ``vignetting`` at the panel's corners).
6. Grey levels: ``(signal / white) ** gamma`` (a video camera's gamma), the white level
   set so that the tracked bones' median signal is ``BONE_SIGNAL_LEVEL`` of it (thinner
   parts and air saturate white, as when the brightness control exposes for the spine),
   16- or 8-bit. Bone is dark.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

# NIST X-ray mass attenuation coefficients (Hubbell & Seltzer, NISTIR 5632), cm^2/g.
_TABLE_KEV = np.array([15.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0])
_MASS_ATTENUATION = {
    "water": np.array([1.673, 0.8096, 0.3756, 0.2683, 0.2269, 0.2059, 0.1837, 0.1707]),
    "cortical_bone": np.array([9.032, 4.001, 1.331, 0.6655, 0.4242, 0.3148, 0.2229, 0.1855]),
    "iron": np.array([57.08, 25.68, 8.176, 3.629, 1.958, 1.205, 0.5952, 0.3717]),
    "aluminium": np.array([7.955, 3.441, 1.128, 0.5685, 0.3681, 0.2778, 0.2018, 0.1704]),
}
_DENSITY = {"water": 1.0, "cortical_bone": 1.92, "iron": 7.874, "aluminium": 2.699}
#: Effective energy of the CT (120 kVp) that its HU refer to, keV.
CT_EFFECTIVE_KEV = 70.0
#: HU at and below which a voxel is tissue only (no bone mineral).
TISSUE_MAX_HU = 100.0
#: Fraction of the white level at which the automatic brightness control puts the median
#: signal behind the tracked bones (before the grey curve).
BONE_SIGNAL_LEVEL = 0.25


def linear_attenuation(material: str, kev: np.ndarray) -> np.ndarray:
    """Return mu (1/mm) of a material at energies (keV), log-log interpolated in the table."""
    mass = np.exp(np.interp(np.log(kev), np.log(_TABLE_KEV), np.log(_MASS_ATTENUATION[material])))
    return mass * _DENSITY[material] / 10.0


def cortical_bone_hu() -> float:
    """HU of ICRU cortical bone at the CT's effective energy (about 1590 HU)."""
    e = np.array([CT_EFFECTIVE_KEV])
    return float(1000.0 * (linear_attenuation("cortical_bone", e)[0]
                           / linear_attenuation("water", e)[0] - 1.0))


def materials_from_hu(hu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split HU into water-equivalent density and cortical-bone volume fraction.

    At and below ``TISSUE_MAX_HU`` a voxel is water at density ``1 + HU / 1000`` (air, lung,
    fat, muscle, blood). Above, it is tissue at that threshold mixed with cortical bone in
    the fraction that reproduces its HU at the CT's energy:
    ``f = (HU - T) / (HU_cortical - T)``, ``w = (1 + T / 1000) (1 - f)``.

    Returns
    -------
    w, f : arrays of float32, the shape of ``hu``
    """
    hu = np.asarray(hu, dtype=np.float32)
    t = TISSUE_MAX_HU
    f = np.clip((hu - t) / (cortical_bone_hu() - t), 0.0, None)
    w = np.clip(1.0 + np.minimum(hu, t) / 1000.0, 0.0, None) * (1.0 - np.minimum(f, 1.0))
    return w.astype(np.float32), f.astype(np.float32)


@dataclass(frozen=True)
class Look:
    """The seeded appearance of one ``-real`` trial (ranges in :data:`LOOK_RANGES`)."""

    kvp: float
    scatter_to_primary: float
    quanta_per_mm2: float
    gamma: float
    glare_fraction: float
    vignetting: float
    cortex_hu: float
    cortex_mm: float
    boundary_offset_mm: float
    boundary_noise_mm: float
    texture_hu: float

    def to_dict(self) -> dict:
        """Return the look as a plain dict."""
        return {k: float(v) for k, v in asdict(self).items()}


#: Range of each seeded look parameter (uniform); reasons in docs/simulator.md.
LOOK_RANGES: dict[str, tuple[float, float]] = {
    "kvp": (65.0, 80.0),
    "scatter_to_primary": (0.3, 0.9),
    "quanta_per_mm2": (1500.0, 5000.0),
    "gamma": (0.5, 0.85),
    "glare_fraction": (0.03, 0.08),
    "vignetting": (0.65, 0.85),
    "cortex_hu": (1100.0, 1500.0),
    "cortex_mm": (0.4, 0.8),
    "boundary_offset_mm": (-0.3, 0.3),
    "boundary_noise_mm": (0.1, 0.3),
    "texture_hu": (40.0, 90.0),
}


def draw_look(seed: int) -> Look:
    """Draw a trial's look from ``seed`` (the same seed always gives the same look)."""
    rng = np.random.default_rng([int(seed), 7])
    return Look(**{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in LOOK_RANGES.items()})


@dataclass(frozen=True)
class DetectorSettings:
    """Fixed (not seeded) parameters of the ``-real`` image chain.

    Parameters
    ----------
    filter_al_mm : float
        Total aluminium filtration of the tube.
    focal_blur_mm, phosphor_blur_mm : float
        Gaussian sigmas at the detector of the focal-spot penumbra and the phosphor/optics.
    scatter_sigma_mm, glare_sigma_mm : float
        Widths (sigma, at the detector) of the scatter and veiling-glare kernels.
    dqe : float
        Fraction of the quanta that count (detective quantum efficiency at low frequency).
    electronic_noise : float
        Sigma of the additive video noise, as a fraction of the white level.
    bits : int
        16 or 8.
    """

    filter_al_mm: float = 3.0
    focal_blur_mm: float = 0.08
    phosphor_blur_mm: float = 0.25
    scatter_sigma_mm: float = 40.0
    glare_sigma_mm: float = 25.0
    dqe: float = 0.65
    electronic_noise: float = 0.002
    bits: int = 16

    def to_dict(self) -> dict:
        """Return the settings as a plain dict."""
        return asdict(self)


def spectrum(kvp: float, filter_al_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Return bin energies (keV) and detector weights (energy fluence, summing to 1)."""
    kev = np.arange(15.0, kvp, 2.0) + 1.0
    kev = kev[kev < kvp]
    photons = (kvp - kev) / kev * np.exp(-linear_attenuation("aluminium", kev) * filter_al_mm)
    weights = photons * kev
    return kev, weights / weights.sum()


def primary_transmission(paths: np.ndarray, look: Look, settings: DetectorSettings
                         ) -> np.ndarray:
    """Return the polychromatic primary transmission ``T`` (H, W) from material paths.

    Parameters
    ----------
    paths : (3, H, W) array
        Water-equivalent, cortical-bone and steel thickness along each ray, mm.
    """
    kev, weights = spectrum(look.kvp, settings.filter_al_mm)
    mu_w = linear_attenuation("water", kev)
    kappa_b = linear_attenuation("cortical_bone", kev)
    mu_s = linear_attenuation("iron", kev)
    out = np.zeros(paths.shape[1:], dtype=np.float64)
    for a, mw, kb, ms in zip(weights, mu_w, kappa_b, mu_s, strict=True):
        out += a * np.exp(-(mw * paths[0] + kb * paths[1] + ms * paths[2]))
    return out


def _blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    if sigma_px < 0.05:
        return image
    return cv2.GaussianBlur(image, (0, 0), sigmaX=sigma_px, sigmaY=sigma_px,
                            borderType=cv2.BORDER_REFLECT)


def scatter_field(primary: np.ndarray, pitch_mm: float, settings: DetectorSettings
                  ) -> np.ndarray:
    """Unscaled scatter: ``G_sigma * [sqrt(T) (1 - T)]`` (see the module docstring)."""
    source = np.sqrt(primary) * (1.0 - primary)
    sigma = settings.scatter_sigma_mm / pitch_mm
    small = max(1, int(sigma // 4))  # blur at a quarter of the kernel: the field is smooth
    h, w = source.shape
    reduced = cv2.resize(source, (max(1, w // small), max(1, h // small)),
                         interpolation=cv2.INTER_AREA)
    reduced = _blur(reduced, sigma / small)
    return cv2.resize(reduced, (w, h), interpolation=cv2.INTER_LINEAR)


@dataclass(frozen=True)
class Exposure:
    """What a camera's automatic brightness control fixed for a trial (from the rest frame).

    Attributes
    ----------
    scatter_gain : float
        ``k`` of the scatter field.
    quanta_scale : float
        Expected quanta per pixel for ``T + S = 1``.
    white : float
        Detector signal mapped to the top grey level.
    """

    scatter_gain: float
    quanta_scale: float
    white: float

    def to_dict(self) -> dict:
        """Return the exposure as a plain dict."""
        return asdict(self)


def vignetting_map(shape: tuple[int, int], corner: float) -> np.ndarray:
    """Relative brightness falling quadratically from 1 at the centre to ``corner``."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    r2 = ((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2
                                                           + ((h - 1) / 2) ** 2)
    return 1.0 - (1.0 - corner) * r2


def _signal(primary: np.ndarray, scatter: np.ndarray, exposure: Exposure, look: Look,
            settings: DetectorSettings, pitch_mm: float, rng: np.random.Generator | None
            ) -> np.ndarray:
    expected = exposure.quanta_scale * (_blur(primary, settings.focal_blur_mm / pitch_mm)
                                        + exposure.scatter_gain * scatter)
    counts = rng.poisson(expected).astype(np.float64) if rng is not None else expected
    counts = _blur(counts, settings.phosphor_blur_mm / pitch_mm)
    glare = _blur(counts, settings.glare_sigma_mm / pitch_mm)
    return (1.0 - look.glare_fraction) * counts + look.glare_fraction * glare


def fix_exposure(paths: np.ndarray, bones_mask: np.ndarray, look: Look,
                 settings: DetectorSettings, pitch_mm: float) -> Exposure:
    """Set a camera's exposure from its rest frame (noise-free), as an ABC would.

    Parameters
    ----------
    paths : (3, H, W) array
        Material paths of the rest frame.
    bones_mask : (H, W) array of bool
        Pixels the tracked bones project to (where the exposure is metered).
    """
    primary = primary_transmission(paths, look, settings)
    scatter = scatter_field(primary, pitch_mm, settings)
    metered = bones_mask if bones_mask.any() else np.ones(primary.shape, bool)
    k = look.scatter_to_primary * float(np.mean(primary[metered])) / max(
        float(np.mean(scatter[metered])), 1e-12)
    total = primary + k * scatter
    quanta = look.quanta_per_mm2 * settings.dqe * pitch_mm ** 2
    scale = quanta / max(float(np.median(total[metered])), 1e-12)
    signal = _signal(primary, scatter, Exposure(k, scale, 1.0), look, settings, pitch_mm, None)
    signal = signal * vignetting_map(signal.shape, look.vignetting)
    white = float(np.median(signal[metered])) / BONE_SIGNAL_LEVEL
    return Exposure(float(k), float(scale), white)


def form_real_image(paths: np.ndarray, exposure: Exposure, look: Look,
                    settings: DetectorSettings, pitch_mm: float, rng: np.random.Generator
                    ) -> np.ndarray:
    """Return one frame (uint16, or uint8 for ``settings.bits == 8``) from material paths."""
    primary = primary_transmission(paths, look, settings)
    scatter = scatter_field(primary, pitch_mm, settings)
    signal = _signal(primary, scatter, exposure, look, settings, pitch_mm, rng)
    signal = signal * vignetting_map(signal.shape, look.vignetting)
    signal = signal + rng.normal(0.0, settings.electronic_noise * exposure.white, signal.shape)
    grey = np.clip(signal / exposure.white, 0.0, 1.0) ** look.gamma
    top = 255.0 if settings.bits == 8 else 65535.0
    out = np.rint(grey * top)
    return out.astype(np.uint8 if settings.bits == 8 else np.uint16)
