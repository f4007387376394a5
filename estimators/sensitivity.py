"""Exact sensitivity of the F-16 RK4 step, one numba kernel for the CRB and the joint EKF.

Contents
--------
- :func:`rk4_step_sensitivity` -- one RK4 step ``x_{k+1} = F_RK4(x_k, u, Theta)`` of the model of
  :mod:`f16_env.dynamics` (bit-identical to ``rk4_step``) together with the propagated
  sensitivity ``S <- d x_{k+1} / d z`` from ``S = d x_k / d z``, for one row.
- :func:`jacobian_and_forcing` -- ``J = df/dx`` and the forcing columns ``df/du`` and
  ``Phi(x, u)^T`` (``dx/dt = Phi^T Theta``, case E, seed eq. (48)) at one point.
- :func:`sensitivity_work` -- the work arrays of :func:`rk4_step_sensitivity`.

``z`` is any vector the step depends on: through ``x_k`` (the columns of ``S``), and directly
through the input ``u`` (the two columns ``u_col, u_col + 1`` of ``z`` are ``u``) and the
parameters (the 22 columns from ``th_col`` are ``Theta``, Table II order). Its users:

- :mod:`estimators.crb`: ``z = [Theta, x_0]``, ``S`` carried along a trajectory (output
  sensitivities ``d x_k / d Theta`` of the Cramer-Rao bound), ``th_col = 0``, no ``u`` column;
- :mod:`estimators.ekf_models`: ``z = [x_k, u, Theta]``, ``S = [I | 0 | 0]`` at each step (the
  transition Jacobian of the EKF), ``u_col = 4``, ``th_col = 6``.

The sensitivity is the derivative of the RK4 map itself, differentiated stage by stage with ``u``
held (internal = external differentiation for Runge-Kutta methods [1]_): stage ``s`` evaluates
``k_s = f(x_s)`` and ``dk_s = J(x_s) S_s + [df/du | Phi^T]`` at ``x_s = x + c_s dt k_{s-1}``,
``S_s = S + c_s dt dk_{s-1}`` (``c = 0, 1/2, 1/2, 1``), and ``S_{k+1} = S + dt/6 (dk_1 + 2 dk_2 +
2 dk_3 + dk_4)``, so it matches finite differences of ``f16_env.dynamics.rk4_step`` to rounding
(``tests/test_sensitivity.py``). It is not an RK4 integration of the continuous sensitivity
equation ``dS/dt = J S + Phi^T``; the two agree to O(dt^4).

References
----------
.. [1] E. Hairer, S. P. Norsett, G. Wanner, "Solving Ordinary Differential Equations I",
       2nd ed., Springer 1993, §II.6 (the variational equation and internal differentiation).
.. [2] A. Perrusquia and W. Guo, "Physics informed trajectory inference of a class of nonlinear
       systems using a closed-loop output error technique", IEEE T-SMC: Systems 53(12), 2023,
       §VI (model), eq. (48) (case E).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from f16_env.dynamics import _derivative_row, _jacobian_row
from f16_env.model import GAMMA_WIDTH_RAD, N_INPUT, N_STATE, N_THETA

__all__ = ["rk4_step_sensitivity", "jacobian_and_forcing", "sensitivity_work"]

_GAMMA_SCALE = 1.0 / (2.0 * GAMMA_WIDTH_RAD**2)  # 1/rad^2
_RK4_NODES = (0.5, 0.5, 1.0)  # c_2, c_3, c_4
_RK4_WEIGHTS = (1.0, 2.0, 2.0, 1.0)  # times dt / 6


@numba.njit(cache=True, inline="always")
def jacobian_and_forcing(x, u, th, g_sign, u_col, th_col, J, E):
    """``J = df/dx`` and the forcing ``E = d f / d z`` at fixed ``x`` (seed eq. (48), case E).

    Parameters
    ----------
    x : ndarray (4,)
        State ``[beta, phi, p_s, r_s]``, rad and rad/s.
    u : ndarray (2,)
        Input ``[delta_a, delta_r]``, deg.
    th : ndarray (22,)
        Parameters, Table II order.
    g_sign : float
        Sign of ``g(x) u`` (see :mod:`f16_env.model`).
    u_col : int
        First of the two columns of ``E`` that receive ``df/du``; ``-1`` (or a block that does not
        fit in ``E``) for none.
    th_col : int
        First of the 22 columns of ``E`` that receive ``Phi(x, u)^T`` (``dx/dt = Phi^T Theta``);
        ``-1`` (or a block that does not fit in ``E``) for none.
    J : ndarray (4, 4)
        Receives ``df/dx``.
    E : ndarray (4, w)
        Receives the forcing columns, zero elsewhere.
    """
    beta, phi, p, r = x[0], x[1], x[2], x[3]
    da, dr = u[0], u[1]
    gamma = math.exp(-beta * beta * _GAMMA_SCALE)
    cs = math.cos(0.1 * p - 1.5) * math.sin(0.1 * r)
    _jacobian_row(x, u, th, g_sign, J)  # the model's own Jacobian (f16_env.dynamics)
    E[:, :] = 0.0
    w = E.shape[1]
    o = u_col
    if o >= 0 and o + N_INPUT <= w:  # d f / d u
        E[2, o] = th[12] + g_sign * th[20] * gamma
        E[2, o + 1] = th[13]
        E[3, o] = th[14]
        E[3, o + 1] = th[15] + g_sign * th[21] * gamma
    o = th_col
    if o >= 0 and o + N_THETA <= w:  # Phi(x, u)^T, Table II order  # (48)
        E[0, o + 0], E[0, o + 1], E[0, o + 2], E[0, o + 3] = beta, phi, p, r
        E[1, o + 4], E[1, o + 5] = p, r
        E[2, o + 6], E[2, o + 7], E[2, o + 8] = beta, p, r
        E[3, o + 9], E[3, o + 10], E[3, o + 11] = beta, p, r
        E[2, o + 12], E[2, o + 13], E[3, o + 14], E[3, o + 15] = da, dr, da, dr
        E[2, o + 16], E[2, o + 17], E[3, o + 18], E[3, o + 19] = gamma, cs, gamma, cs
        E[2, o + 20], E[3, o + 21] = g_sign * gamma * da, g_sign * gamma * dr


@numba.njit(cache=True)
def sensitivity_work(width):
    """Work arrays of :func:`rk4_step_sensitivity` for sensitivities of ``width`` columns.

    Parameters
    ----------
    width : int
        Number of columns of ``S`` (at least the ``ncol`` later passed, and wide enough for the
        forcing blocks wanted).

    Returns
    -------
    tuple of ndarray
        ``(k, xs, J, dk, Ss, acc)`` of shapes (4, 4), (4,), (4, 4), (4, width), (4, width),
        (4, width).
    """
    return (
        np.empty((4, N_STATE)),
        np.empty(N_STATE),
        np.empty((N_STATE, N_STATE)),
        np.empty((N_STATE, width)),
        np.empty((N_STATE, width)),
        np.empty((N_STATE, width)),
    )


@numba.njit(cache=True)
def rk4_step_sensitivity(x, u, th, dt, g_sign, S, ncol, u_col, th_col, x_out, work):
    """One RK4 step of the F-16 model and of its sensitivity ``S = d x / d z``, one row.

    Parameters
    ----------
    x : ndarray (4,)
        State ``x_k`` at the start of the step, rad and rad/s.
    u : ndarray (2,)
        Input held over the step, deg.
    th : ndarray (22,)
        Parameters, Table II order.
    dt : float
        Step, s.
    g_sign : float
        Sign of ``g(x) u``.
    S : ndarray (4, w)
        On entry ``d x_k / d z``, on return ``d x_{k+1} / d z`` (first ``ncol`` columns; updated
        in place).
    ncol : int
        Number of columns of ``S`` propagated (``<= w``).
    u_col, th_col : int
        Columns of ``z`` holding ``u`` (two) and ``Theta`` (22), ``-1`` for none; see
        :func:`jacobian_and_forcing` (the forcing blocks must lie within the work arrays' width).
    x_out : ndarray (4,)
        Receives ``x_{k+1}``, equal to ``f16_env.dynamics.rk4_step`` bit for bit.
    work : tuple
        :func:`sensitivity_work` of width ``>= w``.
    """
    k, xs, J, dk, Ss, acc = work
    for j in range(N_STATE):
        xs[j] = x[j]
        for c in range(ncol):
            Ss[j, c] = S[j, c]
    for s in range(4):
        _derivative_row(xs, u, th, g_sign, k[s])  # k_s = f(x_s)
        jacobian_and_forcing(xs, u, th, g_sign, u_col, th_col, J, dk)
        for a in range(N_STATE):
            for c in range(ncol):
                v = dk[a, c]
                for b in range(N_STATE):
                    v += J[a, b] * Ss[b, c]
                dk[a, c] = v  # dk_s = J(x_s) S_s + [df/du | Phi^T]
        w = _RK4_WEIGHTS[s]
        for a in range(N_STATE):
            for c in range(ncol):
                acc[a, c] = dk[a, c] if s == 0 else acc[a, c] + w * dk[a, c]
        if s < 3:
            h = _RK4_NODES[s] * dt
            for j in range(N_STATE):
                xs[j] = x[j] + h * k[s, j]
                for c in range(ncol):
                    Ss[j, c] = S[j, c] + h * dk[j, c]
    for j in range(N_STATE):
        x_out[j] = x[j] + dt / 6.0 * (k[0, j] + 2.0 * k[1, j] + 2.0 * k[2, j] + k[3, j])
        for c in range(ncol):
            S[j, c] += dt / 6.0 * acc[j, c]
