"""benchmarks.harness: the episode record and the metrics, checked against hand computations."""

import numpy as np
import pytest

from benchmarks.harness import (
    Episode,
    attenuation,
    nees,
    parameter_error,
    per_state_rmse,
    run_episode,
    smooth_offline,
    time_to_converge,
)
from estimators import CLOEWrapper, EKFWrapper, LowPassWrapper


def synthetic_episode(T=9, seed=0, x_cov=None):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(T + 1, 4))
    z = x + rng.normal(scale=0.3, size=x.shape)
    xh = x + rng.normal(scale=0.1, size=x.shape)
    extra = {} if x_cov is None else {"x_cov": x_cov}
    return Episode(
        time=np.arange(T + 1) * 0.01, state=x, measurement=z, reference=np.zeros_like(x), x_hat=xh,
        applied_action=np.zeros((T + 1, 2)), extra=extra,
    )


def test_attenuation_and_rmse_by_hand():
    ep = synthetic_episode(T=9)  # 10 entries: the second half is entries 5..9
    num = sum(((ep.x_hat[k] - ep.state[k]) ** 2).sum() for k in range(5, 10)) / 20
    den = sum(((ep.measurement[k] - ep.state[k]) ** 2).sum() for k in range(5, 10)) / 20
    assert attenuation(ep) == pytest.approx(np.sqrt(num / den), rel=1e-12)
    for j in range(4):
        by_hand = np.sqrt(sum((ep.x_hat[k, j] - ep.state[k, j]) ** 2 for k in range(5, 10)) / 5)
        assert per_state_rmse(ep)[j] == pytest.approx(by_hand, rel=1e-12)
    full = np.sqrt(np.mean((ep.x_hat - ep.state) ** 2) / np.mean((ep.measurement - ep.state) ** 2))
    assert attenuation(ep, start_fraction=0.0) == pytest.approx(full, rel=1e-12)
    with pytest.raises(ValueError, match="start_fraction"):
        attenuation(ep, start_fraction=1.0)


def test_parameter_error_by_hand():
    truth = np.array([1.0, -2.0, 4.0])
    out = parameter_error([1.1, -2.0, 2.0], truth)
    np.testing.assert_allclose(out["per_entry_pct"], [10.0, 0.0, 50.0])
    assert out["median_pct"] == pytest.approx(10.0)
    assert out["max_pct"] == pytest.approx(50.0)
    assert out["norm"] == pytest.approx(np.sqrt(0.01 + 4.0))
    with pytest.raises(ValueError, match="theta_true"):
        parameter_error([1.0], [0.0])
    with pytest.raises(ValueError, match="theta_hat"):
        parameter_error([1.0, 2.0], truth)


def test_time_to_converge():
    truth = np.array([1.0, 1.0, 1.0])
    t = np.arange(6.0)
    # median errors per row: 100, 5, 30, 5, 2, 1 (%): under 10 % for good from t = 3
    hist = 1.0 + np.array([[1.0, 1.0, 1.0], [0.05, 0.05, 0.05], [0.3, 0.3, 0.3], [0.05, 0.5, 0.0], [0.02] * 3, [0.01] * 3])
    assert time_to_converge(t, hist, truth, 10.0) == 3.0
    assert time_to_converge(t, hist, truth, 200.0) == 0.0
    assert np.isnan(time_to_converge(t, hist, truth, 0.5))
    with pytest.raises(ValueError, match="theta_hat_history"):
        time_to_converge(t[:-1], hist, truth, 10.0)
    with pytest.raises(ValueError, match="threshold_pct"):
        time_to_converge(t, hist, truth, 0.0)


def test_nees_by_hand():
    T = 9
    rng = np.random.default_rng(1)
    L = rng.normal(size=(T + 1, 4, 4))
    P = L @ np.swapaxes(L, 1, 2) + np.eye(4)
    ep = synthetic_episode(T=T, x_cov=P)
    vals = [(ep.x_hat[k] - ep.state[k]) @ np.linalg.inv(P[k]) @ (ep.x_hat[k] - ep.state[k]) for k in range(5, 10)]
    assert nees(ep) == pytest.approx(np.mean(vals), rel=1e-10)
    assert np.isnan(nees(synthetic_episode()))


def test_run_episode_records_and_matches_the_env():
    ep = run_episode(None, seed=3, seconds=0.5)
    assert ep.time.shape == (51,) and ep.state.shape == (51, 4) and ep.applied_action.shape == (51, 2)
    np.testing.assert_array_equal(ep.x_hat, ep.measurement)  # no wrapper: x_hat = z
    np.testing.assert_array_equal(ep.applied_action[0], 0.0)
    assert ep.theta_hat is None and not ep.terminated and ep.reason == ""
    # the same seed gives the same flight; the LQR on the state gives another one
    again = run_episode(None, seed=3, seconds=0.5)
    np.testing.assert_array_equal(ep.state, again.state)
    on_state = run_episode(None, seed=3, seconds=0.5, controller="state")
    assert not np.allclose(on_state.applied_action[1:], ep.applied_action[1:])
    # the first action is the LQR's on z_0 (deg, clipped to the surface limits)
    from f16_env.model import K_SEED

    u0 = np.clip(-K_SEED @ (ep.measurement[0] - ep.reference[0]), [-21.5, -30.0], [21.5, 30.0])
    np.testing.assert_allclose(ep.applied_action[1], u0, rtol=1e-5)
    with pytest.raises(ValueError, match="controller"):
        run_episode(None, controller="truth")
    with pytest.raises(ValueError, match="seconds"):
        run_episode(None, seconds=0.0)


def test_run_episode_with_wrappers_records_info():
    ep = run_episode(lambda env: CLOEWrapper(env), seed=0, seconds=0.3)
    assert ep.theta_hat.shape == (31, 22) and ep.theta_std.shape == (31, 22)
    assert {"error", "pe_level", "tau"} <= set(ep.extra)
    ekf = run_episode(lambda env: EKFWrapper(env, model="true"), seed=0, seconds=0.3)
    assert ekf.extra["x_cov"].shape == (31, 4, 4) and np.isfinite(nees(ekf))
    # the LQR on the estimate: the action is the LQR's on x_hat, not on z
    lp = run_episode(lambda env: LowPassWrapper(env), seed=0, seconds=0.3)
    from f16_env.model import K_SEED

    u = np.clip(-(lp.x_hat[5] - lp.reference[5]) @ K_SEED.T, [-21.5, -30.0], [21.5, 30.0])
    np.testing.assert_allclose(lp.applied_action[6], u, rtol=1e-5, atol=1e-5)


def test_policy_with_predict_and_termination():
    class Hard:
        """A policy that only has predict(): full right aileron."""

        def predict(self, obs):
            return np.array([1.0, 0.0], dtype=np.float32), None

    ep = run_episode(None, seed=0, seconds=30.0, policy=Hard(), controller="measurement")
    assert ep.terminated and ep.reason
    assert ep.n_steps < 3000 and ep.state.shape[0] == ep.n_steps + 1


def test_smoother_beats_the_filter():
    ep = run_episode(lambda env: EKFWrapper(env, model="true"), seed=0, seconds=20.0, controller="measurement")
    xs = smooth_offline(ep)
    err_s = np.sqrt(np.mean((xs - ep.state)[1000:] ** 2))
    err_f = np.sqrt(np.mean((ep.x_hat - ep.state)[1000:] ** 2))
    assert xs.shape == ep.state.shape and err_s < 0.7 * err_f < 0.03
