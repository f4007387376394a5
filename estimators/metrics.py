"""The estimator metrics of DESIGN.md that every layer above shares, each defined once.

Contents
--------
- :func:`attenuation_of` -- ``RMSE(x_hat - x) / RMSE(z - x)`` over the end of a flight.
- :func:`determined_within_crb` -- identification scored on the parameters a flight determines
  (CRB under 30 %): how many there are and what fraction lies within 3 CRB-sigma of the truth.
- :func:`calibration_within_std` -- calibration of the reported ``theta_std`` on the determined
  parameters: the fractions within 1, 2, 3 ``theta_std`` (Gaussian 68 / 95 / 99.7 %) and the
  median ``theta_std / CRB``.
- :func:`directions_within_crb` -- the same score on the identifiable directions (eigenvectors of
  the relative Fisher information, :func:`estimators.crb.identifiable_directions`).

:mod:`benchmarks.harness` re-exports these for the benchmarks; :mod:`agents.evaluation` uses them
to score the estimator while a learned policy flies.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = [
    "DETERMINED_CRB_PCT",
    "GAUSSIAN_COVERAGE",
    "attenuation_of",
    "determined_within_crb",
    "calibration_within_std",
    "directions_within_crb",
    "window",
]

DETERMINED_CRB_PCT: Final = 30.0  # a parameter whose CRB is under this (% of |Theta_i|) is "determined"
GAUSSIAN_COVERAGE: Final = (0.6827, 0.9545, 0.9973)  # P(|N(0, 1)| <= 1, 2, 3): a calibrated std's coverage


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


def _relative_inputs(theta_true: npt.ArrayLike, **arrays: npt.ArrayLike) -> tuple[np.ndarray, ...]:
    true = np.asarray(theta_true, dtype=np.float64)
    if true.ndim != 1 or np.any(true == 0.0) or not np.all(np.isfinite(true)):
        raise ValueError(f"`theta_true` must be a finite 1-D array with no zero entry (errors are relative to it), got {true!r}")
    out = [true]
    for name, value in arrays.items():
        a = np.asarray(value, dtype=np.float64)
        if a.shape != true.shape:
            raise ValueError(f"`{name}` must have the shape of `theta_true` {true.shape}, got {a.shape}")
        out.append(a)
    return tuple(out)


def calibration_within_std(
    theta_hat: npt.ArrayLike,
    theta_std: npt.ArrayLike,
    crb_std: npt.ArrayLike,
    theta_true: npt.ArrayLike,
    *,
    sigmas: tuple[float, ...] = (1.0, 2.0, 3.0),
    determined_pct: float = DETERMINED_CRB_PCT,
) -> dict[str, object]:
    """Calibration of reported standard errors on the determined parameters (DESIGN.md, "calibration").

    A parameter is determined when its CRB is under ``determined_pct`` % of ``|theta_true_i|``
    (as in :func:`determined_within_crb`). For a calibrated, Gaussian estimate the fraction of
    them with ``|theta_hat_i - theta_true_i| <= k theta_std_i`` is near
    :data:`GAUSSIAN_COVERAGE` (68.3 / 95.4 / 99.7 % for k = 1, 2, 3). Coverage alone can be met
    by wide errors, so the median ``theta_std_i / CRB_i`` over the same parameters comes with it.

    Parameters
    ----------
    theta_hat, theta_std, crb_std, theta_true : array_like of shape (p,)
        The estimate, its reported 1-sigma, the flight's CRB 1-sigma (``inf`` where
        unidentified) and the truth (no zero entries).
    sigmas : tuple of float, default (1, 2, 3)
        The band widths k, in reported standard deviations.
    determined_pct : float, default 30
        The determined-parameter threshold, % of ``|theta_true_i|``.

    Returns
    -------
    dict
        ``n_determined`` (int), ``n_within`` (tuple of int, one per k: counts, for pooling over
        runs), ``within`` (tuple of float, the fractions; NaN when none is determined) and
        ``std_over_crb_median`` (float; NaN when none is determined).

    Raises
    ------
    ValueError
        If the shapes differ or ``theta_true`` has a zero or non-finite entry.

    Examples
    --------
    >>> r = calibration_within_std([1.05, 2.5, 0.0], [0.1, 0.1, 1.0], [0.1, 0.2, 10.0], [1.0, 2.0, 3.0])
    >>> r["n_determined"], r["n_within"], r["within"], r["std_over_crb_median"]
    (2, (1, 1, 1), (0.5, 0.5, 0.5), 0.75)
    """
    true, th, sd, crb = _relative_inputs(theta_true, theta_hat=theta_hat, theta_std=theta_std, crb_std=crb_std)
    determined = 100.0 * crb / np.abs(true) < determined_pct
    n = int(determined.sum())
    err = np.abs(th - true)[determined]
    counts = tuple(int(np.sum(err <= k * sd[determined])) for k in sigmas)
    return {
        "n_determined": n,
        "n_within": counts,
        "within": tuple(c / n if n else float("nan") for c in counts),
        "std_over_crb_median": float(np.median(sd[determined] / crb[determined])) if n else float("nan"),
    }


def directions_within_crb(
    theta_hat: npt.ArrayLike,
    theta_true: npt.ArrayLike,
    rel_std: npt.ArrayLike,
    directions: npt.ArrayLike,
    *,
    sigmas: float = 3.0,
    determined_pct: float = DETERMINED_CRB_PCT,
) -> dict[str, float]:
    """Score an estimate on the flight's identifiable directions of the parameter space.

    With the relative error ``e_i = (theta_hat_i - theta_true_i) / |theta_true_i|`` and the unit
    directions ``v_k`` of the relative Fisher information (relative CRB 1-sigma ``s_k``,
    :func:`estimators.crb.identifiable_directions`), a direction is determined when
    ``100 s_k < determined_pct``, and the estimate is within the band on it when

    .. math::  |v_k^\\top e| \\le \\mathrm{sigmas}\\; s_k.            (1)

    For an efficient estimate ``v_k^T e ~ N(0, s_k^2)`` independently over k: the directions are
    the coordinates in which the CRB is diagonal.

    Parameters
    ----------
    theta_hat, theta_true : array_like of shape (p,)
        The estimate and the truth (no zero entries).
    rel_std : array_like of shape (m,)
        Relative CRB 1-sigma of each direction (a fraction, ``inf`` where unidentified).
    directions : array_like of shape (p, m)
        The unit directions, columns, in relative coordinates.
    sigmas : float, default 3
        Width of the band, in CRB standard deviations.
    determined_pct : float, default 30
        A direction is determined when its relative CRB is under this percentage.

    Returns
    -------
    dict
        ``n_directions`` (determined ones), ``n_within`` and ``within`` (their fraction within
        the band; NaN when none is determined).

    Raises
    ------
    ValueError
        On inconsistent shapes or a zero entry of ``theta_true``.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[1.0, 1.0], [1.0, -1.0]]) / np.sqrt(2.0)
    >>> directions_within_crb([1.1, 2.0], [1.0, 2.0], [0.01, 0.5], v)
    {'n_directions': 1, 'n_within': 0, 'within': 0.0}
    """
    true, th = _relative_inputs(theta_true, theta_hat=theta_hat)
    s = np.asarray(rel_std, dtype=np.float64)
    v = np.asarray(directions, dtype=np.float64)
    if s.ndim != 1 or v.shape != (true.shape[0], s.shape[0]):
        raise ValueError(f"`directions` must have shape ({true.shape[0]}, m) and `rel_std` (m,), got {v.shape} and {s.shape}")
    determined = 100.0 * s < determined_pct
    proj = v.T @ ((th - true) / np.abs(true))
    n = int(determined.sum())
    k = int(np.sum(np.abs(proj[determined]) <= sigmas * s[determined]))  # (1)
    return {"n_directions": n, "n_within": k, "within": k / n if n else float("nan")}
