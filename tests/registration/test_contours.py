import numpy as np
import pytest
import trimesh

from fluorotrack.models.bone import BoneModel
from fluorotrack.registration.contours import (
    Roi,
    contour_edges,
    contour_segments_px,
    occluding_contour_segments,
    projected_roi,
    render_virtual_edges,
)


def test_sphere_contour_matches_analytic_silhouette(phantoms):
    r, dist, sdd = 20.0, 1000.0, 1500.0
    m = trimesh.creation.icosphere(subdivisions=5, radius=r)
    bone = BoneModel("s", m.vertices, m.faces, np.eye(4))
    cam = phantoms.look_at_camera("c", (0, -dist, 0), (0, 0, 0), (0, 0, 1), sdd=sdd, pixel=0.5,
                         size=(400, 400))
    seg = occluding_contour_segments(bone, np.eye(4), cam)
    assert len(seg) > 100
    pts = seg.reshape(-1, 2)
    radius_px = np.linalg.norm(pts - [199.5, 199.5], axis=1)
    # silhouette of a sphere on the optical axis: a circle of radius f r / sqrt(D^2 - r^2)
    expected = (sdd / 0.5) * r / np.sqrt(dist**2 - r**2)
    assert np.abs(radius_px - expected).max() < 0.3
    # every contour vertex is (nearly) tangent: its normal is perpendicular to the ray
    verts = bone.vertices[np.unique(contour_edges(bone, cam.source_position))]
    rays = verts - cam.source_position
    cosang = np.einsum("ij,ij->i", rays / np.linalg.norm(rays, axis=1, keepdims=True),
                       verts / r)
    assert np.abs(cosang).max() < 0.05


def test_cube_contour_is_near_face_outline():
    a, dist = 10.0, 500.0
    box = trimesh.creation.box(extents=(2 * a, 2 * a, 2 * a))
    bone = BoneModel("b", box.vertices, box.faces, np.eye(4))
    source = np.array([dist, 0.0, 0.0])
    edges = contour_edges(bone, source)
    assert len(edges) == 4
    ends = bone.vertices[edges]
    assert np.allclose(ends[..., 0], a)  # the four edges of the near face x = +a


def test_contours_move_with_the_pose(cameras, lump):
    tf = np.eye(4)
    tf[:3, 3] = [3.0, 0, 0]
    s0 = occluding_contour_segments(lump, np.eye(4), cameras["cam1"])
    s1 = occluding_contour_segments(lump, tf, cameras["cam1"])
    du = s1[..., 0].mean() - s0[..., 0].mean()
    # cam1 looks along +y from 1000 mm, image u along +x: 3 mm -> 3 * 1.5 px at 1 px/mm
    assert du == pytest.approx(4.5, rel=0.1)  # the contour itself changes a little


def test_short_chains_are_dropped(cameras, lump):
    all_seg = contour_segments_px(lump, np.eye(4), cameras["cam1"].P,
                                  cameras["cam1"].source_position)
    long_seg = contour_segments_px(lump, np.eye(4), cameras["cam1"].P,
                                   cameras["cam1"].source_position, min_length=60.0)
    assert 0 < len(long_seg) < len(all_seg)


def test_render_is_subpixel_and_dilated():
    roi = Roi(0, 0, 40, 30)
    for v in (10.0, 10.25, 10.5):
        seg = np.array([[[5.0, v], [35.0, v]]])
        img = render_virtual_edges(seg, roi, dilations=0).astype(float)
        col = img[:, 20]
        centroid = (col * np.arange(30)).sum() / col.sum()
        assert centroid == pytest.approx(v, abs=0.1)
    seg = np.array([[[5.0, 10.0], [35.0, 10.0]]])
    flat = render_virtual_edges(seg, roi, dilations=2)
    assert (flat[:, 20] > 128).sum() == 5 and (flat[:, 20] > 0).sum() <= 7
    ramp = render_virtual_edges(seg, roi, dilations=2, ramp=True)[:, 20].astype(int)
    assert ramp[10] > ramp[11] > ramp[12] > ramp[13] and ramp[14] == 0
    assert ramp[10] > ramp[9] > ramp[8] > ramp[7] and ramp[6] == 0


def test_projected_roi(cameras, lump):
    roi = projected_roi(lump, np.eye(4), cameras["cam1"].P, 320, 320, margin_px=5,
                        margin_frac=0.0)
    uv = cameras["cam1"].project(lump.vertices)
    assert roi.x0 <= uv[:, 0].min() - 4 and roi.x0 + roi.width >= uv[:, 0].max() + 4
    far = np.eye(4)
    far[:3, 3] = [5000.0, 0, 0]
    assert projected_roi(lump, far, cameras["cam1"].P, 320, 320) is None
    assert Roi(0, 0, 10, 10).overlaps(Roi(9, 9, 5, 5))
    assert not Roi(0, 0, 10, 10).overlaps(Roi(10, 0, 5, 5))


def test_offset_bone_shrinks_the_silhouette(phantoms):
    from fluorotrack.registration.contours import offset_bone

    r, dist, sdd = 20.0, 1000.0, 1500.0
    m = trimesh.creation.icosphere(subdivisions=5, radius=r)
    bone = BoneModel("s", m.vertices, m.faces, np.eye(4))
    assert offset_bone(bone, 0.0) is bone
    inner = offset_bone(bone, -0.5)
    assert inner.name == "s"
    np.testing.assert_allclose(np.linalg.norm(inner.vertices, axis=1), r - 0.5, atol=1e-3)
    np.testing.assert_array_equal(inner.tf_model_anat, bone.tf_model_anat)
    cam = phantoms.look_at_camera("c", (0, -dist, 0), (0, 0, 0), (0, 0, 1), sdd=sdd, pixel=0.5,
                                  size=(400, 400))
    pts = occluding_contour_segments(inner, np.eye(4), cam).reshape(-1, 2)
    radius_px = np.linalg.norm(pts - [199.5, 199.5], axis=1)
    rr = r - 0.5
    expected = (sdd / 0.5) * rr / np.sqrt(dist**2 - rr**2)
    assert np.abs(radius_px - expected).max() < 0.3
