"""The output-error (maximum-likelihood) fit of a recorded flight, resumable, and online.

Issue #11: the recursive law alone ends near but not at the ML estimate, because the
output-error cost of this model has local minima (docs/cloe_design.md §5). The batch fit reaches
the Cramer-Rao bound, but it costs seconds, too long for one env step. Here the same
Levenberg-Marquardt fit is a *generator* that does a fixed amount of work per call, so it can be
spread over the env steps (:class:`OnlineRefinement`, ``CLOEWrapper(..., identify="global")``):
every few seconds the fit of the data so far is restarted from the last accepted fit (the growing
window moves the optimum a little at a time: basin tracking) and from the recursive estimate, and
the lowest cost wins if it is consistent with white noise of covariance R.

The fit (:func:`output_error_fit`): minimise, over the 22 physical parameters and the initial
state,

    V(Theta, x_0) = sum_k (z_k - x_k)^T R^-1 (z_k - x_k) + sum_i prior_i (Theta_i - mean_i)^2,

``x_k`` the RK4 simulation of the model with the recorded inputs held over each step (the env's
own discretisation). Its Gauss-Newton matrix is the Fisher information of the data; each pass
over the data (:func:`_normal_equations_chunk`, :func:`_cost_chunk`) advances the state and its
sensitivity ``S_k = d x_k / d [Theta, x_0]`` over a chunk of samples, so a pass can stop at any
chunk and resume.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Final, Generator

import numba
import numpy as np
import numpy.typing as npt

from estimators.fit_guard import GUARD_THRESHOLD, GUARD_WINDOW_S, check_guard_arguments
from estimators.laws import _cholesky_solve
from estimators.sensitivity import rk4_step_sensitivity, sensitivity_work
from f16_env.dynamics import _rk4_row

__all__ = ["FitResult", "output_error_fit", "run_fit", "Track", "OnlineRefinement", "N_FIT", "SENSITIVITY_UNITS", "WORK_PER_STEP"]

Array = np.ndarray
N_STATE: Final = 4
N_THETA: Final = 22
N_FIT: Final = N_THETA + N_STATE  # the fitted vector [Theta, x_0]
STATE_LIMIT: Final = 100.0  # rad, rad/s: a simulated state beyond this has diverged (the env ends at |beta| = 1 rad)
WORK_PER_STEP: Final = 600  # OnlineRefinement's default work units per env step (BENCHMARKS.md §11)
DETERMINED_FRACTION: Final = 0.30  # a fit determines a parameter whose standard error is under 30 % of it (DESIGN.md)
PINV_RCOND: Final = 1e-12  # relative cut-off of the fit's pseudo-inverse (a singular Fisher matrix only)
SENSITIVITY_UNITS: Final = 10  # work units of a sample with sensitivities (a plain simulation step is 1): measured ratio


@dataclass(frozen=True)
class FitResult:
    """The result of :func:`output_error_fit`.

    Attributes
    ----------
    theta : ndarray of shape (22,)
        Parameters at the minimum found.
    x0 : ndarray of shape (4,)
        Initial state there.
    covariance : ndarray of shape (26, 26)
        Inverse of the Fisher information plus the prior precision at the estimate (parameters,
        then ``x_0``); NaN if the starting model could not be simulated.
    cost : float
        The data's weighted least-squares cost there (without the prior term): a chi-square
        variable with ``4 n - 26`` degrees of freedom for a correct model, ``n`` measurements.
    n_iterations : int
        Accepted Gauss-Newton steps.
    mu : float
        The Levenberg-Marquardt damping at the end (a continued fit starts from it).
    """

    theta: Array
    x0: Array
    covariance: Array
    cost: float
    n_iterations: int
    mu: float = 1e-3


# ---- one pass over a chunk of the data --------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _whitened_residual(root, z_k, x, r):
    """``r = W (z_k - x)`` (``W^T W = R^-1``) into ``r`` (4,); returns ``r^T r``."""
    cost = 0.0
    for i in range(N_STATE):
        ri = 0.0
        for j in range(N_STATE):
            ri += root[i, j] * (z_k[j] - x[j])
        r[i] = ri
        cost += ri * ri
    return cost


@numba.njit(cache=True)
def _normal_equations_chunk(z, u, theta, dt, g_sign, root, gain, x, S, fisher, grad, work, x_next):
    """Accumulate the Gauss-Newton normal equations over ``z`` (a chunk of the flight).

    With ``r_k = W (z_k - x_k)`` and ``J_k = W S_k`` (``W^T W = R^-1``):
    ``fisher += sum_k J_k^T J_k`` (its upper triangle), ``grad += sum_k J_k^T r_k``; returns
    ``sum_k r_k^T r_k``.
    ``x`` (4,) and ``S`` (4, 26) enter as the state and sensitivity at the chunk's first sample and
    leave advanced past it by the inputs ``u`` (one per sample; one fewer in the flight's last
    chunk, where the last sample is not stepped from). Returns inf once a state leaves
    ``|x| <= STATE_LIMIT``.
    """
    r = np.empty(N_STATE)
    J = np.empty((N_STATE, N_FIT))
    cost = 0.0
    for k in range(z.shape[0]):
        cost += _whitened_residual(root, z[k], x, r)
        for i in range(N_STATE):
            for c in range(N_FIT):
                v = 0.0
                for j in range(N_STATE):
                    v += root[i, j] * S[j, c]
                J[i, c] = v
        for a in range(N_FIT):
            for i in range(N_STATE):
                grad[a] += J[i, a] * r[i]
            for b in range(a, N_FIT):  # the upper triangle: the caller mirrors it
                v = 0.0
                for i in range(N_STATE):
                    v += J[i, a] * J[i, b]
                fisher[a, b] += v
        if k < u.shape[0]:
            if gain != 0.0:  # the predictor's correction x += gain (z_k - x), and its sensitivity
                for j in range(N_STATE):
                    x[j] += gain * (z[k, j] - x[j])
                    for c in range(N_FIT):
                        S[j, c] *= 1.0 - gain
            rk4_step_sensitivity(x, u[k], theta, dt, g_sign, S, N_FIT, -1, 0, x_next, work)
            for j in range(N_STATE):
                if not abs(x_next[j]) <= STATE_LIMIT:
                    return np.inf
                x[j] = x_next[j]
    return cost


@numba.njit(cache=True)
def _cost_chunk(z, u, theta, dt, g_sign, root, gain, x):
    """``sum_k |W (z_k - x_k)|^2`` over a chunk, ``x`` advanced as in :func:`_normal_equations_chunk`; inf if it diverges."""
    x_next, r = np.empty(N_STATE), np.empty(N_STATE)
    cost = 0.0
    for k in range(z.shape[0]):
        cost += _whitened_residual(root, z[k], x, r)
        if k < u.shape[0]:
            if gain != 0.0:
                for j in range(N_STATE):
                    x[j] += gain * (z[k, j] - x[j])
            _rk4_row(x, u[k], dt, theta, g_sign, x_next)  # the env's own step
            for j in range(N_STATE):
                if not abs(x_next[j]) <= STATE_LIMIT:  # diverged (and sin/cos of huge states are slow)
                    return np.inf
                x[j] = x_next[j]
    return cost if np.isfinite(cost) else np.inf


# ---- the fit, as a generator ----------------------------------------------------------------------
Work = Generator[int, None, FitResult]


def output_error_fit(
    z: npt.ArrayLike,
    u: npt.ArrayLike,
    theta: npt.ArrayLike,
    x0: npt.ArrayLike,
    *,
    dt: float,
    noise_cov: npt.ArrayLike,
    g_sign: float = -1.0,
    iters: int = 30,
    rcond: float = PINV_RCOND,
    prior_precision: npt.ArrayLike = 0.0,
    prior_mean: npt.ArrayLike = 0.0,
    chunk: int | None = None,
    tol: float = 0.0,
    mu: float = 1e-3,
    gain: float = 0.0,
) -> Work:
    """Levenberg-Marquardt output-error fit of a recorded flight, one chunk of work per ``next()``.

    A generator: each ``next()`` passes over at most ``chunk`` samples of the flight and yields the
    number of work units it did: 1 per sample simulated, :data:`SENSITIVITY_UNITS` per sample
    with its sensitivities (their measured cost ratio); the :class:`FitResult` is the ``StopIteration`` value (or
    :func:`run_fit`'s return value). Steps are Gauss-Newton steps damped by ``mu diag(F)`` until
    the cost decreases, warm-started at ``theta`` / ``x0``: the cost has local minima, so the start
    matters (docs/cloe_design.md §5).

    Parameters
    ----------
    z : array of shape (n, 4)
        Measurements ``z_0 .. z_{n-1}``.
    u : array of shape (n - 1, 2)
        Inputs applied over each step, deg.
    theta, x0 : arrays of shape (22,) and (4,)
        Starting parameters (Table II order) and initial state.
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
    prior_precision, prior_mean : float or array of shape (22,)
        A Gaussian prior on the parameters (precision 0: the ML estimate).
    chunk : int or None
        Samples with sensitivities per ``next()`` (``SENSITIVITY_UNITS`` times more in a pass
        without); None: a whole pass per ``next()``.
    tol : float
        Stop when an accepted step lowers the cost by less than this (0: only when no step
        lowers it, or the step is below 1e-10). The cost's own spread is ``sqrt(8 n)``, so 0.01
        ends the slow crawl along the directions only the prior holds without changing the fit.
    mu : float
        Initial damping (a continued fit passes its last :attr:`FitResult.mu`).
    gain : float
        Output injection of the predictor, in [0, 1): after each measurement the simulated state
        is corrected by ``gain (z_k - x_k)`` (a constant-gain observer). 0 is the output-error
        (ML) cost; a positive gain keeps the predictor on the aircraft whatever the model, so its
        prediction-error cost has no runaway simulations and fewer local minima, but its minimum
        is biased (the predictor's noise model is wrong): a continuation from a positive gain
        down to 0 finds the ML estimate's basin (issue #11's second lead).

    Raises
    ------
    ValueError
        If the shapes do not match, the start is not finite or ``chunk`` is not positive (raised
        at the first ``next()``).
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    theta = np.array(theta, dtype=np.float64)
    x0 = np.array(x0, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != N_STATE or z.shape[0] < 2 or u.shape != (z.shape[0] - 1, 2):
        raise ValueError(f"`z` must have shape (n >= 2, 4) and `u` (n - 1, 2), got {z.shape} and {u.shape}")
    if theta.shape != (N_THETA,) or x0.shape != (N_STATE,) or not (np.all(np.isfinite(theta)) and np.all(np.isfinite(x0))):
        raise ValueError(f"`theta` (22,) and `x0` (4,) must be finite, got shapes {theta.shape}, {x0.shape}")
    n = z.shape[0]
    if chunk is None:
        chunk = n
    if int(chunk) < 1:
        raise ValueError(f"`chunk` must be a positive number of samples or None, got {chunk!r}")
    chunk = int(chunk)
    root = _whitening_root(noise_cov)
    prec = np.array(np.broadcast_to(np.asarray(prior_precision, dtype=np.float64), (N_THETA,)))
    mean = np.array(np.broadcast_to(np.asarray(prior_mean, dtype=np.float64), (N_THETA,)))
    if not 0.0 <= float(gain) < 1.0:
        raise ValueError(f"`gain` must be in [0, 1), got {gain!r}")
    return (
        yield from _fit(z, u, theta, x0, dt=float(dt), g_sign=float(g_sign), root=root, prior_precision=prec, prior_mean=mean, iters=int(iters),
                        rcond=float(rcond), chunk=chunk, tol=float(tol), mu=float(mu), gain=float(gain))
    )  # fmt: skip


def _whitening_root(noise_cov: npt.ArrayLike) -> Array:
    """``root`` with ``root^T root = R^-1``: whitens a residual ``z - x`` (``root (z - x)``)."""
    return np.linalg.cholesky(np.linalg.inv(np.asarray(noise_cov, dtype=np.float64))).T


def _fit(
    z: Array, u: Array, theta: Array, x0: Array, *, dt: float, g_sign: float, root: Array, prior_precision: Array, prior_mean: Array,
    iters: int, rcond: float, chunk: int, tol: float, mu: float, gain: float,
) -> Work:  # fmt: skip
    """:func:`output_error_fit` on arguments already checked and converted (contiguous float64
    arrays of the right shapes, ``root`` of :func:`_whitening_root`, the prior as (22,) arrays).
    :class:`OnlineRefinement` calls it directly: those checks and conversions, a dozen numpy
    calls, cost 0.06 ms per fit (measured on a loaded machine) in the step that starts it (issue
    #11's 1 ms budget)."""
    n = z.shape[0]
    prec, mean = prior_precision, prior_mean
    work, x_next = sensitivity_work(N_FIT), np.empty(N_STATE)

    def data_cost(th: Array, x_init: Array) -> Generator[int, None, float]:
        x, cost = x_init.copy(), 0.0
        sim_chunk = chunk * SENSITIVITY_UNITS  # the same work per yield as a chunk with sensitivities
        for a in range(0, n, sim_chunk):
            b = min(a + sim_chunk, n)
            cost += _cost_chunk(z[a:b], u[a : min(b, n - 1)], th, dt, g_sign, root, gain, x)
            yield b - a
            if not np.isfinite(cost):
                return np.inf
        return cost

    def normal_equations(th: Array, x_init: Array) -> Generator[int, None, tuple[Array, Array, float]]:
        x, S = x_init.copy(), np.zeros((N_STATE, N_FIT))
        S[:, N_THETA:] = np.eye(N_STATE)  # d x_0 / d x_0
        fisher, grad, cost = np.zeros((N_FIT, N_FIT)), np.zeros(N_FIT), 0.0
        for a in range(0, n, chunk):
            b = min(a + chunk, n)
            cost += _normal_equations_chunk(z[a:b], u[a : min(b, n - 1)], th, dt, g_sign, root, gain, x, S, fisher, grad, work, x_next)
            yield SENSITIVITY_UNITS * (b - a)
            if not np.isfinite(cost):
                break
        return fisher, grad, cost  # the upper triangle of fisher: _add_prior mirrors it

    def prior(th: Array) -> float:
        return float(np.sum(prec * (th - mean) ** 2))

    cost = (yield from data_cost(theta, x0)) + prior(theta)
    if not np.isfinite(cost):  # the starting model cannot even be simulated: nothing to refine
        return FitResult(theta, x0, np.full((N_FIT, N_FIT), np.nan), float(cost), 0, float(mu))
    accepted_steps = 0
    with np.errstate(over="ignore", invalid="ignore"):  # trial steps may simulate a diverging model
        for _ in range(iters):
            fisher, grad, at = yield from normal_equations(theta, x0)
            if not np.isfinite(at):  # cannot happen at a point whose cost was finite; stop if it does
                break
            _add_prior(fisher, grad, theta, prec, mean)
            accepted = False
            while mu < 1e8:
                step = _damped_step(fisher, grad, mu)
                new_cost = (yield from data_cost(theta + step[:N_THETA], x0 + step[N_THETA:])) + prior(theta + step[:N_THETA])
                if new_cost < cost:
                    decrease = cost - new_cost
                    theta, x0, cost, mu, accepted = theta + step[:N_THETA], x0 + step[N_THETA:], new_cost, max(mu / 10, 1e-9), True
                    accepted_steps += 1
                    break
                mu *= 10
            if not accepted or abs(step).max() < 1e-10 or decrease < tol:
                break
        fisher, grad, final = yield from normal_equations(theta, x0)  # the covariance at the estimate
    _add_prior(fisher, grad, theta, prec, mean)
    return FitResult(theta, x0, _covariance(fisher, theta, rcond), float(final), accepted_steps, mu)


# The algebra between two passes over the data. Compiled, and each one call: as a dozen small
# numpy calls it cost 0.2-0.3 ms at the end of a fit, a large part of the slowest env steps of
# ``identify="global"`` (issue #11's 1 ms budget; BENCHMARKS.md §11).
@numba.njit(cache=True)
def _add_prior(fisher, grad, theta, prior_precision, prior_mean):
    """The normal equations of the posterior, in place: mirror the upper triangle that a pass over
    the data accumulates into ``fisher`` (26, 26), add the prior's precision to the parameters'
    diagonal and its pull ``-precision (theta - mean)`` to ``grad`` (26,) (the initial state has
    no prior). The prior's arrays are (22,) and contiguous (:func:`output_error_fit` makes them so once)."""
    n = fisher.shape[0]
    for a in range(n):
        for b in range(a + 1, n):
            fisher[b, a] = fisher[a, b]
    for a in range(prior_precision.shape[0]):
        fisher[a, a] += prior_precision[a]
        grad[a] -= prior_precision[a] * (theta[a] - prior_mean[a])


@numba.njit(cache=True)
def _damped_system(fisher, mu):
    a = fisher.copy()
    for i in range(a.shape[0]):
        a[i, i] += mu * (fisher[i, i] + 1e-12)
    return a


def _damped_step(fisher: Array, grad: Array, mu: float) -> Array:
    """The Levenberg-Marquardt step ``(F + mu diag(F)) step = g``: by Cholesky; least squares if
    the damped matrix is not numerically positive definite."""
    a = _damped_system(fisher, float(mu))
    step = grad[:, None].copy()
    if _cholesky_solve(a, step):
        return step[:, 0]
    return np.linalg.lstsq(a, grad, rcond=None)[0]


@numba.njit(cache=True)
def _scaled_inverse(fisher, scale, cov):
    # cov = D (D F D)^-1 D with D = diag(scale): the inverse of a relatively scaled matrix
    n = fisher.shape[0]
    scaled = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            scaled[i, j] = scale[i] * fisher[i, j] * scale[j]
            cov[i, j] = 1.0 if i == j else 0.0
    if not _cholesky_solve(scaled, cov):
        return False
    for i in range(n):
        for j in range(n):
            cov[i, j] = scale[i] * cov[i, j] * scale[j]
    return True


def _covariance(fisher: Array, theta: Array, rcond: float) -> Array:
    """The inverse of the posterior's normal matrix at the fit, ``fisher`` (26, 26), inverted
    relatively scaled (by ``|theta|``, at least 1e-3, and 1 for the initial state); the
    pseudo-inverse with cut-off ``rcond`` if it is singular."""
    scale = np.ones(N_FIT)
    scale[:N_THETA] = np.maximum(np.abs(theta), 1e-3)
    cov = np.empty((N_FIT, N_FIT))
    if _scaled_inverse(fisher, scale, cov):
        return cov
    inverse = np.linalg.pinv(scale[:, None] * fisher * scale[None, :], rcond=rcond, hermitian=True)
    return scale[:, None] * inverse * scale[None, :]


def run_fit(fit: Work) -> FitResult:
    """Run a :func:`output_error_fit` generator to its end and return its :class:`FitResult`.

    Parameters
    ----------
    fit : generator
        A fresh or partly run :func:`output_error_fit`.
    """
    while True:
        try:
            next(fit)
        except StopIteration as stop:
            return stop.value


@functools.cache
def _load_fit_kernels() -> None:
    """Run a fit of a three-sample flight once per process, so that numba loads the fit's compiled
    code (6-12 ms for each of its first four calls) when an :class:`OnlineRefinement` is built,
    not in the env steps of the first cycle, ten seconds into a flight."""
    z = np.zeros((3, N_STATE))
    run_fit(output_error_fit(z, np.zeros((2, 2)), np.zeros(N_THETA), z[0], dt=0.01, noise_cov=np.eye(N_STATE), iters=1, prior_precision=1.0))


def _grown(rows: Array, capacity: int, keep: int) -> Array:
    """A zero-filled copy of ``rows`` with ``capacity`` rows along its first axis, its first
    ``keep`` rows kept: a growing flight record. The new memory is written here, so its pages are
    faulted in now, not at their first write in an env step (``np.zeros`` defers that).

    Parameters
    ----------
    rows : ndarray
        The record so far.
    capacity : int
        Rows of the new array.
    keep : int
        Leading rows of ``rows`` to copy.
    """
    out = np.empty((capacity,) + rows.shape[1:])
    out.fill(0.0)
    out[:keep] = rows[:keep]
    return out


# ---- online: the fit of the data so far, spread over the env steps ------------------------------
CONTINUATION_GAINS: Final = (0.3, 0.1, 0.03, 0.01, 0.0)  # a challenger's predictor gains, one stage a cycle


@dataclass(frozen=True)
class Track:
    """One fit followed by :class:`OnlineRefinement` as the flight grows.

    Attributes
    ----------
    fit : FitResult
        Its last fit.
    gain : float
        The predictor gain of that fit (NaN: not fitted yet, a start).
    target : float
        The gain of its next fit.
    age : int
        Cycles it has run.
    """

    fit: FitResult
    gain: float
    target: float
    age: int


class OnlineRefinement:
    """The output-error (ML) fit of one row's flight so far, followed as the flight grows and run a
    fixed amount of work per env step (issue #11's leads: a refinement spread over steps, the
    prediction-error continuation, a bank from different starts).

    The output-error cost of this model has local minima, and from a poor start its simulated
    model can run away from the aircraft (docs/cloe_design.md §5). So the fit is followed, not
    restarted: two :class:`Track` s, each continued by a few Levenberg-Marquardt iterations per
    *cycle* on all the data recorded at the cycle's start.

    - The *incumbent* fits the output-error cost; its optimum moves a little as the flight grows,
      so a few iterations per cycle keep it there.
    - The *challenger* starts from the recursive estimate and follows a continuation: one stage
      per cycle, each the prediction-error cost of a constant-gain predictor (``gains``, see
      :func:`output_error_fit`), from a gain that keeps any model on the aircraft down to 0, the
      output-error cost. At gain 0 it replaces the incumbent if its cost is lower. It is
      dropped if its model runs away (a simulated state leaves ``STATE_LIMIT``) or after
      ``challenger_cycles`` cycles, and the next cycle starts a new one. New challengers start alternately from the recursive estimate and from the prior mean
      (with ``feed_back`` the recursive estimate follows the incumbent, so it alone would explore
      nothing new).

    After each cycle the incumbent is *accepted* (published as :attr:`fit`) when its cost is
    consistent with white noise of covariance R: within ``chi2_sigmas`` standard deviations of the
    chi-square mean ``4 n - 26``. A cycle uses the data up to its start only; the next starts when
    it ends and at least ``period_s`` more seconds were recorded.

    The work is counted in units (a simulation step is 1, one with the sensitivities
    :data:`SENSITIVITY_UNITS`), not in time: a seeded flight repeats exactly on any machine.

    Parameters
    ----------
    dt : float
        Step, s.
    noise_cov : array of shape (4, 4)
        Measurement covariance R.
    g_sign : float
        Sign of g.
    theta0 : array of shape (22,)
        Prior mean (the recursive law's ``theta0``).
    prior_std : float
        Standard deviation of the weak prior ``N(theta0, prior_std^2 I)`` (as ``CLOEEstimator.refine``).
    first_s : float
        Recorded seconds before the first cycle.
    period_s : float
        At least this many recorded seconds between the starts of two cycles.
    work_per_step : int
        Work units per :meth:`step`, at least: a step runs whole chunks of the fit until it has
        spent this many, so with ``chunk`` samples of ``SENSITIVITY_UNITS`` units each (500 by
        default) most steps spend 1000 (0.11-0.24 us a unit on the machines of BENCHMARKS.md).
    chunk : int
        Samples per pass of the fit's generator (its granularity).
    iters : int
        Levenberg-Marquardt iterations per track and cycle.
    gains : sequence of float
        The challenger's continuation, decreasing to 0.
    challenger_cycles : int
        Cycles a challenger may run before it is dropped.
    tol : float
        Of :func:`output_error_fit`.
    chi2_sigmas : float
        Consistency test of an accepted fit.
    feed_back : bool
        What a user of the fit does with it (read by ``CLOEWrapper``): True, load it into the
        recursive law, which continues from it (``x_hat`` gains from the better model); False,
        report it as ``theta_hat`` while the recursive law runs on its own.
    load_min_determined : int
        With ``feed_back``, load an accepted fit only once it determines at least this many
        parameters (standard error under 30 % of the estimate); until then it is reported as with
        ``feed_back=False`` (:attr:`loads_fit`). A fit of a short stretch of noisy data can be
        consistent with the noise and still a poor model to control with (issue #11's lost flight).
    guard_threshold : float
        With ``feed_back``: ``CLOEWrapper`` rolls a loaded fit back when its output errors are
        less likely than those of the recursive law run alone by this much (twice the log of the
        likelihood ratio over ``guard_window_s``; :class:`estimators.fit_guard.FitGuard`), and then
        reports fits, not loads them, until one determines more parameters. ``math.inf``: never.
    guard_window_s : float
        The memory of that test, s.

    Raises
    ------
    ValueError
        On a non-positive ``dt``, ``period_s``, ``work_per_step``, ``chunk``, ``iters``,
        ``challenger_cycles``, ``prior_std`` or ``guard_threshold``, a ``first_s`` under two steps,
        a ``guard_window_s`` under one step, or ``gains`` not decreasing in [0, 1) to 0.
    """

    def __init__(
        self,
        *,
        dt: float,
        noise_cov: npt.ArrayLike,
        g_sign: float = -1.0,
        theta0: npt.ArrayLike = 0.0,
        prior_std: float = 30.0,
        first_s: float = 10.0,
        period_s: float = 2.0,
        work_per_step: int = WORK_PER_STEP,
        chunk: int = 50,
        iters: int = 4,
        gains: tuple[float, ...] = CONTINUATION_GAINS,
        challenger_cycles: int = 10,
        tol: float = 0.01,
        chi2_sigmas: float = 3.0,
        feed_back: bool = True,
        load_min_determined: int = 0,
        guard_threshold: float = GUARD_THRESHOLD,
        guard_window_s: float = GUARD_WINDOW_S,
    ) -> None:
        for name, value in (
            ("dt", dt), ("period_s", period_s), ("work_per_step", work_per_step), ("chunk", chunk),
            ("prior_std", prior_std), ("iters", iters), ("challenger_cycles", challenger_cycles),
        ):  # fmt: skip
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be a finite number > 0, got {value!r}")
        if not (np.isfinite(first_s) and first_s >= 2 * dt):
            raise ValueError(f"`first_s` must be at least two steps ({2 * dt} s), got {first_s!r}")
        gains = tuple(float(g) for g in gains)
        if not gains or gains[-1] != 0.0 or any(not 0.0 <= g < 1.0 for g in gains) or any(a <= b for a, b in zip(gains, gains[1:])):
            raise ValueError(f"`gains` must be decreasing in [0, 1) and end with 0, got {gains!r}")
        self.dt, self.g_sign = float(dt), float(g_sign)
        self.noise_cov = np.array(noise_cov, dtype=np.float64)
        self.theta0 = np.broadcast_to(np.asarray(theta0, dtype=np.float64), (N_THETA,)).copy()
        self.prior_std = float(prior_std)
        self._root, self._prior_precision = _whitening_root(self.noise_cov), np.full(N_THETA, 1.0 / self.prior_std**2)  # _fit's, once
        self.first_steps = int(round(first_s / dt))
        self.period_steps = max(1, int(round(period_s / dt)))
        self.work_per_step, self.chunk = int(work_per_step), int(chunk)
        self.iters, self.gains, self.challenger_cycles = int(iters), gains, int(challenger_cycles)
        self.tol, self.chi2_sigmas = float(tol), float(chi2_sigmas)
        self.feed_back = bool(feed_back)
        if int(load_min_determined) != load_min_determined or not 0 <= load_min_determined <= N_THETA:
            raise ValueError(f"`load_min_determined` must be an integer in [0, {N_THETA}], got {load_min_determined!r}")
        self.load_min_determined = int(load_min_determined)
        check_guard_arguments(guard_threshold, guard_window_s, dt)
        self.guard_threshold, self.guard_window_s = float(guard_threshold), float(guard_window_s)
        _load_fit_kernels()
        self._z, self._u, self._n_copied = np.empty((0, N_STATE)), np.empty((0, 2)), 0  # the fit's copy of the flight
        self.reserve(1024)
        self.reset()

    def reset(self) -> None:
        """Forget the flight: no tracks, no accepted fit, the first cycle after ``first_s``."""
        self.fit: FitResult | None = None  # the last accepted fit
        self.fit_n = 0  # measurements it used
        self.incumbent: Track | None = None
        self.challenger: Track | None = None
        self.n_cycles = 0
        self.n_challengers = 0
        self.n_replaced = 0  # challengers that won
        self.n_inconsistent = 0  # cycles whose incumbent failed the chi-square test
        self._cycle: Generator[int, None, bool] | None = None
        self._cycle_n = 0
        self._next_n = self.first_steps
        self._n_copied = 0  # measurements of the flight copied into _z (and their inputs into _u)

    def reserve(self, n: int) -> None:
        """Make room for a flight of ``n`` measurements now, outside the env steps.

        The fit works on its own copy of the flight, which grows by doubling when full (a copy of
        the flight so far, in one step). A user who knows the episode's length (``CLOEWrapper``
        does) reserves it at reset.

        Parameters
        ----------
        n : int
            Measurements to make room for.
        """
        if n <= self._z.shape[0]:
            return
        m = self._n_copied
        self._z, self._u = _grown(self._z, int(n), m), _grown(self._u, int(n), max(m - 1, 0))

    def _copy_flight(self, z: Array, u: Array) -> None:
        """Copy the measurements (and inputs) recorded since the last cycle's start.

        Only the new rows: a copy of the whole flight at every cycle start read up to 0.5 MB of
        cold memory in one step (0.1 ms median, up to 0.4 ms, measured in flights on a loaded
        machine; issue #11's budget). The rows copied before are checked at their last entry, so
        a new flight passed without :meth:`reset` raises.
        """
        n, m = z.shape[0], self._n_copied
        if m and not np.array_equal(z[m - 1], self._z[m - 1]):
            raise ValueError("`z` differs from the flight passed before in its recorded rows: call reset() at a new flight")
        if n > self._z.shape[0]:
            self.reserve(max(n, 2 * self._z.shape[0]))
        self._z[m:n] = z[m:n]
        self._u[max(m - 1, 0) : n - 1] = u[max(m - 1, 0) : n - 1]
        self._n_copied = n

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        if state["_cycle"] is not None:  # a running generator cannot be pickled: the copy reruns that cycle
            state["_cycle"] = None
            state["_next_n"] = state["_cycle_n"]
        return state

    @property
    def theta_std(self) -> Array | None:
        """Standard errors of the accepted fit's parameters (None before the first)."""
        if self.fit is None:
            return None
        return np.sqrt(np.maximum(np.diag(self.fit.covariance)[:N_THETA], 0.0))

    @property
    def n_determined(self) -> int:
        """Parameters the accepted fit determines: standard error under 30 % of the estimate (0 before the first)."""
        if self.fit is None:
            return 0
        return int(np.sum(self.theta_std < DETERMINED_FRACTION * np.abs(self.fit.theta[:N_THETA])))

    @property
    def loads_fit(self) -> bool:
        """Whether the accepted fit is to be loaded into the recursive law (``feed_back`` and the gate)."""
        return self.feed_back and self.fit is not None and self.n_determined >= self.load_min_determined

    def step(self, z: Array, u: Array, theta_recursive: Array) -> bool:
        """Spend one step's work; True if a cycle ended at this step with a fit accepted.

        Parameters
        ----------
        z : array of shape (n, 4)
            The measurements recorded so far, an append-only record: read when a cycle starts,
            when the rows added since the last cycle are copied (the rows before must not change).
        u : array of shape (n - 1, 2)
            The inputs applied between them.
        theta_recursive : array of shape (22,)
            The recursive estimate now (where a new challenger may start).

        Raises
        ------
        ValueError
            If a cycle starts on a ``z`` whose rows copied before changed (a new flight without
            :meth:`reset`).
        """
        if self._cycle is None:
            n = z.shape[0]
            if n < self._next_n:
                return False
            self._copy_flight(z, u)
            self._cycle = self._run_cycle(self._z[:n], self._u[: n - 1], np.array(theta_recursive, dtype=np.float64))
            self._cycle_n = n
        spent = 0
        while spent < self.work_per_step:
            try:
                spent += next(self._cycle)
            except StopIteration as stop:
                self._cycle = None
                self._next_n = self._cycle_n + self.period_steps
                self.n_cycles += 1
                return bool(stop.value)
        return False

    def _continue(self, z: Array, u: Array, fit: FitResult, gain: float) -> Generator[int, None, FitResult]:
        """A few more iterations of ``fit`` on ``z`` with the predictor ``gain``."""
        return _fit(
            z, u, np.array(fit.theta), np.array(fit.x0), dt=self.dt, g_sign=self.g_sign, root=self._root, prior_precision=self._prior_precision,
            prior_mean=self.theta0, iters=self.iters, rcond=PINV_RCOND, chunk=self.chunk, tol=self.tol,
            mu=float(min(fit.mu, 1e2)), gain=float(gain),  # a fit that stalled last cycle (mu at its cap) gets another chance
        )  # fmt: skip

    def _run_cycle(self, z: Array, u: Array, theta_recursive: Array) -> Generator[int, None, bool]:
        """Continue both tracks on ``z``; True if the incumbent is accepted."""
        n = z.shape[0]
        if self.incumbent is not None:
            fit = yield from self._continue(z, u, self.incumbent.fit, 0.0)
            self.incumbent = Track(fit, 0.0, 0.0, self.incumbent.age + 1)
        if self.challenger is None:
            from_prior = self.n_challengers % 2 == 1
            theta = self.theta0 if from_prior else theta_recursive
            x0 = z[0] if self.incumbent is None else self.incumbent.fit.x0
            start = FitResult(theta, np.array(x0), np.full((N_FIT, N_FIT), np.nan), np.inf, 0)
            self.challenger = Track(start, np.nan, self.gains[0], 0)
            self.n_challengers += 1
        ch = self.challenger
        fit = yield from self._continue(z, u, ch.fit, ch.target)
        if np.isfinite(fit.cost):
            if ch.target == 0.0 and (self.incumbent is None or fit.cost < self.incumbent.fit.cost):
                self.n_replaced += self.incumbent is not None
                self.incumbent, self.challenger = Track(fit, 0.0, 0.0, 0), None
            else:
                lower = [g for g in self.gains if g < ch.target]
                self.challenger = Track(fit, ch.target, lower[0] if lower else 0.0, ch.age + 1)
        else:  # its model ran away at this gain: the next cycle starts a new challenger
            self.challenger = None
        if self.challenger is not None and self.challenger.age >= self.challenger_cycles:
            self.challenger = None
        inc = self.incumbent
        if inc is None:
            return False
        if not (self._consistent(inc.fit, n) and np.all(np.isfinite(inc.fit.covariance))):
            self.n_inconsistent += 1
            return False
        self.fit, self.fit_n = inc.fit, n
        return True

    def _consistent(self, fit: FitResult, n: int) -> bool:
        """The fit's cost of ``n`` measurements is chi-square consistent with the noise R."""
        dof = N_STATE * n - N_FIT
        return bool(np.isfinite(fit.cost) and fit.cost <= dof + self.chi2_sigmas * np.sqrt(2.0 * max(dof, 1)))
