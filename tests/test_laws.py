"""Tests of the update laws: closed forms, batch least squares, the guards, Table I."""

import numpy as np
import pytest

from estimators import laws


def test_table_i():
    lam, gamma = laws.seed_gains("E", 22)
    assert lam == 500.0 and gamma.shape == (22,) and gamma[6] == 50000.0 and gamma[14] == 50.0
    assert laws.seed_gains("B", 26)[0] == 20.0
    np.testing.assert_array_equal(laws.seed_gains("D", 48)[1], np.full(48, 2000.0))
    with pytest.raises(ValueError, match="`case` must be one of"):
        laws.seed_gains("F", 22)
    with pytest.raises(ValueError, match="`n_params` must be 22"):
        laws.seed_gains("E", 26)


def test_gradient_closed_form():
    rng = np.random.default_rng(0)
    h, e, gamma = rng.normal(size=(2, 5, 4)), rng.normal(size=(2, 4)), rng.uniform(1, 2, 5)
    out = laws.gradient_update(h, e, gamma=gamma, dt=0.01)
    np.testing.assert_allclose(out, 0.01 * gamma * np.einsum("nkj,nj->nk", h, e))
    outn = laws.gradient_update(h, e, gamma=gamma, dt=0.01, nu=2.0)
    norm = 1 + 2.0 * np.sum(h**2, axis=(1, 2))
    np.testing.assert_allclose(outn, out / norm[:, None])


def test_rls_equals_batch_weighted_least_squares():
    """Recursive least squares with P0 = p0 I equals the regularised batch solution."""
    rng = np.random.default_rng(1)
    p, n_steps, p0 = 4, 60, 1e3
    theta_true = rng.normal(size=p)
    w = np.diag([0.1, 0.2, 0.3, 0.4])
    theta, P = np.zeros((1, p)), p0 * np.eye(p)[None]
    hs, es = [], []
    for _ in range(n_steps):
        h = rng.normal(size=(1, p, 4))
        yk = h[0].T @ theta_true + rng.multivariate_normal(np.zeros(4), w)
        e = yk - h[0].T @ theta[0]
        d, P = laws.rls_update(h, e[None], P, weight=w)
        theta = theta + d
        hs.append(h[0]), es.append(yk)
    winv = np.linalg.inv(w)
    info = np.eye(p) / p0 + sum(h @ winv @ h.T for h in hs)
    rhs = sum(h @ winv @ y for h, y in zip(hs, es))
    np.testing.assert_allclose(theta[0], np.linalg.solve(info, rhs), atol=1e-9)
    np.testing.assert_allclose(P[0], np.linalg.inv(info), atol=1e-10)


def test_rls_forgetting_and_errors():
    h, e, P = np.ones((1, 2, 4)), np.ones((1, 4)), np.eye(2)[None]
    _, P1 = laws.rls_update(h, e, P, weight=np.eye(4), forgetting=0.5)
    _, P2 = laws.rls_update(h, e, P, weight=np.eye(4), forgetting=1.0)
    assert np.trace(P1[0]) > np.trace(P2[0])
    with pytest.raises(ValueError, match="`forgetting` must be in"):
        laws.rls_update(h, e, P, weight=np.eye(4), forgetting=0.0)
    with pytest.raises(ValueError, match="`weight` must have shape"):
        laws.rls_update(h, e, P, weight=np.eye(3))
    with pytest.raises(ValueError, match="`h` must have 3 dimensions"):
        laws.rls_update(h[0], e, P, weight=np.eye(4))


def test_guards():
    th = laws.project_box(np.array([[5.0, -5.0, 0.5]]), -1.0, 1.0)
    np.testing.assert_array_equal(th, [[1.0, -1.0, 0.5]])
    with pytest.raises(ValueError, match="`lo` must be <= `hi`"):
        laws.project_box(np.zeros((1, 2)), 1.0, -1.0)
    P = laws.bound_covariance(np.diag([10.0, 30.0])[None], trace_max=4.0, floor=0.5)
    assert np.trace(P[0]) == pytest.approx(4.0)
    P = laws.bound_covariance(np.diag([1e-9, 1.0])[None], trace_max=4.0, floor=0.5)
    assert P[0, 0, 0] == 0.5


@pytest.mark.parametrize("forgetting", [1.0, 0.995])
def test_joint_gauss_newton_is_a_kalman_update(forgetting: float):
    """The 'rpem' law's update equals a textbook augmented-state Kalman step (forgetting on the
    parameter block of the prediction), and its covariance is symmetric to the last bit."""
    rng = np.random.default_rng(2)
    p = 3
    q = p + 4
    a = rng.normal(size=(q, q))
    P = a @ a.T + np.eye(q)
    mm, gg = np.eye(4) + 0.01 * rng.normal(size=(4, 4)), 0.01 * np.eye(4) + 1e-4 * rng.normal(size=(4, 4))
    phi = rng.normal(size=(p, 4))
    phi[0, 1:] = 0.0  # a sparse row: the zeros are skipped by the law
    nn = gg @ phi.T  # dy_{k+1}/dTheta
    y_pred, theta, x_tau = rng.normal(size=(3, 4))[0], rng.normal(size=p), rng.normal(size=4)
    w, qy = 0.1 * np.eye(4), 1e-3
    F = np.block([[mm, nn], [np.zeros((p, 4)), np.eye(p)]])
    Pm = F @ P @ F.T
    Pm[:4, :4] += qy * np.eye(4)
    Pm[4:, 4:] /= forgetting
    H = np.hstack([np.eye(4), np.zeros((4, p))])
    S = H @ Pm @ H.T + w
    K = Pm @ H.T @ np.linalg.inv(S)
    x_post = np.r_[y_pred, theta] + K @ (x_tau - y_pred)
    P_post = Pm - K @ H @ Pm
    P_k = P.copy()
    y_out, th_out = np.empty(4), np.empty(p)
    rows, small = np.full((3, 4, q), np.nan), np.full((4, 4, 4), np.nan)  # scratch is written before read
    args = (y_pred, theta, mm, gg, phi, P_k, w, x_tau, np.full(4, qy), forgetting)
    assert laws._joint_gn_row(*args, np.inf, 1, y_out, th_out, rows, small)
    np.testing.assert_allclose(np.r_[y_out, th_out], x_post, atol=1e-12)
    np.testing.assert_allclose(P_k, P_post, atol=1e-12)
    np.testing.assert_array_equal(P_k, P_k.T)
    # frozen (adapt = 0): the same state update, Theta and its covariance kept, no cross-covariance
    P_f = P.copy()
    assert laws._joint_gn_row(y_pred, theta, mm, gg, phi, P_f, w, x_tau, np.full(4, qy), forgetting, np.inf, 0, y_out, th_out, rows, small)
    np.testing.assert_allclose(y_out, x_post[:4], atol=1e-12)
    np.testing.assert_array_equal(th_out, theta)
    np.testing.assert_allclose(P_f[:4, :4], P_post[:4, :4], atol=1e-12)
    np.testing.assert_array_equal(P_f[4:, 4:], P[4:, 4:])
    np.testing.assert_array_equal(P_f[:4, 4:], 0.0)
    np.testing.assert_array_equal(P_f[4:, :4], 0.0)
    # a rejected step (|y| over the bound, a non-finite measurement) leaves P as it was
    for bound, meas in ((1e-9, x_tau), (np.inf, np.full(4, np.nan))):
        P_r = P.copy()
        ok = laws._joint_gn_row(y_pred, theta, mm, gg, phi, P_r, w, meas, np.full(4, qy), forgetting, bound, 1, y_out, th_out, rows, small)
        assert not ok
        np.testing.assert_array_equal(P_r, P)
