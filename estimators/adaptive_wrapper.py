"""``CLOEEKFWrapper``: an extended Kalman filter whose model is CLOE's identified ``Theta_hat``.

Contents
--------
- :class:`CLOEEKFWrapper` -- CLOE + EKF: the CLOE estimator of :class:`~estimators.CLOEWrapper`
  identifies the aircraft's 22 parameters (physical basis, Table II order); an EKF over the
  physical model (:func:`estimators.ekf_models.make_f16_ekf`, ``model="true"``) uses that
  estimate as its parameters and hands the agent its state estimate. It shows what
  identification buys a Kalman filter: between the "nominal" EKF (structural model error) and
  the oracle EKF (the true parameters).

The two estimators are composed, not merged: the wrapper owns a :class:`~estimators.CLOEWrapper`
over the same env (never stepped as a wrapper, only its estimator hooks are called) and a
:class:`~estimators.kalman.BatchEKF`. Each step:

1. the agent's action goes to the env with CLOE's excitation ``tau`` added (case E, eq. 48);
2. the EKF predicts with the *previous* ``Theta_hat`` and the applied input and updates with
   ``z_k`` (so ``Theta_hat`` never uses ``z_k`` twice);
3. CLOE absorbs ``z_k`` and the applied input (its eqs. 10, 14, 16, 25 and update law);
4. every ``update_every`` steps the EKF's parameter row is overwritten by the new
   ``Theta_hat`` (a 22-float copy: cost is not a reason to update less often; the option exists
   to study a slower model refresh).
"""

from __future__ import annotations

import os
from typing import Any, Final

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from estimators.baseline_wrappers import _env_measurement_noise
from estimators.cases import DEFAULT_LAW, get_case
from estimators.cloe_wrapper import CLOEWrapper
from estimators.ekf_models import make_f16_ekf
from estimators.excitation import Excitation
from estimators.kalman import BatchEKF, FilterDivergenceError
from estimators.wrapper_base import EstimatorWrapper
from f16_env.model import N_STATE

__all__ = ["CLOEEKFWrapper", "DEFAULT_PROCESS_NOISE", "PHYSICAL_CASES"]

Array = npt.NDArray[np.float64]
PHYSICAL_CASES: Final = ("A", "E")  # the cases whose basis is the physical model (Theta = Table II layout)
# Default per-step Q of the EKF (dt = 0.01 s): covers the model error of a Theta_hat still being
# identified; chosen by measurement (see the class docstring).
DEFAULT_PROCESS_NOISE: Final = (1e-6, 1e-6, 1e-4, 1e-5)


class CLOEEKFWrapper(EstimatorWrapper):
    """Hand the agent the estimate of an EKF whose model parameters are CLOE's ``Theta_hat``.

    Observation and ``info`` follow :class:`~estimators.wrapper_base.EstimatorWrapper`:
    ``{"x_hat", "reference", "theta_hat"}`` (or the flat ``[x_hat, reference, theta_hat]``) with
    ``x_hat`` from the EKF and ``theta_hat`` from CLOE; ``info`` adds CLOE's ``"theta_std"``,
    ``"error"``, ``"pe_level"``, ``"tau"`` and the EKF's ``"x_cov"`` and ``"innovation"``.

    ``reset()`` restarts the EKF at the first measurement (``x_0 = z_0``, ``P_0 = R``) and CLOE's
    estimated model; ``theta_hat`` persists across episodes unless ``reset(seed=...)`` or
    ``options={"reset_estimator": True}`` (as for :class:`~estimators.CLOEWrapper`). With
    ``training = False`` CLOE's estimate is frozen and the EKF keeps using it.

    Parameters
    ----------
    env : gymnasium.Env
        ``F16Lateral-v0`` (possibly wrapped); ``dt``, ``noise_cov``, ``g_sign`` and
        ``action_limits`` are read from ``env.unwrapped``. Its ``theta`` is *not* read: the EKF
        knows only what CLOE identifies.
    case : {"A", "E"}, default "E"
        CLOE case; the physical basis is needed for ``Theta_hat`` to be a model of the aircraft.
    law : str, default :data:`estimators.cases.DEFAULT_LAW`
        CLOE's update law (``"gradient"`` is the seed's preset).
    process_noise : float, (4,) or (4, 4), optional
        Per-step ``Q`` of the EKF; default :data:`DEFAULT_PROCESS_NOISE` (diagonal): large
        enough for the EKF to follow the aircraft while ``Theta_hat`` is still wrong, small
        against the sensor noise.
    measurement_noise : float, (4,) or (4, 4), optional
        ``R`` of the EKF; default the env's ``noise_cov``.
    update_every : int, default 1
        Copy ``Theta_hat`` into the EKF's model every this many steps.
    excitation : str, Excitation or None, optional
        CLOE's excitation (see :class:`~estimators.CLOEWrapper`).
    excitation_kwargs : dict, optional
        Arguments of a named excitation.
    observation : {"dict", "flat"}, default "dict"
        Observation layout.
    **cloe_gains
        Further keywords of :class:`~estimators.CLOEWrapper` / :func:`estimators.cases.make_estimator`.

    Attributes
    ----------
    cloe : CLOEWrapper
        The identification part (its ``estimator``, ``theta_std``, ``save``/``load``).
    filter : BatchEKF
        The EKF (batch of one); ``filter.process_model.theta[0]`` is the parameter row in use.

    Raises
    ------
    ValueError
        If ``case`` is not a physical-basis case, ``update_every`` is not a positive int, or an
        argument of CLOE or of the EKF is invalid (their messages name it).

    Notes
    -----
    ``DEFAULT_PROCESS_NOISE`` was chosen by a grid on seeds 0 and 1 (seed's scenario, R = 0.1 I,
    LQR on the wrapper's own estimate, 60 s; attenuation over the second half, NEES):
    ``1e-8 I``: 0.072 / 0.127 (NEES 4189 / 10178: overconfident); ``diag(1e-6, 1e-6, 1e-4,
    1e-5)``: 0.076 / 0.106 (NEES 7 / 17); ten times that: 0.125 / 0.134 (NEES 3.3 / 3.9); a
    hundred times: 0.233 / 0.237. CLOE alone on the same flights: 0.083 / 0.124. A Schmidt
    (consider-state) variant that widens ``P`` by CLOE's own parameter covariance instead of a
    fixed ``Q`` was tried and did no better (0.079-0.126, NEES 50-900: CLOE's covariance is
    overconfident for this purpose), so the simpler fixed ``Q`` is kept. Held-out figures are in
    ``benchmarks/accuracy.py``'s table. A diverging EKF ends the episode with
    ``info["termination_reason"]``.

    Examples
    --------
    >>> import gymnasium as gym, f16_env
    >>> env = CLOEEKFWrapper(gym.make("F16Lateral-v0"))
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs), info["theta_hat"].shape, info["x_cov"].shape
    (['reference', 'theta_hat', 'x_hat'], (22,), (4, 4))
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        case: str = "E",
        law: str = DEFAULT_LAW,
        process_noise: npt.ArrayLike | None = None,
        measurement_noise: npt.ArrayLike | None = None,
        update_every: int = 1,
        excitation: str | Excitation | None = None,
        excitation_kwargs: dict | None = None,
        observation: str = "dict",
        **cloe_gains: Any,
    ) -> None:
        if "refine" in cloe_gains:
            raise ValueError("`refine` is not supported by CLOEEKFWrapper (its CLOE part is never stepped as a wrapper); use CLOEWrapper")
        get_case(case)  # an unknown case raises here with the list of cases
        if case not in PHYSICAL_CASES:
            raise ValueError(f"`case` must be one of {list(PHYSICAL_CASES)} (physical basis), got {case!r}")
        if isinstance(update_every, bool) or not isinstance(update_every, (int, np.integer)) or update_every < 1:
            raise ValueError(f"`update_every` must be a positive int (steps), got {update_every!r}")
        cloe = CLOEWrapper(
            env, case=case, law=law, excitation=excitation, excitation_kwargs=excitation_kwargs, **cloe_gains
        )
        super().__init__(
            env, observation=observation, n_params=cloe.n_params, theta_bound=1e3, case=case, law=law,
            process_noise=process_noise, measurement_noise=measurement_noise, update_every=update_every,
            excitation=excitation, excitation_kwargs=excitation_kwargs, **cloe_gains,
        )  # fmt: skip
        base = env.unwrapped
        R = _env_measurement_noise(env) if measurement_noise is None else measurement_noise
        self.case: Final = case
        self.law: Final = law
        self.update_every: Final = int(update_every)
        self._cloe = cloe
        self._filter = make_f16_ekf(
            model="true", use_input=True, theta=cloe.theta_hat, g_sign=base.g_sign,  # type: ignore[attr-defined]
            action_limits=tuple(base.action_limits), dt=base.dt, measurement_noise=R,  # type: ignore[attr-defined]
            process_noise=np.asarray(DEFAULT_PROCESS_NOISE if process_noise is None else process_noise, dtype=np.float64),
        )  # fmt: skip
        self._R = self._filter.R.copy()
        self._theta_row = self._filter.process_model.theta  # (1, 22), read by the EKF's kernel
        self._diverged = False
        self._count = 0

    # -- read-only views -----------------------------------------------------------------------
    @property
    def cloe(self) -> CLOEWrapper:
        """The :class:`~estimators.CLOEWrapper` that identifies ``Theta_hat``."""
        return self._cloe

    @property
    def filter(self) -> BatchEKF:
        """The EKF (batch of one) that produces ``x_hat``."""
        return self._filter

    @property
    def x_hat(self) -> Array:
        """The EKF's state estimate (4,), NaN after a divergence (the base class ends the episode)."""
        if self._diverged:
            return np.full(N_STATE, np.nan)
        return self._filter.x[0]

    @property
    def theta_hat(self) -> Array:
        """CLOE's parameter estimate (22,)."""
        return self._cloe.theta_hat

    @property
    def theta_std(self) -> Array:
        """CLOE's standard errors of ``theta_hat`` (22,)."""
        return self._cloe.theta_std

    # -- estimator hooks -----------------------------------------------------------------------
    def _sync_theta(self) -> None:
        theta = self._cloe.theta_hat
        if np.all(np.isfinite(theta)):
            self._theta_row[0] = theta

    def _reset_estimator(self, info: dict, *, reset_parameters: bool) -> None:
        self._cloe._reset_estimator(info, reset_parameters=reset_parameters)
        self._cloe._finish(info)  # CLOE's info entries, as its step puts them after each step
        self._filter.reset(x0=np.asarray(info["measurement"], dtype=np.float64), P0=self._R)
        self._sync_theta()
        self._diverged = False
        self._count = 0

    def _env_action(self, action: Any) -> Any:
        return self._cloe._env_action(action)

    def _update_estimator(self, info: dict) -> None:
        if not self._diverged:
            try:
                self._filter.predict_update(np.reshape(info["applied_action"], (1, -1)), np.reshape(info["measurement"], (1, N_STATE)))
            except FilterDivergenceError:
                self._diverged = True
        self._cloe.training = self.training
        self._cloe._update_estimator(info)
        self._count += 1
        if self._count % self.update_every == 0:
            self._sync_theta()

    def _estimator_info(self) -> dict[str, Any]:
        # CLOE's entries (theta_std, error, pe_level, tau) are in info already: its reset and step put them
        return {"x_cov": self._filter.P[0].copy(), "innovation": self._filter.y[0].copy()}

    # -- persistence ---------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Save what was learned (CLOE's ``theta_hat`` and its covariance), see :meth:`CLOEWrapper.save`.

        Parameters
        ----------
        path : str or path-like
            ``.npz`` file to write.
        """
        self._cloe.save(path)

    def load(self, path: str | os.PathLike) -> None:
        """Load a file written by :meth:`save` (or by a :class:`~estimators.CLOEWrapper` of the same case and law).

        Parameters
        ----------
        path : str or path-like
            File written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file was saved for another case or law.
        """
        self._cloe.load(path)
        self._sync_theta()
