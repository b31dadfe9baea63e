"""Pixels the drr similarity leaves out: outside the field, at truncated bone ends."""

import numpy as np
import pytest
import trimesh

from fluorotrack.models.bone import BoneModel
from fluorotrack.models.volume import Volume
from fluorotrack.registration.drr_masks import truncation_caps, working_masks
from fluorotrack.registration.drr_similarity import DrrSimilarity


def shaft():
    """A 10 x 10 x 60 mm box along z (a bone's shaft), centred at the origin."""
    box = trimesh.creation.box(extents=(10.0, 10.0, 60.0))
    return BoneModel("shaft", np.asarray(box.vertices), np.asarray(box.faces), np.eye(4))


def volume_over(z_min, z_max, spacing=1.0):
    """A volume of 1 mm voxels over x, y in [-8, 8] and z in [z_min, z_max] (voxel edges)."""
    n = [16, 16, int(round((z_max - z_min) / spacing))]
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = [-8 + 0.5 * spacing, -8 + 0.5 * spacing, z_min + 0.5 * spacing]
    return Volume(data=np.zeros(n, np.float32), affine=affine)


def test_caps_where_the_volume_cuts_the_mesh():
    assert truncation_caps(shaft(), volume_over(-40.0, 40.0)) == []
    # a mesh made from a volume that ends at z = 30 closes the cut with a cap on that face
    bone = BoneModel("cut", *_subdivided_box(), np.eye(4))
    caps = truncation_caps(bone, volume_over(-40.0, 30.0))
    assert len(caps) == 1
    assert np.allclose(caps[0][:, 2], 30.0)
    assert truncation_caps(bone, None) == []


def _subdivided_box():
    box = trimesh.creation.box(extents=(10.0, 10.0, 60.0)).subdivide().subdivide()
    return np.asarray(box.vertices), np.asarray(box.faces)


def test_working_masks_leave_out_the_cut_band_and_the_surround(phantoms):
    cameras = phantoms.make_cameras(size=(200, 200), pixel=1.0)
    bone = BoneModel("cut", *_subdivided_box(), np.eye(4))
    caps = [truncation_caps(bone, volume_over(-40.0, 30.0))]
    field = np.ones((200, 200), bool)
    field[:, :20] = False
    masks = working_masks(cameras, 1, {"cam1": field}, caps, [np.eye(4)], px_per_mm=1.5,
                          reach_px=2.0)
    for name, cam in cameras.items():
        mask = masks[name]
        assert mask is not None
        cut = cam.project(np.array([[0.0, 0.0, 30.0]]))[0]
        far = cam.project(np.array([[0.0, 0.0, -20.0]]))[0]
        assert not mask[int(round(cut[1])), int(round(cut[0]))]
        assert mask[int(round(far[1])), int(round(far[0]))]
    assert not masks["cam1"][:, :22].any()  # the surround, eroded by the filters' reach
    assert masks["cam2"][:, :22].any()
    # binned: the same band on the coarser grid
    from fluorotrack.registration.drr_levels import binned_camera

    small = {c: binned_camera(cam, 2) for c, cam in cameras.items()}
    masks2 = working_masks(small, 2, {"cam1": field}, caps, [np.eye(4)], px_per_mm=1.5,
                           reach_px=2.0)
    assert masks2["cam1"].shape == (100, 100)
    assert not masks2["cam1"][:, :11].any()


def test_masked_correlation_ignores_what_lies_outside(phantoms):
    """A strong edge planted where the mask says no leaves the camera scores unchanged."""
    cameras = phantoms.make_cameras(size=(160, 160), pixel=1.5)
    bone = phantoms.make_bone("lump")
    rng = np.random.default_rng(3)
    images = {}
    for c, cam in cameras.items():
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        images[c] = (np.sin(u / 7.0) * np.cos(v / 5.0) + rng.normal(0, 0.1, u.shape)
                     ).astype(np.float32)
    planted = {c: a.copy() for c, a in images.items()}
    valid = {}
    for c, a in planted.items():
        a[:, :40] += 50.0 * (np.arange(40) > 20)  # a field edge, much stronger than the rest
        m = np.ones(a.shape, bool)
        m[:, :45] = False
        valid[c] = m
    pose = np.eye(4)

    def scores(imgs, masks):
        sim = DrrSimilarity({c: [("x", a)] for c, a in imgs.items()}, cameras, [bone], [None],
                            [pose], sigma=1.0, valid=masks)
        return sim.camera_scores(0, pose)

    clean, dirty = scores(images, valid), scores(planted, valid)
    for c in cameras:
        assert dirty[c] == pytest.approx(clean[c], abs=1e-6)
    unmasked = scores(planted, None)
    assert any(abs(unmasked[c] - clean[c]) > 1e-3 for c in cameras)


def test_preferred_shifts_find_the_view_that_disagrees(phantoms):
    """A frame whose cam1 view shows the bone 4 px to the right: cam1 wants 4 px, cam2 none."""
    from fluorotrack.registration.contours import Roi
    from fluorotrack.registration.drr_similarity import _shifted

    cameras = phantoms.make_cameras(size=(160, 160), pixel=1.5)
    bone = phantoms.make_bone("lump")
    pose = np.eye(4)
    probe = DrrSimilarity({c: [("x", np.zeros((160, 160), np.float32))] for c in cameras},
                          cameras, [bone], [None], [pose], sigma=1.0, pixel_mm=0.5)
    full = Roi(0, 0, 160, 160)
    images = {c: probe.render(0, pose, c, full) for c in cameras}
    images["cam1"] = _shifted(images["cam1"], 4, 0)
    sim = DrrSimilarity({c: [("x", a)] for c, a in images.items()}, cameras, [bone], [None],
                        [pose], sigma=1.0, pixel_mm=0.5)
    shifts = sim.preferred_shifts_mm(0, pose, 3.0)
    assert shifts["cam1"][0] == pytest.approx(2.0)  # 4 px of 0.5 mm
    assert shifts["cam1"][1] > 0.05
    assert shifts["cam2"] == (0.0, 0.0)


def test_bone_status_disagree():
    from fluorotrack.registration.bone_status import bone_status

    cams = {"cam1": 0.5, "cam2": 0.4}
    rules = {"converged": True, "lost_score": 0.1, "drop_tolerance": 0.02, "agree_mm": 1.5,
             "agree_gain": 0.02}
    agree = {"cam1": (0.5, 0.01), "cam2": (0.0, 0.0)}
    assert bone_status(0.8, 0.9, cams, shifts=agree, **rules) == "ok"
    small_gain = {"cam1": (3.0, 0.01), "cam2": (0.0, 0.0)}
    assert bone_status(0.8, 0.9, cams, shifts=small_gain, **rules) == "ok"
    apart = {"cam1": (3.0, 0.05), "cam2": (0.0, 0.0)}
    assert bone_status(0.8, 0.9, cams, shifts=apart, **rules) == "disagree"
    assert bone_status(0.8, 0.9, {"cam1": 0.05, "cam2": 0.4}, shifts=apart, **rules) == "lost"
