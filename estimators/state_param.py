"""The seed's state parameterisation (§III-V), discretised exactly for a 100 Hz step.

Contents
--------
- :func:`excited_measurement` -- ``x_tau = z + tau``, eq. (8).
- :func:`filter_coefficients` -- the zero/first-order-hold coefficients of the filters of eq. (14).
- :func:`regressor_filter_step` -- ``h' = -lambda h + Phi``, eq. (14) (the same for H (33),
  T (40) and h_w (45): the basis decides what ``Phi`` is).
- :func:`state_filter_step` -- ``l' = -lambda l + y``, eq. (14).
- :func:`model_output` -- ``y = e^{-lambda (t - t0)} x_tau(t0) + h^T Theta + lambda l``, eq. (16)
  (also (32), (39), (44)).
- :func:`output_error` -- ``e = x_tau - y``, eq. (10).
- :func:`state_estimate` -- ``x_hat = y - tau``, eq. (25).
- :func:`transition_coefficients` and :func:`sensitivity_step` -- the same filter with the model's
  Jacobian in place of ``-lambda I``: the output sensitivity ``dS/dt = J S + Phi^T`` of the
  recursive prediction-error method (the principled change documented in docs/cloe_design.md).

Discretisation
--------------
``lambda = 500 1/s`` at ``dt = 0.01 s`` gives ``lambda dt = 5``: explicit Euler is unstable there
(``|1 - lambda dt| = 4``). Over one step the input of the regressor filter, ``Phi(y_k, s_k)``, is
held (zero-order hold, ZOH), and the filter is integrated exactly::

    h_{k+1} = a h_k + b Phi_k,       a = e^{-lambda dt},  b = (1 - a) / lambda.

The input of ``l`` is the model state ``y`` itself, which is *not* held: it moves by a full step
``dt * dy/dt`` over the interval. Holding it (ZOH) makes eq. (16) advance ``y`` by ``b Phi^T Theta
= 0.2 dt Phi^T Theta`` per step at ``lambda dt = 5`` -- a model five times too slow. ``l`` is
therefore integrated exactly for ``y`` linear over the step (first-order hold, FOH)::

    l_{k+1} = a l_k + (b - c) y_k + c y_{k+1},   c = (dt - b) / (lambda dt).

With these two rules eq. (16) reproduces ``y_{k+1} = y_k + dt Phi_k^T Theta`` for constant
``Theta``, whatever ``lambda`` (checked in ``tests/test_state_param.py``).

Array layout: batch first. ``h`` has shape ``(n_batch, p, 4)`` with ``h[i, k, j]`` the
component of regressor ``k`` on state ``j`` (as ``Phi``), so the model output is ``h^T Theta``.

References
----------
.. [1] A. Perrusquia and W. Guo, IEEE T-SMC: Systems 53(12), 2023, eq. (8)-(16), (25), (32)-(33),
       (39)-(40), (44)-(45).
.. [2] L. Ljung, "System Identification: Theory for the User", 2nd ed., 1999, §11.3 (the
       prediction-error gradient psi = dy/dTheta).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

__all__ = [
    "excited_measurement",
    "filter_coefficients",
    "regressor_filter_step",
    "state_filter_step",
    "model_output",
    "output_error",
    "state_estimate",
    "transition_coefficients",
    "sensitivity_step",
]

Array = npt.NDArray[np.float64]


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a real number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"`{name}` must be finite and > 0, got {value!r}")
    return v


@numba.njit(cache=True)
def _filter_coefficients(lam, dt):
    a = math.exp(-lam * dt)
    b = -math.expm1(-lam * dt) / lam  # (1 - a) / lam, accurate for small lam dt
    c = (dt - b) / (lam * dt)
    return a, b, c


def filter_coefficients(lam: float, dt: float) -> tuple[float, float, float]:
    """Exact discretisation coefficients of the low-pass filters of eq. (14).

    Parameters
    ----------
    lam : float
        Filter gain lambda, 1/s (> 0).
    dt : float
        Step, s (> 0).

    Returns
    -------
    a : float
        ``e^{-lambda dt}``.
    b : float
        ``(1 - a) / lambda``, s: weight of an input held over the step (ZOH).
    c : float
        ``(dt - b) / (lambda dt)``, s: weight of the end-of-step value of an input linear over
        the step (FOH); the start value gets ``b - c``.

    Raises
    ------
    ValueError
        If ``lam`` or ``dt`` is not finite and positive.

    Examples
    --------
    >>> a, b, c = filter_coefficients(500.0, 0.01)
    >>> round(a, 5), round(b * 500, 5)
    (0.00674, 0.99326)
    """
    return _filter_coefficients(_positive("lam", lam), _positive("dt", dt))


def excited_measurement(z: npt.ArrayLike, tau: npt.ArrayLike) -> Array:
    """Measurement with the excitation added, ``x_tau = z + tau``, eq. (8).

    Parameters
    ----------
    z : array of shape (n_batch, 4)
        Noisy measurement (rad, rad/s).
    tau : array of shape (n_batch, 4)
        Excitation on the measurement (state units); zeros for case E (tau on the input).

    Returns
    -------
    array of shape (n_batch, 4)
    """
    return np.asarray(z, dtype=float) + np.asarray(tau, dtype=float)  # (8)


def regressor_filter_step(h: npt.ArrayLike, phi: npt.ArrayLike, lam: float, dt: float) -> Array:
    """One exact step of ``dh/dt = -lambda h + Phi``, eq. (14) (and (33), (40), (45)).

    ``Phi`` is held over the step (zero-order hold).

    Parameters
    ----------
    h : array of shape (n_batch, p, 4)
        Filtered regressor at ``t_k``.
    phi : array of shape (n_batch, p, 4)
        Regressor ``Phi(y_k, s_k)`` held over ``[t_k, t_k + dt]``.
    lam : float
        Filter gain, 1/s.
    dt : float
        Step, s.

    Returns
    -------
    array of shape (n_batch, p, 4)
        ``h`` at ``t_k + dt``.
    """
    a, b, _ = filter_coefficients(lam, dt)
    return a * np.asarray(h, dtype=float) + b * np.asarray(phi, dtype=float)  # (14)


def state_filter_step(l: npt.ArrayLike, y_start: npt.ArrayLike, y_end: npt.ArrayLike, lam: float, dt: float) -> Array:
    """One exact step of ``dl/dt = -lambda l + y``, eq. (14), for ``y`` linear over the step.

    Parameters
    ----------
    l : array of shape (n_batch, 4)
        Filtered state at ``t_k``.
    y_start, y_end : arrays of shape (n_batch, 4)
        Model state at ``t_k`` and ``t_k + dt`` (first-order hold in between).
    lam, dt : float
        Filter gain (1/s) and step (s).

    Returns
    -------
    array of shape (n_batch, 4)
        ``l`` at ``t_k + dt``.
    """
    a, b, c = filter_coefficients(lam, dt)
    y0, y1 = np.asarray(y_start, dtype=float), np.asarray(y_end, dtype=float)
    return a * np.asarray(l, dtype=float) + (b - c) * y0 + c * y1  # (14)


def model_output(free: npt.ArrayLike, h: npt.ArrayLike, theta: npt.ArrayLike, l: npt.ArrayLike, lam: float) -> Array:
    """Estimated-model output ``y = e^{-lambda (t - t0)} x_tau(t0) + h^T Theta + lambda l``, eq. (16).

    The same form is eq. (32) (``H``, ``Xi``), (39) (``T``, ``Sigma``) and (44) (``h_w``, ``W``).

    Parameters
    ----------
    free : array of shape (n_batch, 4)
        The free response ``e^{-lambda (t - t0)} x_tau(t0)`` (plus any output injection added to
        it, see :mod:`estimators.cloe`).
    h : array of shape (n_batch, p, 4)
        Filtered regressor ``h(y)``.
    theta : array of shape (n_batch, p) or (p,)
        Parameter estimate.
    l : array of shape (n_batch, 4)
        Filtered model state ``l(y)``.
    lam : float
        Filter gain, 1/s.

    Returns
    -------
    array of shape (n_batch, 4)
    """
    h = np.asarray(h, dtype=float)
    theta = np.broadcast_to(np.asarray(theta, dtype=float), h.shape[:2])
    return np.asarray(free, dtype=float) + np.einsum("nkj,nk->nj", h, theta) + lam * np.asarray(l, dtype=float)  # (16)


def output_error(x_tau: npt.ArrayLike, y: npt.ArrayLike) -> Array:
    """Output error ``e = x_tau - y``, eq. (10).

    Parameters
    ----------
    x_tau, y : arrays of shape (n_batch, 4)
        Excited measurement (eq. 8) and model output.

    Returns
    -------
    array of shape (n_batch, 4)
    """
    return np.asarray(x_tau, dtype=float) - np.asarray(y, dtype=float)  # (10)


def state_estimate(y: npt.ArrayLike, tau: npt.ArrayLike) -> Array:
    """Denoised state ``x_hat = y - tau``, eq. (25) (``tau = 0`` when it is on the input).

    Parameters
    ----------
    y : array of shape (n_batch, 4)
        Model output.
    tau : array of shape (n_batch, 4)
        Excitation on the measurement at the same time.

    Returns
    -------
    array of shape (n_batch, 4)
    """
    return np.asarray(y, dtype=float) - np.asarray(tau, dtype=float)  # (25)


@numba.njit(cache=True)
def _transition_row(jac, dt, m_out, g_out):
    """``M = expm(J dt)`` and ``G = int_0^dt expm(J s) ds`` by a Taylor series (||J dt|| small)."""
    n = jac.shape[0]
    term = np.eye(n)  # (J dt)^q / q!
    for i in range(n):
        for j in range(n):
            m_out[i, j] = term[i, j]
            g_out[i, j] = dt * term[i, j]
    tmp = np.empty((n, n))
    for q in range(1, 12):
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += term[i, k] * jac[k, j]
                tmp[i, j] = acc * dt / q
        big = 0.0
        for i in range(n):
            for j in range(n):
                term[i, j] = tmp[i, j]
                m_out[i, j] += tmp[i, j]
                g_out[i, j] += dt * tmp[i, j] / (q + 1)
                big = max(big, abs(tmp[i, j]))
        if big < 1e-16:
            break


@numba.njit(cache=True)
def _rk4_transition_row(jac, dt, m_out, g_out):
    """``M``, ``G`` of one RK4 step of ``dy/dt = J y + b`` (J, b held): the sensitivities the
    estimator's RK4 model actually has.

    With ``A = J dt``: ``M = I + A + A^2/2 + A^3/6 + A^4/24`` and
    ``G = dt (I + A/2 + A^2/6 + A^3/24)`` (the degree-4 Taylor polynomials of ``expm(J dt)`` and
    its integral), by Horner: ``X = I + A/2 (I + A/3 (I + A/4))``, ``G = dt X``, ``M = I + A X``.
    """
    x, jx = g_out, m_out  # X is built in g_out, J X in m_out: no scratch
    for i in range(4):
        for j in range(4):
            x[i, j] = (1.0 if i == j else 0.0) + jac[i, j] * dt / 4.0
    for div in (3.0, 2.0, 1.0):  # X <- I + J X dt / div; the last pass leaves M = I + J X dt
        for i in range(4):
            for j in range(4):
                acc = 0.0
                for q in range(4):
                    acc += jac[i, q] * x[q, j]
                jx[i, j] = acc
        last = x if div != 1.0 else m_out
        for i in range(4):
            for j in range(4):
                last[i, j] = (1.0 if i == j else 0.0) + jx[i, j] * dt / div
    for i in range(4):
        for j in range(4):
            g_out[i, j] *= dt


def transition_coefficients(jac: npt.ArrayLike, dt: float) -> tuple[Array, Array]:
    """``M = expm(J dt)`` and ``G = int_0^dt expm(J s) ds`` for each row of a batch of Jacobians.

    For ``J = -lambda I`` these are the ``a I`` and ``b I`` of :func:`filter_coefficients`.

    Parameters
    ----------
    jac : array of shape (n_batch, 4, 4)
        Jacobian ``d(Phi^T Theta)/dy`` of the estimated model, 1/s, with ``||J dt|| <~ 1``.
    dt : float
        Step, s.

    Returns
    -------
    M, G : arrays of shape (n_batch, 4, 4)
        ``G`` in s.
    """
    jac = np.ascontiguousarray(jac, dtype=np.float64)
    if jac.ndim != 3 or jac.shape[1] != jac.shape[2]:
        raise ValueError(f"`jac` must have shape (n_batch, n, n), got {jac.shape}")
    dt = _positive("dt", dt)
    m = np.empty_like(jac)
    g = np.empty_like(jac)
    for i in range(jac.shape[0]):
        _transition_row(jac[i], dt, m[i], g[i])
    return m, g


def sensitivity_step(h: npt.ArrayLike, phi: npt.ArrayLike, m: npt.ArrayLike, g: npt.ArrayLike) -> Array:
    """One step of the output sensitivity ``dS/dt = J S + Phi^T`` (``S = dy/dTheta``).

    With ``S^T`` stored like ``h`` (shape ``(p, 4)``) the update is ``h_{k+1} = h_k M^T +
    Phi_k G^T``: the filter of eq. (14) with ``-lambda I`` replaced by the Jacobian of the
    estimated model (Ljung's prediction-error gradient psi).

    Parameters
    ----------
    h : array of shape (n_batch, p, 4)
        Sensitivity at ``t_k``.
    phi : array of shape (n_batch, p, 4)
        Regressor held over the step.
    m, g : arrays of shape (n_batch, 4, 4)
        From :func:`transition_coefficients`.

    Returns
    -------
    array of shape (n_batch, p, 4)
    """
    h, phi = np.asarray(h, dtype=float), np.asarray(phi, dtype=float)
    return np.einsum("nkj,nij->nki", h, m) + np.einsum("nkj,nij->nki", phi, g)
