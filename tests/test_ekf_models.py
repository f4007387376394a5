"""Tests of estimators.ekf_models: mean vs f16_env.dynamics, Jacobian vs finite differences,
the regressor vs the model, and the filters' behaviour on a short simulated flight."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.ekf_models import (
    THETA_NOMINAL,
    F16ProcessModel,
    default_process_noise,
    make_f16_ekf,
    regressor_t,
)
from f16_env.dynamics import rk4_step, state_derivative
from f16_env.model import K_SEED, THETA_NAMES, THETA_TRUE

DT = 0.01
COMBOS = [(m, ui) for m in ("true", "nominal", "joint") for ui in (True, False)]


def _point(model: str, use_input: bool, rng: np.random.Generator, n: int = 3):
    x = rng.normal(scale=[0.2, 0.5, 1.0, 0.5], size=(n, 4))
    if model == "joint":
        theta = THETA_TRUE * (1 + 0.3 * rng.standard_normal((n, 22)))
        x = np.hstack([x, theta])
    if use_input:
        v = rng.normal(scale=10.0, size=(n, 2))
    else:  # reference close to the state so that the closed-loop law is not saturated
        v = x[:, :4] + rng.normal(scale=0.02, size=(n, 4))
    return x, v


@pytest.mark.parametrize("model", ["true", "nominal", "joint"])
def test_mean_is_the_rk4_step_of_f16_env(model: str) -> None:
    rng = np.random.default_rng(0)
    x, u = _point(model, True, rng)
    x_next, _ = F16ProcessModel(model=model).propagate(x, u, DT)
    theta = {"true": THETA_TRUE, "nominal": THETA_NOMINAL}.get(model, x[:, 4:] if model == "joint" else None)
    np.testing.assert_array_equal(x_next[:, :4], rk4_step(x[:, :4], u, DT, theta, -1.0))
    if model == "joint":
        np.testing.assert_array_equal(x_next[:, 4:], x[:, 4:])  # random walk mean


def test_closed_loop_mean_uses_the_saturated_lqr_law() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(scale=0.3, size=(4, 4))
    xd = np.zeros((4, 4))
    u = np.clip(-(x - xd) @ K_SEED.T, [-21.5, -30.0], [21.5, 30.0])
    x_next, _ = F16ProcessModel(model="true", use_input=False).propagate(x, xd, DT)
    np.testing.assert_allclose(x_next, rk4_step(x, u, DT, THETA_TRUE, -1.0), rtol=1e-14, atol=1e-15)
    x_free, _ = F16ProcessModel(model="true", use_input=False, action_limits=None).propagate(x, xd, DT)
    np.testing.assert_allclose(x_free, rk4_step(x, -(x - xd) @ K_SEED.T, DT, THETA_TRUE, -1.0), rtol=1e-14)


@pytest.mark.parametrize(("model", "use_input"), COMBOS)
def test_jacobian_matches_finite_differences(model: str, use_input: bool) -> None:
    rng = np.random.default_rng(2)
    pm = F16ProcessModel(model=model, use_input=use_input)
    x, v = _point(model, use_input, rng)
    _, F = pm.propagate(x, v, DT)
    assert F.shape == (3, pm.dim_x, pm.dim_x)
    eps = 1e-6
    fd = np.empty_like(F)
    for j in range(pm.dim_x):
        dx = np.zeros(pm.dim_x)
        dx[j] = eps
        fd[:, :, j] = (pm.propagate(x + dx, v, DT)[0] - pm.propagate(x - dx, v, DT)[0]) / (2 * eps)
    np.testing.assert_allclose(F, fd, atol=1e-8, rtol=1e-7)
    if model == "joint":  # Theta block: the step's sensitivity, dt * Phi^T to first order in dt
        u = v if use_input else np.clip(-(x[:, :4] - v) @ K_SEED.T, [-21.5, -30], [21.5, 30])
        scale = DT * np.abs(regressor_t(x[:, :4], u)).max()
        np.testing.assert_allclose(F[:, :4, 4:], DT * regressor_t(x[:, :4], u), atol=0.2 * scale)
        np.testing.assert_array_equal(F[:, 4:, 4:], np.broadcast_to(np.eye(22), (3, 22, 22)))
        np.testing.assert_array_equal(F[:, 4:, :4], 0.0)


@pytest.mark.parametrize(("model", "use_input"), COMBOS)
def test_jacobian_never_reads_uninitialised_memory(model: str, use_input: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    # The CI flake of test_filters_on_a_short_flight: the open-loop kernel multiplied the unset
    # d/du columns of its work array by zero, so garbage NaN there made F NaN. Run the kernel's
    # Python body with every np.empty filled with NaN: the result must not change.
    import types

    from estimators import ekf_models

    rng = np.random.default_rng(5)
    pm = F16ProcessModel(model=model, use_input=use_input)
    x, v = _point(model, use_input, rng)
    x_ref, F_ref = pm.propagate(x, v, DT)
    nan_np = types.SimpleNamespace(**{k: getattr(np, k) for k in dir(np) if not k.startswith("__")})
    nan_np.empty = lambda shape, dtype=float: np.full(shape, np.nan, dtype=dtype)
    monkeypatch.setattr(ekf_models, "np", nan_np)
    x_out, F_out = np.full_like(x_ref, np.nan), np.full_like(F_ref, np.nan)
    ekf_models._propagate.py_func(
        x, v, pm.theta, DT, pm.g_sign, pm._joint, pm._closed_loop, pm.K, pm.action_limits, x_out, F_out
    )
    np.testing.assert_allclose(x_out, x_ref, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(F_out, F_ref, rtol=1e-12, atol=1e-15)


def test_regressor_reproduces_the_model_and_the_case_e_basis() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(6, 4))
    u = rng.normal(scale=10.0, size=(6, 2))
    theta = THETA_TRUE * (1 + rng.standard_normal(22))
    for g_sign in (-1.0, 1.0):
        phi_t = regressor_t(x, u, g_sign=g_sign)
        np.testing.assert_allclose(phi_t @ theta, state_derivative(x, u, theta, g_sign), rtol=1e-13, atol=1e-13)
    bases = pytest.importorskip("estimators.bases")
    np.testing.assert_array_equal(np.swapaxes(bases.get_basis("E").regressor(x, u), 1, 2), regressor_t(x, u))


def test_nominal_model_drops_f_and_g() -> None:
    names = dict(zip(THETA_NAMES, THETA_NOMINAL))
    assert all(names[k] == 0.0 for k in ("f_p_gamma", "f_p_cs", "f_r_gamma", "f_r_cs", "g_p_da", "g_r_dr"))
    np.testing.assert_array_equal(THETA_NOMINAL[:16], THETA_TRUE[:16])


def test_make_f16_ekf_layout_and_defaults() -> None:
    ekf = make_f16_ekf(model="joint", theta_prior_std=4.0)
    assert ekf.dim_x == 26 and ekf.dim_z == 4 and ekf.dim_u == 2
    np.testing.assert_array_equal(ekf.H, np.hstack([np.eye(4), np.zeros((4, 22))]))
    np.testing.assert_array_equal(ekf.x[0, 4:], 0.0)  # Theta_0 = 0: no parameter known
    np.testing.assert_allclose(np.diag(ekf.P[0])[4:], 16.0)
    np.testing.assert_allclose(ekf.R, 0.1 * np.eye(4))
    np.testing.assert_array_equal(ekf.Q, default_process_noise("joint"))
    wc = make_f16_ekf(model="nominal", use_input=False, n_batch=5)
    assert wc.dim_u == 4 and wc.x.shape == (5, 4)
    for model in ("true", "nominal", "joint"):
        for ui in (True, False):
            q = default_process_noise(model, use_input=ui)
            assert np.linalg.eigvalsh(q).min() >= 0
    assert default_process_noise("true")[0, 0] == 1e-8


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"model": "linear"}, ValueError, r"`model` must be one of \('true', 'nominal', 'joint'\), got 'linear'"),
        ({"use_input": 1}, TypeError, r"`use_input` must be a bool"),
        ({"measurement_noise": 0.0}, ValueError, r"`measurement_noise` must be positive definite"),
        ({"process_noise": np.eye(3)}, ValueError, r"`process_noise` must have shape \(4, 4\), got \(3, 3\)"),
        ({"model": "joint", "theta_prior_std": -1.0}, ValueError, r"`theta_prior_std` must be positive"),
        ({"model": "joint", "theta0": np.zeros(4)}, ValueError, r"`theta0` must be a finite array of shape \(22,\)"),
        ({"K": np.zeros((4, 2))}, ValueError, r"`K` must be a finite array of shape \(2, 4\)"),
        ({"action_limits": (1.0, -1.0)}, ValueError, r"`action_limits` must be two positive numbers"),
    ],
)
def test_bad_arguments_raise(kwargs: dict, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        make_f16_ekf(**kwargs)


def _fly(seconds: float, seed: int):
    """The seed's LQR on noisy z with surface limits, square roll reference (1 rad, 0.1 Hz)."""
    rng = np.random.default_rng(seed)
    n = int(seconds / DT)
    x = np.zeros((n + 1, 4))
    z = np.empty((n + 1, 4))
    u = np.empty((n, 2))
    t = np.arange(n + 1) * DT
    xd = np.zeros((n + 1, 4))
    xd[:, 1] = np.where(np.floor(0.2 * t) % 2 == 0, 1.0, -1.0) * (1 - np.exp(-30 * t))  # first half period only
    for k in range(n + 1):
        z[k] = x[k] + np.sqrt(0.1) * rng.standard_normal(4)
        if k < n:
            u[k] = np.clip(-K_SEED @ (z[k] - xd[k]), [-21.5, -30], [21.5, 30])
            x[k + 1] = rk4_step(x[k][None], u[k][None], DT, THETA_TRUE, -1.0)[0]
    return x, z, u


def _run(ekf, z, u):
    out = np.empty((z.shape[0], ekf.dim_x))
    ekf.update(z[0][None])
    out[0] = ekf.x[0]
    for k in range(1, z.shape[0]):
        ekf.predict(u[k - 1][None])
        ekf.update(z[k][None])
        out[k] = ekf.x[0]
    return out


def test_filters_on_a_short_flight() -> None:
    x, z, u = _fly(20.0, seed=11)
    h = x.shape[0] // 2
    noise = np.sqrt(np.mean((z[h:] - x[h:]) ** 2))

    def att(xh):
        return np.sqrt(np.mean((xh[h:, :4] - x[h:]) ** 2)) / noise

    a_true = att(_run(make_f16_ekf(model="true"), z, u))
    a_nominal = att(_run(make_f16_ekf(model="nominal"), z, u))
    joint = make_f16_ekf(model="joint")
    a_joint = att(_run(joint, z, u))
    assert a_true < 0.05  # measured 0.007 with this seed
    assert a_true < a_joint < a_nominal < 0.8
    theta = joint.x[0, 4:]
    # the best-determined parameter (CRB near 1 % at 100 s): A[1, 2] = 1 (d phi / dt = p);
    # measured 6 % after 20 s from Theta_0 = 0
    assert abs(theta[4] - 1.0) < 0.1
    assert np.all(np.isfinite(joint.P)) and np.linalg.eigvalsh(joint.P[0]).min() > 0
