"""The estimator metrics of DESIGN.md that every layer above shares, each defined once.

Contents
--------
- :func:`attenuation_of` -- ``RMSE(x_hat - x) / RMSE(z - x)`` over the end of a flight.
- :func:`determined_within_crb` -- identification scored on the parameters a flight determines
  (CRB under 30 %): how many there are and what fraction lies within 3 CRB-sigma of the truth.

:mod:`benchmarks.harness` re-exports these for the benchmarks; :mod:`agents.evaluation` uses them
to score the estimator while a learned policy flies.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = ["DETERMINED_CRB_PCT", "attenuation_of", "determined_within_crb", "window"]

DETERMINED_CRB_PCT: Final = 30.0  # a parameter whose CRB is under this (% of |Theta_i|) is "determined"


def window(n: int, start_fraction: float) -> slice:
    """The slice ``[int(n * start_fraction):]`` of a time axis of ``n`` entries.

    Parameters
    ----------
    n : int
        Length of the time axis.
    start_fraction : float
        Where the window starts, a fraction of ``n`` in [0, 1).

    Raises
    ------
    ValueError
        If ``start_fraction`` is outside [0, 1).
    """
    if not 0.0 <= start_fraction < 1.0:
        raise ValueError(f"`start_fraction` must be in [0, 1), got {start_fraction!r}")
    return slice(int(n * start_fraction), None)


def attenuation_of(
    x_hat: npt.ArrayLike, measurement: npt.ArrayLike, state: npt.ArrayLike, *, start_fraction: float = 0.5
) -> float:
    """``RMSE(x_hat - x) / RMSE(z - x)`` of time-major arrays over their end: the one definition.

    Every benchmark computes the attenuation (DESIGN.md) through this function.

    Parameters
    ----------
    x_hat, measurement, state : arrays (T + 1, 4)
        Estimate, measurement z and true state x, time on axis 0 (t = 0 first).
    start_fraction : float, default 0.5
        The window starts at entry ``int((T + 1) * start_fraction)`` (0.5: the second half).

    Returns
    -------
    float
        Pooled over the four states; 1 for ``x_hat = z``.
    """
    w = window(int(np.shape(state)[0]), start_fraction)
    num = np.sqrt(np.mean((np.asarray(x_hat)[w] - np.asarray(state)[w]) ** 2))
    den = np.sqrt(np.mean((np.asarray(measurement)[w] - np.asarray(state)[w]) ** 2))
    return float(num / den)


def determined_within_crb(
    theta_hat: npt.ArrayLike,
    crb_std: npt.ArrayLike,
    theta_true: npt.ArrayLike,
    *,
    sigmas: float = 3.0,
    determined_pct: float = DETERMINED_CRB_PCT,
) -> dict[str, float]:
    """Score an estimate on the parameters the flight determines (DESIGN.md, "determined parameters").

    Counting every parameter would reward ignorance: ``theta_hat = 0`` is already within 3 sigma
    of a parameter whose CRB is above 33 %.

    Parameters
    ----------
    theta_hat, crb_std, theta_true : array_like of shape (p,)
        The estimate, the flight's CRB 1-sigma (``inf`` where unidentified) and the truth
        (no zero entries).
    sigmas : float, default 3
        Width of the "within" band, in CRB standard deviations.
    determined_pct : float, default 30
        A parameter is determined when its CRB is under this percentage of ``|theta_true|``.

    Returns
    -------
    dict
        ``n_determined``, ``within_3crb`` (fraction of the determined parameters within
        ``sigmas`` CRB-sigma; NaN when none is determined) and ``crb_median_pct`` (median CRB
        of all parameters, % of ``|theta_true|``).

    Raises
    ------
    ValueError
        If the shapes differ or ``theta_true`` has a zero entry.

    Examples
    --------
    >>> determined_within_crb([1.0, 0.0], [0.1, 10.0], [1.05, 2.0])
    {'n_determined': 1, 'within_3crb': 1.0, 'crb_median_pct': 254.76}
    """
    true = np.asarray(theta_true, dtype=np.float64)
    th = np.asarray(theta_hat, dtype=np.float64)
    crb = np.asarray(crb_std, dtype=np.float64)
    if th.shape != true.shape or crb.shape != true.shape:
        raise ValueError(f"`theta_hat` {th.shape} and `crb_std` {crb.shape} must have the shape of `theta_true` {true.shape}")
    if np.any(true == 0.0):
        raise ValueError("`theta_true` must have no zero entry (errors are relative to it)")
    crb_pct = 100.0 * crb / np.abs(true)
    determined = crb_pct < determined_pct
    n = int(determined.sum())
    within = np.abs(th - true)[determined] <= sigmas * crb[determined]
    return {
        "n_determined": n,
        "within_3crb": float(np.mean(within)) if n else float("nan"),
        "crb_median_pct": float(np.median(crb_pct)),
    }
