"""The exposed field of an image-intensifier frame (fluorotrack.imaging.field)."""

import numpy as np

from fluorotrack.imaging.field import exposed_field


def intensifier_frame(size=400, radius=180.0, seed=0):
    """A textured disc (values 60..230) in a zero surround, with a vignetted rim."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:size, 0:size]
    r = np.hypot(u - size / 2 + 0.5, v - size / 2 + 0.5)
    body = 150 + 60 * np.sin(u / 17.0) * np.cos(v / 23.0) + rng.normal(0, 5, (size, size))
    rim = np.clip((radius - r) / 8.0, 0.0, 1.0)  # falls to 0 over 8 px at the edge
    return np.clip(body * rim, 0, 255).astype(np.uint8), r


def test_field_is_the_disc_less_its_rim():
    frame, r = intensifier_frame()
    mask = exposed_field(frame)
    assert mask is not None and mask.shape == frame.shape
    margin = 0.02 * 400
    assert mask[r < 180 - 8 - margin - 2].all()  # well inside: kept
    assert not mask[r > 180 - margin + 1].any()  # the surround and the rim band: left out
    # dark bone inside the field (not connected to the border) stays in the field
    frame[190:210, 150:250] = 0
    mask = exposed_field(frame)
    assert mask[200, 200]


def test_frames_without_a_dark_surround_have_no_mask():
    rng = np.random.default_rng(1)
    flat = rng.integers(40, 255, (300, 300)).astype(np.uint16) * 200
    assert exposed_field(flat) is None
    # a dark object reaching the border, but small: a flat-panel frame's dense bone, not a field
    flat[:, :8] = 0
    assert exposed_field(flat) is None
    # a float frame and a frame saturated bright are fine too
    assert exposed_field(np.ones((50, 60), np.float32)) is None
