"""``CLOEWrapper``: the CLOE estimator of Perrusquia & Guo (2023) as a Gymnasium wrapper."""

from __future__ import annotations

import os
from typing import Any, Final

import gymnasium as gym
import numpy as np

from estimators.cases import DEFAULT_LAW, get_case, make_estimator
from estimators.excitation import Excitation, get_excitation
from estimators.pe_monitor import PEMonitor
from estimators.wrapper_base import EstimatorWrapper
from f16_env.references import TabulatedSignal

__all__ = ["CLOEWrapper", "default_excitation"]

_NOISE_FLOOR: Final = 1e-6  # R used by the estimator when the env is noise-free (R = 0)
_REFINE_MODES: Final = ("never", "episode_end")


def default_excitation(tau_site: str) -> tuple[str, dict[str, Any]]:
    """The default excitation tau of a tau site: a Schroeder multi-sine over 0.1-3 Hz.

    Parameters
    ----------
    tau_site : {"input", "measurement"}
        Where tau is added.

    3 deg on each surface when tau is on the control input (case E); 0.02 (rad, rad/s) on each
    measured state when tau is on the measurement (cases A-D). These are the amplitudes the
    benchmarks use (BENCHMARKS.md).
    """
    amplitude = 3.0 if tau_site == "input" else 0.02
    return "multisine", {"amplitude": amplitude, "f_min": 0.1, "f_max": 3.0, "period": 10.0}


class CLOEWrapper(EstimatorWrapper):
    """Hand the agent the CLOE estimate ``x_hat`` and ``theta_hat`` instead of the measurement.

    Each step the wrapper passes the agent's action to the env (for case E with the excitation
    ``tau`` added to it, eq. 48), reads the applied input and the new measurement from ``info``
    and advances the estimator of :mod:`estimators.cloe` (eq. 10, 14, 16, 25 and the update law).

    Observation (see :class:`~estimators.wrapper_base.EstimatorWrapper`): ``{"x_hat",
    "reference", "theta_hat"}`` or the flat ``[x_hat, reference, theta_hat]``.

    ``info`` adds ``"x_hat"``, ``"theta_hat"``, ``"theta_std"`` (standard errors of
    ``theta_hat``), ``"error"`` (the output error e of eq. 10), ``"pe_level"`` (the weighted PE
    level of eq. 49 over the last ``pe_window`` s) and ``"tau"`` (the excitation of this step:
    deg on the input for case E, state units on the measurement otherwise) to the env's keys.

    ``reset()`` clears the estimated model, the filters and the PE window; ``theta_hat`` and its
    covariance persist across episodes (the aircraft does not change between them) unless
    ``reset(options={"reset_estimator": True})`` or a seeded ``reset(seed=...)`` (which starts the
    experiment over: call :meth:`load` after a seeded reset). With ``training = False`` the estimate is
    frozen (the model still runs). :meth:`save` / :meth:`load` keep what was learned.

    Parameters
    ----------
    env : gymnasium.Env
        ``F16Lateral-v0`` (possibly wrapped).
    case : {"A", "B", "C", "D", "E"}
        The seed's case (see :mod:`estimators.cases`); "E" (identification) by default.
    law : str
        Update law (:data:`estimators.laws.LAW_NAMES`); ``"gradient"`` with Table I gains is
        the seed's preset.
    excitation : str, Excitation or None
        The excitation tau: a name of :func:`estimators.excitation.get_excitation`, an instance
        (its ``dim`` must be 2 for case E, 4 otherwise), or None for the default
        (:func:`default_excitation`); ``"none"`` switches it off.
    excitation_kwargs : dict, optional
        Arguments of the named excitation (``dim`` is set by the case).
    observation : {"dict", "flat"}
        Observation layout.
    noise_cov : float or array, optional
        R assumed by the estimator; default the env's (floored at 1e-6 for a noise-free env).
    pe_window : float
        Window T of the PE level, s (the seed uses 5 s).
    refine : {"never", "episode_end"}
        ``"episode_end"`` (case E with a least-squares law): when the episode ends, replace
        ``theta_hat`` by the batch output-error (maximum-likelihood) estimate of the flight
        (:meth:`estimators.cloe.CLOEEstimator.refine`, warm-started at the recursive estimate and
        kept only if its fit is consistent with the noise). This is the configuration that reaches
        the Cramer-Rao bound (BENCHMARKS.md); it costs 2-6 s per 100 s episode, so it is off by
        default. :meth:`refine` does the same on demand.
    **gains
        Keyword arguments of :func:`estimators.cases.make_estimator` / ``CLOEEstimator``
        (``lam``, ``gamma``, ``p0``, ``forgetting``, ``injection``, ``theta0``, ``K``, ...).

    Raises
    ------
    ValueError
        On an unknown case, law or excitation, or invalid gains (the message names them).
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        case: str = "E",
        law: str = DEFAULT_LAW,
        excitation: str | Excitation | None = None,
        excitation_kwargs: dict | None = None,
        observation: str = "dict",
        noise_cov: Any = None,
        pe_window: float = 5.0,
        refine: str = "never",
        **gains: Any,
    ) -> None:
        preset = get_case(case)
        if refine not in _REFINE_MODES:
            raise ValueError(f"`refine` must be one of {list(_REFINE_MODES)}, got {refine!r}")
        if refine != "never":
            if law not in ("rpem", "rls"):
                raise ValueError(f"`refine`={refine!r} needs a least-squares law ('rpem' or 'rls'), got law={law!r}")
            gains["record"] = True
        base = env.unwrapped
        for attribute in ("dt", "noise_cov", "g_sign", "action_limits"):
            if not hasattr(base, attribute):
                raise ValueError(f"`env` must be an F16Lateral-v0 env (it has no `{attribute}`), got {base}")
        r = np.asarray(base.noise_cov if noise_cov is None else noise_cov, dtype=float)
        if noise_cov is None and np.linalg.eigvalsh(r).min() <= 0:
            r = r + _NOISE_FLOOR * np.eye(4)  # the least-squares laws need R > 0 as their weight
        estimator = make_estimator(case, law=law, dt=base.dt, g_sign=base.g_sign, noise_cov=r, **gains)
        self._excitation = self._make_excitation(preset.tau_site, preset.tau_dim, excitation, excitation_kwargs)
        super().__init__(
            env, observation=observation, n_params=estimator.n_params, theta_bound=1e3,
            case=case, law=law, excitation=excitation, excitation_kwargs=excitation_kwargs,
            noise_cov=noise_cov, pe_window=pe_window, refine=refine, **gains,
        )  # fmt: skip
        self.refine_mode: Final = refine
        self.case: Final = case
        self.law: Final = law
        self.estimator = estimator
        self._tau_on_input: Final = preset.tau_site == "input"
        self._limits = np.asarray(base.action_limits, dtype=float)
        self._pe = PEMonitor(1, estimator.n_params, window=pe_window, dt=base.dt, n_out=4, store_regressor=False)
        self._tau_table = TabulatedSignal(self._excitation, base.dt)
        self._tau = np.zeros(preset.tau_dim)

    @staticmethod
    def _make_excitation(tau_site: str, dim: int, excitation: Any, kwargs: dict | None) -> Excitation:
        if isinstance(excitation, Excitation):
            if kwargs:
                raise ValueError("`excitation_kwargs` cannot be used with an Excitation instance")
            if excitation.dim != dim:
                raise ValueError(f"`excitation` must have dim {dim} for this case (tau on the {tau_site}), got {excitation.dim}")
            return excitation
        default_name, defaults = default_excitation(tau_site)
        if excitation is None or excitation == default_name:
            # Naming the default signal gives the default amplitude and band too.
            name, kwargs = default_name, {**defaults, **(kwargs or {})}
        elif isinstance(excitation, str):
            name = excitation
        else:
            raise TypeError(f"`excitation` must be a name, an Excitation or None, got {type(excitation).__name__}")
        return get_excitation(name, dim=dim, **(kwargs or {}))

    # -- estimator hooks -----------------------------------------------------------------------
    @property
    def x_hat(self) -> np.ndarray:
        """Denoised state x_hat = y - tau (eq. 25), (4,)."""
        return self.estimator.x_hat[0]

    @property
    def theta_hat(self) -> np.ndarray:
        """Parameter estimate, (p,)."""
        return self.estimator.theta_hat[0]

    @property
    def theta_std(self) -> np.ndarray:
        """Standard errors of ``theta_hat``, (p,)."""
        return self.estimator.theta_std[0]

    @property
    def excitation(self) -> Excitation:
        """The excitation signal tau."""
        return self._excitation

    def _reset_estimator(self, info: dict, *, reset_parameters: bool) -> None:
        self._excitation.reset(self.env.unwrapped.np_random)
        self._tau_table.clear()
        self._tau = self._tau_at(info)
        self.estimator.reset(
            info["measurement"][None], x_d=info["reference"][None], tau=self._tau[None], reset_theta=reset_parameters
        )
        self._pe.reset()

    def _tau_at(self, info: dict) -> np.ndarray:
        # The excitation is tabulated on the env's grid: a closed-form multi-sine per step costs
        # more than the rest of the wrapper.
        return self._tau_table.at(int(round(info["time"] / self._tau_table.dt)))

    def _env_action(self, action: Any) -> Any:
        if not self._tau_on_input:
            return action
        # eq. (48): tau is added to the control input, in deg, before the env's clipping.
        try:
            a0, a1 = float(action[0]), float(action[1])
        except (TypeError, IndexError, ValueError):
            return action  # let the env raise its own clear error
        if np.shape(action) != (2,):
            return action
        tau = self._tau
        return np.array([min(1.0, max(-1.0, a0)) + tau[0] / self._limits[0], min(1.0, max(-1.0, a1)) + tau[1] / self._limits[1]])

    def _update_estimator(self, info: dict) -> None:
        self._tau = self._tau_at(info)
        self.estimator.step(
            info["measurement"][None], u=info["applied_action"][None], x_d=info["reference"][None],
            tau=self._tau[None], adapt=self.training,
        )  # fmt: skip
        self._pe.update(self.estimator.regressor)

    def _estimator_info(self) -> dict[str, Any]:
        return {
            "theta_std": self.theta_std,
            "error": self.estimator.error[0],
            "pe_level": float(self._pe.level[0]),
            "tau": np.array(self._tau, dtype=float),
        }

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step the env and the estimator; with ``refine="episode_end"`` refine at the episode's end."""
        obs, reward, terminated, truncated, info = super().step(action)
        if (terminated or truncated) and self.refine_mode == "episode_end":
            info["refine_cost"] = self.refine()
            obs = self._finish(info)[0]  # the refined theta_hat in the last observation and info
        return obs, reward, terminated, truncated, info

    def refine(self) -> float:
        """Replace ``theta_hat`` by the batch output-error estimate of this episode so far.

        Needs ``refine="episode_end"`` at construction (which records the episode). Returns the
        fit's weighted least-squares cost; the recursive estimate is kept when the fit is not
        consistent with the noise level.

        Raises
        ------
        ValueError
            If the wrapper does not record the episode (``refine="never"``).
        """
        if self.refine_mode == "never":
            raise ValueError('`refine()` needs CLOEWrapper(..., refine="episode_end"), which records the episode')
        return float(self.estimator.refine()[0])

    # -- persistence ---------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Save what was learned (``theta_hat``, its covariance, case and law) to an ``.npz`` file."""
        np.savez(path, case=self.case, law=self.law, **self.estimator.learned_state())

    def load(self, path: str | os.PathLike) -> None:
        """Load a file written by :meth:`save`; the case and law must match.

        Raises
        ------
        ValueError
            If the file was saved by a wrapper of another case or law.
        """
        with np.load(path, allow_pickle=False) as data:
            if str(data["case"]) != self.case or str(data["law"]) != self.law:
                raise ValueError(
                    f"`path` holds case {str(data['case'])!r} / law {str(data['law'])!r}; this wrapper is "
                    f"case {self.case!r} / law {self.law!r}"
                )
            self.estimator.load_learned_state({k: data[k] for k in data.files if k not in ("case", "law")})
