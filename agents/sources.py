"""Observation sources: what an agent sees of the aircraft, one registered env id each.

An observation source is the env ``F16Lateral-v0`` behind the wrappers that turn its noisy
measurement into the agent's observation: the field's usual answers to sensor noise (frame
stacking, a low-pass filter, Kalman filters), the package's CLOE estimate, and the true state as
an upper bound. Every source is registered as its own Gymnasium id ``F16Lateral-<source>-v0``,
so that ``gym.make``, SB3's ``make_vec_env`` and rl-zoo3 (``--gym-packages agents.sources``,
which looks hyper-parameters up by env id) build it the same way.

| source | observation (float32 Box) | wrappers on ``F16Lateral-v0`` |
|---|---|---|
| ``raw`` | ``[z, x_d]`` (8) | none |
| ``stack`` | the last ``stack_size`` (8) observations ``[z, x_d]`` (64) | ``FrameStackObservation`` + ``FlattenObservation`` |
| ``lowpass`` | ``[x_hat, x_d]`` (8) | :class:`~estimators.LowPassWrapper` (3 Hz) |
| ``ekf`` | ``[x_hat, x_d]`` (8) | :class:`~estimators.EKFWrapper` ``model="nominal"`` (linear part) |
| ``joint_ekf`` | ``[x_hat, x_d]`` (8) | :class:`~estimators.EKFWrapper` ``model="joint"`` (augmented ``[x, Theta]``) |
| ``cloe`` | ``[x_hat, x_d]`` (8) | :class:`~estimators.CLOEWrapper` case E, default excitation tau |
| ``cloe_notau`` | ``[x_hat, x_d]`` (8) | the same with ``excitation="none"`` |
| ``cloe_theta`` | ``[x_hat, x_d, theta_hat]`` (30) | :class:`~estimators.CLOEWrapper` case E |
| ``cloe_theta_cold`` | ``[x_hat, x_d, theta_hat]`` (30) | :class:`ColdStarts` (half the training episodes from ``theta_hat = 0``) over ``cloe_theta`` |
| ``cloe_global`` | ``[x_hat, x_d, theta_hat]`` (30) | :class:`~estimators.CLOEWrapper` case E, ``identify="global"`` (the online output-error fit) |
| ``oracle`` | ``[x, x_d]`` (8) | :class:`~estimators.TrueStateWrapper` |
| ``oracle_theta`` | ``[x, x_d, theta]`` (30) | :class:`TrueTheta` over ``oracle``: the episode's true parameters too (with ``theta_spread``, the upper bound for ``cloe_theta``) |

``gym.make`` puts the ``TimeLimit`` over the source's wrappers (an estimator wrapper then sees no
truncation; only ``CLOEWrapper(refine="episode_end")`` would need it), and a ``Monitor`` added by
the caller sits over both, so episodes a wrapper ends (a diverging estimate) are recorded too. ``info`` keeps
the env's keys (``"state"``, ``"reference"``, ``"applied_action"``, ...) and the estimator's
(``"x_hat"``, ``"theta_hat"``, ...) for the metrics of :mod:`agents.metrics`.

Examples
--------
>>> import gymnasium as gym
>>> import agents.sources
>>> env = gym.make("F16Lateral-cloe-v0")
>>> obs, info = env.reset(seed=0)
>>> obs.shape, info["x_hat"].shape
((8,), (4,))
>>> gym.make("F16Lateral-stack-v0").observation_space.shape
(64,)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Final

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import register, registry
from gymnasium.wrappers import FlattenObservation, FrameStackObservation

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from estimators import CLOEWrapper, EKFWrapper, EstimatorWrapper, LowPassWrapper, TrueStateWrapper
from f16_env.env import MAX_EPISODE_STEPS, F16LateralEnv
from f16_env.model import N_STATE

__all__ = ["Source", "SOURCES", "DEFAULT_STACK_SIZE", "DEFAULT_COLD_START_PROBABILITY", "ColdStarts", "EstimateOnly", "TrueTheta", "env_id", "make_source_env", "estimator_of"]

DEFAULT_STACK_SIZE: Final = 8  # 80 ms at 100 Hz: averaging 8 draws cuts the noise std by 2.8
DEFAULT_COLD_START_PROBABILITY: Final = 0.5  # ColdStarts in ``cloe_theta_cold``


class EstimateOnly(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Keep ``[x_hat, x_d]`` of an estimator wrapper's flat observation, drop ``theta_hat``.

    Parameters
    ----------
    env : gymnasium.Env
        An :class:`~estimators.EstimatorWrapper` (or a stack over one) with a flat Box observation.

    Raises
    ------
    ValueError
        If the observation is not a flat Box of at least 8 entries.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1 or space.shape[0] < 2 * N_STATE:
            raise ValueError(f"`env` must have a flat Box observation of >= 8 entries, got {space}")
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = spaces.Box(space.low[: 2 * N_STATE], space.high[: 2 * N_STATE], dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """The first 8 entries, ``[x_hat, x_d]``."""
        return observation[: 2 * N_STATE]


class ColdStarts(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Start some training episodes of an estimator wrapper from scratch (``theta_hat = 0``).

    An estimator wrapper keeps ``theta_hat`` across episodes, so after its first episodes an agent
    trained on ``theta_hat`` only ever sees a converged estimate, and a flight that starts cold
    (a new aircraft, a seeded evaluation) feeds it inputs it never saw (BENCHMARKS.md §8:
    ``cloe_theta`` returned 7744 warm, 5061 cold). This wrapper passes
    ``options={"reset_estimator": True}`` to an unseeded, option-less ``reset`` (the automatic
    resets of a training loop) with probability ``probability``, from its own generator, seeded
    by the first seeded reset. A seeded reset or one with options (an evaluation) is passed on
    unchanged, so the wrapper does nothing outside training.

    Parameters
    ----------
    env : gymnasium.Env
        An estimator wrapper that understands ``reset(options={"reset_estimator": True})`` (or a stack over one).
    probability : float
        Fraction of the automatic resets that restart the estimator, in [0, 1].

    Raises
    ------
    ValueError
        If ``probability`` is not in [0, 1].
    """

    def __init__(self, env: gym.Env, probability: float = DEFAULT_COLD_START_PROBABILITY) -> None:
        if not (isinstance(probability, (int, float, np.floating)) and 0.0 <= probability <= 1.0):
            raise ValueError(f"`probability` must be a number in [0, 1], got {probability!r}")
        gym.utils.RecordConstructorArgs.__init__(self, probability=probability)
        gym.Wrapper.__init__(self, env)
        self.probability = float(probability)
        self.cold_starts = 0  # automatic resets that restarted the estimator
        self._rng = np.random.default_rng(0)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        """Reset; an automatic reset restarts the estimator with probability ``probability``."""
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), 0x5EED])  # its own stream: the env's stays as it was
        elif options is None and self._rng.random() < self.probability:
            self.cold_starts += 1
            options = {"reset_estimator": True}
        return self.env.reset(seed=seed, options=options)


class TrueTheta(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Append the episode's true parameters ``env.unwrapped.theta`` (22) to a flat observation.

    With the env's ``theta_spread`` every episode flies another aircraft; this is what an
    estimator's ``theta_hat`` would give at best (an upper bound, as ``oracle`` is for ``x_hat``).

    Parameters
    ----------
    env : gymnasium.Env
        An ``F16Lateral-v0`` env under wrappers with a flat Box observation.

    Raises
    ------
    ValueError
        If the observation is not a flat Box.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"`env` must have a flat Box observation, got {space}")
        gym.ObservationWrapper.__init__(self, env)
        base = env.unwrapped
        bound = (np.abs(base.config.theta) * (1.0 + base.config.theta_spread)).astype(np.float32)
        self.observation_space = spaces.Box(np.concatenate([space.low, -bound]), np.concatenate([space.high, bound]), dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """``observation`` followed by this episode's ``theta`` (float32)."""
        return np.concatenate([observation, self.env.unwrapped.theta.astype(np.float32)])


def _raw(env: gym.Env) -> gym.Env:
    return env


def _stack(env: gym.Env, *, stack_size: int = DEFAULT_STACK_SIZE) -> gym.Env:
    if not isinstance(stack_size, (int, np.integer)) or stack_size < 1:
        raise ValueError(f"`stack_size` must be a positive integer, got {stack_size!r}")
    # padding "reset": the first observation is repeated until the stack is full
    return FlattenObservation(FrameStackObservation(env, stack_size=int(stack_size)))


def _lowpass(env: gym.Env, **kwargs: Any) -> gym.Env:
    return LowPassWrapper(env, observation="flat", **kwargs)


def _ekf(env: gym.Env, **kwargs: Any) -> gym.Env:
    return EKFWrapper(env, model="nominal", observation="flat", **kwargs)


def _joint_ekf(env: gym.Env, **kwargs: Any) -> gym.Env:
    return EstimateOnly(EKFWrapper(env, model="joint", observation="flat", **kwargs))


def _cloe(env: gym.Env, **kwargs: Any) -> gym.Env:
    return EstimateOnly(CLOEWrapper(env, case="E", observation="flat", **kwargs))


def _cloe_notau(env: gym.Env, **kwargs: Any) -> gym.Env:
    return EstimateOnly(CLOEWrapper(env, case="E", observation="flat", excitation="none", **kwargs))


def _cloe_theta(env: gym.Env, **kwargs: Any) -> gym.Env:
    return CLOEWrapper(env, case="E", observation="flat", **kwargs)


def _cloe_theta_cold(env: gym.Env, *, cold_start_probability: float = DEFAULT_COLD_START_PROBABILITY, **kwargs: Any) -> gym.Env:
    return ColdStarts(CLOEWrapper(env, case="E", observation="flat", **kwargs), probability=cold_start_probability)


def _cloe_global(env: gym.Env, **kwargs: Any) -> gym.Env:
    return CLOEWrapper(env, case="E", observation="flat", identify="global", **kwargs)


def _oracle(env: gym.Env) -> gym.Env:
    return TrueStateWrapper(env, observation="flat")


def _oracle_theta(env: gym.Env) -> gym.Env:
    return TrueTheta(TrueStateWrapper(env, observation="flat"))


@dataclass(frozen=True)
class Source:
    """One observation source.

    Attributes
    ----------
    name : str
        The source's name, as in ``--obs``.
    wrap : callable ``(env, **source_kwargs) -> env``
        Puts the source's wrappers on an ``F16Lateral-v0`` env.
    description : str
        What the agent sees, one line.
    """

    name: str
    wrap: Callable[..., gym.Env]
    description: str


SOURCES: Final[dict[str, Source]] = {
    s.name: s
    for s in (
        Source("raw", _raw, "the noisy measurement z and the reference"),
        Source("stack", _stack, f"the last {DEFAULT_STACK_SIZE} observations [z, x_d] (frame stacking)"),
        Source("lowpass", _lowpass, "a 3 Hz first-order low-pass of z"),
        Source("ekf", _ekf, "an EKF on the linear part (A, B) of the model"),
        Source("joint_ekf", _joint_ekf, "an augmented-state EKF over [x, Theta], no parameter known"),
        Source("cloe", _cloe, "CLOE's x_hat (case E, default multi-sine tau on the action)"),
        Source("cloe_notau", _cloe_notau, "CLOE's x_hat with the excitation tau off"),
        Source("cloe_theta", _cloe_theta, "CLOE's x_hat and theta_hat"),
        Source("cloe_theta_cold", _cloe_theta_cold, "CLOE's x_hat and theta_hat, half the training episodes from theta_hat = 0"),
        Source("cloe_global", _cloe_global, "CLOE's x_hat and theta_hat with the online output-error fit (identify='global')"),
        Source("oracle", _oracle, "the true state (no sensor gives it: an upper bound)"),
        Source("oracle_theta", _oracle_theta, "the true state and the episode's true parameters (an upper bound for cloe_theta)"),
    )
}


def env_id(source: str) -> str:
    """The registered Gymnasium id of ``source``, ``F16Lateral-<source>-v0``.

    Parameters
    ----------
    source : str
        A key of :data:`SOURCES`.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        If ``source`` is not a key of :data:`SOURCES`.
    """
    if source not in SOURCES:
        raise ValueError(f"`source` must be one of {list(SOURCES)}, got {source!r}")
    return f"F16Lateral-{source}-v0"


def make_source_env(source: str, *, source_kwargs: dict | None = None, **env_kwargs: Any) -> gym.Env:
    """``F16Lateral-v0`` (no ``TimeLimit``) behind the wrappers of ``source``.

    The registered ids call this; ``gym.make(env_id(source), max_episode_steps=...)`` adds the
    ``TimeLimit`` over it.

    Parameters
    ----------
    source : str
        A key of :data:`SOURCES`.
    source_kwargs : dict, optional
        Arguments of the source's wrapper (``stack_size`` for ``"stack"``; the estimator
        wrapper's own arguments, e.g. ``{"law": "rls"}``, for the others).
    **env_kwargs
        Arguments of :class:`f16_env.F16LateralEnv`.

    Returns
    -------
    gymnasium.Env
    """
    env_id(source)  # validates the name
    return SOURCES[source].wrap(F16LateralEnv(**env_kwargs), **(source_kwargs or {}))


def estimator_of(env: gym.Env) -> EstimatorWrapper | None:
    """The estimator wrapper inside ``env``'s wrapper stack, or None (``raw``, ``stack``).

    Parameters
    ----------
    env : gymnasium.Env
        A (wrapped) env, e.g. ``gym.make(env_id(source))``.

    Returns
    -------
    EstimatorWrapper or None
    """
    while isinstance(env, gym.Wrapper):
        if isinstance(env, EstimatorWrapper):
            return env
        env = env.env
    return None


for _name in SOURCES:
    if env_id(_name) not in registry:
        register(
            id=env_id(_name),
            entry_point="agents.sources:make_source_env",
            kwargs={"source": _name},
            max_episode_steps=MAX_EPISODE_STEPS,
        )
