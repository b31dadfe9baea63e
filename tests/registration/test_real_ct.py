"""Registration of a small real-CT simulated trial (single-L1, 672 x 552 px, 2 frames)."""

import numpy as np
import pytest

from fluorotrack.evaluation.errors import compute_errors
from fluorotrack.io.poses import poses_by_bone, read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.registration.solve import RegistrationOptions, registrar_from_trial


@pytest.fixture(scope="module")
def single_l1(simulated_trial):
    return load_trial(simulated_trial("single-L1", frames=2, binning=4))


def _errors(trial, mode, images=None):
    bones = trial.load_bones()
    initial = poses_by_bone(read_poses_csv(trial.root / "initial" / "poses.csv"))
    truth = poses_by_bone(read_poses_csv(trial.truth))
    registrar = registrar_from_trial(trial, RegistrationOptions(similarity=mode))
    result = {b: {} for b in bones}
    for f in range(trial.n_frames):
        raw = trial.read_frame(f) if images is None else images[f]
        res = registrar.register(
            registrar.prepare(raw),
            {b: initial[b][f] for b in bones}, frame=f,
        )
        assert res.objective > res.initial_objective
        for b in bones:
            result[b][f] = res.poses[b]
    anat = {b: m.tf_model_anat for b, m in bones.items()}
    return compute_errors(truth, result, anat), compute_errors(truth, initial, anat)


@pytest.mark.slow
def test_gradient_mode_recovers_translation_of_single_l1(single_l1):
    table, baseline = _errors(single_l1, "gradient")
    t = np.abs(table.translation).mean()
    t0 = np.abs(baseline.translation).mean()
    r = np.abs(table.rotation).mean()
    # measured at this size: ~0.2 mm from ~1 mm; rotations stay near their 1 deg start
    # (the edge score's optimum is biased in rotation on these images, see docs)
    assert t < 0.45 and t < 0.6 * t0, (t, t0)
    assert r < 2.0, r


@pytest.mark.slow
def test_paper_method_on_images_that_agree_with_the_mesh(single_l1, phantoms):
    """Same cameras, truth and initial errors, images ray-cast through the voxelised mesh.

    Separates the method's own error from the simulator's image model: here the paper's
    method brings 1 mm / 1 deg down to ~0.09 mm / 0.37 deg (measured, 672 px).
    """
    bones = single_l1.load_bones()
    truth = poses_by_bone(read_poses_csv(single_l1.truth))
    images = [
        phantoms.render_images(single_l1.cameras, bones, {b: truth[b][f] for b in bones},
                               seed=f)
        for f in range(single_l1.n_frames)
    ]
    table, baseline = _errors(single_l1, "paper", images)
    t = np.abs(table.translation).mean()
    r = np.abs(table.rotation).mean()
    assert t < 0.2 and r < 0.6, (t, r)
    assert r < 0.7 * np.abs(baseline.rotation).mean()


@pytest.mark.slow
def test_pathlength_mode_recovers_rotation_of_single_l1(single_l1):
    """The path-length term fixes what the edge terms cannot on the simulator's DRRs."""
    table, baseline = _errors(single_l1, "pathlength")
    t = np.abs(table.translation).mean()
    r = np.abs(table.rotation).mean()
    r0 = np.abs(baseline.rotation).mean()
    # measured at this size with the current meshes: 0.42 deg from 0.88 deg (the edge modes
    # stay near 1 deg). The earlier 0.23 deg came from meshes of an older meshing version
    # that a stale test cache kept; the bound follows the current measurement.
    assert t < 0.3, t
    assert r < 0.45 and r < 0.5 * r0, (r, r0)
