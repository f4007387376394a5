"""Cramer-Rao bound (CRB) of output-error identification with the applied input known.

Contents
--------
- :func:`output_sensitivities` -- ``S_k = d x_k / d Theta`` (and optionally ``d x_k / d x_0``)
  along a recorded trajectory, shape ``(T, 4, q)``.
- :func:`cramer_rao_bound` -- offline CRB of a recorded flight, a :class:`CRBResult`.
- :class:`CRBAccumulator` -- the same, streaming and batched: one cheap :meth:`~CRBAccumulator.update`
  per step, :meth:`~CRBAccumulator.crb_std` and :meth:`~CRBAccumulator.relative_crb_pct` at any time.
- :func:`covariance_from_root` -- the (pseudo-)inverse of a Fisher matrix, from its square root,
  in relative coordinates.
- :func:`identifiable_directions` -- the eigen-decomposition of a flight's relative Fisher
  information of the model parameters (initial state marginalised): which combinations of the
  parameters the data determine, and how well.
- :class:`CRBResult`, :func:`check_noise_cov`.

The measurement model is the environment's: ``z_k = x_k(Theta) + omega_k``, ``omega_k ~ N(0, R)``,
the input ``u_k`` (deg) known and held over ``[t_k, t_k + dt]``, ``x_{k+1} = F_RK4(x_k, u_k,
Theta)``. The input is treated as given: when it is computed by feedback from past measurements
(LQR on z) the likelihood still factorises as ``prod_k N(z_k; x_k(Theta; u_{<k}), R)``, so the
Fisher information of a run is

.. math::  \\mathcal I = \\sum_k S_k^\\top R^{-1} S_k,\\qquad S_k = \\partial x_k / \\partial\\Theta,

and the CRB of an unbiased estimator is ``diag(I^-1)`` (on a pseudo-inverse where directions are
unidentifiable; see :func:`covariance_from_root`). This is the information of the realised run
(the expectation over noise of the Fisher matrix is not taken).

The sensitivity is the **exact derivative of the RK4 map** that simulates the data (the discrete
sensitivity, differentiated stage by stage with ``u`` held), not an RK4 integration of the
continuous sensitivity equation ``dS/dt = (df/dx) S + Phi(x, u)^T`` of DESIGN.md; the two agree
to O(dt^4), and the discrete one matches finite differences of ``f16_env.dynamics.rk4_step`` to
rounding (``tests/test_crb.py``). The step and its sensitivity are the kernel
:func:`estimators.sensitivity.rk4_step_sensitivity` (``z = [Theta, x_0]``), shared with the joint
EKF of :mod:`estimators.ekf_models`: each stage uses the case-E regressor ``Phi^T`` and
``df/dx`` of the model of :mod:`f16_env.dynamics`.

References
----------
.. [1] L. Ljung, "System Identification: Theory for the User", 2nd ed., 1999, §7.4 and §9.3
       (the asymptotic covariance of prediction-error / output-error estimates).
.. [2] E. Walter and L. Pronzato, "Identification of Parametric Models from Experimental Data",
       Springer 1997, ch. 6 (Fisher information from output sensitivities, identifiability).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numba
import numpy as np
import numpy.typing as npt

from estimators.bases import get_basis
from estimators.sensitivity import rk4_step_sensitivity, sensitivity_work
from f16_env.config import noise_covariance
from f16_env.model import G_SIGN_DEFAULT, N_STATE, THETA_TRUE

__all__ = [
    "CRBResult",
    "CRBAccumulator",
    "cramer_rao_bound",
    "output_sensitivities",
    "covariance_from_root",
    "identifiable_directions",
    "check_noise_cov",
]


# ---- numba kernels -----------------------------------------------------------------------------
@numba.njit(cache=True)
def _add_information(S, l_t, root, w):
    """Square-root information update: root <- triangular factor of [root; L^T S] (Householder).

    ``root`` is upper triangular (q, q) with ``root^T root = sum_k S_k^T R^-1 S_k``; ``l_t`` is
    ``L^T`` with ``R^-1 = L L^T``; ``w`` (4, q) is work. Keeping the factor instead of the Fisher
    matrix keeps the condition number from being squared: on this model the relative Fisher
    matrix spans ~14 decades, at the edge of double precision.
    """
    q = S.shape[1]
    m = S.shape[0]
    for i in range(m):
        for c in range(q):
            acc = 0.0
            for j in range(m):
                acc += l_t[i, j] * S[j, c]
            w[i, c] = acc
    for j in range(q):
        norm2 = root[j, j] * root[j, j]
        for i in range(m):
            norm2 += w[i, j] * w[i, j]
        if norm2 == 0.0:
            continue
        alpha = -math.sqrt(norm2) if root[j, j] >= 0.0 else math.sqrt(norm2)
        v0 = root[j, j] - alpha
        vnorm2 = v0 * v0
        for i in range(m):
            vnorm2 += w[i, j] * w[i, j]
        if vnorm2 == 0.0:
            continue
        for c in range(j, q):
            dot = v0 * root[j, c]
            for i in range(m):
                dot += w[i, j] * w[i, c]
            d = 2.0 * dot / vnorm2
            root[j, c] -= d * v0
            if c != j:
                for i in range(m):
                    w[i, c] -= d * w[i, j]
        for i in range(m):
            w[i, j] = 0.0


@numba.njit(cache=True)
def _batch_update(x, u, dt, theta, g_sign, l_t, S, root):
    n, q = S.shape[0], S.shape[2]
    shared = theta.shape[0] == 1
    work = sensitivity_work(q)
    x_next = np.empty(N_STATE)
    m = np.empty((N_STATE, q))
    for b in range(n):
        th = theta[0] if shared else theta[b]
        rk4_step_sensitivity(x[b], u[b], th, dt, g_sign, S[b], q, -1, 0, x_next, work)  # z = [Theta, x0]
        _add_information(S[b], l_t, root[b], m)


@numba.njit(cache=True)
def _trajectory(states, inputs, dt, th, g_sign, S, sens):
    """Sensitivities along a recorded trajectory: sens[k] = S_k, starting from S (= S_0)."""
    q = S.shape[1]
    work = sensitivity_work(q)
    x_next = np.empty(N_STATE)
    sens[0] = S
    for k in range(states.shape[0] - 1):
        rk4_step_sensitivity(states[k], inputs[k], th, dt, g_sign, S, q, -1, 0, x_next, work)  # z = [Theta, x0]
        sens[k + 1] = S


# ---- checks ------------------------------------------------------------------------------------
def check_noise_cov(noise_cov: npt.ArrayLike) -> np.ndarray:
    """Return the 4x4 measurement covariance R from a scalar (c I), a 4-vector (diagonal) or a 4x4.

    Parameters
    ----------
    noise_cov : float, array (4,) or array (4, 4)
        The measurement covariance R.

    Raises
    ------
    ValueError
        If ``noise_cov`` has another shape or is not symmetric positive definite (the CRB needs
        ``R^-1``: a noise-free sensor carries infinite information).
    """
    return noise_covariance(noise_cov, definite=True)  # one rule for the package


def _check_positive_dt(dt: float) -> float:
    if not (isinstance(dt, (int, float, np.floating)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"`dt` must be a finite float > 0 (s), got {dt!r}")
    return float(dt)


def _param_scale(theta: np.ndarray, n_x0: int) -> np.ndarray:
    scale = np.abs(theta).astype(float)
    scale[scale == 0.0] = 1.0
    return np.concatenate([scale, np.ones(scale.shape[:-1] + (n_x0,))], axis=-1)


_NULL_TOL: Final = 1e-6  # squared projection on a dropped direction that marks a parameter unidentified


# ---- covariance --------------------------------------------------------------------------------
def covariance_from_root(
    root: npt.ArrayLike, scale: npt.ArrayLike, rcond: float = 1e-12
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """CRB covariance from a square-root information matrix, in relative coordinates, batched.

    ``root`` is any matrix with ``root^T root = I`` (the Fisher information), e.g. the triangular
    factor kept by :class:`CRBAccumulator`. With ``D = diag(scale)`` the SVD
    ``root D = U diag(s) V^T`` gives the relative Fisher matrix ``D I D = V diag(s^2) V^T``
    without squaring its condition number; singular values below ``rcond * max`` count as
    unidentifiable directions and are dropped (the pseudo-inverse), and the covariance is
    ``D V diag(1/s^2) V^T D`` (``= I^-1`` when ``I`` is regular). Note that the pseudo-inverse
    reports only the identifiable part of a parameter's variance: a parameter that loads on a
    dropped direction has in truth an infinite bound, flagged in ``unidentified`` (the CRB
    functions report ``inf`` for it).

    Parameters
    ----------
    root : array of shape (..., m, q)
        Square-root information (m >= 1 rows).
    scale : array of shape (..., q) or (q,)
        Positive scale per parameter (``|Theta_i|``; 1 for initial states).
    rcond : float
        Relative singular-value cut-off.

    Returns
    -------
    covariance : array of shape (..., q, q)
    rank : int array of shape (...)
        Number of directions kept.
    rel_std : array of shape (..., q)
        Relative 1-sigma ``1/s`` of each direction, ascending (``inf`` for dropped ones).
    directions : array of shape (..., q, q)
        The matching unit directions in relative coordinates (columns).
    unidentified : bool array of shape (..., q)
        Parameters with a component (squared > 1e-6) on a dropped direction: their true bound
        is infinite, whatever the pseudo-inverse's diagonal says.
    """
    root = np.asarray(root, dtype=float)
    q = root.shape[-1]
    scale = np.broadcast_to(np.asarray(scale, dtype=float), root.shape[:-2] + (q,))
    _, s, vt = np.linalg.svd(root * scale[..., None, :], full_matrices=True)
    if s.shape[-1] < q:  # fewer rows than parameters: the rest is unidentified
        s = np.concatenate([s, np.zeros(s.shape[:-1] + (q - s.shape[-1],))], axis=-1)
    keep = s > rcond * s[..., :1]
    inv_s2 = np.where(keep, 1.0 / np.where(keep, s, 1.0) ** 2, 0.0)
    v = np.swapaxes(vt, -1, -2)
    cov = np.einsum("...ik,...k,...jk->...ij", v, inv_s2, v)
    cov = scale[..., :, None] * cov * scale[..., None, :]
    rel_std = np.where(keep, 1.0 / np.where(keep, s, 1.0), np.inf)
    null_load = np.einsum("...ik,...k->...i", v**2, (~keep).astype(float))  # |projection on dropped|^2
    return cov, keep.sum(axis=-1), rel_std[..., ::-1], v[..., ::-1], null_load > _NULL_TOL


def _weak_directions(rel_std, directions, names, threshold_pct, top=3):
    out = []
    for k in range(rel_std.size):
        std_pct = 100.0 * rel_std[k]
        if std_pct < threshold_pct:
            continue
        vec = directions[:, k]
        order = np.argsort(-np.abs(vec))[:top]
        out.append({"std_pct": float(std_pct), "components": [(names[i], float(vec[i])) for i in order]})
    return sorted(out, key=lambda d: -d["std_pct"])


@dataclass(frozen=True)
class CRBResult:
    """The CRB of one run.

    Attributes
    ----------
    fisher : ndarray (q, q)
        Fisher information ``sum_k S_k^T R^-1 S_k`` (q = 22, or 26 with the initial state).
    covariance : ndarray (q, q)
        Its (pseudo-)inverse, see :func:`covariance_from_root`.
    std : ndarray (q,)
        CRB 1-sigma per parameter (units of the parameter; rad, rad/s for initial states).
    relative_std_pct : ndarray (p,)
        ``100 std_i / |Theta_i|`` for the estimated model parameters (``inf`` where unidentified).
    rank : int
        Number of identifiable directions kept (q when the Fisher matrix is regular).
    names : tuple of str
        Names of the estimated parameters (then ``x0_beta`` ... with the initial state).
    weak_directions : list of dict
        Directions in relative coordinates whose relative 1-sigma exceeds the threshold,
        worst first: ``{"std_pct": float, "components": [(name, weight), ...]}`` (the three
        largest entries of the unit direction; ``inf`` for unidentifiable ones).
    n_samples : int
        Number of measurements used.
    """

    fisher: np.ndarray
    covariance: np.ndarray
    std: np.ndarray
    relative_std_pct: np.ndarray
    rank: int
    names: tuple[str, ...]
    weak_directions: list
    n_samples: int

    @property
    def median_relative_pct(self) -> float:
        """Median of :attr:`relative_std_pct`."""
        return float(np.median(self.relative_std_pct))


# ---- public API ----------------------------------------------------------------------------------
def _prepare(states, inputs, dt, theta, basis):
    states = np.ascontiguousarray(states, dtype=np.float64)
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != N_STATE or states.shape[0] < 1:
        raise ValueError(f"`states` must have shape (T, 4) with T >= 1, got {states.shape}")
    if inputs.shape != (states.shape[0], basis.input_dim):
        raise ValueError(f"`inputs` must have shape ({states.shape[0]}, {basis.input_dim}), got {inputs.shape}")
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(inputs))):
        raise ValueError("`states` and `inputs` must be finite")
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    if theta.shape != (basis.n_params,) or not np.all(np.isfinite(theta)):
        raise ValueError(f"`theta` must be finite with shape ({basis.n_params},), got {theta.shape}")
    return states, inputs, _check_positive_dt(dt), theta


def output_sensitivities(
    states: npt.ArrayLike,
    inputs: npt.ArrayLike,
    dt: float,
    theta: npt.ArrayLike = THETA_TRUE,
    g_sign: float = G_SIGN_DEFAULT,
    include_initial_state: bool = False,
) -> np.ndarray:
    """Output sensitivities ``S_k = d x_k / d Theta`` along a recorded trajectory (exact for RK4).

    Parameters
    ----------
    states : array of shape (T, 4)
        The trajectory ``x_0 .. x_{T-1}`` (rad, rad/s) -- the true states for the CRB.
    inputs : array of shape (T, input_dim)
        ``u_k`` (deg), held over ``[t_k, t_k + dt]`` (the last row is not used).
    dt : float
        Step in s.
    theta : array of shape (p,)
        Parameters at which to differentiate (default ``THETA_TRUE``).
    g_sign : float
        Sign of g (-1 default, +1 literal).
    include_initial_state : bool
        Append ``d x_k / d x_0`` (4 columns).

    Returns
    -------
    array of shape (T, 4, q)
        ``q = p`` or ``p + 4``; ``S_0 = 0`` (or ``[0 | I]``).

    Raises
    ------
    ValueError
        On wrong shapes, non-finite data, ``dt <= 0`` or a bad ``g_sign``.
    """
    basis = get_basis("E", g_sign=g_sign)
    states, inputs, dt, theta = _prepare(states, inputs, dt, theta, basis)
    p = basis.n_params
    q = p + (N_STATE if include_initial_state else 0)
    s0 = np.zeros((N_STATE, q))
    if include_initial_state:
        s0[:, p:] = np.eye(N_STATE)
    sens = np.empty((states.shape[0], N_STATE, q))
    _trajectory(states, inputs, dt, theta, basis.g_sign, s0, sens)
    return sens


def cramer_rao_bound(
    states: npt.ArrayLike,
    inputs: npt.ArrayLike,
    dt: float,
    theta: npt.ArrayLike = THETA_TRUE,
    g_sign: float = G_SIGN_DEFAULT,
    noise_cov: npt.ArrayLike = 0.1,
    include_initial_state: bool = False,
    *,
    free: npt.ArrayLike | None = None,
    rcond: float = 1e-12,
    weak_threshold_pct: float = 100.0,
) -> CRBResult:
    """Cramer-Rao bound of output-error identification of a recorded flight, input known.

    Every state ``x_0 .. x_{T-1}`` is taken as measured once, ``z_k = x_k + omega_k``.

    Parameters
    ----------
    states, inputs, dt, theta, g_sign, include_initial_state
        As in :func:`output_sensitivities`. With ``include_initial_state`` the initial state is
        estimated too (otherwise it is taken as known), which widens the bound.
    noise_cov : float, array of shape (4,) or (4, 4)
        Measurement covariance R (scalar c means c I), positive definite.
    free : sequence of int, optional
        Indices (Table II order) of the parameters to estimate; the others are taken as known.
        Default: all 22.
    rcond : float
        Relative singular-value cut-off of the pseudo-inverse (see :func:`covariance_from_root`).
    weak_threshold_pct : float
        Report directions whose relative 1-sigma exceeds this (in %).

    Returns
    -------
    CRBResult

    Examples
    --------
    >>> import numpy as np
    >>> from f16_env.dynamics import rk4_step
    >>> x, u = np.zeros((1, 4)), np.zeros((1, 2))
    >>> xs, us = [], []
    >>> for k in range(500):
    ...     u = np.array([[5 * np.sin(0.05 * k), 5 * np.cos(0.03 * k)]])
    ...     xs.append(x[0]); us.append(u[0]); x = rk4_step(x, u, 0.01, THETA_TRUE, -1.0)
    >>> res = cramer_rao_bound(np.array(xs), np.array(us), 0.01, noise_cov=0.1)
    >>> res.std.shape, res.relative_std_pct.shape
    ((22,), (22,))
    """
    basis = get_basis("E", g_sign=g_sign)
    l_t = np.linalg.cholesky(np.linalg.inv(check_noise_cov(noise_cov))).T  # R^-1 = L L^T
    sens = output_sensitivities(states, inputs, dt, theta, g_sign, include_initial_state)
    theta = np.asarray(theta, dtype=float)
    p_all = basis.n_params
    n_x0 = N_STATE if include_initial_state else 0
    if free is None:
        free_idx = np.arange(p_all)
    else:
        free_idx = np.asarray(free)
        if (
            free_idx.ndim != 1 or free_idx.size == 0 or free_idx.dtype.kind not in "iu"
            or np.unique(free_idx).size != free_idx.size or free_idx.min() < 0 or free_idx.max() >= p_all
        ):  # fmt: skip
            raise ValueError(f"`free` must be distinct integer indices in [0, {p_all}), got {free!r}")
    cols = np.concatenate([free_idx, p_all + np.arange(n_x0)])
    sens = sens[:, :, cols]
    whitened = np.einsum("ij,kjb->kib", l_t, sens).reshape(-1, sens.shape[2])  # (4T, q)
    root = np.linalg.qr(whitened, mode="r")  # root^T root = sum_k S_k^T R^-1 S_k
    scale = _param_scale(theta[free_idx], n_x0)
    cov, rank, rel_std, directions, unidentified = covariance_from_root(root, scale, rcond)
    std = np.where(unidentified, np.inf, np.sqrt(np.maximum(np.diag(cov), 0.0)))
    p = free_idx.size
    names = tuple(basis.param_names[i] for i in free_idx) + ("x0_beta", "x0_phi", "x0_p_s", "x0_r_s")[:n_x0]
    weak = _weak_directions(rel_std, directions, names, weak_threshold_pct)
    return CRBResult(
        fisher=root.T @ root,
        covariance=cov,
        std=std,
        relative_std_pct=100.0 * std[:p] / scale[:p],
        rank=int(rank),
        names=names,
        weak_directions=weak,
        n_samples=int(sens.shape[0]),
    )


def identifiable_directions(
    fisher: npt.ArrayLike,
    theta: npt.ArrayLike = THETA_TRUE,
    *,
    rcond: float = 1e-13,
) -> tuple[np.ndarray, np.ndarray]:
    """Identifiable directions of the model parameters: eigenvectors of the relative Fisher information.

    ``fisher`` is the information of ``[Theta (p), nuisance (q - p)]`` (e.g.
    :attr:`CRBResult.fisher` with the initial state estimated, q = 26). The nuisance block is
    marginalised by the Schur complement and the rest scaled by ``D = diag(|Theta_i|)``:

    .. math::  \\mathcal I_\\Theta = I_{pp} - I_{pn} I_{nn}^{-1} I_{np}, \\qquad
               D \\mathcal I_\\Theta D = V \\operatorname{diag}(\\lambda) V^\\top,       (1)

    so that direction ``v_k`` (a unit vector of relative errors ``(theta_hat - Theta) / |Theta|``)
    has the relative CRB 1-sigma ``1 / sqrt(lambda_k)``: ``inv(I_Theta)`` is the parameter block
    of ``inv(fisher)``, and along ``v_k`` the CRB is diagonal. Eigenvalues below ``rcond`` times
    the largest are taken as 0 (``inf`` sigma): on this model the relative spectrum spans ~14
    decades, so the weakest directions are at the edge of double precision, while those under
    30 % (``lambda > 11``) are exact to rounding.

    Parameters
    ----------
    fisher : array_like of shape (q, q)
        Symmetric Fisher information, q >= p (the first p rows and columns are ``Theta``).
    theta : array_like of shape (p,)
        The parameters of the scaling (``THETA_TRUE``); a zero entry is scaled by 1.
    rcond : float, default 1e-13
        Relative eigenvalue cut-off.

    Returns
    -------
    rel_std : ndarray of shape (p,)
        Relative CRB 1-sigma of each direction (a fraction; ``inf`` where unidentified), ascending.
    directions : ndarray of shape (p, p)
        The matching unit directions, columns, in relative coordinates.

    Raises
    ------
    ValueError
        If ``fisher`` is not square with at least ``p`` rows, or not finite.

    Examples
    --------
    >>> import numpy as np
    >>> s, v = identifiable_directions(np.diag([1e4, 4.0, 0.0]), [1.0, 1.0], rcond=1e-13)
    >>> s.round(3).tolist(), np.abs(v[:, 0]).tolist()
    ([0.01, 0.5], [1.0, 0.0])
    """
    F = np.asarray(fisher, dtype=np.float64)
    th = np.asarray(theta, dtype=np.float64)
    p = th.shape[0]
    if th.ndim != 1 or F.ndim != 2 or F.shape[0] != F.shape[1] or F.shape[0] < p or not np.all(np.isfinite(F)):
        raise ValueError(f"`fisher` must be a finite square array of at least ({p}, {p}) like `theta`, got shape {F.shape}")
    F = 0.5 * (F + F.T)
    marginal = F[:p, :p]
    if F.shape[0] > p:  # (1): the information left on Theta once the nuisance is estimated too
        marginal = marginal - F[:p, p:] @ np.linalg.pinv(F[p:, p:], hermitian=True) @ F[p:, :p]
    scale = np.abs(th)
    scale[scale == 0.0] = 1.0
    lam, v = np.linalg.eigh(scale[:, None] * marginal * scale[None, :])  # (1), ascending
    lam, v = lam[::-1], v[:, ::-1]  # largest information (smallest sigma) first
    keep = lam > rcond * max(lam[0], 0.0)
    rel_std = np.where(keep, 1.0 / np.sqrt(np.where(keep, lam, 1.0)), np.inf)
    return rel_std, v


class CRBAccumulator:
    """Streaming, batched Fisher information of output-error identification (input known).

    Call :meth:`update` once per environment step with the state the step starts from and the
    input held over it: the sensitivities are advanced through the RK4 step and the new
    measurement's information ``S^T R^-1 S`` is added, kept as a triangular square root of the
    Fisher matrix (Householder update, so that the ~14 decades of its relative spectrum survive
    double precision). A few microseconds per step and row for 22 parameters (numba). The rows are independent (sub-environments); reset rows with a mask.

    Parameters
    ----------
    n_batch : int
        Number of rows.
    dt : float
        Step in s.
    theta : array of shape (p,) or (n_batch, p)
        Parameters at which the sensitivities are evaluated (``THETA_TRUE`` for the true CRB;
        a wrapper would pass its estimate, see :meth:`set_theta`).
    noise_cov : float, array of shape (4,) or (4, 4)
        Measurement covariance R.
    g_sign : float
        Sign of g.
    include_initial_state : bool
        Also estimate the initial state (4 more columns); the measurement at reset then counts.

    Attributes
    ----------
    S : ndarray (n_batch, 4, q)
        Current sensitivities.
    root : ndarray (n_batch, q, q)
        Upper-triangular square-root information, ``root^T root = fisher``.
    n_samples : ndarray of int (n_batch,)
        Measurements counted per row.
    """

    def __init__(
        self,
        n_batch: int,
        dt: float,
        theta: npt.ArrayLike = THETA_TRUE,
        noise_cov: npt.ArrayLike = 0.1,
        g_sign: float = G_SIGN_DEFAULT,
        include_initial_state: bool = False,
    ) -> None:
        if isinstance(n_batch, bool) or not isinstance(n_batch, (int, np.integer)) or n_batch < 1:
            raise ValueError(f"`n_batch` must be a positive integer, got {n_batch!r}")
        self.n_batch = int(n_batch)
        self.dt = _check_positive_dt(dt)
        self.basis = get_basis("E", g_sign=g_sign)
        self.noise_cov = check_noise_cov(noise_cov)
        self._l_t = np.ascontiguousarray(np.linalg.cholesky(np.linalg.inv(self.noise_cov)).T)  # R^-1 = L L^T
        self.include_initial_state = bool(include_initial_state)
        self.n_params = self.basis.n_params
        self.n_total = self.n_params + (N_STATE if self.include_initial_state else 0)
        self.names = tuple(self.basis.param_names) + (
            ("x0_beta", "x0_phi", "x0_p_s", "x0_r_s") if self.include_initial_state else ()
        )
        self.set_theta(theta)
        self.S = np.zeros((self.n_batch, N_STATE, self.n_total))
        self.root = np.zeros((self.n_batch, self.n_total, self.n_total))
        self.n_samples = np.zeros(self.n_batch, dtype=np.int64)
        self.reset()

    def set_theta(self, theta: npt.ArrayLike) -> None:
        """Set the parameters at which later steps are linearised, shape ``(p,)`` or ``(n_batch, p)``.

        Raises
        ------
        ValueError
            On a wrong shape or non-finite entries.
        """
        th = np.ascontiguousarray(np.atleast_2d(np.asarray(theta, dtype=np.float64)))
        if th.ndim != 2 or th.shape[1] != self.n_params or th.shape[0] not in (1, self.n_batch):
            raise ValueError(f"`theta` must have shape ({self.n_params},) or ({self.n_batch}, {self.n_params}), got {th.shape}")
        if not np.all(np.isfinite(th)):
            raise ValueError("`theta` must be finite")
        self.theta = th

    def reset(self, mask: npt.ArrayLike | None = None) -> None:
        """Restart the rows in ``mask`` (default all) at a new initial state (S_0, one measurement).

        Raises
        ------
        ValueError
            If ``mask`` does not have shape ``(n_batch,)``.
        """
        rows = np.ones(self.n_batch, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if rows.shape != (self.n_batch,):
            raise ValueError(f"`mask` must have shape ({self.n_batch},), got {rows.shape}")
        self.S[rows] = 0.0
        self.root[rows] = 0.0
        if self.include_initial_state:
            p = self.n_params
            self.S[rows, :, p:] = np.eye(N_STATE)
            self.root[np.ix_(rows, range(p, self.n_total), range(p, self.n_total))] = self._l_t  # z_0
        self.n_samples[rows] = 1

    def update(self, x: npt.ArrayLike, u: npt.ArrayLike) -> None:
        """Advance the sensitivities through one RK4 step and add the new measurement's information.

        Parameters
        ----------
        x : array of shape (n_batch, 4)
            State at the start of the step (the true state for the true CRB, or an estimate).
        u : array of shape (n_batch, input_dim)
            Input held over the step (deg).

        Raises
        ------
        ValueError
            On wrong shapes or non-finite values.
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        if x.shape != (self.n_batch, N_STATE):
            raise ValueError(f"`x` must have shape ({self.n_batch}, 4), got {x.shape}")
        if u.shape != (self.n_batch, self.basis.input_dim):
            raise ValueError(f"`u` must have shape ({self.n_batch}, {self.basis.input_dim}), got {u.shape}")
        if not math.isfinite(x.sum() + u.sum()):
            raise ValueError("`x` and `u` must be finite")
        _batch_update(x, u, self.dt, self.theta, self.basis.g_sign, self._l_t, self.S, self.root)
        self.n_samples += 1

    def _scale(self) -> np.ndarray:
        n_x0 = self.n_total - self.n_params
        return np.broadcast_to(_param_scale(self.theta, n_x0), (self.n_batch, self.n_total))

    @property
    def fisher(self) -> np.ndarray:
        """Accumulated Fisher information ``sum_k S_k^T R^-1 S_k``, shape ``(n_batch, q, q)``."""
        return np.einsum("bki,bkj->bij", self.root, self.root)

    def covariance(self, rcond: float = 1e-12) -> np.ndarray:
        """CRB covariance (pseudo-inverse of the Fisher matrix), shape ``(n_batch, q, q)``.

        See :func:`covariance_from_root` for ``rcond`` and the relative scaling.
        """
        return covariance_from_root(self.root, self._scale(), rcond)[0]

    def crb_std(self, rcond: float = 1e-12) -> np.ndarray:
        """CRB 1-sigma per parameter, shape ``(n_batch, q)`` (units; ``inf`` where unidentified)."""
        cov, _, _, _, unidentified = covariance_from_root(self.root, self._scale(), rcond)
        std = np.sqrt(np.maximum(np.diagonal(cov, axis1=-2, axis2=-1), 0.0))
        return np.where(unidentified, np.inf, std)

    def relative_crb_pct(self, rcond: float = 1e-12) -> np.ndarray:
        """CRB 1-sigma in % of ``|Theta_i|`` (the linearisation point), shape ``(n_batch, p)``."""
        p = self.n_params
        return 100.0 * self.crb_std(rcond)[:, :p] / self._scale()[:, :p]
