"""Base class of the vector estimator wrappers: the single wrappers' contract, batched.

Every vector estimator wrapper (:class:`estimators.CLOEVectorWrapper`, the Kalman baselines,
the low-pass filter, the raw and oracle sources) wraps the native vector env
(``gym.make_vec("F16Lateral-v0", num_envs=N, vectorization_mode="vector_entry_point")``) and
hands the agent row ``i``'s estimate where row ``i`` of the env's observation had its
measurement:

- observation ``"dict"``: ``{"x_hat": (N, 4), "reference": (N, 4)}`` plus ``"theta_hat": (N, p)``;
  ``"flat"``: one float32 ``(N, 8 + p)`` array ``[x_hat, reference, theta_hat]``.
  ``single_observation_space`` is the single wrapper's space, ``observation_space`` its batch;
- ``infos["x_hat"]`` (N, 4) (and ``"theta_hat"`` (N, p), plus each estimator's own entries),
  each with its ``"_key"`` mask, from ``reset`` as well as ``step``.

Autoreset follows the env's ``metadata["autoreset_mode"]``:

- ``NEXT_STEP``: the step after row ``i`` ended returns its new episode's first observation
  and ignores its action. The estimator does **not** absorb that dummy transition: row ``i``'s
  filter restarts from the new first measurement, exactly as the single wrapper's ``reset()``.
- ``SAME_STEP``: a row that ends absorbs its last (real) step from ``infos["final_info"]``,
  whose estimate becomes ``infos["final_obs"][i]`` (and the estimator entries of
  ``infos["final_info"]``, masked to the ended rows), then restarts from the new first
  measurement within the same step.

Each row is one aircraft that keeps what it learned across its episodes: a row's restart clears
its filter (and its excitation's random part is drawn anew, from the env's ``np_random``, in row
order) but keeps ``theta_hat``, as the single wrapper's ``reset()``. ``reset(seed=...)`` or
``reset(options={"reset_estimator": True})`` restarts every row's parameters too.

What differs from a single wrapper: a non-finite estimate cannot end one row's episode (a vector
wrapper cannot make the vector env reset a row), so the row keeps its last finite estimate in
the observation and ``infos["estimator_diverged"]`` marks it; each estimator says how it
recovers.
"""

from __future__ import annotations

from typing import Any, Final


import gymnasium as gym
import numba
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from estimators.wrapper_base import OBSERVATION_MODES, _pack_observation, estimator_observation_space, split_reset_options

__all__ = ["EstimatorVectorWrapper", "AUTORESET_MODES", "vector_env_config"]

Array = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]

AUTORESET_MODES: Final = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
_N_STATE: Final = 4


def vector_env_config(envs: VectorEnv) -> Any:
    """The :class:`f16_env.config.EnvConfig` of the native vector env under ``envs``.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        The native vector env, possibly wrapped.

    Returns
    -------
    EnvConfig

    Raises
    ------
    TypeError
        If ``envs`` is not a Gymnasium ``VectorEnv``.
    ValueError
        If the base env has no ``config`` (it is not the native F16Lateral-v0 vector env).
    """
    if not isinstance(envs, VectorEnv):
        raise TypeError(f"`envs` must be a gymnasium.vector.VectorEnv (the native F16Lateral-v0 vector env), got {type(envs).__name__}")
    config = getattr(envs.unwrapped, "config", None)
    for attribute in ("dt", "noise_cov", "g_sign", "action_limits"):
        if not hasattr(config, attribute):
            raise ValueError(f"`envs` must be the native F16Lateral-v0 vector env (its config has no `{attribute}`), got {envs.unwrapped}")
    return config


class EstimatorVectorWrapper(VectorWrapper, gym.utils.RecordConstructorArgs):
    """Replace the measurements in a vector env's observation by per-row estimates.

    Subclasses implement :meth:`_reset_rows`, :meth:`_update_rows` and :meth:`_outputs`; they may
    override :meth:`_env_actions` (e.g. to add an excitation), :meth:`_estimator_info` and
    :meth:`_observe` (to fuse the observation with the estimator's own outputs).

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        The native ``F16Lateral-v0`` vector env (possibly wrapped); its ``infos`` carry batched
        ``"state"``, ``"measurement"``, ``"reference"``, ``"applied_action"`` and ``"time"``, and
        its ``metadata["autoreset_mode"]`` is ``NEXT_STEP`` or ``SAME_STEP``.
    observation : {"dict", "flat"}
        Dict observation (``MultiInputPolicy``) or one flat Box (``MlpPolicy``).
    n_params : int
        Length of ``theta_hat`` (0: the estimator identifies no parameters).
    theta_bound : float or array of shape (n_params,)
        Bound of the ``theta_hat`` box in the observation space.
    **record_kwargs
        The subclass's own constructor arguments, recorded for Gymnasium's ``RecordConstructorArgs``.

    Raises
    ------
    TypeError
        If ``envs`` is not a Gymnasium ``VectorEnv``.
    ValueError
        On an unknown ``observation``, an env whose single observation is not an (8,) Box, or an
        autoreset mode other than ``NEXT_STEP`` / ``SAME_STEP``.
    """

    def __init__(
        self,
        envs: VectorEnv,
        *,
        observation: str = "dict",
        n_params: int = 0,
        theta_bound: float | npt.ArrayLike = 1e3,
        **record_kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, observation=observation, **record_kwargs)
        if not isinstance(envs, VectorEnv):
            raise TypeError(f"`envs` must be a gymnasium.vector.VectorEnv (the native F16Lateral-v0 vector env), got {type(envs).__name__}")
        if observation not in OBSERVATION_MODES:
            raise ValueError(f"`observation` must be one of {list(OBSERVATION_MODES)}, got {observation!r}")
        inner = envs.single_observation_space
        if not isinstance(inner, spaces.Box) or inner.shape != (2 * _N_STATE,):
            raise ValueError(f"`envs` must be an F16Lateral-v0 vector env with an (8,) Box single observation, got {inner}")
        mode = envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode not in AUTORESET_MODES:
            raise ValueError(f"`envs.metadata['autoreset_mode']` must be one of {[m.value for m in AUTORESET_MODES]}, got {mode!r}")
        VectorWrapper.__init__(self, envs)
        self.observation_mode: Final = observation
        self.n_params: Final = int(n_params)
        self.autoreset_mode: Final = AutoresetMode(mode)
        self.training = True
        n = self.num_envs
        self.single_observation_space, self._high = estimator_observation_space(
            inner, n_params=self.n_params, theta_bound=theta_bound, observation=observation
        )
        self.observation_space = batch_space(self.single_observation_space, n)
        self._n_obs: Final = self._high.size
        self._all = np.ones(n, dtype=bool)
        self._autoreset = np.zeros(n, dtype=bool)  # NEXT_STEP: rows whose last step ended
        self._last_finite = np.zeros((n, _N_STATE + self.n_params))  # the rows' last finite [x_hat, theta_hat]
        self._status = np.zeros(n, dtype=np.int64)  # the rows' packing status (0: finite estimate)
        self._obs = np.zeros((n, self._n_obs), dtype=np.float32)

    # -- hooks for subclasses ------------------------------------------------------------------
    def _reset_rows(self, info: dict, rows: Mask, *, reset_parameters: bool) -> None:
        """Start the episodes of ``rows`` from the env's (batched) ``info``."""
        raise NotImplementedError

    def _update_rows(self, info: dict, skip: Mask | None) -> None:
        """Absorb one env step in every row but ``skip`` (whose estimator state stays as it was)."""
        raise NotImplementedError

    def _update_and_observe(self, info: dict, skip: Mask | None, obs: np.ndarray) -> None:
        """:meth:`_update_rows`, then every row's observation (:meth:`_observe`); a subclass may
        do both in one pass over its rows."""
        self._update_rows(info, skip)
        self._observe(info, self._all, obs)

    def _outputs(self) -> tuple[Array, Array]:
        """``x_hat`` (N, 4) and ``theta_hat`` (N, p) (p may be 0)."""
        raise NotImplementedError

    def _env_actions(self, actions: Any) -> Any:
        """The actions passed on to the env (identity by default)."""
        return actions

    def _estimator_info(self) -> dict[str, np.ndarray]:
        """Extra ``infos`` entries: fresh (N, ...) arrays of every row's current values."""
        return {}

    # -- Gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        """Reset every sub-environment and every row's estimator.

        Parameters
        ----------
        seed : int, optional
            Seed of the env's generator; a seeded reset restarts every row's parameters too.
        options : dict, optional
            ``{"reset_estimator": True}`` restarts the parameters; ``{"estimator_state": path}``
            loads a file of :meth:`save` after the reset (a subclass with ``load``); other keys
            go to the env.

        Returns
        -------
        observations, infos

        Raises
        ------
        ValueError
            If ``options["estimator_state"]`` is given to a wrapper without a ``load`` method.
        """
        options, reset_parameters, state_path = split_reset_options(self, seed, options)
        _, info = self.env.reset(seed=seed, options=options)
        self._reset_rows(info, self._all, reset_parameters=reset_parameters)
        if state_path is not None:
            self.load(state_path)
        self._autoreset[:] = False
        self._observe(info, self._all, self._obs)
        self._publish(info, self._all)
        return self._split(self._obs.copy()), info

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step the env and every row's estimator (see the module docstring for autoreset).

        Parameters
        ----------
        actions : array (N, 2)
            Normalised actions.

        Returns
        -------
        observations, rewards, terminations, truncations, infos
        """
        _, rewards, terminated, truncated, info = self.env.step(self._env_actions(actions))
        obs = self._obs
        if self.autoreset_mode == AutoresetMode.SAME_STEP and "final_info" in info:
            ended = np.asarray(info["_final_obs"], dtype=bool)
            final = info["final_info"]
            self._update_and_observe(final, None, obs)  # the ended rows' last step is a real transition
            self._publish(final, ended)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                final_obs[i] = self._split(obs[i].copy())
            info["final_obs"] = final_obs
            self._reset_rows(info, ended, reset_parameters=False)
            self._observe(info, ended, obs)  # the new episodes' first observation
        elif self.autoreset_mode == AutoresetMode.NEXT_STEP and self._autoreset.any():
            restart = self._autoreset  # their transition is the dummy autoreset step: restart, no update
            self._update_and_observe(info, restart, obs)
            self._reset_rows(info, restart, reset_parameters=False)
            self._observe(info, restart, obs)  # their new episodes' first observation
        else:
            self._update_and_observe(info, None, obs)
        self._publish(info, self._all)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        return self._split(obs.copy()), rewards, terminated, truncated, info

    # -- observation and infos -----------------------------------------------------------------
    def _observe(self, info: dict, rows: Mask, obs: np.ndarray) -> None:
        """Write ``obs[rows]`` and the rows' outputs (``_last_finite``, ``_status``).

        The observation is clipped to the box; a non-finite part of an estimate is replaced by
        the row's last finite one, and ``_status[i]`` says which (0: none, 1: ``x_hat``,
        2: ``theta_hat``).
        """
        x_hat, theta_hat = self._outputs()
        reference = np.ascontiguousarray(info["reference"], dtype=np.float64)
        _pack_rows(np.ascontiguousarray(x_hat, dtype=np.float64), reference, np.ascontiguousarray(theta_hat, dtype=np.float64),
                   self._high, rows, self._last_finite, self._status, obs)  # fmt: skip

    def _publish(self, info: dict, mask: Mask) -> None:
        """Put ``x_hat``, ``theta_hat`` and the estimator's entries into ``info``, each with its mask."""
        entries: dict[str, np.ndarray] = {"x_hat": self._last_finite[:, :_N_STATE].copy()}
        if self.n_params:
            entries["theta_hat"] = self._last_finite[:, _N_STATE:].copy()
        entries.update(self._estimator_info())
        diverged = self._status != 0
        if diverged.any():
            entries["estimator_diverged"] = diverged
        for key, value in entries.items():
            info[key] = value
            info["_" + key] = mask.copy()

    def _split(self, obs: np.ndarray) -> Any:
        """The flat float32 observation (N, n_obs) or (n_obs,), or its dict of views."""
        if self.observation_mode == "flat":
            return obs
        out = {"x_hat": obs[..., :_N_STATE], "reference": obs[..., _N_STATE : 2 * _N_STATE]}
        if self.n_params:
            out["theta_hat"] = obs[..., 2 * _N_STATE :]
        return out


@numba.njit(cache=True)
def _pack_rows(x_hat, reference, theta_hat, high, rows, last_finite, status, obs):
    """Row by row, :func:`estimators.wrapper_base._pack_observation` with the single wrapper's guard.

    A non-finite part of row ``i``'s estimate is replaced by ``last_finite[i]`` (which then
    holds the row's current finite ``[x_hat, theta_hat]``); ``status[i]`` gets the packing status.
    """
    n, p = x_hat.shape[0], theta_hat.shape[1]
    for i in range(n):
        if not rows[i]:
            continue
        s = _pack_observation(x_hat[i], reference[i], theta_hat[i], high, obs[i])
        status[i] = s
        bad_x = bad_theta = False
        for j in range(4):
            if not np.isfinite(x_hat[i, j]):
                bad_x = True
        for k in range(p):
            if not np.isfinite(theta_hat[i, k]):
                bad_theta = True
        for j in range(4):
            if not bad_x:
                last_finite[i, j] = x_hat[i, j]
        for k in range(p):
            if not bad_theta:
                last_finite[i, 4 + k] = theta_hat[i, k]
        if s:
            _pack_observation(last_finite[i, :4], reference[i], last_finite[i, 4:], high, obs[i])
