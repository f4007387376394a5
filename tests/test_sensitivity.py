"""The shared RK4 sensitivity kernel against central finite differences of f16_env's rk4_step."""
import numpy as np
import pytest

from estimators.sensitivity import jacobian_and_forcing, rk4_step_sensitivity, sensitivity_work
from f16_env.dynamics import rk4_step, state_derivative, state_jacobian
from f16_env.model import THETA_TRUE

DT = 0.01


def fd_jacobian(x, u, theta, g_sign, h=1e-6):
    """d rk4_step / d [x, u, Theta] (4 x 28) by central differences, relative steps."""
    z = np.concatenate([x, u, theta])
    cols = []
    for c in range(z.size):
        step = h * max(1.0, abs(z[c]))
        zp, zm = z.copy(), z.copy()
        zp[c] += step
        zm[c] -= step
        fp = rk4_step(zp[None, :4], zp[None, 4:6], DT, zp[6:], g_sign)[0]
        fm = rk4_step(zm[None, :4], zm[None, 4:6], DT, zm[6:], g_sign)[0]
        cols.append((fp - fm) / (2 * step))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("g_sign", [-1.0, 1.0])
def test_step_and_sensitivity_match_rk4_step(g_sign):
    rng = np.random.default_rng(0)
    work = sensitivity_work(28)
    for _ in range(5):
        x = rng.normal(scale=[0.3, 0.8, 2.0, 1.0])
        u = rng.normal(scale=10.0, size=2)
        theta = THETA_TRUE * (1 + 0.3 * rng.normal(size=22))
        S = np.concatenate([np.eye(4), np.zeros((4, 24))], axis=1)  # z = [x_k, u, Theta]
        x_next = np.empty(4)
        rk4_step_sensitivity(x, u, theta, DT, g_sign, S, 28, 4, 6, x_next, work)
        np.testing.assert_array_equal(x_next, rk4_step(x[None], u[None], DT, theta, g_sign)[0])
        fd = fd_jacobian(x, u, theta, g_sign)
        np.testing.assert_allclose(S, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())


def test_carried_sensitivity_is_the_chain_rule_and_columns_are_placed():
    """With S = d x_k / d z carried in and Theta at another column, S_out = F_x S + F_Theta-part."""
    rng = np.random.default_rng(1)
    x, u, theta = rng.normal(scale=[0.3, 0.8, 2.0, 1.0]), rng.normal(scale=10.0, size=2), THETA_TRUE
    fd = fd_jacobian(x, u, theta, -1.0)
    S_in = rng.normal(size=(4, 26))  # z = [Theta, x0]: Theta at columns 0..21, no u column
    S = S_in.copy()
    rk4_step_sensitivity(x, u, theta, DT, -1.0, S, 26, -1, 0, np.empty(4), sensitivity_work(26))
    expected = fd[:, :4] @ S_in
    expected[:, :22] += fd[:, 6:]
    np.testing.assert_allclose(S, expected, rtol=1e-6, atol=1e-7 * np.abs(expected).max())


def test_jacobian_and_forcing_match_the_model():
    rng = np.random.default_rng(2)
    x, u = rng.normal(scale=[0.3, 0.8, 2.0, 1.0], size=(1, 4)), rng.normal(scale=10.0, size=(1, 2))
    theta = THETA_TRUE * (1 + 0.3 * rng.normal(size=22))
    J, E = np.empty((4, 4)), np.empty((4, 30))
    jacobian_and_forcing(x[0], u[0], theta, -1.0, 1, 5, J, E)
    np.testing.assert_allclose(J, state_jacobian(x, u, theta, -1.0)[0], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(E[:, 5:27] @ theta, state_derivative(x, u, theta, -1.0)[0], rtol=1e-12)
    h = 1e-6
    for j in range(2):
        du = np.zeros((1, 2))
        du[0, j] = h
        fd = (state_derivative(x, u + du, theta, -1.0) - state_derivative(x, u - du, theta, -1.0))[0] / (2 * h)
        np.testing.assert_allclose(E[:, 1 + j], fd, rtol=1e-7, atol=1e-9)
    assert not E[:, [0, 3, 4, 27, 28, 29]].any()  # outside the blocks: zero
    jacobian_and_forcing(x[0], u[0], theta, -1.0, -1, 20, J, E)  # Theta block does not fit: none
    assert not E.any()
