"""The resumable output-error fit and the online refinement (identify="global", issue #11)."""
import pickle

import gymnasium as gym
import numpy as np
import pytest

from benchmarks.harness import run_episode
from estimators import CLOEWrapper
from estimators.laws import refine_output_error
from estimators.refinement import SENSITIVITY_UNITS, OnlineRefinement, _add_prior, _covariance, _damped_step, output_error_fit, run_fit
from f16_env.model import THETA_TRUE

R = 0.1 * np.eye(4)


@pytest.fixture(scope="module")
def flight():
    """A 30 s closed-loop flight at R = 0.1 I: measurements, inputs, true states, recursive estimates."""
    ep = run_episode(lambda env: CLOEWrapper(env, case="E"), env_kwargs={"noise_cov": 0.1}, seed=3, seconds=30.0)
    return ep.measurement, ep.applied_action[1:], ep.state, ep.theta_hat


def test_fit_is_refine_output_error_resumable(flight):
    # the same Levenberg-Marquardt as laws.refine_output_error, in chunks of work
    z, u, _, th = flight
    z, u = z[:601], u[:600]
    kw = dict(dt=0.01, noise_cov=R, prior_precision=1 / 900, iters=8)
    theta, x0, cov, cost = refine_output_error(z, u, th[600], z[0], **kw)
    fit = output_error_fit(z, u, th[600], z[0], chunk=40, **kw)
    units = []
    while True:
        try:
            units.append(next(fit))
        except StopIteration as stop:
            result = stop.value
            break
    assert max(units) <= 40 * SENSITIVITY_UNITS and len(units) > 20  # spread in bounded pieces
    assert result.n_iterations == 8
    np.testing.assert_allclose(result.theta, theta, rtol=0, atol=1e-8 * np.abs(theta).max())
    np.testing.assert_allclose(result.x0, x0, atol=1e-10)
    assert result.cost == pytest.approx(cost, rel=1e-10)
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))  # compared as correlations: a Cholesky inverse, not a pseudo-inverse
    assert np.abs(result.covariance - cov).max() / 1.0 <= 1e-3 * scale.max() and np.all(np.abs(result.covariance - cov) <= 1e-3 * scale)


def test_fit_algebra_is_the_numpy_expressions():
    # the compiled steps between two passes over the data (issue #11's step budget) compute what
    # their numpy expressions compute (the prior bit for bit), the non-positive-definite fallbacks included
    rng = np.random.default_rng(4)
    theta, mean = rng.normal(size=22), rng.normal(size=22)
    prec = np.full(22, 1 / 900)
    half = rng.normal(size=(26, 40))
    upper = np.triu(half @ half.T)  # what a pass accumulates: the upper triangle
    grad0 = rng.normal(size=26)
    fisher, grad = upper.copy(), grad0.copy()
    _add_prior(fisher, grad, theta, prec, mean)
    expected = np.triu(upper) + np.triu(upper, 1).T + np.diag(np.r_[prec, np.zeros(4)])
    assert np.array_equal(fisher, expected)
    assert np.array_equal(grad, grad0 - np.r_[prec * (theta - mean), np.zeros(4)])
    mu = 1e-3
    damped = fisher + mu * np.diag(np.diag(fisher) + 1e-12)
    low = np.linalg.cholesky(damped)
    step = _damped_step(fisher, grad, mu)
    np.testing.assert_allclose(step, np.linalg.solve(low.T, np.linalg.solve(low, grad)), rtol=1e-9)
    scale = np.r_[np.maximum(np.abs(theta), 1e-3), np.ones(4)]
    cov = _covariance(fisher, theta, 1e-12)
    np.testing.assert_allclose(cov, scale[:, None] * np.linalg.inv(scale[:, None] * fisher * scale[None, :]) * scale[None, :], rtol=1e-8)
    # singular: no prior, a parameter the data never touched -> least squares and the pseudo-inverse
    singular = np.triu(half @ half.T)
    singular[3, :], singular[:, 3] = 0.0, 0.0
    fisher, grad = singular.copy(), grad0.copy()
    grad[3] = 0.0
    _add_prior(fisher, grad, theta, np.zeros(22), mean)
    assert np.array_equal(_damped_step(fisher, grad, 0.0), np.linalg.lstsq(fisher, grad, rcond=None)[0])
    cov = _covariance(fisher, theta, 1e-12)
    assert np.all(np.isfinite(cov)) and abs(cov[3, 3]) < 1e-12  # the pseudo-inverse: nothing known, nothing claimed
    np.testing.assert_allclose(cov, scale[:, None] * np.linalg.pinv(scale[:, None] * fisher * scale[None, :], rcond=1e-12, hermitian=True) * scale[None, :])


def test_building_the_refinement_loads_the_fit_code():
    # the first cycle's env steps must not pay numba's load of the fit (6-12 ms each, issue #11):
    # in a fresh process, nothing is loaded before an OnlineRefinement is built, everything after
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from estimators import refinement as r\n"
        "kernels = (r._normal_equations_chunk, r._cost_chunk, r._add_prior, r._damped_system, r._scaled_inverse)\n"
        "assert not any(k.signatures for k in kernels)\n"
        "r.OnlineRefinement(dt=0.01, noise_cov=0.1 * np.eye(4))\n"
        "assert all(k.signatures for k in kernels), [k.__name__ for k in kernels if not k.signatures]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_fit_of_a_noise_free_flight_is_the_truth(flight):
    _, u, x, _ = flight
    start = THETA_TRUE * 1.02
    result = run_fit(output_error_fit(x[:401], u[:400], start, x[0] + 0.01, dt=0.01, noise_cov=R, iters=30))
    assert result.cost < 1e-12
    np.testing.assert_allclose(result.theta[:6], THETA_TRUE[:6], rtol=1e-5)  # the best-determined rows


def test_predictor_gain_keeps_a_wrong_model_finite(flight):
    # theta = 0 simulated from a wrong initial state: finite with any gain; with gain 0.3 the
    # prediction error stays near the noise level, while the output error does not
    z, u, _, _ = flight
    costs = {g: run_fit(output_error_fit(z, u, np.zeros(22), z[0] + 0.5, dt=0.01, noise_cov=R, iters=0, gain=g)).cost for g in (0.0, 0.3)}
    dof = 4 * z.shape[0]
    assert np.isfinite(costs[0.0]) and costs[0.3] < costs[0.0] and costs[0.3] < 3 * dof
    with pytest.raises(ValueError, match="gain"):
        next(output_error_fit(z, u, THETA_TRUE, z[0], dt=0.01, noise_cov=R, gain=1.0))
    with pytest.raises(ValueError, match="chunk"):
        next(output_error_fit(z, u, THETA_TRUE, z[0], dt=0.01, noise_cov=R, chunk=0))
    with pytest.raises(ValueError, match="theta"):
        next(output_error_fit(z, u, THETA_TRUE[:5], z[0], dt=0.01, noise_cov=R))


def _replay(refinement, z, u, th, until):
    accepted = []
    for k in range(2, until + 1):
        if refinement.step(z[:k], u[: k - 1], th[k - 1]):
            accepted.append(k)
    return accepted


def test_online_refinement_uses_data_up_to_now_and_repeats(flight):
    z, u, x, th = flight
    kw = dict(dt=0.01, noise_cov=R)
    a, b = OnlineRefinement(**kw), OnlineRefinement(**kw)
    acc_a, acc_b = _replay(a, z, u, th, 3001), _replay(b, z, u, th, 3001)
    assert acc_a == acc_b and len(acc_a) >= 2  # deterministic (work counted in units, not time)
    np.testing.assert_array_equal(a.fit.theta, b.fit.theta)
    assert a.fit_n < acc_a[-1] and a.n_cycles >= len(acc_a)  # the fit of the data before its cycle's end
    dof = 4 * a.fit_n - 26
    assert a.fit.cost <= dof + 3 * np.sqrt(2 * dof)  # accepted: consistent with R
    assert a.theta_std.shape == (22,) and np.all(a.theta_std > 0)
    a.reset()
    assert a.fit is None and a.theta_std is None and a.n_cycles == 0


def test_online_refinement_pickles_mid_cycle(flight):
    z, u, _, th = flight
    r = OnlineRefinement(dt=0.01, noise_cov=R)
    _replay(r, z, u, th, 1005)  # the first cycle starts at 10 s
    assert r._cycle is not None  # mid-cycle
    copy = pickle.loads(pickle.dumps(r))
    assert copy._cycle is None and copy._next_n == r._cycle_n  # the copy reruns the running cycle
    for k in range(1006, 3001):
        copy.step(z[:k], u[: k - 1], th[k - 1])
    assert copy.fit is not None and copy.n_cycles >= 2


def test_online_refinement_copies_only_new_rows_and_catches_a_new_flight(flight):
    z, u, _, th = flight
    kw = dict(dt=0.01, noise_cov=R, first_s=1.0, period_s=1.0)
    whole, reserved = OnlineRefinement(**kw), OnlineRefinement(**kw)
    reserved.reserve(3001)  # room for the flight at once: no copy of the flight in a step
    small = OnlineRefinement(**kw)  # grows from 1024 rows by doubling, keeping the rows copied
    for r in (whole, reserved, small):
        _replay(r, z, u, th, 2501)
    np.testing.assert_array_equal(whole.fit.theta, reserved.fit.theta)
    np.testing.assert_array_equal(whole.fit.theta, small.fit.theta)
    assert reserved._z.shape[0] == 3001 and small._z.shape[0] >= 2048
    np.testing.assert_array_equal(small._z[: small._n_copied], z[: small._n_copied])
    other = z + 0.01  # another flight, passed without reset(): caught when the next cycle copies
    with pytest.raises(ValueError, match="reset"):
        for k in range(2502, 3001):
            small.step(other[:k], u[: k - 1], th[k - 1])
    small.reset()
    _replay(small, other, u, th, 500)  # after reset() the new flight is taken
    assert small.n_cycles >= 1


def test_estimator_record_reserved_at_reset_keeps_the_flight():
    env = gym.make("F16Lateral-v0", noise_cov=0.1)
    cloe = CLOEWrapper(env, case="E", identify="global")
    cloe.reset(seed=0)
    assert cloe.estimator._rec_z.shape[0] == 10001 and cloe.refinement._z.shape[0] == 10001  # the TimeLimit's 10000 steps
    for _ in range(50):
        cloe.step(np.zeros(2))
    z, u = cloe.estimator.recorded()
    cloe.estimator.reserve_record(20000)
    z2, u2 = cloe.estimator.recorded()
    np.testing.assert_array_equal(z, z2)
    np.testing.assert_array_equal(u, u2)
    assert z.shape == (51, 1, 4)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"period_s": 0}, "period_s"), ({"work_per_step": -1}, "work_per_step"), ({"first_s": 0.0}, "first_s"),
     ({"gains": (0.3, 0.1)}, "gains"), ({"gains": (1.5, 0.0)}, "gains"), ({"gains": (0.1, 0.3, 0.0)}, "gains"),
     ({"iters": 0}, "iters")],
)  # fmt: skip
def test_online_refinement_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OnlineRefinement(dt=0.01, noise_cov=R, **kwargs)


def _fly(identify_kwargs, seconds=12.0, seed=0):
    env = CLOEWrapper(gym.make("F16Lateral-v0", noise_cov=0.1), case="E", identify="global", identify_kwargs=identify_kwargs)
    obs, info = env.reset(seed=seed)
    thetas, stds = [], []
    from agents.lqr import LQRPolicy

    policy = LQRPolicy()
    for _ in range(int(seconds / 0.01)):
        obs, _, terminated, truncated, info = env.step(policy(info["x_hat"], info["reference"]))
        thetas.append(info["theta_hat"].copy())
        stds.append(info["theta_std"].copy())
        assert not (terminated or truncated)
    return env, np.array(thetas), np.array(stds), obs


def test_wrapper_global_feeds_the_fit_back():
    env, thetas, _, _ = _fly({"first_s": 5.0, "period_s": 1.0})
    r = env.refinement
    assert r is not None and r.fit is not None and r.n_cycles >= 2
    # the recursive law continued from the accepted fit: its estimate is near it, not where it was
    assert np.abs(thetas[-1] - r.fit.theta).max() < np.abs(thetas[300] - r.fit.theta).max()
    _, again, _, _ = _fly({"first_s": 5.0, "period_s": 1.0})
    np.testing.assert_array_equal(thetas, again)  # a seeded flight repeats exactly


def test_wrapper_global_can_report_the_fit_only():
    env, thetas, stds, obs = _fly({"first_s": 5.0, "period_s": 1.0, "feed_back": False})
    r = env.refinement
    np.testing.assert_array_equal(thetas[-1], r.fit.theta)  # info reports the fit
    np.testing.assert_array_equal(stds[-1], r.theta_std)
    np.testing.assert_allclose(obs["theta_hat"], np.clip(r.fit.theta, -env._high[8:], env._high[8:]).astype(np.float32))
    np.testing.assert_array_equal(env.theta_hat, r.fit.theta)
    assert not np.array_equal(env.estimator.theta_hat[0], r.fit.theta)  # the recursive law runs on its own


def test_wrapper_global_loads_the_fit_only_once_it_determines_enough():
    """load_min_determined: below the gate the fit is reported (as feed_back=False), at it loaded."""
    kwargs = {"first_s": 5.0, "period_s": 1.0}
    env, thetas, _, _ = _fly({**kwargs, "load_min_determined": 22})  # a gate no 12 s flight meets
    r = env.refinement
    assert r.fit is not None and r.n_determined < 22 and not r.loads_fit
    np.testing.assert_array_equal(thetas[-1], r.fit.theta)  # reported
    assert not np.array_equal(env.estimator.theta_hat[0], r.fit.theta)  # not loaded
    open_gate, _, _, _ = _fly({**kwargs, "load_min_determined": 0})
    fed, _, _, _ = _fly(kwargs)
    np.testing.assert_array_equal(open_gate.estimator.theta_hat, fed.estimator.theta_hat)  # 0: the default behaviour
    assert r.n_determined == int(np.sum(r.theta_std < 0.3 * np.abs(r.fit.theta)))
    with pytest.raises(ValueError, match="load_min_determined"):
        OnlineRefinement(dt=0.01, noise_cov=R, load_min_determined=23)


def test_wrapper_identify_arguments_are_checked():
    base = gym.make("F16Lateral-v0")
    with pytest.raises(ValueError, match="identify"):
        CLOEWrapper(base, identify="batch")
    with pytest.raises(ValueError, match="identify_kwargs"):
        CLOEWrapper(base, identify_kwargs={"period_s": 1.0})
    with pytest.raises(ValueError, match="least-squares"):
        CLOEWrapper(base, identify="global", law="gradient")
    with pytest.raises(ValueError, match="case"):
        CLOEWrapper(base, case="B", identify="global")
    with pytest.raises(TypeError):
        CLOEWrapper(base, identify="global", identify_kwargs={"bogus": 1})
    assert CLOEWrapper(base).refinement is None


def test_refine_continuation_is_checked_and_counted():
    from benchmarks.refine_basins import FIELDS, check_run

    env = CLOEWrapper(gym.make("F16Lateral-v0", max_episode_steps=200), case="E", refine="episode_end")
    env.reset(seed=0)
    for _ in range(50):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="continuation"):
        env.estimator.refine(continuation=(0.3, 0.1))
    row = check_run("square", 0.1, 0, seconds=4.0)  # the refine-basins benchmark's row
    assert set(row) == set(FIELDS) and not row["lost"]
    assert row["rejected"] == (not row["accepted"] and row["truth_cost"] <= row["limit"])
    assert np.isfinite(row["truth_cost"]) and row["truth_cost"] <= row["limit"]  # 4 s from the truth: consistent
