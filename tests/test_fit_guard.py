"""The guard that rolls back a loaded fit (identify="global", issue #11's lost flights)."""

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

from agents.lqr import LQRPolicy
from benchmarks.identification_grid import reference_kwargs
from estimators import CLOEWrapper
from estimators.fit_guard import GUARD_THRESHOLD, FitGuard
from estimators.refinement import OnlineRefinement
from f16_env.model import THETA_TRUE

NO_FITS = {"first_s": 500.0}  # no cycle within these flights: the tests load models by hand


def _wrapper(noise_cov=0.1, identify_kwargs=NO_FITS, **env_kwargs):
    env = gym.make("F16Lateral-v0", noise_cov=noise_cov, **env_kwargs)
    return CLOEWrapper(env, case="E", identify="global", identify_kwargs=identify_kwargs)


def _fly(env, steps, policy, info, log=None):
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(policy(info["x_hat"], info["reference"]))
        assert not (terminated or truncated)
        if log is not None:
            log.append(env.fit_guard.statistic)
    return info


def test_shadow_steps_exactly_as_the_wrapper_s_one_call_step():
    """Armed without a load, the shadow (its own compiled stages) and the wrapper's fused step agree bit for bit."""
    env, policy = _wrapper(), LQRPolicy()
    _, info = env.reset(seed=3)
    info = _fly(env, 100, policy, info)
    guard, est = env.fit_guard, env.estimator
    guard.arm(est, 0, n_determined=4)
    for _ in range(300):
        _, _, _, _, info = env.step(policy(info["x_hat"], info["reference"]))
        assert guard.shadow.state.tobytes() == est.state.tobytes()
        assert guard.statistic == 0.0
    assert guard.armed and guard.rollbacks == []


def test_guard_rolls_back_a_wrong_model_and_keeps_the_true_one():
    policy = LQRPolicy()
    statistics = {}
    for name, theta in (("true", THETA_TRUE), ("wrong", 0.3 * THETA_TRUE)):
        env = _wrapper()
        _, info = env.reset(seed=1)
        info = _fly(env, 200, policy, info)
        guard, est = env.fit_guard, env.estimator
        guard.arm(est, 0, n_determined=2)
        est.load_fit(0, theta, 1e-6 * np.eye(22))  # a confident model, as a fit of little data can be
        log: list[float] = []
        _fly(env, 1000, policy, info, log)
        statistics[name] = log
        if name == "true":
            assert guard.rollbacks == [] and guard.armed
            assert max(log) < 0.2 * GUARD_THRESHOLD  # the true model predicts better than the law alone
        else:
            assert len(guard.rollbacks) == 1 and not guard.armed
            assert 2.0 < guard.rollbacks[0] < 12.0
            assert guard.failed_determined == 2 and not guard.allows(2) and guard.allows(3)
            # after the rollback the row is the recursive law alone: theta_hat far from the wrong model
            assert np.abs(est.theta_hat[0] - 0.3 * THETA_TRUE).max() > 0.1
    assert max(statistics["wrong"]) > 0.5 * GUARD_THRESHOLD  # (reset to 0 by the rollback, so never logged above it)


def test_guard_saves_the_flight_issue_11_lost():
    """Doublet, R = 0.5 I, seed 6: the loaded fit of 19 s (one parameter determined) lost the
    aircraft at 27 s; with the guard it is rolled back and the flight goes on."""
    policy = LQRPolicy()
    steps = {}
    for threshold in (math.inf, GUARD_THRESHOLD):
        env = _wrapper(noise_cov=0.5, identify_kwargs={"guard_threshold": threshold}, reference="doublet",
                       reference_kwargs=reference_kwargs("doublet", 6) or None)  # fmt: skip
        _, info = env.reset(seed=6)
        n = 0
        for n in range(1, 3001):
            _, _, terminated, truncated, info = env.step(policy(info["x_hat"], info["reference"]))
            if terminated or truncated:
                break
        steps[threshold] = (n, terminated, env.fit_guard)
    n_off, lost_off, guard_off = steps[math.inf]
    assert lost_off and n_off < 3000 and guard_off is None  # the failure the guard is for
    n_on, lost_on, guard_on = steps[GUARD_THRESHOLD]
    assert not lost_on and n_on == 3000
    assert len(guard_on.rollbacks) >= 1 and 19.0 < guard_on.rollbacks[0] < 27.0


def test_guarded_wrapper_pickles_and_continues_bit_identically():
    env, policy = _wrapper(), LQRPolicy()
    _, info = env.reset(seed=2)
    info = _fly(env, 100, policy, info)
    env.fit_guard.arm(env.estimator, 0, n_determined=1)
    env.estimator.load_fit(0, 0.3 * THETA_TRUE, 1e-6 * np.eye(22))
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    action = policy(info["x_hat"], info["reference"])
    runs = []
    for e in [env, *clones]:
        a, out = action, []
        for _ in range(400):
            obs, _, _, _, i = e.step(a)
            a = policy(i["x_hat"], i["reference"])
            out.append(obs["x_hat"].copy())
        runs.append((np.array(out), list(e.fit_guard.rollbacks)))
    for out, rollbacks in runs[1:]:
        np.testing.assert_array_equal(out, runs[0][0])
        assert rollbacks == runs[0][1]


@pytest.mark.parametrize(
    "kwargs, match",
    [({"guard_threshold": 0.0}, "guard_threshold"), ({"guard_threshold": float("nan")}, "guard_threshold"),
     ({"guard_window_s": 0.001}, "guard_window_s"), ({"guard_window_s": math.inf}, "guard_window_s")],
)  # fmt: skip
def test_guard_arguments_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OnlineRefinement(dt=0.01, noise_cov=0.1 * np.eye(4), **kwargs)


def test_guard_is_off_where_no_fit_is_loaded():
    assert _wrapper(identify_kwargs={"guard_threshold": math.inf}).fit_guard is None
    assert _wrapper(identify_kwargs={"feed_back": False}).fit_guard is None
    assert CLOEWrapper(gym.make("F16Lateral-v0"), case="E").fit_guard is None
    env = _wrapper()
    with pytest.raises(ValueError, match="shadow"):
        FitGuard(env.estimator, dt=0.01)  # the recording estimator itself is no shadow
