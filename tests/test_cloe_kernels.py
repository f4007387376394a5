"""The CLOE core's registries and named state: a law added from outside, rows reset alone, pickling."""

import copy
import pickle

import numba
import numpy as np
import pytest

from estimators.bases import get_basis
from estimators.cases import make_estimator
from estimators.cloe import CLOEEstimator
from estimators.cloe_kernels import LAWS, Law, filter_law_rows, no_end_of_step, register_law
from estimators.state_param import filter_coefficients


# ---- the docs' example: a sign-error gradient law, one increment function and a registry entry
@numba.njit(cache=True)
def sign_error_increment(config, row, h, e, dtheta):
    """``Delta Theta = dt Gamma h sign(e)``: the gradient law with the error's sign only."""
    for k in range(dtheta.shape[0]):
        acc = 0.0
        for j in range(4):
            acc += h[k, j] * np.sign(e[j])
        dtheta[k] = config.dt * config.gamma[k] * acc
    return True


@numba.njit(cache=True)
def sign_error_step(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    filter_law_rows(
        sign_error_increment, no_end_of_step, config[0], state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt
    )


@pytest.fixture
def sign_error_law():
    register_law(Law("sign_error", regressor="filter", step=sign_error_step, covariance="information"))
    yield "sign_error"
    del LAWS["sign_error"]  # the registry is process-wide: leave it as found


def test_a_registered_law_runs_and_computes_its_increment(sign_error_law):
    lam, dt, gamma = 20.0, 0.01, 50.0
    est = CLOEEstimator(get_basis("E"), law=sign_error_law, lam=lam, dt=dt, gamma=gamma, injection=0.0, injection_final=0.0)
    rng = np.random.default_rng(0)
    z0, z1, u = rng.normal(0, 0.1, (1, 4)), rng.normal(0, 0.1, (1, 4)), rng.normal(0, 2.0, (1, 2))
    est.reset(z0)
    est.step(z1, u=u)
    # independent of the kernel: h from zero by (14) is b Phi, and the increment is the law's formula
    _, b, _ = filter_coefficients(lam, dt)
    h = b * est.regressor[0]
    expected = dt * gamma * (h @ np.sign(est.error[0]))
    np.testing.assert_allclose(est.theta_hat[0], expected, rtol=1e-12, atol=1e-15)
    assert np.any(expected != 0.0)
    # make_estimator finds it by name too
    assert make_estimator("E", law=sign_error_law, lam=lam).law == sign_error_law


def test_registry_errors(sign_error_law):
    with pytest.raises(ValueError, match="registered already"):
        register_law(Law(sign_error_law, regressor="filter", step=sign_error_step, covariance="information"))
    with pytest.raises(TypeError, match="must be a Law"):
        register_law("rpem")
    with pytest.raises(ValueError, match="`regressor` must be"):
        Law("x", regressor="kalman", step=sign_error_step, covariance="information")
    with pytest.raises(ValueError, match="`covariance` must be"):
        Law("x", regressor="filter", step=sign_error_step, covariance="none")
    with pytest.raises(ValueError, match="`law` must be one of .*sign_error"):
        make_estimator("E", law="nope")


def _drive(est, rng, steps):
    for _ in range(steps):
        est.step(rng.normal(0, 0.1, (est.n_batch, 4)), u=rng.normal(0, 2.0, (est.n_batch, 2)), tau=rng.normal(0, 1.0, (est.n_batch, 2)))


@pytest.mark.parametrize("law", ["rpem", "rls"])
def test_reset_of_some_rows_leaves_the_others_untouched(law):
    rng = np.random.default_rng(1)
    est = make_estimator("E", law=law, n_batch=3)
    est.reset(rng.normal(0, 0.1, (3, 4)))
    _drive(est, rng, 30)
    before = est.state.copy()
    mask = np.array([False, True, False])
    z0, x_d, tau = rng.normal(0, 0.1, (3, 4)), rng.normal(0, 0.1, (3, 4)), rng.normal(0, 1.0, (3, 2))
    est.reset(z0, x_d=x_d, tau=tau, rows=mask)
    after = est.state
    for field in ("y", "theta", "P", "t", "x_d", "tau_input"):
        np.testing.assert_array_equal(after[field][~mask], before[field][~mask], err_msg=field)
    row = after[1]
    np.testing.assert_array_equal(row["y"], z0[1])
    np.testing.assert_array_equal(row["x_d"], x_d[1])
    np.testing.assert_array_equal(row["tau_input"], tau[1])
    assert row["t"] == 0.0
    np.testing.assert_array_equal(row["theta"], before[1]["theta"])  # theta_hat persists
    # a reset of one row is the reset of a batch of one: the row continues as a fresh estimator would
    single = make_estimator("E", law=law, n_batch=1)
    single.state[0] = before[1]
    single.reset(z0[1:2], x_d=x_d[1:2], tau=tau[1:2])
    np.testing.assert_array_equal(single.state[0]["P"], row["P"])
    with pytest.raises(ValueError, match="`rows` must be a boolean mask of shape \\(3,\\)"):
        est.reset(z0, rows=[0, 1])


def test_reset_rows_refused_with_recording():
    est = make_estimator("E", law="rpem", n_batch=2, record=True)
    with pytest.raises(ValueError, match="record=True resets every row"):
        est.reset(np.zeros((2, 4)), rows=np.array([True, False]))


@pytest.mark.parametrize("case, law", [("E", "rpem"), ("B", "gradient")])
def test_estimator_pickles_and_continues_bit_identically(case, law):
    rng = np.random.default_rng(2)
    est = make_estimator(case, law=law, n_batch=2)
    width = est.basis.input_dim
    est.reset(rng.normal(0, 0.1, (2, 4)))
    feed = [(rng.normal(0, 0.1, (2, 4)), rng.normal(0, 2.0, (2, 2)), rng.normal(0, 0.01, (2, 4 if est.tau_site == "measurement" else 2))) for _ in range(40)]
    for z, u, tau in feed[:20]:
        est.step(z, u=u, tau=tau)
    clones = [pickle.loads(pickle.dumps(est)), copy.deepcopy(est)]
    for z, u, tau in feed[20:]:
        for e in (est, *clones):
            e.step(z, u=u, tau=tau)
    for clone in clones:
        np.testing.assert_array_equal(clone.x_hat, est.x_hat)
        np.testing.assert_array_equal(clone.theta_hat, est.theta_hat)
        np.testing.assert_array_equal(clone.covariance, est.covariance)
    assert width in (2, 4)


@pytest.mark.parametrize("case, law", [("E", "rpem"), ("E", "rls"), ("A", "gradient")])
def test_rows_on_all_cores_give_the_serial_numbers(case, law):
    rng = np.random.default_rng(4)
    runs = [make_estimator(case, law=law, n_batch=8, parallel=flag) for flag in (False, True)]
    assert [e.parallel for e in runs] == [False, True] and make_estimator(case, law=law, n_batch=8).parallel is None
    z0 = rng.normal(0, 0.1, (8, 4))
    for est in runs:
        est.reset(z0)
    for _ in range(30):
        z, u, tau = rng.normal(0, 0.1, (8, 4)), rng.normal(0, 2.0, (8, 2)), rng.normal(0, 0.01, (8, 2 if case == "E" else 4))
        for est in runs:
            est.step(z, u=u, tau=tau)
    np.testing.assert_array_equal(runs[1].x_hat, runs[0].x_hat)
    np.testing.assert_array_equal(runs[1].theta_hat, runs[0].theta_hat)
    np.testing.assert_array_equal(runs[1].covariance, runs[0].covariance)


def test_a_large_batch_chooses_its_kernels_by_time_and_keeps_the_serial_numbers():
    rng = np.random.default_rng(5)
    auto, serial = (make_estimator("E", n_batch=128, parallel=flag) for flag in (None, False))
    assert auto._chooser is not None and serial._chooser is None
    z0 = rng.normal(0, 0.1, (128, 4))
    auto.reset(z0)
    serial.reset(z0)
    for _ in range(12):  # both kernels are tried in the first steps
        z, u = rng.normal(0, 0.1, (128, 4)), rng.normal(0, 2.0, (128, 2))
        auto.step(z, u=u)
        serial.step(z, u=u)
    assert auto._chooser.seconds[True] > 0 and auto._chooser.seconds[False] > 0
    np.testing.assert_array_equal(auto.theta_hat, serial.theta_hat)
    np.testing.assert_array_equal(auto.covariance, serial.covariance)
