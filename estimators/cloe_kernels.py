"""The compiled steps of the CLOE estimator, and the registries that name them.

One estimator step ``t_k -> t_{k+1}`` is three compiled calls over every row of the batch, each
chosen by name when the estimator is built (no integer switches inside the kernels):

1. the **input source** (:data:`INPUT_SOURCES`) writes the basis input ``s_k`` (for case E it
   is the applied input itself: no call);
2. the **basis** (:data:`BASES`) evaluates the model at ``(y_k, s_k)``: the regressor ``Phi``
   (filter laws) or the RK4 prediction ``y^-_{k+1}`` with its sensitivity transition ``M, G``
   (the ``"rpem"`` law);
3. the **law** (:data:`LAWS`) forms the output error (eq. 10), updates ``Theta_hat``, the model
   and the covariance, applies the guards, and moves the row to ``t_{k+1}``.

Each kernel takes the estimator's ``config`` (an array of one settings record: a record array is
a cheaper argument from Python than a record) and ``state`` (one record per row,
:mod:`estimators.cloe_state`) and loops over the rows; the functions they call take the record
``config[0]`` and a row ``state[i]``.

Adding an update law
--------------------
A law on the seed's filter regressor is one *increment* function
``increment(config, row, h, e, dtheta) -> bool`` (write ``Delta Theta`` into ``dtheta``; update
``row.P`` if the law keeps a covariance; return False to reject the step), its two-line batch
kernel, and a registry entry::

    @numba.njit(cache=True)
    def sign_error_increment(config, row, h, e, dtheta):
        for k in range(dtheta.shape[0]):
            acc = 0.0
            for j in range(4):
                acc += h[k, j] * np.sign(e[j])
            dtheta[k] = config.dt * config.gamma[k] * acc
        return True

    @numba.njit(cache=True)
    def sign_error_step(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
        filter_law_rows(sign_error_increment, no_end_of_step, config[0], state, reset_times, z_next,
                        tau_measurement_next, x_d_next, tau_input_next, adapt)

    register_law(Law("sign_error", regressor="filter", step=sign_error_step, covariance="information"))

after which ``CLOEEstimator(basis, law="sign_error")`` runs it (``tests/test_cloe_kernels.py``
does exactly this). The kernel is spelled out rather than built by a factory because numba
caches module-level functions on disk, not closures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Final, NamedTuple

import numba
import numpy as np

from estimators.bases import (
    closed_loop_regressor_jacobian_row,
    closed_loop_regressor_row,
    physical_regressor_row,
    rnn_model_jacobian_row,
    rnn_model_rhs_row,
    rnn_regressor_row,
)
from estimators.laws import _bound_covariance_row, _gradient_row, _joint_gn_row, _project_row, _rls_row
from estimators.state_param import _filter_coefficients, _rk4_transition_row
from f16_env.dynamics import _derivative_row, _jacobian_row

__all__ = [
    "InputSource",
    "BasisKernels",
    "Law",
    "INPUT_SOURCES",
    "BASES",
    "LAWS",
    "register_law",
    "FUSED_STEPS",
    "FusedStep",
    "physical_rpem_row",
    "filter_law_rows",
    "no_end_of_step",
]


# ---- 1. the basis input s_k ---------------------------------------------------------------
# ("applied", case E, needs no kernel: the input applied to the plant over the step is s_k itself)
@numba.njit(cache=True)
def model_input(config, state, u, s):
    """``s_k = v_k = -K (y_k - x_d - tau_measurement) + tau_input``, eq. (27)/(48) (cases A, D)."""
    K = config[0].K
    for i in range(state.shape[0]):
        row = state[i]
        for a in range(s.shape[1]):
            acc = row.tau_input[a]
            for j in range(4):
                acc -= K[a, j] * (row.y[j] - row.x_d[j] - row.tau_measurement[j])
            s[i, a] = acc


@numba.njit(cache=True)
def reference_input(config, state, u, s):
    """``s_k = x_d + tau``, eq. (31) (case B)."""
    for i in range(state.shape[0]):
        row = state[i]
        for j in range(s.shape[1]):
            s[i, j] = row.x_d[j] + row.tau_measurement[j]


@numba.njit(cache=True)
def excitation_input(config, state, u, s):
    """``s_k = tau``, eq. (38) (case C)."""
    for i in range(state.shape[0]):
        row = state[i]
        for j in range(s.shape[1]):
            s[i, j] = row.tau_measurement[j]


@dataclass(frozen=True)
class InputSource:
    """Where the basis input comes from.

    Attributes
    ----------
    name : str
    width : int
        Entries of ``s``.
    kernel : numba function or None
        ``(config, state, u, s) -> None``, writes ``s`` (n_batch, width); None: ``s`` is the
        applied input ``u`` itself.
    follows_model : bool
        ``s`` moves with the model state ``y`` (``ds/dy = -K``): the sensitivity law adds it.
    needs_applied_input : bool
        :meth:`CLOEEstimator.step` must be given ``u``.
    """

    name: str
    width: int
    kernel: Callable | None
    follows_model: bool = False
    needs_applied_input: bool = False


INPUT_SOURCES: Final = {
    "applied": InputSource("applied", 2, None, needs_applied_input=True),
    "model": InputSource("model", 2, model_input, follows_model=True),
    "reference": InputSource("reference", 4, reference_input),
    "none": InputSource("none", 4, excitation_input),
}


# ---- 2. the basis: regressor, model right-hand side and its Jacobian, per row --------------
@numba.njit(cache=True, inline="always")
def _rhs(phi, theta, out):
    for j in range(4):
        acc = 0.0
        for k in range(theta.shape[0]):
            acc += phi[k, j] * theta[k]
        out[j] = acc  # (6): dy/dt = Phi^T Theta


@numba.njit(cache=True)
def physical_model_rhs(y, s, theta, g_sign, phi_work, out):
    """``Phi^T Theta`` of the physical basis without forming Phi: the aircraft's own derivative."""
    _derivative_row(y, s, theta, g_sign, out)


@numba.njit(cache=True)
def physical_model_jacobian(y, s, theta, g_sign, dphi_work, jac):
    """``d(Phi^T Theta)/dy`` of the physical basis in closed form."""
    _jacobian_row(y, s, theta, g_sign, jac)


@numba.njit(cache=True)
def closed_loop_model_rhs(y, s, theta, g_sign, phi_work, out):
    """``Phi^T Theta`` of the closed-loop basis."""
    closed_loop_regressor_row(y, s, g_sign, phi_work)
    _rhs(phi_work, theta, out)


@numba.njit(cache=True)
def closed_loop_model_jacobian(y, s, theta, g_sign, dphi_work, jac):
    """``d(Phi^T Theta)/dy = sum_k Theta_k dPhi_k/dy`` of the closed-loop basis."""
    closed_loop_regressor_jacobian_row(y, s, g_sign, dphi_work)
    jac[:] = 0.0  # summed along contiguous dphi[k]
    for k in range(theta.shape[0]):
        v = theta[k]
        for a in range(4):
            for b in range(4):
                jac[a, b] += v * dphi_work[k, a, b]


@numba.njit(cache=True)
def rnn_model_rhs(y, s, theta, g_sign, phi_work, out):
    """``W^T Phi_w(y, v)`` of the RNN basis (eq. 43) without forming Phi."""
    rnn_model_rhs_row(y, s, theta, g_sign, out)


@numba.njit(cache=True)
def rnn_model_jacobian(y, s, theta, g_sign, dphi_work, jac):
    """``d(W^T Phi_w)/dy`` of the RNN basis in closed form."""
    rnn_model_jacobian_row(y, s, theta, g_sign, jac)


@numba.njit(cache=True, inline="always")
def regressor_rows(regressor, config, state, s):
    """``state.phi = Phi(y_k, s_k)`` for every row (the filter laws' input)."""
    for i in range(state.shape[0]):
        row = state[i]
        regressor(row.y, s[i], config.g_sign, row.phi)


@numba.njit(cache=True, inline="always")
def prediction_row(regressor, model_rhs, model_jacobian, config, row, s, follows_model):
    """RK4 of (6) with ``s_k`` held, for one row: ``y^-_{k+1}``, ``Phi``, and the sensitivity transition.

    ``M = dy_{k+1}/dy_k`` and ``G`` (the input-to-state integral) of this RK4 step with Phi and
    the Jacobian J frozen over it (:func:`estimators.state_param._rk4_transition_row`); with
    ``follows_model`` the held input ``s = -K (y_k - ...)`` moves with ``y_k``, so ``M`` gains
    ``G (df/ds) (-K)``, ``df/ds`` by central differences.
    """
    dt = config.dt
    y, theta, phi = row.y, row.theta, row.phi
    k1, k2, k3, k4, ytmp = row.vec[0], row.vec[1], row.vec[2], row.vec[3], row.vec[4]
    regressor(y, s, config.g_sign, phi)
    _rhs(phi, theta, k1)
    for j in range(4):
        ytmp[j] = y[j] + 0.5 * dt * k1[j]
    model_rhs(ytmp, s, theta, config.g_sign, row.phi_work, k2)
    for j in range(4):
        ytmp[j] = y[j] + 0.5 * dt * k2[j]
    model_rhs(ytmp, s, theta, config.g_sign, row.phi_work, k3)
    for j in range(4):
        ytmp[j] = y[j] + dt * k3[j]
    model_rhs(ytmp, s, theta, config.g_sign, row.phi_work, k4)
    for j in range(4):
        row.y_pred[j] = y[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    model_jacobian(y, s, theta, config.g_sign, row.dphi_work, row.jac)
    _rk4_transition_row(row.jac, dt, row.M, row.G)
    if follows_model:
        shifted = row.s_shifted
        for a in range(s.shape[0]):
            step = config.fd_step * max(1.0, abs(s[a]))
            for j in range(s.shape[0]):
                shifted[j] = s[j]
            shifted[a] = s[a] + step
            model_rhs(y, shifted, theta, config.g_sign, row.phi_work, k2)
            shifted[a] = s[a] - step
            model_rhs(y, shifted, theta, config.g_sign, row.phi_work, k3)
            for j in range(4):
                ytmp[j] = (k2[j] - k3[j]) / (2.0 * step)  # df/ds_a
            for j in range(4):
                gd = 0.0
                for r in range(4):
                    gd += row.G[j, r] * ytmp[r]  # (G df/ds_a)_j
                for c in range(4):
                    row.M[j, c] -= gd * config.K[a, c]


@numba.njit(cache=True, inline="always")
def prediction_rows(regressor, model_rhs, model_jacobian, config, state, s, follows_model):
    """:func:`prediction_row` for every row, one after the other."""
    for i in range(state.shape[0]):
        prediction_row(regressor, model_rhs, model_jacobian, config, state[i], s[i], follows_model)


@numba.njit(cache=True)
def physical_regressor(config, state, s):
    """:func:`regressor_rows` of the physical basis (cases A, E)."""
    regressor_rows(physical_regressor_row, config[0], state, s)


@numba.njit(cache=True)
def physical_prediction(config, state, s, follows_model):
    """:func:`prediction_rows` of the physical basis."""
    prediction_rows(physical_regressor_row, physical_model_rhs, physical_model_jacobian, config[0], state, s, follows_model)


@numba.njit(cache=True)
def _physical_prediction_of(config, state, s, i, follows_model):
    prediction_row(physical_regressor_row, physical_model_rhs, physical_model_jacobian, config[0], state[i], s[i], follows_model)


@numba.njit(cache=True, parallel=True)
def physical_prediction_parallel(config, state, s, follows_model):
    """:func:`physical_prediction` with the rows spread over the cores (``prange``)."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _physical_prediction_of(config, state, s, i, follows_model)


@numba.njit(cache=True)
def closed_loop_regressor(config, state, s):
    """:func:`regressor_rows` of the closed-loop basis (cases B, C)."""
    regressor_rows(closed_loop_regressor_row, config[0], state, s)


@numba.njit(cache=True)
def closed_loop_prediction(config, state, s, follows_model):
    """:func:`prediction_rows` of the closed-loop basis."""
    prediction_rows(closed_loop_regressor_row, closed_loop_model_rhs, closed_loop_model_jacobian, config[0], state, s, follows_model)


@numba.njit(cache=True)
def _closed_loop_prediction_of(config, state, s, i, follows_model):
    prediction_row(closed_loop_regressor_row, closed_loop_model_rhs, closed_loop_model_jacobian, config[0], state[i], s[i], follows_model)


@numba.njit(cache=True, parallel=True)
def closed_loop_prediction_parallel(config, state, s, follows_model):
    """:func:`closed_loop_prediction` with the rows spread over the cores (``prange``)."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _closed_loop_prediction_of(config, state, s, i, follows_model)


@numba.njit(cache=True)
def rnn_regressor(config, state, s):
    """:func:`regressor_rows` of the RNN basis (case D)."""
    regressor_rows(rnn_regressor_row, config[0], state, s)


@numba.njit(cache=True)
def rnn_prediction(config, state, s, follows_model):
    """:func:`prediction_rows` of the RNN basis."""
    prediction_rows(rnn_regressor_row, rnn_model_rhs, rnn_model_jacobian, config[0], state, s, follows_model)


@numba.njit(cache=True)
def _rnn_prediction_of(config, state, s, i, follows_model):
    prediction_row(rnn_regressor_row, rnn_model_rhs, rnn_model_jacobian, config[0], state[i], s[i], follows_model)


@numba.njit(cache=True, parallel=True)
def rnn_prediction_parallel(config, state, s, follows_model):
    """:func:`rnn_prediction` with the rows spread over the cores (``prange``)."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _rnn_prediction_of(config, state, s, i, follows_model)


@dataclass(frozen=True)
class BasisKernels:
    """The compiled stage-2 kernels of a basis (:mod:`estimators.bases` names the bases).

    Attributes
    ----------
    regressor : numba function
        ``(config, state, s) -> None``: ``state.phi`` at ``(y_k, s_k)``.
    prediction : numba function
        ``(config, state, s, follows_model) -> None``: ``state.y_pred``, ``phi``, ``M``, ``G``.
    prediction_parallel : numba function
        The same with the rows spread over the cores (for large batches).
    """

    regressor: Callable
    prediction: Callable
    prediction_parallel: Callable


BASES: Final = {
    "physical": BasisKernels(physical_regressor, physical_prediction, physical_prediction_parallel),
    "closed_loop": BasisKernels(closed_loop_regressor, closed_loop_prediction, closed_loop_prediction_parallel),
    "rnn": BasisKernels(rnn_regressor, rnn_prediction, rnn_prediction_parallel),
}


# ---- 3. the laws ---------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _advance(row, x_d_next, tau_measurement_next, tau_input_next):
    """Move a row to t_{k+1}: the reference and the excitation the next step starts from."""
    for j in range(4):
        row.x_d[j] = x_d_next[j]
        row.tau_measurement[j] = tau_measurement_next[j]
    for j in range(2):
        row.tau_input[j] = tau_input_next[j]


@numba.njit(cache=True)
def gradient_increment(config, row, h, e, dtheta):
    """``dt Gamma h e / (1 + nu ||h||^2)`` (eq. 18); accumulates the information ``h R^-1 h^T``
    in ``row.P`` (for ``theta_std``)."""
    _gradient_row(h, e, config.gamma, config.dt, config.nu, dtheta)  # (18)
    p = dtheta.shape[0]
    winv, info = config.noise_info, row.P
    for k in range(p):
        for q in range(k, p):
            acc = 0.0
            for r1 in range(4):
                for r2 in range(4):
                    acc += h[k, r1] * winv[r1, r2] * h[q, r2]
            info[k, q] += acc
            if q != k:
                info[q, k] += acc
    return True


@numba.njit(cache=True)
def rls_increment(config, row, h, e, dtheta):
    """Least squares with forgetting, weight R: ``K e``, and ``row.P`` updated and bounded."""
    ok = _rls_row(h, e, row.P, config.noise_cov, row.forgetting, dtheta, row.Ph, row.S)
    for k in range(dtheta.shape[0]):
        if not row.P[k, k] > 0.0:
            ok = False
    _bound_covariance_row(row.P, config.trace_max, config.p_floor)
    return ok


@numba.njit(cache=True)
def no_end_of_step(config, row, reset_times):
    """A law with nothing to schedule (the gradient laws)."""


@numba.njit(cache=True)
def rls_end_of_step(config, row, reset_times):
    """Covariance resetting at ``reset_times`` and the forgetting schedule."""
    p = row.P.shape[0]
    for q in range(reset_times.shape[0]):
        if row.t < reset_times[q] <= row.t + config.dt:
            for k in range(p):
                for r1 in range(p):
                    row.P[k, r1] = 0.0
                row.P[k, k] = config.p_reset
    row.forgetting = config.forgetting_final + (row.forgetting - config.forgetting_final) * config.forgetting_rate


@numba.njit(cache=True, inline="always")
def filter_law_row(increment, end_of_step, config, row, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """One step of one row of a law on the seed's filter regressor (eq. 14, 16, 10).

    ``row.phi`` holds ``Phi(y_k, s_k)`` (stage 2). ``h`` by the exact filter (14), ``y^-`` by
    the parameterisation (16), the error (10), the law's ``increment``, the projection, the model
    after the update with the output injection ``k_x (x_tau - y)``, the guards, then
    ``end_of_step`` and the move to ``t_{k+1}`` (``z_next`` and the ``_next`` arrays: this row's).
    """
    dt, lam = config.dt, config.lam
    a, b, c = _filter_coefficients(lam, dt)
    p = row.theta.shape[0]
    y, theta, h, P, phi = row.y, row.theta, row.h, row.P, row.phi
    h_new, th_new, dth, P_old = row.h_new, row.theta_new, row.dtheta, row.P_old
    y_pred, y_new, x_tau, e, l_new, free_new = row.y_pred, row.vec[0], row.vec[1], row.vec[2], row.vec[3], row.vec[4]
    # (14) h exactly (ZOH), (16) y with l under a first-order hold (see state_param)
    for k in range(p):
        for j in range(4):
            h_new[k, j] = a * h[k, j] + b * phi[k, j]  # (14)
    for j in range(4):
        acc = a * row.free[j] + lam * (a * row.l[j] + (b - c) * y[j])
        for k in range(p):
            acc += h_new[k, j] * theta[k]
        y_pred[j] = acc / (1.0 - lam * c)  # (16), solved for y_{k+1} in l(y)
        l_new[j] = a * row.l[j] + (b - c) * y[j] + c * y_pred[j]  # (14), FOH
        free_new[j] = a * row.free[j]
    for j in range(4):
        x_tau[j] = z_next[j] + tau_measurement_next[j]  # (8)
        e[j] = x_tau[j] - y_pred[j]  # (10)
        row.e[j] = e[j]
    # ---- the law
    for k in range(p):
        for q in range(p):
            P_old[k, q] = P[k, q]
    ok = increment(config, row, h_new, e, dth)
    for k in range(p):
        th_new[k] = theta[k] + dth[k]
    _project_row(th_new, config.theta_lo, config.theta_hi)
    if not adapt:  # frozen: no update of Theta_hat or of its covariance / information
        for k in range(p):
            th_new[k] = theta[k]
            for q in range(p):
                P[k, q] = P_old[k, q]
    # ---- the model after the update, and the output injection
    ell = config.injection_final + (config.injection - config.injection_final) * math.exp(-row.t / config.injection_time)
    kx = -math.expm1(-ell * dt)
    bad_theta = not ok
    bad_y = False
    for j in range(4):
        acc = y_pred[j]
        for k in range(p):
            acc += h_new[k, j] * (th_new[k] - theta[k])
        inj = kx * (x_tau[j] - acc)
        y_new[j] = acc + inj
        free_new[j] += inj  # keeps (16) exact with the injection in its free response
        if not math.isfinite(y_new[j]) or abs(y_new[j]) > config.y_max:
            bad_y = True
    for k in range(p):
        if not math.isfinite(th_new[k]):
            bad_theta = True
        for j in range(4):
            if not math.isfinite(h_new[k, j]):
                bad_y = True
        for q in range(p):
            if not math.isfinite(P[k, q]):
                bad_theta = True
    if bad_theta:  # keep the last finite estimate and covariance
        row.n_guard += 1
        for k in range(p):
            th_new[k] = theta[k]
            for q in range(p):
                P[k, q] = P_old[k, q]
    for k in range(p):
        theta[k] = th_new[k]
    if bad_y or bad_theta:  # re-start the model at the measurement
        row.n_guard += 1 if bad_y and not bad_theta else 0
        for k in range(p):
            for j in range(4):
                h[k, j] = 0.0
        for j in range(4):
            v = x_tau[j] if math.isfinite(x_tau[j]) else y[j]
            y[j] = v
            row.free[j] = v
            row.l[j] = 0.0
    else:
        for k in range(p):
            for j in range(4):
                h[k, j] = h_new[k, j]
        for j in range(4):
            y[j] = y_new[j]
            row.free[j] = free_new[j]
            row.l[j] = l_new[j]
    end_of_step(config, row, reset_times)
    row.t += dt
    _advance(row, x_d_next, tau_measurement_next, tau_input_next)


@numba.njit(cache=True, inline="always")
def filter_law_rows(increment, end_of_step, config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """:func:`filter_law_row` for every row, one after the other."""
    for i in range(state.shape[0]):
        filter_law_row(increment, end_of_step, config, state[i], reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)


@numba.njit(cache=True)
def gradient_step(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """The seed's gradient law, eq. (18) (and its normalised form, ``nu > 0``)."""
    filter_law_rows(gradient_increment, no_end_of_step, config[0], state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt)


@numba.njit(cache=True)
def _gradient_row_of(config, state, i, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    filter_law_row(gradient_increment, no_end_of_step, config[0], state[i], reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)


@numba.njit(cache=True, parallel=True)
def gradient_step_parallel(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """:func:`gradient_step` with the rows spread over the cores (``prange``)."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _gradient_row_of(config, state, i, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt)


@numba.njit(cache=True)
def rls_step(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """Least squares on the filter regressor, with forgetting and covariance resetting."""
    filter_law_rows(rls_increment, rls_end_of_step, config[0], state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt)


@numba.njit(cache=True)
def _rls_row_of(config, state, i, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    filter_law_row(rls_increment, rls_end_of_step, config[0], state[i], reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)


@numba.njit(cache=True, parallel=True)
def rls_step_parallel(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """:func:`rls_step` with the rows spread over the cores (``prange``)."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _rls_row_of(config, state, i, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt)


@numba.njit(cache=True, inline="always")
def rpem_row(config, row, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """One row of the recursive prediction-error method: joint Gauss-Newton over ``(y, Theta)``.

    ``row.y_pred``, ``phi``, ``M`` and ``G`` come from the basis's prediction (stage 2); the
    joint step is :func:`estimators.laws._joint_gn_row`, whose state correction is an output
    injection with the Riccati gain, under the process noise ``ell(t) dt diag(shape)``.
    """
    dt = config.dt
    y, theta, P = row.y, row.theta, row.P
    x_tau, q_vec, y_new = row.vec[5], row.vec[6], row.vec[7]
    for j in range(4):
        x_tau[j] = z_next[j] + tau_measurement_next[j]  # (8)
        row.e[j] = x_tau[j] - row.y_pred[j]  # (10)
    q_sched = (config.injection_final + (config.injection - config.injection_final) * math.exp(-row.t / config.injection_time)) * dt
    for j in range(4):
        q_vec[j] = q_sched * config.process_noise_shape[j]
    # P is written only if the step is acceptable (finite, |y| <= y_max, variances > 0)
    accepted = _joint_gn_row(
        row.y_pred, theta, row.M, row.G, row.phi, P, config.noise_cov, x_tau, q_vec, row.forgetting,
        config.y_max, 1 if adapt else 0, y_new, row.theta_new, row.gn_rows, row.gn_small,
    )  # fmt: skip
    if accepted:
        if adapt:  # frozen: Theta_hat stays as it is, even outside the projection's box
            _project_row(row.theta_new, config.theta_lo, config.theta_hi)
        for k in range(theta.shape[0]):
            theta[k] = row.theta_new[k]
        for j in range(4):
            y[j] = y_new[j]
    else:  # keep the last finite estimate; re-start the model at the measurement
        row.n_guard += 1
        for j in range(4):
            P[j, j] += config.p_reset
            if math.isfinite(x_tau[j]):
                y[j] = x_tau[j]
    q = P.shape[0]
    for c in range(reset_times.shape[0]):  # covariance resetting of the parameter block
        if row.t < reset_times[c] <= row.t + dt:
            for k in range(4, q):
                for r in range(q):
                    P[k, r] = 0.0
                    P[r, k] = 0.0
                P[k, k] = config.p_reset
    row.forgetting = config.forgetting_final + (row.forgetting - config.forgetting_final) * config.forgetting_rate
    row.t += dt
    _advance(row, x_d_next, tau_measurement_next, tau_input_next)


@numba.njit(cache=True)
def rpem_step(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """:func:`rpem_row` for every row, one after the other."""
    for i in range(state.shape[0]):
        rpem_row(config[0], state[i], reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)


@numba.njit(cache=True)
def _rpem_row_of(config, state, i, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    rpem_row(config[0], state[i], reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)


@numba.njit(cache=True, parallel=True)
def rpem_step_parallel(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """:func:`rpem_row` for every row, rows spread over the cores (``prange``)."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _rpem_row_of(config, state, i, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt)


# ---- stages 2 and 3 in one call, for the configuration most steps run ----------------------
@numba.njit(cache=True, inline="always")
def physical_rpem_row(config, row, s, follows_model, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """Stages 2 and 3 of one row, physical basis and ``"rpem"`` law (cases A and E): the RK4
    prediction with its sensitivities (:func:`prediction_row`), then :func:`rpem_row`."""
    prediction_row(physical_regressor_row, physical_model_rhs, physical_model_jacobian, config, row, s, follows_model)
    rpem_row(config, row, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt)


@numba.njit(cache=True)
def physical_rpem_step(config, state, s, follows_model, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """:func:`physical_rpem_row` for every row, one after the other: stages 2 and 3 in one
    compiled call (a call from Python costs about as much as a row's arithmetic, and a single env
    pays it every step)."""
    cfg = config[0]
    for i in range(state.shape[0]):
        physical_rpem_row(cfg, state[i], s[i], follows_model, reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)


@numba.njit(cache=True)
def _physical_rpem_row_of(config, state, i, s, follows_model, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    physical_rpem_row(config[0], state[i], s[i], follows_model, reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)


@numba.njit(cache=True, parallel=True)
def physical_rpem_step_parallel(config, state, s, follows_model, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt):
    """:func:`physical_rpem_step` with the rows spread over the cores (``prange``). Each row's
    record (22 KB) is read once a step, stage 3 while stage 2 left it in cache: at thousands of
    rows the state is far larger than the caches, and two passes over it cost a second trip to
    memory."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _physical_rpem_row_of(config, state, i, s, follows_model, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next, adapt)


class FusedStep(NamedTuple):
    """Stages 2 and 3 of a (basis, law) pair in one kernel.

    Parameters
    ----------
    serial : numba function
        ``(config, state, s, follows_model, reset_times, z_next, tau_measurement_next, x_d_next,
        tau_input_next, adapt) -> None``: the rows one after the other.
    parallel : numba function
        The same with the rows spread over the cores (``prange``).
    """

    serial: Callable
    parallel: Callable


# (basis, law) -> the two stages fused (the same numbers as one call each). A pair without an
# entry runs its stages one call each.
FUSED_STEPS: Final = {("physical", "rpem"): FusedStep(physical_rpem_step, physical_rpem_step_parallel)}


@dataclass(frozen=True)
class Law:
    """A parameter update law.

    Attributes
    ----------
    name : str
    regressor : {"filter", "sensitivity"}
        What stage 2 provides: the basis regressor ``Phi`` (filtered by eq. 14 in the law), or
        the RK4 prediction with its sensitivity transition (``"rpem"``).
    step : numba function
        ``(config, state, reset_times, z_next, tau_measurement_next, x_d_next, tau_input_next,
        adapt) -> None``: stage 3 for every row.
    covariance : {"information", "least_squares", "joint"}
        What ``state.P`` holds: the information matrix (starts at 0; ``theta_std`` by its
        pseudo-inverse), the parameters' covariance (starts at ``p0 I``), or the joint
        covariance of ``[y, Theta]`` (size p + 4, starts at ``diag(R, p0 I)``).
    parallel_step : numba function, optional
        ``step`` with the rows spread over the cores (``prange``), used for large batches;
        without it large batches run ``step``.
    """

    name: str
    regressor: str
    step: Callable
    covariance: str
    parallel_step: Callable | None = None

    def __post_init__(self) -> None:
        if self.regressor not in ("filter", "sensitivity"):
            raise ValueError(f"`regressor` must be 'filter' or 'sensitivity', got {self.regressor!r}")
        if self.covariance not in ("information", "least_squares", "joint"):
            raise ValueError(f"`covariance` must be 'information', 'least_squares' or 'joint', got {self.covariance!r}")

    def covariance_size(self, p: int) -> int:
        """Side of ``state.P`` for ``p`` parameters."""
        return p + 4 if self.covariance == "joint" else p

    def initial_covariance(self, p: int, p0: float, noise_cov: np.ndarray) -> np.ndarray:
        """``state.P`` of a row whose ``Theta_hat`` (re-)starts: ``0``, ``p0 I`` or ``diag(R, p0 I)``."""
        if self.covariance == "information":
            return np.zeros((p, p))
        if self.covariance == "least_squares":
            return p0 * np.eye(p)
        return np.diag(np.r_[np.diag(noise_cov), np.full(p, p0)])


LAWS: dict[str, Law] = {
    "gradient": Law("gradient", "filter", gradient_step, "information", gradient_step_parallel),
    "normalized_gradient": Law("normalized_gradient", "filter", gradient_step, "information", gradient_step_parallel),
    "rls": Law("rls", "filter", rls_step, "least_squares", rls_step_parallel),
    "rpem": Law("rpem", "sensitivity", rpem_step, "joint", rpem_step_parallel),
}


def register_law(law: Law) -> None:
    """Add ``law`` to :data:`LAWS`, so that ``CLOEEstimator(..., law=law.name)`` runs it.

    Parameters
    ----------
    law : Law
        The law; its name must be new.

    Raises
    ------
    ValueError
        If a law of that name is registered already.
    """
    if not isinstance(law, Law):
        raise TypeError(f"`law` must be a Law, got {type(law).__name__}")
    if law.name in LAWS:
        raise ValueError(f"`law`: a law named {law.name!r} is registered already")
    LAWS[law.name] = law
