"""Detection of spherical metal beads in X-ray images, with sub-pixel centres.

A bead projects to a small, compact disc, darker than its surroundings in an X-ray frame
(radiodense metal attenuates). :func:`detect_beads` finds such discs in three steps:

1. **Blob response.** The frame is turned so that beads are bright, scaled robustly
   (median and median absolute deviation, so 8-bit, 16-bit and float frames behave the
   same), and filtered with the scale-normalised Laplacian of Gaussian ``-s^2 LoG_s`` at
   scales ``s`` from ``r_min / sqrt(2)`` to ``r_max / sqrt(2)`` (the LoG of a disc of radius
   ``r`` peaks at ``s = r / sqrt(2)``). Each scale's response is divided by its own robust
   spread, so the threshold reads as "standard deviations above the background".
2. **Candidates.** Local maxima of the best response over scales above ``threshold``,
   whose Hessian at that scale is isotropic (both curvatures strong: a blob, not the edge of
   a rib or a line of the calibration object), at least ``min_separation`` apart; a
   weaker maximum within a stronger one's blob radius is suppressed.
3. **Sub-pixel centre.** A least-squares fit, on the bead's neighbourhood of the frame, of a
   circular Gaussian on a plane background ``b0 + bx x + by y``; the patch is re-centred on
   the first fit and fitted again; a fit whose residual (beyond noise) is large against its
   amplitude is not a bead and is dropped. A symmetric model on a modelled background gives an
   unbiased centre for any symmetric bead profile (a projected sphere, blurred); the
   background plane absorbs the slope of the anatomy behind the bead.

X-ray frames are searched on ``-log(I)`` (``transmission=True``), where a bead's line
integral adds to the anatomy's. The quality of each bead is its contrast-to-noise ratio:
the fitted amplitude over the local noise standard deviation (Immerkaer's estimator, by
tiles of the frame).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy import ndimage

from fluorotrack.errors import InputError

__all__ = ["detect_beads", "estimate_noise_sd"]

_MAD_TO_SD = 1.4826
_IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


def estimate_noise_sd(image: np.ndarray) -> float:
    """Return the standard deviation of additive white noise in an image.

    Parameters
    ----------
    image : (H, W) array_like
        Grayscale image, any dtype.

    Returns
    -------
    float
        Noise standard deviation in the image's units (Immerkaer 1996: the mean absolute
        response of a Laplacian-difference mask that cancels smooth structure).

    References
    ----------
    .. [1] J. Immerkaer, "Fast noise variance estimation", Computer Vision and Image
       Understanding 64(2), 300-302, 1996. doi:10.1006/cviu.1996.0060
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2 or min(img.shape) < 3:
        raise InputError(f"image: need a 2D image of at least 3x3 pixels, got shape {img.shape}")
    conv = ndimage.correlate(img, _IMMERKAER, mode="reflect")[1:-1, 1:-1]
    h, w = img.shape
    return float(math.sqrt(math.pi / 2.0) * np.abs(conv).sum() / (6.0 * (w - 2) * (h - 2)))


def _block_median_abs(values: np.ndarray, block: int) -> np.ndarray:
    """Median of ``|values|`` over ``block`` x ``block`` tiles, interpolated to full size."""
    h, w = values.shape
    values = values[::2, ::2]  # a quarter of the samples is plenty for a median
    block = max(1, block // 2)
    nb_v, nb_u = max(1, values.shape[0] // block), max(1, values.shape[1] // block)
    bv, bu = values.shape[0] // nb_v, values.shape[1] // nb_u
    tiles = np.abs(values[: nb_v * bv, : nb_u * bu]).reshape(nb_v, bv, nb_u, bu)
    med = np.median(tiles.transpose(0, 2, 1, 3).reshape(nb_v, nb_u, -1), axis=2)
    return cv2.resize(med.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)


def _isotropy(image: np.ndarray, u: int, v: int, sigma: float) -> float:
    """Ratio of the smaller to the larger Hessian curvature at (u, v), scale ``sigma``."""
    h, w = image.shape
    n = int(math.ceil(4.0 * sigma)) + 2
    u0, u1, v0, v1 = max(u - n, 0), min(u + n + 1, w), max(v - n, 0), min(v + n + 1, h)
    g = cv2.GaussianBlur(image[v0:v1, u0:u1], (0, 0), float(sigma),
                         borderType=cv2.BORDER_REPLICATE).astype(np.float64)
    cu, cv = min(max(u - u0, 1), g.shape[1] - 2), min(max(v - v0, 1), g.shape[0] - 2)
    dxx = g[cv, cu + 1] - 2.0 * g[cv, cu] + g[cv, cu - 1]
    dyy = g[cv + 1, cu] - 2.0 * g[cv, cu] + g[cv - 1, cu]
    dxy = 0.25 * (g[cv + 1, cu + 1] - g[cv + 1, cu - 1] - g[cv - 1, cu + 1] + g[cv - 1, cu - 1])
    half_tr = 0.5 * (dxx + dyy)
    disc = math.sqrt(0.25 * (dxx - dyy) ** 2 + dxy * dxy)
    big = abs(half_tr) + disc
    return max(abs(half_tr) - disc, 0.0) / big if big > 0 else 0.0


def _robust_scale(values: np.ndarray) -> float:
    sample = values.ravel()
    if sample.size > 400_000:
        sample = sample[:: sample.size // 200_000]
    med = np.median(sample)
    mad = float(np.median(np.abs(sample - med))) * _MAD_TO_SD
    return mad


def _log_noise_gain(sigma: float) -> float:
    """Return the SD of the discrete scale-normalised LoG of unit white noise."""
    n = int(math.ceil(4.0 * sigma)) + 2
    delta = np.zeros((2 * n + 1, 2 * n + 1))
    delta[n, n] = 1.0
    g = ndimage.gaussian_filter(delta, sigma, mode="constant")
    lap = np.zeros_like(g)
    lap[1:-1, 1:-1] = (
        g[1:-1, 2:] + g[1:-1, :-2] + g[2:, 1:-1] + g[:-2, 1:-1] - 4.0 * g[1:-1, 1:-1]
    )
    return float(sigma * sigma * np.sqrt(np.sum(lap**2)))


def _gauss_model(params: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x0, y0, amp, sig, b0, bx, by = params
    r2 = (x - x0) ** 2 + (y - y0) ** 2
    return amp * np.exp(-0.5 * r2 / (sig * sig)) + b0 + bx * x + by * y


def _gauss_jac(params: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x0, y0, amp, sig, _b0, _bx, _by = params
    dx = x - x0
    dy = y - y0
    s2 = sig * sig
    g = np.exp(-0.5 * (dx * dx + dy * dy) / s2)
    ag = amp * g
    jac = np.empty((x.size, 7))
    jac[:, 0] = ag * dx / s2
    jac[:, 1] = ag * dy / s2
    jac[:, 2] = g
    jac[:, 3] = ag * (dx * dx + dy * dy) / (s2 * sig)
    jac[:, 4] = 1.0
    jac[:, 5] = x
    jac[:, 6] = y
    return jac


def _levenberg_marquardt(
    start: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray, max_iter: int = 50
) -> tuple[np.ndarray, float] | None:
    """Least squares of the 7-parameter bead model (small dense LM, no per-call overhead)."""
    p = start.astype(np.float64).copy()
    span = 2.0 * max(float(np.max(np.abs(x))), float(np.max(np.abs(y))), 1.0)
    r = _gauss_model(p, x, y) - z
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(max_iter):
        J = _gauss_jac(p, x, y)
        A = J.T @ J
        g = J.T @ r
        diag = np.diag(A).copy()
        diag[diag <= 0] = 1e-12
        improved = False
        while lam < 1e12:
            try:
                step = np.linalg.solve(A + lam * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            p_new = p + step
            # Keep the model where it means a bead: not narrower than a pixel, not wider or
            # further off than the patch (the fit is then rejected by the caller).
            if not 0.2 <= abs(p_new[3]) <= span or np.max(np.abs(p_new[:2])) > span:
                lam *= 10.0
                continue
            with np.errstate(over="ignore", invalid="ignore"):
                r_new = _gauss_model(p_new, x, y) - z
                c_new = float(r_new @ r_new)
            if np.isfinite(c_new) and c_new < cost:
                p, r, lam, improved = p_new, r_new, max(lam * 0.3, 1e-9), True
                converged = cost - c_new <= 1e-12 * cost or np.max(np.abs(step[:2])) < 1e-6
                cost = c_new
                break
            lam *= 10.0
        if not improved or converged:
            break
    if not np.all(np.isfinite(p)):
        return None
    return p, float(np.sqrt(cost / len(z)))


def _fit_patch(
    img: np.ndarray, iu: int, iv: int, half: int, u0: float, v0: float, amp0: float, sig0: float
) -> tuple[np.ndarray, float] | None:
    """One least-squares fit on the patch centred at pixel (iu, iv); centre in image pixels."""
    h, w = img.shape
    u_lo, u_hi = max(iu - half, 0), min(iu + half + 1, w)
    v_lo, v_hi = max(iv - half, 0), min(iv + half + 1, h)
    if u_hi - u_lo < 5 or v_hi - v_lo < 5:
        return None
    patch = img[v_lo:v_hi, u_lo:u_hi]
    vv, uu = np.mgrid[v_lo:v_hi, u_lo:u_hi]
    # Coordinates about the patch centre keep the plane terms well conditioned.
    x = (uu - iu).ravel().astype(np.float64)
    y = (vv - iv).ravel().astype(np.float64)
    z = patch.ravel().astype(np.float64)
    border = np.concatenate([patch[0], patch[-1], patch[:, 0], patch[:, -1]])
    b0 = float(np.median(border))
    amp = amp0 if amp0 > 0 else float(img[iv, iu]) - b0
    start = np.array([u0 - iu, v0 - iv, max(amp, 1e-3), sig0, b0, 0.0, 0.0])
    fitted = _levenberg_marquardt(start, x, y, z)
    if fitted is None:
        return None
    params, rms = fitted
    if abs(params[0]) > half or abs(params[1]) > half or params[2] <= 0:
        return None
    params[3] = abs(params[3])
    params[0] += iu
    params[1] += iv
    return params, rms


def _fit_bead(
    img: np.ndarray, u0: float, v0: float, sigma0: float, half: int
) -> tuple[np.ndarray, float] | None:
    """Fit a Gaussian on a plane around (u0, v0), re-centre the patch, fit again."""
    first = _fit_patch(img, int(round(u0)), int(round(v0)), half, u0, v0, -1.0, sigma0)
    if first is None:
        return None
    p = first[0]
    if not (0.0 <= p[0] <= img.shape[1] - 1 and 0.0 <= p[1] <= img.shape[0] - 1):
        return None
    return _fit_patch(img, int(round(p[0])), int(round(p[1])), half, p[0], p[1], p[2], p[3])


def _normalised_image(img: np.ndarray, *, dark: bool,
                      transmission: bool | None) -> tuple[np.ndarray, float]:
    """Return the image turned so that beads are bright, in noise units, and its noise SD.

    Raises :class:`~fluorotrack.errors.InputError` for NaN or infinite values.
    """
    work = img.astype(np.float64)
    if not np.all(np.isfinite(work)):
        raise InputError("image: contains NaN or infinite values")
    if transmission is None:
        transmission = dark
    if transmission:
        floor = max(float(np.percentile(work, 99.0)) * 1e-4, 1e-12)
        work = -np.log(np.maximum(work - min(float(work.min()), 0.0), floor))
        if not dark:
            work = -work
    elif dark:
        work = -work
    # Robust windowing: centre on the median, scale by the noise SD (or the MAD when the
    # image is noise-free), so every threshold below is dimensionless.
    noise = estimate_noise_sd(work)
    spread = _robust_scale(work)
    unit = noise if noise > 1e-6 * max(spread, 1e-12) else max(spread, 1e-12)
    work = (work - np.median(work)) / unit
    return work, noise / unit


def _best_scale_response(
    work32: np.ndarray, sigmas: np.ndarray, noise_unit: float, block: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the best scale-normalised LoG response over ``sigmas``, its z-score and scale."""
    best = np.full(work32.shape, -np.inf, dtype=np.float32)
    best_z = np.zeros(work32.shape, dtype=np.float32)
    best_scale = np.zeros(work32.shape, dtype=np.int16)
    better = np.empty(work32.shape, dtype=bool)
    for k, s in enumerate(sigmas):
        g = cv2.GaussianBlur(work32, (0, 0), float(s), borderType=cv2.BORDER_REPLICATE)
        # Scale-normalised LoG (Lindeberg): comparable across scales, selects the scale.
        resp = cv2.Laplacian(g, cv2.CV_32F, ksize=1, borderType=cv2.BORDER_REPLICATE)
        resp *= -(s * s)
        # Its spread: the background's (robust, by tiles) or, where the frame is flat
        # (collimated areas, noise-free renders), white noise's through this filter.
        spread = _MAD_TO_SD * _block_median_abs(resp, block)
        np.maximum(spread, max(noise_unit * _log_noise_gain(s), 1e-6), out=spread)
        np.greater(resp, best, out=better)
        np.copyto(best, resp, where=better)
        np.divide(resp, spread, out=best_z, where=better)
        best_scale[better] = k
    return best, best_z, best_scale


def _candidate_peaks(best: np.ndarray, best_z: np.ndarray, *, sep: float, threshold: float,
                     mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Return the rows and columns of the response's local maxima, strongest first."""
    size = max(3, 2 * int(math.floor(sep)) + 1)
    peaks = best == ndimage.maximum_filter(best, size=size, mode="nearest")
    peaks &= best_z > threshold
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != best.shape:
            raise InputError(f"mask: shape {mask.shape} differs from the image's {best.shape}")
        peaks &= mask
    vs, us = np.nonzero(peaks)
    order = np.argsort(-best[vs, us], kind="stable")
    return vs[order], us[order]


def _without_background(work: np.ndarray, r_max: float) -> np.ndarray:
    """Return the image less its background under the beads (what the fit runs on).

    A grey opening larger than the largest bead keeps the anatomy's steps and slopes and
    removes the beads.
    """
    se = 2 * int(math.ceil(r_max + 2.0)) + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (se, se))
    smooth = cv2.GaussianBlur(work.astype(np.float32), (0, 0), 1.0)
    return work - cv2.morphologyEx(smooth, cv2.MORPH_OPEN, kernel).astype(np.float64)


def _fitted_bead(
    fit_image: np.ndarray, work32: np.ndarray, u0: int, v0: int, s0: float, *,
    sigma_range: tuple[float, float], local_noise: float, noise_unit: float,
    min_contrast_to_noise: float, min_isotropy: float, max_misfit: float,
) -> tuple[float, float, float] | None:
    """Fit the bead of the candidate peak (u0, v0) at scale s0; return (u, v, CNR) or None.

    None when the candidate is too faint, not round, badly fitted, cut by the border or
    not bead-shaped (the tests of :func:`detect_beads`).
    """
    # The opening residual at the peak bounds the bead's amplitude: skip faint blobs
    # before the (costlier) fit.
    if fit_image[v0, u0] < min_contrast_to_noise * local_noise:
        return None
    if _isotropy(work32, u0, v0, s0) < min_isotropy:
        return None
    half = int(math.ceil(max(3.0 * s0, s0 * math.sqrt(2.0) + 3.0)))
    fit = _fit_bead(fit_image, float(u0), float(v0), s0, half)
    if fit is None:
        return None
    params, rms = fit
    u, v, amp, sig = params[0], params[1], params[2], params[3]
    if math.hypot(u - u0, v - v0) > max(1.5, s0 * math.sqrt(2.0)):
        return None
    h, w = fit_image.shape
    edge = sig * math.sqrt(2.0)  # a bead cut by the frame's border has a biased centre
    if not (edge <= u <= w - 1 - edge and edge <= v <= h - 1 - edge):
        return None
    if not (0.35 * sigma_range[0] <= sig <= 2.5 * sigma_range[1]):
        return None
    cnr = amp / max(local_noise, 1e-12)
    if cnr < min_contrast_to_noise:
        return None
    if math.sqrt(max(rms * rms - noise_unit * noise_unit, 0.0)) > max_misfit * amp:
        return None
    return u, v, cnr


def detect_beads(
    image: np.ndarray,
    *,
    radius_px: tuple[float, float] = (2.0, 8.0),
    dark: bool = True,
    transmission: bool | None = None,
    threshold: float = 6.0,
    min_contrast_to_noise: float = 4.0,
    min_isotropy: float = 0.35,
    max_misfit: float = 0.15,
    min_separation_px: float | None = None,
    max_beads: int | None = None,
    mask: np.ndarray | None = None,
    return_quality: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Find bead centres in an image with sub-pixel accuracy.

    Parameters
    ----------
    image : (H, W) array_like
        Grayscale frame (uint8, uint16 or float); ``image[v, u]``.
    radius_px : (float, float)
        Smallest and largest bead radius expected in the image, pixels.
    dark : bool
        True when beads are darker than the background (X-ray frames: metal attenuates).
    transmission : bool, optional
        True when the values are transmitted X-ray intensities (default: ``dark``). The
        search then runs on ``-log(image)``, where a bead adds its line integral to that of
        the anatomy behind it instead of scaling it, so that its profile stays symmetric
        over a sloping or stepped background.
    threshold : float
        Minimum blob response, in robust standard deviations of that scale's response over
        the image tile around the candidate (local clutter), at least white noise's.
    min_contrast_to_noise : float
        Minimum fitted bead amplitude over the image's noise standard deviation.
    min_isotropy : float
        Minimum ratio of the smaller to the larger Hessian curvature at the bead's scale
        (1 for a round blob, 0 for a straight edge or line).
    max_misfit : float
        Largest fit residual beyond noise, ``sqrt(rms^2 - noise^2)``, relative to the fitted
        amplitude: rejects blobs that are not bead-shaped (line crossings, corners).
    min_separation_px : float, optional
        Two detections closer than this keep only the stronger; default ``radius_px[0]``
        (beads are at least a diameter apart centre to centre).
    max_beads : int, optional
        Keep at most this many beads (the highest quality).
    mask : (H, W) array of bool, optional
        Search only where True.
    return_quality : bool
        Also return each bead's contrast-to-noise ratio.

    Returns
    -------
    uv : (N, 2) ndarray of float64
        Bead centres (u = column, v = row; (0, 0) the centre of the top-left pixel), by
        decreasing quality.
    quality : (N,) ndarray of float64
        Contrast-to-noise ratio of each bead (only with ``return_quality=True``).

    Raises
    ------
    InputError
        For an image that is not 2D, or a radius range that is not ``0 < r_min <= r_max``.

    Examples
    --------
    >>> import numpy as np
    >>> vv, uu = np.mgrid[0:64, 0:64]
    >>> img = 1000.0 - 400.0 * np.exp(-((uu - 20.3) ** 2 + (vv - 40.7) ** 2) / (2 * 2.0**2))
    >>> np.round(detect_beads(img, radius_px=(2.0, 4.0)), 2)
    array([[20.3, 40.7]])
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"image: bead detection needs a 2D grayscale image, got shape {img.shape}")
    r_min, r_max = (float(r) for r in radius_px)
    if not (0.0 < r_min <= r_max):
        raise InputError(f"radius_px: need 0 < r_min <= r_max, got {radius_px}")
    if min(img.shape) < 8:
        raise InputError(f"image: too small for bead detection ({img.shape})")
    work, noise_unit = _normalised_image(img, dark=dark, transmission=transmission)
    # Local clutter: the robust spread of each scale's response over tiles of the frame
    # (X-ray frames mix flat, collimated or saturated areas with textured anatomy, so one
    # global spread would be too small where the beads are), never below what white
    # noise alone gives through that scale's filter.
    block = max(32, int(round(8.0 * r_max)))
    lap = np.zeros_like(work)
    lap[1:-1, 1:-1] = ndimage.correlate(work, _IMMERKAER, mode="reflect")[1:-1, 1:-1]
    local_noise = np.maximum(_block_median_abs(lap, block) / (6.0 * 0.6745), 0.25 * noise_unit)

    n_scales = max(3, int(math.ceil(math.log(r_max / r_min) / math.log(1.2))) + 1)
    sigmas = np.geomspace(r_min, r_max, n_scales) / math.sqrt(2.0)
    work32 = work.astype(np.float32)
    best, best_z, best_scale = _best_scale_response(work32, sigmas, noise_unit, block)

    sep = float(min_separation_px) if min_separation_px is not None else r_min
    vs, us = _candidate_peaks(best, best_z, sep=sep, threshold=threshold, mask=mask)
    fit_image = _without_background(work, r_max)

    found: list[tuple[float, float, float]] = []
    # Greedy suppression: a weaker maximum inside a stronger blob's radius (the ring of
    # maxima that a flat-topped large bead gives at small scales) is the same bead.
    seen = np.empty((len(vs), 3))
    n_seen = 0
    for v0, u0 in zip(vs, us, strict=True):
        s0 = float(sigmas[best_scale[v0, u0]])
        if n_seen:
            prev = seen[:n_seen]
            d2 = (prev[:, 0] - u0) ** 2 + (prev[:, 1] - v0) ** 2
            if np.any(d2 < np.maximum(prev[:, 2], sep) ** 2):
                continue
        seen[n_seen] = (u0, v0, s0 * math.sqrt(2.0))
        n_seen += 1
        bead = _fitted_bead(fit_image, work32, int(u0), int(v0), s0,
                            sigma_range=(float(sigmas[0]), float(sigmas[-1])),
                            local_noise=float(local_noise[v0, u0]), noise_unit=noise_unit,
                            min_contrast_to_noise=min_contrast_to_noise,
                            min_isotropy=min_isotropy, max_misfit=max_misfit)
        if bead is None:
            continue
        u, v, cnr = bead
        if any((u - fu) ** 2 + (v - fv) ** 2 < sep * sep for fu, fv, _ in found):
            continue
        found.append((float(u), float(v), float(cnr)))

    found.sort(key=lambda t: -t[2])
    if max_beads is not None:
        found = found[: int(max_beads)]
    uv = np.array([(u, v) for u, v, _ in found], dtype=np.float64).reshape(-1, 2)
    if return_quality:
        return uv, np.array([q for _, _, q in found], dtype=np.float64)
    return uv
