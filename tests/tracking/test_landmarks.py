import numpy as np
import trimesh

from fluorotrack.geometry.transforms import apply_transform, make_transform
from fluorotrack.models.bone import BoneModel
from fluorotrack.tracking.landmarks import (
    select_landmarks,
    select_landmarks_for_bones,
    silhouette_mask,
)


def test_silhouette_of_a_sphere_is_a_disc(scene, images_at):
    cam = scene["cameras"]["cam1"]
    mask = silhouette_mask(scene["bone"], np.eye(4), cam)
    # radius 16 mm at 1000 mm with f = 2000 px: about 32 px
    area = mask.sum()
    assert abs(area - np.pi * 32.0**2) / (np.pi * 32.0**2) < 0.05
    assert mask[100, 100] and not mask[5, 5]


def test_selected_landmarks_are_separated_points_of_the_bone(scene, images_at):
    cams, bone = scene["cameras"], scene["bone"]
    images = images_at(np.eye(4))
    sizes = {n: 11 for n in cams}
    lm = select_landmarks(bone, np.eye(4), cams, images, sizes, n_landmarks=6)
    assert 3 <= lm.shape[0] <= 6
    # every landmark is a mesh vertex or inside the (radius 16 mm) sphere
    d = np.linalg.norm(bone.vertices[None] - lm[:, None], axis=2).min(axis=1)
    assert np.all((d < 1e-9) | (np.linalg.norm(lm, axis=1) < 16.0))
    for cam in cams.values():
        uv = cam.project(lm)
        gaps = np.linalg.norm(uv[:, None] - uv[None], axis=2) + 1e3 * np.eye(len(lm))
        assert gaps.min() >= 11
    again = select_landmarks(bone, np.eye(4), cams, images, sizes, n_landmarks=6)
    np.testing.assert_array_equal(lm, again)  # deterministic


def test_landmarks_avoid_other_bones_and_flat_images(scene, images_at):
    cams, bone = scene["cameras"], scene["bone"]
    images = images_at(np.eye(4))
    sizes = {n: 11 for n in cams}
    box = trimesh.creation.box(extents=[40.0, 40.0, 40.0])
    other = BoneModel("O", box.vertices, box.faces, np.eye(4))
    tf_other = make_transform(np.eye(3), [20.0, 20.0, 20.0])  # covers one octant's views
    lm = select_landmarks(bone, np.eye(4), cams, images, sizes, n_landmarks=6,
                          others={"O": (other, tf_other)})
    assert lm.shape[0] >= 1
    for cam in cams.values():
        covered = silhouette_mask(other, tf_other, cam)
        uv = np.round(cam.project(apply_transform(np.eye(4), lm))).astype(int)
        assert not covered[uv[:, 1], uv[:, 0]].any()
    both = select_landmarks_for_bones({"B": bone, "O": other}, {"B": np.eye(4), "O": tf_other},
                                      cams, images, sizes, names=["B"], n_landmarks=6)
    assert list(both) == ["B"]
    np.testing.assert_array_equal(both["B"], lm)
    flat = {n: np.full_like(im, 3000) for n, im in images.items()}
    assert select_landmarks(bone, np.eye(4), cams, flat, sizes).shape == (0, 3)
