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
def _derivative(beta, phi, p, r, da, dr, th, g_sign):
    """The model's ``dx/dt`` (the module docstring) at one state and input, as four floats."""
    gamma = math.exp(-beta * beta * _GAMMA_SCALE)
    cs = math.cos(0.1 * p - 1.5) * math.sin(0.1 * r)
    d_beta = th[0] * beta + th[1] * phi + th[2] * p + th[3] * r
    d_phi = th[4] * p + th[5] * r
    d_p = (
        th[6] * beta + th[7] * p + th[8] * r + th[12] * da + th[13] * dr
        + th[16] * gamma + th[17] * cs + g_sign * th[20] * gamma * da
    )  # fmt: skip
    d_r = (
        th[9] * beta + th[10] * p + th[11] * r + th[14] * da + th[15] * dr
        + th[18] * gamma + th[19] * cs + g_sign * th[21] * gamma * dr
    )  # fmt: skip
    return d_beta, d_phi, d_p, d_r


@numba.njit(cache=True, inline="always")
def _derivative_row(x, u, th, g_sign, out):
    """:func:`_derivative` of the state ``x`` (4,) and input ``u`` (2,), into ``out`` (4,)."""
    out[0], out[1], out[2], out[3] = _derivative(x[0], x[1], x[2], x[3], u[0], u[1], th, g_sign)


@numba.njit(cache=True)
def _state_derivative(x, u, theta, g_sign, out):
    shared = theta.shape[0] == 1
    for i in range(x.shape[0]):
        _derivative_row(x[i], u[i], theta[0] if shared else theta[i], g_sign, out[i])


@numba.njit(cache=True, inline="always")
def _rk4_row(xi, ui, dt, th, g_sign, out):
    """One classical RK4 step of one aircraft, input held: ``out = xi + dt/6 (k1 + 2 k2 + 2 k3 + k4)``.

    The stages are tuples of floats, which the compiler keeps in registers: the env's serial
    physics ran 5-9 % faster than with (4,) scratch arrays, with the same numbers.
    """
    beta, phi, p, r = xi[0], xi[1], xi[2], xi[3]
    da, dr = ui[0], ui[1]
    half = 0.5 * dt
    k1 = _derivative(beta, phi, p, r, da, dr, th, g_sign)
    k2 = _derivative(beta + half * k1[0], phi + half * k1[1], p + half * k1[2], r + half * k1[3], da, dr, th, g_sign)
    k3 = _derivative(beta + half * k2[0], phi + half * k2[1], p + half * k2[2], r + half * k2[3], da, dr, th, g_sign)
    k4 = _derivative(beta + dt * k3[0], phi + dt * k3[1], p + dt * k3[2], r + dt * k3[3], da, dr, th, g_sign)
    sixth = dt / 6.0
    out[0] = beta + sixth * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    out[1] = phi + sixth * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    out[2] = p + sixth * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    out[3] = r + sixth * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])


@numba.njit(cache=True)
def _rk4_step(x, u, dt, theta, g_sign, out):
    shared = theta.shape[0] == 1
    for i in range(x.shape[0]):
        _rk4_row(x[i], u[i], dt, theta[0] if shared else theta[i], g_sign, out[i])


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
