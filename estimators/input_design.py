r"""Excitation designed for information: choose tau's spectrum to make a flight identify the model.

The question a user asks before flying: *which excitation tau, at a given surface-deflection
budget, lets the flight determine the most parameters, and as tightly as possible, without
spoiling the tracking?* This module answers it with the package's own model and Cramer-Rao
bound (:func:`estimators.crb.cramer_rao_bound`), for the case-E site (tau added to the surfaces,
seed eq. 48) and an LQR ``u = -K (x_fb - x_d)`` acting on a denoised state (``x_fb`` is the
true state plus a tenth of the sensor noise, :func:`simulate_flights`). On the raw sensor the
LQR (gains about 100 deg/rad) turns the noise into tens of degrees of surface motion, which
swamps any tau of a few degrees: there the excitation hardly matters (measured,
BENCHMARKS.md §12), and it is on a denoised loop that designing it pays.

Contents
--------
- :class:`ShapedMultiSine` -- a multi-sine whose line amplitudes follow band gains per surface
  (the designed signal; an :class:`estimators.excitation.Excitation` any wrapper accepts).
- :func:`simulate_flights` -- closed-loop flights of the model, one per noise draw, batched;
  :func:`fly_cloe_flights` -- the env flown with CLOE in the loop (``loop="cloe"``).
- :func:`information_cost` -- the fixed criterion (below) of one flight's relative CRB.
- :func:`evaluate_excitation` -- criterion, count, median and tracking of an excitation,
  averaged over noise draws (:class:`ExcitationScore`).
- :func:`at_rms` -- the same signal scaled to a pooled RMS deflection (the budget).
- :func:`design` -- the designed spectrum (:class:`DesignResult`); :func:`tune_multisine` and
  :func:`tune_prbs`, the flat multi-sine's band and the PRBS's clock tuned for the same budget,
  which a design has to beat.

The criterion
-------------
A parameter is *determined* by a flight when its relative CRB is under 30 % of ``|Theta_i|``
(:data:`estimators.metrics.DETERMINED_CRB_PCT`). With ``n`` of the ``p = 22`` parameters
determined and ``m`` the median CRB (%) of those ``n``,

.. math:: J = \frac{n\, m + (p - n)\, 30}{p}                                   \qquad (D.1)

the mean relative CRB of a parameter drawn at random, the determined ones counted at their median
and the others at the threshold. It falls when a parameter becomes determined and when the
determined ones tighten: the median *together with* the count. ``J`` is averaged over noise draws
(the LQR feeds the noise back into the surfaces, so the flight, and its CRB, depend on the draw).
``log det`` of the information is not the criterion: it is dominated by the two directions that
no flight of this aircraft determines (the ``cos sin`` terms, CRB 10^3-10^4 %).

The budget
----------
Signals are compared at the same *pooled RMS deflection*
``sqrt(mean_j mean_t tau_j(t)^2)`` (deg, over both surfaces; how it is shared between aileron
and rudder is part of each design), and a design is admissible only if the flights stay in the
envelope and their mean ``roll_rmse_settled`` (:func:`f16_env.tracking.tracking_metrics`) is
at most ``1 + tracking_tolerance`` times that of the same flights with tau off.

The search
----------
:func:`design` is a deterministic pattern search (coordinate steps on the logarithms of the band
gains, the step halved when a sweep finds nothing better), from two starts (the flat spectrum
and one falling with frequency), with common random numbers: every candidate flies the same
noise draws, so differences between candidates are not noise. It is local, and (D.1) jumps when
a parameter crosses the threshold, so it finds a good spectrum, not the best one; :func:`tune_multisine` and :func:`tune_prbs` are grid searches over the few parameters a
user would tune by hand. Judge any of them on draws not used in the search
(``f16-cloe study`` does).

References
----------
.. [1] R. K. Mehra, "Optimal input signals for parameter estimation in dynamic systems -- survey
       and new results", IEEE Trans. Automatic Control 19(6), 1974.
.. [2] E. A. Morelli, V. Klein, "Aircraft System Identification: Theory and Practice", 2nd ed.,
       2016, ch. 9 (input design, orthogonal multi-sines).
.. [3] M. R. Schroeder, "Synthesis of low-peak-factor signals and binary sequences with low
       autocorrelation", IEEE Trans. Inf. Theory 16(1), 1970 (phases for a non-flat spectrum).
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass, field
from typing import Any, Final, Sequence

import numpy as np
import numpy.typing as npt

from estimators.crb import cramer_rao_bound
from estimators.excitation import PRBS, Excitation, MultiSine
from estimators.metrics import DETERMINED_CRB_PCT
from f16_env.config import DEFAULT_ENVELOPE, noise_covariance
from f16_env.control import check_matrix, state_feedback_action
from f16_env.dynamics import as_theta_rows, rk4_step_into
from f16_env.model import ACTION_LIMITS_DEG, G_SIGN_DEFAULT, K_SEED, N_INPUT, N_STATE, THETA_TRUE
from f16_env.references import make_reference
from f16_env.tracking import tracking_metrics

__all__ = [
    "ShapedMultiSine",
    "FlightBatch",
    "simulate_flights",
    "fly_cloe_flights",
    "information_cost",
    "ExcitationScore",
    "evaluate_excitation",
    "pooled_rms",
    "at_rms",
    "DesignResult",
    "design",
    "tune_multisine",
    "tune_prbs",
    "DESIGN_SEEDS",
]

DESIGN_SEEDS: Final = (1000, 1001, 1002, 1003)  # noise draws of a design; a study judges on others
INITIAL_STATE_RANGE: Final = 0.05  # rad, rad/s: the env's default start
FEEDBACK_NOISE: Final = 0.1  # share of the sensor noise in what the LQR acts on: a denoised estimate
_LOG_STEP0: Final = float(np.log(3.0))  # first pattern step: a band's gain x3 or /3
_LOG_STEP_MIN: Final = float(np.log(1.15))


class ShapedMultiSine(MultiSine):
    r"""A Schroeder multi-sine whose line amplitudes follow per-surface band gains.

    The harmonics of ``1/period`` in ``[f_min, f_max]`` are shared out between the channels as in
    :class:`estimators.excitation.MultiSine`; each channel's band is cut into ``n_bands`` equal
    bands in ``log f``, and a line in band ``b`` of channel ``j`` gets an amplitude proportional to
    ``band_gains[j, b]``. The whole signal is scaled so that its pooled RMS over the channels is
    ``rms``: ``sqrt(mean_j sum_l a_l^2 / 2) = rms``. A channel's phases are Schroeder's for a
    non-flat spectrum [3], ``phi_k = -2 pi sum_{l<k} (k - l) P_l`` with ``P_l`` the line's share of
    the channel's power, which keeps the crest factor low.

    Parameters
    ----------
    dim : int
        2 (tau on the surfaces, deg) or 4 (on the measurement).
    band_gains : array of shape (dim, n_bands)
        Relative amplitudes, >= 0, not all zero.
    rms : float
        Pooled RMS over the channels, in the units of tau, >= 0.
    f_min, f_max, period : float
        The band (Hz) and the period (s), as in ``MultiSine``.

    Raises
    ------
    ValueError
        If ``band_gains`` has the wrong shape, a negative or non-finite entry, or is all zero.

    Examples
    --------
    >>> sig = ShapedMultiSine(band_gains=[[1.0, 0.0], [0.0, 1.0]], rms=2.0, f_min=0.1, f_max=2.0)
    >>> bool(abs(pooled_rms(sig, seconds=20.0) - 2.0) < 1e-9)
    True
    """

    def __init__(
        self,
        dim: int = 2,
        band_gains: npt.ArrayLike = ((1.0,), (1.0,)),
        rms: float = 1.0,
        f_min: float = 0.05,
        f_max: float = 5.0,
        period: float = 20.0,
    ) -> None:
        gains = np.array(band_gains, dtype=float, ndmin=2)
        if gains.ndim != 2 or gains.shape[0] != dim or gains.shape[1] < 1:
            raise ValueError(f"`band_gains` must have shape ({dim}, n_bands), got {gains.shape}")
        if not np.all(np.isfinite(gains)) or np.any(gains < 0) or not np.any(gains > 0):
            raise ValueError(f"`band_gains` must be finite, >= 0 and not all zero, got {gains.tolist()}")
        if not (np.isfinite(rms) and rms >= 0):
            raise ValueError(f"`rms` must be a finite number >= 0, got {rms!r}")
        super().__init__(dim=dim, amplitude=1.0, f_min=f_min, f_max=f_max, period=period)
        self.band_gains, self.rms = gains, float(rms)
        edges = np.geomspace(self.f_min, self.f_max, gains.shape[1] + 1)
        lines = [gains[j, np.clip(np.searchsorted(edges, f, side="right") - 1, 0, gains.shape[1] - 1)] for j, f in enumerate(self.frequencies)]
        power = sum(float(np.sum(a**2)) / 2.0 for a in lines)  # sum over channels of sum_l a_l^2 / 2
        scale = self.rms * np.sqrt(dim / power)
        self.line_amplitudes = [scale * a for a in lines]
        self.phases = [self._schroeder_phases(a) for a in self.line_amplitudes]
        self._pack()
        grid = np.linspace(0.0, self.period, int(64 * self.f_max * self.period) + 1)
        self.amplitude = np.abs(self(grid)).max(axis=0)  # the peak of each channel

    @staticmethod
    def _schroeder_phases(amplitudes: np.ndarray) -> np.ndarray:
        total = float(np.sum(amplitudes**2))
        if total == 0.0:
            return np.zeros(amplitudes.size)
        share = amplitudes**2 / total  # P_l
        k = np.arange(amplitudes.size)
        return np.array([-2.0 * np.pi * np.sum((i - k[:i]) * share[:i]) for i in range(amplitudes.size)])

    def crest_factor(self) -> np.ndarray:
        """Peak / RMS of each channel, shape ``(dim,)`` (NaN for a silent channel)."""
        rms = np.sqrt(np.array([np.sum(a**2) / 2.0 for a in self.line_amplitudes]))  # of a sum of sines, over a period
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(rms > 0, self.amplitude / rms, np.nan)

    def _pack(self) -> None:
        super()._pack()
        if hasattr(self, "line_amplitudes"):  # MultiSine.__init__ packs before the amplitudes exist
            self._gain = np.concatenate(self.line_amplitudes)


def pooled_rms(excitation: Excitation, *, seconds: float = 100.0, dt: float = 0.01) -> float:
    """Pooled RMS of a signal over its channels on the flight's grid ``0, dt, .., seconds - dt`` (units of tau).

    These are the samples a flight of ``seconds`` holds over its steps.

    Parameters
    ----------
    excitation : Excitation
        The signal (its current random part).
    seconds, dt : float
        The horizon and the grid step, s.
    """
    values = excitation(np.arange(int(round(seconds / dt))) * dt)
    return float(np.sqrt(np.mean(values**2)))


def at_rms(excitation: Excitation, rms: float, *, seconds: float = 100.0, dt: float = 0.01) -> Excitation:
    """A copy of ``excitation`` with its amplitudes scaled so that its pooled RMS is ``rms``.

    Works for signals with an ``amplitude`` array (``MultiSine``, ``PRBS``, ``ExpSine``) and for
    :class:`ShapedMultiSine`; the channels keep their ratio.

    Parameters
    ----------
    excitation : Excitation
        The signal.
    rms : float
        Target pooled RMS, >= 0.
    seconds, dt : float
        Grid of :func:`pooled_rms`.

    Raises
    ------
    ValueError
        If the signal is silent (nothing to scale) or ``rms`` is negative.
    TypeError
        If the signal has no amplitude to scale.
    """
    if not (np.isfinite(rms) and rms >= 0):
        raise ValueError(f"`rms` must be a finite number >= 0, got {rms!r}")
    if isinstance(excitation, ShapedMultiSine):
        e = excitation
        if rms == e.rms:  # already at the budget (a designed candidate): no rebuild of its lines and peak
            return copy.deepcopy(e)
        return ShapedMultiSine(e.dim, e.band_gains, rms, e.f_min, e.f_max, e.period)
    if not hasattr(excitation, "amplitude"):
        raise TypeError(f"`excitation` must have an `amplitude` to scale, got {type(excitation).__name__}")
    now = pooled_rms(excitation, seconds=seconds, dt=dt)
    if now == 0.0:
        raise ValueError("`excitation` is silent: there is no amplitude to scale to an RMS")
    out = copy.deepcopy(excitation)
    out.amplitude = np.asarray(excitation.amplitude, dtype=float) * (rms / now)
    if hasattr(out, "_pack"):
        out._pack()  # a multi-sine's line gains follow its amplitude
    return out


@dataclass(frozen=True)
class FlightBatch:
    """Closed-loop flights of the model, one row per noise draw (entry k at ``t = k dt``).

    Attributes
    ----------
    states : (n, T + 1, 4)
        True state (rad, rad/s); rows of a lost flight hold their last state after it was lost.
    inputs : (n, T + 1, 2)
        Deflection over ``[t_k, t_{k+1}]``, deg (the last entry repeats the one before).
    reference : (n, T + 1, 4)
        The reference.
    lost : (n,) bool
        The flight left the envelope.
    n_steps : (n,) int
        Steps flown (``T`` unless lost).
    dt : float
        Step, s.
    """

    states: np.ndarray
    inputs: np.ndarray
    reference: np.ndarray
    lost: np.ndarray
    n_steps: np.ndarray
    dt: float


def simulate_flights(
    excitation: Excitation | None,
    *,
    seeds: Sequence[int] = DESIGN_SEEDS,
    gain: npt.ArrayLike = K_SEED,
    noise_cov: npt.ArrayLike = 0.1,
    reference: str = "square",
    reference_kwargs: dict | None = None,
    seconds: float = 100.0,
    dt: float = 0.01,
    theta: npt.ArrayLike = THETA_TRUE,
    g_sign: float = G_SIGN_DEFAULT,
    action_limits: npt.ArrayLike = ACTION_LIMITS_DEG,
    envelope: npt.ArrayLike = DEFAULT_ENVELOPE,
    feedback_noise: float = FEEDBACK_NOISE,
) -> FlightBatch:
    """Fly the LQR ``u = -K (x_fb - x_d)`` plus tau on the surfaces, one flight per seed, batched.

    As ``CLOEWrapper(case="E")`` flies the env: the controller's command is clipped to the surface
    limits, tau (deg) is added and the sum clipped again (eq. 48); RK4 with the input held over
    the step; ``z = x + omega``, ``omega ~ N(0, R)``. The controller acts on
    ``x_fb = x + feedback_noise * omega``: 1 is the LQR on the raw sensor, 0 on the true state,
    and the default 0.1 stands for a denoised estimate (CLOE's attenuation is about 0.08), without
    flying the estimator. Each seed's generator draws, in this
    order, the initial state (uniform in +-0.05), the reference's randomness, tau's random part
    and the noise, so a flight depends only on its seed.

    Parameters
    ----------
    excitation : Excitation or None
        tau on the surfaces (``dim`` 2, deg); None: off.
    seeds : sequence of int
        One flight per seed.
    gain : (2, 4) array
        The LQR gain, deg per rad (rad/s).
    noise_cov : float, (4,) or (4, 4)
        R.
    reference, reference_kwargs
        The roll reference (:func:`f16_env.references.make_reference`).
    seconds, dt : float
        Flight length and step, s.
    theta, g_sign, action_limits, envelope
        The aircraft (as the env's arguments).
    feedback_noise : float
        The share of the sensor noise the controller sees, in [0, 1].

    Returns
    -------
    FlightBatch

    Raises
    ------
    ValueError
        If ``seeds`` is empty, ``excitation`` is not on the surfaces, or ``gain`` has the wrong shape.
    """
    if len(seeds) == 0:
        raise ValueError("`seeds` must not be empty")
    if excitation is not None and excitation.dim != N_INPUT:
        raise ValueError(f"`excitation` must act on the {N_INPUT} surfaces (dim {N_INPUT}), got dim {excitation.dim}")
    k_gain = check_matrix("gain", gain, (N_INPUT, N_STATE))
    if not (np.isfinite(feedback_noise) and 0.0 <= feedback_noise <= 1.0):
        raise ValueError(f"`feedback_noise` must be in [0, 1], got {feedback_noise!r}")
    r_cov = noise_covariance(noise_cov, definite=False)
    chol = np.linalg.cholesky(r_cov) if np.any(r_cov) else np.zeros((N_STATE, N_STATE))
    limits = np.asarray(action_limits, dtype=float)
    bound = np.asarray(envelope, dtype=float)
    n, steps = len(seeds), int(round(seconds / dt))
    t = np.arange(steps + 1) * dt
    x = np.empty((n, N_STATE))
    x_ref = np.empty((n, steps + 1, N_STATE))
    tau = np.zeros((n, steps + 1, N_INPUT))
    noise = np.empty((n, steps + 1, N_STATE))
    for i, seed in enumerate(seeds):
        rng = np.random.default_rng(int(seed))
        x[i] = rng.uniform(-INITIAL_STATE_RANGE, INITIAL_STATE_RANGE, N_STATE)
        ref = make_reference(reference, **(reference_kwargs or {}))
        ref.reset(rng)
        x_ref[i] = ref(t)
        if excitation is not None:
            tau[i] = copy.deepcopy(excitation).reset(rng)(t)
        noise[i] = rng.standard_normal((steps + 1, N_STATE)) @ chol.T
    theta_rows = as_theta_rows(np.asarray(theta, dtype=float), n)
    states = np.empty((n, steps + 1, N_STATE))
    inputs = np.empty((n, steps + 1, N_INPUT))
    lost = np.zeros(n, dtype=bool)
    n_steps = np.full(n, steps)
    x_next = np.empty_like(x)
    for k in range(steps + 1):
        states[:, k] = x
        x_fb = x + feedback_noise * noise[:, k]
        command = state_feedback_action(x_fb, x_ref[:, k], k_gain, limits)  # the agent's action
        u = np.clip(command + tau[:, k] / limits, -1.0, 1.0) * limits  # eq. (48), deg
        inputs[:, k] = u
        if k == steps:
            break
        rk4_step_into(x, u, dt, theta_rows, g_sign, x_next)
        left = ~lost & ~np.all(np.abs(x_next) <= bound, axis=1)
        n_steps[left] = k + 1
        lost |= left
        x = np.where(lost[:, None], x, x_next)  # a lost row keeps its last state in the envelope
    return FlightBatch(states=states, inputs=inputs, reference=x_ref, lost=lost, n_steps=n_steps, dt=dt)


def fly_cloe_flights(
    excitation: Excitation | None,
    *,
    seeds: Sequence[int] = DESIGN_SEEDS,
    gain: npt.ArrayLike = K_SEED,
    noise_cov: float = 0.1,
    reference: str = "square",
    reference_kwargs: dict | None = None,
    seconds: float = 100.0,
) -> FlightBatch:
    """Fly the env itself with CLOE in the loop: the LQR on ``CLOEWrapper(case="E")``'s ``x_hat``.

    What :func:`simulate_flights` models with ``feedback_noise``, flown for real: the estimate the
    controller acts on, and so the noise it passes into the surfaces, depends on tau (without
    tau CLOE's ``x_hat`` is noisier, BENCHMARKS.md §12). About 1 s per 100 s flight, 5x the
    model's batch.

    Parameters
    ----------
    excitation : Excitation or None
        tau on the surfaces (deg); None: off.
    seeds, gain, noise_cov, reference, reference_kwargs, seconds
        As in :func:`simulate_flights` (``noise_cov`` R = c I).

    Returns
    -------
    FlightBatch
        The env's true states, the deflections flown (``info["applied_action"]``) and the reference.
    """
    import gymnasium as gym

    import f16_env  # noqa: F401  (registers the env)
    from estimators.cloe_wrapper import CLOEWrapper
    from estimators.excitation import NoExcitation
    from f16_env.flight import fly

    if len(seeds) == 0:
        raise ValueError("`seeds` must not be empty")
    k_gain = check_matrix("gain", gain, (N_INPUT, N_STATE))
    limits = np.asarray(ACTION_LIMITS_DEG, dtype=float)
    steps = int(round(seconds / 0.01))
    shape = (len(seeds), steps + 1)
    states, inputs, x_ref = np.zeros(shape + (N_STATE,)), np.zeros(shape + (N_INPUT,)), np.zeros(shape + (N_STATE,))
    lost, n_steps = np.zeros(len(seeds), dtype=bool), np.full(len(seeds), steps)
    for i, seed in enumerate(seeds):
        env = gym.make("F16Lateral-v0", noise_cov=noise_cov, reference=reference, reference_kwargs=reference_kwargs,
                       max_episode_steps=steps, disable_env_checker=True)  # fmt: skip
        tau = copy.deepcopy(excitation) if excitation is not None else NoExcitation(N_INPUT)
        env = CLOEWrapper(env, case="E", excitation=tau, observation="flat")
        obs, info = env.reset(seed=int(seed))
        lqr = lambda obs, info: state_feedback_action(info["x_hat"], info["reference"], k_gain, limits).astype(np.float32)  # noqa: E731
        flight = fly(env, lqr, obs, info, steps=steps, keys=("state", "reference", "applied_action"))
        env.close()
        m = flight.n_steps
        lost[i], n_steps[i] = flight.terminated, m
        states[i, : m + 1], x_ref[i, : m + 1] = flight.info["state"], flight.info["reference"]
        inputs[i, :m] = flight.info["applied_action"][1:]  # entry k + 1 is held over [t_k, t_{k+1}]
        inputs[i, m] = inputs[i, m - 1]  # the last entry repeats the one before
    return FlightBatch(states=states, inputs=inputs, reference=x_ref, lost=lost, n_steps=n_steps, dt=0.01)


def information_cost(crb_pct: npt.ArrayLike, *, determined_pct: float = DETERMINED_CRB_PCT) -> tuple[float, int, float]:
    """The criterion (D.1) of one flight from its relative CRB.

    Parameters
    ----------
    crb_pct : array_like of shape (p,)
        Relative CRB 1-sigma of each parameter, % of ``|Theta_i|`` (``inf`` where unidentified).
    determined_pct : float
        The threshold of a determined parameter, %.

    Returns
    -------
    (J, n, m)
        The criterion (%), the number of determined parameters and their median CRB (% ; NaN
        when none is determined).

    Examples
    --------
    >>> information_cost([1.0, 2.0, 3.0, 100.0])
    (9.0, 3, 2.0)
    """
    crb = np.asarray(crb_pct, dtype=float)
    determined = crb < determined_pct
    n, p = int(determined.sum()), crb.size
    median = float(np.median(crb[determined])) if n else float("nan")
    cost = ((median * n if n else 0.0) + (p - n) * determined_pct) / p  # (D.1)
    return float(cost), n, median


@dataclass(frozen=True)
class ExcitationScore:
    """An excitation's criterion over noise draws (means over the draws).

    Attributes
    ----------
    cost : float
        Mean of (D.1), % (``inf`` when a flight was lost).
    n_determined : float
        Mean count of determined parameters.
    crb_median_pct : float
        Mean over draws of the determined parameters' median CRB, %.
    roll_rmse_settled : float
        Mean ``roll_rmse_settled``, rad.
    rms_deg : float
        Pooled RMS of tau over the flights, deg.
    n_lost : int
        Flights that left the envelope.
    per_draw_cost : tuple of float
        (D.1) of each draw.
    """

    cost: float
    n_determined: float
    crb_median_pct: float
    roll_rmse_settled: float
    rms_deg: float
    n_lost: int
    per_draw_cost: tuple[float, ...]


def evaluate_excitation(
    excitation: Excitation | None,
    *,
    seeds: Sequence[int] = DESIGN_SEEDS,
    noise_cov: float = 0.1,
    seconds: float = 100.0,
    loop: str = "model",
    **flight_kwargs: Any,
) -> ExcitationScore:
    """Fly the flights and score them with the criterion (D.1) and the tracking.

    The CRB of each flight is that of output-error identification of the 22 parameters with the
    initial state estimated too (:func:`estimators.crb.cramer_rao_bound`), from the data up to the
    flight's end -- what an estimator of the flight has seen.

    Parameters
    ----------
    excitation : Excitation or None
        tau on the surfaces, deg; None: off.
    seeds, noise_cov, seconds
        As in :func:`simulate_flights`.
    loop : {"model", "cloe"}
        ``"model"``: :func:`simulate_flights` (the LQR on the state plus a tenth of the noise,
        batched); ``"cloe"``: :func:`fly_cloe_flights` (the env, the LQR on CLOE's ``x_hat``).
    **flight_kwargs
        Further arguments of the flights (``gain``, ``reference``, ...).

    Returns
    -------
    ExcitationScore

    Raises
    ------
    ValueError
        If ``loop`` is unknown.
    """
    if loop not in ("model", "cloe"):
        raise ValueError(f"`loop` must be 'model' or 'cloe', got {loop!r}")
    fly = simulate_flights if loop == "model" else fly_cloe_flights
    flights = fly(excitation, seeds=seeds, noise_cov=noise_cov, seconds=seconds, **flight_kwargs)
    limits = np.asarray(flight_kwargs.get("action_limits", ACTION_LIMITS_DEG), dtype=float)
    costs, counts, medians, settled = [], [], [], []
    for i in range(len(seeds)):
        m = int(flights.n_steps[i]) + 1
        shifted = np.vstack([flights.inputs[i, :1], flights.inputs[i, : m - 1]])  # applied_action convention
        settled.append(tracking_metrics(flights.states[i, :m], flights.reference[i, :m], shifted, limits)["roll_rmse_settled"])
        if flights.lost[i]:
            costs.append(float("inf"))
            continue
        crb = cramer_rao_bound(flights.states[i, :m], flights.inputs[i, :m], flights.dt, noise_cov=noise_cov, include_initial_state=True)
        cost, n, median = information_cost(crb.relative_std_pct)
        costs.append(cost)
        counts.append(n)
        medians.append(median)
    tau = np.zeros(1) if excitation is None else excitation(np.arange(flights.states.shape[1]) * flights.dt)
    return ExcitationScore(
        cost=float(np.mean(costs)),
        n_determined=float(np.mean(counts)) if counts else float("nan"),
        crb_median_pct=float(np.nanmean(medians)) if counts and np.any(np.isfinite(medians)) else float("nan"),
        roll_rmse_settled=float(np.nanmean(settled)),
        rms_deg=float(np.sqrt(np.mean(tau**2))),
        n_lost=int(flights.lost.sum()),
        per_draw_cost=tuple(float(c) for c in costs),
    )


@dataclass
class DesignResult:
    """What a search returns: the best admissible signal and how it was found.

    Attributes
    ----------
    excitation : Excitation
        The signal, at the budget (pass it to ``CLOEWrapper(excitation=...)``).
    score : ExcitationScore
        Its score on the search's draws.
    baseline : ExcitationScore
        The same flights with tau off (the tracking reference of the constraint).
    parameters : dict
        What defines the signal (``kind`` and its arguments), for a file: :meth:`build` rebuilds it.
    n_evaluations : int
        Candidates flown.
    history : list of (dict, float)
        Every candidate's parameters and cost (``inf`` when not admissible).
    """

    excitation: Excitation
    score: ExcitationScore
    baseline: ExcitationScore
    parameters: dict
    n_evaluations: int
    history: list = field(default_factory=list)

    @staticmethod
    def build(parameters: dict) -> Excitation:
        """Rebuild a signal from :attr:`parameters` (e.g. read back from JSON).

        Raises
        ------
        ValueError
            If ``kind`` is unknown.
        """
        p = dict(parameters)
        kind = p.pop("kind")
        if kind == "shaped_multisine":
            return ShapedMultiSine(dim=N_INPUT, band_gains=np.asarray(p["band_gains"]), rms=p["rms"], f_min=p["f_min"], f_max=p["f_max"], period=p["period"])
        if kind == "multisine":
            return MultiSine(dim=N_INPUT, amplitude=np.asarray(p["amplitude"]), f_min=p["f_min"], f_max=p["f_max"], period=p["period"])
        if kind == "prbs":
            return PRBS(dim=N_INPUT, amplitude=np.asarray(p["amplitude"]), clock_period=p["clock_period"], order=p["order"])
        raise ValueError(f"`parameters['kind']` must be 'shaped_multisine', 'multisine' or 'prbs', got {kind!r}")


def _check_budget(budget_rms_deg: float, tracking_tolerance: float) -> None:
    if not (np.isfinite(budget_rms_deg) and budget_rms_deg > 0):
        raise ValueError(f"`budget_rms_deg` must be a positive number of degrees, got {budget_rms_deg!r}")
    if not (np.isfinite(tracking_tolerance) and tracking_tolerance >= 0):
        raise ValueError(f"`tracking_tolerance` must be >= 0, got {tracking_tolerance!r}")


class _Search:
    """Score candidates on common draws; keep the best admissible one."""

    def __init__(self, budget_rms_deg: float, tracking_tolerance: float, evaluate_kwargs: dict) -> None:
        self.kwargs = evaluate_kwargs
        self.baseline = evaluate_excitation(None, **evaluate_kwargs)
        self.limit = (1.0 + tracking_tolerance) * self.baseline.roll_rmse_settled
        self.budget = budget_rms_deg
        self.history: list[tuple[dict, float]] = []
        self.best: tuple[float, dict, Excitation, ExcitationScore] | None = None

    def cost(self, parameters: dict) -> float:
        signal = at_rms(DesignResult.build(parameters), self.budget, seconds=self.kwargs.get("seconds", 100.0))
        parameters = _with_amplitude(parameters, signal)
        score = evaluate_excitation(signal, **self.kwargs)
        admissible = score.n_lost == 0 and score.roll_rmse_settled <= self.limit
        cost = score.cost if admissible else float("inf")
        self.history.append((parameters, cost))
        if admissible and (self.best is None or cost < self.best[0]):
            self.best = (cost, parameters, signal, score)
        return cost

    def result(self) -> DesignResult:
        if self.best is None:
            raise RuntimeError(
                f"no candidate met the constraints at {self.budget} deg RMS (every flight in the envelope, roll_rmse_settled "
                f"<= {self.limit:.4g} rad): lower `budget_rms_deg` or raise `tracking_tolerance`"
            )
        _, parameters, signal, score = self.best
        return DesignResult(signal, score, self.baseline, parameters, len(self.history), self.history)


def _with_amplitude(parameters: dict, signal: Excitation) -> dict:
    out = dict(parameters)
    if "amplitude" in out:
        out["amplitude"] = [float(a) for a in signal.amplitude]
    if "rms" in out:
        out["rms"] = float(signal.rms)
    return out


def design(
    *,
    budget_rms_deg: float,
    n_bands: int = 6,
    f_min: float = 0.01,
    f_max: float = 5.0,
    period: float = 100.0,
    max_evaluations: int = 120,
    tracking_tolerance: float = 0.10,
    seeds: Sequence[int] = DESIGN_SEEDS,
    noise_cov: float = 0.1,
    seconds: float = 100.0,
    **flight_kwargs: Any,
) -> DesignResult:
    """Design tau's spectrum for information: minimise (D.1) at a pooled RMS budget.

    The signal is a :class:`ShapedMultiSine` over ``[f_min, f_max]`` with ``n_bands`` log bands
    per surface; the ``2 n_bands`` band gains (which also share the budget between aileron and
    rudder) are found by a pattern search from the flat spectrum (module docstring), each
    candidate scored by :func:`evaluate_excitation` on the same ``seeds`` and admissible only if
    every flight stays in the envelope and the mean ``roll_rmse_settled`` is at most
    ``1 + tracking_tolerance`` times that of tau off.

    Parameters
    ----------
    budget_rms_deg : float
        Pooled RMS deflection of tau over both surfaces, deg.
    n_bands : int
        Bands per surface, >= 1.
    f_min, f_max, period : float
        The band (Hz) and the multi-sine's period (s).
    max_evaluations : int
        Candidates to fly, >= 1 (each flies ``len(seeds)`` flights and their CRBs).
    tracking_tolerance : float
        Allowed relative increase of ``roll_rmse_settled`` over tau off.
    seeds, noise_cov, seconds
        The search's noise draws, R (scalar c: c I) and flight length (s).
    **flight_kwargs
        Further arguments of :func:`evaluate_excitation` (``loop="cloe"`` flies CLOE in the loop; ``gain``, ``reference``, ...).

    Returns
    -------
    DesignResult

    Raises
    ------
    ValueError
        If an argument is out of range.
    RuntimeError
        If no candidate meets the constraints.
    """
    _check_budget(budget_rms_deg, tracking_tolerance)
    if int(n_bands) != n_bands or n_bands < 1:
        raise ValueError(f"`n_bands` must be an integer >= 1, got {n_bands!r}")
    if int(max_evaluations) != max_evaluations or max_evaluations < 1:
        raise ValueError(f"`max_evaluations` must be an integer >= 1, got {max_evaluations!r}")
    search = _Search(budget_rms_deg, tracking_tolerance, {"seeds": tuple(seeds), "noise_cov": noise_cov, "seconds": seconds, **flight_kwargs})

    def params(log_gains: np.ndarray) -> dict:
        gains = np.exp(log_gains).reshape(N_INPUT, n_bands)
        return {"kind": "shaped_multisine", "band_gains": gains.tolist(), "rms": budget_rms_deg, "f_min": f_min, "f_max": f_max, "period": period}

    # Two starts, each given half the candidates: the flat spectrum, and one whose gains fall by
    # 3x per band from the lowest (the slow modes -- spiral, roll -- carry most of the information
    # a denoised loop lets through: the CLOE-loop design at R = 0.1 puts its power below 0.25 Hz,
    # half of it at 0.01-0.03 Hz, docs/benchmarks/12-study.md).
    starts = (np.zeros((N_INPUT, n_bands)), -_LOG_STEP0 * np.tile(np.arange(n_bands, dtype=float), (N_INPUT, 1)))
    for j, start in enumerate(starts):
        x = start.reshape(-1).copy()
        budget = (j + 1) * max_evaluations // len(starts)
        best = search.cost(params(x))
        step = _LOG_STEP0
        while len(search.history) < budget and step >= _LOG_STEP_MIN:
            improved = False
            for i, sign in itertools.product(range(x.size), (1.0, -1.0)):
                if len(search.history) >= budget:
                    break
                trial = x.copy()
                trial[i] += sign * step
                cost = search.cost(params(trial))
                if cost < best:
                    x, best, improved = trial, cost, True
            if not improved:
                step /= 2.0
    return search.result()


def _split(aileron_share: float) -> list[float]:
    """Relative amplitudes (aileron, rudder) that give the aileron ``aileron_share`` of the power."""
    return [float(np.sqrt(aileron_share)), float(np.sqrt(1.0 - aileron_share))]


def _grid_search(candidates: list[dict], budget_rms_deg: float, tracking_tolerance: float, evaluate_kwargs: dict) -> DesignResult:
    """Score every candidate (at the budget, on common draws) and return the best admissible one."""
    _check_budget(budget_rms_deg, tracking_tolerance)
    search = _Search(budget_rms_deg, tracking_tolerance, evaluate_kwargs)
    for parameters in candidates:
        search.cost(parameters)
    return search.result()


def tune_multisine(
    *,
    budget_rms_deg: float,
    bands: Sequence[tuple[float, float]] = ((0.01, 0.3), (0.01, 1.0), (0.01, 3.0), (0.05, 1.0), (0.05, 3.0), (0.1, 3.0), (0.2, 5.0)),
    aileron_shares: Sequence[float] = (0.25, 0.5, 0.75),
    period: float = 100.0,
    tracking_tolerance: float = 0.10,
    seeds: Sequence[int] = DESIGN_SEEDS,
    noise_cov: float = 0.1,
    seconds: float = 100.0,
    **flight_kwargs: Any,
) -> DesignResult:
    """Tune a flat multi-sine for the same criterion and budget: its band and surface split.

    A grid search over ``bands`` (Hz) and the aileron's share of the power, every candidate at
    the pooled RMS budget, scored and constrained as in :func:`design`.

    Parameters
    ----------
    budget_rms_deg : float
        Pooled RMS deflection, deg.
    bands : sequence of (f_min, f_max)
        Bands to try, Hz.
    aileron_shares : sequence of float
        The aileron's share of the power, in (0, 1).
    period, tracking_tolerance, seeds, noise_cov, seconds, **flight_kwargs
        As in :func:`design`.

    Returns
    -------
    DesignResult
    """
    candidates = [{"kind": "multisine", "amplitude": _split(share), "f_min": lo, "f_max": hi, "period": period}
                  for (lo, hi), share in itertools.product(bands, aileron_shares)]  # fmt: skip
    return _grid_search(candidates, budget_rms_deg, tracking_tolerance, {"seeds": tuple(seeds), "noise_cov": noise_cov, "seconds": seconds, **flight_kwargs})


def tune_prbs(
    *,
    budget_rms_deg: float,
    clock_periods: Sequence[float] = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0),
    aileron_shares: Sequence[float] = (0.25, 0.5, 0.75),
    order: int = 9,
    tracking_tolerance: float = 0.10,
    seeds: Sequence[int] = DESIGN_SEEDS,
    noise_cov: float = 0.1,
    seconds: float = 100.0,
    **flight_kwargs: Any,
) -> DesignResult:
    """Tune a PRBS for the same criterion and budget: its clock (its band) and surface split.

    Parameters
    ----------
    budget_rms_deg : float
        Pooled RMS deflection, deg.
    clock_periods : sequence of float
        Bit durations to try, s (flat spectrum to about ``0.44 / clock_period`` Hz).
    aileron_shares : sequence of float
        The aileron's share of the power, in (0, 1).
    order : int
        The register's order.
    tracking_tolerance, seeds, noise_cov, seconds, **flight_kwargs
        As in :func:`design`.

    Returns
    -------
    DesignResult
    """
    candidates = [{"kind": "prbs", "amplitude": _split(share), "clock_period": clock, "order": order}
                  for clock, share in itertools.product(clock_periods, aileron_shares)]  # fmt: skip
    return _grid_search(candidates, budget_rms_deg, tracking_tolerance, {"seeds": tuple(seeds), "noise_cov": noise_cov, "seconds": seconds, **flight_kwargs})
