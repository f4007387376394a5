"""Batch-first dynamics of the F-16 lateral model: derivative, Jacobian and RK4 step.

Every function takes states of shape ``(n_batch, 4)``, inputs of shape ``(n_batch, 2)`` (deg) and
parameters of shape ``(n_theta_rows, 22)`` where ``n_theta_rows`` is 1 (shared) or ``n_batch``
(one parameter vector per row, e.g. a perturbed aircraft per sub-environment). The kernels are
compiled with numba: a single environment is a batch of one over the same code, and one step
costs about a microsecond instead of the tens a chain of small numpy calls would.

The model (seed §VI, see :mod:`f16_env.model` for the sign of g)::

    d beta/dt = th0 beta + th1 phi + th2 p + th3 r
    d phi/dt  = th4 p + th5 r
    d p/dt    = th6 beta + th7 p + th8 r + th12 da + th13 dr + th16 gamma + th17 c + s_g th20 gamma da
    d r/dt    = th9 beta + th10 p + th11 r + th14 da + th15 dr + th18 gamma + th19 c + s_g th21 gamma dr
"""

from __future__ import annotations

import math

import numba
import numpy as np

from f16_env.model import GAMMA_WIDTH_RAD, N_INPUT, N_STATE, N_THETA

__all__ = ["state_derivative", "state_jacobian", "rk4_step", "rk4_step_into", "as_theta_rows"]

_GAMMA_SCALE = 1.0 / (2.0 * GAMMA_WIDTH_RAD**2)  # 1/rad^2


@numba.njit(cache=True, inline="always")
def _derivative_row(x, u, th, g_sign, out):
    beta, phi, p, r = x[0], x[1], x[2], x[3]
    gamma = math.exp(-beta * beta * _GAMMA_SCALE)
    cs = math.cos(0.1 * p - 1.5) * math.sin(0.1 * r)
    out[0] = th[0] * beta + th[1] * phi + th[2] * p + th[3] * r
    out[1] = th[4] * p + th[5] * r
    out[2] = (
        th[6] * beta + th[7] * p + th[8] * r + th[12] * u[0] + th[13] * u[1]
        + th[16] * gamma + th[17] * cs + g_sign * th[20] * gamma * u[0]
    )
    out[3] = (
        th[9] * beta + th[10] * p + th[11] * r + th[14] * u[0] + th[15] * u[1]
        + th[18] * gamma + th[19] * cs + g_sign * th[21] * gamma * u[1]
    )


@numba.njit(cache=True)
def _state_derivative(x, u, theta, g_sign, out):
    shared = theta.shape[0] == 1
    for i in range(x.shape[0]):
        _derivative_row(x[i], u[i], theta[0] if shared else theta[i], g_sign, out[i])


@numba.njit(cache=True, inline="always")
def _rk4_row(xi, ui, dt, th, g_sign, out, k1, k2, k3, k4, tmp):
    """One classical RK4 step of one aircraft, input held: ``out = xi + dt/6 (k1 + 2 k2 + 2 k3 + k4)``.

    ``k1 ... k4`` and ``tmp`` are (4,) scratch arrays, passed in so that a loop over rows
    allocates them once.
    """
    _derivative_row(xi, ui, th, g_sign, k1)
    for j in range(N_STATE):
        tmp[j] = xi[j] + 0.5 * dt * k1[j]
    _derivative_row(tmp, ui, th, g_sign, k2)
    for j in range(N_STATE):
        tmp[j] = xi[j] + 0.5 * dt * k2[j]
    _derivative_row(tmp, ui, th, g_sign, k3)
    for j in range(N_STATE):
        tmp[j] = xi[j] + dt * k3[j]
    _derivative_row(tmp, ui, th, g_sign, k4)
    for j in range(N_STATE):
        out[j] = xi[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@numba.njit(cache=True)
def _rk4_step(x, u, dt, theta, g_sign, out):
    shared = theta.shape[0] == 1
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    tmp = np.empty(N_STATE)
    for i in range(x.shape[0]):
        _rk4_row(x[i], u[i], dt, theta[0] if shared else theta[i], g_sign, out[i], k1, k2, k3, k4, tmp)


@numba.njit(cache=True, inline="always")
def _jacobian_row(x, u, th, g_sign, jac):
    """d(dx/dt)/dx of :func:`_derivative_row` at one state ``x`` and input ``u``, into ``jac`` (4, 4)."""
    beta, p, r = x[0], x[2], x[3]
    gamma = math.exp(-beta * beta * _GAMMA_SCALE)
    dgamma = -2.0 * _GAMMA_SCALE * beta * gamma  # d gamma / d beta
    cos_p, sin_p = math.cos(0.1 * p - 1.5), math.sin(0.1 * p - 1.5)
    cos_r, sin_r = math.cos(0.1 * r), math.sin(0.1 * r)
    dcs_dp = -0.1 * sin_p * sin_r
    dcs_dr = 0.1 * cos_p * cos_r
    jac[:, :] = 0.0
    jac[0, 0], jac[0, 1], jac[0, 2], jac[0, 3] = th[0], th[1], th[2], th[3]
    jac[1, 2], jac[1, 3] = th[4], th[5]
    jac[2, 0] = th[6] + (th[16] + g_sign * th[20] * u[0]) * dgamma
    jac[2, 2] = th[7] + th[17] * dcs_dp
    jac[2, 3] = th[8] + th[17] * dcs_dr
    jac[3, 0] = th[9] + (th[18] + g_sign * th[21] * u[1]) * dgamma
    jac[3, 2] = th[10] + th[19] * dcs_dp
    jac[3, 3] = th[11] + th[19] * dcs_dr


@numba.njit(cache=True)
def _state_jacobian(x, u, theta, g_sign, out):
    shared = theta.shape[0] == 1
    for i in range(x.shape[0]):
        _jacobian_row(x[i], u[i], theta[0] if shared else theta[i], g_sign, out[i])


def as_theta_rows(theta: np.ndarray, n_batch: int) -> np.ndarray:
    """Return ``theta`` as a C-contiguous float64 array of shape ``(1, 22)`` or ``(n_batch, 22)``.

    Parameters
    ----------
    theta : array (22,), (1, 22) or (n_batch, 22)
        Parameters, shared or one row per batch entry.
    n_batch : int
        Batch size the rows must match.

    Raises
    ------
    ValueError
        If ``theta`` has another shape or non-finite entries.
    """
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    if theta.ndim == 1:
        theta = theta[None, :]
    if theta.ndim != 2 or theta.shape[1] != N_THETA or theta.shape[0] not in (1, n_batch):
        raise ValueError(f"`theta` must have shape (22,), (1, 22) or ({n_batch}, 22), got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise ValueError("`theta` must be finite")
    return theta


def _batch(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.ascontiguousarray(x, dtype=np.float64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != N_STATE:
        raise ValueError(f"`x` must have shape (n_batch, {N_STATE}), got {x.shape}")
    if u.shape != (x.shape[0], N_INPUT):
        raise ValueError(f"`u` must have shape ({x.shape[0]}, {N_INPUT}), got {u.shape}")
    return x, u


def state_derivative(x: np.ndarray, u: np.ndarray, theta: np.ndarray, g_sign: float) -> np.ndarray:
    """Evaluate ``dx/dt = A x + B u + f(x) + g_sign g(x) u`` (seed §VI).

    Parameters
    ----------
    x : array of shape (n_batch, 4)
        State [beta, phi, p_s, r_s] in rad and rad/s.
    u : array of shape (n_batch, 2)
        Input [delta_a, delta_r] in deg.
    theta : array of shape (22,), (1, 22) or (n_batch, 22)
        Parameters in Table II order (``f16_env.THETA_TRUE`` for the true aircraft).
    g_sign : float
        -1 (default convention) or +1 (the seed read literally).

    Returns
    -------
    array of shape (n_batch, 4)
        The state derivative in rad/s and rad/s^2.

    Examples
    --------
    >>> from f16_env.model import THETA_TRUE
    >>> state_derivative(np.zeros((1, 4)), np.zeros((1, 2)), THETA_TRUE, -1.0).round(3)
    array([[0. , 0. , 0.7, 0.7]])
    """
    x, u = _batch(x, u)
    out = np.empty_like(x)
    _state_derivative(x, u, as_theta_rows(theta, x.shape[0]), float(g_sign), out)
    return out


def state_jacobian(x: np.ndarray, u: np.ndarray, theta: np.ndarray, g_sign: float) -> np.ndarray:
    """Jacobian ``d(dx/dt)/dx`` of the model, shape ``(n_batch, 4, 4)``.

    Parameters
    ----------
    x, u, theta, g_sign
        As in :func:`state_derivative`.
    """
    x, u = _batch(x, u)
    out = np.empty((x.shape[0], N_STATE, N_STATE))
    _state_jacobian(x, u, as_theta_rows(theta, x.shape[0]), float(g_sign), out)
    return out


def rk4_step(x: np.ndarray, u: np.ndarray, dt: float, theta: np.ndarray, g_sign: float) -> np.ndarray:
    """Advance the state by one classical Runge-Kutta (RK4) step with ``u`` held over the step.

    Parameters
    ----------
    x, u, theta, g_sign
        As in :func:`state_derivative`.
    dt : float
        Step in s.

    Returns
    -------
    array of shape (n_batch, 4)
        The state at ``t + dt``.
    """
    x, u = _batch(x, u)
    out = np.empty_like(x)
    _rk4_step(x, u, float(dt), as_theta_rows(theta, x.shape[0]), float(g_sign), out)
    return out


def rk4_step_into(x: np.ndarray, u: np.ndarray, dt: float, theta: np.ndarray, g_sign: float, out: np.ndarray) -> None:
    """Unchecked :func:`rk4_step` writing into ``out``, for hot loops with validated arrays.

    Parameters
    ----------
    x, u, dt, theta, g_sign
        As in :func:`rk4_step`; C-contiguous float64, ``theta`` of shape ``(1, 22)`` or
        ``(n_batch, 22)`` (see :func:`as_theta_rows`).
    out : array (n_batch, 4)
        Receives the state at ``t + dt``.
    """
    _rk4_step(x, u, dt, theta, g_sign, out)
