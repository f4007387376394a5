"""Tests of the state parameterisation (seed eq. 8, 10, 14, 16, 25) against closed forms and scipy."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from estimators import state_param as sp


def test_filter_coefficients_closed_form():
    a, b, c = sp.filter_coefficients(500.0, 0.01)
    assert a == pytest.approx(np.exp(-5.0))
    assert b == pytest.approx((1 - np.exp(-5.0)) / 500.0)
    # FOH weight: int_0^dt e^{-lam (dt - s)} s / dt ds
    s = np.linspace(0, 0.01, 200001)
    c_num = np.trapezoid(np.exp(-500.0 * (0.01 - s)) * s / 0.01, s)
    assert c == pytest.approx(c_num, rel=1e-6)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, np.nan])
def test_filter_coefficients_rejects(bad):
    with pytest.raises(ValueError, match="`lam` must be finite and > 0"):
        sp.filter_coefficients(bad, 0.01)
    with pytest.raises(TypeError, match="`dt` must be a real number"):
        sp.filter_coefficients(1.0, "x")


def test_regressor_filter_exact_for_held_input():
    """ZOH step equals the ODE solution with the input held (stiff lambda dt = 5)."""
    rng = np.random.default_rng(0)
    h0, phi = rng.normal(size=(2, 3, 4)), rng.normal(size=(2, 3, 4))
    out = sp.regressor_filter_step(h0, phi, 500.0, 0.01)
    sol = solve_ivp(lambda t, h: -500.0 * h + phi.ravel(), (0, 0.01), h0.ravel(), rtol=1e-11, atol=1e-13, method="LSODA")
    np.testing.assert_allclose(out.ravel(), sol.y[:, -1], atol=1e-9)


def test_state_filter_exact_for_linear_input():
    rng = np.random.default_rng(1)
    l0, y0, y1 = rng.normal(size=(3, 2, 4))
    out = sp.state_filter_step(l0, y0, y1, 500.0, 0.01)
    f = lambda t, l: -500.0 * l + (y0 + (y1 - y0) * t / 0.01).ravel()
    sol = solve_ivp(f, (0, 0.01), l0.ravel(), rtol=1e-11, atol=1e-13, method="LSODA")
    np.testing.assert_allclose(out.ravel(), sol.y[:, -1], atol=1e-9)


@pytest.mark.parametrize("lam", [20.0, 500.0])
def test_eq16_reproduces_the_model_step(lam):
    """With constant Theta, (16) + the exact filters advance y by dt Phi^T Theta (any lambda)."""
    rng = np.random.default_rng(2)
    dt, p = 0.01, 5
    theta = rng.normal(size=(1, p))
    free, h, l = rng.normal(size=(1, 4)), rng.normal(size=(1, p, 4)), rng.normal(size=(1, 4))
    y0 = sp.model_output(free, h, theta, l, lam)
    phi = rng.normal(size=(1, p, 4))
    a, b, c = sp.filter_coefficients(lam, dt)
    h1 = sp.regressor_filter_step(h, phi, lam, dt)
    # solve (16) at k+1 for y1, with l1 = a l + (b - c) y0 + c y1
    rhs = a * free + np.einsum("nkj,nk->nj", h1, theta) + lam * (a * l + (b - c) * y0)
    y1 = rhs / (1 - lam * c)
    l1 = sp.state_filter_step(l, y0, y1, lam, dt)
    np.testing.assert_allclose(sp.model_output(a * free, h1, theta, l1, lam), y1, atol=1e-12)
    np.testing.assert_allclose(y1 - y0, dt * np.einsum("nkj,nk->nj", phi, theta), atol=1e-12)


def test_zoh_on_l_would_be_five_times_slow():
    """Documented reason for the FOH: holding y makes (16) advance by b instead of dt."""
    a, b, c = sp.filter_coefficients(500.0, 0.01)
    assert b / 0.01 == pytest.approx(0.2, abs=0.01)


def test_error_and_estimate():
    z, tau, y = np.ones((1, 4)), 0.5 * np.ones((1, 4)), 2 * np.ones((1, 4))
    x_tau = sp.excited_measurement(z, tau)
    np.testing.assert_array_equal(x_tau, 1.5 * np.ones((1, 4)))
    np.testing.assert_array_equal(sp.output_error(x_tau, y), -0.5 * np.ones((1, 4)))
    np.testing.assert_array_equal(sp.state_estimate(y, tau), 1.5 * np.ones((1, 4)))


def test_transition_matches_expm_and_lambda_case():
    rng = np.random.default_rng(3)
    jac = rng.normal(size=(2, 4, 4)) * 3
    m, g = sp.transition_coefficients(jac, 0.01)
    for i in range(2):
        big = np.zeros((8, 8))
        big[:4, :4], big[:4, 4:] = jac[i] * 0.01, np.eye(4) * 0.01
        e = expm(big)
        np.testing.assert_allclose(m[i], e[:4, :4], atol=1e-13)
        np.testing.assert_allclose(g[i], e[:4, 4:], atol=1e-13)
    m, g = sp.transition_coefficients(-20.0 * np.eye(4)[None], 0.01)
    a, b, _ = sp.filter_coefficients(20.0, 0.01)
    np.testing.assert_allclose(m[0], a * np.eye(4), atol=1e-14)
    np.testing.assert_allclose(g[0], b * np.eye(4), atol=1e-14)
    with pytest.raises(ValueError, match="`jac` must have shape"):
        sp.transition_coefficients(np.zeros((4, 4)), 0.01)


def test_sensitivity_step_matches_finite_differences_of_linear_model():
    """For dy/dt = J y + Phi^T theta (Phi, J held), S = dy/dtheta from the step matches FD."""
    rng = np.random.default_rng(4)
    jac, phi = rng.normal(size=(4, 4)), rng.normal(size=(3, 4))
    theta, y0 = rng.normal(size=3), rng.normal(size=4)
    dt = 0.05
    m, g = sp.transition_coefficients(jac[None], dt)
    step = lambda th: m[0] @ y0 + g[0] @ (phi.T @ th)
    fd = np.stack([(step(theta + 1e-6 * e) - step(theta - 1e-6 * e)) / 2e-6 for e in np.eye(3)])
    h = sp.sensitivity_step(np.zeros((1, 3, 4)), phi[None], m, g)
    np.testing.assert_allclose(h[0], fd, atol=1e-8)


def test_rk4_transition_is_the_rk4_step_of_the_linear_model():
    """M, G of the rpem law are exactly dy1/dy0 and dy1/db of one RK4 step of dy/dt = J y + b."""
    from estimators.state_param import _rk4_transition_row

    rng = np.random.default_rng(7)
    jac, dt = rng.normal(scale=20.0, size=(4, 4)), 0.01

    def rk4(y0, b):
        f = lambda y: jac @ y + b  # noqa: E731
        k1 = f(y0)
        k2 = f(y0 + 0.5 * dt * k1)
        k3 = f(y0 + 0.5 * dt * k2)
        k4 = f(y0 + dt * k3)
        return y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    eye = np.eye(4)
    m_ref = np.column_stack([rk4(eye[i], np.zeros(4)) for i in range(4)])
    g_ref = np.column_stack([rk4(np.zeros(4), eye[i]) for i in range(4)])
    m, g = np.empty((4, 4)), np.empty((4, 4))
    _rk4_transition_row(jac, dt, m, g)
    np.testing.assert_allclose(m, m_ref, atol=1e-13)
    np.testing.assert_allclose(g, g_ref, atol=1e-15)
    exact_m = sp.transition_coefficients(jac[None], dt)[0][0]
    assert np.abs(m - exact_m).max() > 1e-8  # not expm: the RK4 step's own derivative
