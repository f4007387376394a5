"""Residual policy learning: the agent's action corrects a fixed controller's, for rl-zoo3's ``env_wrapper``.

PPO from scratch returns less than the LQR of the CARE on the nominal model on every source
(BENCHMARKS.md §8h). Residual policy learning (Silver et al. 2018, "Residual Policy
Learning"; Johannink et al. 2019, "Residual Reinforcement Learning for Robot Control") starts the
agent at a controller and lets it learn a correction: :class:`ResidualAction` applies
``clip(base(obs) + scale * action, -1, 1)``, ``base`` a controller of
:data:`agents.lqr.CONTROLLERS` acting on the observation the agent sees (its first eight entries,
``[x_hat, x_d]``, or ``[z, x_d]`` on ``raw``; on ``stack``, the newest frame's ``[z, x_d]``), so
that an agent whose action is 0 flies the controller on that source.

A YAML entry (or ``--hyperparams``)::

    env_wrapper:
      - agents.residual.ResidualAction:
          controller: lqr_care
          scale: 0.2

As an ``env_wrapper`` it sits outside the Monitor in training and around every evaluation flight,
so the agent is scored with the same base controller beneath it.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import FrameStackObservation

from agents.lqr import CONTROLLERS, make_controller
from f16_env.model import N_INPUT, N_STATE, N_THETA

__all__ = ["ResidualAction"]


class ResidualAction(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The env's action is ``clip(base(obs) + scale * action, -1, 1)``: the agent learns a residual.

    ``base`` is a fixed controller of :data:`agents.lqr.CONTROLLERS` acting on the last
    observation the agent was given (the agent and the controller see the same source). The
    action space stays ``Box(-1, 1, (2,))``; ``info["base_action"]`` is the controller's part of
    the step's action.

    Parameters
    ----------
    env : gymnasium.Env
        An observation source with a flat observation whose first 8 entries are
        ``[x_hat, x_d]`` (``lqr_adaptive`` needs the 30 of the sources with ``theta_hat``), or
        a flattened ``FrameStackObservation`` of such observations (``stack``: the controller
        reads the newest frame, the last entries).
    controller : str
        A key of :data:`agents.lqr.CONTROLLERS`.
    scale : float
        Largest correction, in normalised action units (> 0): 1 lets the agent override the
        controller anywhere, a small value keeps it near the controller.

    Raises
    ------
    ValueError
        On an unknown ``controller``, a ``scale`` that is not a finite positive number, or an
        observation the controller cannot read.

    Examples
    --------
    >>> import agents.sources
    >>> env = ResidualAction(gym.make("F16Lateral-oracle-v0"), controller="lqr_care", scale=0.2)
    >>> obs, info = env.reset(seed=0)
    >>> _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))   # no correction: the LQR's action
    >>> bool(np.allclose(info["applied_action"] / env.unwrapped.config.action_limits, info["base_action"]))
    True
    """

    def __init__(self, env: gym.Env, controller: str = "lqr_care", scale: float = 0.2) -> None:
        if controller not in CONTROLLERS:
            raise ValueError(f"`controller` must be one of {list(CONTROLLERS)}, got {controller!r}")
        if isinstance(scale, bool) or not isinstance(scale, numbers.Real) or not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"`scale` must be a finite number > 0, got {scale!r}")
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1 or space.shape[0] < 2 * N_STATE:
            raise ValueError(f"`env` must have a flat Box observation starting with [x_hat, x_d] (8 entries or more), got {space}")
        stacks = []
        inner = env
        while isinstance(inner, gym.Wrapper):
            if isinstance(inner, FrameStackObservation):
                stacks.append(inner)
            inner = inner.env
        if len(stacks) > 1:
            raise ValueError("`env` stacks frames twice: the newest [z, x_d] cannot be found")
        width = space.shape[0]  # the controller reads the last `width` entries
        if stacks:
            # Flattened, the stack is oldest frame first: the newest frame is the last entries.
            width = spaces.flatdim(stacks[0].env.observation_space)
            if width * stacks[0].stack_size != space.shape[0] or width < 2 * N_STATE:
                raise ValueError(f"`env` must be the flattened stack of frames that start with [z, x_d] and nothing else, got {space}")
        self._frame = slice(space.shape[0] - width, None)
        if controller == "lqr_adaptive" and width != 2 * N_STATE + N_THETA:
            raise ValueError(f"`controller` 'lqr_adaptive' reads [x_hat, x_d, theta_hat] ({2 * N_STATE + N_THETA} entries); `env`'s observation has {width}")
        gym.utils.RecordConstructorArgs.__init__(self, controller=controller, scale=scale)
        gym.Wrapper.__init__(self, env)
        self.controller = make_controller(controller)
        self.scale = float(scale)
        self.action_space = spaces.Box(-1.0, 1.0, (N_INPUT,), dtype=np.float32)
        self._last_obs: np.ndarray | None = None
        self._episode_start = True

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        """Reset the env; the next step's base action reads its first observation.

        Parameters
        ----------
        seed : int, optional
            Passed to the env's reset.
        options : dict, optional
            Passed to the env's reset.
        """
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs, self._episode_start = np.asarray(obs), True
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        """Step with ``clip(base(last obs) + scale * action, -1, 1)``.

        Parameters
        ----------
        action : array (2,)
            The agent's residual in [-1, 1] (clipped).
        """
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        residual = np.clip(np.asarray(action, dtype=np.float64).reshape(N_INPUT), -1.0, 1.0)
        latest = self._last_obs[self._frame]
        base, _ = self.controller.predict(latest[None], episode_start=np.array([self._episode_start]))
        base = np.asarray(base[0], dtype=np.float64)
        applied = np.clip(base + self.scale * residual, -1.0, 1.0).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        self._last_obs, self._episode_start = np.asarray(obs), False
        info["base_action"] = base
        return obs, reward, terminated, truncated, info

