"""The native vector version of ``F16Lateral-v0``: ``num_envs`` aircraft stepped in one kernel.

``gym.make_vec("F16Lateral-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds it.
The physics is the single env's (:func:`f16_env.simulation.batch_step`); the state is batch-first
``(num_envs, 4)`` and never transposed. A step is one draw of the noise and two compiled passes
over the rows: the physics (on all of numba's threads from
:data:`f16_env.simulation.PARALLEL_MIN_ROWS` rows on, unless the serial step is measured faster,
as on cores busy with other processes: see :class:`f16_env.simulation.KernelChooser`; set
``NUMBA_NUM_THREADS=1`` where several processes share the cores anyway), then the bookkeeping
(:func:`f16_env.simulation.finish_step`: episode ends, autoresets, each row's reference
read from the tabulated references of :class:`f16_env.references.ReferenceBatch`, the
observations). No step loops over the rows in Python; only rows that end do (their references'
draws and tables, the SAME_STEP restarts' final observations).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from f16_env.config import draw_theta, make_config
from f16_env.env import MAX_EPISODE_STEPS, _RESET_OPTIONS, observation_bounds
from f16_env.model import N_INPUT, N_STATE, N_THETA
from f16_env.references import ReferenceBatch
from f16_env.simulation import KernelChooser, batch_step, check_actions, finish_step, observe_rows, start_rows, termination_texts

__all__ = ["F16LateralVectorEnv"]


class F16LateralVectorEnv(VectorEnv):
    """``num_envs`` independent F-16s; see :class:`f16_env.env.F16LateralEnv` for the model.

    Autoreset follows Gymnasium's modes (https://farama.org/Vector-Autoreset-Mode):

    - ``NEXT_STEP`` (the default): the step after a sub-environment ends resets it, ignores its
      action and returns its first observation, with reward 0 and both flags False.
    - ``SAME_STEP`` (what SB3 expects): a sub-environment that ends is reset within the same
      step. The step returns its first observation; the last observation of the episode is in
      ``info["final_obs"]`` (an object array, one (8,) float32 array per ended row, None for the
      others) and the last step's info in ``info["final_info"]`` (the info dict with every row's
      value, ``info["final_info"]["_key"]`` True for the ended rows). Masks
      ``info["_final_obs"]`` and ``info["_final_info"]`` mark the ended rows.

    Randomness comes from one ``np_random``: each step draws the sensor noise of every row,
    ``standard_normal((num_envs, 4))``, as the single env draws ``(1, 4)``. The rows reset in
    one step draw, in row order, their initial states (``uniform``, shape (k, 4)), then their
    first measurement noise (``standard_normal``, (k, 4)), then a ``random`` reference's levels.

    Every array in ``info`` is a fresh array each step.

    Parameters
    ----------
    num_envs : int
        Number of aircraft.
    max_episode_steps : int
        Truncation length (the vector env owns truncation; default 10000 = 100 s).
    autoreset_mode : AutoresetMode or str
        ``AutoresetMode.NEXT_STEP`` (default) or ``AutoresetMode.SAME_STEP``, or their values
        ``"NextStep"`` / ``"SameStep"``; ``metadata["autoreset_mode"]`` gives the instance's mode.
    render_mode : None
        Rendering is offered by the single env only.
    theta : array of shape (22,) or (num_envs, 22), optional
        Parameters, shared or one vector per aircraft (e.g. for model-mismatch studies). With
        ``theta_spread`` > 0 each row draws its aircraft around ``theta`` at each of its resets
        (``theta_rows`` holds them).
    **kwargs
        Every other argument of :class:`f16_env.env.F16LateralEnv`.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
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
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        theta_rows = None
        if theta is not None and np.ndim(theta) == 2:
            theta_rows = np.ascontiguousarray(theta, dtype=np.float64)
            if theta_rows.shape != (num_envs, N_THETA) or not np.all(np.isfinite(theta_rows)):
                raise ValueError(f"`theta` must have shape (22,) or ({num_envs}, 22) and be finite, got {theta_rows.shape}")
            theta = None
        self.config = make_config(theta=theta, **kwargs)
        if theta_rows is not None and self.config.theta_spread.any():
            raise ValueError("`theta_spread` draws every row's aircraft around one `theta` of shape (22,); got per-row `theta`")
        self.theta_rows = self.config.theta_rows if theta_rows is None else theta_rows
        if self.config.theta_spread.any():  # one aircraft per row, drawn at each of its resets
            self.theta_rows = np.repeat(self.config.theta_rows, num_envs, axis=0)
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = None
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        high = observation_bounds(self.config)
        self.single_observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (N_INPUT,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._references = ReferenceBatch(self.config.reference_factory, n, self.config.dt, self.config.envelope)
        self._x = np.zeros((n, N_STATE))
        self._z = np.zeros((n, N_STATE))
        self._u = np.zeros((n, N_INPUT))
        self._x_ref = np.zeros((n, N_STATE))
        self._status = np.zeros(n, dtype=np.int64)
        self._std_normal = np.zeros((n, N_STATE))  # the step's noise draws, drawn in place (the same numbers)
        self._steps = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._no_rows = np.zeros(n, dtype=bool)  # SAME_STEP: no row starts over before its step
        self._no_starts = np.zeros((0, N_STATE))
        self._draws_theta = bool(self.config.theta_spread.any())
        self._reason_texts = termination_texts(self.config.envelope)  # indexed by termination code
        self._start_low, self._start_width = -self.config.initial_state_range, 2.0 * self.config.initial_state_range
        self._kernel = KernelChooser()  # serial or parallel step, whichever is faster here

    @property
    def kernel_chooser(self) -> KernelChooser:
        """The :class:`~f16_env.simulation.KernelChooser` of this env's step (its ``picks`` count
        the steps each kernel ran: whether the parallel one pays on this machine)."""
        return self._kernel

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self.config.dt

    def _draw_starts(self, rows: np.ndarray, x0: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """What ``rows`` (sorted indices) need to start new episodes, drawn in row order: their
        initial states (``x0[rows]`` if given), their first measurement noise, then their
        references' and aircraft's draws (which these objects keep)."""
        if x0 is None:
            # uniform(-range, range, (k, 4)), the same numbers without its broadcasting overhead
            start = self._start_low + self._start_width * self.np_random.random((len(rows), N_STATE))
        else:
            start = np.ascontiguousarray(x0[rows], dtype=np.float64)
        std_normal = self.np_random.standard_normal((len(rows), N_STATE))
        self._references.reset_rows(rows, self.np_random)
        if self._draws_theta:
            self.theta_rows[rows] = draw_theta(self.config.theta, self.config.theta_spread, self.np_random, len(rows))
        return start, std_normal

    def _start_rows(self, rows: np.ndarray, x0: np.ndarray | None, obs: np.ndarray) -> None:
        """Start new episodes on ``rows``, in place: state, measurement, input, clock, reference
        (``self._x_ref``) and observation (``obs``)."""
        start, std_normal = self._draw_starts(rows, x0)
        start_rows(rows, start, chol=self.config.noise_chol, std_normal=std_normal, x=self._x, z=self._z, u=self._u, steps=self._steps)
        observe_rows(rows, self._steps, *self._references.tables(self._steps), self._z, self._x_ref, obs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset every aircraft; ``options={"x0": (4,) or (num_envs, 4)}`` sets initial states.

        Parameters
        ----------
        seed : int, optional
            Seed of the env's single generator.
        options : dict, optional
            ``{"x0": ...}``; any other key raises ``ValueError``.

        Returns
        -------
        obs : float32 array (num_envs, 8)
        info : dict
            See :class:`f16_env.env.F16LateralEnv` (every entry batched, with its ``_key`` mask).
        """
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
        self._fresh_arrays()  # the last step's info keeps its arrays
        obs = np.empty((self.num_envs, 2 * N_STATE), dtype=np.float32)
        self._x_ref = np.empty((self.num_envs, N_STATE))
        self._start_rows(np.arange(self.num_envs), x0, obs)
        self._autoreset[:] = False
        return obs, self._info()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every aircraft; see the class docstring for what happens to ended rows.

        Parameters
        ----------
        actions : array (num_envs, 2)
            Normalised actions in [-1, 1] (clipped); NaN or infinite entries raise ``ValueError``.

        Returns
        -------
        obs : float32 array (num_envs, 8)
        rewards : float64 array (num_envs,)
        terminated, truncated : bool arrays (num_envs,)
        info : dict
        """
        actions = check_actions(actions, self.num_envs) if self.num_envs > 1 else check_actions(np.reshape(actions, (-1,)), 1)
        start = time.perf_counter()
        parallel = self._kernel.choose(self.num_envs)
        cfg = self.config
        std_normal = self.np_random.standard_normal(out=self._std_normal)
        # NEXT_STEP: the rows that ended on the last step start over in this one (their simulated
        # step is discarded); they draw after the step's noise, as a reset would.
        restart = self._autoreset if self.autoreset_mode == AutoresetMode.NEXT_STEP else self._no_rows
        restart_rows = np.flatnonzero(restart)
        x0, start_noise = self._draw_starts(restart_rows, None) if restart_rows.size else (self._no_starts, self._no_starts)
        # The step writes into fresh arrays: the info hands them out as they are (no copies),
        # and nothing writes into them once they are handed out.
        n = self.num_envs
        x, u, z, reward = np.empty((n, N_STATE)), np.empty((n, N_INPUT)), np.empty((n, N_STATE)), np.empty(n)
        batch_step(
            self._x, self._u, self._z, actions, limits=cfg.action_limits, dt=cfg.dt, theta=self.theta_rows,
            g_sign=cfg.g_sign, chol=cfg.noise_chol, std_normal=std_normal, x_ref=self._x_ref, q_cost=cfg.state_cost,
            r_cost=cfg.action_cost, rate_cost=cfg.action_rate_cost, envelope=cfg.envelope, x_out=x, u_out=u, z_out=z,
            reward_out=reward, status_out=self._status, parallel=parallel,
        )  # fmt: skip
        self._x, self._u, self._z = x, u, z
        self._steps += 1
        self._steps[restart_rows] = 0
        terminated, truncated, ended = np.empty(n, dtype=bool), np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        codes = np.empty(n, dtype=np.int64)
        self._x_ref, obs = np.empty((n, N_STATE)), np.empty((n, 2 * N_STATE), dtype=np.float32)
        n_terminated, n_ended = finish_step(
            restart, x0, start_noise, cfg.noise_chol, self._steps, self.max_episode_steps, cfg.envelope, self._status,
            reward, terminated, truncated, ended, codes, *self._references.tables(self._steps), x, z, u, self._x_ref, obs,
        )  # fmt: skip
        codes = codes if n_terminated else None  # the info names a reason only where a row terminated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and n_ended:
            # The episodes of these rows end here: their last observation and info go into
            # info["final_obs"] / info["final_info"], and they start over within this step.
            final_obs, final_info = obs, self._info(codes)
            rows = np.flatnonzero(ended)
            self._fresh_arrays()  # final_info keeps the arrays of the episodes' last step
            self._x_ref, obs = self._x_ref.copy(), obs.copy()
            self._start_rows(rows, None, obs)
            info = self._info()
            info["final_obs"] = np.full(self.num_envs, None, dtype=object)
            for i in rows:
                info["final_obs"][i] = final_obs[i]
            for key in [k for k in final_info if not k.startswith("_")]:
                final_info["_" + key] = final_info["_" + key] & ended
            info["final_info"] = final_info
            info["_final_obs"] = ended
            info["_final_info"] = ended.copy()
        else:
            self._autoreset = ended
            info = self._info(codes)
        # The whole step is timed: threads spinning after the kernel slow the rest of it too.
        self._kernel.record(parallel, time.perf_counter() - start)
        return obs, reward, terminated, truncated, info

    def _fresh_arrays(self) -> None:
        """Give the state, measurement and input new arrays, before rows are written in place
        (a reset), so that an info already handed out keeps its values."""
        self._x, self._z, self._u = self._x.copy(), self._z.copy(), self._u.copy()

    def _info(self, codes: np.ndarray | None = None) -> dict[str, Any]:
        """The info of the rows as they are; ``codes``: the step's termination codes, where a row
        terminated (:func:`~f16_env.simulation.termination_codes`)."""
        # Not copies: each step (and reset) gives these attributes new arrays.
        info: dict[str, Any] = {
            "state": self._x,
            "measurement": self._z,
            "reference": self._x_ref,
            "applied_action": self._u,
            "time": self._steps * self.config.dt,
        }
        # Every row has these keys: their masks are the rows of one array (one allocation), each
        # its own writable memory, as Gymnasium's `_add_info` expects to find them.
        keys = list(info)
        masks = np.ones((len(keys), self.num_envs), dtype=bool)
        for key, mask in zip(keys, masks):
            info["_" + key] = mask
        if codes is not None:
            info["termination_reason"] = self._reason_texts[codes]  # "" where a row did not terminate
            info["_termination_reason"] = codes != 0
        return info


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """``mode`` as an :class:`AutoresetMode`; only ``NEXT_STEP`` and ``SAME_STEP`` are offered."""
    allowed = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
    try:
        value = AutoresetMode(mode)
    except ValueError:
        value = None
    if value not in allowed:
        raise ValueError(f"`autoreset_mode` must be one of {[m.value for m in allowed]} (or the AutoresetMode), got {mode!r}")
    return value
