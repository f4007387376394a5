"""CRB: sensitivities vs finite differences of rk4_step, closed forms, 1/sqrt(T), streaming = offline."""
import numpy as np
import pytest

from estimators.crb import (
    CRBAccumulator,
    check_noise_cov,
    covariance_from_root,
    cramer_rao_bound,
    output_sensitivities,
)
from estimators.bases import get_basis
from f16_env.dynamics import rk4_step, state_derivative, state_jacobian
from f16_env.model import G_SIGN_LITERAL, K_SEED, THETA_NAMES, THETA_TRUE

DT = 0.01


def simulate(theta, x0, inputs, dt=DT, g_sign=-1.0):
    x = np.asarray(x0, dtype=float)[None]
    out = [x[0]]
    for u in inputs[:-1]:
        x = rk4_step(x, u[None], dt, theta, g_sign)
        out.append(x[0])
    return np.array(out)


def closed_loop(duration, seed=0, tau_deg=3.0):
    """LQR on the true state plus a two-tone excitation of a few degrees, input limits applied."""
    n = int(round(duration / DT))
    t = np.arange(n) * DT
    tau = tau_deg * np.stack([np.sin(2 * np.pi * 0.7 * t) + 0.5 * np.sin(2 * np.pi * 1.9 * t + 1.0),
                              np.sin(2 * np.pi * 0.4 * t + 2.0) + 0.5 * np.sin(2 * np.pi * 2.3 * t)], axis=1)  # fmt: skip
    phi_d = np.where(np.sin(2 * np.pi * 0.1 * t) >= 0, 1.0, -1.0)
    x = np.random.default_rng(seed).normal(scale=0.05, size=(1, 4))
    states, inputs = np.empty((n, 4)), np.empty((n, 2))
    for k in range(n):
        xd = np.array([0.0, phi_d[k], 0.0, 0.0])
        u = np.clip(-K_SEED @ (x[0] - xd) + tau[k], [-21.5, -30.0], [21.5, 30.0])
        states[k], inputs[k] = x[0], u
        x = rk4_step(x, u[None], DT, THETA_TRUE, -1.0)
    return states, inputs


@pytest.mark.parametrize("g_sign", [-1.0, G_SIGN_LITERAL])
def test_sensitivity_matches_finite_differences_of_rk4(g_sign):
    rng = np.random.default_rng(0)
    n = 120
    inputs = np.cumsum(rng.normal(size=(n, 2)), axis=0)  # a wandering input, deg
    x0 = np.array([0.4, 0.2, -0.3, 0.1])  # beta far from 0: gamma and its slope matter
    states = simulate(THETA_TRUE, x0, inputs, g_sign=g_sign)
    sens = output_sensitivities(states, inputs, DT, THETA_TRUE, g_sign, include_initial_state=True)
    assert sens.shape == (n, 4, 26)
    fd = np.empty_like(sens)
    for i in range(22):
        h = 1e-6 * max(1.0, abs(THETA_TRUE[i]))
        up, down = THETA_TRUE.copy(), THETA_TRUE.copy()
        up[i] += h
        down[i] -= h
        fd[:, :, i] = (simulate(up, x0, inputs, g_sign=g_sign) - simulate(down, x0, inputs, g_sign=g_sign)) / (2 * h)
    for j in range(4):
        e = np.zeros(4)
        e[j] = 1e-6
        fd[:, :, 22 + j] = (simulate(THETA_TRUE, x0 + e, inputs, g_sign=g_sign)
                            - simulate(THETA_TRUE, x0 - e, inputs, g_sign=g_sign)) / 2e-6  # fmt: skip
    np.testing.assert_allclose(sens, fd, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize("g_sign", [-1.0, G_SIGN_LITERAL])
def test_kernel_model_is_the_env_model(g_sign):
    # the sensitivity kernel uses the case-E basis: Phi^T Theta and its Jacobian are the dynamics
    rng = np.random.default_rng(7)
    x, u = rng.normal(size=(9, 4)) * [0.5, 1, 2, 1], rng.normal(size=(9, 2)) * 10
    basis = get_basis("E", g_sign=g_sign)
    np.testing.assert_allclose(np.einsum("npj,p->nj", basis.regressor(x, u), THETA_TRUE),
                               state_derivative(x, u, THETA_TRUE, g_sign), atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(basis.state_jacobian(x, u, THETA_TRUE), state_jacobian(x, u, THETA_TRUE, g_sign), atol=1e-12)


def scalar_theta(a=0.0, b=0.0, c=0.0):
    """Only the p_s row: dp/dt = a p + b delta_a + c gamma (beta stays 0, so gamma = 1)."""
    theta = np.zeros(22)
    theta[7], theta[12], theta[16] = a, b, c
    return theta


def test_crb_of_a_constant_rate_is_closed_form():
    # p(t) = c t: dp/dc = t, Fisher = sum t_k^2 / r (RK4 is exact on polynomials)
    n, r = 400, 0.3
    theta = scalar_theta(c=0.8)
    states = simulate(theta, np.zeros(4), np.zeros((n, 2)))
    res = cramer_rao_bound(states, np.zeros((n, 2)), DT, theta, noise_cov=[1.0, 1.0, r, 1.0], free=[16])
    fisher = DT**2 * (n - 1) * n * (2 * n - 1) / 6 / r
    np.testing.assert_allclose(res.fisher, [[fisher]], rtol=1e-12)
    np.testing.assert_allclose(res.std, [fisher**-0.5], rtol=1e-10)
    np.testing.assert_allclose(res.relative_std_pct, [100 * fisher**-0.5 / 0.8], rtol=1e-10)


def test_crb_of_a_first_order_system_matches_its_closed_form():
    # dp/dt = a p + b u with u = u0 held, p(0) = p0: closed-form sensitivities to (a, b)
    a, b, u0, p0, r, dt, n = -2.0, 0.5, 2.0, 0.3, 0.1, 0.002, 1500
    theta = scalar_theta(a=a, b=b)
    inputs = np.tile([u0, 0.0], (n, 1))
    states = simulate(theta, [0.0, 0.0, p0, 0.0], inputs, dt=dt)
    t = np.arange(n) * dt
    e = np.exp(a * t)
    np.testing.assert_allclose(states[:, 2], p0 * e + b * u0 * (e - 1) / a, rtol=1e-9)
    s_a = p0 * t * e + b * u0 * (t * e / a - (e - 1) / a**2)
    s_b = u0 * (e - 1) / a
    fisher = np.array([[s_a @ s_a, s_a @ s_b], [s_b @ s_a, s_b @ s_b]]) / r
    res = cramer_rao_bound(states, inputs, dt, theta, noise_cov=r, free=[7, 12])
    np.testing.assert_allclose(res.fisher, fisher, rtol=1e-8)
    np.testing.assert_allclose(res.covariance, np.linalg.inv(fisher), rtol=1e-7)
    assert res.names == ("A_p_p", "B_p_da") and res.rank == 2


@pytest.fixture(scope="module")
def flights():
    return closed_loop(30.0), closed_loop(120.0)


def test_crb_shrinks_as_one_over_sqrt_t(flights):
    (s1, u1), (s4, u4) = flights
    short = cramer_rao_bound(s1, u1, DT).relative_std_pct
    long = cramer_rao_bound(s4, u4, DT).relative_std_pct
    ratio = short / long  # 4x the data: ~2x smaller bound
    assert 1.7 < np.median(ratio) < 2.4, np.median(ratio)
    assert np.all(ratio > 1.0)
    loud = cramer_rao_bound(s1, u1, DT, noise_cov=0.4).relative_std_pct  # sqrt(R) at a fixed trajectory
    np.testing.assert_allclose(loud / short, 2.0, rtol=1e-6)


def test_streaming_accumulator_equals_offline(flights):
    (s1, u1), _ = flights
    s1, u1 = s1[:1500], u1[:1500]
    s2, u2 = closed_loop(15.0, seed=3, tau_deg=8.0)
    for x0 in (False, True):
        acc = CRBAccumulator(2, DT, THETA_TRUE, noise_cov=[0.1, 0.2, 0.1, 0.05], include_initial_state=x0)
        for k in range(1499):
            acc.update(np.stack([s1[k], s2[k]]), np.stack([u1[k], u2[k]]))
        for row, (s, u) in enumerate(((s1, u1), (s2, u2))):
            ref = cramer_rao_bound(s, u, DT, noise_cov=[0.1, 0.2, 0.1, 0.05], include_initial_state=x0)
            np.testing.assert_allclose(acc.fisher[row], ref.fisher, rtol=1e-9, atol=1e-9 * np.abs(ref.fisher).max())
            np.testing.assert_allclose(acc.crb_std()[row], ref.std, rtol=1e-6)
            np.testing.assert_allclose(acc.relative_crb_pct()[row], ref.relative_std_pct, rtol=1e-6)
        assert acc.n_samples.tolist() == [1500, 1500]
    acc.reset(np.array([True, False]))
    np.testing.assert_allclose(acc.fisher[0, 22:, 22:], np.linalg.inv(np.diag([0.1, 0.2, 0.1, 0.05])), rtol=1e-12)
    assert np.all(acc.fisher[0, :22, :22] == 0) and np.any(acc.fisher[1] != 0)


def test_unidentifiable_parameters_are_reported():
    # no input: the 4 B entries and the 2 g entries leave no trace in the data
    n = 800
    states = simulate(THETA_TRUE, [0.2, 0.5, 0.1, -0.1], np.zeros((n, 2)))
    res = cramer_rao_bound(states, np.zeros((n, 2)), DT)
    assert res.rank == 16
    input_params = [i for i, name in enumerate(THETA_NAMES) if name[0] in "Bg"]
    assert np.all(np.isinf(res.std[input_params]))
    others = np.setdiff1d(np.arange(22), input_params)
    assert np.all(np.isfinite(res.std[others]))
    inf_dirs = [d for d in res.weak_directions if np.isinf(d["std_pct"])]
    assert len(inf_dirs) == 6
    for d in inf_dirs:  # the null space is spanned by the input parameters alone
        assert all(name[0] in "Bg" for name, w in d["components"] if abs(w) > 1e-8)


def test_covariance_from_root_is_a_pseudo_inverse():
    rng = np.random.default_rng(4)
    root = rng.normal(size=(30, 5))
    scale = np.array([1.0, 10.0, 0.01, 3.0, 1.0])
    cov, rank, rel, dirs, unid = covariance_from_root(root, scale)
    np.testing.assert_allclose(cov, np.linalg.inv(root.T @ root), rtol=1e-9)
    assert rank == 5 and not unid.any() and np.all(np.diff(rel) <= 0)
    root[:, 4] = root[:, 0]  # two identical columns: their difference is unidentified
    cov, rank, _, _, unid = covariance_from_root(root, np.ones(5))
    np.testing.assert_allclose(cov, np.linalg.pinv(root.T @ root), rtol=1e-6, atol=1e-12)
    assert rank == 4 and unid.tolist() == [True, False, False, False, True]


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda: check_noise_cov(-0.1), "noise_cov"),
        (lambda: check_noise_cov(np.ones((3, 3))), "noise_cov"),
        (lambda: check_noise_cov(0.0), "positive definite"),
        (lambda: cramer_rao_bound(np.zeros((5, 3)), np.zeros((5, 2)), DT), "states"),
        (lambda: cramer_rao_bound(np.zeros((5, 4)), np.zeros((4, 2)), DT), "inputs"),
        (lambda: cramer_rao_bound(np.zeros((5, 4)), np.zeros((5, 2)), -DT), "dt"),
        (lambda: cramer_rao_bound(np.zeros((5, 4)), np.zeros((5, 2)), DT, THETA_TRUE[:20]), "theta"),
        (lambda: cramer_rao_bound(np.zeros((5, 4)), np.zeros((5, 2)), DT, free=[0, 0]), "free"),
        (lambda: CRBAccumulator(2, DT).update(np.zeros((1, 4)), np.zeros((2, 2))), "x"),
        (lambda: CRBAccumulator(2, DT).update(np.zeros((2, 4)), np.full((2, 2), np.nan)), "finite"),
        (lambda: CRBAccumulator(0, DT), "n_batch"),
        (lambda: CRBAccumulator(1, DT, theta=np.ones(3)), "theta"),
    ],
)
def test_invalid_input_names_the_argument(call, word):
    with pytest.raises(ValueError, match=word):
        call()
