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


def _errors(trial, mode):
    bones = trial.load_bones()
    initial = poses_by_bone(read_poses_csv(trial.root / "initial" / "poses.csv"))
    truth = poses_by_bone(read_poses_csv(trial.truth))
    registrar = registrar_from_trial(trial, RegistrationOptions(similarity=mode))
    result = {b: {} for b in bones}
    for f in range(trial.n_frames):
        res = registrar.register(
            registrar.prepare(trial.read_frame(f), frame=f),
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
