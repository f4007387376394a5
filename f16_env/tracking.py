"""Tracking metrics of a flight (DESIGN.md, "tracking"), named the same in code, tables and plots.

They live in the env layer because they score how the aircraft followed its reference, whoever
flew it: the agents, the estimators' excitation design and the benchmarks all use them.

Contents
--------
- :func:`settled_mask` -- the second half of each hold of the roll reference.
- :func:`tracking_metrics` -- ``roll_rmse``, ``roll_rmse_settled`` (and its split into a steady
  offset and a jitter), ``surface_rate_rms_deg`` (and per surface), ``saturation_fraction`` of one
  recorded flight.

Roll RMSE over a whole flight is dominated by the +-1 rad steps of the square wave (0.614 rad
with the seed's LQR on the true state, 0.617 on the raw measurement): it cannot show what
denoising does. ``roll_rmse_settled`` scores only the second half of each reference hold, where
a good controller has converged and what is left is the noise it lets through;
``surface_rate_rms_deg`` measures the sensor noise passed on to the actuators.

Index convention (as :mod:`benchmarks.harness`): entry ``k`` is what ``info`` held after
``reset`` (k = 0) or after the k-th step; ``applied_action[k]`` is the deflection held over the
step that ended at entry ``k`` (zeros at reset).

Examples
--------
>>> import numpy as np
>>> ref = np.r_[np.zeros(10), np.ones(10)]            # one switch at entry 10
>>> settled_mask(ref).nonzero()[0]
array([ 5,  6,  7,  8,  9, 15, 16, 17, 18, 19])
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = ["SWITCH_THRESHOLD_RAD", "TRACKING_KEYS", "settled_mask", "tracking_metrics"]

SWITCH_THRESHOLD_RAD: Final = 1e-3  # a per-step change of the roll reference above this is a move
ROLL: Final = 1  # index of the roll angle in the state
TRACKING_KEYS: Final = (
    "roll_rmse",
    "roll_rmse_settled",
    "roll_offset_settled",
    "roll_jitter_settled",
    "surface_rate_rms_deg",
    "aileron_rate_rms_deg",
    "rudder_rate_rms_deg",
    "saturation_fraction",
)


def settled_mask(roll_reference: npt.ArrayLike, *, threshold: float = SWITCH_THRESHOLD_RAD) -> np.ndarray:
    """Mark the second half of each hold of a roll reference.

    A hold runs from the onset of one reference move (a per-step change above ``threshold``
    after a step below it) to the next onset; the flight's start opens the first hold. A
    reference that never rests (a sine moves by more than 1 mrad per step nearly everywhere)
    has onsets only where it turns, and a constant one is a single hold: the second half of the
    flight.

    Parameters
    ----------
    roll_reference : array_like of shape (T + 1,)
        The roll reference at each entry, rad.
    threshold : float
        Per-step change that counts as a move, rad.

    Returns
    -------
    ndarray of bool, shape (T + 1,)
    """
    ref = np.asarray(roll_reference, dtype=np.float64)
    if ref.ndim != 1 or ref.size == 0:
        raise ValueError(f"`roll_reference` must be a non-empty 1-D array, got shape {ref.shape}")
    moving = np.r_[False, np.abs(np.diff(ref)) > threshold]
    onsets = np.flatnonzero(moving & ~np.r_[False, moving[:-1]])
    edges = np.r_[0, onsets[onsets > 1], ref.size]  # a move from entry 1 on is the first hold's
    mask = np.zeros(ref.size, dtype=bool)
    for start, stop in zip(edges[:-1], edges[1:]):
        mask[start + (stop - start) // 2 : stop] = True
    return mask


def tracking_metrics(
    state: npt.ArrayLike,
    reference: npt.ArrayLike,
    applied_action: npt.ArrayLike,
    action_limits: npt.ArrayLike,
) -> dict[str, float]:
    """Tracking and surface-activity metrics of one recorded flight.

    Parameters
    ----------
    state, reference : arrays of shape (T + 1, 4)
        True state and reference (rad, rad/s), entry 0 at reset.
    applied_action : array of shape (T + 1, 2)
        Deflections held over the step that ended at each entry, deg (entry 0 unused).
    action_limits : array_like of shape (2,)
        The surfaces' limits, deg.

    Returns
    -------
    dict
        ``roll_rmse`` (rad, every entry), ``roll_rmse_settled`` (rad, :func:`settled_mask`),
        its split ``roll_offset_settled`` (RMS of each hold's mean settled error: a steady offset
        the controller holds) and ``roll_jitter_settled`` (RMS about that mean: the noise let
        through, and a convergence still under way), with ``offset**2 + jitter**2 = settled**2``,
        ``surface_rate_rms_deg`` (RMS change of a surface per step, pooled over both, deg),
        ``aileron_rate_rms_deg``, ``rudder_rate_rms_deg``, ``saturation_fraction`` (fraction of
        step-surface pairs at a limit). NaN where the flight is too short.
    """
    x = np.asarray(state, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    u = np.asarray(applied_action, dtype=np.float64)[1:]  # the inputs actually flown
    limits = np.asarray(action_limits, dtype=np.float64)
    err = x[:, ROLL] - ref[:, ROLL]
    settled = settled_mask(ref[:, ROLL])
    rates = np.diff(u, axis=0)
    nan = float("nan")
    offset, jitter = _settled_split(err, settled) if settled.any() else (nan, nan)
    return {
        "roll_rmse": float(np.sqrt(np.mean(err**2))),
        "roll_rmse_settled": float(np.sqrt(np.mean(err[settled] ** 2))) if settled.any() else nan,
        "roll_offset_settled": offset,
        "roll_jitter_settled": jitter,
        "surface_rate_rms_deg": float(np.sqrt(np.mean(rates**2))) if rates.size else nan,
        "aileron_rate_rms_deg": float(np.sqrt(np.mean(rates[:, 0] ** 2))) if rates.size else nan,
        "rudder_rate_rms_deg": float(np.sqrt(np.mean(rates[:, 1] ** 2))) if rates.size else nan,
        # at a limit to within rounding: the env clips to +-1 and scales by the limit
        "saturation_fraction": float(np.mean(np.abs(u) >= limits * (1.0 - 1e-9))) if u.size else nan,
    }


def _settled_split(err: np.ndarray, settled: np.ndarray) -> tuple[float, float]:
    """RMS of each settled stretch's mean error, and RMS of the error about it (entries weighted)."""
    stretch = np.cumsum(settled & ~np.r_[False, settled[:-1]])[settled]  # 1, 2, ...: one per hold
    e = err[settled]
    counts = np.bincount(stretch)[1:]
    means = np.bincount(stretch, weights=e)[1:] / counts
    about = e - means[stretch - 1]
    return float(np.sqrt(np.sum(counts * means**2) / e.size)), float(np.sqrt(np.mean(about**2)))
