"""Excitation signals tau(t) for the persistent-excitation (PE) condition (seed eq. 7-8, 48).

Contents
--------
- :class:`Excitation` -- the base: ``tau = signal(t)``, ``signal.dim``, ``signal.reset(rng)``.
- :class:`ExpSine` -- the seed's "exponential sinusoidal function with different frequencies".
- :class:`MultiSine` -- a Schroeder-phased multi-sine over a frequency band (low crest factor).
- :class:`PRBS` -- a maximum-length pseudo-random binary sequence with a clock period.
- :class:`NoExcitation` -- tau = 0.
- :func:`get_excitation` -- build one by name: ``"exp_sine"``, ``"multisine"``, ``"prbs"``, ``"none"``.

Every signal is a pure function of time once constructed (or reset): ``signal(t)`` accepts a
scalar or an array of times of any shape and returns an array of shape ``t.shape + (dim,)``, so a
vector environment can evaluate each sub-environment at its own time. ``dim`` is 4 when tau is
added to the measurement (seed cases A-D, eq. 8, units of the state: rad, rad/s) and 2 when it is
added to the control input (case E, eq. 48, degrees of aileron and rudder). Randomness (phases,
time shifts) is drawn only at :meth:`Excitation.reset` from an explicitly passed
``np.random.Generator``; before the first reset a documented deterministic choice is used.

References
----------
.. [1] A. Perrusquia and W. Guo, "Physics informed trajectory inference of a class of nonlinear
       systems using a closed-loop output error technique", IEEE T-SMC: Systems 53(12), 2023, §VI.
.. [2] M. R. Schroeder, "Synthesis of low-peak-factor signals and binary sequences with low
       autocorrelation", IEEE Trans. Inf. Theory 16(1), 1970.
.. [3] L. Ljung, "System Identification: Theory for the User", 2nd ed., 1999, §13.3 (PRBS,
       multi-sines, persistence of excitation of order n).
"""

from __future__ import annotations

import math
from typing import Final

import numba
import numpy as np
import numpy.typing as npt

__all__ = ["Excitation", "ExpSine", "MultiSine", "PRBS", "NoExcitation", "get_excitation", "EXCITATION_NAMES", "design"]

# Default frequencies of the exp-sine (Hz): roughly log-spaced and pairwise incommensurate, from
# below the roll reference (0.1 Hz) to the roll-subsidence / Dutch-roll range (about 0.5-3 Hz).
_EXP_SINE_FREQS_HZ: Final = (0.07, 0.19, 0.43, 0.97, 1.73, 3.11)

# Feedback taps of maximum-length Fibonacci LFSRs x^n + x^m + 1 (order n: tap m), period 2^n - 1.
_LFSR_TAPS: Final = {3: 2, 4: 3, 5: 3, 6: 5, 7: 6, 9: 5, 10: 7, 11: 9, 15: 14}


def _check_dim(dim: int) -> int:
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise ValueError(f"`dim` must be a positive integer (4: on the measurement, 2: on the input), got {dim!r}")
    return int(dim)


def _check_positive(name: str, value: float, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a real number, got {value!r}") from None
    if not np.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"`{name}` must be finite and {bound}, got {value!r}")
    return v


def _check_array(name: str, value: npt.ArrayLike, allow_zero: bool, shape_hint: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.size == 0:
        raise ValueError(f"`{name}` must not be empty ({shape_hint}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0) or (not allow_zero and np.any(arr == 0.0)):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"`{name}` must be finite and {bound} ({shape_hint}), got {value!r}")
    return arr


class Excitation:
    """Base of the excitation signals: ``tau = signal(t)`` of shape ``t.shape + (dim,)``.

    Subclasses implement :meth:`_evaluate` on a flat float array of times and
    :meth:`_draw` (the random part drawn at :meth:`reset`).

    Attributes
    ----------
    dim : int
        Width of tau: 4 on the measurement (cases A-D), 2 on the control input in deg (case E).
    """

    dim: int

    def __init__(self, dim: int) -> None:
        self.dim = _check_dim(dim)

    def __call__(self, t: npt.ArrayLike) -> np.ndarray:
        """Evaluate tau at time(s) ``t`` (s), shape ``np.shape(t) + (dim,)``.

        For a per-step loop over a known horizon it is cheaper to evaluate the whole time grid
        once (``signal(np.arange(n) * dt)``) and index the table.

        Raises
        ------
        ValueError
            If ``t`` has a non-finite entry.
        """
        t = np.asarray(t, dtype=float)
        if not math.isfinite(t.sum()):
            raise ValueError(f"`t` must be finite, got {t!r}")
        flat = t.reshape(-1)
        return self._evaluate(flat).reshape(t.shape + (self.dim,))

    def reset(self, rng: np.random.Generator) -> "Excitation":
        """Draw the signal's random part (phases or shifts) from ``rng``; returns ``self``.

        Raises
        ------
        TypeError
            If ``rng`` is not a ``numpy.random.Generator``.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"`rng` must be a numpy.random.Generator, got {type(rng).__name__}")
        self._draw(rng)
        return self

    def _evaluate(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _draw(self, rng: np.random.Generator) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class NoExcitation(Excitation):
    """tau = 0 (no excitation), for ablations and for the wrappers' ``excitation="none"``.

    Parameters
    ----------
    dim : int
        Width of tau (2 on the input, 4 on the measurement).
    """

    def __init__(self, dim: int = 2) -> None:
        super().__init__(dim)

    def _evaluate(self, t: np.ndarray) -> np.ndarray:
        return np.zeros((t.size, self.dim))

    def _draw(self, rng: np.random.Generator) -> None:
        return None


class ExpSine(Excitation):
    r"""The seed's "exponential sinusoidal function with different frequencies" (§VI).

    .. math::  \tau_j(t) = \sum_k a_{jk}\, e^{-\sigma_k t}\, \sin(2\pi f_k t + \varphi_{jk})

    The seed names the family but not its form. We read it as a sum of exponentially weighted
    sinusoids (the damped-sinusoid "exponential sinusoid" of signal processing) and make the
    decay rates ``sigma`` an argument, **zero by default**: with ``sigma > 0`` the signal dies out,
    the windowed integral (7) tends to zero and the PE condition fails for large t (Lemma 1 asks
    for ``beta_0 > 0`` uniformly in t), so a decaying excitation only suits a finite
    identification phase. The other reading, the exponential of a sinusoid ``exp(sin(w t))``, has
    a non-zero mean (a bias on the input) and harmonics it does not control, so it is not used.
    Different frequencies on every channel, each channel with its own phases, make the channels
    independent; the default frequencies (Hz) are incommensurate and span 0.07-3.1 Hz.

    Parameters
    ----------
    dim : int
        4 (tau on the measurement) or 2 (tau on the control input, deg).
    amplitude : float or array of shape (dim,) or (dim, n_freq)
        Amplitude of each sinusoid; a scalar or per-channel value is shared by the sinusoids.
        Units of tau (state units for dim 4, deg for dim 2). Default 1.
    frequencies : array of shape (n_freq,)
        Frequencies in Hz, > 0.
    decay : float or array of shape (n_freq,)
        Decay rates sigma in 1/s, >= 0 (default 0: persistently exciting).

    Raises
    ------
    ValueError
        If an argument is non-finite, negative (or zero for frequencies), or has a wrong shape.

    Examples
    --------
    >>> sig = ExpSine(dim=2, amplitude=2.0)
    >>> sig(np.zeros((3, 5))).shape
    (3, 5, 2)
    """

    def __init__(
        self,
        dim: int = 2,
        amplitude: npt.ArrayLike = 1.0,
        frequencies: npt.ArrayLike = _EXP_SINE_FREQS_HZ,
        decay: npt.ArrayLike = 0.0,
    ) -> None:
        super().__init__(dim)
        freqs = _check_array("frequencies", frequencies, False, "shape (n_freq,), Hz").reshape(-1)
        n_freq = freqs.size
        amp = _check_array("amplitude", amplitude, True, f"scalar, ({self.dim},) or ({self.dim}, {n_freq})")
        if amp.ndim == 1 and amp.shape == (self.dim,):
            amp = amp[:, None]
        try:
            amp = np.broadcast_to(amp, (self.dim, n_freq)).copy()
        except ValueError:
            raise ValueError(
                f"`amplitude` must be a scalar or have shape ({self.dim},) or ({self.dim}, {n_freq}), got {amp.shape}"
            ) from None
        sig = _check_array("decay", decay, True, f"scalar or ({n_freq},), 1/s")
        try:
            sig = np.broadcast_to(sig.reshape(-1) if sig.ndim else sig, (n_freq,)).copy()
        except ValueError:
            raise ValueError(f"`decay` must be a scalar or have shape ({n_freq},), got {sig.shape}") from None
        self.amplitude = amp
        self.frequencies = freqs
        self.decay = sig
        # Deterministic phases before the first reset: channel j shifted by 2 pi j k / (dim + 1).
        k = np.arange(n_freq)
        self.phases = 2.0 * np.pi * np.outer(np.arange(self.dim), k) / (self.dim + 1)

    def _evaluate(self, t: np.ndarray) -> np.ndarray:
        arg = t[:, None, None] * (2.0 * np.pi * self.frequencies) + self.phases  # (n_t, dim, n_freq)
        terms = np.sin(arg) * self.amplitude
        if np.any(self.decay):
            terms *= np.exp(-np.outer(t, self.decay))[:, None, :]
        return terms.sum(axis=-1)

    def _draw(self, rng: np.random.Generator) -> None:
        self.phases = rng.uniform(0.0, 2.0 * np.pi, size=self.phases.shape)


class MultiSine(Excitation):
    r"""A multi-sine with Schroeder phases: low crest factor for a given spectrum.

    The harmonics ``f_k = k / period`` inside ``[f_min, f_max]`` are shared out between the
    channels in turn (channel j gets every dim-th harmonic), so the channels are orthogonal over a
    period -- the usual design for identifying a multi-input system. On each channel the phases
    are Schroeder's ``phi_k = -pi k (k - 1) / K`` (k = 1..K), which keep the peak close to the
    RMS (crest factor typically 1.5-2, e.g. 1.9 for 15 harmonics on every other line, instead of
    about sqrt(2K) for aligned phases; see :meth:`crest_factor`). Every harmonic has
    the same amplitude and the channel is scaled so that its peak over a period equals
    ``amplitude`` (evaluated on a grid of 64 points per period of the highest harmonic).
    :meth:`reset` draws a random time shift per channel, which keeps the spectrum and the crest
    factor and decorrelates sub-environments.

    Parameters
    ----------
    dim : int
        4 (tau on the measurement) or 2 (tau on the control input, deg).
    amplitude : float or array of shape (dim,)
        Peak of each channel, in the units of tau; >= 0. Default 1.
    f_min, f_max : float
        Frequency band in Hz, ``0 < f_min <= f_max``.
    period : float
        Period in s (the frequency resolution is 1/period); the band must contain at least
        ``dim`` harmonics of 1/period. Default 20 s.

    Raises
    ------
    ValueError
        If an argument is non-finite, out of range, or the band holds fewer than ``dim`` harmonics.

    Examples
    --------
    >>> sig = MultiSine(dim=2, amplitude=3.0, f_min=0.1, f_max=3.0, period=10.0)
    >>> bool(abs(np.abs(sig(np.linspace(0, 10, 20001))).max(axis=0) - 3.0).max() < 0.01)
    True
    """

    def __init__(
        self,
        dim: int = 2,
        amplitude: npt.ArrayLike = 1.0,
        f_min: float = 0.05,
        f_max: float = 3.0,
        period: float = 20.0,
    ) -> None:
        super().__init__(dim)
        f_min = _check_positive("f_min", f_min)
        f_max = _check_positive("f_max", f_max)
        self.period = _check_positive("period", period)
        if f_max < f_min:
            raise ValueError(f"`f_max` must be >= `f_min`, got f_min={f_min}, f_max={f_max}")
        amp = _check_array("amplitude", amplitude, True, f"scalar or ({self.dim},)")
        try:
            self.amplitude = np.broadcast_to(amp, (self.dim,)).copy()
        except ValueError:
            raise ValueError(f"`amplitude` must be a scalar or have shape ({self.dim},), got {amp.shape}") from None
        f0 = 1.0 / self.period
        harmonics = np.arange(int(np.ceil(f_min / f0 - 1e-9)), int(np.floor(f_max / f0 + 1e-9)) + 1)
        harmonics = harmonics[harmonics >= 1]
        if harmonics.size < self.dim:
            raise ValueError(
                f"the band [f_min, f_max] = [{f_min}, {f_max}] Hz holds {harmonics.size} harmonics of "
                f"1/period = {f0} Hz, need at least dim = {self.dim}: widen the band or lengthen `period`"
            )
        self.f_min, self.f_max = f_min, f_max
        self.frequencies = [harmonics[j :: self.dim] * f0 for j in range(self.dim)]  # Hz per channel
        self.phases = []
        for freqs in self.frequencies:
            k = np.arange(1, freqs.size + 1)
            self.phases.append(-np.pi * k * (k - 1) / freqs.size)  # Schroeder [2]
        grid = np.linspace(0.0, self.period, int(64 * f_max * self.period) + 1)
        self._unit_peak = np.array(
            [np.abs(np.sin(2 * np.pi * np.outer(grid, f) + ph).sum(axis=1)).max() for f, ph in zip(self.frequencies, self.phases)]
        )
        self.shifts = np.zeros(self.dim)  # time shift per channel, s
        self._pack()

    def crest_factor(self) -> np.ndarray:
        """Peak / RMS of each channel, shape ``(dim,)`` (sqrt(2) for a single sinusoid)."""
        rms = np.sqrt(np.array([f.size for f in self.frequencies]) / 2.0)
        return self._unit_peak / rms

    def _evaluate(self, t: np.ndarray) -> np.ndarray:
        # all harmonics of all channels at once: phase of line k of channel j at t + shift_j
        out = np.zeros((t.shape[0], self.dim))
        _sum_of_sines(np.ascontiguousarray(t), self._omega, self._phase0, self._channel, self._gain, out)
        return out

    def _draw(self, rng: np.random.Generator) -> None:
        self.shifts = self.draw_shifts(rng, 1)[0]
        self._pack()

    def draw_shifts(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """The random part of ``n`` episodes' signals: a time shift per channel, ``(n, dim)`` s.

        Parameters
        ----------
        rng : numpy.random.Generator
            The env's generator (what :meth:`reset` draws from).
        n : int
            Number of signals (a vector env's rows that start an episode, in row order).
        """
        return rng.uniform(0.0, self.period, size=(n, self.dim))

    @property
    def lines(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every sine line of every channel: ``(omega, channel, gain)``, each ``(n_lines,)``.

        ``tau_j(t) = sum_{l: channel_l = j} gain_l sin(omega_l t + phase_l)``, omega in rad/s,
        ``phase_l`` from :meth:`line_phases`.
        """
        return self._omega.copy(), self._channel.copy(), self._gain.copy()

    def line_phases(self, shifts: npt.ArrayLike) -> np.ndarray:
        """The phase of every line for time shifts per channel: ``(..., dim) -> (..., n_lines)``, rad.

        Parameters
        ----------
        shifts : array of shape (..., dim)
            Time shift of each channel, s (:meth:`draw_shifts`).
        """
        return np.concatenate(self.phases) + self._omega * np.asarray(shifts, dtype=float)[..., self._channel]

    def _pack(self) -> None:
        """Flatten the lines of every channel: angular frequencies, phases (with shifts), mixing."""
        self._omega = 2.0 * np.pi * np.concatenate(self.frequencies)
        channel = np.concatenate([np.full(f.size, j) for j, f in enumerate(self.frequencies)])
        self._channel = channel.astype(np.int64)
        self._phase0 = self.line_phases(self.shifts)
        self._gain = (self.amplitude / self._unit_peak)[channel]


@numba.njit(cache=True)
def _sum_of_sines(t, omega, phase0, channel, gain, out):
    """``out[k, channel_l] += gain_l sin(omega_l t_k + phase0_l)`` over the lines l.

    On an evenly spaced grid (a tabulated signal) each line is advanced by a rotation through
    ``omega_l dt`` instead of a new sine, re-started from the exact values every 64 points: the
    result is as accurate as the closed form's, whose rounding grows with ``omega t`` (about 1e-13
    of the amplitude at t = 100 s).
    """
    n_lines = omega.shape[0]
    s, c = np.empty(n_lines), np.empty(n_lines)
    rot_s, rot_c = np.empty(n_lines), np.empty(n_lines)
    # the grid's step from its ends: t[1] - t[0] at large t carries the rounding of t itself
    dt = (t[t.shape[0] - 1] - t[0]) / (t.shape[0] - 1) if t.shape[0] > 1 else 0.0
    for l in range(n_lines):
        rot_s[l], rot_c[l] = math.sin(omega[l] * dt), math.cos(omega[l] * dt)
    for k in range(t.shape[0]):
        even = k % 64 != 0 and abs(t[k] - t[k - 1] - dt) <= 1e-12 * max(1.0, abs(t[k]))
        for l in range(n_lines):
            if even:
                s_l = s[l] * rot_c[l] + c[l] * rot_s[l]
                c[l] = c[l] * rot_c[l] - s[l] * rot_s[l]
                s[l] = s_l
            else:
                arg = omega[l] * t[k] + phase0[l]
                s[l], c[l] = math.sin(arg), math.cos(arg)
            out[k, channel[l]] += gain[l] * s[l]


class PRBS(Excitation):
    r"""A maximum-length pseudo-random binary sequence (PRBS), ``tau_j(t) = +-amplitude_j``.

    The bits come from a Fibonacci linear feedback shift register of order n (period
    ``2^n - 1`` bits), held for ``clock_period`` seconds each:
    ``tau_j(t) = a_j s[(floor(t / clock_period) + shift_j) mod (2^n - 1)]``. Cyclic shifts of an
    m-sequence are almost uncorrelated (autocorrelation -1/(2^n - 1) off the peak), so each
    channel uses its own shift: evenly spread before the first reset, drawn from ``rng`` at
    :meth:`reset`. The spectrum is flat to about ``0.44 / clock_period`` Hz (-3 dB) and repeats
    every ``(2^n - 1) clock_period`` s.

    Parameters
    ----------
    dim : int
        4 (tau on the measurement) or 2 (tau on the control input, deg).
    amplitude : float or array of shape (dim,)
        Level of each channel (units of tau), >= 0. Default 1.
    clock_period : float
        Bit duration in s, > 0. Default 0.2 s.
    order : int
        Register order n, one of 3, 4, 5, 6, 7, 9, 10, 11, 15. Default 9 (511 bits).

    Raises
    ------
    ValueError
        If an argument is out of range.

    Examples
    --------
    >>> sig = PRBS(dim=2, amplitude=3.0, clock_period=0.1)
    >>> np.unique(sig(np.arange(0, 50, 0.01)))
    array([-3.,  3.])
    """

    def __init__(self, dim: int = 2, amplitude: npt.ArrayLike = 1.0, clock_period: float = 0.2, order: int = 9) -> None:
        super().__init__(dim)
        self.clock_period = _check_positive("clock_period", clock_period)
        if order not in _LFSR_TAPS:
            raise ValueError(f"`order` must be one of {sorted(_LFSR_TAPS)}, got {order!r}")
        amp = _check_array("amplitude", amplitude, True, f"scalar or ({self.dim},)")
        try:
            self.amplitude = np.broadcast_to(amp, (self.dim,)).copy()
        except ValueError:
            raise ValueError(f"`amplitude` must be a scalar or have shape ({self.dim},), got {amp.shape}") from None
        self.order = int(order)
        self.sequence = self.m_sequence(self.order)  # +-1, length 2^n - 1
        n_bits = self.sequence.size
        self.shifts = (np.arange(self.dim) * n_bits) // self.dim

    @staticmethod
    def m_sequence(order: int) -> np.ndarray:
        """The +-1 maximum-length sequence of a Fibonacci LFSR of the given order, length 2^n - 1."""
        if order not in _LFSR_TAPS:
            raise ValueError(f"`order` must be one of {sorted(_LFSR_TAPS)}, got {order!r}")
        tap = _LFSR_TAPS[order]
        state = [1] * order
        bits = np.empty(2**order - 1)
        for i in range(bits.size):
            bits[i] = state[-1]
            new = state[order - 1] ^ state[tap - 1]
            state = [new] + state[:-1]
        return 2.0 * bits - 1.0

    def _evaluate(self, t: np.ndarray) -> np.ndarray:
        k = np.floor(t / self.clock_period).astype(np.int64)
        idx = (k[:, None] + self.shifts[None, :]) % self.sequence.size
        return self.sequence[idx] * self.amplitude[None, :]

    def _draw(self, rng: np.random.Generator) -> None:
        self.shifts = rng.integers(0, self.sequence.size, size=self.dim)


EXCITATION_NAMES: Final = ("exp_sine", "multisine", "prbs", "none")
_CLASSES: Final = {"exp_sine": ExpSine, "multisine": MultiSine, "prbs": PRBS, "none": NoExcitation}


def get_excitation(name: str, **kwargs: object) -> Excitation:
    """Build an excitation signal by name.

    Parameters
    ----------
    name : str
        ``"exp_sine"`` (:class:`ExpSine`), ``"multisine"`` (:class:`MultiSine`), ``"prbs"``
        (:class:`PRBS`) or ``"none"`` (:class:`NoExcitation`).
    **kwargs
        Passed to the class (``dim``, ``amplitude``, and the spectrum arguments of each).

    Raises
    ------
    ValueError
        If ``name`` is unknown (or an argument is invalid).
    TypeError
        If a keyword is not an argument of the class.

    Examples
    --------
    >>> get_excitation("multisine", dim=4, amplitude=0.05).dim
    4
    """
    if name not in _CLASSES:
        raise ValueError(f"`name` must be one of {list(EXCITATION_NAMES)}, got {name!r}")
    return _CLASSES[name](**kwargs)


def design(**kwargs: object) -> "Excitation":
    """Design tau for information at a deflection budget: :func:`estimators.input_design.design`.

    Returns the designed signal (an :class:`Excitation`); call
    :func:`estimators.input_design.design` itself for the score, the tau-off baseline and the
    search's history.

    Parameters
    ----------
    **kwargs
        The arguments of :func:`estimators.input_design.design` (``budget_rms_deg`` at least).
    """
    from estimators.input_design import design as _design  # input_design builds on this module

    return _design(**kwargs).excitation
