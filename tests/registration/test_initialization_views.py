"""The search's views and choice: the image intensifier's field, the drr finalists."""

from __future__ import annotations

import cv2
import numpy as np

from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.imaging.field import exposed_field
from fluorotrack.initialization.coarse import body_mask, coarse_field, coarse_view
from fluorotrack.initialization.drr_choice import choose_with_drr, finalists
from fluorotrack.initialization.search import BoneGroup, Candidate
from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions


def _intensifier_frame(size=200, radius=90, seed=0):
    """A raw 8-bit frame (bone dark) in an intensifier's circle with a black surround.

    Returns the frame, its attenuation image (negated: bone bright, the surround the
    brightest) and the surround's pixels.
    """
    rng = np.random.default_rng(seed)
    raw = 200.0 + rng.normal(0, 1.0, (size, size))
    cv2.circle(raw, (size // 2 + 10, size // 2 - 10), 25, 120.0, -1)  # a bone, darker
    yy, xx = np.mgrid[:size, :size]
    outside = (xx - size / 2) ** 2 + (yy - size / 2) ** 2 > radius ** 2
    raw[outside] = 0.0
    raw = np.clip(raw, 0, 255).astype(np.uint8)
    return raw, (255.0 - raw).astype(np.float32), outside


def test_coarse_field_is_the_exposed_field_reduced_and_absent_without_a_surround():
    raw, _, outside = _intensifier_frame()
    full = exposed_field(raw)
    assert full is not None and not full[outside].any()
    small = coarse_field(full, (50, 50))
    assert small is not None and small.shape == (50, 50)
    # a coarse pixel counts as inside only when all of it is inside
    reduced = cv2.resize(full.astype(np.float32), (50, 50), interpolation=cv2.INTER_AREA)
    assert np.array_equal(small.astype(bool), reduced >= 0.999)
    assert coarse_field(None, (50, 50)) is None


def test_coarse_view_ignores_the_rim_of_the_field(cameras):
    cam = next(iter(cameras.values()))
    raw, image, outside = _intensifier_frame(size=cam.width)
    field = exposed_field(raw)
    view = coarse_view("c", cam, image, 1.0, sigma=1.0, mask_erode_px=-1, field=field)
    magnitude = np.hypot(view.gx, view.gy)
    yy, xx = np.mgrid[:cam.height, :cam.width]
    r = np.hypot(xx - cam.width / 2, yy - cam.height / 2)
    assert magnitude[(r > 86) & (r < 100)].max() == 0.0  # the rim: no gradient
    assert magnitude[(r > 10) & (r < 60)].max() > 10.0   # the blob's edge is kept
    # without the field the rim is the strongest edge of the view
    plain = coarse_view("c", cam, image, 1.0, sigma=1.0, mask_erode_px=-1)
    assert np.hypot(plain.gx, plain.gy)[(r > 86) & (r < 100)].max() > 100.0
    # the subject's mask is computed inside the field only (the surround is no subject)
    mask = body_mask(image, 0, inside=coarse_field(field, (cam.width, cam.height)))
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


def test_drr_screening_finds_the_true_placement_below_the_finalists(phantoms, cameras):
    bone = phantoms.make_bone()
    bones = {"lump": bone}
    truth = params_to_transform(np.array([2.0, -1.0, 1.5, 0.1, -0.05, 0.08]), bone.centroid)
    images = phantoms.render_images(cameras, bones, {"lump": truth}, seed=5)
    registrar = FrameRegistrar(cameras, bones, options=RegistrationOptions(
        similarity="drr", intensity="linear-dark", use_penalty=False))
    group = BoneGroup(["lump"], [bone], [np.eye(4)])
    near = params_to_transform(np.array([0.6, 0.4, -0.5, 0.01, 0.02, -0.01]),
                               bone.centroid) @ truth
    flipped = params_to_transform(np.array([0, 0, 0, np.pi, 0, 0]), bone.centroid) @ truth
    moved = params_to_transform(np.array([25.0, 0, 0, 0, 0, 0]), bone.centroid) @ truth
    ranked = [Candidate(flipped, 5.0, 1.0), Candidate(moved, 4.5, 1.0),
              Candidate(near, 4.0, 1.0)]

    def centre_error(tf):
        return np.linalg.norm(group.centre_world(tf) - group.centre_world(truth))

    # the path-length order alone refines the best-ranked wrong one
    best, _ = choose_with_drr(registrar, images, group, ranked, count=1, step_mm=1.0,
                              max_evaluations=20)
    assert centre_error(best.tf_world_group) > 5.0
    # scored once by drr first, the true placement is the one refined
    best, refined = choose_with_drr(registrar, images, group, ranked, count=1, step_mm=1.0,
                                    max_evaluations=20, screen=3)
    assert len(refined) == 1 and centre_error(best.tf_world_group) < 1.5


def test_local_orientations_come_closer_to_the_truth_than_the_sample(phantoms, cameras):
    from fluorotrack.initialization.coarse import coarse_views
    from fluorotrack.initialization.search import InitOptions, scan_orientations
    from fluorotrack.registration.options import RECOMMENDED_SETTINGS

    bone = phantoms.make_bone()
    bones = {"lump": bone}
    truth = params_to_transform(np.array([3.0, -2.0, 2.0, 0.05, -0.03, 0.04]), bone.centroid)
    images = phantoms.render_images(cameras, bones, {"lump": truth}, seed=2)
    images = phantoms.log_converted(images)
    registrar = FrameRegistrar(cameras, bones,
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = BoneGroup(["lump"], [bone], [np.eye(4)])
    # the only sampled orientation is 7 deg from the truth's
    turn = params_to_transform(np.array([0, 0, 0, np.radians(7.0) / np.sqrt(2),
                                         np.radians(7.0) / np.sqrt(2), 0]), bone.centroid)
    reference = turn @ truth
    reference[:3, 3] += 8.0  # and 14 mm off
    views = coarse_views(registrar, images, cameras, group.centre_world(truth), 1.0,
                         mask_mm=-1.0)

    def angle(tf):
        cos = (np.trace(tf[:3, :3].T @ truth[:3, :3]) - 1) / 2
        return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))

    plain = scan_orientations(views, group, reference,
                              InitOptions(orientation_deg=0.0, local_seeds=0))
    assert plain.orientations == 1
    plain = plain.candidates
    assert abs(angle(plain[0].tf_world_group) - 7.0) < 1e-6
    local = scan_orientations(views, group, reference,
                              InitOptions(orientation_deg=0.0, local_seeds=1,
                                          local_step_deg=4.0))
    assert local.orientations == 1 + 26 + 26  # the sample, then 26 around it twice
    local = local.candidates
    assert angle(local[0].tf_world_group) < 3.0
    d = np.linalg.norm(group.centre_world(local[0].tf_world_group)
                       - group.centre_world(truth))
    assert d < 2.0


def test_the_scans_drr_screening_keeps_the_true_placement_ranked_last(phantoms, cameras):
    from fluorotrack.initialization.drr_choice import screen_scan

    bone = phantoms.make_bone()
    bones = {"lump": bone}
    truth = params_to_transform(np.array([2.0, -1.0, 1.5, 0.1, -0.05, 0.08]), bone.centroid)
    images = phantoms.render_images(cameras, bones, {"lump": truth}, seed=5)
    registrar = FrameRegistrar(cameras, bones, options=RegistrationOptions(
        similarity="drr", intensity="linear-dark", use_penalty=False))
    group = BoneGroup(["lump"], [bone], [np.eye(4)])
    near = params_to_transform(np.array([0.6, 0.4, -0.5, 0.01, 0.02, -0.01]),
                               bone.centroid) @ truth
    twin = params_to_transform(np.array([0.8, 0.4, -0.5, 0.01, 0.02, -0.01]),
                               bone.centroid) @ truth  # within 5 mm / 10 deg of near
    wrong = [params_to_transform(np.array([15.0 + 6 * i, 0, 0, 0, 0, 0]), bone.centroid)
             @ truth for i in range(4)]
    scanned = [Candidate(tf, 5.0 - 0.1 * i, 1.0) for i, tf in enumerate(wrong)]
    scanned += [Candidate(near, 1.0, 1.0), Candidate(twin, 0.9, 1.0)]
    kept = screen_scan(registrar, images, group, scanned, count=10, keep=2)
    assert len(kept) == 2 and kept[0].tf_world_group is near  # the twin is not scored
    assert kept[0].score == 1.0  # the scan's own score stays
    # only the scan's best are scored: with count 4 the true placement is not among them
    assert all(c.tf_world_group is not near
               for c in screen_scan(registrar, images, group, scanned, count=4, keep=2))
    assert screen_scan(registrar, images, group, scanned, count=0, keep=2) == []
