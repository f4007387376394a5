"""The native vector version of ``F16Lateral-v0``: ``num_envs`` aircraft stepped in one kernel.

``gym.make_vec("F16Lateral-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds it.
The physics is the single env's (:func:`f16_env.simulation.batch_step`); the state is batch-first
``(num_envs, 4)`` and never transposed.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from f16_env.config import make_config
from f16_env.env import MAX_EPISODE_STEPS, _RESET_OPTIONS, observation_bounds
from f16_env.model import N_INPUT, N_STATE, N_THETA, STATE_NAMES
from f16_env.references import ReferenceTable
from f16_env.simulation import STATUS_OK, batch_step, check_actions, termination_reason

__all__ = ["F16LateralVectorEnv"]


class F16LateralVectorEnv(VectorEnv):
    """``num_envs`` independent F-16s; see :class:`f16_env.env.F16LateralEnv` for the model.

    Autoreset is ``NEXT_STEP`` (Gymnasium's default): the step after a sub-environment ends
    resets it, ignores its action and returns its first observation with reward 0.

    Parameters
    ----------
    num_envs : int
        Number of aircraft.
    max_episode_steps : int
        Truncation length (the vector env owns truncation; default 10000 = 100 s).
    render_mode : None
        Rendering is offered by the single env only.
    theta : array of shape (22,) or (num_envs, 22), optional
        Parameters, shared or one vector per aircraft (e.g. for model-mismatch studies).
    **kwargs
        Every other argument of :class:`f16_env.env.F16LateralEnv`.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        render_mode: str | None = None,
        theta: npt.ArrayLike | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"`num_envs` must be a positive integer, got {num_envs!r}")
        if not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1:
            raise ValueError(f"`max_episode_steps` must be a positive integer, got {max_episode_steps!r}")
        if render_mode is not None:
            raise ValueError(f"`render_mode` is not supported by the vector env (use the single env), got {render_mode!r}")
        theta_rows = None
        if theta is not None and np.ndim(theta) == 2:
            theta_rows = np.ascontiguousarray(theta, dtype=np.float64)
            if theta_rows.shape != (num_envs, N_THETA) or not np.all(np.isfinite(theta_rows)):
                raise ValueError(f"`theta` must have shape (22,) or ({num_envs}, 22) and be finite, got {theta_rows.shape}")
            theta = None
        self.config = make_config(theta=theta, **kwargs)
        self.theta_rows = self.config.theta_rows if theta_rows is None else theta_rows
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = None
        high = observation_bounds(self.config)
        self.single_observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (N_INPUT,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._tables = [ReferenceTable(self.config.reference_factory(), self.config.dt, self.config.envelope) for _ in range(n)]
        self._x = np.zeros((n, N_STATE))
        self._z = np.zeros((n, N_STATE))
        self._u = np.zeros((n, N_INPUT))
        self._x_ref = np.zeros((n, N_STATE))
        self._reward = np.zeros(n)
        self._status = np.zeros(n, dtype=np.int64)
        self._work = np.zeros((n, N_STATE))
        self._steps = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self.config.dt

    def _reset_rows(self, rows: np.ndarray, x0: np.ndarray | None) -> None:
        span = self.config.initial_state_range
        for i in rows:
            self._x[i] = self.np_random.uniform(-span, span) if x0 is None else x0[i]
            self._z[i] = self._x[i] + self.config.noise_chol @ self.np_random.standard_normal(N_STATE)
            self._u[i] = 0.0
            self._steps[i] = 0
            self._tables[i].reset(self.np_random)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset every aircraft; ``options={"x0": (4,) or (num_envs, 4)}`` sets initial states."""
        if isinstance(seed, (list, tuple)):
            raise ValueError("`seed` must be an int or None: the vector env has one generator for all aircraft")
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - _RESET_OPTIONS
        if unknown:
            raise ValueError(f"unknown `options` keys {sorted(unknown)}; allowed: {sorted(_RESET_OPTIONS)}")
        x0 = None
        if "x0" in options:
            x0 = np.broadcast_to(np.asarray(options["x0"], dtype=float), (self.num_envs, N_STATE)) if np.ndim(options["x0"]) == 1 else np.asarray(options["x0"], dtype=float)
            if x0.shape != (self.num_envs, N_STATE) or not np.all(np.isfinite(x0)):
                raise ValueError(f"`options['x0']` must be finite with shape (4,) or ({self.num_envs}, 4), got {np.shape(options['x0'])}")
        self._reset_rows(np.arange(self.num_envs), x0)
        self._autoreset[:] = False
        self._refresh_reference()
        return self._observation(), self._info(np.zeros(self.num_envs, dtype=bool))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every aircraft; sub-environments that ended on the last step are reset instead."""
        actions = check_actions(actions, self.num_envs) if self.num_envs > 1 else check_actions(np.reshape(actions, (-1,)), 1)
        cfg = self.config
        was_done = self._autoreset.copy()
        batch_step(
            self._x, actions, limits=cfg.action_limits, dt=cfg.dt, theta=self.theta_rows, g_sign=cfg.g_sign,
            chol=cfg.noise_chol, std_normal=self.np_random.standard_normal((self.num_envs, N_STATE)),
            x_ref=self._x_ref, q_cost=cfg.state_cost, r_cost=cfg.action_cost, envelope=cfg.envelope,
            u_out=self._u, z_out=self._z, reward_out=self._reward, status_out=self._status, work=self._work,
        )  # fmt: skip
        self._steps += 1
        terminated = self._status != STATUS_OK
        truncated = (self._steps >= self.max_episode_steps) & ~terminated
        reasons = {
            i: termination_reason(int(self._status[i]), self._x[i], cfg.envelope, STATE_NAMES)
            for i in np.flatnonzero(terminated & ~was_done)
        }
        if was_done.any():
            # NEXT_STEP autoreset: these rows start over; their simulated step is discarded.
            self._reset_rows(np.flatnonzero(was_done), None)
            self._reward[was_done] = 0.0
            terminated[was_done] = False
            truncated[was_done] = False
        self._autoreset = terminated | truncated
        self._refresh_reference()
        info = self._info(terminated)
        if reasons:
            info["termination_reason"] = np.array([reasons.get(i, "") for i in range(self.num_envs)], dtype=object)
            info["_termination_reason"] = np.isin(np.arange(self.num_envs), list(reasons))
        return self._observation(), self._reward.copy(), terminated, truncated, info

    def _refresh_reference(self) -> None:
        for i, table in enumerate(self._tables):
            self._x_ref[i] = table.at(int(self._steps[i]))

    def _observation(self) -> np.ndarray:
        obs = np.empty((self.num_envs, 2 * N_STATE), dtype=np.float32)
        obs[:, :N_STATE] = self._z
        obs[:, N_STATE:] = self._x_ref
        return obs

    def _info(self, _terminated: np.ndarray) -> dict[str, Any]:
        mask = np.ones(self.num_envs, dtype=bool)
        info: dict[str, Any] = {
            "state": self._x.copy(),
            "measurement": self._z.copy(),
            "reference": self._x_ref.copy(),
            "applied_action": self._u.copy(),
            "time": self._steps * self.config.dt,
        }
        for key in list(info):
            info["_" + key] = mask
        return info
