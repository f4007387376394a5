"""Base class of the estimator wrappers: hand the agent an estimate instead of the measurement.

Every estimator wrapper (:class:`estimators.CLOEWrapper`, the Kalman baselines, the low-pass
filter, ...) shares one output contract:

- observation ``"dict"`` (default): ``{"x_hat": (4,), "reference": (4,)}`` plus
  ``"theta_hat": (p,)`` for estimators that identify parameters; ``"flat"``: one float32 Box
  ``[x_hat, reference, theta_hat]`` (so the first 8 entries are always ``[x_hat, x_d]``, the
  layout :class:`agents.lqr.LQRPolicy` reads);
- ``info["x_hat"]`` (and ``info["theta_hat"]`` where there is one) next to the env's own keys,
  from ``reset`` as well as ``step``.

``reset`` clears the estimator's per-episode state (the filter) and keeps what it learned
(parameters) unless ``options={"reset_estimator": True}`` or a ``seed`` is given: a seeded reset
starts the experiment over, so the same seed and actions give the same observations (what
Gymnasium's determinism check asks). A non-finite estimate is never
returned: the wrapper ends the episode (``terminated=True``) with ``info["termination_reason"]``
and returns the last finite estimate.
"""

from __future__ import annotations

import copy
import pickle
import warnings
from typing import Any, Final

import gymnasium as gym
import numba
import numpy as np
import numpy.typing as npt
from gymnasium import spaces

__all__ = [
    "EstimatorWrapper", "OBSERVATION_MODES", "EPISODE_START_MODES", "episode_start_mode", "estimator_observation_space", "env_noise_covariance", "noise_floor", "split_reset_options", "save_learned",
    "load_learned",
]  # fmt: skip

OBSERVATION_MODES: Final = ("dict", "flat")
# What a parameter estimate carries into the next episode (see episode_start_mode)
EPISODE_START_MODES: Final = ("auto", "continue", "reopen", "restart")
_N_STATE: Final = 4


def episode_start_mode(episode_start: str, theta_spread: Any) -> str:
    """What an estimator's ``theta_hat`` carries into an unseeded episode, ``"auto"`` resolved.

    ``"continue"``: the estimate and its covariance (one aircraft learnt across its episodes);
    ``"reopen"``: the estimate, as the start of a covariance opened again to its initial width
    (another aircraft, near the last one); ``"restart"``: the initial estimate, as
    ``reset(options={"reset_estimator": True})``. ``"auto"`` is ``"continue"`` for a fixed
    aircraft and ``"reopen"`` where the env draws one per reset (``theta_spread`` > 0): a carried
    covariance is too narrow for the new aircraft, the estimate stays near the old one and the
    loop on ``x_hat`` can be lost (BENCHMARKS.md §4b).

    Parameters
    ----------
    episode_start : {"auto", "continue", "reopen", "restart"}
        The wrapper's argument.
    theta_spread : array or None
        The env's ``config.theta_spread`` (None: an env without one, a fixed aircraft).

    Returns
    -------
    str
        ``"continue"``, ``"reopen"`` or ``"restart"``.

    Raises
    ------
    ValueError
        On another ``episode_start``.
    """
    if episode_start not in EPISODE_START_MODES:
        raise ValueError(f"`episode_start` must be one of {list(EPISODE_START_MODES)}, got {episode_start!r}")
    if episode_start != "auto":
        return episode_start
    varies = theta_spread is not None and bool(np.any(np.asarray(theta_spread) > 0))
    return "reopen" if varies else "continue"


def env_noise_covariance(env: gym.Env, *, floor: float, estimator: str) -> np.ndarray:
    """The env's measurement covariance R, made positive definite for an estimator that needs R^-1.

    A noise-free (or singular) ``noise_cov`` gets ``floor * I`` added, with a warning that names
    the estimator and the floor (:func:`noise_floor`).

    Parameters
    ----------
    env : gymnasium.Env
        An ``F16Lateral-v0`` env (possibly wrapped).
    floor : float
        Added to the diagonal when R is singular.
    estimator : str
        Name used in the warning.

    Returns
    -------
    array of shape (4, 4)
    """
    return noise_floor(env.unwrapped.noise_cov, floor=floor, estimator=estimator, stacklevel=4)  # type: ignore[attr-defined]


def noise_floor(r: npt.ArrayLike, *, floor: float, estimator: str, stacklevel: int = 3) -> np.ndarray:
    """``r`` made positive definite for an estimator that needs R^-1 (``floor * I`` added, with a warning).

    Parameters
    ----------
    r : array of shape (4, 4)
        The env's ``noise_cov`` (of a single or a vector env).
    floor : float
        Added to the diagonal when ``r`` is singular.
    estimator : str
        Name used in the warning.
    stacklevel : int
        Of the warning: the caller of the wrapper's constructor.

    Returns
    -------
    array of shape (4, 4)
    """
    r = np.asarray(r, dtype=np.float64)
    eig_min = float(np.linalg.eigvalsh(r).min())
    if eig_min <= 0.0:
        warnings.warn(
            f"the env's noise_cov is singular (smallest eigenvalue {eig_min:.3g}); "
            f"the {estimator} assumes R = noise_cov + {floor:g} I",
            UserWarning,
            stacklevel=stacklevel,
        )
        r = r + floor * np.eye(r.shape[0])
    return r


def estimator_observation_space(
    inner: spaces.Box, *, n_params: int, theta_bound: npt.ArrayLike, observation: str
) -> tuple[spaces.Space, np.ndarray]:
    """The observation space of the output contract, from the env's ``[z, x_d]`` Box.

    Parameters
    ----------
    inner : gymnasium.spaces.Box
        The env's (8,) observation space (its bounds bound ``x_hat`` and the reference).
    n_params : int
        Entries of ``theta_hat`` (0: none).
    theta_bound : float or array_like
        Bound of each ``theta_hat`` entry.
    observation : {"dict", "flat"}
        The Dict ``{"x_hat", "reference"[, "theta_hat"]}`` or one flat Box.

    Returns
    -------
    (space, high)
        The space, and the flat bounds ``[x_hat, reference, theta_hat]`` (float64) that clip an
        observation.
    """
    high_x = inner.high[:_N_STATE].astype(np.float32)
    high_ref = inner.high[_N_STATE:].astype(np.float32)
    high_theta = np.broadcast_to(np.asarray(theta_bound, dtype=np.float32), (n_params,))
    parts = {"x_hat": spaces.Box(-high_x, high_x, dtype=np.float32), "reference": spaces.Box(-high_ref, high_ref, dtype=np.float32)}
    if n_params:
        parts["theta_hat"] = spaces.Box(-high_theta, high_theta, dtype=np.float32)
    high = np.ascontiguousarray(np.concatenate([b.high for b in parts.values()]), dtype=np.float64)
    if observation == "dict":
        return spaces.Dict(parts), high
    return spaces.Box(-high.astype(np.float32), high.astype(np.float32), dtype=np.float32), high


class EstimatorWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace the measurement ``z`` in the observation by an estimate ``x_hat``.

    Subclasses implement :meth:`_reset_estimator` and :meth:`_update_estimator` and expose
    :attr:`x_hat` (and :attr:`theta_hat` when ``n_params > 0``); they may override
    :meth:`_env_action` (e.g. to add an excitation) and :meth:`_estimator_info`.

    Parameters
    ----------
    env : gymnasium.Env
        An ``F16Lateral-v0`` environment (possibly wrapped); its ``info`` must carry
        ``"measurement"``, ``"reference"``, ``"applied_action"`` and ``"state"``.
    observation : {"dict", "flat"}
        Dict observation (for ``MultiInputPolicy``) or one flat Box (for ``MlpPolicy``).
    n_params : int
        Length of ``theta_hat`` (0: the estimator identifies no parameters).
    theta_bound : float or array of shape (n_params,)
        Bound of the ``theta_hat`` box in the observation space.
    **record_kwargs
        The subclass's own constructor arguments, recorded for ``env.spec`` (Gymnasium's
        ``RecordConstructorArgs``).
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        observation: str = "dict",
        n_params: int = 0,
        theta_bound: float | np.ndarray = 1e3,
        **record_kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, observation=observation, **record_kwargs)
        if observation not in OBSERVATION_MODES:
            raise ValueError(f"`observation` must be one of {list(OBSERVATION_MODES)}, got {observation!r}")
        inner = env.observation_space
        if not isinstance(inner, spaces.Box) or inner.shape != (2 * _N_STATE,):
            raise ValueError(f"`env` must be an F16Lateral-v0 env with an (8,) Box observation, got {inner}")
        gym.Wrapper.__init__(self, env)
        self.observation_mode: Final = observation
        self.n_params: Final = int(n_params)
        self.training = True
        self.observation_space, self._high = estimator_observation_space(inner, n_params=self.n_params, theta_bound=theta_bound, observation=observation)
        self._last_x_hat = np.zeros(_N_STATE)
        self._last_theta_hat = np.zeros(self.n_params)
        self._reference = np.zeros(_N_STATE)
        self._kernels_loaded = False  # see _load_step_kernels

    # -- hooks for subclasses ------------------------------------------------------------------
    @property
    def x_hat(self) -> np.ndarray:
        """The current state estimate, (4,)."""
        raise NotImplementedError

    @property
    def theta_hat(self) -> np.ndarray | None:
        """The current parameter estimate, (n_params,), or None."""
        return None

    def _reset_estimator(self, info: dict, *, reset_parameters: bool) -> None:
        """Start a new episode from the env's reset ``info``."""
        raise NotImplementedError

    def _update_estimator(self, info: dict) -> None:
        """Absorb one env step (``info["applied_action"]``, ``info["measurement"]``, ...)."""
        raise NotImplementedError

    def _env_action(self, action: Any) -> Any:
        """The action passed on to the env (identity by default)."""
        return action

    def _estimator_info(self) -> dict[str, Any]:
        """Extra ``info`` entries of the estimator."""
        return {}

    # -- Gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        """Reset the env and the estimator's filter.

        ``Theta_hat`` restarts too when ``seed`` is given or ``options["reset_estimator"]`` is True.
        ``options["estimator_state"]`` (a file of the wrapper's ``save``) starts the episode from
        that learned state instead, after the (seeded) reset: a warm start whose first
        observation already shows it.

        Raises
        ------
        ValueError
            If ``options["estimator_state"]`` is given to a wrapper without a ``load`` method.
        """
        options, reset_parameters, state_path = split_reset_options(self, seed, options)
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_estimator(info, reset_parameters=reset_parameters)
        if state_path is not None:
            self.load(state_path)
        self._reference = np.asarray(info["reference"], dtype=float)
        if not getattr(self, "_kernels_loaded", True):
            self._load_step_kernels()
        return self._finish(info)[0], info

    def _load_step_kernels(self) -> None:
        """Step a throwaway copy of this wrapper (and of the env below it) once, in the first reset.

        numba loads (or compiles) a kernel on its first call, 10-25 ms each from the cache, which
        would otherwise land on the first ``step``, or on a step in mid-flight for a kernel only
        some steps reach (issue #11: no step over 1 ms). This wrapper and its env, their random
        streams included, are untouched. A chain that cannot be copied (a wrapper below holding
        a lock or an open file) skips it: its kernels then load in the first step, as without it.
        An error of the copy's step is left to the first real step to raise, where it belongs.
        """
        self._kernels_loaded = True
        try:
            clone = copy.deepcopy(self)
        except (TypeError, AttributeError, copy.Error, pickle.PicklingError):
            return
        clone.unwrapped.render_mode = None
        clone._prepare_kernel_clone()
        try:
            clone.step(np.zeros(self.action_space.shape, dtype=self.action_space.dtype))
        except Exception:  # noqa: BLE001  (the same step of the real chain raises it)
            pass

    def _prepare_kernel_clone(self) -> None:
        """Hook: make the throwaway copy of :meth:`_load_step_kernels` reach the kernels that
        only some steps call (the CLOE wrapper arms its fit guard); nothing by default."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step the env and update the estimate with its measurement."""
        _, reward, terminated, truncated, info = self.env.step(self._env_action(action))
        obs, diverged = self._advance(info)
        if diverged and not terminated:
            terminated = True
            info["termination_reason"] = diverged
        return obs, reward, terminated, truncated, info

    def _advance(self, info: dict) -> tuple[Any, str]:
        """Absorb one env step and build the observation (a subclass may fuse the two)."""
        self._update_estimator(info)
        self._reference = np.asarray(info["reference"], dtype=float)
        return self._finish(info)

    def _finish(self, info: dict) -> tuple[Any, str]:
        """Build the observation, fill ``info`` and guard against non-finite estimates."""
        x_hat = np.ascontiguousarray(self.x_hat, dtype=np.float64)
        theta_hat = np.ascontiguousarray(self.theta_hat, dtype=np.float64) if self.n_params else _NO_PARAMS
        obs = np.empty(self._high.size, dtype=np.float32)
        status = _pack_observation(x_hat, self._reference, theta_hat, self._high, obs)
        if status:
            x_hat = self._last_x_hat if not np.all(np.isfinite(x_hat)) else x_hat
            theta_hat = self._last_theta_hat if not np.all(np.isfinite(theta_hat)) else theta_hat
            _pack_observation(x_hat, self._reference, theta_hat, self._high, obs)
        self._last_x_hat = x_hat.copy()
        info["x_hat"] = self._last_x_hat.copy()
        if self.n_params:
            self._last_theta_hat = theta_hat.copy()
            info["theta_hat"] = self._last_theta_hat.copy()
        info.update(self._estimator_info())
        return self._split_observation(obs), _divergence_reason(status)

    def _split_observation(self, obs: np.ndarray) -> Any:
        """The flat float32 observation, or its dict of views."""
        if self.observation_mode == "flat":
            return obs
        out = {"x_hat": obs[:_N_STATE], "reference": obs[_N_STATE : 2 * _N_STATE]}
        if self.n_params:
            out["theta_hat"] = obs[2 * _N_STATE :]
        return out


def save_learned(path: Any, case: str, law: str, estimator: Any) -> None:
    """Save what a CLOE estimator learned (:meth:`learned_state`) with its case and law to ``.npz``
    (``CLOEWrapper.save`` and ``CLOEVectorWrapper.save``).

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    case, law : str
        The wrapper's case and law, checked by :func:`load_learned`.
    estimator : CLOEEstimator
        The estimator.
    """
    np.savez(path, case=case, law=law, **estimator.learned_state())


def load_learned(path: Any, case: str, law: str, estimator: Any) -> None:
    """Load a file of :func:`save_learned` into ``estimator``; its case and law must match.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    case, law : str
        The loading wrapper's case and law.
    estimator : CLOEEstimator
        The estimator (its :meth:`load_learned_state` checks the shapes, hence the rows).

    Raises
    ------
    ValueError
        If the file holds another case or law, or arrays of other shapes.
    """
    with np.load(path, allow_pickle=False) as data:
        if str(data["case"]) != case or str(data["law"]) != law:
            raise ValueError(
                f"`path` holds case {str(data['case'])!r} / law {str(data['law'])!r}; this wrapper is "
                f"case {case!r} / law {law!r}"
            )
        estimator.load_learned_state({k: data[k] for k in data.files if k not in ("case", "law")})


def split_reset_options(wrapper: Any, seed: int | None, options: dict | None) -> tuple[dict | None, bool, Any]:
    """The estimator's own ``reset`` options, taken out of ``options`` (single and vector wrappers).

    Parameters
    ----------
    wrapper : object
        The estimator wrapper (its ``load``, if any, reads ``options["estimator_state"]``).
    seed : int or None
        The reset's seed: a seeded reset restarts the parameters too.
    options : dict or None
        The reset's options.

    Returns
    -------
    env_options : dict or None
        The options left for the env.
    reset_parameters : bool
        ``options["reset_estimator"]`` or a seeded reset.
    state_path : path or None
        ``options["estimator_state"]``, to ``load`` after the reset.

    Raises
    ------
    ValueError
        If ``options["estimator_state"]`` is given to a wrapper without a ``load`` method.
    """
    options = dict(options or {})
    reset_parameters = bool(options.pop("reset_estimator", False)) or seed is not None
    state_path = options.pop("estimator_state", None)
    if state_path is not None and getattr(wrapper, "load", None) is None:
        raise ValueError(f"`options['estimator_state']`: {type(wrapper).__name__} has no learned state to load")
    return options or None, reset_parameters, state_path


def _divergence_reason(status: int) -> str:
    """``info["termination_reason"]`` of a packing status (0: none, 1: x_hat, 2: theta_hat)."""
    if not status:
        return ""
    return f"estimator diverged: non-finite {'x_hat' if status == 1 else 'theta_hat'}; the last finite estimate is returned"


_NO_PARAMS: Final = np.zeros(0)


@numba.njit(cache=True)
def _pack_observation(x_hat, reference, theta_hat, high, out):
    """Write ``[x_hat, reference, theta_hat]`` clipped to ``+-high`` into ``out`` (float32).

    An estimate strays past the box only when the aircraft itself has left the envelope;
    clipping keeps the observation inside the declared space. Returns 0, or 1 (2) when
    ``x_hat`` (``theta_hat``) has a non-finite entry.
    """
    status = 0
    n_x, n_r = x_hat.shape[0], reference.shape[0]
    for i in range(out.shape[0]):
        if i < n_x:
            v = x_hat[i]
            if not np.isfinite(v):
                status = 1
        elif i < n_x + n_r:
            v = reference[i - n_x]
        else:
            v = theta_hat[i - n_x - n_r]
            if not np.isfinite(v) and status == 0:
                status = 2
        out[i] = min(high[i], max(-high[i], v))
    return status
