"""Tests of estimators.smoother (RTS vs filterpy and vs the exact Gaussian posterior) and of
estimators.lowpass (closed forms), the two offline / trivial references of the accuracy tables."""

from __future__ import annotations

import doctest

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, rts_smoother

import estimators.lowpass as lowpass_module
from estimators.ekf_models import make_f16_ekf
from estimators.kalman import BatchEKF, LinearProcessModel
from estimators.lowpass import LowPassFilter, lowpass
from estimators.smoother import ekf_rts_smooth, rts_smooth


def _case(rng: np.random.Generator):
    F = np.array([[1.0, 0.1, 0.0], [0.0, 0.95, 0.1], [0.0, -0.2, 0.9]])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Q = np.diag([1e-3, 1e-2, 5e-3])
    R = np.diag([0.2, 0.5])
    P0 = np.eye(3)
    return F, H, Q, R, P0


def test_matches_filterpy_rts_smoother() -> None:
    rng = np.random.default_rng(0)
    F, H, Q, R, P0 = _case(rng)
    T, n = 80, 2
    z = rng.standard_normal((T, n, 2))
    x0 = rng.standard_normal((n, 3))
    ekf = BatchEKF(process_model=LinearProcessModel(F), H=H, R=R, Q=Q, x0=x0, P0=P0, dt=1.0)
    xs, Ps = ekf_rts_smooth(ekf, z)
    for i in range(n):
        kf = KalmanFilter(dim_x=3, dim_z=2)
        kf.F, kf.H, kf.Q, kf.R, kf.x, kf.P = F, H, Q, R, x0[i].reshape(3, 1), P0.copy()
        means, covs = [], []
        for k in range(T):
            if k:
                kf.predict()
            kf.update(z[k, i].reshape(2, 1))
            means.append(kf.x.copy())
            covs.append(kf.P.copy())
        ref_x, ref_P, _, _ = rts_smoother(np.array(means), np.array(covs), np.array([F] * T), np.array([Q] * T))
        np.testing.assert_allclose(xs[:, i], ref_x[:, :, 0], atol=1e-10)
        np.testing.assert_allclose(Ps[:, i], ref_P, atol=1e-10)


def test_matches_the_exact_gaussian_posterior_with_an_input() -> None:
    """The smoother is the exact posterior mean/covariance of a linear-Gaussian model."""
    rng = np.random.default_rng(1)
    F, H, Q, R, P0 = _case(rng)
    B = np.array([[0.0], [0.1], [0.05]])
    T, d = 12, 3
    u = rng.standard_normal((T - 1, 1, 1))
    z = rng.standard_normal((T, 1, 2))
    m0 = np.array([0.3, -0.2, 0.1])
    # joint prior of (x_0 .. x_{T-1}): x_k = F x_{k-1} + B u_{k-1} + w_{k-1}
    mean = np.zeros((T, d))
    cov = np.zeros((T * d, T * d))
    mean[0] = m0
    cov[:d, :d] = P0
    for k in range(1, T):
        mean[k] = F @ mean[k - 1] + B @ u[k - 1, 0]
        prev = slice((k - 1) * d, k * d)
        cur = slice(k * d, (k + 1) * d)
        cov[cur, : k * d] = F @ cov[prev, : k * d]
        cov[: k * d, cur] = cov[cur, : k * d].T
        cov[cur, cur] = F @ cov[prev, prev] @ F.T + Q
    Hbig = np.kron(np.eye(T), H)
    S = Hbig @ cov @ Hbig.T + np.kron(np.eye(T), R)
    gain = cov @ Hbig.T @ np.linalg.inv(S)
    post_mean = mean.ravel() + gain @ (z[:, 0].ravel() - Hbig @ mean.ravel())
    post_cov = cov - gain @ Hbig @ cov
    ekf = BatchEKF(process_model=LinearProcessModel(F, B), H=H, R=R, Q=Q, x0=m0, P0=P0, dt=1.0)
    xs, Ps = ekf_rts_smooth(ekf, z, u)
    np.testing.assert_allclose(xs[:, 0].ravel(), post_mean, atol=1e-10)
    for k in range(T):
        np.testing.assert_allclose(Ps[k, 0], post_cov[k * d : (k + 1) * d, k * d : (k + 1) * d], atol=1e-10)


def test_smoother_beats_the_filter_on_the_f16() -> None:
    rng = np.random.default_rng(2)
    from f16_env.dynamics import rk4_step
    from f16_env.model import K_SEED, THETA_TRUE

    n = 1000
    x = np.zeros((n + 1, 4))
    z = np.empty((n + 1, 4))
    u = np.empty((n, 2))
    for k in range(n + 1):
        z[k] = x[k] + np.sqrt(0.1) * rng.standard_normal(4)
        if k < n:
            u[k] = np.clip(-K_SEED @ z[k], [-21.5, -30], [21.5, 30])
            x[k + 1] = rk4_step(x[k][None], u[k][None], 0.01, THETA_TRUE, -1.0)[0]
    ekf = make_f16_ekf(model="true", process_noise=1e-6)
    xs, Ps = ekf_rts_smooth(ekf, z[:, None], u[:, None])
    ekf_f = make_f16_ekf(model="true", process_noise=1e-6)
    xf = np.empty_like(x)
    for k in range(n + 1):
        if k:
            ekf_f.predict(u[k - 1][None])
        ekf_f.update(z[k][None])
        xf[k] = ekf_f.x[0]
    err_s = np.sqrt(np.mean((xs[:, 0] - x) ** 2))
    err_f = np.sqrt(np.mean((xf - x) ** 2))
    assert err_s < 0.9 * err_f
    np.testing.assert_array_equal(xs[-1, 0], xf[-1])  # the last smoothed state is the filtered one
    assert np.all(np.linalg.eigvalsh(Ps[:, 0]) > 0)


def test_smoother_shape_errors() -> None:
    x = np.zeros((5, 1, 2))
    P = np.zeros((5, 1, 2, 2))
    with pytest.raises(ValueError, match=r"`F` must have shape \(5, 1, 2, 2\), got \(5, 2, 2\)"):
        rts_smooth(x, P, x, P, np.zeros((5, 2, 2)))
    ekf = BatchEKF(process_model=LinearProcessModel(np.eye(2)), H=np.eye(2), R=np.eye(2), Q=np.eye(2), x0=np.zeros(2), P0=np.eye(2), dt=1.0)
    with pytest.raises(ValueError, match=r"`z` must have shape \(n_steps, 1, 2\), got \(5, 2\)"):
        ekf_rts_smooth(ekf, np.zeros((5, 2)))


# -- low-pass filter ---------------------------------------------------------------------------


def test_lowpass_step_response_is_the_exact_discretisation() -> None:
    fc, dt = 2.0, 0.01
    a = np.exp(-2 * np.pi * fc * dt)
    lp = LowPassFilter(cutoff_hz=fc, dt=dt, dim=2, n_batch=3)
    assert np.all(lp.update(np.zeros((3, 2))) == 0.0)
    ys = np.array([lp.update(np.ones((3, 2)))[0, 0] for _ in range(50)])
    np.testing.assert_allclose(ys, 1.0 - a ** np.arange(1, 51), rtol=1e-12)
    # the continuous filter's step response at the sample times, with z held at its newest value
    np.testing.assert_allclose(ys, 1.0 - np.exp(-2 * np.pi * fc * dt * np.arange(1, 51)), rtol=1e-12)


def test_lowpass_function_equals_the_class_and_attenuates_white_noise() -> None:
    rng = np.random.default_rng(3)
    z = rng.standard_normal((4000, 2, 4))
    y = lowpass(z, cutoff_hz=1.0, dt=0.01)
    lp = LowPassFilter(cutoff_hz=1.0, dt=0.01, dim=4, n_batch=2)
    y_cls = np.array([lp.update(zk).copy() for zk in z])
    np.testing.assert_allclose(y, y_cls, atol=1e-12)
    a = np.exp(-2 * np.pi * 0.01)
    # variance of white noise through (1 - a) / (1 - a q^-1): (1 - a)^2 / (1 - a^2)
    np.testing.assert_allclose(np.var(y[500:]), (1 - a) ** 2 / (1 - a**2), rtol=0.1)
    lp.reset()
    assert lp.y is None


def test_lowpass_bad_arguments() -> None:
    with pytest.raises(ValueError, match="`cutoff_hz` must be a positive finite number, got -1"):
        LowPassFilter(cutoff_hz=-1.0, dt=0.01)
    with pytest.raises(ValueError, match=r"`z` must have shape \(1, 4\), got \(4,\)"):
        LowPassFilter(cutoff_hz=1.0, dt=0.01).update(np.zeros(4))
    with pytest.raises(ValueError, match="`z` must be finite"):
        LowPassFilter(cutoff_hz=1.0, dt=0.01, dim=1).update(np.array([[np.inf]]))


def test_lowpass_docstring_examples_run() -> None:
    result = doctest.testmod(lowpass_module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
