"""``SB3VecEnv``: a Gymnasium vector env (the native F16Lateral-v0 one, or a vector estimator
wrapper over it) as a stable-baselines3 ``VecEnv``.

SB3 steps its envs through its own 4-tuple API: a sub-environment that ends is reset within the
same step, the returned observation is the new episode's first, and the last one is in
``infos[i]["terminal_observation"]``, with ``infos[i]["TimeLimit.truncated"]`` set when the
episode was cut by the time limit rather than terminated. That is Gymnasium's ``SAME_STEP``
autoreset, so the adapter needs the vector env built with ``autoreset_mode="SameStep"``: a
``NEXT_STEP`` env returns a row's reset observation one step late, on a dummy step whose action
it ignores, and SB3 would store that dummy transition (with no way to skip one row of a step).

The per-env ``infos`` SB3 wants are a list of ``num_envs`` dicts, built each step; at N = 1024
copying every batched entry into them costs more than a vector CLOE step, so only the keys SB3
reads are filled (``terminal_observation`` and ``TimeLimit.truncated`` of the ended rows; SB3's
``VecMonitor`` adds ``episode``). ``info_keys`` copies chosen entries (e.g. ``"x_hat"``) too.

Examples
--------
>>> import gymnasium as gym, f16_env
>>> from estimators import CLOEVectorWrapper
>>> envs = gym.make_vec("F16Lateral-v0", num_envs=4, vectorization_mode="vector_entry_point", autoreset_mode="SameStep")
>>> venv = SB3VecEnv(CLOEVectorWrapper(envs, observation="flat"))
>>> venv.reset().shape
(4, 30)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

try:
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as err:  # pragma: no cover - depends on the install
    raise ImportError('agents.sb3_vec_env needs the `rl` extra: pip install -e ".[rl]"') from err

__all__ = ["SB3VecEnv"]


class SB3VecEnv(VecEnv):
    """A Gymnasium ``SAME_STEP`` vector env as an SB3 ``VecEnv`` (reset in the same step, no junk transition).

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        A vector env with ``metadata["autoreset_mode"] == AutoresetMode.SAME_STEP``: the native
        env (``gym.make_vec("F16Lateral-v0", ..., vectorization_mode="vector_entry_point",
        autoreset_mode="SameStep")``) or a vector estimator wrapper over it. Dict observations
        reach SB3 as a dict of (N, ...) arrays (``MultiInputPolicy``).
    info_keys : iterable of str
        Batched ``infos`` entries also copied into every env's info dict each step (row ``i``'s
        value), e.g. ``("x_hat", "theta_hat")``; default none (the cheap path).

    Raises
    ------
    TypeError
        If ``envs`` is not a Gymnasium ``VectorEnv``.
    ValueError
        If its autoreset mode is not ``SAME_STEP`` (the message says how to build it).

    Notes
    -----
    One generator serves every row of the native env, so ``seed(s)`` seeds the next ``reset``
    with ``s`` (SB3's ``s + i`` for env ``i`` has no per-row meaning here). ``get_attr``,
    ``set_attr`` and ``env_method`` act on the vector env as a whole: every index gets the one
    value, and a strict subset of indices raises.
    """

    def __init__(self, envs: VectorEnv, *, info_keys: Iterable[str] = ()) -> None:
        if not isinstance(envs, VectorEnv):
            raise TypeError(f"`envs` must be a gymnasium.vector.VectorEnv, got {type(envs).__name__}")
        mode = envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"`envs` must autoreset in the same step for SB3, got autoreset_mode {getattr(mode, 'value', mode)!r}: build it "
                "with gym.make_vec(..., autoreset_mode='SameStep') (a NextStep env returns the reset observation one "
                "step late, on a dummy transition SB3 would learn from)"
            )
        self.envs = envs
        self.info_keys = tuple(info_keys)
        self._actions: np.ndarray | None = None
        super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)

    # -- the VecEnv step API -------------------------------------------------------------------
    def reset(self) -> Any:
        """Reset every sub-environment (with the seed and options of ``seed()`` / ``set_options()``, if any).

        Returns
        -------
        array (N, ...) or dict of such arrays
            The first observations.
        """
        seed = self._seeds[0]
        options = self._options[0] or None
        obs, info = self.envs.reset(seed=seed, options=options)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = self._per_env_infos(info)
        return self._batched(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Remember the actions of the next :meth:`step_wait`.

        Parameters
        ----------
        actions : array (N, ...)
            One action per sub-environment.
        """
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[Any, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step every sub-environment; ended ones are already reset.

        Returns
        -------
        obs : array (N, ...) or dict of arrays
        rewards : float32 array (N,)
        dones : bool array (N,)
            ``terminated | truncated``.
        infos : list of N dicts
            ``"terminal_observation"`` and ``"TimeLimit.truncated"`` for the ended rows, plus
            ``info_keys``.

        Raises
        ------
        RuntimeError
            If no actions were given (:meth:`step_async`).
        """
        if self._actions is None:
            raise RuntimeError("SB3VecEnv.step_wait() called without actions: call step_async(actions) first")
        obs, rewards, terminated, truncated, info = self.envs.step(self._actions)
        self._actions = None
        terminated, truncated = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        infos = self._per_env_infos(info)
        if dones.any():
            final_obs = info["final_obs"]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = final_obs[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return self._batched(obs), np.asarray(rewards, dtype=np.float32), dones, infos

    def _per_env_infos(self, info: dict) -> list[dict[str, Any]]:
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key in self.info_keys:
            if key not in info:
                continue
            values, mask = info[key], info.get("_" + key, np.ones(self.num_envs, dtype=bool))
            for i in np.flatnonzero(mask):
                infos[i][key] = values[i]
        return infos

    @staticmethod
    def _batched(obs: Any) -> Any:
        return dict(obs) if isinstance(obs, dict) else obs

    def close(self) -> None:
        """Close the vector env."""
        self.envs.close()

    # -- attributes, applied to the vector env as a whole ---------------------------------------
    def _check_indices(self, indices: Any) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The vector env's attribute ``attr_name``, once per index.

        Raises
        ------
        AttributeError
            If the vector env has no such attribute.
        """
        value = getattr(self.envs, attr_name)
        return [value for _ in self._check_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set ``attr_name`` on the vector env (every index at once).

        Raises
        ------
        ValueError
            If ``indices`` is a strict subset of the sub-environments.
        """
        self._whole("set_attr", indices)
        setattr(self.envs, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        """Call the vector env's method once; its result is returned for every index.

        Raises
        ------
        ValueError
            If ``indices`` is a strict subset of the sub-environments.
        """
        self._whole("env_method", indices)
        result = getattr(self.envs, method_name)(*method_args, **method_kwargs)
        return [result for _ in range(self.num_envs)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        """False for every index: the rows of a native vector env are not ``gym.Wrapper`` stacks."""
        return [False for _ in self._check_indices(indices)]

    def _whole(self, method: str, indices: Any) -> None:
        rows = self._check_indices(indices)
        if sorted(rows) != list(range(self.num_envs)):
            raise ValueError(f"`indices`: SB3VecEnv.{method} acts on the whole vector env, got indices {rows}")

    def get_images(self) -> Sequence[np.ndarray | None]:
        """No frames: the vector env does not render."""
        return [None for _ in range(self.num_envs)]
