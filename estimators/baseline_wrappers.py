"""Baseline estimator wrappers: extended Kalman filters, a low-pass filter and the raw sensor.

Contents
--------
- :class:`EKFWrapper` -- an EKF over ``model="true" | "nominal" | "joint"`` (see
  :mod:`estimators.ekf_models`), with the applied input (the seed's EKF_c) or the closed-loop
  law with a known gain (EKF_wc).
- :class:`LowPassWrapper` -- a first-order low-pass filter of ``z`` (:mod:`estimators.lowpass`).
- :class:`RawMeasurementWrapper` -- ``x_hat = z``: the reference every estimator must beat.
- :class:`TrueStateWrapper` -- ``x_hat = x``: the oracle, an upper bound for agents.

All follow the contract of :class:`~estimators.wrapper_base.EstimatorWrapper`: observation
``{"x_hat", "reference"}`` (plus ``"theta_hat"`` for the joint EKF) or a flat Box, and
``info["x_hat"]`` next to the env's own keys, from ``reset`` as well as ``step``.

What ``reset()`` clears and what persists: the filter's state estimate restarts from the first
measurement (``x_0 = z_0``, ``P_0 = R``); the joint EKF's ``Theta_hat`` and its covariance
persist across episodes (the aircraft does not change) unless
``reset(options={"reset_estimator": True})``, a ``reset(seed=...)`` (a seeded episode is
reproducible: same seed and actions, same observations -- what Gymnasium's determinism check
asks), or the filter diverged in the previous episode.
"""

from __future__ import annotations

from typing import Any, Final

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from estimators.ekf_models import MODELS, ModelName, make_f16_ekf, training_setup
from estimators.kalman import BatchEKF, FilterDivergenceError
from estimators.lowpass import LowPassFilter
from estimators.wrapper_base import EstimatorWrapper, env_noise_covariance, episode_start_mode
from f16_env.model import K_SEED, N_STATE, N_THETA

__all__ = ["EKFWrapper", "LowPassWrapper", "RawMeasurementWrapper", "TrueStateWrapper"]

Array = npt.NDArray[np.float64]
_R_FLOOR: Final = 1e-12  # added to a singular env noise_cov so that the EKF's S stays invertible


def _env_measurement_noise(env: gym.Env) -> Array:
    return env_noise_covariance(env, floor=_R_FLOOR, estimator="EKF")


class EKFWrapper(EstimatorWrapper):
    """Hand the agent the estimate of an extended Kalman filter instead of ``z``.

    Parameters
    ----------
    env : gymnasium.Env
        An ``F16Lateral-v0`` env (possibly wrapped). Its ``dt``, ``g_sign``, ``action_limits``
        and, for ``model="true"``, ``theta`` are read from ``env.unwrapped``.
    model : {"true", "nominal", "joint"}, default "true"
        ``"true"``: the oracle, the env's own parameters; ``"nominal"``: the linear part of
        ``THETA_TRUE`` only (a structural model error, and it does not know a perturbed
        aircraft); ``"joint"``: augmented state ``[x, Theta]`` over the case-E basis, no
        parameter known, also yields ``theta_hat`` and ``info["theta_std"]``.
    use_input : bool, default True
        Drive the model by ``info["applied_action"]`` (EKF_c) or by ``u = sat(-K (x - x_d))``
        with the reference ``x_d`` (EKF_wc).
    process_noise : float, (dim_x,) or (dim_x, dim_x), optional
        Per-step ``Q`` (default :func:`estimators.ekf_models.default_process_noise`).
    param_noise : float, default 1e-6
        Per-step random walk variance of each Theta entry (``"joint"`` only).
    measurement_noise : float, (4,) or (4, 4), optional
        ``R``; default the env's ``noise_cov`` (plus 1e-12 I, with a warning, if singular).
    theta_prior_std : float or (22,), default 3.0
        Prior standard deviation of Theta around ``Theta_0 = 0`` (``"joint"`` only).
    K : array_like of shape (2, 4), optional
        Gain of the closed-loop law for ``use_input=False`` (default the seed's ``K_SEED``).
    observation : {"dict", "flat"}, default "dict"
        See :class:`~estimators.wrapper_base.EstimatorWrapper`.
    episode_start : {"auto", "continue", "reopen", "restart"}, default "auto"
        What the joint filter's ``theta_hat`` carries into an unseeded episode, as in
        :class:`~estimators.CLOEWrapper` (:func:`estimators.wrapper_base.episode_start_mode`):
        ``"reopen"`` keeps the estimate and restores the prior covariance; ``"auto"`` is
        ``"continue"`` for a fixed aircraft, ``"reopen"`` where the env's ``theta_spread`` draws
        one per reset. No effect on the other models (no parameters).

    Attributes
    ----------
    filter : BatchEKF
        The filter (batch of one).
    training : bool
        ``False`` freezes ``Theta_hat`` (``"joint"``): the parameters become Schmidt consider
        states (no correction, no random walk) whose uncertainty still widens ``P``.

    Notes
    -----
    ``info`` also carries ``"x_cov"`` (4x4 covariance of ``x_hat``) and ``"innovation"``
    (``z - x_hat^-``); the joint filter adds ``"theta_std"`` (22,). A diverging filter (see
    :class:`~estimators.kalman.FilterDivergenceError`) ends the episode with
    ``info["termination_reason"]``; the next ``reset`` restarts it, parameters included.

    Examples
    --------
    >>> import gymnasium as gym, f16_env
    >>> env = EKFWrapper(gym.make("F16Lateral-v0"), model="joint")
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs), info["theta_hat"].shape
    (['reference', 'theta_hat', 'x_hat'], (22,))
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        model: ModelName = "true",
        use_input: bool = True,
        process_noise: npt.ArrayLike | None = None,
        param_noise: float = 1e-6,
        measurement_noise: npt.ArrayLike | None = None,
        theta_prior_std: float | npt.ArrayLike = 3.0,
        K: npt.ArrayLike | None = None,
        observation: str = "dict",
        episode_start: str = "auto",
    ) -> None:
        if model not in MODELS:
            raise ValueError(f"`model` must be one of {MODELS}, got {model!r}")
        episode_start = episode_start_mode(episode_start, getattr(getattr(env.unwrapped, "config", None), "theta_spread", None))
        super().__init__(
            env, observation=observation, n_params=N_THETA if model == "joint" else 0,
            model=model, use_input=use_input, process_noise=process_noise, param_noise=param_noise,
            measurement_noise=measurement_noise, theta_prior_std=theta_prior_std, K=K, episode_start=episode_start,
        )  # fmt: skip
        self.episode_start: Final = episode_start
        base = env.unwrapped
        R = _env_measurement_noise(env) if measurement_noise is None else measurement_noise
        model_kwargs: dict[str, Any] = {"g_sign": base.g_sign, "action_limits": tuple(base.action_limits)}  # type: ignore[attr-defined]
        if model == "true":
            model_kwargs["theta"] = np.asarray(base.theta, dtype=np.float64)  # type: ignore[attr-defined]
        self.model: Final = model
        self.use_input: Final = bool(use_input)
        self._filter = make_f16_ekf(
            model=model, use_input=use_input, process_noise=process_noise, param_noise=param_noise,
            measurement_noise=R, theta_prior_std=theta_prior_std, dt=base.dt,  # type: ignore[attr-defined]
            K=K_SEED if K is None else K, **model_kwargs,
        )  # fmt: skip
        self._R = self._filter.R.copy()
        self._Q_train, self._Q_frozen, self._theta_prior = training_setup(self._filter)
        self._frozen_mode: bool | None = None
        self._diverged = False
        self._reference_prev = np.zeros(N_STATE)

    @property
    def filter(self) -> BatchEKF:
        """The underlying :class:`~estimators.kalman.BatchEKF` (batch of one)."""
        return self._filter

    @property
    def x_hat(self) -> Array:
        """The filter's state estimate (4,), NaN after a divergence (the base class ends the episode)."""
        if self._diverged:
            return np.full(N_STATE, np.nan)
        return self._filter.x[0, :N_STATE]

    @property
    def theta_hat(self) -> Array | None:
        """``Theta_hat`` (22,) for ``model="joint"``, else None."""
        return self._filter.x[0, N_STATE:] if self.n_params else None

    @property
    def theta_cov(self) -> Array | None:
        """Covariance (22, 22) of ``theta_hat`` for ``model="joint"``, else None."""
        return self._filter.P[0, N_STATE:, N_STATE:].copy() if self.n_params else None

    def _reset_estimator(self, info: dict, *, reset_parameters: bool) -> None:
        z0 = np.asarray(info["measurement"], dtype=np.float64)
        f = self._filter
        if self.n_params:
            if reset_parameters or self._diverged or self.episode_start == "restart":
                theta, p_theta = self._theta_prior
            elif self.episode_start == "reopen":  # another aircraft: the last estimate, the prior's width
                theta, p_theta = f.x[0, N_STATE:].copy(), self._theta_prior[1]
            else:
                theta, p_theta = f.x[0, N_STATE:].copy(), f.P[0, N_STATE:, N_STATE:].copy()
            P0 = np.zeros((f.dim_x, f.dim_x))
            P0[:N_STATE, :N_STATE] = self._R
            P0[N_STATE:, N_STATE:] = p_theta
            f.reset(x0=np.concatenate([z0, theta]), P0=P0)
        else:
            f.reset(x0=z0, P0=self._R)
        if self.model == "true":  # this episode's aircraft (the env draws one per reset with theta_spread)
            f.process_model.theta[0] = self.env.unwrapped.theta
        self._diverged = False
        self._reference_prev = np.asarray(info["reference"], dtype=np.float64)

    def _sync_training(self) -> None:
        frozen = not self.training
        if frozen != self._frozen_mode:
            mask = np.zeros(self._filter.dim_x, dtype=bool)
            mask[N_STATE:] = frozen
            self._filter.frozen = mask
            self._filter.Q = self._Q_frozen if frozen else self._Q_train
            self._frozen_mode = frozen

    def _update_estimator(self, info: dict) -> None:
        if self._diverged:
            return
        if self.n_params:
            self._sync_training()
        v = info["applied_action"] if self.use_input else self._reference_prev
        try:
            self._filter.predict_update(np.reshape(v, (1, -1)), np.reshape(info["measurement"], (1, N_STATE)))
        except FilterDivergenceError:
            self._diverged = True
        self._reference_prev = np.asarray(info["reference"], dtype=np.float64)

    def _estimator_info(self) -> dict[str, Any]:
        f = self._filter
        out: dict[str, Any] = {"x_cov": f.P[0, :N_STATE, :N_STATE].copy(), "innovation": f.y[0].copy()}
        if self.n_params:
            out["theta_std"] = np.sqrt(np.diag(f.P[0])[N_STATE:])
        return out

    def save(self, path: str) -> None:
        """Write the filter's mean and covariance (``Theta_hat`` included) to an ``.npz`` file.

        Parameters
        ----------
        path : str or path-like
            File to write (``numpy.savez``).
        """
        np.savez(path, model=self.model, x=self._filter.x, P=self._filter.P)

    def load(self, path: str) -> None:
        """Restore the learned parameters of a file :meth:`save` wrote.

        ``Theta_hat`` and its covariance (``model="joint"``; with ``episode_start="reopen"`` the
        prior's covariance, as for an estimate carried into an episode) are restored; the state estimate and
        its covariance stay this episode's, uncorrelated with the loaded parameters (as
        :meth:`estimators.CLOEWrapper.load`): the saved ones describe another flight. A filter
        without parameters only checks the file's model.

        Parameters
        ----------
        path : str or path-like
            File written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file was written by a wrapper with another ``model``.
        """
        with np.load(path) as data:
            if str(data["model"]) != self.model:
                raise ValueError(f"`path` holds a '{data['model']}' filter, this wrapper's model is {self.model!r}")
            saved_x, saved_P = np.asarray(data["x"]), np.asarray(data["P"])
        x, P = self._filter.x.copy(), self._filter.P.copy()
        if saved_x.shape != x.shape or saved_P.shape != P.shape:
            raise ValueError(f"`path` holds a filter of shape {saved_x.shape}, this wrapper's is {x.shape}")
        x[:, N_STATE:] = saved_x[:, N_STATE:]
        # "reopen": the file describes another aircraft: its estimate, the prior's width
        P[:, N_STATE:, N_STATE:] = self._theta_prior[1] if self.episode_start == "reopen" else saved_P[:, N_STATE:, N_STATE:]
        P[:, :N_STATE, N_STATE:] = 0.0
        P[:, N_STATE:, :N_STATE] = 0.0
        self._filter.reset(x0=x, P0=P)
        self._diverged = False


class LowPassWrapper(EstimatorWrapper):
    """Hand the agent a first-order low-pass filtered measurement (:class:`~estimators.lowpass.LowPassFilter`).

    Parameters
    ----------
    env : gymnasium.Env
        An ``F16Lateral-v0`` env; its ``dt`` is read from ``env.unwrapped``.
    cutoff_hz : float, default 3.0
        Cut-off frequency, Hz. On the seed's scenario (LQR on z, R = 0.1 I) 3 Hz gave the lowest
        attenuation among 1.5-5 Hz (0.59 on seeds 0 and 1 of ``benchmarks/bench_kalman.py``).
    observation : {"dict", "flat"}, default "dict"

    Notes
    -----
    ``reset()`` restarts the filter at the first measurement; nothing persists.
    """

    def __init__(self, env: gym.Env, *, cutoff_hz: float = 3.0, observation: str = "dict") -> None:
        super().__init__(env, observation=observation, cutoff_hz=cutoff_hz)
        self.cutoff_hz: Final = cutoff_hz
        self._filter = LowPassFilter(cutoff_hz=cutoff_hz, dt=env.unwrapped.dt, dim=N_STATE)  # type: ignore[attr-defined]

    @property
    def x_hat(self) -> Array:
        """The filtered measurement (4,)."""
        y = self._filter.y
        return np.zeros(N_STATE) if y is None else y[0]

    def _reset_estimator(self, info: dict, *, reset_parameters: bool) -> None:
        self._filter.reset()
        self._filter.update(np.asarray(info["measurement"], dtype=np.float64)[None])

    def _update_estimator(self, info: dict) -> None:
        self._filter.update(np.asarray(info["measurement"], dtype=np.float64)[None])


class _InfoEntryWrapper(EstimatorWrapper):
    """``x_hat = info[_key]``: an entry the env already reports, in the estimators' contract."""

    _key: str

    def __init__(self, env: gym.Env, *, observation: str = "dict") -> None:
        super().__init__(env, observation=observation)
        self._value = np.zeros(N_STATE)

    @property
    def x_hat(self) -> Array:
        """The entry of the latest ``info`` (4,)."""
        return self._value

    def _reset_estimator(self, info: dict, *, reset_parameters: bool) -> None:
        self._value = np.asarray(info[self._key], dtype=np.float64)

    def _update_estimator(self, info: dict) -> None:
        self._value = np.asarray(info[self._key], dtype=np.float64)


class RawMeasurementWrapper(_InfoEntryWrapper):
    """``x_hat = z``: the raw sensor in the estimators' output contract (attenuation 1 by definition).

    Parameters
    ----------
    env : gymnasium.Env
        An ``F16Lateral-v0`` env.
    observation : {"dict", "flat"}, default "dict"
    """

    _key = "measurement"


class TrueStateWrapper(_InfoEntryWrapper):
    """``x_hat = x``: the true state in the estimators' output contract, an oracle (attenuation 0).

    No sensor can give this; it is the upper bound an agent on a perfect estimate would reach.

    Parameters
    ----------
    env : gymnasium.Env
        An ``F16Lateral-v0`` env.
    observation : {"dict", "flat"}, default "dict"
    """

    _key = "state"
