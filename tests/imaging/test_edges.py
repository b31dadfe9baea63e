import cv2
import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.imaging.edges import (
    edge_image,
    remove_short_segments,
    scaled_length,
    to_8bit,
    warp_trapezoid,
)


def disc_image(radius=30.0, size=128, dtype=np.uint16):
    v, u = np.mgrid[0:size, 0:size]
    r = np.hypot(u - 63.5, v - 60.0)
    img = np.where(r < radius, 20000.0, 50000.0)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return img.astype(dtype), r


def test_to_8bit_uint8_passthrough_and_window():
    img = np.arange(256, dtype=np.uint8).reshape(16, 16)
    assert to_8bit(img) is img
    out = to_8bit(img, window=(100, 200))
    assert out.dtype == np.uint8
    assert out[0, 0] == 0 and out[-1, -1] == 255
    assert out.ravel()[150] == 128


def test_to_8bit_percentile_window_is_robust_to_hot_pixels():
    rng = np.random.default_rng(0)
    img = rng.uniform(1000, 2000, (64, 64)).astype(np.uint16)
    img[0, 0] = 65535
    out = to_8bit(img)
    assert out.max() == 255 and out.min() == 0
    # the hot pixel does not squash the rest of the range
    assert np.percentile(out, 75) > 150


def test_to_8bit_constant_and_bad_shape():
    assert not to_8bit(np.full((8, 8), 7.0, np.float32)).any()
    with pytest.raises(InputError):
        to_8bit(np.zeros((2, 3, 4)))


def test_edge_image_finds_disc_boundary_and_drops_specks():
    img, r = disc_image()
    img[100:102, 10:12] = 0  # a 2x2 speck: its edge ring has fewer than min_length pixels
    edges = edge_image(img, low=20, high=30, sigma=1.0, min_length=20)
    assert set(np.unique(edges)) <= {0, 255}
    on = edges > 0
    assert on.sum() > 150
    assert np.all(np.abs(r[on] - 30.0) < 2.0)
    assert not on[95:107, 5:17].any()


def test_edge_image_default_min_length_scales_with_width():
    assert scaled_length(10, 2688) == pytest.approx(10)
    assert scaled_length(100, 1344) == pytest.approx(50)
    with pytest.raises(InputError):
        edge_image(np.zeros((8, 8), np.uint8), low=30, high=20)


def test_remove_short_segments_counts_connected_pixels():
    e = np.zeros((20, 20), np.uint8)
    e[2, 2:12] = 1  # 10 px
    e[10, 5:8] = 1  # 3 px
    e[15:18, 15] = 1
    e[18, 16] = 1  # diagonal neighbour: one 4 px segment
    out = remove_short_segments(e, 4)
    assert out[2, 2:12].all() and not out[10].any() and out[18, 16] == 255
    assert (remove_short_segments(e, 11) == 0).all()


def test_warp_trapezoid_identity_and_shift():
    img, _ = disc_image()
    same = warp_trapezoid(img, np.eye(3))
    np.testing.assert_array_equal(same, img)
    shift = np.array([[1.0, 0, 5], [0, 1, 0], [0, 0, 1]])
    moved = warp_trapezoid(img, shift)
    np.testing.assert_array_equal(moved[:, 20:100], img[:, 15:95])
    with pytest.raises(InputError):
        warp_trapezoid(img, np.eye(2))
