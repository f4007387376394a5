"""Evaluation flights of any policy on an observation source, scored with the tracking metrics.

:func:`evaluate_policy` flies one full episode per seed (100 s by default) with every flight in
lock-step, so that the policy is asked for a batch of actions per step (one forward pass of
the network for all flights). It is correct for every kind of policy:

- recurrent policies (sb3-contrib's ``RecurrentPPO``) keep their LSTM state across the flight
  and get ``episode_start`` at its first step;
- ``VecNormalize`` statistics, when given, normalise the observations (frozen, as SB3's
  evaluation does; rewards are scored raw);
- an estimator is scored *cold* (a seeded reset: ``theta_hat = 0``) or *warm* (the state
  saved at the end of training loaded after the seeded reset); for a policy that is not
  trained (an LQR), :func:`warm_up_estimator` gives the warm state: what the estimator learned
  while the policy flew training flights (:func:`evaluate_untrained` scores it both ways).

The seeds are the flights' own: give seeds that training never used
(:data:`EVAL_SEED_BASE` and on).

Examples
--------
>>> from agents.lqr import LQRPolicy
>>> res = evaluate_policy(LQRPolicy(), source="cloe", seeds=[1_000_000], seconds=2.0)
>>> res["summary"]["n_flights"], res["flights"][0]["terminated"]
(1, False)
>>> round(res["flights"][0]["roll_rmse"], 2) < 1.0
True
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final, Sequence, SupportsFloat

import gymnasium as gym
import numpy as np

from agents.metrics import summarise, tracking_metrics
from agents.sources import env_id, estimator_of
from estimators.crb import cramer_rao_bound
from estimators.metrics import attenuation_of, determined_within_crb

__all__ = ["EVAL_SEED_BASE", "evaluate_policy", "evaluate_untrained", "fly", "headline_metrics", "warm_up_estimator"]

EVAL_SEED_BASE: Final = 1_000_000  # evaluation seeds start here; training seeds stay far below


class _EnvReward(gym.Wrapper):
    """Keeps the env's own reward of the last step, beneath any training wrapper that reshapes it."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.last_reward = 0.0

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.last_reward = float(reward)
        return obs, reward, terminated, truncated, info


def fly(
    policy: Any,
    *,
    source: str,
    seeds: Sequence[int],
    seconds: float = 100.0,
    env_kwargs: dict | None = None,
    source_kwargs: dict | None = None,
    normalizer: Any = None,
    estimator_state: str | os.PathLike | None = None,
    env_wrapper: Callable[[gym.Env], gym.Env] | None = None,
) -> list[dict[str, Any]]:
    """Fly one episode per seed with ``policy`` and record each flight.

    Parameters
    ----------
    policy : object
        Anything with an SB3-like ``predict(obs, state=None, episode_start=None,
        deterministic=True)`` that takes a batch of observations (an SB3 or sb3-contrib model,
        :class:`agents.lqr.LQRPolicy`).
    source : str
        Observation source (a key of :data:`agents.sources.SOURCES`).
    seeds : sequence of int
        One flight per seed; each env is reset with its seed (an estimator starts cold).
    seconds : float
        Flight length, s (the episode may end earlier by termination).
    env_kwargs, source_kwargs : dict, optional
        Arguments of the env and of the source's wrapper.
    normalizer : VecNormalize, optional
        Frozen observation statistics of training (``normalize_obs`` is applied).
    estimator_state : path, optional
        A file written by the source's estimator wrapper's ``save``, loaded by each seeded reset
        (``options={"estimator_state": ...}``: a warm start, already in the first
        observation). None: cold.
    env_wrapper : callable, optional
        The run's rl-zoo3 ``env_wrapper`` (:func:`agents.training.env_wrapper`), applied around
        each env as in training; ``return`` still counts the env's own reward (taken beneath
        the wrapper, as training's Monitor does).

    Returns
    -------
    list of dict
        Per flight: ``seed``, ``return``, ``steps``, ``terminated``, ``reason`` and the arrays
        ``state``, ``measurement``, ``reference``, ``applied_action``, ``x_hat`` (or None),
        ``theta_hat`` (final, or None), ``time``; the env's ``action_limits``, ``theta``,
        ``noise_cov`` and ``dt``.
    """
    if not seeds:
        raise ValueError("`seeds` must not be empty")
    env_kwargs = dict(env_kwargs or {})
    dt = float(env_kwargs.get("dt", 0.01))
    n_steps = int(round(seconds / dt))
    if n_steps < 1:
        raise ValueError(f"`seconds` must cover at least one step of {dt} s, got {seconds!r}")
    bases = [_EnvReward(gym.make(env_id(source), max_episode_steps=n_steps, source_kwargs=source_kwargs, **env_kwargs)) for _ in seeds]
    envs = bases if env_wrapper is None else [env_wrapper(env) for env in bases]
    try:
        records, obs = [], []
        options = None
        if estimator_state is not None:
            estimator = estimator_of(envs[0])
            if estimator is None or not hasattr(estimator, "load"):
                raise ValueError(f"`estimator_state` was given but source {source!r} has no estimator that loads one")
            options = {"estimator_state": str(estimator_state)}  # loaded inside the seeded reset
        for env, seed in zip(envs, seeds):
            o, info = env.reset(seed=int(seed), options=options)
            obs.append(o)
            # the aircraft of this flight (each seeded reset draws its own with the env's theta_spread)
            records.append({"seed": int(seed), "return": 0.0, "terminated": False, "reason": "", "log": [info], "theta": env.unwrapped.theta})
        obs_batch = np.stack(obs)
        active = np.ones(len(envs), dtype=bool)
        lstm_state, episode_start = None, np.ones(len(envs), dtype=bool)
        while active.any():
            model_obs = normalizer.normalize_obs(obs_batch) if normalizer is not None else obs_batch
            actions, lstm_state = policy.predict(model_obs, state=lstm_state, episode_start=episode_start, deterministic=True)
            episode_start = np.zeros(len(envs), dtype=bool)
            for i in np.flatnonzero(active):
                o, _, terminated, truncated, info = envs[i].step(actions[i])
                obs_batch[i] = o
                rec = records[i]
                rec["return"] += bases[i].last_reward
                rec["log"].append(info)
                if terminated or truncated:
                    active[i] = False
                    rec["terminated"] = bool(terminated)
                    rec["reason"] = str(info.get("termination_reason", ""))
        base = envs[0].unwrapped
        aircraft = {"action_limits": base.action_limits, "noise_cov": base.noise_cov, "dt": base.dt}
    finally:
        for env in envs:
            env.close()
    for rec in records:
        log = rec.pop("log")
        rec["steps"] = len(log) - 1
        for key in ("time", "state", "measurement", "reference", "applied_action"):
            rec[key] = np.array([info[key] for info in log])
        rec["x_hat"] = np.array([info["x_hat"] for info in log]) if "x_hat" in log[0] else None
        rec["theta_hat"] = np.asarray(log[-1]["theta_hat"]) if "theta_hat" in log[-1] else None
        rec.update(aircraft)
    return records


def _score_flight(rec: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"seed": rec["seed"], "return": rec["return"], "terminated": rec["terminated"],
                           "steps": rec["steps"], "reason": rec["reason"]}  # fmt: skip
    out.update(tracking_metrics(rec["state"], rec["reference"], rec["applied_action"], rec["action_limits"]))
    if rec["x_hat"] is not None:
        out["attenuation"] = attenuation_of(rec["x_hat"], rec["measurement"], rec["state"])
    # no CRB without noise (R singular): a noise-free flight determines everything
    noisy = float(np.linalg.eigvalsh(rec["noise_cov"]).min()) > 0.0
    if rec["theta_hat"] is not None and rec["theta_hat"].shape == (22,) and rec["steps"] >= 2 and noisy:
        # CRB of this flight (the inputs held after each state, initial state estimated): what
        # the estimator could have determined under the policy that flew it
        crb = cramer_rao_bound(rec["state"][:-1], rec["applied_action"][1:], rec["dt"], theta=rec["theta"],
                               noise_cov=rec["noise_cov"], include_initial_state=True)  # fmt: skip
        out.update(determined_within_crb(rec["theta_hat"], crb.std[:22], rec["theta"]))
    return out


def evaluate_policy(
    policy: Any,
    *,
    source: str,
    seeds: Sequence[int],
    seconds: float = 100.0,
    env_kwargs: dict | None = None,
    source_kwargs: dict | None = None,
    normalizer: Any = None,
    estimator_state: str | os.PathLike | None = None,
    env_wrapper: Callable[[gym.Env], gym.Env] | None = None,
) -> dict[str, Any]:
    """Fly and score one episode per seed.

    Parameters
    ----------
    policy, source, seeds, seconds, env_kwargs, source_kwargs, normalizer, estimator_state, env_wrapper
        As in :func:`fly`.

    Returns
    -------
    dict
        ``"flights"``: per-flight scores (``return``, ``terminated``, the tracking metrics of
        :func:`agents.metrics.tracking_metrics`, and for estimator sources ``attenuation``; for
        sources with ``theta_hat`` of the 22 parameters also ``n_determined``, ``within_3crb``
        and ``crb_median_pct`` against the flight's own CRB); ``"summary"``: their
        :func:`agents.metrics.summarise`.
    """
    records = fly(
        policy, source=source, seeds=seeds, seconds=seconds, env_kwargs=env_kwargs, source_kwargs=source_kwargs,
        normalizer=normalizer, estimator_state=estimator_state, env_wrapper=env_wrapper,
    )  # fmt: skip
    flights = [_score_flight(rec) for rec in records]
    return {"flights": flights, "summary": summarise(flights)}


def warm_up_estimator(
    policy: Any,
    *,
    source: str,
    path: str | os.PathLike,
    seed: int = 0,
    flights: int = 10,
    seconds: float = 100.0,
    env_kwargs: dict | None = None,
    source_kwargs: dict | None = None,
) -> Path:
    """Fly ``policy`` for ``flights`` flights on one env, the estimator learning across them, and save its state.

    The untrained policy's counterpart of the state a trained agent's estimator saves at the
    end of training: the first reset is seeded (``theta_hat = 0``), the later ones are not, so
    ``theta_hat`` carries over from flight to flight as it does in training (the env draws each
    flight's initial state, and aircraft where ``theta_spread`` is set, from its own generator).

    Parameters
    ----------
    policy : object
        Anything with an SB3-like batched ``predict`` (see :func:`fly`).
    source : str
        An observation source with an estimator that saves its state (``cloe``, ``cloe_theta``,
        ``joint_ekf``, ...).
    path : path
        Where the state is saved (the estimator wrapper's ``save``); load it with
        ``fly(..., estimator_state=path)``.
    seed : int
        Seed of the first flight; use training seeds (far below :data:`EVAL_SEED_BASE`).
    flights : int
        Number of flights (>= 1).
    seconds : float
        Length of each flight, s (a flight may end earlier by termination).
    env_kwargs, source_kwargs : dict, optional
        Arguments of the env and of the source's wrapper.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If ``source`` has no estimator that saves a state, or ``flights`` is not a positive integer.
    """
    if isinstance(flights, bool) or not isinstance(flights, (int, np.integer)) or flights < 1:
        raise ValueError(f"`flights` must be a positive integer, got {flights!r}")
    env_kwargs = dict(env_kwargs or {})
    n_steps = int(round(seconds / float(env_kwargs.get("dt", 0.01))))
    if n_steps < 1:
        raise ValueError(f"`seconds` must cover at least one step, got {seconds!r}")
    env = gym.make(env_id(source), max_episode_steps=n_steps, source_kwargs=source_kwargs, **env_kwargs)
    try:
        estimator = estimator_of(env)
        if estimator is None or not hasattr(estimator, "save"):
            raise ValueError(f"`source` {source!r} has no estimator whose state can be saved")
        for k in range(int(flights)):
            obs, _ = env.reset(seed=int(seed)) if k == 0 else env.reset()
            episode_start, done = True, False
            while not done:
                action, _ = policy.predict(np.asarray(obs)[None], episode_start=np.array([episode_start]), deterministic=True)
                obs, _, terminated, truncated, _ = env.step(action[0])
                episode_start, done = False, terminated or truncated
        estimator.save(path)
    finally:
        env.close()
    return Path(path)


def evaluate_untrained(
    make_policy: Callable[[], Any],
    *,
    source: str,
    seeds: Sequence[int],
    seconds: float = 100.0,
    env_kwargs: dict | None = None,
    warm_up_flights: int = 10,
    warm_up_seed: int = 0,
) -> dict[str, Any]:
    """Score a policy that is not trained (an LQR) as a trained agent is scored: warm and cold.

    On a source whose estimator saves a state, the warm state is what the estimator learned while
    the policy flew ``warm_up_flights`` training flights (:func:`warm_up_estimator`), the
    counterpart of a trained agent's estimator at the end of its training.

    Parameters
    ----------
    make_policy : callable
        Returns a fresh policy (one for the warm-up, one per evaluation: no state carries over).
    source, seeds, seconds, env_kwargs
        As in :func:`fly`; the warm-up flies ``seconds``-long flights with the same env arguments.
    warm_up_flights : int
        Training flights before the warm evaluation; 0 scores cold only.
    warm_up_seed : int
        Seed of the first warm-up flight (a training seed, far below :data:`EVAL_SEED_BASE`).

    Returns
    -------
    dict
        As :func:`agents.training.evaluate_run`'s: ``"cold"`` and, where the source's estimator
        learns and ``warm_up_flights > 0``, ``"warm"``: each the :func:`evaluate_policy`
        summary; ``"flights_cold"`` / ``"flights_warm"`` their per-flight scores.
    """
    if isinstance(warm_up_flights, bool) or not isinstance(warm_up_flights, (int, np.integer)) or warm_up_flights < 0:
        raise ValueError(f"`warm_up_flights` must be an integer >= 0, got {warm_up_flights!r}")
    common = dict(source=source, seeds=seeds, seconds=seconds, env_kwargs=env_kwargs)
    cold = evaluate_policy(make_policy(), **common)
    out = {"cold": cold["summary"], "flights_cold": cold["flights"]}
    probe = gym.make(env_id(source))
    learns = hasattr(estimator_of(probe), "save")
    probe.close()
    if learns and warm_up_flights > 0:
        with tempfile.TemporaryDirectory() as tmp:
            state = warm_up_estimator(make_policy(), source=source, path=Path(tmp) / "estimator.npz", seed=warm_up_seed,
                                      flights=warm_up_flights, seconds=seconds, env_kwargs=env_kwargs)  # fmt: skip
            warm = evaluate_policy(make_policy(), estimator_state=state, **common)
        out["warm"], out["flights_warm"] = warm["summary"], warm["flights"]
    return out


def headline_metrics(evaluation: dict[str, Any]) -> dict[str, Any]:
    """The headline summary of a warm/cold evaluation (warm where there is one), then ``"cold"``,
    ``"warm"`` and the headline's per-flight scores under ``"flights"``: the body of ``metrics.json``.

    Parameters
    ----------
    evaluation : dict
        What :func:`evaluate_untrained` or :func:`agents.training.evaluate_run` returns.
    """
    metrics = {**evaluation.get("warm", evaluation["cold"]), "cold": evaluation["cold"]}
    if "warm" in evaluation:
        metrics["warm"] = evaluation["warm"]
    metrics["flights"] = evaluation.get("flights_warm", evaluation["flights_cold"])
    return metrics
