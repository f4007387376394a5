"""Per-row excitation signals for the vector estimator wrappers.

Contents
--------
- :class:`ExcitationRows` -- one excitation signal per row of a vector env, each row at its own
  clock, drawn anew when the row's episode starts, with the single wrappers' values.

The single :class:`~estimators.CLOEWrapper` draws its excitation's random part from the env's
``np_random`` at every reset and reads tau from a :class:`~f16_env.references.TabulatedSignal`
(chunks of ``TABLE_STEPS`` = 1000 steps from t = 0). Row ``i`` of :class:`ExcitationRows` reproduces that number
for number:

- a :class:`~estimators.excitation.MultiSine` (the default) is advanced by one compiled call per
  step over every row, with the recurrence of its tabulation (:func:`_multisine_rows`): a
  rotation through ``omega dt`` each step, re-started from the exact sine every 64 steps and at
  every chunk, with the chunk's own ``dt``; its random time shifts are drawn for the
  rows that reset, in row order, as ``uniform(0, period, (k, dim))`` (the numbers ``k``
  successive ``MultiSine.reset`` calls draw);
- :class:`~estimators.excitation.NoExcitation` is zero and draws nothing;
- any other signal gets one copy per row, reset with the env's generator in row order, and a
  per-row table of the same chunks (memory ``8 * dim * TABLE_STEPS`` bytes per row).
"""

from __future__ import annotations

import copy
import math
from typing import Final

import numba
import numpy as np
import numpy.typing as npt

from estimators.excitation import Excitation, MultiSine, NoExcitation
from f16_env.references import TABLE_STEPS

__all__ = ["ExcitationRows"]

Array = npt.NDArray[np.float64]

_CHUNK: Final = TABLE_STEPS  # steps per chunk of TabulatedSignal (the single wrapper's table)
_RESTART: Final = 64  # _sum_of_sines re-starts each line from the exact sine every 64 grid points


class ExcitationRows:
    """The excitation tau of every row of a vector env, at each row's own step.

    Parameters
    ----------
    excitation : Excitation
        The signal (a template: it is not modified).
    n : int
        Number of rows.
    dt : float
        The env's step, s.

    Attributes
    ----------
    dim : int
        Width of tau.
    """

    def __init__(self, excitation: Excitation, n: int, dt: float) -> None:
        if not isinstance(excitation, Excitation):
            raise TypeError(f"`excitation` must be an Excitation, got {type(excitation).__name__}")
        self.excitation = excitation
        self.dim: Final = excitation.dim
        self.n: Final = int(n)
        self.dt: Final = float(dt)
        self._kind: Final = "multisine" if type(excitation) is MultiSine else ("none" if isinstance(excitation, NoExcitation) else "table")
        self._value = np.zeros((self.n, self.dim))
        self._last = np.full(self.n, -1, dtype=np.int64)  # step of _value per row; -1: none yet
        if self._kind == "multisine":
            # the lines of every channel; every row starts at the signal's own phases
            self._omega, self._channel, self._gain = (np.ascontiguousarray(a) for a in excitation.lines)
            n_lines = self._omega.shape[0]
            self._phase0 = np.broadcast_to(excitation.line_phases(excitation.shifts), (self.n, n_lines)).copy()
            self._sin = np.zeros((self.n, n_lines))
            self._cos = np.zeros((self.n, n_lines))
            self._rot = np.zeros((self.n, 2, n_lines))
        elif self._kind == "table":
            self._signals = [copy.deepcopy(excitation) for _ in range(self.n)]
            self._table = np.zeros((self.n, _CHUNK, self.dim))
            self._chunk = np.full(self.n, -1, dtype=np.int64)

    def reset(self, rows: npt.NDArray[np.bool_], rng: np.random.Generator) -> None:
        """Draw the random part of the rows in ``rows`` from ``rng`` (in row order).

        Parameters
        ----------
        rows : bool array (n,)
            The rows whose episodes start.
        rng : numpy.random.Generator
            The vector env's ``np_random``.
        """
        idx = np.flatnonzero(rows)
        self._last[idx] = -1
        if idx.size == 0 or self._kind == "none":
            return
        if self._kind == "multisine":
            self._phase0[idx] = self.excitation.line_phases(self.excitation.draw_shifts(rng, idx.size))
        else:
            for i in idx:
                self._signals[i].reset(rng)
            self._chunk[idx] = -1

    def at(self, steps: npt.NDArray[np.int64]) -> Array:
        """tau of row ``i`` at its step ``steps[i]``, shape (n, dim) (the object's own array).

        Parameters
        ----------
        steps : int array (n,)
            Each row's step since its reset (its clock); a row asked for the step it was last
            asked for gets the same value.
        """
        if self._kind == "multisine":
            _multisine_rows(steps, self.dt, _CHUNK, self._omega, self._phase0, self._channel, self._gain,
                            self._sin, self._cos, self._rot, self._last, self._value)  # fmt: skip
        elif self._kind == "table":
            chunk = steps // _CHUNK
            for i in np.flatnonzero(chunk != self._chunk):
                k0 = int(chunk[i]) * _CHUNK  # TabulatedSignal.at, after a reset at step 0
                self._table[i] = self._signals[i]((k0 + np.arange(_CHUNK)) * self.dt)
                self._chunk[i] = chunk[i]
            self._value[:] = self._table[np.arange(self.n), steps - chunk * _CHUNK]
            self._last[:] = steps
        return self._value


@numba.njit(cache=True)
def _multisine_rows(steps, dt, chunk, omega, phase0, channel, gain, s, c, rot, last, out):
    """``out[i] = tau_i(steps[i] dt)``: :func:`estimators.excitation._sum_of_sines` row by row.

    The tabulation of a chunk of ``chunk`` steps from ``k0`` evaluates each line exactly at the
    chunk's points ``j = 0, 64, 128, ...`` and rotates it through ``omega dt_chunk`` in between,
    ``dt_chunk = (t_{chunk-1} - t_0) / (chunk - 1)`` from the chunk's ends; here each row keeps its lines'
    sine and cosine and does the same, one step at a time.
    """
    n_lines = omega.shape[0]
    for i in range(steps.shape[0]):
        k = steps[i]
        if k == last[i]:
            continue
        j = k % chunk
        k0 = k - j
        sequential = k == last[i] + 1 and last[i] >= 0
        if j == 0 or not sequential:
            t_first = float(k0) * dt
            dt_chunk = (float(k0 + chunk - 1) * dt - t_first) / (chunk - 1)
            for l in range(n_lines):
                rot[i, 0, l] = math.sin(omega[l] * dt_chunk)
                rot[i, 1, l] = math.cos(omega[l] * dt_chunk)
        for m in range(out.shape[1]):
            out[i, m] = 0.0
        t = float(k) * dt
        for l in range(n_lines):
            if j % 64 != 0 and sequential:
                s_l = s[i, l] * rot[i, 1, l] + c[i, l] * rot[i, 0, l]
                c[i, l] = c[i, l] * rot[i, 1, l] - s[i, l] * rot[i, 0, l]
                s[i, l] = s_l
            else:
                arg = omega[l] * t + phase0[i, l]
                s[i, l], c[i, l] = math.sin(arg), math.cos(arg)
            out[i, channel[l]] += gain[l] * s[i, l]
        last[i] = k
