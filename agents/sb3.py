"""Training and evaluation with stable-baselines3 (the optional ``rl`` extra), for any wrapper.

:mod:`agents.training` (``f16-cloe train``) is the full pipeline on a named observation source:
hyper-parameters from rl-zoo3 YAML files, checkpoints and ``--resume``, held-out evaluation.
This module is the small API for a wrapper class of your own.

The env stays on Gymnasium's 5-tuple API; SB3's vectorised 4-tuple API is met only here, at the
``agents/`` boundary, through SB3's own ``make_vec_env``.

Examples
--------
Train SAC on the raw measurements, or on a denoising wrapper's estimate::

    from agents.sb3 import train, evaluate
    model = train("SAC", total_timesteps=200_000, seed=0)
    from estimators import CLOEWrapper
    model = train("SAC", wrapper_class=CLOEWrapper, wrapper_kwargs={"case": "E", "observation": "flat"})
    print(evaluate(model, n_episodes=5, seed=100))
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from agents.metrics import summarise, tracking_metrics

__all__ = ["ALGORITHMS", "make_training_env", "train", "evaluate"]

ALGORITHMS = ("PPO", "SAC", "TD3", "A2C", "DDPG")


def _sb3():
    try:
        import stable_baselines3
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError('agents.sb3 needs the `rl` extra: pip install -e ".[rl]"') from err
    return stable_baselines3


def make_training_env(
    *,
    n_envs: int = 1,
    seed: int = 0,
    env_kwargs: dict | None = None,
    wrapper_class: Callable[..., gym.Env] | None = None,
    wrapper_kwargs: dict | None = None,
):
    """An SB3 ``VecEnv`` of ``F16Lateral-v0``, each sub-env wrapped by ``wrapper_class``.

    Parameters
    ----------
    n_envs : int
        Number of sub-environments.
    seed : int
        Seed of the first sub-environment (SB3 adds the index).
    env_kwargs : dict, optional
        Arguments of ``F16Lateral-v0``.
    wrapper_class : callable, optional
        An estimator wrapper (``CLOEWrapper``, ``EKFWrapper``, ...), applied to each sub-env.
    wrapper_kwargs : dict, optional
        Its arguments.
    """
    _sb3()  # the clear "install the rl extra" message first
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(
        "F16Lateral-v0", n_envs=n_envs, seed=seed, env_kwargs=env_kwargs or {},
        wrapper_class=wrapper_class, wrapper_kwargs=wrapper_kwargs,
    )  # fmt: skip


def train(
    algorithm: str = "SAC",
    *,
    total_timesteps: int = 100_000,
    seed: int = 0,
    n_envs: int = 1,
    env_kwargs: dict | None = None,
    wrapper_class: Callable[..., gym.Env] | None = None,
    wrapper_kwargs: dict | None = None,
    policy: str | None = None,
    algorithm_kwargs: dict | None = None,
    verbose: int = 0,
) -> Any:
    """Train an SB3 agent on ``F16Lateral-v0`` (optionally behind an estimator wrapper).

    Parameters
    ----------
    algorithm : str
        One of ``ALGORITHMS``.
    total_timesteps : int
        Environment steps of training.
    seed : int
        Seed of the envs and the agent.
    n_envs : int
        Parallel sub-environments.
    env_kwargs, wrapper_class, wrapper_kwargs
        See :func:`make_training_env`.
    policy : str, optional
        SB3 policy name; default ``"MultiInputPolicy"`` for Dict observations, else ``"MlpPolicy"``.
    algorithm_kwargs : dict, optional
        Extra arguments of the algorithm.
    verbose : int
        SB3 verbosity.

    Returns
    -------
    The trained SB3 model.

    Raises
    ------
    ValueError
        If ``algorithm`` is unknown or ``total_timesteps`` is not positive.
    """
    sb3 = _sb3()
    if algorithm not in ALGORITHMS:
        raise ValueError(f"`algorithm` must be one of {list(ALGORITHMS)}, got {algorithm!r}")
    if not isinstance(total_timesteps, (int, np.integer)) or total_timesteps <= 0:
        raise ValueError(f"`total_timesteps` must be a positive integer, got {total_timesteps!r}")
    venv = make_training_env(
        n_envs=n_envs, seed=seed, env_kwargs=env_kwargs, wrapper_class=wrapper_class, wrapper_kwargs=wrapper_kwargs
    )
    if policy is None:
        policy = "MultiInputPolicy" if isinstance(venv.observation_space, gym.spaces.Dict) else "MlpPolicy"
    model = getattr(sb3, algorithm)(policy, venv, seed=seed, verbose=verbose, **(algorithm_kwargs or {}))
    model.learn(total_timesteps=total_timesteps)
    return model


def evaluate(
    model: Any,
    *,
    n_episodes: int = 5,
    seed: int = 1000,
    env_kwargs: dict | None = None,
    wrapper_class: Callable[..., gym.Env] | None = None,
    wrapper_kwargs: dict | None = None,
    max_steps: int | None = None,
) -> dict[str, float]:
    """Fly ``n_episodes`` with ``model.predict`` (deterministic) and score them.

    Parameters
    ----------
    model : object
        Anything with an SB3-like ``predict(obs)`` (an SB3 model, :class:`agents.lqr.LQRPolicy`).
    n_episodes : int
        Episodes flown.
    seed : int
        Seed of the first episode's reset (later resets continue the env's generator).
    env_kwargs, wrapper_class, wrapper_kwargs
        As in :func:`make_training_env`.
    max_steps : int, optional
        Cut episodes after this many steps.

    Returns
    -------
    dict
        ``mean_return``, ``std_return``, ``terminated_fraction``, ``episodes`` and the mean over
        episodes of the tracking metrics of :func:`agents.metrics.tracking_metrics`
        (``roll_rmse``, ``roll_rmse_settled``, ``surface_rate_rms_deg``, ``saturation_fraction``).
        For held-out flights of an observation source, :func:`agents.evaluation.evaluate_policy`
        also scores the estimator, batches the flights and handles recurrent policies.
    """
    flights = []
    # One env for all episodes: an estimator wrapper keeps what it learned across resets, as in
    # training; only the first reset is seeded (a seeded reset would restart the estimator).
    env = gym.make("F16Lateral-v0", **(env_kwargs or {}))
    if wrapper_class is not None:
        env = wrapper_class(env, **(wrapper_kwargs or {}))
    try:
        for episode in range(n_episodes):
            obs, info = env.reset(seed=seed) if episode == 0 else env.reset()
            log, total, steps = [info], 0.0, 0
            while True:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, info = env.step(action)
                total += reward
                log.append(info)
                steps += 1
                if terminated or truncated or (max_steps is not None and steps >= max_steps):
                    break
            arrays = {k: np.array([i[k] for i in log]) for k in ("state", "reference", "applied_action")}
            flights.append({"return": total, "terminated": bool(terminated),
                            **tracking_metrics(**arrays, action_limits=env.unwrapped.action_limits)})  # fmt: skip
    finally:
        env.close()
    summary = summarise(flights)
    summary["episodes"] = summary.pop("n_flights")
    return summary
