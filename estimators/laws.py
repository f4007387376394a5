"""Parameter update laws of the CLOE estimator, selectable by name, and their guards.

Contents
--------
- ``LAW_NAMES`` -- ``"gradient"``, ``"normalized_gradient"``, ``"rls"``, ``"rpem"``.
- :func:`seed_gains` -- Table I of the seed (filter gain lambda, gain Gamma) per case.
- :func:`gradient_update` -- the seed's ``Theta' = Gamma h(y) e``, eq. (18)/(47), optionally
  normalised by ``1 + nu ||h||^2``.
- :func:`rls_update` -- least squares (Gauss-Newton) with forgetting and a noise weighting.
- :func:`project_box` -- projection of ``Theta`` onto a box (keeps it bounded).
- :func:`bound_covariance` -- covariance bounding (trace ceiling) for the least-squares laws.
- :func:`refine_output_error` -- the batch output-error (ML) estimate of a recorded flight by
  Levenberg-Marquardt, warm-started at the recursive estimate (:meth:`CLOEEstimator.refine`).

The laws differ in two things (see :mod:`estimators.cloe` for how they are used):

============================ ======================== ===========================================
law                          regressor                update
============================ ======================== ===========================================
``"gradient"``               filter h of eq. (14)     ``dt Gamma h e`` (eq. 18; the seed, Table I)
``"normalized_gradient"``    filter h of eq. (14)     ``dt Gamma h e / (1 + nu ||h||^2)``
``"rls"``                    filter h of eq. (14)     least squares with forgetting, weight R
``"rpem"``                   sensitivity dy/dTheta    least squares (Gauss-Newton) with
                                                      forgetting, weight R, output injection:
                                                      the recursive prediction-error method
============================ ======================== ===========================================

The least-squares update for a regressor ``h`` (p x 4), error ``e`` (4) and weight ``W`` (4 x 4,
the measurement covariance R, so that ``P`` tends to the inverse Fisher information)::

    S = h^T P h + lambda_f W,   K = P h S^-1,   Theta += K e,   P = (P - K h^T P) / lambda_f.

References
----------
.. [1] A. Perrusquia and W. Guo, IEEE T-SMC: Systems 53(12), 2023, eq. (18), (47), Table I.
.. [2] L. Ljung and T. Soderstrom, "Theory and Practice of Recursive Identification", MIT Press,
       1983, §3.7 (forgetting), §3.8 (RPEM).
.. [3] P. Ioannou and J. Sun, "Robust Adaptive Control", 1996, §4.3.5 (normalised gradient),
       §4.3.6 (least squares with covariance resetting), §4.4 (projection).
"""

from __future__ import annotations

import math
from typing import Final

import numba
import numpy as np
import numpy.typing as npt

from f16_env.dynamics import _rk4_step

__all__ = [
    "LAW_NAMES",
    "SEED_TABLE_I",
    "seed_gains",
    "gradient_update",
    "rls_update",
    "project_box",
    "bound_covariance",
    "refine_output_error",
]

Array = npt.NDArray[np.float64]

LAW_NAMES: Final = ("gradient", "normalized_gradient", "rls", "rpem")

# Case E's Gamma as printed in Table I. Our copy of the seed prints 22 numbers for the 22
# parameters; the 15th ("50", B_r_da, the line break of the table) may be a truncated "500".
# We take the table literally.
_TABLE_I_E: Final = (
    500.0, 500.0, 500.0, 500.0, 500.0, 500.0, 50000.0,
    500.0, 5000.0, 5000.0, 500.0, 500.0, 500.0, 500.0, 50.0,
    500.0, 500.0, 500.0, 500.0, 500.0, 500.0, 500.0,
)  # fmt: skip

# Table I: case -> (lambda in 1/s, Gamma: scalar times identity, or the diagonal).
SEED_TABLE_I: Final = {
    "A": (500.0, 2000.0),
    "B": (20.0, 500.0),
    "C": (20.0, 500.0),
    "D": (500.0, 2000.0),
    "E": (500.0, _TABLE_I_E),
}


def seed_gains(case: str, n_params: int) -> tuple[float, Array]:
    """The seed's Table I gains of a case: filter gain lambda and the diagonal of Gamma.

    Parameters
    ----------
    case : str
        ``"A"``-``"E"``.
    n_params : int
        Number of parameters of the case's basis (22, 26, 26, 48, 22). Table I prints
        ``2000 I_12`` for case D, the size of the basis vector ``Phi_w``; law (47) updates all
        ``12 x 4`` weights with the same scalar gain.

    Returns
    -------
    lam : float
        1/s.
    gamma : array of shape (n_params,)

    Raises
    ------
    ValueError
        If ``case`` is unknown, or case E is asked with ``n_params != 22``.
    """
    if case not in SEED_TABLE_I:
        raise ValueError(f"`case` must be one of {sorted(SEED_TABLE_I)}, got {case!r}")
    lam, gamma = SEED_TABLE_I[case]
    if np.ndim(gamma) == 0:
        return lam, np.full(int(n_params), float(gamma))
    if n_params != len(gamma):
        raise ValueError(f"`n_params` must be {len(gamma)} for case {case!r}, got {n_params}")
    return lam, np.array(gamma)


@numba.njit(cache=True)
def _gradient_row(h, e, gamma, dt, nu, out):
    """``out = dt Gamma h e / (1 + nu ||h||_F^2)``, eq. (18) with optional normalisation."""
    p, n = h.shape
    norm = 0.0
    if nu > 0.0:
        for k in range(p):
            for j in range(n):
                norm += h[k, j] * h[k, j]
    scale = dt / (1.0 + nu * norm)
    for k in range(p):
        acc = 0.0
        for j in range(n):
            acc += h[k, j] * e[j]
        out[k] = scale * gamma[k] * acc  # (18)


# The Cholesky kernels carry the `rpem` law's flags (fastmath contract, below): numba compiles a
# callee with its caller's flags when the caller compiles it first, and caches that code for every
# later caller, so without the same flags here the refinement's solves (and then the law's) came
# out with or without fused multiply-adds depending on which compiled first (BENCHMARKS.md §11).
@numba.njit(cache=True, fastmath={"contract"})
def _cholesky_lower(a, low):
    """``low`` (n x n, zero above the diagonal on entry) = the Cholesky factor L of a small SPD
    ``a`` (``a = L L^T``); False if a pivot is not positive (or NaN)."""
    n = a.shape[0]
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            if i == j:
                if not acc > 0.0:
                    return False
                low[i, i] = np.sqrt(acc)
            else:
                low[i, j] = acc / low[j, j]
    return True


@numba.njit(cache=True, fastmath={"contract"})
def _cholesky_solve(a, b):
    """Solve ``a x = b`` in place of ``b`` for a small SPD ``a`` (n x n) and ``b`` (n x m)."""
    n = a.shape[0]
    low = np.zeros((n, n))
    if not _cholesky_lower(a, low):
        return False
    for col in range(b.shape[1]):
        for i in range(n):
            acc = b[i, col]
            for k in range(i):
                acc -= low[i, k] * b[k, col]
            b[i, col] = acc / low[i, i]
        for i in range(n - 1, -1, -1):
            acc = b[i, col]
            for k in range(i + 1, n):
                acc -= low[k, i] * b[k, col]
            b[i, col] = acc / low[i, i]
    return True


@numba.njit(cache=True)
def _rls_row(h, e, P, weight, forgetting, out, ph, s):
    """Least-squares step: ``out = K e``, ``P`` updated in place; scratch ``ph`` (p, n), ``s`` (n, n).

    Returns False (and leaves ``P`` unchanged, ``out`` zero) if the innovation covariance is not
    positive definite.
    """
    p, n = h.shape
    for k in range(p):
        for j in range(n):
            acc = 0.0
            for q in range(p):
                acc += P[k, q] * h[q, j]
            ph[k, j] = acc  # P h
    for i in range(n):
        for j in range(n):
            acc = forgetting * weight[i, j]
            for k in range(p):
                acc += h[k, i] * ph[k, j]
            s[i, j] = acc  # S = h^T P h + lambda_f W
    # gain^T = S^-1 (P h)^T, solved column-wise: kt (n, p)
    kt = np.empty((n, p))
    for i in range(n):
        for k in range(p):
            kt[i, k] = ph[k, i]
    if not _cholesky_solve(s, kt):
        out[:] = 0.0
        return False
    for k in range(p):
        acc = 0.0
        for j in range(n):
            acc += kt[j, k] * e[j]
        out[k] = acc  # K e
    inv_f = 1.0 / forgetting
    for k in range(p):
        for q in range(k, p):
            acc = 0.0
            for j in range(n):
                acc += ph[k, j] * kt[j, q]  # (P h) S^-1 (P h)^T = K h^T P
            v = (P[k, q] - acc) * inv_f
            P[k, q] = v
            P[q, k] = v
    return True


@numba.njit(cache=True)
def _project_row(theta, lo, hi):
    """Clip ``theta`` into ``[lo, hi]`` in place; True if any entry was clipped."""
    hit = False
    for k in range(theta.shape[0]):
        if theta[k] < lo[k]:
            theta[k] = lo[k]
            hit = True
        elif theta[k] > hi[k]:
            theta[k] = hi[k]
            hit = True
    return hit


@numba.njit(cache=True)
def _bound_covariance_row(P, trace_max, floor):
    """Scale ``P`` down to ``trace(P) <= trace_max`` and keep its diagonal ``>= floor``; True if bounded."""
    tr = 0.0
    for k in range(P.shape[0]):
        tr += P[k, k]
    hit = False
    if tr > trace_max:
        scale = trace_max / tr
        for k in range(P.shape[0]):
            for q in range(P.shape[1]):
                P[k, q] *= scale
        hit = True
    for k in range(P.shape[0]):
        if P[k, k] < floor:
            P[k, k] = floor
            hit = True
    return hit


def _as_batch(name: str, value: npt.ArrayLike, ndim: int) -> Array:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.ndim != ndim:
        raise ValueError(f"`{name}` must have {ndim} dimensions (batch first), got shape {arr.shape}")
    return arr


def gradient_update(
    h: npt.ArrayLike, e: npt.ArrayLike, *, gamma: npt.ArrayLike, dt: float, nu: float = 0.0
) -> Array:
    """Parameter increment of the gradient law over one step, eq. (18)/(47).

    ``Delta Theta = dt Gamma h e / (1 + nu ||h||_F^2)``; ``nu = 0`` is the seed's law.

    Parameters
    ----------
    h : array of shape (n_batch, p, 4)
        Regressor (the filter h of eq. 14).
    e : array of shape (n_batch, 4)
        Output error, eq. (10).
    gamma : array of shape (p,)
        Diagonal of Gamma.
    dt : float
        Step, s.
    nu : float
        Normalisation weight (>= 0).

    Returns
    -------
    array of shape (n_batch, p)
    """
    h, e = _as_batch("h", h, 3), _as_batch("e", e, 2)
    gamma = np.ascontiguousarray(np.broadcast_to(np.asarray(gamma, dtype=float), (h.shape[1],)))
    out = np.empty(h.shape[:2])
    for i in range(h.shape[0]):
        _gradient_row(h[i], e[i], gamma, float(dt), float(nu), out[i])
    return out


def rls_update(
    h: npt.ArrayLike, e: npt.ArrayLike, P: npt.ArrayLike, *, weight: npt.ArrayLike, forgetting: float = 1.0
) -> tuple[Array, Array]:
    """One least-squares (Gauss-Newton) step with forgetting and a noise weighting.

    Parameters
    ----------
    h : array of shape (n_batch, p, 4)
        Regressor (filter h, or the sensitivity ``dy/dTheta`` for the RPEM).
    e : array of shape (n_batch, 4)
        Output error.
    P : array of shape (n_batch, p, p)
        Covariance before the step.
    weight : array of shape (4, 4)
        Weighting matrix, SPD (the measurement covariance R).
    forgetting : float
        Forgetting factor in (0, 1].

    Returns
    -------
    dtheta : array of shape (n_batch, p)
    P_new : array of shape (n_batch, p, p)

    Raises
    ------
    ValueError
        If ``forgetting`` is outside (0, 1] or ``weight`` is not 4 x 4.
    """
    h, e = _as_batch("h", h, 3), _as_batch("e", e, 2)
    P = _as_batch("P", P, 3).copy()
    weight = np.ascontiguousarray(weight, dtype=np.float64)
    if weight.shape != (h.shape[2], h.shape[2]):
        raise ValueError(f"`weight` must have shape ({h.shape[2]}, {h.shape[2]}), got {weight.shape}")
    if not 0.0 < float(forgetting) <= 1.0:
        raise ValueError(f"`forgetting` must be in (0, 1], got {forgetting!r}")
    out = np.empty(h.shape[:2])
    ph = np.empty(h.shape[1:])
    s = np.empty((h.shape[2], h.shape[2]))
    for i in range(h.shape[0]):
        _rls_row(h[i], e[i], P[i], weight, float(forgetting), out[i], ph, s)
    return out, P


def project_box(theta: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike) -> Array:
    """Project ``theta`` onto the box ``[lo, hi]``.

    Parameters
    ----------
    theta : array of shape (n_batch, p)
        Parameter estimates.
    lo, hi : float or array of shape (p,)
        Lower and upper bounds, ``lo <= hi``.

    Returns
    -------
    array of shape (n_batch, p)
    """
    theta = _as_batch("theta", theta, 2).copy()
    lo = np.ascontiguousarray(np.broadcast_to(np.asarray(lo, dtype=float), theta.shape[1:]))
    hi = np.ascontiguousarray(np.broadcast_to(np.asarray(hi, dtype=float), theta.shape[1:]))
    if np.any(lo > hi):
        raise ValueError("`lo` must be <= `hi` entrywise")
    for i in range(theta.shape[0]):
        _project_row(theta[i], lo, hi)
    return theta


def bound_covariance(P: npt.ArrayLike, *, trace_max: float, floor: float = 0.0) -> Array:
    """Scale each ``P[i]`` down so that ``trace(P[i]) <= trace_max``; raise its diagonal to ``floor``.

    Parameters
    ----------
    P : array of shape (n_batch, p, p)
        Covariances.
    trace_max : float
        Ceiling of the trace.
    floor : float
        Floor of each diagonal entry.

    Returns
    -------
    array of shape (n_batch, p, p)
    """
    P = _as_batch("P", P, 3).copy()
    for i in range(P.shape[0]):
        _bound_covariance_row(P[i], float(trace_max), float(floor))
    return P


# fastmath "contract" only (fused multiply-adds): no reassociation, so the result does not depend on
# the vector width and W^T W stays symmetric to the bit (FMA is commutative in its factors); NaN/inf
# checks keep their meaning. It makes the result CPU-dependent only between FMA and non-FMA CPUs.
# Inner loops run from 0 (``range(p)`` with ``4 + c``, not ``range(4, q)``): numba cannot prove an
# index from ``range(start, stop)`` non-negative, and the wrap-around of negative indices it then
# emits stops LLVM's vectoriser (measured: this step 1.5x faster, bit-identical output).
@numba.njit(cache=True, fastmath={"contract"})
def _joint_gn_row(y_pred, theta, mm, gg, phi, P, weight, x_tau, q_y, forgetting, y_max, adapt, y_out, th_out, rows, small):
    """Recursive Gauss-Newton over the model state and the parameters jointly (the ``"rpem"`` law).

    The augmented vector is ``[y (4), Theta (p)]`` with the step's linearisation
    ``F = [[M, N], [0, I]]``, ``M = dy_{k+1}/dy_k``, ``N = dy_{k+1}/dTheta = G Phi^T`` (the
    sensitivity increment; ``phi`` is ``Phi``, (p, 4), whose zeros are skipped: a physical
    parameter enters one state equation). ``P`` ((4 + p) x (4 + p)) is propagated as ``F P F^T``
    (plus ``diag(q_y)`` on the state block, ``/ forgetting`` on the parameter block), then updated
    with the measurement ``x_tau = y + omega``, ``omega ~ N(0, weight)``. Its cross block
    ``P_y,Theta`` is the sensitivity ``dy/dTheta`` times the parameter covariance: the seed's
    filter h with the model's Jacobian in place of ``-lambda I``, and the state correction
    ``K_y e`` is an output injection whose gain comes from the Riccati recursion.

    The update is written with the Cholesky factor ``S = L L^T`` of the innovation covariance:
    ``W = L^-1 P^-[:4, :]``, ``[y, Theta] += W^T L^-1 e`` and ``P = P^- - W^T W`` -- the same
    Kalman step, and ``W^T W`` is symmetric to the last bit (the same products summed in the same
    order), so no symmetrising pass is needed. ``P`` is written once, at the end, and only if the
    step is acceptable: ``S`` positive definite, the gain and the estimates finite, ``|y| <=
    y_max``, every new variance positive and finite; otherwise it returns False and ``P`` is left
    as it was (no backup copy needed). With ``adapt == 0`` (frozen) ``Theta`` and its covariance
    stay and the cross-covariance is zero. ``rows`` (3, 4, 4 + p) and ``small`` (4, 4, 4) are
    scratch.
    """
    p = theta.shape[0]
    q = p + 4
    b, top, w = rows[0], rows[1], rows[2]  # top: the rows P^-[:4, :] of the prediction
    b[:, :] = 0.0
    top[:, :] = 0.0
    # b = Phi^T P[4:, :], then the rows of F P = M P[:4, :] + G b (along rows of P: contiguous)
    for k in range(p):
        for col in range(4):
            v = phi[k, col]
            if v != 0.0:
                for c in range(q):
                    b[col, c] += v * P[4 + k, c]
    for j in range(4):
        for r in range(4):
            v = mm[j, r]
            for c in range(q):
                top[j, c] += v * P[r, c]
        for col in range(4):
            v = gg[j, col]
            for c in range(q):
                top[j, c] += v * b[col, c]
    # the state block (F P F^T)_yy = top[:, :4] M^T + (top[:, 4:] Phi) G^T
    cc, pyy, low, s = small[0], small[1], small[2], small[3]
    cc[:, :] = 0.0
    low[:, :] = 0.0
    for k in range(p):
        for col in range(4):
            v = phi[k, col]
            if v != 0.0:
                for j in range(4):
                    cc[j, col] += top[j, 4 + k] * v
    for j in range(4):
        for c in range(4):
            acc = 0.0
            for r in range(4):
                acc += top[j, r] * mm[c, r] + cc[j, r] * gg[c, r]
            pyy[j, c] = acc
    for j in range(4):
        for c in range(4):
            top[j, c] = 0.5 * (pyy[j, c] + pyy[c, j]) + (q_y[j] if j == c else 0.0)
    # measurement update in square-root form: S = P^-_yy + R = L L^T, W = L^-1 P^-[:4, :]
    for j in range(4):
        for c in range(4):
            s[j, c] = top[j, c] + weight[j, c]
    if not _cholesky_lower(s, low):
        return False
    e = s[0]  # s is free now: the whitened innovation L^-1 e
    for j in range(4):
        acc = x_tau[j] - y_pred[j]
        for i in range(j):
            acc -= low[j, i] * e[i]
        e[j] = acc / low[j, j]
        inv = 1.0 / low[j, j]
        for c in range(q):
            acc = top[j, c]
            for i in range(j):
                acc -= low[j, i] * w[i, c]
            w[j, c] = acc * inv
    e0, e1, e2, e3 = e[0], e[1], e[2], e[3]
    inv_f = 1.0 / forgetting
    n_new = q if adapt != 0 else 4  # rows whose variance changes
    for c in range(q):
        acc = w[0, c] * e0 + w[1, c] * e1 + w[2, c] * e2 + w[3, c] * e3  # (K e)_c = (W^T L^-1 e)_c
        if c < 4:
            y_out[c] = y_pred[c] + acc
            if not abs(y_out[c]) <= y_max:  # also False for NaN
                return False
        else:
            th_out[c - 4] = theta[c - 4] + acc if adapt != 0 else theta[c - 4]
            if not math.isfinite(th_out[c - 4]):
                return False
        if c < n_new:  # the new variance, before anything is written
            v = (top[c, c] if c < 4 else P[c, c] * inv_f) - (w[0, c] * w[0, c] + w[1, c] * w[1, c] + w[2, c] * w[2, c] + w[3, c] * w[3, c])
            if not (v > 0.0 and v < math.inf):
                return False
    # accepted: write P = P^- - W^T W (the prediction's rows and the forgetting folded in)
    for r in range(q):
        t0, t1, t2, t3 = w[0, r], w[1, r], w[2, r], w[3, r]
        if r < 4:
            for c in range(4):
                P[r, c] = top[r, c] - (t0 * w[0, c] + t1 * w[1, c] + t2 * w[2, c] + t3 * w[3, c])
            for c in range(p):  # from 0 with an offset: a loop from 4 is not vectorised (see above)
                P[r, 4 + c] = top[r, 4 + c] - (t0 * w[0, 4 + c] + t1 * w[1, 4 + c] + t2 * w[2, 4 + c] + t3 * w[3, 4 + c]) if adapt != 0 else 0.0
        elif adapt != 0:
            for c in range(4):
                P[r, c] = top[c, r] - (t0 * w[0, c] + t1 * w[1, c] + t2 * w[2, c] + t3 * w[3, c])
            for c in range(p):
                P[r, 4 + c] = P[r, 4 + c] * inv_f - (t0 * w[0, 4 + c] + t1 * w[1, 4 + c] + t2 * w[2, 4 + c] + t3 * w[3, 4 + c])
        else:  # frozen: the parameters' covariance stays, no cross-covariance
            for c in range(4):
                P[r, c] = 0.0
    return True


# ---- batch refinement: the output-error (ML) estimate of a recorded flight -------------------
@numba.njit(cache=True)
def _simulate(x0, inputs, dt, theta, g_sign, out):
    """RK4 of the physical model from ``x0`` with ``inputs[k]`` held over step k; ``out`` (T+1, 4)."""
    x = np.empty((1, 4))
    xn = np.empty((1, 4))
    u = np.empty((1, 2))
    for j in range(4):
        x[0, j] = x0[j]
        out[0, j] = x0[j]
    for k in range(inputs.shape[0]):
        u[0, 0], u[0, 1] = inputs[k, 0], inputs[k, 1]
        _rk4_step(x, u, dt, theta, g_sign, xn)
        for j in range(4):
            x[0, j] = xn[0, j]
            out[k + 1, j] = xn[0, j]
            if not np.isfinite(xn[0, j]):
                return False
    return True


def refine_output_error(
    z: npt.ArrayLike,
    u: npt.ArrayLike,
    theta: npt.ArrayLike,
    x0: npt.ArrayLike,
    *,
    dt: float,
    noise_cov: npt.ArrayLike,
    g_sign: float = -1.0,
    iters: int = 30,
    rcond: float = 1e-12,
    prior_precision: npt.ArrayLike = 0.0,
    prior_mean: npt.ArrayLike = 0.0,
) -> tuple[Array, Array, Array, float]:
    """Output-error (maximum-likelihood) estimate of a recorded flight by Levenberg-Marquardt.

    Minimises ``sum_k (z_k - x_k)^T R^-1 (z_k - x_k)`` over the 22 physical parameters and the
    initial state, ``x_k`` the RK4 simulation of the model with the recorded inputs held over
    each step (the environment's own discretisation), warm-started at ``theta`` / ``x0`` (e.g.
    the recursive ``"rpem"`` estimate: the cost has local minima, see docs/cloe_design.md).
    Gauss-Newton steps use the exact RK4 sensitivities (the same as
    :func:`estimators.crb.output_sensitivities`), damped by ``mu diag(F)`` until the cost
    decreases. This is :func:`estimators.refinement.output_error_fit` run to its end in one call.

    Parameters
    ----------
    z : array of shape (T + 1, 4)
        Measurements ``z_0 .. z_T``.
    u : array of shape (T, 2)
        Inputs applied over each step, deg.
    theta : array of shape (22,)
        Starting parameters (Table II order).
    x0 : array of shape (4,)
        Starting initial state.
    dt : float
        Step, s.
    noise_cov : array of shape (4, 4)
        Measurement covariance R.
    g_sign : float
        Sign of g.
    iters : int
        Maximum number of accepted steps.
    rcond : float
        Relative cut-off of the pseudo-inverse of the (relatively scaled) Fisher matrix.
    prior_precision : float or array of shape (22,)
        Precision of a Gaussian prior on the parameters (0: none, the ML estimate). With the
        recursive law's prior (``1 / p0`` around ``theta0``) the result is the MAP estimate and
        the directions the flight does not determine stay at the prior instead of wandering.
    prior_mean : float or array of shape (22,)
        Mean of that prior.

    Returns
    -------
    theta : array of shape (22,)
    x0 : array of shape (4,)
    covariance : array of shape (26, 26)
        Inverse of the Fisher information plus the prior precision at the estimate (parameters,
        then x0; the pseudo-inverse with cut-off ``rcond`` where it is singular).
    cost : float
        Final weighted least-squares cost of the data (without the prior term): a chi-square
        variable with ``4 (T + 1) - 26`` degrees of freedom for a correct model.

    Raises
    ------
    ValueError
        If the shapes do not match or the starting point is not finite.
    """
    from estimators.refinement import output_error_fit, run_fit  # local: refinement builds on these laws' kernels

    fit = run_fit(
        output_error_fit(
            z, u, theta, x0, dt=dt, noise_cov=noise_cov, g_sign=g_sign, iters=iters, rcond=rcond,
            prior_precision=prior_precision, prior_mean=prior_mean,
        )
    )  # fmt: skip
    return fit.theta, fit.x0, fit.covariance, fit.cost
