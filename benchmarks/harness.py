"""Benchmark harness: fly one closed-loop episode under an estimator wrapper and score it.

Contents
--------
- :class:`Episode` -- the per-step record of one flight (true state, measurement, estimate, ...).
- :func:`run_episode` -- one closed-loop flight of ``F16Lateral-v0`` with the LQR acting on the
  wrapper's estimate, on the raw measurement or on the true state.
- The metrics of DESIGN.md ("Metrics used everywhere"), named the same in tables and plots:
  :func:`attenuation`, :func:`per_state_rmse`, :func:`parameter_error`,
  :func:`time_to_converge`, and :func:`nees` (for filters that report ``info["x_cov"]``).
- :func:`smooth_offline` -- the offline RTS smoother with the true model over an episode's
  measurements and applied inputs: the accuracy floor of the tables.

Index conventions: entry ``k`` of every array is what ``info`` held after ``reset`` (k = 0) or
after the k-th ``step``; ``applied_action[k]`` is the input held over ``[t_{k-1}, t_k]`` (zeros
at reset), so the input over ``[t_k, t_{k+1}]`` is ``applied_action[k + 1]``.

Examples
--------
>>> from estimators import LowPassWrapper
>>> ep = run_episode(lambda env: LowPassWrapper(env), seed=0, seconds=1.0)
>>> ep.x_hat.shape, ep.terminated
((101, 4), False)
>>> bool(attenuation(ep) < 1.0)
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Final

import gymnasium as gym
import numpy as np
import numpy.typing as npt

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from agents.lqr import LQRPolicy
from estimators.metrics import attenuation_of, window
from f16_env.flight import fly
from f16_env.model import N_STATE

__all__ = [
    "Episode",
    "run_episode",
    "attenuation",
    "attenuation_of",
    "per_state_rmse",
    "parameter_error",
    "time_to_converge",
    "nees",
    "smooth_offline",
    "CONTROLLERS",
]

Array = npt.NDArray[np.float64]
CONTROLLERS: Final = ("estimate", "measurement", "state")  # what the LQR may act on
# info keys recorded in Episode's own fields; everything else numeric goes to Episode.extra
_CORE_KEYS: Final = frozenset({"time", "state", "measurement", "reference", "applied_action", "x_hat", "theta_hat", "theta_std"})
_SMOOTHER_P0: Final = 1e4  # rad^2: a flat prior, so the smoother's first update returns ~z_0
_R_FLOOR: Final = 1e-12  # added to a singular noise_cov so that the smoother's S is invertible


@dataclass
class Episode:
    """The record of one closed-loop flight (``T`` steps, ``T + 1`` entries per array).

    Attributes
    ----------
    time : ndarray of shape (T + 1,)
        Simulated time, s.
    state : ndarray of shape (T + 1, 4)
        True state x (rad, rad/s).
    measurement : ndarray of shape (T + 1, 4)
        Sensor output z.
    reference : ndarray of shape (T + 1, 4)
        Reference x_d.
    x_hat : ndarray of shape (T + 1, 4)
        The estimate handed to the agent (``z`` itself without a wrapper).
    applied_action : ndarray of shape (T + 1, 2)
        Deflections applied over the step that ended at ``time[k]``, deg (zeros at reset).
    theta_hat : ndarray of shape (T + 1, p) or None
        Parameter estimate, where the estimator has one.
    theta_std : ndarray of shape (T + 1, p) or None
        Its standard errors, where the estimator reports them.
    extra : dict of str to ndarray
        Every other numeric per-step ``info`` entry, stacked along a leading ``T + 1`` axis
        (e.g. ``"error"``, ``"pe_level"``, ``"tau"``, ``"x_cov"``, ``"innovation"``).
    terminated : bool
        The episode ended early (the aircraft left the envelope or the estimator diverged).
    reason : str
        ``info["termination_reason"]`` when terminated, else ``""``.
    seconds_wall : float
        Wall-clock duration of the flight (the loop, not the env construction), s.
    """

    time: Array
    state: Array
    measurement: Array
    reference: Array
    x_hat: Array
    applied_action: Array
    theta_hat: Array | None = None
    theta_std: Array | None = None
    extra: dict[str, Array] = field(default_factory=dict)
    terminated: bool = False
    reason: str = ""
    seconds_wall: float = 0.0

    @property
    def n_steps(self) -> int:
        """Number of env steps flown, ``T``."""
        return int(self.time.shape[0]) - 1


def run_episode(
    make_wrapper: Callable[[gym.Env], gym.Env] | None,
    *,
    env_kwargs: dict | None = None,
    seed: int = 0,
    seconds: float = 100.0,
    controller: str = "estimate",
    policy: Any = None,
    reset_options: dict | None = None,
) -> Episode:
    """Fly one closed-loop episode of ``F16Lateral-v0`` and record it.

    Parameters
    ----------
    make_wrapper : callable ``env -> wrapped env``, or None
        Builds the estimator wrapper around a fresh ``gym.make("F16Lateral-v0", **env_kwargs)``
        (e.g. ``lambda env: EKFWrapper(env, model="true")``). None: no estimator,
        ``x_hat = z``.
    env_kwargs : dict, optional
        Arguments of the env (``noise_cov``, ``reference``, ``theta``, ...).
    seed : int, default 0
        Seed of ``reset`` (the env's noise, initial state and the wrapper's excitation).
    seconds : float, default 100
        Episode length, s (``round(seconds / dt)`` steps; the time limit is set to match).
    controller : {"estimate", "measurement", "state"}, default "estimate"
        What the policy acts on: the wrapper's estimate ``x_hat`` (its observation), the raw
        measurement ``z`` or the true state ``x``.
    policy : object, optional
        Default :class:`agents.lqr.LQRPolicy` with the env's ``action_limits``, called as
        ``policy(x, x_d)`` on float64 ``info`` arrays (the fast path). Any other policy must
        have an SB3-style ``predict(observation) -> (action, state)``: it gets the wrapper's
        observation (``controller="estimate"``) or the flat ``[z or x, x_d]`` (float32).
    reset_options : dict, optional
        ``options`` of the first ``reset`` (e.g. ``{"x0": [...]}``).

    Returns
    -------
    Episode
        Arrays of length ``T + 1`` (shorter than the requested length when terminated).

    Raises
    ------
    ValueError
        If ``controller`` is unknown, ``seconds`` is not positive or the wrapper's ``info``
        lacks ``"x_hat"``.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"`controller` must be one of {list(CONTROLLERS)}, got {controller!r}")
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"`seconds` must be a positive finite number of seconds, got {seconds!r}")
    kwargs = dict(env_kwargs or {})
    probe_dt = float(kwargs.get("dt", 0.01))
    n = max(1, int(round(seconds / probe_dt)))
    env = gym.make("F16Lateral-v0", max_episode_steps=n, disable_env_checker=True, **kwargs)
    if make_wrapper is not None:
        env = make_wrapper(env)
    base = env.unwrapped
    fast = policy is None or type(policy) is LQRPolicy
    if policy is None:
        policy = LQRPolicy(action_limits=base.action_limits)
    obs, info = env.reset(seed=seed, options=reset_options)
    if make_wrapper is not None and "x_hat" not in info:
        raise ValueError(f"`make_wrapper` must build an estimator wrapper whose info has 'x_hat'; got keys {sorted(info)}")
    est_key = "x_hat" if make_wrapper is not None else "measurement"
    act_key = {"estimate": est_key, "measurement": "measurement", "state": "state"}[controller]

    def act(obs: Any, info: dict) -> Any:
        if fast:
            return policy(info[act_key], info["reference"])
        if controller == "estimate" and make_wrapper is not None:
            return policy.predict(obs)[0]
        return policy.predict(np.concatenate([info[act_key], info["reference"]]).astype(np.float32))[0]

    flight = fly(env, act, obs, info, steps=n)
    env.close()
    rec = flight.info
    for key in ("time", "state", "measurement", "reference", "applied_action", est_key):
        if key not in rec:
            raise ValueError(f"the env's info must have a numeric {key!r} at every step")
    return Episode(
        time=rec["time"], state=rec["state"], measurement=rec["measurement"], reference=rec["reference"], x_hat=rec[est_key],
        applied_action=rec["applied_action"], theta_hat=rec.get("theta_hat"), theta_std=rec.get("theta_std"),
        extra={k: v for k, v in rec.items() if k not in _CORE_KEYS}, terminated=flight.terminated, reason=flight.reason,
        seconds_wall=flight.seconds_wall,
    )  # fmt: skip


def _window(ep: Episode | int, start_fraction: float) -> slice:
    return window(ep if isinstance(ep, int) else ep.time.shape[0], start_fraction)


def attenuation(ep: Episode, *, start_fraction: float = 0.5) -> float:
    """``RMSE(x_hat - x) / RMSE(z - x)`` over the end of the episode (lower is better).

    Parameters
    ----------
    ep : Episode
        The flight.
    start_fraction : float, default 0.5
        The window starts at entry ``int((T + 1) * start_fraction)`` (0.5: the second half).

    Returns
    -------
    float
        Pooled over the four states; 1 for ``x_hat = z``.

    Raises
    ------
    ValueError
        If ``start_fraction`` is outside [0, 1).
    """
    return attenuation_of(ep.x_hat, ep.measurement, ep.state, start_fraction=start_fraction)


def per_state_rmse(ep: Episode, *, start_fraction: float = 0.5) -> Array:
    """RMSE of ``x_hat - x`` per state over the same window as :func:`attenuation`.

    Parameters
    ----------
    ep : Episode
        The flight.
    start_fraction : float, default 0.5
        Start of the window as a fraction of the episode.

    Returns
    -------
    ndarray of shape (4,)
        beta, phi (rad), p_s, r_s (rad/s).
    """
    w = _window(ep, start_fraction)
    return np.sqrt(np.mean((ep.x_hat[w] - ep.state[w]) ** 2, axis=0))


def _relative_error_pct(theta_hat: Array, theta_true: Array) -> Array:
    return np.abs(theta_hat - theta_true) / np.abs(theta_true) * 100.0


def _check_theta_true(theta_true: npt.ArrayLike) -> Array:
    th = np.asarray(theta_true, dtype=np.float64)
    if th.ndim != 1 or not np.all(np.isfinite(th)) or np.any(th == 0.0):
        raise ValueError(f"`theta_true` must be a finite 1-D array without zeros (errors are relative), got {theta_true!r}")
    return th


def parameter_error(theta_hat: npt.ArrayLike, theta_true: npt.ArrayLike) -> dict[str, Any]:
    """Parameter error of an estimate: per entry in %, median, max and the Euclidean norm.

    Parameters
    ----------
    theta_hat : array_like of shape (p,)
        Estimate (e.g. ``ep.theta_hat[-1]``).
    theta_true : array_like of shape (p,)
        The aircraft's parameters (no zero entries).

    Returns
    -------
    dict
        ``"per_entry_pct"`` (p,) ``|theta_hat_i - theta_i| / |theta_i| * 100``;
        ``"median_pct"``, ``"max_pct"`` (float, %); ``"norm"`` ``||theta_hat - theta||``.

    Raises
    ------
    ValueError
        On a shape mismatch, or a zero or non-finite entry of ``theta_true``.
    """
    th = _check_theta_true(theta_true)
    est = np.asarray(theta_hat, dtype=np.float64)
    if est.shape != th.shape:
        raise ValueError(f"`theta_hat` must have shape {th.shape} like `theta_true`, got {est.shape}")
    pct = _relative_error_pct(est, th)
    return {
        "per_entry_pct": pct,
        "median_pct": float(np.median(pct)),
        "max_pct": float(np.max(pct)),
        "norm": float(np.linalg.norm(est - th)),
    }


def time_to_converge(
    time: npt.ArrayLike, theta_hat_history: npt.ArrayLike, theta_true: npt.ArrayLike, threshold_pct: float
) -> float:
    """First time after which the median parameter error stays under a threshold.

    Parameters
    ----------
    time : array_like of shape (T,)
        Times, s.
    theta_hat_history : array_like of shape (T, p)
        Estimates at those times.
    theta_true : array_like of shape (p,)
        The aircraft's parameters (no zero entries).
    threshold_pct : float
        Threshold on the median of ``|theta_hat_i - theta_i| / |theta_i|``, %.

    Returns
    -------
    float
        ``time[k]`` for the smallest ``k`` with the median error below the threshold at every
        entry from ``k`` on; NaN if the last entry is not below it.

    Raises
    ------
    ValueError
        On inconsistent shapes or a non-positive threshold.
    """
    t = np.asarray(time, dtype=np.float64)
    hist = np.asarray(theta_hat_history, dtype=np.float64)
    th = _check_theta_true(theta_true)
    if hist.ndim != 2 or hist.shape != (t.shape[0], th.shape[0]):
        raise ValueError(f"`theta_hat_history` must have shape ({t.shape[0]}, {th.shape[0]}), got {hist.shape}")
    if not threshold_pct > 0:
        raise ValueError(f"`threshold_pct` must be positive, got {threshold_pct!r}")
    median = np.median(_relative_error_pct(hist, th[None]), axis=1)
    above = np.flatnonzero(~(median < threshold_pct))
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    return float("nan") if last == t.shape[0] - 1 else float(t[last + 1])


def nees(ep: Episode, *, start_fraction: float = 0.5) -> float:
    """Mean normalised estimation error squared ``(x_hat - x)^T P^-1 (x_hat - x)``.

    Parameters
    ----------
    ep : Episode
        A flight under a filter that reports ``info["x_cov"]`` (the Kalman wrappers).
    start_fraction : float, default 0.5
        Start of the averaging window as a fraction of the episode.

    Returns
    -------
    float
        Mean over the window; 4 (the state dimension) for a consistent filter. NaN when
        ``ep.extra`` has no ``"x_cov"``.
    """
    if "x_cov" not in ep.extra:
        return float("nan")
    w = _window(ep, start_fraction)
    e = ep.x_hat[w] - ep.state[w]
    P = ep.extra["x_cov"][w]
    return float(np.mean(np.einsum("ti,ti->t", e, np.linalg.solve(P, e[..., None])[..., 0])))


def smooth_offline(ep: Episode, env_kwargs: dict | None = None, *, process_noise: float = 1e-12) -> Array:
    """Offline RTS smoother with the aircraft's true model over the episode's ``z`` and input.

    The filter (:func:`estimators.ekf_models.make_f16_ekf` with ``model="true"``, the env's own
    ``theta``, ``g_sign``, ``dt`` and ``noise_cov``) starts from a flat prior, is driven by the
    applied input and smoothed backwards (:func:`estimators.smoother.ekf_rts_smooth`): it uses
    the measurements after ``t_k`` as well, which no causal estimator can -- the floor.

    Parameters
    ----------
    ep : Episode
        The flight (its ``measurement`` and ``applied_action``).
    env_kwargs : dict, optional
        The env arguments the episode was flown with (the true ``theta`` etc. are read from them).
    process_noise : float, default 1e-12
        Per-step ``Q = process_noise I``. The plant has none; over 5-20 s flights (seed 0, LQR
        on z) 1e-12 gave a lower error than the EKF's 1e-8 floor (e.g. beta RMSE 4e-5 against
        1.9e-4 rad over the second half of 20 s), and 1e-10 the same as 1e-12.

    Returns
    -------
    ndarray of shape (T + 1, 4)
        The smoothed state.
    """
    from estimators.ekf_models import make_f16_ekf
    from estimators.smoother import ekf_rts_smooth
    from f16_env.env import F16LateralEnv

    base = F16LateralEnv(**dict(env_kwargs or {}))
    R = np.asarray(base.noise_cov, dtype=np.float64)
    if np.linalg.eigvalsh(R).min() <= 0.0:
        R = R + _R_FLOOR * np.eye(N_STATE)
    ekf = make_f16_ekf(
        model="true", theta=base.theta, g_sign=base.g_sign, action_limits=tuple(base.action_limits),
        measurement_noise=R, process_noise=process_noise, dt=base.dt, P0=_SMOOTHER_P0 * np.eye(N_STATE),
    )  # fmt: skip
    xs, _ = ekf_rts_smooth(ekf, ep.measurement[:, None, :], ep.applied_action[1:, None, :])
    return xs[:, 0, :N_STATE]
