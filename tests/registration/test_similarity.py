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


def test_path_length_image_of_a_sphere(phantoms):
    import trimesh

    from fluorotrack.models.bone import BoneModel
    from fluorotrack.registration.similarity import PathLengthSimilarity

    r = 20.0
    m = trimesh.creation.icosphere(subdivisions=4, radius=r)
    bone = BoneModel("s", m.vertices, m.faces, np.eye(4))
    cam = phantoms.look_at_camera("c", (0, -1000, 0), (0, 0, 0), (0, 0, 1), sdd=1500.0,
                                  pixel=0.5, size=(400, 400))
    blank = {"c": np.zeros((400, 400), np.float32)}
    sim = PathLengthSimilarity(blank, {"c": cam}, [bone], [np.eye(4)], sigma=0.0)
    t = sim.path_length(0, np.eye(4), "c")
    roi = sim.rois(0)["c"]
    centre = (199 - roi.y0, 199 - roi.x0)
    # the central ray crosses a diameter (less the faceting of the icosphere)
    assert t[centre] == pytest.approx(2 * r, abs=0.1)
    assert t.min() >= -1e-6  # no face is counted twice (front minus back stays >= 0)
    # a ray at distance d (mm, at the sphere) from the centre crosses 2 sqrt(r^2 - d^2)
    px_per_mm = 1500.0 / 0.5 / 1000.0
    d = 10.0
    j = int(round(centre[1] + d * px_per_mm))
    dd = (j - centre[1]) / px_per_mm
    assert t[centre[0], j] == pytest.approx(2 * np.sqrt(r**2 - dd**2), abs=0.3)
    outside = int(round(centre[1] + 1.1 * r * px_per_mm))
    assert t[centre[0], outside] == 0.0


def test_path_length_similarity_peaks_at_the_true_pose(phantoms, cameras, lump):
    from fluorotrack.imaging.edges import to_8bit_float
    from fluorotrack.registration.similarity import PathLengthSimilarity

    imgs = phantoms.render_images(cameras, {"lump": lump}, {"lump": np.eye(4)})
    att = {c: -to_8bit_float(im) for c, im in imgs.items()}
    for measure in ("gradient", "intensity"):
        sim = PathLengthSimilarity(att, cameras, [lump], [np.eye(4)], measure=measure)
        best = sim.score(0, np.eye(4))
        assert 1.5 < best <= 2.0 + 1e-9
        for axis in range(3):
            for d in (-1.0, 1.0):
                tf = np.eye(4)
                tf[axis, 3] = d
                assert sim.score(0, tf) < best
    with pytest.raises(ValueError, match="measure"):
        PathLengthSimilarity(att, cameras, [lump], [np.eye(4)], measure="other")


def test_shell_model_of_the_path_length_similarity(phantoms, cameras, lump):
    from fluorotrack.imaging.edges import to_8bit_float
    from fluorotrack.registration.similarity import PathLengthSimilarity

    imgs = phantoms.render_images(cameras, {"lump": lump}, {"lump": np.eye(4)})
    att = {c: to_8bit_float(-np.log(np.maximum(im, 1) / 50000.0)) for c, im in imgs.items()}
    plain = PathLengthSimilarity(att, cameras, [lump], [np.eye(4)])
    shell = PathLengthSimilarity(att, cameras, [lump], [np.eye(4)], shell_mm=2.0)
    with pytest.raises(ValueError, match="inner"):
        plain.path_length(0, np.eye(4), "cam1", inner=True)
    outer = shell.path_length(0, np.eye(4), "cam1")
    inner = shell.path_length(0, np.eye(4), "cam1", inner=True)
    # the interior is thinner everywhere and 4 mm thinner through the middle
    assert np.all(inner <= outer + 1e-3)
    mid = np.unravel_index(np.argmax(outer), outer.shape)
    assert outer[mid] - inner[mid] == pytest.approx(4.0, abs=0.5)
    # a two-density fit is at least as good as the uniform one, and peaks at the truth
    best = shell.score(0, np.eye(4))
    assert best >= plain.score(0, np.eye(4)) - 1e-6 and best <= 2.0 + 1e-9
    for axis in range(3):
        tf = np.eye(4)
        tf[axis, 3] = 1.0
        assert shell.score(0, tf) < best
