import numpy as np
import pytest

from fluorotrack.registration.contours import (
    contour_segments_px,
    projected_roi,
    render_virtual_edges,
)
from fluorotrack.registration.similarity import EdgeSimilarity


def virtual_edge_images(cameras, bone, tf, ramp=False):
    """Edge images equal to the bone's own V' inside its ROI (the best possible F)."""
    out = {}
    for c, cam in cameras.items():
        roi = projected_roi(bone, tf, cam.P, cam.width, cam.height)
        seg = contour_segments_px(bone, tf, cam.P, cam.source_position)
        img = np.zeros((cam.height, cam.width), np.float32)
        img[roi.slices] = render_virtual_edges(seg, roi, ramp=ramp) / 255.0
        out[c] = img
    return out


def test_ncc_is_one_for_identical_images_and_bounded(cameras, lump):
    tf = np.eye(4)
    # F = V' exactly (use the float image as a Gaussian-free weight via edge_sigma=0 path)
    f = virtual_edge_images(cameras, lump, tf)
    sim = EdgeSimilarity(f, cameras, [lump], [tf], min_contour_px=0.0, ramp=False)
    # F is binarised (> 0) by the term; V' is binary-ish too: correlation close to 1
    scores = sim.camera_scores(0, tf)
    assert all(0.9 < s <= 1.0 + 1e-9 for s in scores.values())
    moved = tf.copy()
    moved[:3, 3] = [4.0, 0.0, 3.0]
    assert all(0 <= s < 0.9 for s in sim.camera_scores(0, moved).values())
    assert sim.score(0, tf) == pytest.approx(sum(scores.values()))


def test_ncc_invariant_to_edge_scaling_and_zero_without_edges(cameras, lump):
    tf = np.eye(4)
    f = virtual_edge_images(cameras, lump, tf)
    a = EdgeSimilarity(f, cameras, [lump], [tf], min_contour_px=0.0, edge_sigma=1.0)
    b = EdgeSimilarity({c: 7.0 * v for c, v in f.items()}, cameras, [lump], [tf],
                       min_contour_px=0.0, edge_sigma=1.0)
    assert a.score(0, tf) == pytest.approx(b.score(0, tf), rel=1e-6)
    empty = {c: np.zeros_like(v) for c, v in f.items()}
    z = EdgeSimilarity(empty, cameras, [lump], [tf], min_contour_px=0.0)
    assert z.score(0, tf) == 0.0


def test_score_peaks_at_the_true_pose(cameras, lump, phantoms):
    from fluorotrack.imaging.edges import edge_image

    imgs = phantoms.render_images(cameras, {"lump": lump}, {"lump": np.eye(4)})
    f = {c: edge_image(im, sigma=0.7, min_length=5) for c, im in imgs.items()}
    sim = EdgeSimilarity(f, cameras, [lump], [np.eye(4)], min_contour_px=10.0, ramp=True)
    best = sim.score(0, np.eye(4))
    for axis in range(3):
        for d in (-1.5, 1.5):
            tf = np.eye(4)
            tf[axis, 3] = d
            assert sim.score(0, tf) < best
