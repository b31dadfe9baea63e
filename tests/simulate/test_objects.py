import numpy as np
import trimesh

from fluorotrack.models.bone import BoneModel
from fluorotrack.simulate.geometry import BiplaneGeometry, camera_rays
from fluorotrack.simulate.objects import bone_markers, calibration_objects, calibration_placements


def test_objects_and_placements_see_both_cameras():
    objects = calibration_objects()
    assert set(objects) == {"lframe", "bar", "cube"}
    lf, names = objects["lframe"]
    assert len(names) == len(set(names)) == len(lf)
    assert np.ptp(lf[:, 2]) == 0  # planar
    cube = objects["cube"][0]
    assert np.linalg.matrix_rank(cube - cube.mean(0)) == 3
    rays = camera_rays(BiplaneGeometry(binning=4))
    all_world = []
    for _, obj, tf in calibration_placements():
        np.testing.assert_allclose(tf[:3, :3] @ tf[:3, :3].T, np.eye(3), atol=1e-12)
        pts = objects[obj][0] @ tf[:3, :3].T + tf[:3, 3]
        all_world.append(pts)
        for r in rays.values():
            uv = r.project(pts)
            assert np.all((uv > 0) & (uv < [r.width, r.height]))
            gaps = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
            assert np.median(gaps.min(axis=1)) > 3.0  # beads mostly apart in the image
    world = np.concatenate(all_world)
    assert np.linalg.matrix_rank(world - world.mean(0)) == 3  # not coplanar overall


def test_markers_touch_the_surface():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    tf = np.eye(4)
    bone = BoneModel("s", sphere.vertices, sphere.faces, tf)
    beads = bone_markers(bone, n=4, radius_mm=0.75, seed=2)
    r = np.linalg.norm(beads, axis=1)
    np.testing.assert_allclose(r, 10.75, atol=0.05)
    d = np.linalg.norm(beads[:, None] - beads[None], axis=2)
    assert d[d > 0].min() > 10.0  # spread out
