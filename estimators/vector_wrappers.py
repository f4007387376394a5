"""Vector estimator wrappers: every estimator over all rows of the native vector env at once.

Contents
--------
- :class:`~estimators.vector_cloe.CLOEVectorWrapper` -- CLOE (Perrusquia & Guo 2023), batched.
- :class:`EKFVectorWrapper` -- the EKF family of :class:`~estimators.EKFWrapper`, batched.
- :class:`LowPassVectorWrapper` -- the first-order low-pass filter of :class:`~estimators.LowPassWrapper`.
- :class:`RawMeasurementVectorWrapper` -- ``x_hat = z``.
- :class:`TrueStateVectorWrapper` -- ``x_hat = x`` (the oracle).
- :class:`~estimators.vector_base.EstimatorVectorWrapper` -- their base: the single wrappers'
  output contract batched, and the autoreset rules (see :mod:`estimators.vector_base`).

Row ``i`` of each is the single wrapper on one env seeded and driven as row ``i``
(``tests/test_vector_wrappers.py`` checks it to 1e-10 across autoresets).
"""

from __future__ import annotations

import os
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from gymnasium.vector import VectorEnv

from estimators.ekf_models import MODELS, ModelName, make_f16_ekf, training_setup
from estimators.kalman import BatchEKF, FilterDivergenceError
from estimators.lowpass import LowPassFilter
from estimators.vector_base import EstimatorVectorWrapper, Mask, vector_env_config
from estimators.wrapper_base import episode_start_mode, noise_floor
from estimators.vector_cloe import CLOEVectorWrapper
from f16_env.model import K_SEED, N_STATE, N_THETA

__all__ = [
    "CLOEVectorWrapper",
    "EKFVectorWrapper",
    "LowPassVectorWrapper",
    "RawMeasurementVectorWrapper",
    "TrueStateVectorWrapper",
    "EstimatorVectorWrapper",
]

Array = npt.NDArray[np.float64]
_R_FLOOR: Final = 1e-12  # as EKFWrapper: added to a singular noise_cov so that S stays invertible


class EKFVectorWrapper(EstimatorVectorWrapper):
    """The estimate of an extended Kalman filter for every row, one :class:`~estimators.kalman.BatchEKF`.

    Row ``i`` is :class:`~estimators.EKFWrapper` on one env (same arguments, same ``infos``
    entries ``"x_cov"`` (N, 4, 4), ``"innovation"`` (N, 4) and, for ``model="joint"``,
    ``"theta_hat"`` / ``"theta_std"`` (N, 22)). A row that starts a new episode restarts its
    filter at its first measurement (``x_0 = z_0``, ``P_0 = R``); the joint filter's
    ``theta_hat`` and covariance persist unless the reset is seeded or
    ``options={"reset_estimator": True}`` (with ``episode_start``, as the single wrapper: where
    ``theta_spread`` draws each row's aircraft, the covariance restarts at the prior).

    A row whose filter diverges (:class:`~estimators.kalman.FilterDivergenceError`) cannot end
    its episode here (the vector env owns the episodes): it is restarted at once at its
    measurement, parameters at their prior, and ``infos["estimator_restarted"]`` marks it; the
    other rows' step is unaffected.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        The native ``F16Lateral-v0`` vector env.
    model, use_input, process_noise, param_noise, measurement_noise, theta_prior_std, K, observation, episode_start
        As :class:`~estimators.EKFWrapper`.

    Raises
    ------
    ValueError
        On an unknown ``model``, or ``model="true"`` over rows with different parameters.
    """

    def __init__(
        self,
        envs: VectorEnv,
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
        config = vector_env_config(envs)
        episode_start = episode_start_mode(episode_start, getattr(config, "theta_spread", None))
        super().__init__(
            envs, observation=observation, n_params=N_THETA if model == "joint" else 0,
            model=model, use_input=use_input, process_noise=process_noise, param_noise=param_noise,
            measurement_noise=measurement_noise, theta_prior_std=theta_prior_std, K=K, episode_start=episode_start,
        )  # fmt: skip
        self.episode_start: Final = episode_start
        model_kwargs: dict[str, Any] = {"g_sign": config.g_sign, "action_limits": tuple(config.action_limits)}
        if model == "true":
            if config.theta_spread.any():
                raise ValueError("`model`='true' knows one aircraft; this vector env draws one per episode (`theta_spread` > 0)")
            rows = np.asarray(getattr(envs.unwrapped, "theta_rows", config.theta_rows))
            if not np.all(rows == rows[0]):
                raise ValueError("`model`='true' needs one theta shared by every row; this vector env has per-row `theta`")
            model_kwargs["theta"] = np.asarray(rows[0], dtype=np.float64)
        R = noise_floor(config.noise_cov, floor=_R_FLOOR, estimator="EKF") if measurement_noise is None else measurement_noise
        self.model: Final = model
        self.use_input: Final = bool(use_input)
        self._filter_kwargs: Final = dict(
            model=model, use_input=use_input, process_noise=process_noise, param_noise=param_noise,
            measurement_noise=R, theta_prior_std=theta_prior_std, dt=config.dt, K=K_SEED if K is None else K,
            **model_kwargs,
        )  # fmt: skip
        self._filter = make_f16_ekf(n_batch=self.num_envs, **self._filter_kwargs)
        self._scratch: BatchEKF | None = None  # a batch of one for a diverging step, made when needed
        self._R = self._filter.R.copy()
        self._Q_train, self._Q_frozen, self._theta_prior = training_setup(self._filter)
        self._frozen_mode: bool | None = None
        self._restarted = np.zeros(self.num_envs, dtype=bool)
        self._reference_prev = np.zeros((self.num_envs, N_STATE))

    @property
    def filter(self) -> BatchEKF:
        """The underlying :class:`~estimators.kalman.BatchEKF` (one row per sub-environment)."""
        return self._filter

    def _outputs(self) -> tuple[Array, Array]:
        x = self._filter.x
        return x[:, :N_STATE], x[:, N_STATE:]

    def _start_rows(self, z0: Array, rows: Mask, prior: Mask) -> None:
        """Write the filter's first state of ``rows``: ``[z0, theta]``, ``blockdiag(R, P_theta)``."""
        f = self._filter
        k = int(rows.sum())
        x0 = np.zeros((k, f.dim_x))
        P0 = np.zeros((k, f.dim_x, f.dim_x))
        x0[:, :N_STATE] = z0[rows]
        P0[:, :N_STATE, :N_STATE] = self._R
        if self.n_params:
            theta, p_theta = f.x[rows, N_STATE:].copy(), f.P[rows, N_STATE:, N_STATE:].copy()
            use_prior = prior[rows]
            theta[use_prior], p_theta[use_prior] = self._theta_prior
            if self.episode_start == "reopen":  # another aircraft: the last estimate, the prior's width
                p_theta[~use_prior] = self._theta_prior[1]
            x0[:, N_STATE:], P0[:, N_STATE:, N_STATE:] = theta, p_theta
        f.reset(x0=x0, P0=P0, rows=rows)

    def _reset_rows(self, info: dict, rows: Mask, *, reset_parameters: bool) -> None:
        prior = np.full(self.num_envs, reset_parameters or self.episode_start == "restart")
        self._start_rows(np.asarray(info["measurement"], dtype=np.float64), rows, prior)
        self._reference_prev[rows] = info["reference"][rows]
        self._restarted[rows] = False

    def _sync_training(self) -> None:
        frozen = not self.training
        if frozen != self._frozen_mode:
            mask = np.zeros(self._filter.dim_x, dtype=bool)
            mask[N_STATE:] = frozen
            self._filter.frozen = mask
            self._filter.Q = self._Q_frozen if frozen else self._Q_train
            self._frozen_mode = frozen

    def _update_rows(self, info: dict, skip: Mask | None) -> None:
        f = self._filter
        if self.n_params:
            self._sync_training()
        v = np.ascontiguousarray(info["applied_action"] if self.use_input else self._reference_prev, dtype=np.float64)
        z = np.ascontiguousarray(info["measurement"], dtype=np.float64)
        self._restarted[:] = False
        kept = None if skip is None else (f.x[skip].copy(), f.P[skip].copy())  # the dummy transition's rows
        try:
            f.predict_update(v, z)
        except FilterDivergenceError:
            self._step_row_by_row(v, z)
        if kept is not None:
            f.x[skip], f.P[skip] = kept
        self._reference_prev = np.array(info["reference"], dtype=np.float64)

    def _step_row_by_row(self, v: Array, z: Array) -> None:
        """One step row by row; a row that diverges restarts at its measurement, parameters at the prior."""
        f = self._filter
        if self._scratch is None:
            self._scratch = make_f16_ekf(n_batch=1, **self._filter_kwargs)
        one = self._scratch
        one.frozen, one.Q = f.frozen, f.Q
        x, P, y, S, K = f.x.copy(), f.P.copy(), f.y.copy(), f.S.copy(), f.K.copy()
        for i in range(self.num_envs):
            one.x, one.P = f.x[i : i + 1].copy(), f.P[i : i + 1].copy()
            try:
                one.predict_update(v[i : i + 1], z[i : i + 1])
            except FilterDivergenceError:
                self._restarted[i] = True
                continue
            x[i], P[i], y[i], S[i], K[i] = one.x[0], one.P[0], one.y[0], one.S[0], one.K[0]
        f.x, f.P, f.y, f.S, f.K = x, P, y, S, K
        self._start_rows(z, self._restarted, self._restarted)

    def _estimator_info(self) -> dict[str, np.ndarray]:
        f = self._filter
        out: dict[str, np.ndarray] = {"x_cov": f.P[:, :N_STATE, :N_STATE].copy(), "innovation": f.y.copy()}
        if self.n_params:
            out["theta_std"] = np.sqrt(np.diagonal(f.P, axis1=1, axis2=2)[:, N_STATE:])
        if self._restarted.any():
            out["estimator_restarted"] = self._restarted.copy()
        return out

    def save(self, path: str | os.PathLike) -> None:
        """Write every row's filter mean and covariance (``theta_hat`` included) to an ``.npz`` file."""
        np.savez(path, model=self.model, x=self._filter.x, P=self._filter.P)

    def load(self, path: str | os.PathLike) -> None:
        """Restore the learned parameters of a file :meth:`save` wrote (as :meth:`estimators.EKFWrapper.load`).

        Raises
        ------
        ValueError
            If the file was written by a wrapper with another ``model`` or number of rows.
        """
        with np.load(path) as data:
            if str(data["model"]) != self.model:
                raise ValueError(f"`path` holds a '{data['model']}' filter, this wrapper's model is {self.model!r}")
            saved_x, saved_P = np.asarray(data["x"]), np.asarray(data["P"])
        f = self._filter
        if saved_x.shape != f.x.shape or saved_P.shape != f.P.shape:
            raise ValueError(f"`path` holds a filter of shape {saved_x.shape}, this wrapper's is {f.x.shape}")
        f.x[:, N_STATE:] = saved_x[:, N_STATE:]
        # "reopen": the file describes other aircraft: their estimates, the prior's width
        f.P[:, N_STATE:, N_STATE:] = self._theta_prior[1] if self.episode_start == "reopen" else saved_P[:, N_STATE:, N_STATE:]
        f.P[:, :N_STATE, N_STATE:] = 0.0
        f.P[:, N_STATE:, :N_STATE] = 0.0


class LowPassVectorWrapper(EstimatorVectorWrapper):
    """A first-order low-pass filtered measurement for every row (:class:`~estimators.LowPassWrapper`, batched).

    A row that starts a new episode restarts its filter at its first measurement; nothing persists.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        The native ``F16Lateral-v0`` vector env.
    cutoff_hz : float, default 3.0
        Cut-off frequency, Hz.
    observation : {"dict", "flat"}, default "dict"
    """

    def __init__(self, envs: VectorEnv, *, cutoff_hz: float = 3.0, observation: str = "dict") -> None:
        config = vector_env_config(envs)
        super().__init__(envs, observation=observation, cutoff_hz=cutoff_hz)
        self.cutoff_hz: Final = cutoff_hz
        self._filter = LowPassFilter(cutoff_hz=cutoff_hz, dt=config.dt, dim=N_STATE, n_batch=self.num_envs)
        self._no_params = np.zeros((self.num_envs, 0))

    def _outputs(self) -> tuple[Array, Array]:
        y = self._filter.y
        return (np.zeros((self.num_envs, N_STATE)) if y is None else y), self._no_params

    def _reset_rows(self, info: dict, rows: Mask, *, reset_parameters: bool) -> None:
        z = np.asarray(info["measurement"], dtype=np.float64)
        if rows.all() or self._filter.y is None:
            self._filter.reset(z)
        else:
            self._filter.reset(z, rows=rows)

    def _update_rows(self, info: dict, skip: Mask | None) -> None:
        self._filter.update(np.asarray(info["measurement"], dtype=np.float64))  # the skipped rows restart next


class _InfoEntryVectorWrapper(EstimatorVectorWrapper):
    """``x_hat = infos[_key]``: an entry the env already reports, in the estimators' contract."""

    _key: str

    def __init__(self, envs: VectorEnv, *, observation: str = "dict") -> None:
        super().__init__(envs, observation=observation)
        self._value = np.zeros((self.num_envs, N_STATE))
        self._no_params = np.zeros((self.num_envs, 0))

    def _outputs(self) -> tuple[Array, Array]:
        return self._value, self._no_params

    def _reset_rows(self, info: dict, rows: Mask, *, reset_parameters: bool) -> None:
        self._value = np.asarray(info[self._key], dtype=np.float64)

    def _update_rows(self, info: dict, skip: Mask | None) -> None:
        self._value = np.asarray(info[self._key], dtype=np.float64)


class RawMeasurementVectorWrapper(_InfoEntryVectorWrapper):
    """``x_hat = z`` for every row: the raw sensor in the estimators' output contract.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        The native ``F16Lateral-v0`` vector env.
    observation : {"dict", "flat"}, default "dict"
    """

    _key = "measurement"


class TrueStateVectorWrapper(_InfoEntryVectorWrapper):
    """``x_hat = x`` for every row: the true state, an oracle.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        The native ``F16Lateral-v0`` vector env.
    observation : {"dict", "flat"}, default "dict"
    """

    _key = "state"
