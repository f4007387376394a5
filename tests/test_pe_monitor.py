"""PE monitor (eq. 49, eq. 7) against brute-force window sums; Theorem 1 bounds; the seed's numbers."""
import numpy as np
import pytest

from estimators.pe_monitor import (
    PEMonitor,
    seed_practical_bounds,
    theorem1_error_bound,
    theorem1_parameter_bound,
    weighted_pe_integrand,
)


def test_integrand_is_the_weighted_quadratic_form():
    pi = np.random.default_rng(0).normal(size=(5, 22, 4))
    w = np.ones(22) / np.sqrt(22)
    expected = np.array([w @ pi[b] @ pi[b].T @ w for b in range(5)])  # eq. (49) literally
    np.testing.assert_allclose(weighted_pe_integrand(pi), expected, rtol=1e-12)
    vec = pi[:, :, 0]  # case D: a vector of basis functions
    np.testing.assert_allclose(weighted_pe_integrand(vec), (vec.sum(axis=1)) ** 2 / 22, rtol=1e-12)


def test_streaming_level_matches_brute_force_window():
    rng = np.random.default_rng(1)
    n_batch, p, n_out, dt, window = 3, 6, 4, 0.01, 0.37
    mon = PEMonitor(n_batch, p, window, dt, n_out)
    assert mon.n_window == 37
    pis = rng.normal(size=(400, n_batch, p, n_out)) * (1 + 100 * rng.random((400, 1, 1, 1)))
    reset_at = 150
    levels, fulls = [], []
    for k, pi in enumerate(pis):
        if k == reset_at:
            mon.reset(np.array([False, True, False]))
        levels.append(mon.update(pi))
        fulls.append(mon.full.copy())
    levels = np.array(levels)
    integrand = np.array([weighted_pe_integrand(pi) for pi in pis]) * dt
    for b in range(n_batch):
        start = reset_at if b == 1 else 0
        for k in range(400):
            lo = max(start if k >= start else 0, k - 36)
            np.testing.assert_allclose(levels[k, b], integrand[lo : k + 1, b].sum(), rtol=1e-10)
    # running extremes over full windows (the seed's beta_w1, beta_w2)
    beta_w1, beta_w2 = mon.level_bounds()
    for b in range(n_batch):
        start = reset_at if b == 1 else 0
        full = [integrand[k - 36 : k + 1, b].sum() for k in range(start + 36, 400)]
        np.testing.assert_allclose([beta_w1[b], beta_w2[b]], [min(full), max(full)], rtol=1e-10)
    assert not fulls[reset_at + 10][1] and fulls[reset_at + 10][0]


def test_matrix_and_eigen_bounds_over_the_window():
    rng = np.random.default_rng(2)
    mon = PEMonitor(2, 5, window=0.2, dt=0.01, n_out=4)
    pis = rng.normal(size=(53, 2, 5, 4))
    for pi in pis:
        mon.update(pi)
    last = pis[-20:]
    s1 = 0.01 * np.einsum("kbpi,kbqi->bpq", last, last)  # eq. (7) by rectangles
    np.testing.assert_allclose(mon.matrix(), s1, rtol=1e-12)
    beta_0, beta_1 = mon.eigen_bounds()
    eig = np.linalg.eigvalsh(s1)
    np.testing.assert_allclose(beta_0, eig[:, 0], rtol=1e-10)
    np.testing.assert_allclose(beta_1, eig[:, -1], rtol=1e-10)
    w = np.ones(5) / np.sqrt(5)
    np.testing.assert_allclose(mon.level, np.einsum("p,bpq,q->b", w, s1, w), rtol=1e-10)  # (49) = w^T S_1 w
    assert np.all(beta_0 <= mon.level) and np.all(mon.level <= beta_1)
    no_store = PEMonitor(2, 5, window=0.2, dt=0.01, store_regressor=False)
    with pytest.raises(RuntimeError, match="store_regressor"):
        no_store.matrix()


def test_theorem1_bounds_follow_from_the_filter_bounds():
    beta_0, beta_1, eps_bar, lam, n = 3.0, 40.0, 0.2, 500.0, 4.0
    h_min, h_max = np.sqrt(beta_0 * n / (2 * lam)), np.sqrt(beta_1 * n / (2 * lam))  # eq. (15)
    mu = theorem1_parameter_bound(beta_0, beta_1, eps_bar, lam, n)
    np.testing.assert_allclose(mu, h_max / h_min**2 * eps_bar, rtol=1e-14)  # the step before (20)
    # (21) is ||e|| <= mu ||h|| + eps_bar with ||h|| at its upper bound
    np.testing.assert_allclose(theorem1_error_bound(beta_0, beta_1, eps_bar), mu * h_max + eps_bar, rtol=1e-14)
    np.testing.assert_allclose(theorem1_error_bound(2.0, 2.0, 0.1), 0.2)  # smallest bound 2 eps_bar


def test_seed_section_vi_numbers():
    # The seed: beta_w2 = 13800, beta_w1 = 2000, N = 1, p_pi = 22, lambda = 500 (Table I, case E),
    # reports ||e|| <= 0.3713 and ||Theta~|| <= 1.9206 "for" eps_bar = 0.0477.
    err, par = seed_practical_bounds(2000.0, 13800.0, 0.047, 500.0, 1.0, 22)
    assert round(err, 4) == 0.3713 and round(par, 4) == 1.9206  # reproduced with eps_bar rounded to 0.047
    err2, par2 = seed_practical_bounds(2000.0, 13800.0, 0.0477, 500.0, 1.0, 22)
    assert round(err2, 4) == 0.3768 and round(par2, 4) == 1.9492  # the printed 0.0477 does not give them
    # without the heuristic factor p_pi, (20) alone gives a 22 times smaller radius
    np.testing.assert_allclose(theorem1_parameter_bound(2000.0, 13800.0, 0.047, 500.0, 1.0), par / 22, rtol=1e-14)


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda: PEMonitor(0, 22, 5.0, 0.01), "n_batch"),
        (lambda: PEMonitor(1, 22, 5.0, -0.01), "dt"),
        (lambda: PEMonitor(1, 22, 0.001, 0.01), "window"),
        (lambda: PEMonitor(2, 3, 1.0, 0.1).update(np.ones((2, 4, 4))), "regressor"),
        (lambda: PEMonitor(2, 3, 1.0, 0.1).update(np.full((2, 3, 4), np.nan)), "regressor"),
        (lambda: PEMonitor(2, 3, 1.0, 0.1).reset(np.ones(3, bool)), "mask"),
        (lambda: theorem1_parameter_bound(0.0, 1.0, 0.1, 500.0), "beta_0"),
        (lambda: theorem1_error_bound(1.0, 2.0, -0.1), "eps_bar"),
        (lambda: seed_practical_bounds(1.0, 2.0, 0.1, 500.0, 1.0, 0), "p_pi"),
    ],
)
def test_invalid_input_names_the_argument(call, word):
    with pytest.raises(ValueError, match=word):
        call()
