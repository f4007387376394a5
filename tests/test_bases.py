"""The basis libraries reproduce the model (checked against an independent A, B, f, g form)."""
import numpy as np
import pytest

from estimators.bases import get_basis, rnn_model_jacobian_row, rnn_model_rhs_row, rnn_regressor_jacobian_row, rnn_regressor_row
from f16_env.model import A_MATRIX, B_MATRIX, K_SEED, G_SIGN_LITERAL


def literal_model(x, u, g_sign):
    """The seed's §VI written out with matrices, independent of the numba kernels."""
    gamma = np.exp(-x[:, 0] ** 2 / (2 * 1.5**2))
    cs = np.cos(0.1 * x[:, 2] - 1.5) * np.sin(0.1 * x[:, 3])
    f = np.stack([0 * gamma, 0 * gamma, 0.7 * gamma + 0.075 * cs, 0.7 * gamma + 0.01 * cs], axis=1)
    gu = np.stack([0 * gamma, 0 * gamma, 0.7 * gamma * u[:, 0], 0.7 * gamma * u[:, 1]], axis=1)
    return x @ A_MATRIX.T + u @ B_MATRIX.T + f + g_sign * gu


@pytest.fixture
def samples():
    rng = np.random.default_rng(1)
    return rng.normal(size=(7, 4)) * [0.5, 1.0, 2.0, 1.0], rng.normal(size=(7, 2)) * 10


@pytest.mark.parametrize("case", ["A", "D", "E"])
@pytest.mark.parametrize("g_sign", [-1.0, G_SIGN_LITERAL])
def test_regressor_reproduces_model(case, g_sign, samples):
    x, u = samples
    basis = get_basis(case, g_sign=g_sign)
    xdot = np.einsum("npj,p->nj", basis.regressor(x, u), basis.theta_true())
    np.testing.assert_allclose(xdot, literal_model(x, u, g_sign), atol=1e-12)
    assert len(basis.param_names) == basis.n_params == len(set(basis.param_names))


@pytest.mark.parametrize("case", ["B", "C"])
def test_closed_loop_basis_exact_at_zero_sideslip(case, samples):
    x, _ = samples
    x = x.copy()
    x[:, 0] = 0.0  # gamma = 1: the absorbed gamma*K products are exact
    s = np.random.default_rng(2).normal(size=(7, 4))
    u = -(x - s) @ K_SEED.T
    basis = get_basis(case)
    assert basis.n_params == 26
    xdot = np.einsum("npj,p->nj", basis.regressor(x, s), basis.theta_true())
    np.testing.assert_allclose(xdot, literal_model(x, u, -1.0), atol=1e-10)


@pytest.mark.parametrize("case", ["A", "B", "D"])
def test_state_jacobian_matches_finite_differences(case, samples):
    x, _ = samples
    basis = get_basis(case)
    inp = np.random.default_rng(3).normal(size=(7, basis.input_dim))
    theta = basis.theta_true()
    jac = basis.state_jacobian(x, inp, theta)
    eps = 1e-6
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = eps
        fd = (
            np.einsum("npj,p->nj", basis.regressor(x + dx, inp), theta)
            - np.einsum("npj,p->nj", basis.regressor(x - dx, inp), theta)
        ) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-7)


def test_rnn_weights_are_w_transpose_phi(samples):
    x, u = samples
    basis = get_basis("D")
    w = basis.theta_true().reshape(12, 4)
    phi = basis.regressor(x, u)  # (n, 48, 4)
    features = phi[:, 0::4, 0]  # Phi_w in the first column block
    np.testing.assert_allclose(np.einsum("kj,nk->nj", w, features), literal_model(x, u, -1.0), atol=1e-12)


def test_rnn_model_rhs_and_jacobian_are_the_generic_sums():
    # the Phi-free kernels of case D's rpem step give the same numbers as Phi^T Theta and
    # sum_k Theta_k dPhi_k summed in the same order (bit for bit)
    rng = np.random.default_rng(5)
    for _ in range(50):
        y, u, theta = rng.normal(size=4) * [0.3, 1.0, 1.0, 0.5], rng.normal(size=2) * 10, rng.normal(size=48)
        phi, dphi = np.empty((48, 4)), np.empty((48, 4, 4))
        rnn_regressor_row(y, u, -1.0, phi)
        rnn_regressor_jacobian_row(y, u, -1.0, dphi)
        rhs_ref, jac_ref = np.zeros(4), np.zeros((4, 4))
        for k in range(48):  # the generic kernels' order
            rhs_ref += phi[k] * theta[k]
            jac_ref += theta[k] * dphi[k]
        rhs, jac = np.empty(4), np.empty((4, 4))
        rnn_model_rhs_row(y, u, theta, -1.0, rhs)
        rnn_model_jacobian_row(y, u, theta, -1.0, jac)
        np.testing.assert_array_equal(rhs, rhs_ref)
        np.testing.assert_array_equal(jac, jac_ref)


def test_bad_arguments():
    with pytest.raises(ValueError, match="`name` must be one of"):
        get_basis("F")
    with pytest.raises(ValueError, match="`g_sign`"):
        get_basis("E", g_sign=0.5)
    with pytest.raises(ValueError, match=r"`inp` must have shape \(1, 2\)"):
        get_basis("E").regressor(np.zeros((1, 4)), np.zeros((1, 4)))
