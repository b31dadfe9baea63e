import numpy as np
import pytest

from fluorotrack.registration.optimizer import fd_bfgs


def test_recovers_quadratic_minimum_per_block():
    rng = np.random.default_rng(0)
    target = rng.normal(size=12)
    scales = np.linspace(0.5, 3.0, 12)

    def fun(x):
        return float(np.sum(scales * (x - target) ** 2))

    def block(x, b):
        s = slice(6 * b, 6 * b + 6)
        return float(np.sum(scales[s] * (x[s] - target[s]) ** 2))

    res = fd_bfgs(fun, np.zeros(12), steps=(0.5, 0.05), block_fun=block, max_step=10.0)
    np.testing.assert_allclose(res.x, target, atol=1e-3)
    assert res.converged and res.evaluations > 0 and res.iterations > 0
    assert [s["step"] for s in res.stages] == [0.5, 0.05]


def test_coarse_steps_escape_small_ripples():
    # a bowl with ripples whose period is much shorter than the coarse step
    def fun(x):
        return float(np.sum(x**2) + 0.05 * np.sum(np.sin(40.0 * x) ** 2))

    fine_only = fd_bfgs(fun, np.full(6, 2.0), steps=(0.01,), max_iterations=200)
    schedule = fd_bfgs(fun, np.full(6, 2.0), steps=(0.5, 0.1, 0.01), max_iterations=200)
    assert np.abs(schedule.x).max() < 0.1
    assert schedule.fun < fine_only.fun


def test_iteration_cap_reports_not_converged():
    res = fd_bfgs(lambda x: float(np.sum((x - 100.0) ** 2)), np.zeros(6), steps=(0.1,),
                  max_iterations=2, max_step=0.5)
    assert not res.converged and "iteration limit" in res.message


def test_rejects_bad_block_size():
    with pytest.raises(ValueError):
        fd_bfgs(lambda x: 0.0, np.zeros(5))


def test_exact_terms_keep_a_hinge_penalty_from_stalling_the_stage():
    """A penalty that is zero near the optimum but positive within one step ``h`` of it:
    differentiated with ``h`` it gives a gradient pointing away from a barrier the point
    does not touch and the stage stalls; with its own small step the optimum is reached."""

    def image(x, _b=0):
        return 0.01 * (x[0] - 1.25) ** 2

    def penalty(x, _b=0):
        return 1000.0 * max(0.0, x[0] - 1.3)

    def total(x):
        return image(x) + penalty(x)

    stalled = fd_bfgs(total, np.array([0.9]), steps=(0.25,), block_size=1)
    assert abs(stalled.x[0] - 1.15) < 1e-9
    assert stalled.message.startswith("no decrease along steepest descent")
    res = fd_bfgs(total, np.array([0.9]), steps=(0.25,), block_fun=image, block_size=1,
                  exact_block_fun=penalty)
    assert abs(res.x[0] - 1.25) < 0.01 and res.converged
