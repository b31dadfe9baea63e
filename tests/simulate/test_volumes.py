import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.imaging.drr import RayGeometry, hu_to_mu, render_drr
from fluorotrack.models.volume import Volume
from fluorotrack.simulate.volumes import build_scene


def _phantom():
    """Water cylinder-ish block with two 'bones' (labels 5 and 6) and a contrast vessel (9)."""
    shape = (40, 36, 30)
    hu = np.full(shape, -1000.0, dtype=np.float32)
    hu[4:36, 4:32, 2:28] = 30.0
    labels = np.zeros(shape, dtype=np.uint8)
    hu[14:24, 12:22, 4:12] = 700.0
    labels[14:24, 12:22, 4:12] = 5
    hu[14:24, 12:22, 15:24] = 900.0
    labels[14:24, 12:22, 15:24] = 6
    hu[28:32, 10:14, 2:28] = 400.0
    labels[28:32, 10:14, 2:28] = 9
    affine = np.diag([0.8, -0.8, 1.5, 1.0])  # flipped j axis, like the real CT
    affine[:3, 3] = [-15.0, 14.0, -20.0]
    return Volume(hu, affine), Volume(labels, affine)


def _rays():
    source = np.array([0.0, -600.0, 0.0])
    au = np.array([0.4, 0.0, 0.0])
    av = np.array([0.0, 0.0, -0.4])
    first = np.array([0.0, 400.0, 0.0]) - 49.5 * au - 39.5 * av
    return RayGeometry.from_detector(source, first, au, av, 100, 80)


def test_background_plus_bones_at_rest_is_the_ct():
    ct, lab = _phantom()
    scene = build_scene(ct, lab, {"A": 5, "B": 6}, fov="thorax")
    rays = _rays()
    expected = render_drr(hu_to_mu(ct.data), ct.affine, rays, tf_world_volume=scene.tf_world_ct)
    got = render_drr(scene.background_mu, scene.background_affine, rays,
                     tf_world_volume=scene.tf_world_ct)
    for bone in scene.bones.values():
        render_drr(bone.mu, bone.affine, rays, tf_world_volume=scene.tf_world_ct, out=got)
    assert expected.max() > 0.3
    np.testing.assert_allclose(got, expected, atol=2e-3 * expected.max())
    # the isocentre is the centroid of the moving bones' voxels
    idx = np.argwhere(np.isin(lab.data, [5, 6])).astype(float)
    centre = idx.mean(0) @ ct.affine[:3, :3].T + ct.affine[:3, 3]
    np.testing.assert_allclose(scene.isocentre_ct, centre)


def test_moved_bone_leaves_soft_tissue():
    ct, lab = _phantom()
    scene = build_scene(ct, lab, {"A": 5}, hidden={"B": 6}, fov="thorax")
    assert scene.settings["fill_hu"]["A"] == pytest.approx(30.0)
    # nothing of A or the hidden B stays in the background: it is soft tissue there
    bg_max = scene.background_mu.max()
    assert bg_max < hu_to_mu(np.array([400.0]))[0] + 1e-6  # only the vessel remains dense
    assert scene.bones["A"].mu.max() > 0.02


def test_contrast_removed_and_limb_field():
    ct, lab = _phantom()
    scene = build_scene(ct, lab, {"A": 5, "B": 6}, no_contrast=[9], fov="limb",
                        limb_radius_mm=4.0)
    assert scene.background_mu.max() <= hu_to_mu(np.array([60.0]))[0] + 1e-6
    # the limb field crops the volume close to the bones
    assert scene.background_mu.shape[0] < ct.data.shape[0]
    assert np.any(scene.background_mu == 0.0)  # air beyond the radius


def test_bad_inputs():
    ct, lab = _phantom()
    with pytest.raises(InputError, match="absent"):
        build_scene(ct, lab, {"A": 77})
    with pytest.raises(InputError, match="fov"):
        build_scene(ct, lab, {"A": 5}, fov="head")
