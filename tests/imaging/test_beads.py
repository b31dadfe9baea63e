import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.spatial import cKDTree

from fluorotrack.errors import InputError
from fluorotrack.imaging.beads import detect_beads, estimate_noise_sd


def sphere_path_length(shape, uv, radius, *, supersample=4, blur=0.7):
    """Chord length (px) through spheres of a projected radius, blurred by the focal spot."""
    h, w = shape
    vv, uu = np.mgrid[0 : h * supersample, 0 : w * supersample]
    uu = (uu + 0.5) / supersample - 0.5
    vv = (vv + 0.5) / supersample - 0.5
    length = np.zeros(uu.shape)
    for u, v in uv:
        d2 = (uu - u) ** 2 + (vv - v) ** 2
        length += 2.0 * np.sqrt(np.clip(radius * radius - d2, 0.0, None))
    length = length.reshape(h, supersample, w, supersample).mean(axis=(1, 3))
    return ndimage.gaussian_filter(length, blur)


def textured_background(shape, rng):
    h, w = shape
    bg = 20000.0 + 3000.0 * ndimage.gaussian_filter(rng.normal(size=shape), 10) * 10
    bg += 20.0 * np.arange(w)[None, :]
    bg[:, w // 2 :] -= 2500.0  # a bone-like step edge
    return bg


def separated_points(rng, n, shape, margin, min_dist, avoid_u=None):
    h, w = shape
    pts = []
    while len(pts) < n:
        p = np.array([rng.uniform(margin, w - 1 - margin), rng.uniform(margin, h - 1 - margin)])
        if avoid_u is not None and abs(p[0] - avoid_u) < margin:
            continue
        if all(np.hypot(*(p - q)) > min_dist for q in pts):
            pts.append(p)
    return np.array(pts)


def xray_frame(shape, uv, radius, rng, *, noise=150.0, mu=0.08):
    img = textured_background(shape, rng) * np.exp(-mu * sphere_path_length(shape, uv, radius))
    img += rng.normal(0.0, noise, shape)
    return np.clip(img, 0, 65535).astype(np.uint16)


def match(found, truth, gate=2.0):
    dist, idx = cKDTree(truth).query(found)
    return dist, idx


def test_subpixel_centres_on_textured_xray_background():
    rng = np.random.default_rng(1)
    shape = (240, 320)
    # Beads away from the bone-like step edge at u = 160 (bead on the edge: next test).
    truth = separated_points(rng, 25, shape, 12, 16, avoid_u=shape[1] // 2)
    img = xray_frame(shape, truth, 4.0, rng)
    uv, quality = detect_beads(img, radius_px=(2.0, 8.0), return_quality=True)
    dist, idx = match(uv, truth)
    assert len(uv) == len(truth)
    assert np.all(dist < 0.1)
    assert set(idx) == set(range(len(truth)))
    assert np.sqrt(np.mean(dist**2)) < 0.05
    assert np.all(np.diff(quality) <= 0)  # sorted by decreasing quality
    assert np.all(quality > 4.0)


def test_bead_on_a_step_edge():
    rng = np.random.default_rng(7)
    shape = (120, 120)
    # 1.6, 1.7 and 4.1 px off the edge at u = 60
    truth = np.array([[58.4, 60.3], [61.7, 20.2], [64.1, 100.9]])
    img = xray_frame(shape, truth, 4.0, rng)
    uv = detect_beads(img, radius_px=(2.0, 8.0))
    dist, _ = match(uv, truth)
    assert len(uv) == 3
    # A step of 12 % of the background under the bead's rim is the hardest case: the
    # opening keeps most of the step out of the fit (measured 0.31 px at worst here).
    assert np.max(dist) < 0.35


def test_bright_beads_and_scale_range():
    rng = np.random.default_rng(2)
    shape = (160, 160)
    truth = separated_points(rng, 8, shape, 15, 25)
    img = 100.0 + 80.0 * sphere_path_length(shape, truth, 6.5) / 13.0 + rng.normal(0, 2.0, shape)
    uv = detect_beads(img.astype(np.float32), radius_px=(4.0, 10.0), dark=False)
    dist, _ = match(uv, truth)
    assert len(uv) == len(truth)
    assert np.max(dist) < 0.1
    # Looking for dark beads in the same frame finds none of them.
    dark = detect_beads(img, radius_px=(4.0, 10.0), dark=True)
    assert len(dark) == 0 or np.min(match(dark, truth)[0]) > 3.0


def test_lines_and_edges_are_not_beads():
    rng = np.random.default_rng(3)
    shape = (200, 200)
    img = np.full(shape, 30000.0)
    img[:, 100:] = 24000.0  # step edge
    img[60:63, 10:190] -= 4000.0  # thin dark line (a wire of the object)
    img[120:190, 40:43] -= 4000.0
    img += rng.normal(0.0, 100.0, shape)
    truth = np.array([[150.3, 150.6], [30.2, 170.8]])
    img *= np.exp(-0.08 * sphere_path_length(shape, truth, 3.5))
    uv = detect_beads(img, radius_px=(2.0, 6.0))
    assert len(uv) == 2
    assert np.max(match(uv, truth)[0]) < 0.15


def test_max_beads_mask_and_separation():
    rng = np.random.default_rng(4)
    shape = (128, 128)
    truth = np.array([[30.0, 30.0], [90.0, 30.0], [30.0, 90.0], [90.0, 90.0]])
    img = 1000.0 * np.exp(-0.1 * sphere_path_length(shape, truth, 4.0)) + rng.normal(0, 5, shape)
    assert len(detect_beads(img, radius_px=(2, 6), max_beads=2)) == 2
    mask = np.zeros(shape, bool)
    mask[:64, :64] = True
    only = detect_beads(img, radius_px=(2, 6), mask=mask)
    np.testing.assert_allclose(only, [[30.0, 30.0]], atol=0.05)


def test_empty_frame_gives_no_beads():
    rng = np.random.default_rng(5)
    img = 1000.0 + rng.normal(0, 10.0, (100, 120))
    uv, q = detect_beads(img, return_quality=True)
    assert uv.shape == (0, 2)
    assert q.shape == (0,)


def test_noise_estimate():
    rng = np.random.default_rng(6)
    img = 50.0 * ndimage.gaussian_filter(rng.normal(size=(300, 300)), 8)
    img += rng.normal(0, 3.0, (300, 300))
    assert estimate_noise_sd(img) == pytest.approx(3.0, rel=0.1)


@pytest.mark.parametrize(
    ("image", "kwargs", "text"),
    [
        (np.zeros((10, 10, 3)), {}, "2D"),
        (np.zeros((50, 50)), {"radius_px": (5.0, 2.0)}, "r_min <= r_max"),
        (np.zeros((4, 4)), {}, "too small"),
        (np.zeros((50, 50)), {"mask": np.ones((10, 10), bool)}, "mask"),
    ],
)
def test_bad_input(image, kwargs, text):
    with pytest.raises(InputError, match=text):
        detect_beads(image, **kwargs)


@settings(max_examples=15, deadline=None)
@given(
    du=st.floats(-0.5, 0.5),
    dv=st.floats(-0.5, 0.5),
    radius=st.floats(2.5, 7.0),
)
def test_centre_is_unbiased_for_any_subpixel_offset(du, dv, radius):
    shape = (48, 48)
    centre = np.array([[23.0 + du, 24.0 + dv]])
    img = 5000.0 * np.exp(-0.1 * sphere_path_length(shape, centre, radius, supersample=8))
    uv = detect_beads(img, radius_px=(2.0, 8.0))
    assert len(uv) == 1
    np.testing.assert_allclose(uv[0], centre[0], atol=0.02)
