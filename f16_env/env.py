"""``F16Lateral-v0``: the F-16 lateral/directional dynamics with noisy state sensors."""

from __future__ import annotations

import copy
from typing import Any, Final

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from f16_env.config import EnvConfig, draw_theta, make_config
from f16_env.model import N_INPUT, N_STATE, STATE_NAMES
from f16_env.references import ReferenceTable
from f16_env.simulation import STATUS_OK, batch_step, check_actions, termination_reason

__all__ = ["F16LateralEnv", "observation_bounds", "MAX_EPISODE_STEPS"]

MAX_EPISODE_STEPS: Final = 10_000  # 100 s at the default dt = 0.01 s
_RESET_OPTIONS: Final = frozenset({"x0"})


def observation_bounds(config: EnvConfig) -> np.ndarray:
    """Upper bound of the observation box, shape (8,): ``[z bounds, reference bounds]``.

    Parameters
    ----------
    config : EnvConfig
        The env's validated configuration.

    The measured state can exceed the envelope by one step's motion plus the noise; the bound is
    twice the envelope plus 50 noise standard deviations, which Gaussian noise does not reach.
    """
    sigma = np.sqrt(np.diag(config.noise_cov))
    high = np.concatenate([2.0 * config.envelope + 50.0 * sigma, config.envelope])
    return np.minimum(high, np.finfo(np.float32).max).astype(np.float32)


class F16LateralEnv(gym.Env[np.ndarray, np.ndarray]):
    """
    ## Description

    The lateral/directional dynamics of an F-16 at sea level, 502 ft/s, alpha = 2.11 deg, as in
    Perrusquia & Guo (2023), §VI: ``dx/dt = A x + B u + f(x) + s_g g(x) u`` with the sideslip,
    roll angle and stability-axis roll and yaw rates as state. The agent sees the state only
    through noisy sensors ``z = x + omega``, ``omega ~ N(0, R)`` (one draw per step), and is asked
    to track a roll reference (by default the seed's square wave). ``s_g = -1`` by default: read
    literally (``g_sign=+1``) the seed's own LQR does not stabilise the aircraft (see README).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``, scaled by ``action_limits`` to deflections in degrees and
    clipped to the box. NaN/inf or wrongly shaped actions raise ``ValueError``.

    | Num | Action  | Min | Max | Unit (after scaling)         |
    |-----|---------|-----|-----|------------------------------|
    | 0   | aileron | -1  | 1   | deg, +-21.5 by default       |
    | 1   | rudder  | -1  | 1   | deg, +-30.0 by default       |

    ## Observation Space

    ``Box(-high, high, (8,), float32)``: the measured state followed by the reference it must
    track. ``high`` is twice the envelope plus 50 noise standard deviations for the
    measurements, and the envelope for the reference (see :func:`observation_bounds`).

    | Num | Observation           | Unit  |
    |-----|-----------------------|-------|
    | 0   | measured sideslip     | rad   |
    | 1   | measured roll angle   | rad   |
    | 2   | measured roll rate    | rad/s |
    | 3   | measured yaw rate     | rad/s |
    | 4-7 | reference x_d (same order and units) | |

    ## Rewards

    ``r_k = exp(-c_k)``, ``c_k = sum_i Q_i (x_i - x_d,i)^2 + sum_j R_j a_j^2 + sum_j W_j (a_j -
    a_j,prev)^2``: the quadratic tracking cost of the true pre-step state against the reference at
    the same time, plus the cost of the clipped normalised action (Gymnasium's classic-control
    order), with ``Q = state_cost = (1, 1, 0.1, 0.1)`` per rad^2 (rad/s)^2 and ``R = action_cost
    = 0.01``, plus (off by default, ``W = action_rate_cost = 0``) the cost of its change since the
    previous step's clipped action (0 after a reset): a reward that charges surface motion, which
    the action's size alone does not (BENCHMARKS.md §8d).
    ``0 < r_k <= 1``: 1 for perfect tracking at zero deflection, and every step flown inside the
    envelope earns a positive reward, so ending the episode by leaving the envelope never pays
    (a negative per-step reward would make crashing at once the best policy). Lower cost still
    means higher return; an episode's return is at most its number of steps.

    ## Starting State

    Each entry uniform in ``[-initial_state_range, initial_state_range]`` (0.05 rad, rad/s), or
    exactly ``options={"x0": [beta, phi, p_s, r_s]}`` passed to ``reset``. Time starts at 0.

    ## Episode End

    1. Termination: the true state leaves the safe envelope ``|x_i| > envelope_i``
       (1 rad, 3 rad, 10 rad/s, 10 rad/s) or the integration diverges; ``info["termination_reason"]``
       says which.
    2. Truncation: after ``max_episode_steps`` = 10000 steps (100 s), by Gymnasium's ``TimeLimit``.

    ## Info

    From ``reset`` and ``step``: ``"state"`` (true x, float64), ``"measurement"`` (z, float64),
    ``"reference"`` (x_d), ``"applied_action"`` (deg, after clipping; zeros at reset), ``"time"`` (s).

    ## Arguments

    | Argument | Default | Meaning |
    |---|---|---|
    | `dt` | 0.01 | control step, s (RK4 with the input held over the step) |
    | `noise_cov` | 0.1 | R: scalar (c I), 4-vector (diagonal) or 4x4 PSD matrix; 0 = no noise |
    | `reference` | "square" | a name of :mod:`f16_env.references` or a callable ``t -> x_d`` |
    | `reference_kwargs` | None | parameters of the named reference |
    | `action_limits` | (21.5, 30.0) | deg of aileron and rudder at a unit action |
    | `g_sign` | -1.0 | sign of g(x) u; +1 is the seed read literally (unstable with its K) |
    | `theta` | None | the aircraft's 22 parameters (Table II order); None = ``THETA_TRUE`` |
    | `theta_spread` | 0 | domain randomisation: each reset flies ``theta_i (1 + s_i u_i)``, ``u_i ~ U(-1, 1)``, ``s`` scalar or 22-vector in [0, 1); the episode's aircraft is ``env.unwrapped.theta`` |
    | `initial_state_range` | 0.05 | half-width of the uniform initial state |
    | `envelope` | (1, 3, 10, 10) | safe envelope of the true state |
    | `state_cost`, `action_cost` | (1, 1, 0.1, 0.1), 0.01 | reward weights |
    | `action_rate_cost` | 0 | reward weight of the action's change per step (scalar or per surface) |
    | `render_mode` | None | "rgb_array" or "human" |

    ## Version History

    * v0: initial version. Reward changed from ``-c_k`` to ``exp(-c_k)`` (same id): with a
      negative reward, agents learned to leave the envelope at once, since termination ends the
      penalties. Added ``action_rate_cost`` (default 0: the same rewards). Added
      ``theta_spread`` (default 0: the same aircraft and numbers).
      ``info["termination_reason"]`` names the states outside the envelope and their bounds
      ("left the safe envelope: |beta| > 1 rad"), no longer their values ("|beta| = 1.02 > 1");
      the numbers are the same.

    Parameters
    ----------
    render_mode : {None, "rgb_array", "human"}
        Rendering mode.
    **kwargs
        The arguments of the table above (validated by :func:`f16_env.config.make_config`).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, *, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"`render_mode` must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.config: Final = make_config(**kwargs)
        self.render_mode = render_mode
        high = observation_bounds(self.config)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (N_INPUT,), dtype=np.float32)
        self._reference_table = ReferenceTable(self.config.reference_factory(), self.config.dt, self.config.envelope)
        # Batch-of-one buffers reused by every step.
        self._x = np.zeros((1, N_STATE))
        self._z = np.zeros((1, N_STATE))
        self._u = np.zeros((1, N_INPUT))
        self._reward = np.zeros(1)
        self._status = np.zeros(1, dtype=np.int64)
        self._step_index = 0
        self._renderer = None
        self._kernels_loaded = False  # see _load_step_kernels
        self._theta_rows = self.config.theta_rows  # this episode's aircraft, (1, 22)

    # -- read-only views of the configuration ------------------------------------------------
    @property
    def dt(self) -> float:
        """Control step, s."""
        return self.config.dt

    @property
    def noise_cov(self) -> np.ndarray:
        """Sensor-noise covariance R, (4, 4)."""
        return self.config.noise_cov.copy()

    @property
    def action_limits(self) -> np.ndarray:
        """Deflection of a unit action, deg (aileron, rudder)."""
        return self.config.action_limits.copy()

    @property
    def g_sign(self) -> float:
        """Sign of g(x) u in the dynamics."""
        return self.config.g_sign

    @property
    def theta(self) -> np.ndarray:
        """The aircraft's 22 parameters, Table II order: this episode's (drawn at each reset
        where ``theta_spread`` > 0), ``config.theta`` otherwise."""
        return self._theta_rows[0].copy()

    @property
    def reference(self):
        """The reference object, ``reference(t) -> (..., 4)``."""
        return self._reference_table.reference

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._step_index * self.config.dt

    def action_to_physical(self, action: np.ndarray) -> np.ndarray:
        """Normalised action -> deflection in deg, clipped to the box."""
        return np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * self.config.action_limits

    def physical_to_action(self, u_deg: np.ndarray) -> np.ndarray:
        """Deflection in deg -> normalised action (not clipped)."""
        return np.asarray(u_deg, dtype=float) / self.config.action_limits

    def tabulate_reference(self, steps: int) -> None:
        """Tabulate the episode's reference for its first ``steps`` steps now, after :meth:`reset`.

        The reference is tabulated 1000 steps at a time as the episode reaches them, each table
        costing 0.1-0.35 ms in one step; a wrapper with a per-step budget (``CLOEWrapper``'s
        online fit, issue #11) calls this at reset instead. The values are the same.

        Parameters
        ----------
        steps : int
            Steps to tabulate from t = 0 (an episode's length).
        """
        self._reference_table.prefill(steps)

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode; ``options={"x0": 4-vector}`` sets the initial state exactly."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - _RESET_OPTIONS
        if unknown:
            raise ValueError(f"unknown `options` keys {sorted(unknown)}; allowed: {sorted(_RESET_OPTIONS)}")
        if "x0" in options:
            x0 = np.asarray(options["x0"], dtype=float)
            if x0.shape != (N_STATE,) or not np.all(np.isfinite(x0)):
                raise ValueError(f"`options['x0']` must be a finite 4-vector, got {options['x0']!r}")
        else:
            span = self.config.initial_state_range
            x0 = self.np_random.uniform(-span, span)
        self._x[0] = x0
        self._z[0] = x0 + self.config.noise_chol @ self.np_random.standard_normal(N_STATE)
        self._u[:] = 0.0
        self._step_index = 0
        self._reference_table.reset(self.np_random)
        if self.config.theta_spread.any():  # drawn last: x0, z0 and the reference as without it
            self._theta_rows = draw_theta(self.config.theta, self.config.theta_spread, self.np_random)
        if self._renderer is not None:
            self._renderer.clear()
        if not self._kernels_loaded:
            self._load_step_kernels()
        self._record()
        return self._observation(), self._info()

    def _load_step_kernels(self) -> None:
        """Step a throwaway copy once, in the first reset: numba loads (or compiles) the step's
        machine code on its first call, 10-25 ms from the cache, which would otherwise land on the
        first ``step`` (issue #11: no step over 1 ms). The env itself, its random stream included,
        is untouched."""
        self._kernels_loaded = True
        clone = copy.deepcopy(self)
        clone.render_mode = None
        clone.step(np.zeros(N_INPUT))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` over one step of ``dt`` and return the noisy measurement."""
        actions = check_actions(action, 1)
        cfg = self.config
        batch_step(
            self._x, self._u, self._z, actions, limits=cfg.action_limits, dt=cfg.dt, theta=self._theta_rows, g_sign=cfg.g_sign,
            chol=cfg.noise_chol, std_normal=self.np_random.standard_normal((1, N_STATE)),
            x_ref=self._reference_table.at(self._step_index)[None], q_cost=cfg.state_cost, r_cost=cfg.action_cost,
            rate_cost=cfg.action_rate_cost, envelope=cfg.envelope, x_out=self._x, u_out=self._u, z_out=self._z,
            reward_out=self._reward, status_out=self._status,
        )  # in place  # fmt: skip
        self._step_index += 1
        info = self._info()
        terminated = bool(self._status[0] != STATUS_OK)
        if terminated:
            info["termination_reason"] = termination_reason(int(self._status[0]), self._x[0], cfg.envelope, STATE_NAMES)
        self._record()
        # Truncation is owned by the TimeLimit wrapper (max_episode_steps at registration).
        return self._observation(), float(self._reward[0]), terminated, False, info

    def _observation(self) -> np.ndarray:
        obs = np.empty(2 * N_STATE, dtype=np.float32)
        obs[:N_STATE] = self._z[0]
        obs[N_STATE:] = self._reference_table.at(self._step_index)
        return obs

    def _info(self) -> dict[str, Any]:
        return {
            "state": self._x[0].copy(),
            "measurement": self._z[0].copy(),
            "reference": self._reference_table.at(self._step_index).copy(),
            "applied_action": self._u[0].copy(),
            "time": self._step_index * self.config.dt,
        }

    # -- rendering ---------------------------------------------------------------------------
    def _record(self) -> None:
        if self.render_mode is None:
            return
        if self._renderer is None:
            from f16_env.rendering import Renderer

            self._renderer = Renderer(self.render_mode, self.metadata["render_fps"])
        self._renderer.record(self.time, self._x[0], self._z[0], self._reference_table.at(self._step_index))
        if self.render_mode == "human":
            self._renderer.draw()

    def render(self) -> np.ndarray | None:
        """Roll attitude and time traces of the true, measured and reference states."""
        if self.render_mode is None:
            gym.logger.warn("Calling render() without a render_mode; pass render_mode='rgb_array' to gym.make.")
            return None
        if self._renderer is None:
            raise RuntimeError("call reset() before render()")
        return self._renderer.draw()

    def close(self) -> None:
        """Close the rendering window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
