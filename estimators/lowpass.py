"""A first-order low-pass filter of the measurement: the trivial denoising reference.

Contents
--------
- :class:`LowPassFilter` -- batched, step by step, exactly discretised.
- :func:`lowpass` -- the same over a recorded sequence.

The continuous filter ``dy/dt = w_c (z - y)``, ``w_c = 2 pi f_c``, is discretised exactly for a
measurement held constant over each step at its newest value, ``z(t) = z_k`` on
``(t_{k-1}, t_k]``::

    y_k = a y_{k-1} + (1 - a) z_k,    a = exp(-w_c dt)                     (1)

(the newest sample is used at once: no extra step of lag). It is initialised with the first
measurement, ``y_0 = z_0``. Its phase lag at a frequency ``f`` is ``atan(f / f_c)``: it cannot
follow the aircraft's fast roll mode (~3.7 rad/s) and filter much noise at the same time.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["LowPassFilter", "lowpass"]

Array = npt.NDArray[np.float64]


def _coefficient(cutoff_hz: float, dt: float) -> float:
    for name, v in (("cutoff_hz", cutoff_hz), ("dt", dt)):
        if not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"`{name}` must be a positive finite number, got {v!r}")
    return math.exp(-2.0 * math.pi * float(cutoff_hz) * float(dt))


class LowPassFilter:
    """Batched first-order low-pass filter, eq. (1) of the module docstring.

    Parameters
    ----------
    cutoff_hz : float
        Cut-off (-3 dB) frequency, Hz.
    dt : float
        Sample step, s.
    dim : int, default 4
        Size of each measurement.
    n_batch : int, default 1

    Attributes
    ----------
    y : ndarray of shape (n_batch, dim) or None
        The filtered signal (None before the first :meth:`update`).
    a : float
        The pole ``exp(-2 pi cutoff_hz dt)``.

    Examples
    --------
    >>> lp = LowPassFilter(cutoff_hz=1.0, dt=0.01, dim=1)
    >>> lp.update(np.array([[1.0]])), lp.update(np.array([[0.0]])).round(4)
    (array([[1.]]), array([[0.9391]]))
    """

    def __init__(self, *, cutoff_hz: float, dt: float, dim: int = 4, n_batch: int = 1) -> None:
        self.a = _coefficient(cutoff_hz, dt)
        self.cutoff_hz, self.dt = float(cutoff_hz), float(dt)
        if not isinstance(dim, (int, np.integer)) or dim < 1:
            raise ValueError(f"`dim` must be a positive int, got {dim!r}")
        if not isinstance(n_batch, (int, np.integer)) or n_batch < 1:
            raise ValueError(f"`n_batch` must be a positive int, got {n_batch!r}")
        self.dim, self.n_batch = int(dim), int(n_batch)
        self.y: Array | None = None

    def reset(self, z0: npt.ArrayLike | None = None, *, rows: npt.ArrayLike | None = None) -> None:
        """Forget the state: the next :meth:`update` re-initialises with its measurement.

        Parameters
        ----------
        z0 : array_like of shape (n_batch, dim), optional
            Start at these measurements instead (as their first update would).
        rows : array of bool, shape (n_batch,), optional
            Restart only these rows, at ``z0`` (required); the others keep their state.

        Raises
        ------
        ValueError
            If ``rows`` is given without ``z0``, before the first update, or with a wrong shape.
        """
        if rows is None:
            self.y = None
            if z0 is not None:
                self.update(z0)
            return
        mask = np.asarray(rows)
        if mask.shape != (self.n_batch,) or mask.dtype != np.bool_:
            raise ValueError(f"`rows` must be a boolean mask of shape ({self.n_batch},), got {mask.dtype} {mask.shape}")
        if z0 is None or self.y is None:
            raise ValueError("`rows` needs `z0` and a started filter (restart every row with reset(z0) first)")
        z = np.asarray(z0, dtype=np.float64)
        if z.shape != (self.n_batch, self.dim) or not np.isfinite(z[mask]).all():
            raise ValueError(f"`z0` must be finite with shape ({self.n_batch}, {self.dim}), got {z.shape}")
        self.y[mask] = z[mask]

    def update(self, z: npt.ArrayLike) -> Array:
        """Filter one measurement, eq. (1).

        Parameters
        ----------
        z : array_like of shape (n_batch, dim)
            The newest measurement.

        Returns
        -------
        ndarray of shape (n_batch, dim)
            ``y_k`` (the filter's own state array: copy it to keep it).

        Raises
        ------
        ValueError
            If ``z`` has another shape or non-finite entries.
        """
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (self.n_batch, self.dim):
            raise ValueError(f"`z` must have shape ({self.n_batch}, {self.dim}), got {z.shape}")
        if not np.isfinite(z).all():
            raise ValueError(f"`z` must be finite, got {z}")
        if self.y is None:
            self.y = z.copy()
        else:
            self.y = self.a * self.y + (1.0 - self.a) * z  # (1)
        return self.y


def lowpass(z: npt.ArrayLike, *, cutoff_hz: float, dt: float) -> Array:
    """Low-pass a recorded sequence, eq. (1), initialised with ``z[0]``.

    Parameters
    ----------
    z : array_like of shape (n_steps, ...)
        Measurements, time on axis 0.
    cutoff_hz, dt : float
        As in :class:`LowPassFilter`.

    Returns
    -------
    ndarray of the shape of ``z``
    """
    a = _coefficient(cutoff_hz, dt)
    z = np.asarray(z, dtype=np.float64)
    if z.ndim < 1 or z.shape[0] < 1:
        raise ValueError(f"`z` must have a non-empty time axis 0, got shape {z.shape}")
    from scipy.signal import lfilter

    # y_k - a y_{k-1} = (1 - a) z_k with y_0 = z_0: initial condition zi = a z_0 (1)
    y, _ = lfilter([1.0 - a], [1.0, -a], z, axis=0, zi=a * z[:1])
    return y
