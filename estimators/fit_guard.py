"""Roll back a loaded fit that predicts the flight worse than the recursive law alone (issue #11).

``CLOEWrapper(identify="global")`` loads each accepted output-error fit into the recursive law,
and the agent's ``x_hat`` comes from the loaded model. A fit of a short, weakly excited stretch
can be consistent with the noise and still determine one or two parameters: the others are left
where the fit's weak prior and the data's flat directions put them, and once the loop moves the
aircraft out of the data's regime that model predicts it badly, ``x_hat`` follows the model, and
the LQR on ``x_hat`` can lose the aircraft (BENCHMARKS.md §11: three of 320 flights, R = 0.5 I;
each flew the 100 s with the fit reported, not loaded).

:class:`FitGuard` keeps a *shadow*: a second estimator of the same configuration that is stepped on
the same data but never loads a fit, i.e. the recursive law alone. While a fit is loaded it runs a
sequential likelihood-ratio test of the two: with ``e`` each one's output error of eq. (10) and
``q = e^T R^-1 e``, the statistic

    D_k = (1 - dt / window_s) D_{k-1} + (q_loaded,k - q_shadow,k)

is twice the log-likelihood ratio of the shadow over the loaded model over the last ``window_s``
seconds (Gaussian errors of covariance R; a leaky version of Page's CUSUM). Two equally good
models keep it near 0 (|D| <= 20 on the 1 s window in the nine flights of docs/cloe_design.md §9); when it
passes ``threshold`` (default 50: the shadow ``e^25`` times more likely over the last second) the
guard *rolls back*: the recursive law's row is replaced by the shadow's, so that ``x_hat`` and the
law continue as they would have without any loaded fit. Fits are then reported (as with
``feed_back=False``), not loaded, until one determines more parameters than the one that failed.

Contents
--------
- :data:`GUARD_THRESHOLD`, :data:`GUARD_WINDOW_S` -- the defaults.
- :func:`check_guard_arguments` -- the arguments' checks.
- :class:`FitGuard` -- the shadow, the statistic and the rollback.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Final

import numpy as np

if TYPE_CHECKING:
    from estimators.cloe import CLOEEstimator

__all__ = ["GUARD_THRESHOLD", "GUARD_WINDOW_S", "check_guard_arguments", "FitGuard"]

GUARD_THRESHOLD: Final = 50.0  # chi-square units: twice the log-likelihood ratio at which a loaded fit is rolled back
GUARD_WINDOW_S: Final = 1.0  # s, the statistic's memory


def check_guard_arguments(threshold: float, window_s: float, dt: float) -> None:
    """Check the guard's arguments (as ``OnlineRefinement`` and :class:`FitGuard` take them).

    Parameters
    ----------
    threshold : float
        ``guard_threshold``: > 0 (``math.inf`` allowed: never roll back).
    window_s : float
        ``guard_window_s``: a finite time of at least one step, s.
    dt : float
        Step, s.

    Raises
    ------
    ValueError
        Naming ``guard_threshold`` or ``guard_window_s``.
    """
    if not threshold > 0:  # inf allowed: the guard then never rolls back
        raise ValueError(f"`guard_threshold` must be > 0 (math.inf: never roll back), got {threshold!r}")
    if not (math.isfinite(window_s) and window_s >= dt):
        raise ValueError(f"`guard_window_s` must be a finite time of at least one step ({dt} s), got {window_s!r}")


class FitGuard:
    """The recursive law alone, run beside a loaded fit, and the test that rolls the fit back.

    Parameters
    ----------
    shadow : CLOEEstimator
        A one-row estimator of the guarded estimator's configuration (without ``record``); its
        state is overwritten when the guard is armed.
    dt : float
        Step, s.
    threshold : float
        Roll back when the statistic ``D`` passes it (> 0; ``math.inf`` never rolls back).
    window_s : float
        The statistic's memory, s (its leak is ``1 - dt / window_s``; at least one step).

    Attributes
    ----------
    armed : bool
        A fit is loaded and the shadow runs.
    statistic : float
        ``D`` of the last step (0 while not armed).
    failed_determined : int
        Parameters determined by the last fit rolled back (-1: none); fits that determine no more
        are not loaded (:meth:`allows`).
    rollbacks : list of float
        Times (s) of this flight's rollbacks.

    Raises
    ------
    ValueError
        On a ``threshold`` that is not > 0, or a ``window_s`` under one step.
    """

    def __init__(self, shadow: CLOEEstimator, *, dt: float, threshold: float = GUARD_THRESHOLD, window_s: float = GUARD_WINDOW_S) -> None:
        check_guard_arguments(threshold, window_s, dt)
        if shadow.n_batch != 1 or shadow.record:
            raise ValueError("`shadow` must be a one-row estimator without record=True")
        self.shadow = shadow
        self.threshold, self.window_s = float(threshold), float(window_s)
        self.leak = 1.0 - dt / self.window_s
        self._weight = shadow.config[0]["noise_info"]  # R^-1, as the estimator's own law weights by it
        self.reset()

    def reset(self) -> None:
        """A new flight: disarmed, no fit failed."""
        self.armed = False
        self.statistic = 0.0
        self.failed_determined = -1
        self.loaded_determined = -1  # of the fit loaded last
        self.rollbacks: list[float] = []

    def allows(self, n_determined: int) -> bool:
        """Whether a fit that determines ``n_determined`` parameters may be loaded (more than the last one rolled back).

        Parameters
        ----------
        n_determined : int
            Parameters the fit determines.
        """
        return n_determined > self.failed_determined

    def arm(self, estimator: CLOEEstimator, row: int, n_determined: int) -> None:
        """Call just before a fit that determines ``n_determined`` parameters is loaded into ``row``.

        The first load since the last rollback copies ``row`` (the recursive law alone, up to now)
        into the shadow; later loads leave the shadow running, so it stays the law that never loaded.

        Parameters
        ----------
        estimator : CLOEEstimator
            The guarded estimator.
        row : int
            Its row the fit is loaded into.
        n_determined : int
            Parameters the fit determines (recorded if it is rolled back).
        """
        if not self.armed:
            self.shadow.copy_row(0, estimator, row)
            self.armed, self.statistic = True, 0.0
        self.loaded_determined = int(n_determined)

    def step(self, estimator: CLOEEstimator, row: int, z: np.ndarray, u: np.ndarray, x_d: np.ndarray, tau: np.ndarray, *, adapt: bool, time: float) -> bool:
        """Step the shadow on the data ``estimator`` has just absorbed; roll back if the test says so.

        Parameters
        ----------
        estimator : CLOEEstimator
            The guarded estimator, already stepped on this data.
        row : int
            Its row.
        z, u, x_d, tau : arrays of shape (1, 4), (1, 2), (1, 4), (1, 2)
            The step's measurement, applied input, reference and excitation (``CLOEEstimator.step``).
        adapt : bool
            As the estimator's step.
        time : float
            The step's time, s (recorded with a rollback).

        Returns
        -------
        bool
            True if the fit was rolled back at this step.
        """
        if not self.armed:
            return False
        shadow = self.shadow
        shadow._advance(z, u, x_d, tau, adapt)
        e_loaded, e_shadow = estimator.state["e"][row], shadow.state["e"][0]
        w = self._weight
        self.statistic = self.leak * self.statistic + float(e_loaded @ w @ e_loaded - e_shadow @ w @ e_shadow)
        if self.statistic <= self.threshold:  # a NaN statistic (a model gone non-finite) rolls back too
            return False
        estimator.copy_row(row, shadow, 0)  # x_hat and the law as without the loaded fit
        self.armed, self.statistic = False, 0.0
        self.failed_determined = self.loaded_determined
        self.rollbacks.append(float(time))
        return True
