"""Dynamics against independent computations: expm for the linear part, solve_ivp for the model."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from f16_env.dynamics import rk4_step, state_derivative, state_jacobian
from f16_env.model import (
    A_MATRIX,
    B_MATRIX,
    G_SIGN_DEFAULT,
    G_SIGN_LITERAL,
    K_SEED,
    THETA_TRUE,
    check_g_sign,
    theta_to_matrices,
)


def linear_theta():
    theta = np.array(THETA_TRUE)
    theta[16:] = 0.0  # drop f and g: the linear part only
    return theta


def test_theta_layout_matches_table_ii():
    a, b, nonlinear = theta_to_matrices(THETA_TRUE)
    np.testing.assert_array_equal(a, A_MATRIX)
    np.testing.assert_array_equal(b, B_MATRIX)
    np.testing.assert_array_equal(nonlinear, [0.7, 0.075, 0.7, 0.01, 0.7, 0.7])
    # Table II's first column, as printed in the seed.
    assert THETA_TRUE[[0, 4, 6, 12, 21]].tolist() == [-0.322, 1.0, -30.649, -0.7331, 0.7]


def test_linear_part_against_expm():
    x0 = np.array([[0.1, -0.2, 0.3, -0.1]])
    u = np.array([[2.0, -3.0]])
    dt, steps = 0.01, 200
    x = x0
    for _ in range(steps):
        x = rk4_step(x, u, dt, linear_theta(), G_SIGN_DEFAULT)
    # Exact ZOH solution of dx/dt = A x + B u via the augmented matrix exponential.
    m = np.zeros((6, 6))
    m[:4, :4], m[:4, 4:] = A_MATRIX, B_MATRIX
    exact = expm(m * dt * steps) @ np.concatenate([x0[0], u[0]])
    np.testing.assert_allclose(x[0], exact[:4], atol=1e-8)


@pytest.mark.parametrize("g_sign", [G_SIGN_DEFAULT, G_SIGN_LITERAL])
def test_full_model_against_solve_ivp(g_sign):
    def rhs(_t, x, u):
        beta, _, p, r = x
        gamma = np.exp(-(beta**2) / (2 * 1.5**2))
        cs = np.cos(0.1 * p - 1.5) * np.sin(0.1 * r)
        f = np.array([0, 0, 0.7 * gamma + 0.075 * cs, 0.7 * gamma + 0.01 * cs])
        g = np.array([[0, 0], [0, 0], [0.7 * gamma, 0], [0, 0.7 * gamma]])
        return A_MATRIX @ x + B_MATRIX @ u + f + g_sign * g @ u

    rng = np.random.default_rng(0)
    x = np.array([0.3, -0.5, 0.8, -0.4])
    dt = 0.01
    for _ in range(100):
        u = rng.uniform(-5, 5, size=2)
        sol = solve_ivp(rhs, (0, dt), x, args=(u,), rtol=1e-12, atol=1e-12, method="DOP853")
        ours = rk4_step(x[None], u[None], dt, THETA_TRUE, g_sign)[0]
        np.testing.assert_allclose(ours, sol.y[:, -1], atol=1e-8)
        x = sol.y[:, -1]


def test_jacobian_against_finite_differences():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(6, 4))
    u = rng.normal(size=(6, 2)) * 10
    jac = state_jacobian(x, u, THETA_TRUE, G_SIGN_DEFAULT)
    eps = 1e-6
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = eps
        fd = (state_derivative(x + dx, u, THETA_TRUE, -1) - state_derivative(x - dx, u, THETA_TRUE, -1)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-7)


def test_per_row_theta_equals_looped_rows():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(5, 4))
    u = rng.normal(size=(5, 2))
    thetas = THETA_TRUE * (1 + 0.2 * rng.normal(size=(5, 22)))
    batched = rk4_step(x, u, 0.01, thetas, -1.0)
    for i in range(5):
        np.testing.assert_allclose(batched[i], rk4_step(x[i : i + 1], u[i : i + 1], 0.01, thetas[i], -1.0)[0], atol=1e-12)


def test_g_sign_stability():
    """DESIGN.md: literal g makes eig(A - (B + g(0)) K) reach +54; the minus sign is stable."""

    def worst_real_part(g_sign, gamma):
        b = np.array(B_MATRIX)
        b[2, 0] += g_sign * 0.7 * gamma
        b[3, 1] += g_sign * 0.7 * gamma
        return np.linalg.eigvals(A_MATRIX - b @ K_SEED).real.max()

    assert worst_real_part(G_SIGN_LITERAL, 1.0) == pytest.approx(54.2, abs=0.1)
    for gamma in np.linspace(0, 1, 21):
        assert worst_real_part(G_SIGN_DEFAULT, gamma) <= -0.49


def test_literal_sign_diverges_in_closed_loop():
    x = np.array([[0.01, 0.0, 0.0, 0.0]])
    for _ in range(300):
        u = -x @ K_SEED.T
        x = rk4_step(x, u, 0.001, THETA_TRUE, G_SIGN_LITERAL)
    assert np.abs(x).max() > 1.0  # left the small-angle region within 0.3 s


def test_bad_arguments():
    with pytest.raises(ValueError, match="`g_sign` must be"):
        check_g_sign(0.0)
    with pytest.raises(ValueError, match="`theta` must have shape"):
        rk4_step(np.zeros((2, 4)), np.zeros((2, 2)), 0.01, np.zeros((3, 22)), -1.0)
    with pytest.raises(ValueError, match="`u` must have shape"):
        state_derivative(np.zeros((2, 4)), np.zeros((1, 2)), THETA_TRUE, -1.0)
