"""The search's views and choice: the image intensifier's field, the drr finalists."""

from __future__ import annotations

import cv2
import numpy as np

from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.initialization.coarse import body_mask, coarse_view, field_of_view
from fluorotrack.initialization.drr_choice import choose_with_drr, finalists
from fluorotrack.initialization.search import BoneGroup, Candidate
from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions


def _intensifier_frame(size=200, radius=90, seed=0):
    """Attenuation image (bone bright): black surround of a circular field -> brightest."""
    rng = np.random.default_rng(seed)
    image = 40.0 + rng.normal(0, 1.0, (size, size))
    cv2.circle(image, (size // 2 + 10, size // 2 - 10), 25, 120.0, -1)  # a bone-bright blob
    yy, xx = np.mgrid[:size, :size]
    outside = (xx - size / 2) ** 2 + (yy - size / 2) ** 2 > radius ** 2
    image[outside] = 255.0
    return image.astype(np.float32), outside


def test_field_of_view_is_the_intensifier_circle_and_absent_without_a_surround():
    image, outside = _intensifier_frame()
    field = field_of_view(image)
    assert field is not None
    assert np.mean(field.astype(bool) == ~outside) > 0.999
    plain = image.copy()
    plain[outside] = 40.0  # no dark surround: nothing to mask
    assert field_of_view(plain) is None
    # a bright structure touching one border (a spine leaving the view) is no surround
    column = plain.copy()
    column[:, 90:110] = 255.0
    assert field_of_view(column) is None


def test_coarse_view_ignores_the_rim_of_the_field(cameras):
    cam = next(iter(cameras.values()))
    image, outside = _intensifier_frame(size=cam.width)
    view = coarse_view("c", cam, image, 1.0, sigma=1.0, mask_erode_px=-1)
    magnitude = np.hypot(view.gx, view.gy)
    yy, xx = np.mgrid[:cam.height, :cam.width]
    r = np.hypot(xx - cam.width / 2, yy - cam.height / 2)
    assert magnitude[(r > 86) & (r < 100)].max() == 0.0  # the rim: no gradient
    assert magnitude[(r > 10) & (r < 60)].max() > 10.0   # the blob's edge is kept
    # the subject's mask is computed inside the field only (the surround is no subject)
    mask = body_mask(image, 0, inside=field_of_view(image))
    assert mask is None or mask[outside].max() == 0.0


def test_finalists_keep_distinct_poses_best_first(phantoms):
    bone = phantoms.make_bone()
    group = BoneGroup(["lump"], [bone], [np.eye(4)])
    near = params_to_transform(np.array([1.0, 0, 0, 0, 0, 0]), bone.centroid)
    far = params_to_transform(np.array([20.0, 0, 0, 0, 0, 0]), bone.centroid)
    ranked = [Candidate(np.eye(4), 3.0, 1.0), Candidate(near, 2.0, 1.0),
              Candidate(far, 1.0, 1.0)]
    kept = finalists(ranked, group, 3)
    assert [c.score for c in kept] == [3.0, 1.0]


def test_drr_choice_prefers_the_true_placement_over_a_better_ranked_wrong_one(
        phantoms, cameras):
    bone = phantoms.make_bone()
    bones = {"lump": bone}
    truth = params_to_transform(np.array([2.0, -1.0, 1.5, 0.1, -0.05, 0.08]), bone.centroid)
    images = phantoms.render_images(cameras, bones, {"lump": truth}, seed=5)
    registrar = FrameRegistrar(cameras, bones, options=RegistrationOptions(
        similarity="drr", intensity="linear-dark", use_penalty=False))
    group = BoneGroup(["lump"], [bone], [np.eye(4)])
    start = params_to_transform(np.array([0.6, 0.4, -0.5, 0.01, 0.02, -0.01]),
                                bone.centroid) @ truth
    flipped = params_to_transform(np.array([0, 0, 0, np.pi, 0, 0]), bone.centroid) @ truth
    ranked = [Candidate(flipped, 5.0, 1.0), Candidate(start, 4.0, 1.0)]
    best, refined = choose_with_drr(registrar, images, group, ranked, count=2, step_mm=1.0,
                                    max_evaluations=120)
    assert len(refined) == 2 and refined[0] is best
    d = np.linalg.norm(group.centre_world(best.tf_world_group) - group.centre_world(truth))
    cos = (np.trace(best.tf_world_group[:3, :3].T @ truth[:3, :3]) - 1) / 2
    assert d < 0.5 and np.degrees(np.arccos(np.clip(cos, -1, 1))) < 1.0


def test_floored_ncc_is_opencvs_on_texture_and_low_on_an_empty_window():
    from fluorotrack.initialization.coarse import floored_ncc

    rng = np.random.default_rng(2)
    image = rng.normal(size=(60, 80)).astype(np.float32)
    template = image[10:30, 20:45].copy()
    ours = floored_ncc(image, template)
    theirs = cv2.matchTemplate(image, template, cv2.TM_CCOEFF_NORMED)
    assert ours.shape == theirs.shape
    assert ours[10, 20] > 0.95  # the window's variance may be floored at the median
    assert np.abs(ours - theirs).max() < 0.5 and np.unravel_index(ours.argmax(), ours.shape) \
        == (10, 20)
    # a window nearly empty but for a few pixels that match: OpenCV rewards it, ours not
    sparse = np.zeros((60, 80), np.float32)
    sparse[:30, :] = image[:30, :]
    sparse[40:60, 50:75] = 0.0
    sparse[45, 55] = template[5, 5]
    sparse[48, 60] = template[8, 10]
    assert floored_ncc(sparse, template)[40, 50] < 0.2
