"""Tests of estimators.kalman: the batched EKF against filterpy, its checks and its failure mode."""

from __future__ import annotations

import doctest

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

import estimators.kalman as kalman_module
from estimators.kalman import (
    BatchEKF,
    FilterDivergenceError,
    FunctionProcessModel,
    LinearProcessModel,
    check_covariance,
)


def _linear_case(rng: np.random.Generator):
    """A 4-state linear model measured on its first two entries (like the augmented state)."""
    F = np.eye(4) + 0.05 * rng.standard_normal((4, 4))
    B = rng.standard_normal((4, 2))
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    Q = np.diag([1e-3, 2e-3, 1e-4, 1e-5])
    R = np.array([[0.3, 0.05], [0.05, 0.2]])
    P0 = np.diag([1.0, 2.0, 5.0, 9.0])
    return F, B, H, Q, R, P0


def _filterpy(F, B, H, Q, R, x0, P0) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
    kf.F, kf.B, kf.H, kf.Q, kf.R = F, B, H, Q, R
    kf.x, kf.P = x0.reshape(4, 1).copy(), P0.copy()
    return kf


@pytest.mark.parametrize(("make_model", "dense_h"), [("linear", False), ("function", False), ("linear", True)])
def test_matches_filterpy_step_by_step(make_model: str, dense_h: bool) -> None:
    rng = np.random.default_rng(0)
    F, B, H, Q, R, P0 = _linear_case(rng)
    if dense_h:  # a general H (not a selection of states): the kernel's matrix path
        H = rng.standard_normal((2, 4))
    n = 3
    x0 = rng.standard_normal((n, 4))
    if make_model == "linear":
        model = LinearProcessModel(F, B)
    else:
        model = FunctionProcessModel(
            lambda x, u, dt: x @ F.T + u @ B.T,
            lambda x, u, dt: np.broadcast_to(F, (x.shape[0], 4, 4)),
            dim_x=4,
            dim_u=2,
        )
    ekf = BatchEKF(process_model=model, H=H, R=R, Q=Q, x0=x0, P0=P0, dt=0.01)
    refs = [_filterpy(F, B, H, Q, R, x0[i], P0) for i in range(n)]
    worst = 0.0
    for _ in range(60):
        u = rng.standard_normal((n, 2))
        z = rng.standard_normal((n, 2))
        ekf.predict(u)
        for i, kf in enumerate(refs):
            kf.predict(u=u[i].reshape(2, 1))
            worst = max(worst, np.abs(ekf.x_prior[i] - kf.x_prior[:, 0]).max(), np.abs(ekf.P_prior[i] - kf.P_prior).max())
        ekf.update(z)
        for i, kf in enumerate(refs):
            kf.update(z[i].reshape(2, 1))
            for ours, theirs in (
                (ekf.x_post[i], kf.x_post[:, 0]), (ekf.P_post[i], kf.P_post), (ekf.K[i], kf.K),
                (ekf.y[i], kf.y[:, 0]), (ekf.S[i], kf.S), (ekf.x[i], kf.x[:, 0]), (ekf.P[i], kf.P),
            ):  # fmt: skip
                worst = max(worst, float(np.abs(ours - theirs).max()))
            worst = max(worst, abs(ekf.log_likelihood[i] - kf.log_likelihood), abs(ekf.mahalanobis[i] - kf.mahalanobis))
    assert worst < 1e-10


class _RandomWalkTail(LinearProcessModel):
    """A linear model whose last two states are random walks, declared by ``n_dynamic``."""

    n_dynamic = 2


@pytest.mark.parametrize("predict_update", [False, True])
def test_random_walk_rows_and_fused_step_match_the_generic_filter(predict_update: bool) -> None:
    rng = np.random.default_rng(5)
    F, B, H, Q, R, P0 = _linear_case(rng)
    F[2:] = np.eye(4)[2:]  # identity rows: the declared random walks
    B[2:] = 0.0
    P0 = P0 + 0.3 * np.ones((4, 4))  # cross-covariances between the blocks
    args = dict(H=np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 1.0]]), R=R, Q=Q, x0=np.ones(4), P0=P0, dt=1.0)
    blocked = BatchEKF(process_model=_RandomWalkTail(F, B), **args)
    generic = BatchEKF(process_model=LinearProcessModel(F, B), **args)
    for _ in range(30):
        u, z = rng.standard_normal((1, 2)), rng.standard_normal((1, 2))
        generic.predict(u)
        if predict_update:
            blocked.predict_update(u, z)
        else:
            blocked.predict(u)
            np.testing.assert_allclose(blocked.P_prior, generic.P_prior, atol=1e-13)
            blocked.update(z)
        generic.update(z)
        for name in ("x_prior", "P_prior", "x_post", "P_post", "x", "P", "K", "y", "S"):
            np.testing.assert_allclose(getattr(blocked, name), getattr(generic, name), atol=1e-12, err_msg=name)


def test_frozen_states_are_not_corrected_and_keep_a_valid_covariance() -> None:
    rng = np.random.default_rng(6)
    F, B, H, Q, R, P0 = _linear_case(rng)
    P0 = P0 + 0.3 * np.ones((4, 4))
    ekf = BatchEKF(process_model=LinearProcessModel(np.eye(4)), H=H, R=R, Q=np.zeros((4, 4)), x0=np.zeros(4), P0=P0, dt=1.0)
    ekf.frozen = np.array([False, False, True, True])
    P_prior = ekf.P[0].copy()
    ekf.update(np.ones((1, 2)))
    np.testing.assert_array_equal(ekf.x[0, 2:], 0.0)  # consider states: no correction
    # Joseph form with the masked gain, computed directly
    K = P_prior @ H.T @ np.linalg.inv(H @ P_prior @ H.T + R)
    K[2:] = 0.0
    ikh = np.eye(4) - K @ H
    np.testing.assert_allclose(ekf.P[0], ikh @ P_prior @ ikh.T + K @ R @ K.T, atol=1e-12)
    assert np.linalg.eigvalsh(ekf.P[0]).min() > 0
    with pytest.raises(ValueError, match=r"`frozen` must be a bool array of shape \(4,\)"):
        ekf.frozen = np.array([1, 0, 0, 0])


def test_joseph_form_equals_simple_form_for_optimal_gain() -> None:
    rng = np.random.default_rng(1)
    F, B, H, Q, R, P0 = _linear_case(rng)
    ekf = BatchEKF(process_model=LinearProcessModel(F, B), H=H, R=R, Q=Q, x0=np.zeros(4), P0=P0, dt=1.0)
    ekf.predict(np.zeros((1, 2)))
    P_prior = ekf.P.copy()
    ekf.update(rng.standard_normal((1, 2)))
    K = P_prior[0] @ H.T @ np.linalg.inv(H @ P_prior[0] @ H.T + R)
    np.testing.assert_allclose(ekf.K[0], K, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ekf.P[0], (np.eye(4) - K @ H) @ P_prior[0], atol=1e-12)
    np.testing.assert_array_equal(ekf.P[0], ekf.P[0].T)
    assert np.linalg.eigvalsh(ekf.P[0]).min() > 0


def test_prior_and_post_copies_are_independent() -> None:
    rng = np.random.default_rng(2)
    F, B, H, Q, R, P0 = _linear_case(rng)
    ekf = BatchEKF(process_model=LinearProcessModel(F, B), H=H, R=R, Q=Q, x0=np.ones(4), P0=P0, dt=1.0)
    ekf.predict(np.ones((1, 2)))
    x_prior = ekf.x_prior.copy()
    np.testing.assert_array_equal(ekf.x, ekf.x_prior)
    ekf.update(np.zeros((1, 2)))
    np.testing.assert_array_equal(ekf.x_prior, x_prior)  # the update did not touch the prior copy
    assert not np.allclose(ekf.x_post, x_prior)
    ekf.x[:] = 0.0
    assert not np.allclose(ekf.x_post, 0.0)


def test_likelihood_is_recomputed_after_each_update() -> None:
    ekf = BatchEKF(process_model=LinearProcessModel([[1.0]]), H=[[1.0]], R=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]], dt=1.0)
    ekf.update(np.array([[2.0]]))
    first = ekf.log_likelihood.copy()
    np.testing.assert_allclose(first, -0.5 * (4.0 / 2.0 + np.log(2 * np.pi * 2.0)))
    np.testing.assert_allclose(ekf.mahalanobis, np.sqrt(2.0))
    ekf.update(np.array([[1.0]]))  # y = 0: the likelihood must change
    np.testing.assert_allclose(ekf.mahalanobis, 0.0, atol=1e-15)
    assert ekf.log_likelihood[0] != first[0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"Q": np.eye(2)}, r"`Q` must have shape \(4, 4\), got \(2, 2\)"),
        ({"R": np.eye(3)}, r"`R` must have shape \(2, 2\), got \(3, 3\)"),
        ({"Q": np.diag([1.0, 1.0, 1.0, -1.0])}, r"`Q` must be positive semi-definite"),
        ({"R": np.array([[1.0, 0.5], [0.0, 1.0]])}, r"`R` must be symmetric"),
        ({"P0": np.full((4, 4), np.nan)}, r"`P0` must be finite"),
        ({"P0": np.eye(3)}, r"`P0` must have shape \(4, 4\) or \(1, 4, 4\), got \(3, 3\)"),
        ({"x0": np.zeros(3)}, r"`x0` must have shape \(4,\) or \(1, 4\), got \(3,\)"),
        ({"H": np.eye(4)[:2, :3]}, r"`H` must have shape \(dim_z, 4\), got \(2, 3\)"),
        ({"dt": -1.0}, r"`dt` must be a positive finite float"),
    ],
)
def test_bad_arguments_raise(kwargs: dict, match: str) -> None:
    rng = np.random.default_rng(3)
    F, B, H, Q, R, P0 = _linear_case(rng)
    args = dict(process_model=LinearProcessModel(F, B), H=H, R=R, Q=Q, x0=np.zeros(4), P0=P0, dt=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        BatchEKF(**args)


def test_bad_step_inputs_raise_and_setters_validate() -> None:
    rng = np.random.default_rng(4)
    F, B, H, Q, R, P0 = _linear_case(rng)
    ekf = BatchEKF(process_model=LinearProcessModel(F, B), H=H, R=R, Q=Q, x0=np.zeros(4), P0=P0, dt=0.01)
    with pytest.raises(ValueError, match=r"`u` must have shape \(1, 2\), got \(2,\)"):
        ekf.predict(np.zeros(2))
    with pytest.raises(ValueError, match=r"`z` must have shape \(1, 2\), got \(1, 4\)"):
        ekf.update(np.zeros((1, 4)))
    with pytest.raises(ValueError, match=r"`z` must be finite"):
        ekf.update(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"`Q` must have shape \(4, 4\), got \(2, 2\)"):
        ekf.Q = np.eye(2)
    with pytest.raises(TypeError, match="`process_model` must have `dim_x`"):
        BatchEKF(process_model=object(), H=H, R=R, Q=Q, x0=np.zeros(4), P0=P0, dt=0.01)  # type: ignore[arg-type]


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_divergence_raises_and_keeps_the_last_finite_state() -> None:
    model = LinearProcessModel([[1e200]])
    ekf = BatchEKF(process_model=model, H=[[1.0]], R=[[1.0]], Q=[[0.0]], x0=[1e200], P0=[[1.0]], dt=1.0)
    with pytest.raises(FilterDivergenceError, match="non-finite"):
        ekf.predict()
    assert ekf.x[0, 0] == 1e200 and ekf.P[0, 0, 0] == 1.0
    nan_model = FunctionProcessModel(
        lambda x, u, dt: np.full_like(x, np.nan), lambda x, u, dt: np.ones((x.shape[0], 1, 1)), dim_x=1, dim_u=0
    )
    ekf = BatchEKF(process_model=nan_model, H=[[1.0]], R=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]], dt=1.0)
    with pytest.raises(FilterDivergenceError):
        ekf.predict()
    assert np.isfinite(ekf.x).all()
    # a singular innovation covariance (R = 0 and P = 0) is reported, not turned into NaN
    ekf = BatchEKF(process_model=LinearProcessModel([[1.0]]), H=[[1.0]], R=[[0.0]], Q=[[0.0]], x0=[0.0], P0=[[0.0]], dt=1.0)
    with pytest.raises(FilterDivergenceError, match="not positive"):
        ekf.update(np.array([[1.0]]))


def test_check_covariance_accepts_semidefinite_and_stacks() -> None:
    m = check_covariance(np.zeros((3, 3)), "R", 3)
    assert m.shape == (3, 3)
    stack = check_covariance(np.broadcast_to(np.eye(2), (5, 2, 2)), "P0", 2, batch=5)
    assert stack.shape == (5, 2, 2)
    with pytest.raises(ValueError, match="`R` must be positive definite"):
        check_covariance(np.zeros((3, 3)), "R", 3, definite=True)


def test_docstring_examples_run() -> None:
    result = doctest.testmod(kalman_module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_reset_of_some_rows_restarts_only_them_as_a_full_reset_would():
    from estimators.ekf_models import make_f16_ekf

    ekf = make_f16_ekf(n_batch=3)
    rng = np.random.default_rng(0)
    x0, P0 = rng.normal(size=(3, ekf.dim_x)), np.eye(ekf.dim_x) * 0.1
    ekf.reset(x0=x0, P0=P0)
    ekf.predict_update(np.zeros((3, 2)), rng.normal(size=(3, 4)) * 0.1)
    before = {k: getattr(ekf, k).copy() for k in ("x", "P", "x_prior", "x_post", "P_post", "F", "y", "S", "K")}
    rows = np.array([False, True, False])
    ekf.reset(x0=x0[1:2] * 2.0, P0=P0, rows=rows)
    full = make_f16_ekf(n_batch=3)
    full.reset(x0=x0 * 2.0, P0=P0)
    for key, old in before.items():
        now, fresh = getattr(ekf, key), getattr(full, key)
        np.testing.assert_array_equal(now[~rows], old[~rows], err_msg=key)  # the other rows keep their state
        np.testing.assert_array_equal(now[rows], fresh[rows], err_msg=key)  # the row is a fresh filter's
    with pytest.raises(ValueError, match="`rows` must be a boolean mask"):
        ekf.reset(x0=x0, P0=P0, rows=[0, 1])
    with pytest.raises(ValueError, match="for 1 rows"):
        ekf.reset(x0=x0, P0=P0, rows=rows)


def test_lowpass_reset_of_some_rows_starts_them_at_their_measurement():
    from estimators.lowpass import LowPassFilter

    lp = LowPassFilter(cutoff_hz=1.0, dt=0.01, dim=2, n_batch=2)
    lp.reset(np.ones((2, 2)))  # as its first update
    np.testing.assert_array_equal(lp.y, np.ones((2, 2)))
    lp.update(np.zeros((2, 2)))
    kept = lp.y[0].copy()
    lp.reset(np.full((2, 2), 5.0), rows=np.array([False, True]))
    np.testing.assert_array_equal(lp.y, [kept, [5.0, 5.0]])
    with pytest.raises(ValueError, match="needs `z0`"):
        lp.reset(rows=np.array([True, False]))
    lp.reset()
    assert lp.y is None
