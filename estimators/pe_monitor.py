"""Persistent-excitation (PE) monitor and the practical bounds of the seed's Theorem 1.

Contents
--------
- :func:`weighted_pe_integrand` -- the integrand ``w^T Pi Pi^T w`` of the weighted scalar PE
  condition, eq. (49).
- :class:`PEMonitor` -- streaming, batched sliding-window integral of eq. (49) (O(1) per step
  and row), its running extremes (the seed's ``beta_w1``, ``beta_w2``), and on demand the matrix
  ``S_1`` of eq. (7) over the same window with its extreme eigenvalues (``beta_0``, ``beta_1``).
- :func:`theorem1_parameter_bound` -- eq. (20), the practical bound ``mu`` on ``||Theta~||``.
- :func:`theorem1_error_bound` -- eq. (21), the practical bound ``epsilon`` on ``||e||``.
- :func:`seed_practical_bounds` -- the seed's §VI recipe: (20) and (21) evaluated with the
  weighted levels of eq. (49) in place of ``beta_0, beta_1`` and (20) scaled by ``p_pi``.

The seed's arithmetic (§VI): with ``beta_w2 = 13800``, ``beta_w1 = 2000``, ``lambda = 500``
(Table I, case E), ``N = 1`` and ``p_pi = 22`` it reports ``||e|| <= 0.3713`` and
``||Theta~|| <= 1.9206`` "for" ``eps_bar = 0.0477``. Both figures follow from (21) and
``p_pi`` x (20) exactly (to the 4 digits printed) with ``eps_bar = 0.047``, i.e. the seed
rounded its approximation error to two significant digits before multiplying:
``(13800/2000 + 1) * 0.047 = 0.37130`` and
``(2*500/2000) * sqrt(13800/(2*500)) * 0.047 * 22 = 1.92057``. With ``eps_bar = 0.0477`` the same
formulas give 0.37683 and 1.94917 (see ``tests/test_pe_monitor.py``). Two caveats the seed does
not state: the weighted level ``w^T S_1 w`` with a unit ``w`` lies between ``lambda_min(S_1)``
and ``lambda_max(S_1)``, so ``beta_w1 >= beta_0`` and bounds computed from the weighted levels
are *not* guaranteed to bound anything (they can be far too small when ``S_1`` is badly
conditioned, as it is on this model); and the factor ``p_pi`` is a heuristic, not part of
Theorem 1. The monitor therefore also offers the matrix bounds of eq. (7).

References
----------
.. [1] A. Perrusquia and W. Guo, IEEE T-SMC: Systems 53(12), 2023, Lemma 1 (eq. 7), eq. (15),
       Theorem 1 (eq. 20-21), §VI (eq. 49).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt


__all__ = [
    "weighted_pe_integrand",
    "window_dtype",
    "window_add",
    "window_add_finite",
    "window_update",
    "PEMonitor",
    "theorem1_parameter_bound",
    "theorem1_error_bound",
    "seed_practical_bounds",
]


def _as_regressor(regressor: npt.ArrayLike, name: str = "regressor") -> np.ndarray:
    pi = np.asarray(regressor, dtype=float)
    if pi.ndim == 2:  # case D: a vector of basis functions per row
        pi = pi[:, :, None]
    if pi.ndim != 3:
        raise ValueError(f"`{name}` must have shape (n_batch, p) or (n_batch, p, n_out), got {pi.shape}")
    return pi


def weighted_pe_integrand(regressor: npt.ArrayLike) -> np.ndarray:
    r"""Integrand of the weighted scalar PE condition, eq. (49): ``w^T Pi Pi^T w``.

    With ``w = 1_p / sqrt(p)`` this is ``||Pi^T w||^2 = ||sum_k Pi[k, :]||^2 / p``.

    Parameters
    ----------
    regressor : array of shape (n_batch, p, n_out) or (n_batch, p)
        The regressor ``Pi`` (the basis matrix, e.g. ``Phi``, or its filtered version ``h``).

    Returns
    -------
    array of shape (n_batch,)
        The integrand, in squared units of the regressor.

    Raises
    ------
    ValueError
        If ``regressor`` has another number of axes.
    """
    pi = _as_regressor(regressor)
    p = pi.shape[1]
    wt_pi = pi.sum(axis=1) / np.sqrt(p)  # Pi^T w, (n_batch, n_out)
    return np.einsum("bi,bi->b", wt_pi, wt_pi)  # (49)


def window_dtype(n_window: int) -> np.dtype:
    """One row of a :class:`PEMonitor`: the window's samples, their running sum and extremes.

    Parameters
    ----------
    n_window : int
        Samples per window.

    Fields: ``samples`` (n_window,), ``cursor`` (the slot the next sample replaces), ``sum``
    (the level of eq. 49), ``min`` and ``max`` (over the full windows seen), ``count`` (samples
    since the row's reset).
    """
    return np.dtype(
        [("samples", np.float64, (n_window,)), ("cursor", np.int64), ("sum", np.float64),
         ("min", np.float64), ("max", np.float64), ("count", np.int64)],
        align=True,
    )  # fmt: skip


@numba.njit(cache=True)
def window_add(row, pi, scale):
    """Add one sample of the regressor ``pi`` (p, n_out, finite) to one row of the window, eq. (49).

    ``row`` is a record of :func:`window_dtype`; ``scale`` is ``dt / p`` (the rectangle rule and
    ``w = 1 / sqrt(p)``). The running sum is recomputed exactly once per window (no rounding drift).
    """
    p, n_out = pi.shape
    n_window = row.samples.shape[0]
    sample = 0.0
    for j in range(n_out):
        col = 0.0
        for i in range(p):
            col += pi[i, j]
        sample += col * col
    sample *= scale  # (49): dt * w^T Pi Pi^T w with w = 1/sqrt(p)
    ptr = row.cursor
    row.sum += sample - row.samples[ptr]
    row.samples[ptr] = sample
    if ptr == n_window - 1:  # exact once per window: no rounding drift
        acc = 0.0
        for k in range(n_window):
            acc += row.samples[k]
        row.sum = acc
    row.cursor = (ptr + 1) % n_window
    row.count += 1
    if row.count >= n_window:
        row.min = min(row.min, row.sum)
        row.max = max(row.max, row.sum)


@numba.njit(cache=True)
def window_add_finite(row, pi, scale):
    """:func:`window_add` if every entry of ``pi`` is finite (a wrapper's step: a non-finite
    regressor is skipped, the window unchanged); True if it was added."""
    for i in range(pi.shape[0]):
        for j in range(pi.shape[1]):
            if not math.isfinite(pi[i, j]):
                return False
    window_add(row, pi, scale)
    return True


@numba.njit(cache=True)
def window_update(window, pi, scale):
    """One step of the sliding window of eq. (49) for every row, in place.

    Parameters
    ----------
    window : structured array of :func:`window_dtype`, shape (n_batch,)
    pi : array of shape (n_batch, p, n_out)
        The regressor of this step.
    scale : float
        ``dt / p``.

    Returns
    -------
    bool
        False (nothing changed) if ``pi`` is not finite.
    """
    n_batch, p, n_out = pi.shape
    for b in range(n_batch):
        for i in range(p):
            for j in range(n_out):
                if not np.isfinite(pi[b, i, j]):
                    return False
    for b in range(n_batch):
        window_add(window[b], pi[b], scale)
    return True


class PEMonitor:
    """Sliding-window PE levels of eq. (49) (streaming) and eq. (7) (on demand), batched.

    Each :meth:`update` adds one sample of the regressor; the window integral is the rectangle
    rule ``dt * sum`` over the last ``n_window = round(window / dt)`` samples. The scalar level is
    kept as a running sum (add the newest sample, subtract the one that leaves; recomputed exactly
    once per window to stop rounding drift), O(1) per step and row. With ``store_regressor`` the
    last ``n_window`` regressors are kept so that :meth:`matrix` can form ``S_1`` of eq. (7).

    Parameters
    ----------
    n_batch : int
        Number of independent rows (sub-environments).
    n_params : int
        Number of parameters p (rows of the regressor).
    window : float
        Window length T in s (the seed uses 5 s).
    dt : float
        Sample period in s.
    n_out : int
        Columns of the regressor (4 for a (p, 4) matrix, 1 for case D's vector).
    store_regressor : bool
        Keep the window of regressors for :meth:`matrix` (memory ``n_window * n_batch * p * n_out``).

    Attributes
    ----------
    n_window : int
        Samples per window.
    count : ndarray of int, shape (n_batch,)
        Samples seen since the row's last reset.

    Raises
    ------
    ValueError
        If a size is not a positive integer or ``window < dt``.

    Examples
    --------
    >>> mon = PEMonitor(n_batch=1, n_params=2, window=1.0, dt=0.1, n_out=1)
    >>> for _ in range(15):
    ...     level = mon.update(np.ones((1, 2)))
    >>> mon.level.round(6)  # 10 samples of (1 + 1)^2 / 2 = 2, times dt
    array([2.])
    """

    def __init__(
        self,
        n_batch: int,
        n_params: int,
        window: float,
        dt: float,
        n_out: int = 4,
        store_regressor: bool = True,
    ) -> None:
        for name, value in (("n_batch", n_batch), ("n_params", n_params), ("n_out", n_out)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"`{name}` must be a positive integer, got {value!r}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"`dt` must be finite and > 0 (s), got {dt!r}")
        if not (np.isfinite(window) and window >= dt):
            raise ValueError(f"`window` must be finite and >= dt = {dt} (s), got {window!r}")
        self.n_batch, self.n_params, self.n_out = int(n_batch), int(n_params), int(n_out)
        self.dt = float(dt)
        self.n_window = int(round(window / dt))
        self.window = self.n_window * self.dt
        self.store_regressor = bool(store_regressor)
        self._regressors = (
            np.zeros((self.n_window, self.n_batch, self.n_params, self.n_out)) if self.store_regressor else None
        )
        self.scale = self.dt / self.n_params  # (49): the rectangle rule's dt and w = 1 / sqrt(p), squared
        self.window_state = np.zeros(self.n_batch, dtype=window_dtype(self.n_window))
        self.window_state["min"] = np.inf
        self.window_state["max"] = -np.inf

    @property
    def count(self) -> np.ndarray:
        """Samples seen since each row's last reset, (n_batch,) int (a view)."""
        return self.window_state["count"]

    def reset(self, mask: npt.ArrayLike | None = None) -> None:
        """Forget the window (and the running extremes) of the rows in ``mask`` (default: all).

        Parameters
        ----------
        mask : array of bool, shape (n_batch,), optional
            Rows to reset.
        """
        rows = np.ones(self.n_batch, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if rows.shape != (self.n_batch,):
            raise ValueError(f"`mask` must have shape ({self.n_batch},), got {rows.shape}")
        window = self.window_state
        window["samples"][rows] = 0.0
        if self._regressors is not None:
            self._regressors[:, rows] = 0.0
        window["sum"][rows] = 0.0
        window["count"][rows] = 0
        window["min"][rows] = np.inf
        window["max"][rows] = -np.inf

    def update(self, regressor: npt.ArrayLike) -> np.ndarray:
        """Add one sample of the regressor to the window; returns the new level (eq. 49).

        Parameters
        ----------
        regressor : array of shape (n_batch, n_params, n_out) (or (n_batch, n_params) if n_out = 1)
            ``Pi`` at this step (e.g. ``Phi(y, u)`` or the filtered ``h(y)``).

        Returns
        -------
        array of shape (n_batch,)
            The window integral of eq. (49) (partial while the window fills).

        Raises
        ------
        ValueError
            If ``regressor`` has the wrong shape or non-finite entries.
        """
        pi = _as_regressor(regressor)
        if pi.shape != (self.n_batch, self.n_params, self.n_out):
            raise ValueError(
                f"`regressor` must have shape ({self.n_batch}, {self.n_params}, {self.n_out}), got {pi.shape}"
            )
        pi = np.ascontiguousarray(pi, dtype=np.float64)
        ptr = int(self.window_state["cursor"][0])
        if not window_update(self.window_state, pi, self.scale):
            raise ValueError("`regressor` must be finite")
        if self._regressors is not None:
            self._regressors[ptr] = pi
        return self.level

    @property
    def level(self) -> np.ndarray:
        """Current window integral of eq. (49), shape ``(n_batch,)``."""
        return self.window_state["sum"].copy()

    @property
    def full(self) -> np.ndarray:
        """Whether each row's window is full, bool array of shape ``(n_batch,)``."""
        return self.count >= self.n_window

    def level_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Running extremes of the full-window level: the seed's ``(beta_w1, beta_w2)`` of eq. (49).

        Returns
        -------
        beta_w1, beta_w2 : arrays of shape (n_batch,)
            Minimum and maximum of the level over every full window seen since the last reset
            (NaN for rows whose window has not filled yet).
        """
        low, high = self.window_state["min"], self.window_state["max"]
        seen = np.isfinite(low)
        return np.where(seen, low, np.nan), np.where(seen, high, np.nan)

    def matrix(self) -> np.ndarray:
        """``S_1 = int_window Pi Pi^T ds`` of eq. (7) over the current window, ``(n_batch, p, p)``.

        Raises
        ------
        RuntimeError
            If the monitor was built with ``store_regressor=False``.
        """
        if self._regressors is None:
            raise RuntimeError("PEMonitor(store_regressor=False) keeps no regressors: build it with store_regressor=True")
        return self.dt * np.einsum("wbpi,wbqi->bpq", self._regressors, self._regressors)  # (7)

    def eigen_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Extreme eigenvalues ``(beta_0, beta_1)`` of ``S_1`` (eq. 7) over the current window.

        Returns
        -------
        beta_0, beta_1 : arrays of shape (n_batch,)
        """
        eig = np.linalg.eigvalsh(self.matrix())
        return eig[:, 0], eig[:, -1]


def _positive(name: str, value: npt.ArrayLike) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"`{name}` must be finite and > 0, got {value!r}")
    return arr


def theorem1_parameter_bound(
    beta_0: npt.ArrayLike, beta_1: npt.ArrayLike, eps_bar: npt.ArrayLike, lam: float, n_windows: float = 1.0
) -> np.ndarray:
    r"""Practical bound ``mu`` on the parametric error ``||Theta~||``, eq. (20) of Theorem 1.

    .. math::  \mu = \frac{2\lambda}{\beta_0 N}\sqrt{\frac{\beta_1 N}{2\lambda}}\;\bar\varepsilon

    It is ``lambda_max(h) / lambda_min(h)^2 * eps_bar`` with the filter bounds of eq. (15),
    ``sqrt(beta_0 N / 2 lambda) <= ||h|| <= sqrt(beta_1 N / 2 lambda)``.

    Parameters
    ----------
    beta_0, beta_1 : float or array
        Lower and upper PE bounds of eq. (7) (units of the regressor squared times s).
    eps_bar : float or array
        Upper bound of the approximation error ``||epsilon||`` of eq. (17).
    lam : float
        Filter gain lambda of eq. (14), 1/s.
    n_windows : float
        Number of time windows N.

    Returns
    -------
    ndarray
        ``mu``, broadcast over the inputs.

    Raises
    ------
    ValueError
        If a PE bound, ``lam`` or ``n_windows`` is not finite and positive, or ``eps_bar < 0``.
    """
    b0, b1 = _positive("beta_0", beta_0), _positive("beta_1", beta_1)
    lam_, n = _positive("lam", lam), _positive("n_windows", n_windows)
    eps = np.asarray(eps_bar, dtype=float)
    if not np.all(np.isfinite(eps)) or np.any(eps < 0):
        raise ValueError(f"`eps_bar` must be finite and >= 0, got {eps_bar!r}")
    return 2.0 * lam_ / (b0 * n) * np.sqrt(b1 * n / (2.0 * lam_)) * eps  # (20)


def theorem1_error_bound(beta_0: npt.ArrayLike, beta_1: npt.ArrayLike, eps_bar: npt.ArrayLike) -> np.ndarray:
    r"""Practical bound ``epsilon`` on the identification error ``||e||``, eq. (21) of Theorem 1.

    .. math::  \epsilon = \left(\frac{\beta_1}{\beta_0} + 1\right)\bar\varepsilon

    Parameters
    ----------
    beta_0, beta_1 : float or array
        Lower and upper PE bounds of eq. (7).
    eps_bar : float or array
        Upper bound of ``||epsilon||``.

    Returns
    -------
    ndarray
        ``epsilon``, broadcast over the inputs.

    Raises
    ------
    ValueError
        If a PE bound is not finite and positive, or ``eps_bar < 0``.
    """
    b0, b1 = _positive("beta_0", beta_0), _positive("beta_1", beta_1)
    eps = np.asarray(eps_bar, dtype=float)
    if not np.all(np.isfinite(eps)) or np.any(eps < 0):
        raise ValueError(f"`eps_bar` must be finite and >= 0, got {eps_bar!r}")
    return (b1 / b0 + 1.0) * eps  # (21)


def seed_practical_bounds(
    beta_w1: float, beta_w2: float, eps_bar: float, lam: float, n_windows: float = 1.0, p_pi: int = 1
) -> tuple[float, float]:
    """The seed's §VI evaluation of Theorem 1: ``(||e|| bound, ||Theta~|| bound)``.

    Eq. (21) and eq. (20) with the weighted levels of eq. (49) in place of ``beta_0, beta_1``,
    and (20) multiplied by ``p_pi`` ("we need to scale the parametric error by the number of
    parameters p_pi"). See the module docstring for the seed's numbers and the caveats.

    Parameters
    ----------
    beta_w1, beta_w2 : float
        Minimum and maximum of the weighted PE level (eq. 49), e.g. :meth:`PEMonitor.level_bounds`.
    eps_bar : float
        Upper bound of the approximation error.
    lam : float
        Filter gain lambda, 1/s.
    n_windows : float
        Number of windows N.
    p_pi : int
        Number of parameters p_pi.

    Returns
    -------
    error_bound, parameter_bound : float

    Examples
    --------
    >>> [round(float(b), 4) for b in seed_practical_bounds(2000, 13800, 0.047, 500, 1, 22)]
    [0.3713, 1.9206]
    """
    if isinstance(p_pi, bool) or not isinstance(p_pi, (int, np.integer)) or p_pi < 1:
        raise ValueError(f"`p_pi` must be a positive integer, got {p_pi!r}")
    err = theorem1_error_bound(beta_w1, beta_w2, eps_bar)
    par = theorem1_parameter_bound(beta_w1, beta_w2, eps_bar, lam, n_windows) * p_pi
    return float(err), float(par)
