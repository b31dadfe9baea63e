import numpy as np
import pytest

from fluorotrack.geometry.transforms import (
    apply_transform,
    params_to_transform,
    rotation_angle_deg,
)
from fluorotrack.tracking.predict import TemplateOptions, constant_velocity, predict_by_templates


def _errors(tf, tf_true, centre=(0.0, 0.0, 0.0)):
    centre = np.asarray(centre)
    d = np.linalg.norm(apply_transform(tf, centre) - apply_transform(tf_true, centre))
    a = rotation_angle_deg(tf[:3, :3] @ tf_true[:3, :3].T)
    return d, a


def test_constant_velocity_extrapolates_a_uniform_motion_exactly():
    centre_model = np.array([5.0, -2.0, 40.0])
    step = np.array([1.0, -0.5, 2.0, 0.02, -0.03, 0.05])
    tfs = [params_to_transform(np.array([3.0, 1, 0, 0.1, 0, 0]), np.zeros(3))]
    for _ in range(6):
        c = apply_transform(tfs[-1], centre_model)
        tfs.append(params_to_transform(step, c) @ tfs[-1])
    np.testing.assert_allclose(constant_velocity(tfs[0], 0, tfs[1], 1, 4, centre_model),
                               tfs[4], atol=1e-9)
    np.testing.assert_allclose(constant_velocity(tfs[2], 2, tfs[4], 4, 6, centre_model),
                               tfs[6], atol=1e-9)
    # backwards in time (reverse tracking)
    np.testing.assert_allclose(constant_velocity(tfs[6], 6, tfs[5], 5, 3, centre_model),
                               tfs[3], atol=1e-9)
    np.testing.assert_allclose(constant_velocity(tfs[0], 0, tfs[1], 1, 1, centre_model),
                               tfs[1], atol=1e-12)
    with pytest.raises(ValueError):
        constant_velocity(tfs[0], 1, tfs[1], 1, 2, centre_model)


@pytest.mark.parametrize(
    "motion",
    [
        [4.0, -3.0, 2.0, 0.0, 0.0, 0.0],
        [2.0, 5.0, -3.0, 0.04, -0.03, 0.06],  # about 4.5 deg
        [-6.0, 2.0, 6.0, -0.05, 0.05, 0.02],
    ],
)
def test_template_prediction_recovers_known_motion(scene, images_at, motion):
    tf0 = np.eye(4)
    tf1 = params_to_transform(np.array(motion), np.zeros(3))
    img0, img1 = images_at(tf0), images_at(tf1)
    landmarks = scene["blobs"][:12]
    opts = TemplateOptions(template_px=15, search_px=30, min_correlation=0.6)
    pred = predict_by_templates(scene["cameras"], landmarks, tf0, img0, img1, options=opts)
    assert pred.tf_world_bone is not None, pred.reason
    assert pred.n_matched >= 5
    d, a = _errors(pred.tf_world_bone, tf1)
    d0, a0 = _errors(tf0, tf1)
    # translation well recovered; rotation only roughly at 2 px/mm (templates of a 3D
    # texture deform under rotation): a prediction for registration to refine
    assert d < 0.5 and a < max(1.5, 0.35 * a0), (d, a, a0)
    assert d < 0.2 * d0


def test_template_search_is_centred_on_the_guess(scene, images_at):
    tf0 = np.eye(4)
    tf1 = params_to_transform(np.array([14.0, 0, -12.0, 0, 0, 0]), np.zeros(3))  # ~ 28 px shift
    img0, img1 = images_at(tf0), images_at(tf1)
    landmarks = scene["blobs"][:12]
    opts = TemplateOptions(template_px=15, search_px=8, min_correlation=0.7)
    blind = predict_by_templates(scene["cameras"], landmarks, tf0, img0, img1, options=opts)
    guess = params_to_transform(np.array([12.0, 0, -10.0, 0, 0, 0]), np.zeros(3))
    guided = predict_by_templates(scene["cameras"], landmarks, tf0, img0, img1,
                                  tf_guess=guess, options=opts)
    assert guided.tf_world_bone is not None, guided.reason
    assert _errors(guided.tf_world_bone, tf1)[0] < 0.5
    if blind.tf_world_bone is not None:
        assert _errors(blind.tf_world_bone, tf1)[0] > 1.0


def test_blank_next_frame_gives_no_prediction(scene, images_at):
    tf0 = np.eye(4)
    img0 = images_at(tf0)
    blank = {k: np.full_like(v, 3000) for k, v in img0.items()}
    pred = predict_by_templates(scene["cameras"], scene["blobs"][:10], tf0, img0, blank)
    assert pred.tf_world_bone is None
    assert "matched" in pred.reason
    assert pred.n_landmarks == 10


def test_options_are_validated():
    with pytest.raises(ValueError):
        TemplateOptions(template_px=14)
    with pytest.raises(ValueError):
        TemplateOptions(min_landmarks=2)


def test_consensus_rejects_outlying_landmarks():
    from fluorotrack.tracking.predict import _ransac_rigid

    rng = np.random.default_rng(3)
    src = rng.uniform(-20, 20, (10, 3))
    tf = params_to_transform(np.array([3.0, -2.0, 1.0, 0.05, 0.02, -0.04]), np.zeros(3))
    dst = apply_transform(tf, src) + rng.normal(0, 0.1, (10, 3))
    dst[[1, 4, 7]] += rng.uniform(5, 10, (3, 3))  # three wrong matches
    keep = _ransac_rigid(src, dst, 1.0)
    assert keep.tolist() == [i not in (1, 4, 7) for i in range(10)]
    assert _ransac_rigid(src[:2], dst[:2], 1.0) is None
