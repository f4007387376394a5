"""Tests of the CLOE estimator core and the case presets."""

import numpy as np
import pytest

from estimators.bases import get_basis
from estimators.cases import CASES, get_case, make_estimator
from estimators import cloe
from estimators.cloe import CLOEEstimator
from estimators import state_param as sp
from f16_env.dynamics import rk4_step, state_derivative, state_jacobian
from f16_env.model import K_SEED, THETA_TRUE


def _flight(n_steps, rng, u_amp=3.0):
    """Open-loop excitation of the true aircraft: states x_0..x_n and inputs u_0..u_{n-1}."""
    t = np.arange(n_steps) * 0.01
    u = np.stack([u_amp * np.sin(2.1 * t) + 2 * np.sin(7.3 * t), u_amp * np.sin(3.7 * t + 1)], axis=1)
    xs = [np.zeros(4)]
    for k in range(n_steps):
        xs.append(rk4_step(xs[-1][None], u[k][None], 0.01, THETA_TRUE, -1.0)[0])
    return np.array(xs), u


def test_true_model_tracks_noise_free_plant_exactly():
    """With Theta_hat = Theta and no adaptation: 'rpem' is the plant's RK4, the seed's (16) is Euler."""
    xs, u = _flight(300, np.random.default_rng(0))
    euler = xs[0].copy()
    for k in range(300):
        euler = euler + 0.01 * state_derivative(euler[None], u[k][None], THETA_TRUE, -1.0)[0]
    for law, want in (("rpem", xs[-1]), ("gradient", euler)):
        est = make_estimator("E", law=law, theta0=THETA_TRUE, gamma=0.0, p0=1e-30, injection=0.0, injection_final=0.0)
        est.reset(xs[0][None])
        for k in range(300):
            est.step(xs[k + 1][None], u=u[k][None])
        np.testing.assert_allclose(est.x_hat[0], want, atol=1e-9)
        assert np.all(est.n_guard == 0)


def test_filter_mode_matches_state_param_functions():
    """The fused kernel's seed branch equals eq. (14), (16) computed by the module functions."""
    basis = get_basis("E")
    rng = np.random.default_rng(1)
    theta = rng.normal(size=22) * 0.1
    est = CLOEEstimator(basis, law="gradient", theta0=theta, gamma=0.0, lam=500.0, injection=0.0, injection_final=0.0)
    z0 = rng.normal(size=(1, 4)) * 0.1
    est.reset(z0)
    y, h, l, free = z0.copy(), np.zeros((1, 22, 4)), np.zeros((1, 4)), z0.copy()
    a, b, c = sp.filter_coefficients(500.0, 0.01)
    for _ in range(20):
        u = rng.normal(size=(1, 2))
        phi = basis.regressor(y, u)
        h = sp.regressor_filter_step(h, phi, 500.0, 0.01)
        rhs = a * free + np.einsum("nkj,k->nj", h, theta) + 500.0 * (a * l + (b - c) * y)
        y_new = rhs / (1 - 500.0 * c)
        l = sp.state_filter_step(l, y, y_new, 500.0, 0.01)
        free, y = a * free, y_new
        np.testing.assert_allclose(sp.model_output(free, h, theta, l, 500.0), y, atol=1e-12)
        est.step(rng.normal(size=(1, 4)), u=u)
        np.testing.assert_allclose(est.y, y, atol=1e-12)


def test_rpem_identifies_noise_free_open_loop():
    """From Theta_hat_0 = 0 the default law recovers the well-determined parameters (no noise)."""
    xs, u = _flight(3000, np.random.default_rng(2), u_amp=5.0)
    est = make_estimator("E", noise_cov=1e-4)
    est.reset(xs[0][None], reset_theta=True)
    for k in range(3000):
        est.step(xs[k + 1][None], u=u[k][None])
    err = np.abs(est.theta_hat[0] - THETA_TRUE) / np.abs(THETA_TRUE)
    assert np.median(err) < 0.05
    assert np.all(np.isfinite(est.theta_std))


def test_guard_keeps_estimates_finite():
    est = make_estimator("E")
    est.reset(np.zeros((1, 4)))
    for k in range(50):
        z = np.full((1, 4), np.nan if k % 7 == 3 else 1e9 * (k % 5 == 1))
        est.step(z, u=np.zeros((1, 2)))
        assert np.all(np.isfinite(est.theta_hat)) and np.all(np.isfinite(est.x_hat))
        assert np.all(np.isfinite(est.theta_std))
    assert est.n_guard[0] > 0


def test_batch_rows_are_independent():
    """A batch of two equals two batches of one (to rounding)."""
    rng = np.random.default_rng(3)
    zs, us = rng.normal(size=(100, 2, 4)) * 0.3, rng.normal(size=(100, 2, 2))
    both = make_estimator("A", n_batch=2)
    one = [make_estimator("A") for _ in range(2)]
    both.reset(zs[0])
    for i in range(2):
        one[i].reset(zs[0][i : i + 1])
    for k in range(1, 100):
        both.step(zs[k], x_d=np.zeros((2, 4)), tau=0.01 * us[k] @ np.ones((2, 4)))
        for i in range(2):
            one[i].step(zs[k][i : i + 1], x_d=np.zeros((1, 4)), tau=(0.01 * us[k] @ np.ones((2, 4)))[i : i + 1])
    for i in range(2):
        np.testing.assert_allclose(both.theta_hat[i], one[i].theta_hat[0], atol=1e-12)
        np.testing.assert_allclose(both.x_hat[i], one[i].x_hat[0], atol=1e-12)


def test_theta_persists_across_reset_unless_asked():
    est = make_estimator("E")
    est.reset(np.zeros((1, 4)))
    for k in range(20):
        est.step(0.1 * np.ones((1, 4)), u=np.ones((1, 2)))
    th = est.theta_hat
    est.reset(np.zeros((1, 4)))
    np.testing.assert_array_equal(est.theta_hat, th)
    est.reset(np.zeros((1, 4)), reset_theta=True)
    np.testing.assert_array_equal(est.theta_hat, np.zeros((1, 22)))


@pytest.mark.parametrize("case", sorted(CASES))
def test_presets(case):
    preset = get_case(case)
    for law in ("rpem", "rls", "normalized_gradient", "gradient"):
        est = make_estimator(case, law=law)
        assert est.n_params == get_basis(case).n_params
        assert est.input_source == preset.input_source and est.tau_site == preset.tau_site
        est.reset(np.zeros((1, 4)), tau=np.zeros((1, preset.tau_dim)))
        est.step(0.01 * np.ones((1, 4)), u=np.zeros((1, 2)), x_d=np.zeros((1, 4)), tau=np.zeros((1, preset.tau_dim)))
        assert np.all(np.isfinite(est.theta_hat)) and est.x_hat.shape == (1, 4)


def test_errors():
    basis = get_basis("E")
    with pytest.raises(ValueError, match="`law` must be one of"):
        CLOEEstimator(basis, law="kalman")
    with pytest.raises(ValueError, match="`input_source` must be one of"):
        CLOEEstimator(basis, input_source="oracle")
    with pytest.raises(ValueError, match="`tau_site` must be one of"):
        CLOEEstimator(basis, tau_site="both")
    with pytest.raises(ValueError, match="input_dim=2"):
        CLOEEstimator(basis, input_source="reference", tau_site="measurement")
    with pytest.raises(ValueError, match="`noise_cov` must be"):
        CLOEEstimator(basis, noise_cov=-1.0)
    with pytest.raises(ValueError, match="`forgetting` must be in"):
        CLOEEstimator(basis, forgetting=1.5)
    with pytest.raises(ValueError, match="`case` must be one of"):
        make_estimator("Z")
    est = CLOEEstimator(basis)
    with pytest.raises(ValueError, match=r"`z0` must have shape \(1, 4\)"):
        est.reset(np.zeros(3))
    est.reset(np.zeros(4))
    with pytest.raises(ValueError, match="`u` \\(the applied input\\) is required"):
        est.step(np.zeros(4))


def test_adapt_false_freezes_theta_and_learned_state_round_trip():
    rng = np.random.default_rng(5)
    for law in ("rpem", "gradient"):
        est = make_estimator("E", law=law)
        est.reset(np.zeros((1, 4)))
        for _ in range(30):
            est.step(rng.normal(size=(1, 4)), u=rng.normal(size=(1, 2)))
        th, P = est.theta_hat, est.covariance
        for _ in range(30):
            est.step(rng.normal(size=(1, 4)), u=rng.normal(size=(1, 2)), adapt=False)
        np.testing.assert_array_equal(est.theta_hat, th)
        np.testing.assert_array_equal(est.covariance[:, -22:, -22:], P[:, -22:, -22:])
        state = est.learned_state()
        other = make_estimator("E", law=law)
        other.reset(np.ones((1, 4)))
        std_before, own = other.theta_std, other.covariance
        other.load_learned_state(state)
        np.testing.assert_array_equal(other.theta_hat, th)
        np.testing.assert_array_equal(other.covariance[:, -22:, -22:], state["covariance"][:, -22:, -22:])
        if law == "rpem":  # the episode's own state block stays, uncorrelated with the loaded parameters
            np.testing.assert_array_equal(other.covariance[:, :4, :4], own[:, :4, :4])
            assert not other.covariance[:, :4, 4:].any()
        np.testing.assert_allclose(other.theta_std, est.theta_std, rtol=1e-9)  # no stale cached value
        assert np.any(other.theta_std != std_before)
        with pytest.raises(ValueError, match="`state` must hold 'covariance'"):
            other.load_learned_state({"theta_hat": th})


def test_regressor_is_the_basis_regressor_of_the_step():
    est = make_estimator("E")
    z0, u = np.array([[0.1, 0.2, -0.3, 0.05]]), np.array([[2.0, -1.0]])
    est.reset(z0)
    est.step(z0, u=u)
    np.testing.assert_allclose(est.regressor, get_basis("E").regressor(z0, u), atol=1e-14)


def test_theta_std_is_sqrt_diag_of_the_parameter_covariance():
    for law, off in (("rpem", 4), ("rls", 0)):
        est = make_estimator("E", law=law)
        est.reset(np.zeros((1, 4)))
        est.step(0.1 * np.ones((1, 4)), u=np.ones((1, 2)))
        P = est.covariance[0]
        np.testing.assert_allclose(est.theta_std[0], np.sqrt(np.diag(P)[off:]), rtol=1e-14)


def _recorded_open_loop_flight():
    """The recursive estimator after 15 s of a recorded open-loop flight (R = 0.01 I)."""
    rng = np.random.default_rng(7)
    xs, u = _flight(1500, rng, u_amp=5.0)
    r = 0.01
    zs = xs + np.sqrt(r) * rng.standard_normal(xs.shape)
    est = make_estimator("E", noise_cov=r, record=True)
    est.reset(zs[0][None], reset_theta=True)
    for k in range(1500):
        est.step(zs[k + 1][None], u=u[k][None])
    return est


def test_recorded_returns_the_episode_since_reset():
    rng = np.random.default_rng(3)
    zs, u = rng.normal(size=(6, 4)), rng.normal(size=(5, 2))
    est = make_estimator("E", record=True)
    est.reset(zs[0][None])
    for k in range(5):
        est.step(zs[k + 1][None], u=u[k][None])
    z_rec, u_rec = est.recorded()
    np.testing.assert_array_equal(z_rec[:, 0], zs)
    np.testing.assert_array_equal(u_rec[:, 0], u)
    z_rec[:] = 0.0  # a copy
    np.testing.assert_array_equal(est.recorded()[0][:, 0], zs)
    est.reset(zs[2][None])  # a reset starts the record over
    assert est.recorded()[0].shape == (1, 1, 4) and est.recorded()[1].shape == (0, 1, 2)
    with pytest.raises(ValueError, match="record=True"):
        make_estimator("E").recorded()


def test_refine_reaches_the_output_error_estimate():
    """Batch refinement of a recorded open-loop flight recovers Theta within its own 3 sigma."""
    est = _recorded_open_loop_flight()
    cost = est.refine()
    dof = 4 * 1501 - 26
    assert abs(cost[0] - dof) < 5 * np.sqrt(2 * dof)
    z_score = np.abs(est.theta_hat[0] - THETA_TRUE) / est.theta_std[0]
    assert np.mean(z_score <= 3.0) >= 0.9
    with pytest.raises(ValueError, match="record=True"):
        make_estimator("E").refine()
    with pytest.raises(ValueError, match="`record` needs the physical basis"):
        make_estimator("B", record=True)


def test_rpem_state_transition_is_the_derivative_of_the_model_input_step():
    """Case A (v = -K (y - x_d) held over the step): the propagated P_yy is M P_yy M^T with M the
    finite-difference derivative of the estimator's own discrete step y_k -> y_{k+1}."""
    y0, x_d = np.array([0.05, -0.2, 0.3, -0.1]), np.array([0.0, 0.4, 0.0, 0.0])
    est = make_estimator("A", law="rpem", theta0=THETA_TRUE, noise_cov=1e12, injection=0.0, injection_final=0.0)
    est.reset(y0[None], x_d=x_d[None])
    # P_yy = I and (almost) no parameter uncertainty: P_yy+ = M M^T (R huge, no process noise);
    # set on the covariance itself (load_learned_state keeps the episode's state block)
    est._P[0] = 1e-14 * np.eye(est._P.shape[1])
    est._P[0, :4, :4] = np.eye(4)
    est.step(y0[None], x_d=x_d[None])

    def step(y):
        v = -K_SEED @ (y - x_d)
        return rk4_step(y[None], v[None], 0.01, THETA_TRUE, -1.0)[0]

    h = 1e-6
    m_fd = np.column_stack([(step(y0 + h * e) - step(y0 - h * e)) / (2 * h) for e in np.eye(4)])
    # to the accuracy of a Jacobian frozen over the step (the model is nonlinear)
    np.testing.assert_allclose(est.covariance[0, :4, :4], m_fd @ m_fd.T, rtol=0, atol=1e-4)
    # the exponential of the closed loop's Jacobian (v fed back continuously) is further off
    v0 = -K_SEED @ (y0 - x_d)
    dfdv = np.column_stack([(state_derivative(y0[None], (v0 + h * e)[None], THETA_TRUE, -1.0)[0]
                             - state_derivative(y0[None], (v0 - h * e)[None], THETA_TRUE, -1.0)[0]) / (2 * h)
                            for e in np.eye(2)])  # fmt: skip
    jac = state_jacobian(y0[None], v0[None], THETA_TRUE, -1.0)[0]
    m_exp = sp.transition_coefficients((jac - dfdv @ K_SEED)[None], 0.01)[0][0]
    assert np.abs(m_exp @ m_exp.T - m_fd @ m_fd.T).max() > 1e-3


def test_refine_restarts_from_the_prior_mean_when_the_recursive_model_diverges():
    """If every fit started at the recursive estimate is rejected (its simulation diverges) and
    there is no earlier estimate, the search starts again at theta0 and still finds a
    chi-square-consistent fit."""
    est = _recorded_open_loop_flight()
    unstable = est.theta_hat[0].copy()
    unstable[7] = 400.0  # A_p_p: a roll mode growing at e^(400 t), the simulation overflows at once
    est._theta[0] = unstable
    est._rec_theta = []  # no snapshots (see the next test)
    cost = est.refine(schedules=((0.1, 0.2, 0.4, 0.7, 1.0),))
    dof = 4 * 1501 - 26
    assert abs(cost[0] - dof) < 5 * np.sqrt(2 * dof)
    assert abs(est.theta_hat[0, 7] - THETA_TRUE[7]) < 3 * est.theta_std[0, 7]


def test_refine_falls_back_on_the_recursive_estimate_earlier_in_the_flight():
    """The snapshots of theta_hat every 500 recorded steps are refine()'s next starts, before theta0."""
    est = _recorded_open_loop_flight()  # 1501 measurements: snapshots at 500, 1000 and 1500
    assert [n for n, _ in est._rec_theta] == [500, 1000, 1500]
    starts = est._earlier_estimates(0, est._rec_n)  # at <= 1/2 and <= 1/4 of the flight: 500 both -> one start
    assert len(starts) == 1
    np.testing.assert_array_equal(starts[0], est._rec_theta[0][1][0])
    # every fit from the final estimate diverges; the earlier estimate gives a consistent one
    unstable = est.theta_hat[0].copy()
    unstable[7] = 400.0
    est._theta[0] = unstable
    seen = []
    original = cloe.refine_output_error

    def spy(z, u, theta, x0, **kwargs):
        seen.append(np.array(theta, copy=True))
        return original(z, u, theta, x0, **kwargs)

    cloe.refine_output_error = spy
    try:
        cost = est.refine(schedules=((0.1, 0.2, 0.4, 0.7, 1.0),))
    finally:
        cloe.refine_output_error = original
    dof = 4 * 1501 - 26
    assert abs(cost[0] - dof) < 5 * np.sqrt(2 * dof)
    first_of_each_start = [th for th in seen if any(np.array_equal(th, s) for s in (unstable, starts[0], est.theta0))]
    assert np.array_equal(first_of_each_start[1], starts[0])  # the snapshot came second, the prior mean never
    assert not any(np.array_equal(th, est.theta0) for th in seen)
    est.reset(np.zeros((1, 4)))
    assert est._rec_theta == [] and est._earlier_estimates(0, 1) == []


@pytest.mark.parametrize("law", ["rpem", "rls", "gradient"])
def test_frozen_step_keeps_theta_even_outside_the_projection_box(law):
    # adapt=False must not move Theta_hat: not even the projection (found by review: the
    # square-root rpem update projected the frozen estimate)
    est = make_estimator("E", law=law, theta_bound=1.0)
    z0 = np.array([0.01, 0.02, 0.0, 0.0])
    est.reset(z0[None], x_d=np.zeros((1, 4)), tau=np.zeros((1, 2)), reset_theta=True)
    est.reset_theta(est.theta0 + 5.0)  # outside the box theta0 +- 1
    before = est.theta_hat[0].copy()
    for _ in range(3):
        est.step(z0[None], u=np.zeros((1, 2)), x_d=np.zeros((1, 4)), tau=np.zeros((1, 2)), adapt=False)
    np.testing.assert_array_equal(est.theta_hat[0], before)
