"""A batched extended Kalman filter (EKF), free of Gymnasium, in the style of filterpy.

Contents
--------
- :class:`ProcessModel` -- the protocol a process model follows (``propagate(x, u, dt)``).
- :class:`LinearProcessModel` -- ``x_{k+1} = F x_k + B u_k`` (tests, smoother checks).
- :class:`FunctionProcessModel` -- a process model from two callables (transition, Jacobian).
- :class:`BatchEKF` -- the filter: separate :meth:`~BatchEKF.predict` and
  :meth:`~BatchEKF.update` (and :meth:`~BatchEKF.predict_update`, both in one call), with the
  filterpy attributes ``x P F Q H R y S K``, the copies ``x_prior P_prior x_post P_post``, and
  Schmidt consider states (:attr:`~BatchEKF.frozen`).
- :class:`FilterDivergenceError` -- raised when the filter produces a non-finite number.
- :func:`check_covariance` -- shape / symmetry / semi-definiteness check naming the argument.

Every array carries a leading batch axis: ``x`` is ``(n_batch, dim_x)``, ``P`` is
``(n_batch, dim_x, dim_x)``. ``Q``, ``R`` and ``H`` are shared by the whole batch. A single
filter is a batch of one; the numerics of predict and update are numba kernels (written as
loops: O(m d^2) for the update, selection matrices H and random-walk rows of F exploited), so a
predict + update of the 26-state joint F-16 filter costs about 20 us and of the 4-state one
about 10 us on this project's 2-core machine (``benchmarks/bench_kalman.py --speed`` gives the
wrapper figures).

Divergence policy: the filter **raises** :class:`FilterDivergenceError` as soon as ``x`` or
``P`` would become non-finite (or the innovation covariance ``S`` stops being positive
definite); the state it held before the failing call is kept, so the caller can inspect or
reset it. It never returns NaN silently.

References
----------
.. [1] R. Labbe, "Kalman and Bayesian Filters in Python", 2020 (filterpy), ch. 7 and 11.
.. [2] D. Simon, "Optimal State Estimation", Wiley 2006, eqs. (5.19) and (13.43)-(13.47).
.. [3] R. S. Bucy and P. D. Joseph, "Filtering for Stochastic Processes with Applications to
       Guidance", 1968 (the Joseph form of the covariance update).
"""

from __future__ import annotations

import math
from typing import Callable, Protocol

import numba
import numpy as np
import numpy.typing as npt

__all__ = [
    "ProcessModel",
    "LinearProcessModel",
    "FunctionProcessModel",
    "BatchEKF",
    "FilterDivergenceError",
    "check_covariance",
]

Array = npt.NDArray[np.float64]


class FilterDivergenceError(FloatingPointError):
    """The filter produced a non-finite state or covariance, or a singular innovation covariance."""


def check_covariance(
    value: npt.ArrayLike, name: str, dim: int, *, definite: bool = False, batch: int | None = None
) -> Array:
    """Return ``value`` as a float64 covariance, raising unless it is a valid one.

    Parameters
    ----------
    value : array_like of shape (dim, dim), or (batch, dim, dim) when ``batch`` is given
        The candidate covariance.
    name : str
        The argument's name, used in the error messages (e.g. ``"Q"``).
    dim : int
        The required size.
    definite : bool, default False
        Require positive definiteness instead of semi-definiteness.
    batch : int or None
        When given, a stack of ``batch`` matrices is accepted as well (returned as is), and a
        single matrix is returned with shape ``(dim, dim)``.

    Returns
    -------
    ndarray of shape (dim, dim) or (batch, dim, dim)

    Raises
    ------
    ValueError
        On a wrong shape, non-finite entries, asymmetry (beyond 1e-9 relative) or a negative
        eigenvalue (beyond rounding).
    """
    m = np.array(value, dtype=np.float64)
    shapes = [(dim, dim)] + ([(batch, dim, dim)] if batch is not None else [])
    if m.shape not in shapes:
        allowed = " or ".join(str(s) for s in shapes)
        raise ValueError(f"`{name}` must have shape {allowed}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"`{name}` must be finite, got non-finite entries")
    scale = max(float(np.max(np.abs(m))), 1e-300)
    asym = float(np.max(np.abs(m - np.swapaxes(m, -1, -2))))
    if asym > 1e-9 * scale:
        raise ValueError(f"`{name}` must be symmetric, got max |{name} - {name}^T| = {asym:.3g}")
    eig_min = float(np.min(np.linalg.eigvalsh(m)))
    kind = "positive definite" if definite else "positive semi-definite"
    if (definite and eig_min <= 0.0) or eig_min < -1e-12 * scale * dim:
        raise ValueError(f"`{name}` must be {kind}, got smallest eigenvalue {eig_min:.3g}")
    return m


class ProcessModel(Protocol):
    """What :class:`BatchEKF` needs from a process model.

    Attributes
    ----------
    dim_x : int
        State size.
    dim_u : int
        Size of the exogenous input the model is driven by (0 for none).

    Notes
    -----
    A model may also offer ``propagate_into(x, u, dt, x_out, F_out)``: the same without checks,
    writing into the given C-contiguous float64 arrays. :class:`BatchEKF` then uses it on its
    hot path (``u`` is checked for shape only; a non-finite ``u`` is caught afterwards).

    A model whose last states are random walks (rows of ``F`` equal to the identity, e.g. the
    parameters of an augmented state) may declare ``n_dynamic``, the number of leading states
    with other dynamics; the filter then skips the identity rows in ``F P F^T``.
    """

    dim_x: int
    dim_u: int

    def propagate(self, x: Array, u: Array, dt: float) -> tuple[Array, Array]:
        """Advance the mean one step and return the transition Jacobian.

        Parameters
        ----------
        x : ndarray of shape (n_batch, dim_x)
        u : ndarray of shape (n_batch, dim_u)
            Input held over the step.
        dt : float
            Step, s.

        Returns
        -------
        x_next : ndarray of shape (n_batch, dim_x)
        F : ndarray of shape (n_batch, dim_x, dim_x)
            ``d x_next / d x``.
        """
        ...


class LinearProcessModel:
    """The linear model ``x_{k+1} = F x_k + B u_k`` (``dt`` is ignored: F, B are discrete).

    Parameters
    ----------
    F : array_like of shape (dim_x, dim_x)
        Discrete transition matrix.
    B : array_like of shape (dim_x, dim_u), optional
        Discrete input matrix; none means ``dim_u = 0``.
    """

    def __init__(self, F: npt.ArrayLike, B: npt.ArrayLike | None = None) -> None:
        F = np.array(F, dtype=np.float64)
        if F.ndim != 2 or F.shape[0] != F.shape[1]:
            raise ValueError(f"`F` must be a square matrix, got shape {F.shape}")
        B = np.zeros((F.shape[0], 0)) if B is None else np.array(B, dtype=np.float64)
        if B.ndim != 2 or B.shape[0] != F.shape[0]:
            raise ValueError(f"`B` must have shape ({F.shape[0]}, dim_u), got {B.shape}")
        self.F, self.B = F, B
        self.dim_x, self.dim_u = F.shape[0], B.shape[1]

    def propagate(self, x: Array, u: Array, dt: float) -> tuple[Array, Array]:
        """Advance ``x`` one step: ``x F^T + u B^T`` and the (constant) Jacobian ``F``.

        Parameters
        ----------
        x : ndarray of shape (n_batch, dim_x)
        u : ndarray of shape (n_batch, dim_u)
        dt : float
            Ignored (F and B are discrete).

        Returns
        -------
        x_next : ndarray of shape (n_batch, dim_x)
        F : ndarray of shape (n_batch, dim_x, dim_x)
        """
        x_next = x @ self.F.T + u @ self.B.T
        return x_next, np.broadcast_to(self.F, (x.shape[0],) + self.F.shape)


class FunctionProcessModel:
    """A process model from a transition function and its Jacobian.

    Parameters
    ----------
    fx : callable ``(x (n, dim_x), u (n, dim_u), dt) -> (n, dim_x)``
        Transition over one step with ``u`` held.
    F_jacobian : callable ``(x, u, dt) -> (n, dim_x, dim_x)``
        Its Jacobian with respect to ``x``.
    dim_x, dim_u : int
        State and input sizes.
    """

    def __init__(
        self,
        fx: Callable[[Array, Array, float], Array],
        F_jacobian: Callable[[Array, Array, float], Array],
        *,
        dim_x: int,
        dim_u: int,
    ) -> None:
        if not callable(fx) or not callable(F_jacobian):
            raise TypeError(f"`fx` and `F_jacobian` must be callable, got {type(fx)} and {type(F_jacobian)}")
        self.fx, self.F_jacobian = fx, F_jacobian
        self.dim_x, self.dim_u = int(dim_x), int(dim_u)

    def propagate(self, x: Array, u: Array, dt: float) -> tuple[Array, Array]:
        """Evaluate ``fx`` and ``F_jacobian`` at ``(x, u, dt)``.

        Parameters
        ----------
        x : ndarray of shape (n_batch, dim_x)
        u : ndarray of shape (n_batch, dim_u)
        dt : float
            Step, s.

        Returns
        -------
        x_next : ndarray of shape (n_batch, dim_x)
        F : ndarray of shape (n_batch, dim_x, dim_x)
        """
        return self.fx(x, u, dt), self.F_jacobian(x, u, dt)


# ----------------------------------------------------------------------------------------------
# numba kernels (batch-first, shared Q, H, R)


# Status codes of the kernels.
_OK, _BAD_INPUT, _NOT_PD, _NON_FINITE = 0, 1, 2, 3


@numba.njit(cache=True)
def _predict_cov(x_next, F, P, Q, n_dyn, out):
    """P^- = F P F^T + Q (Simon (5.19)), symmetrised; status _NON_FINITE if x^- or P^- is not finite.

    The rows ``n_dyn:`` of F are the identity (random-walk states), so only ``F[:n_dyn]``
    enters: with ``G = F[:n_dyn] P`` the blocks are ``G F[:n_dyn]^T``, ``G[:, n_dyn:]`` and
    ``P[n_dyn:, n_dyn:]`` -- O(n_dyn d^2) instead of O(d^3).
    """
    d = P.shape[1]
    G = np.empty((n_dyn, d))
    for i in range(P.shape[0]):
        for a in range(d):
            if not math.isfinite(x_next[i, a]):
                return _NON_FINITE
        Fi, Pi, oi = F[i], P[i], out[i]
        for a in range(n_dyn):  # G = F[:n_dyn] P
            for b in range(d):
                acc = 0.0
                for c in range(d):
                    acc += Fi[a, c] * Pi[c, b]
                G[a, b] = acc
        for a in range(n_dyn):
            for b in range(a + 1):  # dynamic block G F^T, lower triangle
                acc = 0.0
                for c in range(d):
                    acc += G[a, c] * Fi[b, c]
                v = acc + 0.5 * (Q[a, b] + Q[b, a])
                oi[a, b] = v
                oi[b, a] = v
            for b in range(n_dyn, d):  # cross block
                v = G[a, b] + 0.5 * (Q[a, b] + Q[b, a])  # F[b] = e_b for a static b
                oi[a, b] = v
                oi[b, a] = v
        for a in range(n_dyn, d):  # static block
            for b in range(n_dyn, a + 1):
                v = 0.5 * (Pi[a, b] + Pi[b, a]) + 0.5 * (Q[a, b] + Q[b, a])
                oi[a, b] = v
                oi[b, a] = v
        for a in range(d):
            for b in range(d):
                if not math.isfinite(oi[a, b]):
                    return _NON_FINITE
    return _OK


@numba.njit(cache=True)
def _update(x, P, z, H, HT, sel, R, gain_mask, x_out, P_out, y_out, S_out, K_out):
    """Measurement update with the Joseph form, for every row; returns a status code.

    ``sel[a]`` is the state row ``a`` of H selects when H is a selection matrix (its rows unit
    vectors; then H P, H x and A H^T are row / column picks), ``sel[0] = -1`` otherwise.
    """
    picks = sel[0] >= 0
    n, d = x.shape
    m = z.shape[1]
    L = np.zeros((m, m))
    w = np.empty(m)
    HP = np.empty((m, d))
    A = np.empty((d, d))
    AHt = np.empty((d, m))
    KR = np.empty((d, m))
    for i in range(n):
        Pi, xi, K, S, y = P[i], x[i], K_out[i], S_out[i], y_out[i]
        for a in range(m):
            if not math.isfinite(z[i, a]):
                return _BAD_INPUT
            acc = z[i, a]
            if picks:
                acc -= xi[sel[a]]
            else:
                for c in range(d):
                    acc -= H[a, c] * xi[c]
            y[a] = acc  # innovation y = z - H x
        for a in range(m):  # HP = H P
            for b in range(d):
                if picks:
                    HP[a, b] = Pi[sel[a], b]
                else:
                    acc = 0.0
                    for c in range(d):
                        acc += H[a, c] * Pi[c, b]
                    HP[a, b] = acc
        for a in range(m):  # S = H P H^T + R, symmetrised
            for b in range(a + 1):
                if picks:
                    acc = HP[a, sel[b]]
                else:
                    acc = 0.0
                    for c in range(d):
                        acc += HP[a, c] * H[b, c]
                v = acc + 0.5 * (R[a, b] + R[b, a])
                S[a, b] = v
                S[b, a] = v
        # Cholesky factor S = L L^T; a non-positive pivot means S is not positive definite
        for a in range(m):
            acc = S[a, a]
            for c in range(a):
                acc -= L[a, c] * L[a, c]
            if not (acc > 0.0 and math.isfinite(acc)):
                return _NOT_PD
            L[a, a] = math.sqrt(acc)
            for b in range(a + 1, m):
                acc2 = S[b, a]
                for c in range(a):
                    acc2 -= L[b, c] * L[a, c]
                L[b, a] = acc2 / L[a, a]
        # K = P H^T S^-1: solve L L^T K^T = (H P) column by column (P symmetric: P H^T = (H P)^T)
        for r in range(d):
            for a in range(m):  # forward: L w = (P H^T)[r]
                acc = HP[a, r]
                for c in range(a):
                    acc -= L[a, c] * w[c]
                w[a] = acc / L[a, a]
            for a in range(m - 1, -1, -1):  # backward: L^T k = w
                acc = w[a]
                for c in range(a + 1, m):
                    acc -= L[c, a] * K[r, c]
                K[r, a] = acc / L[a, a]
            for a in range(m):
                K[r, a] *= gain_mask[r]  # consider (frozen) states get no correction
        for r in range(d):
            acc = xi[r]
            for a in range(m):
                acc += K[r, a] * y[a]
            x_out[i, r] = acc  # x + K y
        # Joseph form (I - KH) P (I - KH)^T + K R K^T, evaluated as A = P - K (H P) = (I - KH) P
        # and A (I - KH)^T = A - (A H^T) K^T: the same product, in O(m d^2) instead of O(d^3).
        # It is a sum of positive semi-definite terms and is valid for any gain, the masked
        # (non-optimal) one of consider states included; the short form (I - KH) P holds for
        # the optimal gain only, so first-order gain errors (rounding, the mask) become
        # first-order covariance errors, and it can lose definiteness when P is far larger than
        # R (the joint filter's wide parameter prior) [3], [1, ch. 7].
        for a in range(d):
            for b in range(d):
                acc = Pi[a, b]
                for c in range(m):
                    acc -= K[a, c] * HP[c, b]
                A[a, b] = acc
        for a in range(d):
            for c in range(m):
                acc = 0.0
                acc2 = 0.0
                if picks:
                    acc = A[a, sel[c]]
                else:
                    for b in range(d):
                        acc += A[a, b] * HT[b, c]
                for b in range(m):
                    acc2 += K[a, b] * R[b, c]
                AHt[a, c] = acc
                KR[a, c] = acc2
        Po = P_out[i]
        for a in range(d):
            for b in range(a + 1):
                v1 = A[a, b]
                v2 = A[b, a]
                for c in range(m):
                    v1 += -AHt[a, c] * K[b, c] + KR[a, c] * K[b, c]
                    v2 += -AHt[b, c] * K[a, c] + KR[b, c] * K[a, c]
                v = 0.5 * (v1 + v2)
                Po[a, b] = v
                Po[b, a] = v
        for a in range(d):
            if not math.isfinite(x_out[i, a]):
                return _NON_FINITE
            for b in range(d):
                if not math.isfinite(Po[a, b]):
                    return _NON_FINITE
    return _OK


@numba.njit(cache=True)
def _predict_update(x_next, F, P, Q, n_dyn, z, H, HT, sel, R, gain_mask, P_prior, x_out, P_out, y_out, S_out, K_out):
    """_predict_cov then _update in one call (BatchEKF.predict_update); returns (stage, status)."""
    status = _predict_cov(x_next, F, P, Q, n_dyn, P_prior)
    if status != _OK:
        return 0, status
    return 1, _update(x_next, P_prior, z, H, HT, sel, R, gain_mask, x_out, P_out, y_out, S_out, K_out)


class BatchEKF:
    """Batched extended Kalman filter with a linear measurement ``z = H x + v``, ``v ~ N(0, R)``.

    Parameters
    ----------
    process_model : ProcessModel
        Transition and Jacobian over one step (see :class:`ProcessModel`).
    H : array_like of shape (dim_z, dim_x)
        Measurement matrix, e.g. ``[I_4, 0]`` to measure the first four entries of an augmented
        state.
    R : array_like of shape (dim_z, dim_z)
        Measurement noise covariance (symmetric positive semi-definite).
    Q : array_like of shape (dim_x, dim_x)
        Process noise covariance per step (symmetric positive semi-definite).
    x0 : array_like of shape (dim_x,) or (n_batch, dim_x)
        Initial mean.
    P0 : array_like of shape (dim_x, dim_x) or (n_batch, dim_x, dim_x)
        Initial covariance.
    dt : float
        Step of :meth:`predict`, s.
    n_batch : int, optional
        Batch size; default: from ``x0`` (1 when ``x0`` is a vector).

    Attributes
    ----------
    x : ndarray (n_batch, dim_x)
        Current estimate (prior after :meth:`predict`, posterior after :meth:`update`).
    P : ndarray (n_batch, dim_x, dim_x)
        Its covariance.
    x_prior, P_prior : ndarray
        Copies after the last :meth:`predict`.
    x_post, P_post : ndarray
        Copies after the last :meth:`update`.
    F : ndarray (n_batch, dim_x, dim_x)
        Transition Jacobian of the last predict.
    y : ndarray (n_batch, dim_z)
        Innovation ``z - H x^-`` of the last update.
    S : ndarray (n_batch, dim_z, dim_z)
        Innovation covariance ``H P^- H^T + R``.
    K : ndarray (n_batch, dim_x, dim_z)
        Kalman gain.
    log_likelihood, mahalanobis : ndarray (n_batch,)
        Of the last innovation, computed lazily.

    Raises
    ------
    ValueError
        On a shape mismatch or an invalid covariance (the message names the argument).
    FilterDivergenceError
        From :meth:`predict` / :meth:`update` when the filter would become non-finite.

    Examples
    --------
    >>> kf = BatchEKF(process_model=LinearProcessModel([[1.0]]), H=[[1.0]], R=[[1.0]],
    ...               Q=[[0.0]], x0=[0.0], P0=[[1.0]], dt=1.0)
    >>> kf.update(np.array([[2.0]]))
    >>> kf.x, kf.P
    (array([[1.]]), array([[[0.5]]]))
    """

    def __init__(
        self,
        *,
        process_model: ProcessModel,
        H: npt.ArrayLike,
        R: npt.ArrayLike,
        Q: npt.ArrayLike,
        x0: npt.ArrayLike,
        P0: npt.ArrayLike,
        dt: float,
        n_batch: int | None = None,
    ) -> None:
        for attr in ("dim_x", "dim_u", "propagate"):
            if not hasattr(process_model, attr):
                raise TypeError(f"`process_model` must have `{attr}` (see ProcessModel), got {type(process_model)}")
        self.process_model = process_model
        self.dim_x, self.dim_u = int(process_model.dim_x), int(process_model.dim_u)
        H = np.array(H, dtype=np.float64)
        if H.ndim != 2 or H.shape[1] != self.dim_x:
            raise ValueError(f"`H` must have shape (dim_z, {self.dim_x}), got {H.shape}")
        self.H = np.ascontiguousarray(H)
        self._HT = np.ascontiguousarray(H.T)
        # a selection H (rows unit vectors) is applied by picking entries in the kernel
        unit_rows = np.all((H == 0.0) | (H == 1.0), axis=1) & (np.sum(H == 1.0, axis=1) == 1)
        self._sel = np.argmax(H, axis=1).astype(np.int64) if np.all(unit_rows) else np.full(max(H.shape[0], 1), -1, dtype=np.int64)
        self.dim_z = H.shape[0]
        self._gain_mask = np.ones(self.dim_x)
        # optional unchecked kernel of the model: propagate_into(x, u, dt, x_out, F_out)
        self._propagate_into = getattr(process_model, "propagate_into", None)
        n_dyn = getattr(process_model, "n_dynamic", self.dim_x)
        if not isinstance(n_dyn, (int, np.integer)) or not 1 <= n_dyn <= self.dim_x:
            raise ValueError(f"`process_model.n_dynamic` must be an int in [1, {self.dim_x}], got {n_dyn!r}")
        self._n_dynamic = int(n_dyn)
        self.R = R  # validated by the setters
        self.Q = Q
        if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"`dt` must be a positive finite float (s), got {dt!r}")
        self.dt = float(dt)
        x0 = np.array(x0, dtype=np.float64)
        if n_batch is None:
            n_batch = 1 if x0.ndim == 1 else x0.shape[0]
        if not isinstance(n_batch, (int, np.integer)) or n_batch < 1:
            raise ValueError(f"`n_batch` must be a positive int, got {n_batch!r}")
        self.n_batch = int(n_batch)
        self._no_input = np.zeros((self.n_batch, 0))
        self.reset(x0=x0, P0=P0)

    # -- covariances, validated on assignment --------------------------------------------------
    @property
    def Q(self) -> Array:
        """Process noise covariance per step, (dim_x, dim_x)."""
        return self._Q

    @Q.setter
    def Q(self, value: npt.ArrayLike) -> None:
        self._Q = np.ascontiguousarray(check_covariance(value, "Q", self.dim_x))

    @property
    def R(self) -> Array:
        """Measurement noise covariance, (dim_z, dim_z)."""
        return self._R

    @R.setter
    def R(self, value: npt.ArrayLike) -> None:
        self._R = np.ascontiguousarray(check_covariance(value, "R", self.dim_z))

    def reset(self, *, x0: npt.ArrayLike, P0: npt.ArrayLike, rows: npt.ArrayLike | None = None) -> None:
        """Restart the filter from ``x0``, ``P0`` (every row, or only ``rows``).

        Parameters
        ----------
        x0 : array_like of shape (dim_x,) or (k, dim_x)
            Mean; ``k`` is ``n_batch``, or the number of ``rows``.
        P0 : array_like of shape (dim_x, dim_x) or (k, dim_x, dim_x)
            Covariance (symmetric positive semi-definite).
        rows : array of bool, shape (n_batch,), optional
            The rows to restart (a vector env's sub-environments that start an episode); the
            others keep their state. Default: all.

        Raises
        ------
        ValueError
            On a wrong shape, non-finite entries or an invalid covariance.
        """
        n, d = self.n_batch, self.dim_x
        if rows is not None:
            mask = np.asarray(rows)
            if mask.shape != (n,) or mask.dtype != np.bool_:
                raise ValueError(f"`rows` must be a boolean mask of shape ({n},), got {mask.dtype} {mask.shape}")
            self._reset_rows(x0, P0, mask)
            return
        x0, P0 = self._check_start(x0, P0, n)
        self.x = np.ascontiguousarray(np.broadcast_to(x0, (n, d)), dtype=np.float64).copy()
        self.P = np.ascontiguousarray(np.broadcast_to(P0, (n, d, d)), dtype=np.float64).copy()
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.F = np.broadcast_to(np.eye(d), (n, d, d)).copy()
        self.y = np.zeros((n, self.dim_z))
        self.S = np.broadcast_to(self.R, (n, self.dim_z, self.dim_z)).copy()
        self.K = np.zeros((n, d, self.dim_z))
        self._log_likelihood: Array | None = None
        self._mahalanobis: Array | None = None

    def _check_start(self, x0: npt.ArrayLike, P0: npt.ArrayLike, k: int, *, some_rows: bool = False) -> tuple[Array, Array]:
        """Validate a start for ``k`` rows: ``x0`` (dim_x,) or (k, dim_x), ``P0`` one or k covariances."""
        d = self.dim_x
        x0 = np.array(x0, dtype=np.float64)
        if x0.shape not in ((d,), (k, d)):
            which = f" for {k} rows" if some_rows else ""
            raise ValueError(f"`x0` must have shape ({d},) or ({k}, {d}){which}, got {x0.shape}")
        if not np.all(np.isfinite(x0)):
            raise ValueError("`x0` must be finite")
        return x0, check_covariance(P0, "P0", d, batch=k)

    def _reset_rows(self, x0: npt.ArrayLike, P0: npt.ArrayLike, rows: npt.NDArray[np.bool_]) -> None:
        """:meth:`reset` of the rows in the mask: what a full reset sets, written row by row."""
        d = self.dim_x
        x0, P0 = self._check_start(x0, P0, int(rows.sum()), some_rows=True)
        for name in ("x", "x_prior", "x_post"):
            getattr(self, name)[rows] = x0
        for name in ("P", "P_prior", "P_post"):
            getattr(self, name)[rows] = P0
        self.F[rows] = np.eye(d)
        self.y[rows] = 0.0
        self.S[rows] = self.R
        self.K[rows] = 0.0
        self._log_likelihood = self._mahalanobis = None

    # -- consider states -----------------------------------------------------------------------
    @property
    def frozen(self) -> npt.NDArray[np.bool_]:
        """Mask (dim_x,) of *consider* states (Schmidt): the update does not correct them.

        Their gain rows are zero, so their means stay put while their uncertainty still enters
        the other states' covariance through the prediction (the Joseph form keeps ``P`` right
        for this non-optimal gain). Default: none. Used to freeze identified parameters.
        """
        return self._gain_mask == 0.0

    @frozen.setter
    def frozen(self, value: npt.ArrayLike) -> None:
        mask = np.asarray(value)
        if mask.shape != (self.dim_x,) or mask.dtype != np.bool_:
            raise ValueError(f"`frozen` must be a bool array of shape ({self.dim_x},), got {mask.dtype} {mask.shape}")
        self._gain_mask = np.where(mask, 0.0, 1.0)

    # -- the two steps -------------------------------------------------------------------------
    def predict(self, u: npt.ArrayLike | None = None) -> None:
        """Time update: ``x^- = f(x, u)``, ``P^- = F P F^T + Q`` (Simon (5.19)).

        Parameters
        ----------
        u : array_like of shape (n_batch, dim_u), optional
            Input held over the step (omit when ``dim_u == 0``).

        Raises
        ------
        ValueError
            If ``u`` has the wrong shape or is non-finite.
        FilterDivergenceError
            If the new mean or covariance is non-finite (the filter keeps its previous state).
        """
        n = self.n_batch
        u = self._no_input if u is None else np.ascontiguousarray(u, dtype=np.float64)
        if u.shape != (n, self.dim_u):
            raise ValueError(f"`u` must have shape ({n}, {self.dim_u}), got {u.shape}")
        fast = self._propagate_into
        if fast is not None:  # unchecked, allocation-free model kernel
            x_next, F = np.empty_like(self.x), np.empty_like(self.P)
            fast(self.x, u, self.dt, x_next, F)
        else:
            x_next, F = self.process_model.propagate(self.x, u, self.dt)
            x_next = np.ascontiguousarray(x_next, dtype=np.float64)
            F = np.ascontiguousarray(F, dtype=np.float64)
        P_next = np.empty_like(self.P)
        if _predict_cov(x_next, F, self.P, self._Q, self._n_dynamic, P_next) != _OK:
            if not np.isfinite(u).all():
                raise ValueError(f"`u` must be finite, got {u}")
            raise FilterDivergenceError(
                "BatchEKF.predict produced a non-finite state or covariance (rows "
                f"{np.flatnonzero(~np.isfinite(x_next).all(axis=1)).tolist()} of x non-finite); the "
                "model or its Jacobian blew up -- check the process model, Q and the inputs"
            )
        self.x, self.P, self.F = x_next, P_next, F
        self.x_prior, self.P_prior = x_next.copy(), P_next.copy()

    def update(self, z: npt.ArrayLike) -> None:
        """Measurement update with the Joseph-form covariance (Simon (5.19), Bucy & Joseph).

        ``y = z - H x^-``, ``S = H P^- H^T + R``, ``K = P^- H^T S^-1`` (rows of :attr:`frozen`
        states zeroed), ``x^+ = x^- + K y``, ``P^+ = (I - K H) P^- (I - K H)^T + K R K^T``.

        Parameters
        ----------
        z : array_like of shape (n_batch, dim_z)
            Measurement.

        Raises
        ------
        ValueError
            If ``z`` has the wrong shape or is non-finite.
        FilterDivergenceError
            If ``S`` is not positive definite or the posterior is non-finite (the filter keeps
            its previous state).
        """
        n = self.n_batch
        z = np.ascontiguousarray(z, dtype=np.float64)
        if z.shape != (n, self.dim_z):
            raise ValueError(f"`z` must have shape ({n}, {self.dim_z}), got {z.shape}")
        x_new, P_new = np.empty_like(self.x), np.empty_like(self.P)
        y, S, K = np.empty_like(self.y), np.empty_like(self.S), np.empty_like(self.K)
        status = _update(self.x, self.P, z, self.H, self._HT, self._sel, self._R, self._gain_mask, x_new, P_new, y, S, K)
        if status == _BAD_INPUT:
            raise ValueError(f"`z` must be finite, got {z}")
        if status == _NOT_PD:
            raise FilterDivergenceError(
                "BatchEKF.update: the innovation covariance S = H P H^T + R is not positive "
                "definite (a singular R with a collapsed P, or a non-finite P); the filter has diverged"
            )
        if status != _OK:
            raise FilterDivergenceError("BatchEKF.update: the posterior is non-finite; the filter has diverged")
        self.x, self.P, self.y, self.S, self.K = x_new, P_new, y, S, K
        self.x_post, self.P_post = x_new.copy(), P_new.copy()
        self._log_likelihood = None
        self._mahalanobis = None

    def predict_update(self, u: npt.ArrayLike | None, z: npt.ArrayLike) -> None:
        """:meth:`predict` with ``u``, then :meth:`update` with ``z``, with one Python round trip.

        The result, the stored attributes and the errors are those of the two calls in turn
        (the hot path of the wrappers: one kernel call after the model's).

        Parameters
        ----------
        u : array_like of shape (n_batch, dim_u) or None
        z : array_like of shape (n_batch, dim_z)

        Raises
        ------
        ValueError, FilterDivergenceError
            As :meth:`predict` and :meth:`update`; on any error the filter keeps its state from
            before the call.
        """
        n = self.n_batch
        u = self._no_input if u is None else np.ascontiguousarray(u, dtype=np.float64)
        z = np.ascontiguousarray(z, dtype=np.float64)
        if u.shape != (n, self.dim_u):
            raise ValueError(f"`u` must have shape ({n}, {self.dim_u}), got {u.shape}")
        if z.shape != (n, self.dim_z):
            raise ValueError(f"`z` must have shape ({n}, {self.dim_z}), got {z.shape}")
        fast = self._propagate_into
        if fast is None:
            x_prior, P_prior = self.x, self.P
            self.predict(u)
            try:
                self.update(z)
            except (ValueError, FilterDivergenceError):
                self.x, self.P = x_prior, P_prior
                raise
            return
        x_next, F = np.empty_like(self.x), np.empty_like(self.P)
        fast(self.x, u, self.dt, x_next, F)
        P_prior, x_new, P_new = np.empty_like(self.P), np.empty_like(self.x), np.empty_like(self.P)
        y, S, K = np.empty_like(self.y), np.empty_like(self.S), np.empty_like(self.K)
        stage, status = _predict_update(
            x_next, F, self.P, self._Q, self._n_dynamic, z, self.H, self._HT, self._sel, self._R, self._gain_mask, P_prior, x_new, P_new, y, S, K
        )
        if status != _OK:
            if stage == 0 and not np.isfinite(u).all():
                raise ValueError(f"`u` must be finite, got {u}")
            if status == _BAD_INPUT:
                raise ValueError(f"`z` must be finite, got {z}")
            where = "predict" if stage == 0 else "update"
            raise FilterDivergenceError(
                f"BatchEKF.predict_update ({where}): non-finite state or covariance, or an innovation "
                "covariance that is not positive definite; the filter has diverged"
            )
        self.F, self.x_prior, self.P_prior = F, x_next, P_prior
        self.x_post, self.P_post, self.y, self.S, self.K = x_new, P_new, y, S, K
        self.x, self.P = x_new.copy(), P_new.copy()
        self._log_likelihood = None
        self._mahalanobis = None

    # -- lazily computed statistics of the last innovation --------------------------------------
    def _quad(self) -> Array:
        return np.einsum("ni,ni->n", self.y, np.linalg.solve(self.S, self.y[..., None])[..., 0])

    @property
    def mahalanobis(self) -> Array:
        """``sqrt(y^T S^-1 y)`` of the last update, shape (n_batch,)."""
        if self._mahalanobis is None:
            self._mahalanobis = np.sqrt(self._quad())
        return self._mahalanobis

    @property
    def log_likelihood(self) -> Array:
        """``log N(y; 0, S)`` of the last update, shape (n_batch,)."""
        if self._log_likelihood is None:
            _, logdet = np.linalg.slogdet(2.0 * np.pi * self.S)
            self._log_likelihood = -0.5 * (self._quad() + logdet)
        return self._log_likelihood

    def __repr__(self) -> str:
        return (
            f"BatchEKF(dim_x={self.dim_x}, dim_z={self.dim_z}, dim_u={self.dim_u}, "
            f"n_batch={self.n_batch}, dt={self.dt})"
        )
