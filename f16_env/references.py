"""Reference trajectories ``x_d(t)`` for the environment.

A reference is a pure function of time once reset (so every sub-environment of a vector env can
evaluate its own clock), vectorised: ``reference(t)`` with ``t`` of shape ``(...)`` returns
``(..., 4)`` in state units (rad, rad/s). Only the roll angle ``phi`` (index 1) is commanded by the
named references; the other entries are 0, as in the seed.

Names accepted by :func:`make_reference`:

========== =============================================================================
name       reference (roll angle, rad)
========== =============================================================================
square     the seed's: square wave of ``amplitude`` (1 rad) and ``frequency`` (0.1 Hz)
           through the prefilter ``bandwidth / (s + bandwidth)`` (30 rad/s)
sine       ``amplitude * sin(2 pi frequency t)`` (0.5 rad, 0.1 Hz)
step       ``amplitude`` from ``start`` on (0.5 rad at 1 s), prefiltered
doublet    ``+amplitude`` on [start, start + width), ``-amplitude`` on the next ``width``
           (0.5 rad, 1 s, 2 s), prefiltered
random     piecewise-constant levels uniform in ``[-amplitude, amplitude]`` (0.8 rad), each
           held ``hold`` s (5 s), drawn at reset from the env's ``np_random``, prefiltered
constant   ``value`` (a 4-vector, default zeros)
========== =============================================================================

Any callable ``t -> 4-vector`` is accepted too (:class:`CallableReference`). The envs read a
reference from a table on their time grid (:class:`ReferenceTable` for one aircraft,
:class:`ReferenceBatch` for a vector env's rows), never by evaluating it per step. Prefiltered
references are computed in closed form: the response of the first-order filter to a
piecewise-constant signal, exact between switches and summed over the switches of the last
``40 / bandwidth`` s (older ones contribute below ``e^-40``).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

__all__ = [
    "Reference",
    "SquareReference",
    "SineReference",
    "StepReference",
    "DoubletReference",
    "RandomStepReference",
    "ConstantReference",
    "CallableReference",
    "make_reference",
    "REFERENCE_NAMES",
    "ReferenceTable",
    "ReferenceBatch",
    "draws_at_reset",
    "TabulatedSignal",
]

ROLL = 1  # index of phi in the state
TABLE_STEPS = 1000  # steps a TabulatedSignal evaluates at once by default


class Reference:
    """Base class: ``reference(t) -> (..., 4)``; ``reset(rng)`` draws any randomness."""

    def reset(self, rng: np.random.Generator) -> None:
        """Draw the reference's randomness (no-op for deterministic references)."""

    def roll(self, t: np.ndarray) -> np.ndarray:
        """Roll-angle reference in rad, same shape as ``t``."""
        raise NotImplementedError

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """Evaluate ``x_d(t)``, shape ``(..., 4)``."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (4,))
        out[..., ROLL] = self.roll(t)
        return out


def _positive(name: str, value: float) -> float:
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"`{name}` must be a positive finite number, got {value!r}")
    return float(value)


def _finite(name: str, value: float) -> float:
    if not np.isfinite(value):
        raise ValueError(f"`{name}` must be finite, got {value!r}")
    return float(value)


class _PiecewiseConstant(Reference):
    """A piecewise-constant roll command, optionally through ``bandwidth / (s + bandwidth)``."""

    def __init__(self, bandwidth: float | None) -> None:
        self.bandwidth = None if bandwidth is None else _positive("bandwidth", bandwidth)

    def switches(self, t_min: float, t_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Switch times in ``(t_min, t_max]`` and the jump at each (the signal is 0 before t=0)."""
        raise NotImplementedError

    def level(self, t: np.ndarray) -> np.ndarray:
        """The unfiltered command at ``t``."""
        raise NotImplementedError

    def roll(self, t: np.ndarray) -> np.ndarray:
        """Roll-angle reference in rad, same shape as ``t``."""
        out = self.level(t)
        if self.bandwidth is None or t.size == 0:
            return out
        memory = 40.0 / self.bandwidth  # older switches have decayed below e^-40
        times, jumps = self.switches(float(t.min()) - memory, float(t.max()))
        for t_s, jump in zip(times, jumps):
            age = t - t_s
            # Filter response to a step of `jump` at t_s: jump * (1 - e^{-a age}).
            out = out - np.where((age >= 0) & (age < memory), jump * np.exp(-self.bandwidth * np.maximum(age, 0)), 0.0)
        return out


class SquareReference(_PiecewiseConstant):
    """The seed's square wave (amplitude 1 rad, 0.1 Hz) through ``30 / (s + 30)``.

    Parameters
    ----------
    amplitude : float
        Roll command, rad.
    frequency : float
        Hz.
    bandwidth : float or None
        Prefilter bandwidth, rad/s (None: no prefilter).
    """

    def __init__(self, amplitude: float = 1.0, frequency: float = 0.1, bandwidth: float | None = 30.0) -> None:
        super().__init__(bandwidth)
        self.amplitude = _finite("amplitude", amplitude)
        self.frequency = _positive("frequency", frequency)

    def level(self, t: np.ndarray) -> np.ndarray:
        """Unfiltered square wave: +amplitude on the first half period."""
        half = np.floor(2.0 * self.frequency * np.maximum(t, 0.0))
        return np.where(t >= 0, self.amplitude * (1.0 - 2.0 * (half % 2)), 0.0)

    def switches(self, t_min: float, t_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Switches at multiples of the half period; the first is 0 -> +amplitude at t = 0."""
        half_period = 0.5 / self.frequency
        k = np.arange(max(0, int(np.floor(t_min / half_period))), int(np.floor(t_max / half_period)) + 1)
        jumps = np.where(k == 0, self.amplitude, np.where(k % 2 == 1, -2.0, 2.0) * self.amplitude)
        return k * half_period, jumps


class StepReference(_PiecewiseConstant):
    """A roll step of ``amplitude`` rad at ``start`` s, prefiltered.

    Parameters
    ----------
    amplitude : float
        rad.
    start : float
        s.
    bandwidth : float or None
        Prefilter bandwidth, rad/s (None: no prefilter).
    """

    def __init__(self, amplitude: float = 0.5, start: float = 1.0, bandwidth: float | None = 30.0) -> None:
        super().__init__(bandwidth)
        self.amplitude = _finite("amplitude", amplitude)
        self.start = _finite("start", start)

    def level(self, t: np.ndarray) -> np.ndarray:
        """``amplitude`` from ``start`` on."""
        return np.where(t >= self.start, self.amplitude, 0.0)

    def switches(self, t_min: float, t_max: float) -> tuple[np.ndarray, np.ndarray]:
        """One switch at ``start``."""
        return np.array([self.start]), np.array([self.amplitude])


class DoubletReference(_PiecewiseConstant):
    """``+amplitude`` for ``width`` s from ``start``, then ``-amplitude`` for ``width`` s.

    Parameters
    ----------
    amplitude : float
        rad.
    start, width : float
        s.
    bandwidth : float or None
        Prefilter bandwidth, rad/s (None: no prefilter).
    """

    def __init__(
        self, amplitude: float = 0.5, start: float = 1.0, width: float = 2.0, bandwidth: float | None = 30.0
    ) -> None:
        super().__init__(bandwidth)
        self.amplitude = _finite("amplitude", amplitude)
        self.start = _finite("start", start)
        self.width = _positive("width", width)

    def level(self, t: np.ndarray) -> np.ndarray:
        """The doublet command."""
        a, s, w = self.amplitude, self.start, self.width
        return np.where((t >= s) & (t < s + w), a, np.where((t >= s + w) & (t < s + 2 * w), -a, 0.0))

    def switches(self, t_min: float, t_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Three switches: up, down through zero, back to zero."""
        a, s, w = self.amplitude, self.start, self.width
        return np.array([s, s + w, s + 2 * w]), np.array([a, -2 * a, a])


class RandomStepReference(_PiecewiseConstant):
    """Random roll levels, uniform in ``[-amplitude, amplitude]``, each held ``hold`` s.

    Parameters
    ----------
    amplitude : float
        rad.
    hold : float
        s per level.
    horizon : float
        s covered by the drawn levels (the last level is kept past it).
    bandwidth : float or None
        Prefilter bandwidth, rad/s (None: no prefilter).
    """

    def __init__(
        self, amplitude: float = 0.8, hold: float = 5.0, horizon: float = 1000.0, bandwidth: float | None = 30.0
    ) -> None:
        super().__init__(bandwidth)
        self.amplitude = _finite("amplitude", amplitude)
        self.hold = _positive("hold", hold)
        self.horizon = _positive("horizon", horizon)
        self.levels = np.zeros(int(np.ceil(self.horizon / self.hold)) + 1)

    def reset(self, rng: np.random.Generator) -> None:
        """Draw new levels from ``rng`` (the env's ``np_random``)."""
        self.levels = rng.uniform(-self.amplitude, self.amplitude, size=self.levels.shape)

    def level(self, t: np.ndarray) -> np.ndarray:
        """The level of the current hold interval (the last one is kept past ``horizon``)."""
        idx = np.clip(np.floor(np.maximum(t, 0.0) / self.hold).astype(int), 0, self.levels.size - 1)
        return np.where(t >= 0, self.levels[idx], 0.0)

    def switches(self, t_min: float, t_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Switches at multiples of ``hold``."""
        k = np.arange(max(0, int(np.floor(t_min / self.hold))), min(int(np.floor(t_max / self.hold)), self.levels.size - 1) + 1)
        previous = np.where(k > 0, self.levels[np.maximum(k - 1, 0)], 0.0)
        return k * self.hold, self.levels[k] - previous


class SineReference(Reference):
    """``amplitude * sin(2 pi frequency t)`` on the roll angle.

    Parameters
    ----------
    amplitude : float
        rad.
    frequency : float
        Hz.
    """

    def __init__(self, amplitude: float = 0.5, frequency: float = 0.1) -> None:
        self.amplitude = _finite("amplitude", amplitude)
        self.frequency = _positive("frequency", frequency)

    def roll(self, t: np.ndarray) -> np.ndarray:
        """Roll-angle reference in rad."""
        return self.amplitude * np.sin(2.0 * np.pi * self.frequency * t)


class ConstantReference(Reference):
    """A constant reference.

    Parameters
    ----------
    value : array (4,)
        The reference, state units (default zeros).
    """

    def __init__(self, value: Any = (0.0, 0.0, 0.0, 0.0)) -> None:
        value = np.asarray(value, dtype=float)
        if value.shape != (4,) or not np.all(np.isfinite(value)):
            raise ValueError(f"`value` must be a finite 4-vector, got {value!r}")
        self.value = value

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """Evaluate ``x_d(t)``, shape ``(..., 4)``."""
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(self.value, t.shape + (4,)).copy()


class CallableReference(Reference):
    """Wraps a user function ``t (float) -> 4-vector``; its output is checked at every call.

    Parameters
    ----------
    function : callable
        ``t -> x_d`` (state units).
    """

    def __init__(self, function: Callable[[float], Any]) -> None:
        if not callable(function):
            raise TypeError(f"`reference` must be a name or a callable, got {type(function).__name__}")
        self.function = function

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """Evaluate ``x_d(t)``, shape ``(..., 4)``."""
        t = np.asarray(t, dtype=float)
        out = np.array([np.asarray(self.function(float(ti)), dtype=float) for ti in t.reshape(-1)])
        if out.shape != (t.size, 4) or not np.all(np.isfinite(out)):
            raise ValueError(f"the reference callable must return a finite 4-vector, got {out.reshape(t.shape + (-1,))!r}")
        return out.reshape(t.shape + (4,))


_NAMED = {
    "square": SquareReference,
    "sine": SineReference,
    "step": StepReference,
    "doublet": DoubletReference,
    "random": RandomStepReference,
    "constant": ConstantReference,
}
REFERENCE_NAMES = tuple(_NAMED)


def make_reference(reference: str | Callable | Reference, **kwargs: Any) -> Reference:
    """Build a reference from a name (with its keyword arguments), a callable, or pass one through.

    Parameters
    ----------
    reference : str, callable or Reference
        One of ``REFERENCE_NAMES``, a function ``t -> 4-vector``, or a reference object.
    **kwargs
        Parameters of the named reference.

    Raises
    ------
    ValueError
        If the name is unknown, or keyword arguments are given with a callable.
    TypeError
        If a keyword argument is not accepted by the named reference.

    Examples
    --------
    >>> make_reference("square")(0.0).tolist()
    [0.0, 0.0, 0.0, 0.0]
    >>> round(float(make_reference("square")(4.9)[1]), 6)
    1.0
    """
    if isinstance(reference, Reference):
        if kwargs:
            raise ValueError(f"`reference_kwargs` cannot be used with a Reference instance, got {kwargs}")
        return reference
    if isinstance(reference, str):
        if reference not in _NAMED:
            raise ValueError(f"`reference` must be one of {list(_NAMED)} or a callable, got {reference!r}")
        try:
            return _NAMED[reference](**kwargs)
        except TypeError as err:
            raise TypeError(f"`reference_kwargs` for {reference!r}: {err}") from None
    if kwargs:
        raise ValueError(f"`reference_kwargs` cannot be used with a callable reference, got {kwargs}")
    return CallableReference(reference)


def _read_only(values: np.ndarray) -> np.ndarray:
    values.setflags(write=False)
    return values


class TabulatedSignal:
    """Values of a vectorised signal ``f(t) -> (..., d)`` on a grid ``t_k = k * dt``, a chunk at a time.

    Evaluating a closed-form signal (a prefiltered reference, a multi-sine) at every step would
    cost more than the aircraft's integration; a table of the next ``chunk`` steps makes the
    per-step cost an index. A chunk's cost lands on one step (0.1-0.35 ms for 1000 steps of a
    prefiltered square wave inside a flight): a user with a step budget tabulates the episode at
    its reset (:meth:`prefill`).

    Parameters
    ----------
    signal : callable
        ``signal(t)`` with ``t`` of shape (chunk,) returning (chunk, d).
    dt : float
        Step of the grid, s.
    chunk : int
        Number of steps tabulated at once.
    """

    def __init__(self, signal: Callable[[np.ndarray], np.ndarray], dt: float, chunk: int = TABLE_STEPS) -> None:
        self.signal = signal
        self.dt = dt
        self.chunk = chunk
        self._start = 0
        self._values = _read_only(np.zeros((0, 0)))

    def __setstate__(self, state: dict) -> None:
        # A pickled or deep-copied array comes back writeable; the compiled steps that read the
        # table are typed (and cached) for a read-only one, which a writeable one would compile again.
        self.__dict__.update(state)
        self._values.setflags(write=False)

    def clear(self) -> None:
        """Forget the table (after the signal changed, e.g. new random phases)."""
        self._values = _read_only(np.zeros((0, 0)))

    def _validate(self, k: int, values: np.ndarray) -> None:
        """Hook: raise if the tabulated values are not acceptable."""

    def _tabulate(self, k: int) -> np.ndarray:
        values = np.ascontiguousarray(self.signal((k + np.arange(self.chunk)) * self.dt), dtype=np.float64)
        self._validate(k, values)
        return values

    def at(self, k: int) -> np.ndarray:
        """The signal at step ``k`` (a read-only view)."""
        offset = k - self._start
        if not 0 <= offset < len(self._values):
            self._start = k
            self._values = _read_only(self._tabulate(k))
            offset = 0
        return self._values[offset]

    def prefill(self, n: int) -> None:
        """Tabulate steps ``0 .. n - 1`` now (an episode's steps, at its reset), in the chunks that
        :meth:`at` reads from step 0 on, so the values are the same bits; a step past them
        tabulates as before. For a per-step budget: no step of the episode pays for a chunk.

        Parameters
        ----------
        n : int
            Steps to tabulate (rounded up to whole chunks).
        """
        chunks = [self._tabulate(k) for k in range(0, max(int(n), 1), self.chunk)]
        values = np.concatenate(chunks) if len(chunks) > 1 else chunks[0]
        self._start, self._values = 0, _read_only(values)


class ReferenceTable(TabulatedSignal):
    """A reference tabulated on the env's time grid; a reference outside ``envelope`` raises.

    Parameters
    ----------
    reference : Reference
        The reference to tabulate.
    dt : float
        Step of the grid, s.
    envelope : array of shape (4,)
        The env's safe envelope; a reference outside it raises ``ValueError``.
    chunk : int
        Number of steps tabulated at once (the values do not depend on it).
    """

    def __init__(self, reference: Reference, dt: float, envelope: np.ndarray, chunk: int = TABLE_STEPS) -> None:
        super().__init__(reference, dt, chunk)
        self.reference = reference
        self.envelope = np.asarray(envelope, dtype=float)

    def reset(self, rng: np.random.Generator) -> None:
        """Reset the reference's randomness and forget the table."""
        self.reference.reset(rng)
        self.clear()

    def _validate(self, k: int, values: np.ndarray) -> None:
        _check_envelope(values, k, self.dt, self.envelope)


def _check_envelope(values: np.ndarray, k: int, dt: float, envelope: np.ndarray) -> None:
    """Raise ``ValueError`` if the reference tabulated from step ``k`` on leaves ``envelope``."""
    outside = np.abs(values) > envelope
    if outside.any():
        step, idx = np.argwhere(outside)[0]
        raise ValueError(
            f"the reference leaves the safe envelope at t = {(k + step) * dt:.3f} s: "
            f"entry {idx} = {values[step, idx]:.4g}, envelope {envelope[idx]:.4g}"
        )


def draws_at_reset(reference: Reference) -> bool:
    """Whether ``reference.reset`` may draw randomness (it overrides :meth:`Reference.reset`).

    Parameters
    ----------
    reference : Reference
        The reference.

    Examples
    --------
    >>> draws_at_reset(make_reference("random")), draws_at_reset(make_reference("square"))
    (True, False)
    """
    return type(reference).reset is not Reference.reset


class ReferenceBatch:
    """The references of a vector env's ``n`` rows on its time grid, read with one index per step.

    A reference that draws nothing at reset (every named one but ``random``, and callables) is
    the same function of time for every row, so one table over the grid serves all of them; it
    grows a ``chunk`` of steps at a time as the oldest row's clock gets there. A reference that
    draws at reset gets one table per row: each row's next ``chunk_rows`` steps, stacked in one
    ``(n, chunk_rows, 4)`` array; a row is re-tabulated when it resets or its chunk runs out.
    Either way row ``i`` reads ``table[row[i], step - start[i]]`` (:meth:`tables`, which the
    vector env's compiled step indexes; :meth:`at` does it in NumPy), and the values are
    bit-identical to a :class:`ReferenceTable` of the same reference (the tabulated signal does
    not depend on where a chunk starts).

    Parameters
    ----------
    factory : callable
        Builds a fresh reference (one per row if it draws at reset).
    n : int
        Number of rows.
    dt : float
        Step of the grid, s.
    envelope : array of shape (4,)
        The env's safe envelope; a reference outside it raises ``ValueError`` when tabulated.
    chunk : int
        Steps tabulated at once.
    max_table_bytes : int
        Bound on the per-row tables: ``chunk_rows = min(chunk, max_table_bytes / (32 n))``, at
        least 64 steps.

    Attributes
    ----------
    references : list of Reference
        One per row, or a single one shared by every row.
    per_row : bool
        Whether each row has its own reference and table.
    """

    def __init__(
        self,
        factory: Callable[[], Reference],
        n: int,
        dt: float,
        envelope: np.ndarray,
        chunk: int = TABLE_STEPS,
        max_table_bytes: int = 64 * 2**20,
    ) -> None:
        first = factory()
        self.per_row = draws_at_reset(first)
        self.references = [first] + [factory() for _ in range(n - 1)] if self.per_row else [first]
        self.n = n
        self.dt = dt
        self.envelope = np.asarray(envelope, dtype=float)
        self.chunk = chunk
        if self.per_row:
            self.chunk_rows = int(min(chunk, max(64, max_table_bytes // (32 * n))))
            self._table = np.zeros((n, self.chunk_rows, 4))
            self._start = np.zeros(n, dtype=np.int64)
            self._stale = np.ones(n, dtype=bool)
        else:
            self._table = np.zeros((0, 4))
        self._rows = np.arange(n)
        self._shared_rows = np.zeros(n, dtype=np.int64)  # every row reads table 0 from step 0

    def reset_rows(self, rows: np.ndarray, rng: np.random.Generator) -> None:
        """Draw the references of ``rows`` anew from ``rng``, in row order (nothing to draw for a
        shared reference).

        Parameters
        ----------
        rows : int array
            Rows, in the order they draw.
        rng : np.random.Generator
            The env's ``np_random``.
        """
        if self.per_row:
            for i in rows.tolist():
                self.references[i].reset(rng)
            self._stale[rows] = True

    def _tabulate(self, reference: Reference, k: int, count: int) -> np.ndarray:
        values = np.ascontiguousarray(reference((k + np.arange(count)) * self.dt), dtype=np.float64)
        _check_envelope(values, k, self.dt, self.envelope)
        return values

    def tables(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Make sure every row's table covers its clock, and return where each row reads it.

        Row ``i``'s reference at step ``steps[i]`` is ``table[row[i], steps[i] - start[i]]``;
        the vector env's compiled step reads it there (:func:`f16_env.simulation.finish_step`).

        Parameters
        ----------
        steps : int array (n,)
            Each row's step index (its clock).

        Returns
        -------
        table : array (m, length, 4)
            The tables: one shared by every row (m = 1), or one per row.
        row, start : int arrays (n,)
            The table each row reads, and the step of its first entry.
        """
        if not self.per_row:
            while steps.max() >= self._table.shape[0]:
                more = self._tabulate(self.references[0], self._table.shape[0], self.chunk)
                self._table = np.concatenate([self._table, more])
            return self._table[None], self._shared_rows, self._shared_rows
        offset = steps - self._start
        stale = self._stale | (offset < 0) | (offset >= self.chunk_rows)
        if stale.any():
            for i in np.flatnonzero(stale):
                self._table[i] = self._tabulate(self.references[i], int(steps[i]), self.chunk_rows)
                self._start[i] = steps[i]
            self._stale[:] = False
        return self._table, self._rows, self._start

    def at(self, steps: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write row ``i``'s reference at step ``steps[i]`` into ``out[i]``, for every row.

        Parameters
        ----------
        steps : int array (n,)
            Each row's step index (its clock).
        out : array (n, 4)
            Written in place.

        Returns
        -------
        array (n, 4)
            ``out``.
        """
        table, row, start = self.tables(steps)
        out[:] = table[row, steps - start]
        return out
