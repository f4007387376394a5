"""The closed-loop output error (CLOE) estimator core: batch-first, free of Gymnasium.

Contents
--------
- :class:`CLOEEstimator` -- the estimated model ``y`` (eq. 6/16), the output error ``e``
  (eq. 10), the update law (:mod:`estimators.laws`) and the denoised state ``x_hat`` (eq. 25) for a
  batch of independent aircraft, advanced by one fused numba kernel per step; with
  ``record=True`` its :meth:`~CLOEEstimator.refine` turns the recorded episode into the batch
  output-error (ML) estimate (see docs/cloe_design.md, §5).

One step ``t_k -> t_{k+1}`` (the wrapper calls :meth:`CLOEEstimator.step` once per env step with
the measurement ``z_{k+1}``, the input applied over the step, and the reference and excitation at
``t_{k+1}``):

1. the basis input ``s_k``: the applied action ``u_k`` ("applied"), the seed's model input
   ``v_k = -K (y_k - x_d - tau_meas) + tau_in`` ("model", eq. 27/48), ``x_d + tau`` ("reference",
   case B) or ``tau`` ("none", case C); held over the step;
2. predict ``y^-_{k+1}`` and the regressor ``h_{k+1}``:

   - ``regressor="filter"`` (the seed): ``h`` by the exact low-pass filter (14) and ``y`` by the
     parameterisation (16) (see :mod:`estimators.state_param`);
   - ``regressor="sensitivity"`` (the RPEM): ``y`` by RK4 of ``Phi(y, s_k)^T Theta_hat`` and
     ``h = dy/dTheta`` by ``dS/dt = J S + Phi^T`` with the model's Jacobian J;

3. the output error ``e = x_tau - y^-`` with ``x_tau = z_{k+1} + tau_meas`` (eq. 8, 10);
4. the law's increment ``Delta Theta``, projected onto the parameter box;
5. ``y_{k+1} = y^- + h^T Delta Theta`` (first order in Delta Theta, the swapping term of eq. 16),
   then the output injection ``y += k_x (x_tau - y)`` with ``k_x = 1 - e^{-ell(t) dt}``; with the
   sensitivity regressor ``h *= (1 - k_x)`` (the injection's effect on ``dy/dTheta``);
6. guards: a non-finite value or ``|y| > y_max`` anywhere in a row keeps that row's last finite
   ``Theta_hat`` and covariance, re-starts its model at the measurement and counts the event in
   :attr:`CLOEEstimator.n_guard`.

References
----------
.. [1] A. Perrusquia and W. Guo, IEEE T-SMC: Systems 53(12), 2023, §III-V.
.. [2] L. Ljung and T. Soderstrom, "Theory and Practice of Recursive Identification", 1983, §3.8.
"""

from __future__ import annotations

import math
from typing import Final

import numba
import numpy as np
import numpy.typing as npt

from estimators._views import span, unowned, view
from estimators.laws import (
    LAW_NAMES,
    refine_output_error,
    _joint_gn_row,
    _bound_covariance_row,
    _gradient_row,
    _project_row,
    _rls_row,
)
from estimators.bases import (
    closed_loop_regressor_jacobian_row,
    closed_loop_regressor_row,
    physical_regressor_jacobian_row,
    physical_regressor_row,
    rnn_model_jacobian_row,
    rnn_model_rhs_row,
    rnn_regressor_jacobian_row,
    rnn_regressor_row,
)
from estimators.state_param import _filter_coefficients, _rk4_transition_row
from f16_env.config import noise_covariance
from f16_env.dynamics import _derivative_row, _jacobian_row
from f16_env.model import K_SEED, N_STATE

__all__ = ["CLOEEstimator", "INPUT_SOURCES", "REFINE_PRIOR_STD", "TAU_SITES"]

Array = npt.NDArray[np.float64]

INPUT_SOURCES: Final = ("applied", "model", "reference", "none")
_SNAPSHOT_STEPS: Final = 500  # steps between the recorded theta_hat snapshots (refine's fallback starts)
REFINE_PRIOR_STD: Final = 30.0  # std of refine()'s weak prior N(theta0, std^2 I), parameter units
TAU_SITES: Final = ("measurement", "input")
_LAW_CODE: Final = {"gradient": (0, 0), "normalized_gradient": (0, 0), "rls": (0, 1), "rpem": (1, 2)}

# Float configuration vector of the kernel.
_DT, _LAM, _NU, _F_FINAL, _F_RATE, _INJ0, _INJ1, _INJ_T, _TRACE_MAX, _P_FLOOR, _Y_MAX, _FD, _P_RESET, _QSHAPE = range(14)  # _QSHAPE: 4 entries


# Layout of the estimator's memory (see CLOEEstimator.__init__): the int buffer holds the
# kernel's switches, the sizes, the offsets of the float blocks and the guard counts.
_I_BCODE, _I_TAU_IN, _I_N, _I_P, _I_Q, _I_R, _I_M, _I_OFFSETS = 5, 6, 7, 8, 9, 10, 11, 12  # 0-4: icfg
_BLOCK_NAMES: Final = (
    "cfg", "g_sign", "gamma", "noise_cov", "winv", "lo", "hi", "K", "reset_times",
    "y", "theta", "h", "P", "free", "l", "t", "lam_f", "e", "phi",
    "xd", "taum", "taui", "taum_next", "u0", "taui_k", "scratch",
)  # fmt: skip
(_B_CFG, _B_GSIGN, _B_GAMMA, _B_R, _B_WINV, _B_LO, _B_HI, _B_K, _B_RESET, _B_Y, _B_THETA, _B_H, _B_P, _B_FREE,
 _B_L, _B_T, _B_LAMF, _B_E, _B_PHI, _B_XD, _B_TAUM, _B_TAUI, _B_TAUM_NEXT, _B_U0,
 _B_TAUI_K, _B_SCRATCH) = range(len(_BLOCK_NAMES))  # fmt: skip


def _input_width(input_source: str) -> int:
    return {"applied": 2, "model": 2, "reference": 4, "none": 4}[input_source]


def _scratch_size(p: int, q: int, m_in: int, bcode: int) -> int:
    """Length of the kernels' scratch block: the larger of :func:`_rpem_step`'s and :func:`_filter_law_step`'s."""
    rpem = 2 * m_in + p + 9 * 4 + 7 * 16 + 4 * p + (16 * p if bcode != 0 else 0) + 3 * 4 * q
    filter_law = m_in + 4 * p + 2 * p + 4 * 4 + 4 * p + 16 + p * p + 2 * 4
    return max(rpem, filter_law)


def _memory_blocks(n: int, p: int, q: int, r: int, scratch: int) -> tuple[tuple[str, tuple[int, ...]], ...]:
    """(name, shape) of each float block of the estimator's memory, in the order of ``_BLOCK_NAMES``.

    ``scratch`` is the kernels' work space (no state: rewritten by every row of every step). It
    lives in the memory rather than being allocated per step so that its views are owner-less
    (:mod:`estimators._views`): slices of a local allocation carry a reference count, and
    numba's atomic increments and decrements of it took a fifth of the step.
    """
    shapes = {
        "cfg": (_QSHAPE + 4,), "g_sign": (1,), "gamma": (p,), "noise_cov": (4, 4), "winv": (4, 4), "lo": (p,),
        "hi": (p,), "K": (2, 4), "reset_times": (r,), "y": (n, 4), "theta": (n, p), "h": (n, p, 4),
        "P": (n, q, q), "free": (n, 4), "l": (n, 4), "t": (n,), "lam_f": (n,), "e": (n, 4),
        "phi": (n, p, 4), "xd": (n, 4), "taum": (n, 4), "taui": (n, 2), "taum_next": (n, 4),
        "u0": (n, 2), "taui_k": (n, 2), "scratch": (scratch,),
    }  # fmt: skip
    return tuple((name, shapes[name]) for name in _BLOCK_NAMES)


@numba.njit(cache=True, inline="always")
def _block(imem, fmem, b):
    return span(fmem, imem[_I_OFFSETS + b], imem[_I_OFFSETS + b + 1])  # never returned to Python


@numba.njit(cache=True, inline="always")
def _basis_input(mode, y, u, xd, taum, taui, K, out):
    if mode == 0:  # applied
        for j in range(out.shape[0]):
            out[j] = u[j]
    elif mode == 1:  # model, eq. (27)/(48)
        for a in range(out.shape[0]):
            acc = taui[a]
            for j in range(4):
                acc -= K[a, j] * (y[j] - xd[j] - taum[j])
            out[a] = acc
    elif mode == 2:  # reference, eq. (31)
        for j in range(out.shape[0]):
            out[j] = xd[j] + taum[j]
    else:  # none, eq. (38)
        for j in range(out.shape[0]):
            out[j] = taum[j]


_BASIS_CODE: Final = {"physical": 0, "closed_loop": 1, "rnn": 2}


@numba.njit(cache=True)
def _regressor(code, y, inp, g_sign, out):
    """The basis regressor by code: no function-typed argument, so a call costs no type lookup."""
    if code == 0:
        physical_regressor_row(y, inp, g_sign, out)
    elif code == 1:
        closed_loop_regressor_row(y, inp, g_sign, out)
    else:
        rnn_regressor_row(y, inp, g_sign, out)


@numba.njit(cache=True)
def _regressor_jacobian(code, y, inp, g_sign, out):
    """d Phi[k, i] / d y_j of the basis by code, shape (p, 4, 4)."""
    if code == 0:
        physical_regressor_jacobian_row(y, inp, g_sign, out)
    elif code == 1:
        closed_loop_regressor_jacobian_row(y, inp, g_sign, out)
    else:
        rnn_regressor_jacobian_row(y, inp, g_sign, out)


@numba.njit(cache=True, inline="always")
def _rhs(phi, theta, out):
    for j in range(4):
        acc = 0.0
        for k in range(theta.shape[0]):
            acc += phi[k, j] * theta[k]
        out[j] = acc  # (6): dy/dt = Phi^T Theta


@numba.njit(cache=True)
def _filter_law_step(
    bcode, g_sign, icfg, cfg, gamma, weight, winv, lo, hi, K, reset_times,
    y, theta, h, P, free, lfilt, t, lam_f, n_guard, e_out, phi_out,
    z_next, u, xd, taum, taui, taum_next, work,
):  # fmt: skip
    """One step of every row with the filter regressor h of eq. (14): the gradient and rls laws.

    ``work`` is the scratch block (:func:`_scratch_size`), carved into owner-less views.
    """
    n, p = theta.shape
    input_mode, law, track_info, adapt = icfg[0], icfg[2], icfg[3], icfg[4]
    dt, lam = cfg[_DT], cfg[_LAM]
    m_in = u.shape[1] if input_mode == 0 else (K.shape[0] if input_mode == 1 else 4)
    inp, o = span(work, 0, m_in), m_in
    h_new, o = view(span(work, o, o + 4 * p), (p, 4)), o + 4 * p
    th_new, dth, o = span(work, o, o + p), span(work, o + p, o + 2 * p), o + 2 * p
    y_pred, y_new, x_tau, e = span(work, o, o + 4), span(work, o + 4, o + 8), span(work, o + 8, o + 12), span(work, o + 12, o + 16)
    o += 16
    ph, o = view(span(work, o, o + 4 * p), (p, 4)), o + 4 * p
    ss, o = view(span(work, o, o + 16), (4, 4)), o + 16
    p_old, o = view(span(work, o, o + p * p), (p, p)), o + p * p
    l_new, free_new = span(work, o, o + 4), span(work, o + 4, o + 8)
    a, b, c = _filter_coefficients(lam, dt)
    for i in range(n):
        yi, thi, hi_, Pi = y[i], theta[i], h[i], P[i]
        _basis_input(input_mode, yi, u[i], xd[i], taum[i], taui[i], K, inp)
        phi = phi_out[i]
        _regressor(bcode, yi, inp, g_sign, phi)
        # (14) h exactly (ZOH), (16) y with l under a first-order hold (see state_param)
        for k in range(p):
            for j in range(4):
                h_new[k, j] = a * hi_[k, j] + b * phi[k, j]  # (14)
        for j in range(4):
            acc = a * free[i, j] + lam * (a * lfilt[i, j] + (b - c) * yi[j])
            for k in range(p):
                acc += h_new[k, j] * thi[k]
            y_pred[j] = acc / (1.0 - lam * c)  # (16), solved for y_{k+1} in l(y)
            l_new[j] = a * lfilt[i, j] + (b - c) * yi[j] + c * y_pred[j]  # (14), FOH
            free_new[j] = a * free[i, j]
        for j in range(4):
            x_tau[j] = z_next[i, j] + taum_next[i, j]  # (8)
            e[j] = x_tau[j] - y_pred[j]  # (10)
            e_out[i, j] = e[j]
        # ---- the law
        for k in range(p):
            for q in range(p):
                p_old[k, q] = Pi[k, q]
        ok = True
        if law == 0:
            _gradient_row(h_new, e, gamma, dt, cfg[_NU], dth)  # (18)
            if track_info == 1:  # information matrix sum h W^-1 h^T, for theta_std
                for k in range(p):
                    for q in range(k, p):
                        acc = 0.0
                        for r1 in range(4):
                            for r2 in range(4):
                                acc += h_new[k, r1] * winv[r1, r2] * h_new[q, r2]
                        Pi[k, q] += acc
                        if q != k:
                            Pi[q, k] += acc
        else:
            ok = _rls_row(h_new, e, Pi, weight, lam_f[i], dth, ph, ss)
            for k in range(p):
                if not Pi[k, k] > 0.0:
                    ok = False
            _bound_covariance_row(Pi, cfg[_TRACE_MAX], cfg[_P_FLOOR])
        for k in range(p):
            th_new[k] = thi[k] + dth[k]
        _project_row(th_new, lo, hi)
        if adapt == 0:  # frozen: no update of Theta_hat or of its covariance / information
            for k in range(p):
                th_new[k] = thi[k]
                for q in range(p):
                    Pi[k, q] = p_old[k, q]
        # ---- the model after the update, and the output injection
        ell = cfg[_INJ1] + (cfg[_INJ0] - cfg[_INJ1]) * math.exp(-t[i] / cfg[_INJ_T])
        kx = -math.expm1(-ell * dt)
        bad_theta = not ok
        bad_y = False
        for j in range(4):
            acc = y_pred[j]
            for k in range(p):
                acc += h_new[k, j] * (th_new[k] - thi[k])
            inj = kx * (x_tau[j] - acc)
            y_new[j] = acc + inj
            free_new[j] += inj  # keeps (16) exact with the injection in its free response
            if not math.isfinite(y_new[j]) or abs(y_new[j]) > cfg[_Y_MAX]:
                bad_y = True
        for k in range(p):
            if not math.isfinite(th_new[k]):
                bad_theta = True
            for j in range(4):
                if not math.isfinite(h_new[k, j]):
                    bad_y = True
            for q in range(p):
                if not math.isfinite(Pi[k, q]):
                    bad_theta = True
        if bad_theta:  # keep the last finite estimate and covariance
            n_guard[i] += 1
            for k in range(p):
                th_new[k] = thi[k]
                for q in range(p):
                    Pi[k, q] = p_old[k, q]
        for k in range(p):
            thi[k] = th_new[k]
        if bad_y or bad_theta:  # re-start the model at the measurement
            n_guard[i] += 1 if bad_y and not bad_theta else 0
            for k in range(p):
                for j in range(4):
                    hi_[k, j] = 0.0
            for j in range(4):
                v = x_tau[j] if math.isfinite(x_tau[j]) else yi[j]
                yi[j] = v
                free[i, j] = v
                lfilt[i, j] = 0.0
        else:
            for k in range(p):
                for j in range(4):
                    hi_[k, j] = h_new[k, j]
            for j in range(4):
                yi[j] = y_new[j]
                free[i, j] = free_new[j]
                lfilt[i, j] = l_new[j]
        if law >= 1:
            for q in range(reset_times.shape[0]):  # covariance resetting
                if t[i] < reset_times[q] <= t[i] + dt:
                    for k in range(p):
                        for r1 in range(p):
                            Pi[k, r1] = 0.0
                        Pi[k, k] = cfg[_P_RESET]
            lam_f[i] = cfg[_F_FINAL] + (lam_f[i] - cfg[_F_FINAL]) * cfg[_F_RATE]
        t[i] += dt


@numba.njit(cache=True, inline="always")
def _model_rhs(bcode, y, inp, theta, g_sign, phi_work, out):
    """``Phi(y, s)^T Theta`` (6); for the physical and RNN bases without forming Phi (the same sums)."""
    if bcode == 0:
        _derivative_row(y, inp, theta, g_sign, out)
    elif bcode == 2:
        rnn_model_rhs_row(y, inp, theta, g_sign, out)
    else:
        _regressor(bcode, y, inp, g_sign, phi_work)
        _rhs(phi_work, theta, out)


@numba.njit(cache=True)
def _model_jacobian(bcode, y, inp, theta, g_sign, dphi, jac):
    """``d(Phi^T Theta)/dy`` with the input held; the physical and RNN bases have it in closed form."""
    if bcode == 0:
        _jacobian_row(y, inp, theta, g_sign, jac)
        return
    if bcode == 2:
        rnn_model_jacobian_row(y, inp, theta, g_sign, jac)
        return
    _regressor_jacobian(bcode, y, inp, g_sign, dphi)
    jac[:] = 0.0  # summed along contiguous dphi[k]
    for k in range(theta.shape[0]):
        v = theta[k]
        for a in range(4):
            for b in range(4):
                jac[a, b] += v * dphi[k, a, b]


@numba.njit(cache=True)
def _rpem_step(
    bcode, g_sign, icfg, cfg, weight, lo, hi, K, reset_times,
    y, theta, P, t, lam_f, n_guard, e_out, phi_out,
    z_next, u, xd, taum, taui, taum_next, work,
):  # fmt: skip
    """One step of every row with the sensitivity regressor: the ``"rpem"`` law.

    RK4 of (6) with the basis input held, the transition ``M, G`` of the sensitivity
    ``dS/dt = J S + Phi^T``, then the joint Gauss-Newton step over ``(y, Theta)``. ``work`` is
    the scratch block (:func:`_scratch_size`), carved into owner-less views.
    """
    n, p = theta.shape
    q = p + 4
    input_mode, adapt = icfg[0], icfg[4]
    dt = cfg[_DT]
    m_in = u.shape[1] if input_mode == 0 else (K.shape[0] if input_mode == 1 else 4)
    n_vec, n_dphi = 2 * m_in + p + 9 * 4, (p if bcode != 0 else 0) * 16
    vec = span(work, 0, n_vec)
    inp, inp2, th_new = vec[:m_in], vec[m_in : 2 * m_in], vec[2 * m_in : 2 * m_in + p]
    o = 2 * m_in + p
    y_pred, y_new, ytmp, x_tau, q_vec = vec[o : o + 4], vec[o + 4 : o + 8], vec[o + 8 : o + 12], vec[o + 12 : o + 16], vec[o + 16 : o + 20]
    k1, k2, k3, k4 = vec[o + 20 : o + 24], vec[o + 24 : o + 28], vec[o + 28 : o + 32], vec[o + 32 : o + 36]
    o = n_vec + 7 * 16
    mats = view(span(work, n_vec, o), (7, 4, 4))
    jac, mm, gg, small = mats[0], mats[1], mats[2], mats[3:]
    phi2 = view(span(work, o, o + 4 * p), (p, 4))
    o += 4 * p
    dphi = view(span(work, o, o + n_dphi), (n_dphi // 16, 4, 4))
    o += n_dphi
    rows = view(span(work, o, o + 12 * q), (3, 4, q))
    for i in range(n):
        yi, thi, Pi, phi = y[i], theta[i], P[i], phi_out[i]
        _basis_input(input_mode, yi, u[i], xd[i], taum[i], taui[i], K, inp)
        _regressor(bcode, yi, inp, g_sign, phi)
        _rhs(phi, thi, k1)
        for j in range(4):
            ytmp[j] = yi[j] + 0.5 * dt * k1[j]
        _model_rhs(bcode, ytmp, inp, thi, g_sign, phi2, k2)
        for j in range(4):
            ytmp[j] = yi[j] + 0.5 * dt * k2[j]
        _model_rhs(bcode, ytmp, inp, thi, g_sign, phi2, k3)
        for j in range(4):
            ytmp[j] = yi[j] + dt * k3[j]
        _model_rhs(bcode, ytmp, inp, thi, g_sign, phi2, k4)
        for j in range(4):
            y_pred[j] = yi[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        _model_jacobian(bcode, yi, inp, thi, g_sign, dphi, jac)
        # the sensitivity of this RK4 step with the basis input held (Phi, J frozen over the step)
        _rk4_transition_row(jac, dt, mm, gg)
        if input_mode == 1:
            # The model input v = -K (y_k - ...) is held over the step but moves with y_k:
            # dy_{k+1}/dy_k gains G (df/dv) (-K), with df/dv by central differences.
            for a_ in range(inp.shape[0]):
                step = cfg[_FD] * max(1.0, abs(inp[a_]))
                for j in range(inp.shape[0]):
                    inp2[j] = inp[j]
                inp2[a_] = inp[a_] + step
                _model_rhs(bcode, yi, inp2, thi, g_sign, phi2, k2)
                inp2[a_] = inp[a_] - step
                _model_rhs(bcode, yi, inp2, thi, g_sign, phi2, k3)
                for j in range(4):
                    ytmp[j] = (k2[j] - k3[j]) / (2.0 * step)  # df/dv_a
                for j in range(4):
                    gd = 0.0
                    for r in range(4):
                        gd += gg[j, r] * ytmp[r]  # (G df/dv_a)_j
                    for c in range(4):
                        mm[j, c] -= gd * K[a_, c]
        for j in range(4):
            x_tau[j] = z_next[i, j] + taum_next[i, j]  # (8)
            e_out[i, j] = x_tau[j] - y_pred[j]  # (10)
        q_sched = (cfg[_INJ1] + (cfg[_INJ0] - cfg[_INJ1]) * math.exp(-t[i] / cfg[_INJ_T])) * dt
        for j in range(4):
            q_vec[j] = q_sched * cfg[_QSHAPE + j]
        # P is written only if the step is acceptable (finite, |y| <= y_max, variances > 0)
        if _joint_gn_row(y_pred, thi, mm, gg, phi, Pi, weight, x_tau, q_vec, lam_f[i], cfg[_Y_MAX], adapt, y_new, th_new, rows, small):
            if adapt != 0:  # frozen: Theta_hat stays as it is, even outside the projection's box
                _project_row(th_new, lo, hi)
            for k in range(p):
                thi[k] = th_new[k]
            for j in range(4):
                yi[j] = y_new[j]
        else:  # keep the last finite estimate; re-start the model at the measurement
            n_guard[i] += 1
            for j in range(4):
                Pi[j, j] += cfg[_P_RESET]
                if math.isfinite(x_tau[j]):
                    yi[j] = x_tau[j]
        for c in range(reset_times.shape[0]):  # covariance resetting
            if t[i] < reset_times[c] <= t[i] + dt:
                for k in range(4, q):
                    for r in range(q):
                        Pi[k, r] = 0.0
                        Pi[r, k] = 0.0
                    Pi[k, k] = cfg[_P_RESET]
        lam_f[i] = cfg[_F_FINAL] + (lam_f[i] - cfg[_F_FINAL]) * cfg[_F_RATE]
        t[i] += dt


@numba.njit(cache=True)
def _cloe_step_packed(imem, fmem, z_next, u, xd_next, tau_next):
    """One step of :class:`CLOEEstimator` on its packed memory (``_cloe_step`` on views).

    ``tau_next`` (the excitation at ``t_{k+1}``) and ``xd_next`` (the reference at ``t_{k+1}``,
    kept for the next step) may be the estimator's own blocks (unchanged).
    """
    imem, fmem = unowned(imem), unowned(fmem)  # every block view below is owner-less too
    n, p, q, r = imem[_I_N], imem[_I_P], imem[_I_Q], imem[_I_R]
    taum, taui, taum_next = view(_block(imem, fmem, _B_TAUM), (n, 4)), view(_block(imem, fmem, _B_TAUI), (n, 2)), view(_block(imem, fmem, _B_TAUM_NEXT), (n, 4))
    taui_k = view(_block(imem, fmem, _B_TAUI_K), (n, 2))
    xd = view(_block(imem, fmem, _B_XD), (n, 4))
    if imem[_I_TAU_IN] == 1:
        taui_k[:] = taui  # tau at t_k, for the model input of this step
        taui[:] = tau_next
        taui_use = taui_k
    else:
        taum_next[:] = tau_next
        taui_use = taui
    bcode, g_sign, icfg, cfg = imem[_I_BCODE], _block(imem, fmem, _B_GSIGN)[0], span(imem, 0, _I_BCODE), _block(imem, fmem, _B_CFG)
    weight, lo, hi = view(_block(imem, fmem, _B_R), (4, 4)), _block(imem, fmem, _B_LO), _block(imem, fmem, _B_HI)
    K, reset_times = view(_block(imem, fmem, _B_K), (2, 4)), _block(imem, fmem, _B_RESET)
    y, theta = view(_block(imem, fmem, _B_Y), (n, 4)), view(_block(imem, fmem, _B_THETA), (n, p))
    P, t, lam_f = view(_block(imem, fmem, _B_P), (n, q, q)), _block(imem, fmem, _B_T), _block(imem, fmem, _B_LAMF)
    n_guard, e_out = span(imem, imem.shape[0] - n, imem.shape[0]), view(_block(imem, fmem, _B_E), (n, 4))
    phi, scratch = view(_block(imem, fmem, _B_PHI), (n, p, 4)), _block(imem, fmem, _B_SCRATCH)
    if icfg[2] == 2:
        _rpem_step(
            bcode, g_sign, icfg, cfg, weight, lo, hi, K, reset_times, y, theta, P, t, lam_f, n_guard, e_out, phi,
            z_next, u, xd, taum, taui_use, taum_next, scratch,
        )  # fmt: skip
    else:
        _filter_law_step(
            bcode, g_sign, icfg, cfg, _block(imem, fmem, _B_GAMMA), weight,
            view(_block(imem, fmem, _B_WINV), (4, 4)), lo, hi, K, reset_times, y, theta,
            view(_block(imem, fmem, _B_H), (n, p, 4)), P, view(_block(imem, fmem, _B_FREE), (n, 4)),
            view(_block(imem, fmem, _B_L), (n, 4)), t, lam_f, n_guard, e_out, phi,
            z_next, u, xd, taum, taui_use, taum_next, scratch,
        )  # fmt: skip
    taum[:] = taum_next
    xd[:] = xd_next


def _simulate_ok(x0: Array, u: Array, dt: float, theta: Array, g_sign: float, out: Array) -> bool:
    from estimators.laws import _simulate

    return bool(_simulate(np.asarray(x0, dtype=float), np.ascontiguousarray(u), float(dt), theta[None, :], float(g_sign), out))


def _positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a real number, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        raise ValueError(f"`{name}` must be finite and {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def _vector(name: str, value: npt.ArrayLike, size: int) -> Array:
    arr = np.asarray(value, dtype=np.float64)
    try:
        arr = np.broadcast_to(arr, (size,))
    except ValueError:
        raise ValueError(f"`{name}` must be a scalar or have shape ({size},), got shape {arr.shape}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite, got {arr}")
    return np.ascontiguousarray(arr)


class CLOEEstimator:
    """Batched CLOE estimator: estimated model, update law, denoised state and parameter errors.

    Parameters
    ----------
    basis : estimators.bases.Basis
        Regressor library (``get_basis(case)``); ``dy/dt = Phi(y, s)^T Theta``.
    n_batch : int
        Number of independent rows (sub-environments).
    dt : float
        Step, s (the env's control period).
    law : str
        One of ``LAW_NAMES``: ``"rpem"`` (default; sensitivity regressor, Gauss-Newton),
        ``"rls"``, ``"normalized_gradient"`` or ``"gradient"`` (the seed's eq. 18).
    input_source : str
        Where the basis input comes from: ``"applied"`` (the action applied to the plant, passed
        to :meth:`step` as ``u``), ``"model"`` (``v = -K (y - x_d - tau) (+ tau)``, eq. 27/48),
        ``"reference"`` (``x_d + tau``, eq. 31) or ``"none"`` (``tau``, eq. 38).
    tau_site : str
        ``"measurement"`` (cases A-D: ``x_tau = z + tau``, ``x_hat = y - tau``, tau has 4 entries)
        or ``"input"`` (case E: tau, 2 entries in deg, is part of the control input).
    K : array of shape (2, 4)
        Control gain of the ``"model"`` input, deg/rad.
    noise_cov : float or array of shape (4,) or (4, 4)
        Measurement covariance R; the weighting of the least-squares laws (and of ``theta_std``).
    theta0 : array of shape (p,)
        Initial parameter estimate (default zeros: nothing known).
    lam : float
        Filter gain lambda of eq. (14), 1/s (regressor ``"filter"`` only).
    gamma : float or array of shape (p,)
        Gain Gamma of the gradient laws (diagonal).
    nu : float
        Normalisation of ``"normalized_gradient"`` (``1 + nu ||h||^2``).
    p0 : float
        Initial covariance ``P0 = p0 I`` of the least-squares laws (units of Theta squared).
    forgetting, forgetting_final, forgetting_time : float
        Forgetting factor at t = 0, its final value and the time constant (s) of
        ``lambda_f(t) = final + (initial - final) e^{-t / time}``.
    injection, injection_final, injection_time : float
        Schedule ``ell(t) = final + (initial - final) e^{-t / time}``. For the filter-regressor
        laws it is the output-injection rate (1/s) of step 5. For ``"rpem"`` it is the intensity
        of the process noise assumed on ``y`` (rad^2/s per unit of ``process_noise_shape``): the
        injection gain then comes from the Riccati recursion of the joint (y, Theta) covariance
        and decays to zero with it (pure output error, the efficient estimator) once the model
        is identified.
    theta_bound : float or array of shape (p,)
        Projection box ``|Theta_i - theta0_i| <= theta_bound_i``.
    trace_max : float
        Covariance bound ``trace(P) <= trace_max``.
    y_max : float
        A model state beyond this (any entry) triggers the guard.
    reset_times : sequence of float
        Times (s since reset) at which the covariance is re-set to ``p_reset I`` (covariance
        resetting: discards the information gathered while Theta_hat was far off).
    p_reset : float
        Covariance after a reset (default ``p0``).
    process_noise_shape : float or array of shape (4,)
        ``"rpem"``: per-state weights of the process noise ``ell(t) dt diag(shape)``.
    record : bool
        Keep the episode's measurements and applied inputs (since the last :meth:`reset`) for
        :meth:`refine` (case-E setting: physical basis, ``input_source="applied"``).

    Attributes
    ----------
    x_hat : array (n_batch, 4)
        Denoised state, eq. (25).
    y : array (n_batch, 4)
        Estimated-model output.
    theta_hat : array (n_batch, p)
    theta_std : array (n_batch, p)
        Standard errors ``sqrt(diag(P))`` (least-squares laws) or ``sqrt(diag(F^-1))`` from the
        accumulated information of the filtered regressor (gradient laws; not calibrated;
        refreshed every 0.5 s of simulated time, a pseudo-inverse costs ~0.1 ms).
    error : array (n_batch, 4)
        Output error e of eq. (10) before the update of the last step.
    n_guard : array (n_batch,) of int
        How many times the non-finite/overflow guard fired in each row.

    Raises
    ------
    ValueError
        On an unknown ``law``, ``input_source`` or ``tau_site``, or a gain out of range.
    """

    def __init__(
        self,
        basis: object,
        *,
        n_batch: int = 1,
        dt: float = 0.01,
        law: str = "rpem",
        input_source: str = "applied",
        tau_site: str = "input",
        K: npt.ArrayLike = K_SEED,
        noise_cov: npt.ArrayLike = 0.1,
        theta0: npt.ArrayLike | None = None,
        lam: float = 500.0,
        gamma: npt.ArrayLike = 500.0,
        nu: float = 0.0,
        p0: float = 100.0,
        forgetting: float = 0.995,
        forgetting_final: float = 1.0,
        forgetting_time: float = 20.0,
        injection: float = 5.0,
        injection_final: float = 0.5,
        injection_time: float = 10.0,
        theta_bound: npt.ArrayLike = 1000.0,
        trace_max: float = 1e6,
        y_max: float = 100.0,
        reset_times: npt.ArrayLike = (),
        p_reset: float | None = None,
        process_noise_shape: npt.ArrayLike = 1.0,
        record: bool = False,
    ) -> None:
        if law not in LAW_NAMES:
            raise ValueError(f"`law` must be one of {list(LAW_NAMES)}, got {law!r}")
        if input_source not in INPUT_SOURCES:
            raise ValueError(f"`input_source` must be one of {list(INPUT_SOURCES)}, got {input_source!r}")
        if tau_site not in TAU_SITES:
            raise ValueError(f"`tau_site` must be one of {list(TAU_SITES)}, got {tau_site!r}")
        if isinstance(n_batch, bool) or not isinstance(n_batch, (int, np.integer)) or n_batch < 1:
            raise ValueError(f"`n_batch` must be a positive integer, got {n_batch!r}")
        if getattr(basis, "name", None) not in _BASIS_CODE:
            raise ValueError(f"`basis` must come from estimators.bases.get_basis (one of {list(_BASIS_CODE)}), got {basis!r}")
        self.basis = basis
        self._bcode = _BASIS_CODE[basis.name]
        self.n_batch = int(n_batch)
        self.n_params = p = int(basis.n_params)
        self.law, self.input_source, self.tau_site = law, input_source, tau_site
        self.dt = _positive("dt", dt)
        self.K = np.ascontiguousarray(K, dtype=np.float64)
        if self.K.shape != (2, N_STATE):
            raise ValueError(f"`K` must have shape (2, 4), got {self.K.shape}")
        m_needed = _input_width(input_source)
        if basis.input_dim != m_needed:
            raise ValueError(
                f"`input_source`={input_source!r} gives a {m_needed}-entry input but the basis "
                f"{basis.name!r} takes input_dim={basis.input_dim}"
            )
        if input_source in ("reference", "none") and tau_site != "measurement":
            raise ValueError(f"`input_source`={input_source!r} needs `tau_site`='measurement', got {tau_site!r}")
        try:
            r = noise_covariance(noise_cov, definite=True)  # the least-squares laws weight by R^-1
        except ValueError:
            raise ValueError(f"`noise_cov` must be a positive scalar, (4,) or SPD (4, 4), got {noise_cov!r}") from None
        self.noise_cov = np.ascontiguousarray((r + r.T) / 2)
        self._winv = np.ascontiguousarray(np.linalg.inv(self.noise_cov))
        self.theta0 = np.zeros(p) if theta0 is None else _vector("theta0", theta0, p).copy()
        bound = _vector("theta_bound", theta_bound, p)
        if np.any(bound <= 0):
            raise ValueError(f"`theta_bound` must be > 0, got {theta_bound!r}")
        self._lo = np.ascontiguousarray(self.theta0 - bound)
        self._hi = np.ascontiguousarray(self.theta0 + bound)
        self.gamma = _vector("gamma", gamma, p)
        if np.any(self.gamma < 0):
            raise ValueError(f"`gamma` must be >= 0, got {gamma!r}")
        self.p0 = _positive("p0", p0)
        for name, val in (("forgetting", forgetting), ("forgetting_final", forgetting_final)):
            if not 0.0 < float(val) <= 1.0:
                raise ValueError(f"`{name}` must be in (0, 1], got {val!r}")
        self.forgetting = float(forgetting)
        reg_mode, law_code = _LAW_CODE[law]
        icfg = np.array(
            [INPUT_SOURCES.index(input_source), reg_mode, law_code, 1 if law_code == 0 else 0, 1], dtype=np.int64
        )
        cfg = np.zeros(_QSHAPE + 4)
        cfg[_DT], cfg[_LAM] = self.dt, _positive("lam", lam)
        cfg[_NU] = _positive("nu", nu, allow_zero=True)
        cfg[_F_FINAL] = float(forgetting_final)
        cfg[_F_RATE] = math.exp(-self.dt / _positive("forgetting_time", forgetting_time))
        cfg[_INJ0] = _positive("injection", injection, allow_zero=True)
        cfg[_INJ1] = _positive("injection_final", injection_final, allow_zero=True)
        cfg[_INJ_T] = _positive("injection_time", injection_time)
        cfg[_TRACE_MAX] = _positive("trace_max", trace_max)
        cfg[_P_FLOOR] = 0.0
        cfg[_Y_MAX] = _positive("y_max", y_max)
        cfg[_FD] = 1e-6
        cfg[_P_RESET] = self.p0 if p_reset is None else _positive("p_reset", p_reset)
        shape = _vector("process_noise_shape", process_noise_shape, N_STATE)
        if np.any(shape < 0):
            raise ValueError(f"`process_noise_shape` must be >= 0, got {process_noise_shape!r}")
        cfg[_QSHAPE : _QSHAPE + 4] = shape
        self.reset_times = np.ascontiguousarray(np.atleast_1d(np.asarray(reset_times, dtype=np.float64)))
        if self.reset_times.ndim != 1 or not np.all(np.isfinite(self.reset_times)) or np.any(self.reset_times <= 0):
            raise ValueError(f"`reset_times` must be a 1-D sequence of positive times (s), got {reset_times!r}")
        n = self.n_batch
        self._q = p + 4 if law == "rpem" else p  # size of the covariance
        # One float and one int buffer hold every array of the kernel (as views): a compiled call
        # costs ~0.1 us per array argument, and the kernel had 30.
        scratch = _scratch_size(p, self._q, _input_width(input_source), self._bcode)
        blocks = _memory_blocks(n, p, self._q, self.reset_times.shape[0], scratch)
        offsets = np.cumsum([0] + [math.prod(shape) for _, shape in blocks])
        self._fmem = np.zeros(int(offsets[-1]))
        self._imem = np.zeros(_I_OFFSETS + len(blocks) + 1 + n, dtype=np.int64)
        self._imem[_I_OFFSETS : _I_OFFSETS + len(blocks) + 1] = offsets
        self._imem[_I_BCODE], self._imem[_I_TAU_IN] = self._bcode, 1 if tau_site == "input" else 0
        self._imem[_I_N], self._imem[_I_P], self._imem[_I_Q] = n, p, self._q
        self._imem[_I_R], self._imem[_I_M] = self.reset_times.shape[0], _input_width(input_source)
        views = {
            name: self._fmem[offsets[i] : offsets[i + 1]].reshape(shape) for i, (name, shape) in enumerate(blocks)
        }
        views["cfg"][:], views["g_sign"][:] = cfg, float(basis.g_sign)
        for name in ("gamma", "noise_cov", "K", "reset_times"):
            views[name][:] = getattr(self, name)
            setattr(self, name, views[name])
        for name in ("cfg", "winv", "lo", "hi", "y", "theta", "h", "P", "free", "l", "t", "lam_f", "e", "phi", "xd", "taum", "taui", "taum_next", "u0", "taui_k"):  # fmt: skip
            if name in ("winv", "lo", "hi"):
                views[name][:] = getattr(self, "_" + name)
            setattr(self, "_" + name, views[name])
        self._icfg = self._imem[: _I_BCODE]
        self._icfg[:] = icfg
        self.n_guard = self._imem[_I_OFFSETS + len(blocks) + 1 :]
        self._theta[:] = self.theta0
        self._lam_f[:] = self.forgetting
        self.record = bool(record)
        if self.record and (basis.name != "physical" or input_source != "applied"):
            raise ValueError(
                f"`record` needs the physical basis and input_source='applied' (case E), got {basis.name!r} / {input_source!r}"
            )
        self._rec_z = np.zeros((1024 if self.record else 0, n, N_STATE))
        self._rec_u = np.zeros((1024 if self.record else 0, n, 2))
        self._rec_n = 0  # number of recorded measurements (inputs: one fewer)
        self._rec_theta: list[tuple[int, Array]] = []  # (measurements so far, theta_hat) every _SNAPSHOT_STEPS
        self._std_cache: Array | None = None
        self._std_time = np.zeros(n)
        off = self._q - p  # 4 for "rpem" (the state block first), else 0
        self._theta_diag = (off + np.arange(p)) * (self._q + 1)  # flat indices of diag(P_Theta)
        self._applied = input_source == "applied"
        self._tau_in = tau_site == "input"
        self.reset_theta()

    # ------------------------------------------------------------------ state
    def reset_theta(self, theta0: npt.ArrayLike | None = None) -> None:
        """Re-start the parameter estimate (and its covariance / information) at ``theta0``.

        Parameters
        ----------
        theta0 : array of shape (p,) or (n_batch, p), optional
            Default: the constructor's ``theta0``.
        """
        th = self.theta0 if theta0 is None else np.asarray(theta0, dtype=np.float64)
        try:
            self._theta[:] = np.broadcast_to(th, self._theta.shape)
        except ValueError:
            raise ValueError(f"`theta0` must have shape ({self.n_params},) or {self._theta.shape}, got {th.shape}") from None
        self._std_cache = None
        self._P[:] = 0.0
        if self._icfg[2] == 1:
            self._P[:] = self.p0 * np.eye(self.n_params)
        elif self._icfg[2] == 2:
            self._P[:] = np.diag(np.r_[np.diag(self.noise_cov), np.full(self.n_params, self.p0)])
        self._lam_f[:] = self.forgetting
        self.n_guard[:] = 0

    def _batch(self, name: str, value: npt.ArrayLike, width: int) -> Array:
        if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (self.n_batch, width):
            return value  # fast path: already a float64 batch of the right shape
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim == 1 and self.n_batch == 1:
            arr = arr[None, :]
        if arr.shape != (self.n_batch, width):
            raise ValueError(f"`{name}` must have shape ({self.n_batch}, {width}), got {arr.shape}")
        return arr

    def reset(
        self,
        z0: npt.ArrayLike,
        *,
        x_d: npt.ArrayLike | None = None,
        tau: npt.ArrayLike | None = None,
        reset_theta: bool = False,
        theta0: npt.ArrayLike | None = None,
    ) -> None:
        """Start a new episode: the model at the (excited) first measurement, filters at zero.

        ``Theta_hat`` and its covariance persist unless ``reset_theta`` is True.

        Parameters
        ----------
        z0 : array of shape (n_batch, 4)
            First measurement.
        x_d : array of shape (n_batch, 4), optional
            Reference at t = 0 (default zeros).
        tau : array of shape (n_batch, 4) or (n_batch, 2), optional
            Excitation at t = 0 (its width set by ``tau_site``; default zeros).
        reset_theta : bool
            Re-start ``Theta_hat`` at ``theta0`` too.
        theta0 : array of shape (p,), optional
            With ``reset_theta``: the new initial estimate.
        """
        z0 = self._batch("z0", z0, N_STATE)
        self._xd[:] = 0.0 if x_d is None else self._batch("x_d", x_d, N_STATE)
        self._set_tau(tau)
        self._taum[:] = self._taum_next
        if reset_theta:
            self.reset_theta(theta0)
        self._y[:] = z0 + self._taum
        if self._icfg[2] == 2:  # the model state starts at the measurement, uncorrelated with Theta
            self._P[:, :N_STATE, :] = 0.0
            self._P[:, :, :N_STATE] = 0.0
            self._P[:, :N_STATE, :N_STATE] = self.noise_cov
        self._free[:] = self._y
        self._h[:] = 0.0
        self._l[:] = 0.0
        self._t[:] = 0.0
        if self.record:
            self._rec_n = 0
            self._rec_theta = []
            self._append(z0, None)
        self._std_cache = None
        self._e[:] = 0.0

    def _set_tau(self, tau: npt.ArrayLike | None) -> None:
        if self.tau_site == "measurement":
            self._taum_next[:] = 0.0 if tau is None else self._batch("tau", tau, N_STATE)
        else:
            self._taui[:] = 0.0 if tau is None else self._batch("tau", tau, 2)

    def step(
        self,
        z_next: npt.ArrayLike,
        *,
        u: npt.ArrayLike | None = None,
        x_d: npt.ArrayLike | None = None,
        tau: npt.ArrayLike | None = None,
        adapt: bool = True,
    ) -> None:
        """Advance the estimator over one step ``t_k -> t_k + dt``.

        Parameters
        ----------
        z_next : array of shape (n_batch, 4)
            Measurement at ``t_{k+1}``.
        u : array of shape (n_batch, 2), optional
            Input applied over the step (deg); required for ``input_source="applied"``.
        x_d : array of shape (n_batch, 4), optional
            Reference at ``t_{k+1}`` (kept for the next step; default: unchanged).
        tau : array of shape (n_batch, 4) or (n_batch, 2), optional
            Excitation at ``t_{k+1}`` (default: unchanged).
        adapt : bool
            False freezes ``Theta_hat`` and its covariance (the model and ``x_hat`` still run).

        Raises
        ------
        ValueError
            If an array has the wrong shape, or ``u`` is missing for the "applied" source.
        """
        z_next = self._batch("z_next", z_next, N_STATE)
        if self._applied:
            if u is None:
                raise ValueError("`u` (the applied input) is required with input_source='applied'")
            u = self._batch("u", u, 2)
        else:
            u = self._u0
        if tau is None:
            tau = self._taui if self._tau_in else self._taum_next  # unchanged
        else:
            tau = self._batch("tau", tau, 2 if self._tau_in else N_STATE)
        x_d = self._xd if x_d is None else self._batch("x_d", x_d, N_STATE)
        self._icfg[4] = 1 if adapt else 0
        _cloe_step_packed(self._imem, self._fmem, z_next, u, x_d, tau)
        if self.record:
            self._append(z_next, u)

    def _append(self, z: Array, u: Array | None) -> None:
        if self._rec_n >= self._rec_z.shape[0]:
            self._rec_z = np.concatenate([self._rec_z, np.zeros_like(self._rec_z)])
            self._rec_u = np.concatenate([self._rec_u, np.zeros_like(self._rec_u)])
        self._rec_z[self._rec_n] = z
        if u is not None:
            self._rec_u[self._rec_n - 1] = u
        self._rec_n += 1
        if self._rec_n % _SNAPSHOT_STEPS == 0:  # the recursive estimate along the flight: refine()'s fallback starts
            self._rec_theta.append((self._rec_n, self._theta.copy()))

    def recorded(self) -> tuple[Array, Array]:
        """The episode recorded since the last :meth:`reset` (``record=True``), as copies.

        Returns
        -------
        z : array of shape (T + 1, n_batch, 4)
            The measurements ``z_0 .. z_T``.
        u : array of shape (T, n_batch, 2)
            The input applied over each step, deg.

        Raises
        ------
        ValueError
            If the estimator was built without ``record=True``.
        """
        if not self.record:
            raise ValueError("`recorded` needs an estimator built with record=True")
        n = self._rec_n
        return self._rec_z[:n].copy(), self._rec_u[: max(n - 1, 0)].copy()

    def _earlier_estimates(self, row: int, n_z: int) -> list[Array]:
        """``theta_hat`` of ``row`` as recorded nearest to 1/2 and 1/4 of ``n_z`` measurements (none if not yet)."""
        out = []
        for frac in (0.5, 0.25):
            snaps = [th for n, th in self._rec_theta if n <= frac * n_z]
            if snaps and not any(np.array_equal(snaps[-1][row], o) for o in out):
                out.append(snaps[-1][row].copy())
        return out

    def refine(
        self,
        *,
        iters: int = 20,
        schedules: tuple[tuple[float, ...], ...] = (
            (1.0,),
            (0.1, 0.2, 0.4, 0.7, 1.0),
            (0.3, 0.6, 1.0),
            (0.02, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0),
        ),
        chi2_sigmas: float = 3.0,
        prior_std: float = REFINE_PRIOR_STD,
    ) -> Array:
        """Replace ``theta_hat`` by the output-error (ML) estimate of the recorded episode.

        Levenberg-Marquardt on the episode since the last :meth:`reset`
        (:func:`estimators.laws.refine_output_error`), warm-started at the current recursive
        estimate and at the first measurement; the initial state is estimated too. The
        fit keeps a weak prior ``N(theta0, prior_std^2 I)``: the directions the flight determines
        are (to within a negligible shrinkage) the ML estimate, the others stay bounded instead of
        wandering. The parameter covariance becomes the inverse of the Fisher information plus
        the prior precision (the CRB of the determined directions); the model state keeps the
        filter's estimate, with its covariance re-opened to R so that it re-converges under the
        refined model.
        Costs 4-9 s per row for 100 s of data (BENCHMARKS.md §3: median 6.6 s over 20 flights).

        Parameters
        ----------
        iters : int
            Maximum number of accepted Gauss-Newton steps per window.
        schedules : tuple of tuples of float
            Window schedules, each a sequence of fractions of the episode fitted one after the
            other, each warm-started by the previous (an unstable start cannot run away on a
            short window); every schedule starts from the recursive estimate. The cost has local
            minima, and a chi-square-consistent one can still be far from the ML estimate (a
            likelihood ratio of e^250 on one seed of BENCHMARKS.md §3b): all schedules run and the
            lowest cost wins. If none of them gives a chi-square-consistent fit (the recursive
            estimate's simulation can diverge), they run again from the recursive estimate at
            half and at a quarter of the episode (earlier points of the filter's own path, before
            it drifted into that basin), then from the prior mean ``theta0``, until one does.
        chi2_sigmas : float
            The refined estimate is kept only if its cost (a chi-square variable with
            ``4 n - 26`` degrees of freedom for a correct model) is within this many standard
            deviations of its mean; otherwise the row keeps its recursive estimate (and the
            returned cost shows why).
        prior_std : float
            Standard deviation of the weak prior, in parameter units (30: wider than any
            physical parameter of the model, ``|A_p_beta| = 30.6``).

        Returns
        -------
        array of shape (n_batch,)
            The final weighted least-squares cost of each row.

        Raises
        ------
        ValueError
            If the estimator was built without ``record=True``, its law keeps no covariance, or
            fewer than 2 measurements were recorded.
        """
        if not self.record:
            raise ValueError("`refine` needs an estimator built with record=True")
        if self._icfg[2] == 0:
            raise ValueError(f"`refine` needs a least-squares law ('rpem' or 'rls'), got law={self.law!r}")
        n_z = self._rec_n
        if n_z < 2:
            raise ValueError(f"`refine` needs at least 2 recorded measurements, got {n_z}")
        costs = np.empty(self.n_batch)
        off = self._q - self.n_params
        for i in range(self.n_batch):
            z = self._rec_z[:n_z, i]
            u = self._rec_u[: n_z - 1, i]
            dof = N_STATE * n_z - 26  # chi-square degrees of freedom of a correct fit
            cost, theta, x0, cov = np.inf, self._theta[i].copy(), z[0].copy(), np.full((26, 26), np.nan)
            limit = dof + chi2_sigmas * np.sqrt(2.0 * dof)
            # Start at the recursive estimate; if no fit from there is consistent (its simulation,
            # without the filter's correction, can diverge), start again at the recursive
            # estimate earlier in the flight, then at the prior mean.
            for start in (self._theta[i].copy(), *self._earlier_estimates(i, n_z), self.theta0):
                if cost <= limit:
                    break
                for schedule in schedules:
                    th_s, x0_s, cov_s, cost_s = start.copy(), z[0].copy(), cov, np.inf
                    for frac in schedule:  # growing windows
                        n_w = max(2, int(round(frac * (n_z - 1)))) + 1
                        th_s, x0_s, cov_s, cost_s = refine_output_error(
                            z[:n_w], u[: n_w - 1], th_s, x0_s, dt=self.dt, noise_cov=self.noise_cov,
                            g_sign=self.basis.g_sign, iters=iters, prior_precision=1.0 / prior_std**2,
                            prior_mean=self.theta0,
                        )  # fmt: skip
                        if not np.isfinite(cost_s):
                            break
                    if np.isfinite(cost_s) and n_w == n_z and cost_s < cost:
                        cost, theta, x0, cov = cost_s, th_s, x0_s, cov_s
            # keep only a fit consistent with white noise of covariance R
            xs = np.empty((n_z, N_STATE))
            ok = bool(np.isfinite(cost) and np.all(np.isfinite(cov)) and cost <= limit)
            ok = ok and _simulate_ok(x0, u, self.dt, theta, self.basis.g_sign, xs)
            costs[i] = cost
            if not ok:
                continue
            self._theta[i] = np.clip(theta, self._lo, self._hi)
            self._P[i, off:, :] = 0.0
            self._P[i, :, off:] = 0.0
            self._P[i, off:, off:] = cov[: self.n_params, : self.n_params]
            if off:  # the filter's own state estimate is kept; its covariance re-opened to R
                self._P[i, :off, :off] = self.noise_cov
        return costs

    # ------------------------------------------------------------------ outputs
    @property
    def y(self) -> Array:
        """Estimated-model output ``y`` (n_batch, 4), a copy."""
        return self._y.copy()

    @property
    def x_hat(self) -> Array:
        """Denoised state ``x_hat = y - tau`` (n_batch, 4), eq. (25)."""
        return self._y - self._taum  # (25)

    @property
    def theta_hat(self) -> Array:
        """Parameter estimate (n_batch, p), a copy."""
        return self._theta.copy()

    @property
    def error(self) -> Array:
        """Output error e of eq. (10) of the last step, before its update (n_batch, 4)."""
        return self._e.copy()

    @property
    def time(self) -> Array:
        """Time since the last reset, s (n_batch,)."""
        return self._t.copy()

    @property
    def covariance(self) -> Array:
        """``P`` (least-squares laws) or the information matrix (gradient laws), (n_batch, p, p)."""
        return self._P.copy()

    @property
    def regressor(self) -> Array:
        """The basis regressor ``Phi(y_k, s_k)`` of the last step, (n_batch, p, 4) (for eq. 49), a copy."""
        return self._phi.copy()

    def learned_state(self) -> dict[str, Array]:
        """What persists across episodes: ``theta_hat``, the covariance and the guard counts.

        Returns
        -------
        dict of str to array
            ``{"theta_hat": (n_batch, p), "covariance": (n_batch, q, q), "n_guard": (n_batch,)}``.
        """
        return {"theta_hat": self._theta.copy(), "covariance": self._P.copy(), "n_guard": self.n_guard.copy()}

    def load_learned_state(self, state: dict[str, npt.ArrayLike]) -> None:
        """Restore a :meth:`learned_state` dictionary: ``theta_hat``, its covariance, the guard counts.

        With ``"rpem"`` the covariance's model-state block and its cross-covariance are not
        restored: they describe the saved flight's state, not the parameters; the current
        episode's state block is kept, uncorrelated with the loaded parameters (as after
        :meth:`reset`).

        Raises
        ------
        ValueError
            If a key is missing, or an array has another shape or non-finite entries.
        """
        for key, target in (("theta_hat", self._theta), ("covariance", self._P), ("n_guard", self.n_guard)):
            if key not in state:
                raise ValueError(f"`state` must hold {key!r}, got keys {sorted(state)}")
            arr = np.asarray(state[key])
            if arr.shape != target.shape or not np.all(np.isfinite(arr)):
                raise ValueError(f"`state[{key!r}]` must be finite with shape {target.shape}, got {arr.shape}")
        self._theta[:] = np.asarray(state["theta_hat"])
        self.n_guard[:] = np.asarray(state["n_guard"])
        cov = np.asarray(state["covariance"])
        off = self._q - self.n_params  # 4 for "rpem": the model state's block belongs to this episode
        self._P[:, off:, off:] = cov[:, off:, off:]
        if off:  # the parameters' covariance is learned; the state block stays, uncorrelated with them
            self._P[:, :off, off:] = 0.0
            self._P[:, off:, :off] = 0.0
        self._std_cache = None

    @property
    def theta_std(self) -> Array:
        """Standard errors of ``theta_hat`` (n_batch, p); finite (capped at 1e6)."""
        if self._icfg[2] >= 1:  # least squares: sqrt(diag(P)) of the parameter block
            var = self._P.reshape(self.n_batch, -1)[:, self._theta_diag]
        else:  # gradient laws: from the information matrix, refreshed every 0.5 s (a pseudo-inverse)
            if self._std_cache is None or np.any(np.abs(self._t - self._std_time) >= 0.5):
                info = self._P + 1e-12 * np.eye(self.n_params)
                self._std_cache = np.diagonal(np.linalg.pinv(info, hermitian=True), axis1=1, axis2=2).copy()
                self._std_time = self._t.copy()
            var = self._std_cache
        return np.minimum(np.sqrt(np.maximum(var, 0.0)), 1e6)
