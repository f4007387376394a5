"""One closed-loop episode of an env, its ``info`` entries stacked step by step.

Contents
--------
- :class:`Flight` -- the stacked ``info`` entries of one episode and how it ended.
- :func:`fly` -- step an env that was just reset with a policy until the episode ends.

The loop every closed-loop flight of the package shares (the benchmark harness, the excitation
design's flights with CLOE in the loop): it lives here, below the estimators and the benchmarks,
so that both use the same one. Entry ``k`` of every array is what ``info`` held after the reset
(k = 0) or after the k-th ``step``.

Examples
--------
>>> import gymnasium as gym
>>> import f16_env  # registers the env
>>> env = gym.make("F16Lateral-v0", max_episode_steps=50)
>>> obs, info = env.reset(seed=0)
>>> flight = fly(env, lambda obs, info: [0.0, 0.0], obs, info, steps=50, keys=("state", "time"))
>>> flight.n_steps, flight.info["state"].shape, flight.terminated
(50, (51, 4), False)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import gymnasium as gym
import numpy as np

__all__ = ["Flight", "fly", "numeric_keys"]


@dataclass(frozen=True)
class Flight:
    """The record of one closed-loop episode of ``n_steps`` steps.

    Attributes
    ----------
    n_steps : int
        Steps flown (one fewer than the entries of each array).
    info : dict of str to ndarray
        Each recorded ``info`` entry, shape ``(n_steps + 1, ...)``, float64 (entry 0: the reset's).
    terminated : bool
        The episode ended by termination (not by truncation or ``steps``).
    reason : str
        ``info["termination_reason"]`` when terminated, else ``""``.
    seconds_wall : float
        Wall-clock time of the loop (not of the reset), s.
    """

    n_steps: int
    info: dict[str, np.ndarray]
    terminated: bool
    reason: str
    seconds_wall: float


def numeric_keys(info: dict) -> list[str]:
    """The ``info`` keys whose values are numbers or numeric arrays (not strings or objects).

    Parameters
    ----------
    info : dict
        An env's ``info``.
    """
    return [k for k, v in info.items() if not isinstance(v, (str, bytes)) and np.asarray(v).dtype.kind in "biuf"]


def fly(
    env: gym.Env,
    act: Callable[[Any, dict], Any],
    obs: Any,
    info: dict,
    *,
    steps: int,
    keys: Iterable[str] | None = None,
) -> Flight:
    """Step ``env``, just reset to ``(obs, info)``, with ``act(obs, info)`` until the episode ends.

    Parameters
    ----------
    env : gymnasium.Env
        The env (with its wrappers), reset by the caller, who chose the seed and options.
    act : callable ``(obs, info) -> action``
        The policy, given the last observation and ``info``.
    obs, info
        What the reset returned.
    steps : int
        Stop after this many steps at most (earlier if the episode terminates or is truncated).
    keys : iterable of str, optional
        The ``info`` entries to record, each present at every step with the reset's shape
        (missing from a step: a ``KeyError`` naming it). Default: every numeric entry of the
        reset's ``info`` (:func:`numeric_keys`), each kept only if every step has it with that
        shape (the entries a wrapper adds at some steps only are left out).

    Returns
    -------
    Flight
        The stacked entries and how the episode ended.

    Raises
    ------
    ValueError
        If ``steps`` is not a positive integer, or a required key is not in the reset's ``info``.
    """
    if int(steps) != steps or steps < 1:
        raise ValueError(f"`steps` must be a positive integer, got {steps!r}")
    required = keys is not None
    names = list(keys) if required else numeric_keys(info)
    missing = [k for k in names if k not in info]
    if missing:
        raise ValueError(f"`keys` {missing} are not in the reset's info (keys: {sorted(info)})")
    arrays = {k: np.empty((int(steps) + 1,) + np.shape(info[k])) for k in names}
    complete = dict.fromkeys(names, True)

    def record(j: int, info: dict) -> None:
        for key, values in arrays.items():
            if not complete[key]:
                continue
            if required:
                values[j] = info[key]
                continue
            value = info.get(key)
            if value is None or np.shape(value) != values.shape[1:]:
                complete[key] = False
            else:
                values[j] = value

    record(0, info)
    terminated, reason, k = False, "", 0
    start = time.perf_counter()
    while k < steps:
        obs, _, terminated, truncated, info = env.step(act(obs, info))
        k += 1
        record(k, info)
        if terminated or truncated:
            if terminated:
                reason = str(info.get("termination_reason", "terminated"))
            break
    wall = time.perf_counter() - start
    return Flight(k, {key: values[: k + 1] for key, values in arrays.items() if complete[key]}, bool(terminated), reason, wall)
