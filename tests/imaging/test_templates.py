import cv2
import numpy as np
import pytest

from fluorotrack.imaging.templates import (
    corner_response,
    extract_template,
    match_template,
    match_template_peaks,
    template_size_for,
)


def _texture(shape=(160, 200), seed=0, sigma=2.0):
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=shape).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), sigma)
    return (img - img.min()) / (img.max() - img.min()) * 4000 + 1000


def _shift(img, du, dv):
    m = np.array([[1, 0, du], [0, 1, dv]], dtype=np.float64)
    return cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT)


def test_template_size_scales_with_width_and_is_odd():
    assert template_size_for(2688) == 31
    assert template_size_for(1344) == 15
    assert template_size_for(100) == 9
    assert all(template_size_for(w) % 2 == 1 for w in range(50, 3000, 37))
    with pytest.raises(ValueError):
        template_size_for(0)


@pytest.mark.parametrize("du,dv", [(0.0, 0.0), (3.3, -1.7), (-7.55, 4.25), (11.9, 9.1)])
def test_match_recovers_known_subpixel_shift(du, dv):
    img0 = _texture().astype(np.uint16)
    img1 = _shift(img0.astype(np.float32), du, dv).astype(np.uint16)
    size = 21
    for uv in ([70.0, 60.0], [120.4, 95.6], [100.0, 80.0]):
        tpl = extract_template(img0, np.array(uv), size)
        assert tpl is not None and tpl.shape == (size, size)
        m = match_template(img1, tpl, np.array(uv), radius=15)
        assert m.found and m.score > 0.95
        np.testing.assert_allclose(m.uv, [uv[0] + du, uv[1] + dv], atol=0.15)


def test_subpixel_template_centre_is_exact():
    img = _texture(seed=3)
    tpl = extract_template(img, np.array([80.25, 70.75]), 15)
    m = match_template(img, tpl, np.array([78.0, 72.0]), radius=6)
    np.testing.assert_allclose(m.uv, [80.25, 70.75], atol=0.1)
    assert m.score > 0.99


def test_shift_beyond_search_radius_is_not_recovered():
    img0 = _texture(seed=1)
    img1 = _shift(img0, 20.0, 0.0)
    tpl = extract_template(img0, np.array([80.0, 80.0]), 21)
    m = match_template(img1, tpl, np.array([80.0, 80.0]), radius=5)
    assert abs(m.uv[0] - 100.0) > 5.0
    assert m.score < 0.9


def test_templates_outside_the_image_or_flat_are_rejected():
    img = _texture()
    assert extract_template(img, np.array([3.0, 50.0]), 15) is None
    assert extract_template(img, np.array([50.0, 155.0]), 15) is None
    assert extract_template(img, np.array([np.nan, 50.0]), 15) is None
    flat = img.copy()
    flat[20:60, 20:60] = 7.0
    assert extract_template(flat, np.array([40.0, 40.0]), 15) is None
    flat[20:60, 20:60] += np.random.default_rng(0).normal(0, 1.0, (40, 40))  # faint noise
    assert extract_template(flat, np.array([40.0, 40.0]), 15) is not None
    assert extract_template(flat, np.array([40.0, 40.0]), 15, min_std=0.02 * img.std()) is None
    assert extract_template(img, np.array([40.0, 40.0]), 15, min_std=0.02 * img.std()) is not None
    with pytest.raises(ValueError):
        extract_template(img, np.array([50.0, 50.0]), 14)


def test_flat_image_windows_never_match():
    # OpenCV gives flat windows a correlation of 0 or +-1; they must not win
    img = _texture(seed=2)
    tpl = extract_template(img, np.array([60.0, 60.0]), 15)
    target = np.full_like(img, 2000.0)
    target[40:120, 100:180] = img[20:100, 40:120]  # the textured part moved by (60, 20)
    m = match_template(target, tpl, np.array([100.0, 70.0]), radius=40)
    np.testing.assert_allclose(m.uv, [120.0, 80.0], atol=0.1)
    assert m.score > 0.99
    m = match_template(np.full_like(img, 5.0), tpl, np.array([60.0, 60.0]), radius=10)
    assert m.score <= -1.0 + 1e-6


def test_search_window_outside_image_not_found():
    img = _texture()
    tpl = extract_template(img, np.array([50.0, 50.0]), 15)
    m = match_template(img, tpl, np.array([-100.0, 50.0]), radius=10)
    assert not m.found and np.all(np.isnan(m.uv))


def test_corner_response_is_high_on_corners_low_on_flat_and_edges():
    img = np.zeros((80, 80), np.float32)
    img[20:60, 20:60] = 1.0
    resp = corner_response(img, block_size=5, sigma=1.0)
    corner = resp[18:23, 18:23].max()
    edge = resp[38:42, 18:23].max()
    flat = resp[38:42, 38:42].max()
    assert corner > 5 * edge
    assert corner > 100 * max(flat, 1e-12)


def test_peaks_list_every_copy_of_a_repeated_pattern_best_first():
    img = _texture(seed=4)
    target = np.full_like(img, float(img.mean()))
    target[20:60, 20:60] = img[50:90, 50:90]  # copy A, exact
    target[90:130, 120:160] = img[50:90, 50:90] * 0.5 + 100  # copy B, same after NCC
    target[90:130, 120:160] += np.random.default_rng(1).normal(0, 40, (40, 40))  # noisier
    tpl = extract_template(img, np.array([70.0, 70.0]), 15)
    peaks = match_template_peaks(target, tpl, np.array([80.0, 80.0]), 70, n_peaks=3)
    assert len(peaks) >= 2
    np.testing.assert_allclose(peaks[0].uv, [40.0, 40.0], atol=0.1)
    np.testing.assert_allclose(peaks[1].uv, [140.0, 110.0], atol=0.5)
    assert peaks[0].score > peaks[1].score > 0.8
    assert peaks[0].runner_up == peaks[1].score
    best = match_template(target, tpl, np.array([80.0, 80.0]), 70)
    np.testing.assert_allclose(best.uv, peaks[0].uv)
    strict = match_template_peaks(target, tpl, np.array([80.0, 80.0]), 70, min_score=0.999)
    assert len(strict) == 1
    assert match_template_peaks(target, tpl, np.array([-500.0, 80.0]), 10) == []
