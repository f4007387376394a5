"""``CLOEWrapper``: the CLOE estimator of Perrusquia & Guo (2023) as a Gymnasium wrapper."""

from __future__ import annotations

import math
import os
from typing import Any, Final

import gymnasium as gym
import numba
import numpy as np

from estimators.cases import DEFAULT_LAW, get_case, make_estimator
from estimators.cloe_kernels import physical_rpem_step
from estimators.excitation import Excitation, get_excitation
from estimators.cloe import REFINE_PRIOR_STD
from estimators.pe_monitor import PEMonitor, window_add_finite
from estimators.fit_guard import FitGuard
from estimators.refinement import OnlineRefinement
from estimators.wrapper_base import (
    EstimatorWrapper, _divergence_reason, _pack_observation, env_noise_covariance, episode_start_mode, load_learned, save_learned,
)  # fmt: skip
from f16_env.references import TabulatedSignal

__all__ = ["CLOEWrapper", "default_excitation"]

_NOISE_FLOOR: Final = 1e-6  # R used by the estimator when the env is noise-free (R = 0)
_REFINE_MODES: Final = ("never", "episode_end")
IDENTIFY_MODES: Final = ("recursive", "global")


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

    ``reset()`` clears the estimated model, the filters and the PE window; what ``theta_hat``
    carries into the next episode is ``episode_start``'s: by default its covariance too where the
    aircraft does not change between episodes, and only the estimate, its covariance opened
    again, where the env draws an aircraft per reset (``theta_spread``). A seeded
    ``reset(seed=...)`` or ``reset(options={"reset_estimator": True})`` starts the experiment
    over (call :meth:`load` after a seeded reset). With ``training = False`` the estimate is
    frozen (the model still runs, and no end-of-episode refinement replaces it). :meth:`save` /
    :meth:`load` keep what was learned.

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
        R assumed by the estimator; default the env's (plus 1e-6 I, with a warning, for a
        noise-free env).
    pe_window : float
        Window T of the PE level, s (the seed uses 5 s).
    refine : {"never", "episode_end"}
        ``"episode_end"`` (case E with a least-squares law): when the episode ends, replace
        ``theta_hat`` by the batch output-error (maximum-likelihood) estimate of the flight
        (:meth:`estimators.cloe.CLOEEstimator.refine`, warm-started at the recursive estimate and
        kept only if its fit is consistent with the noise). This is the configuration that reaches
        the Cramer-Rao bound (BENCHMARKS.md); it costs seconds per 100 s episode (4-9 s, about
        3 s more with the continuation candidate, BENCHMARKS.md §11b), so it is off
        by default. :meth:`refine` does the same on demand.
    identify : {"recursive", "global"}
        How ``theta_hat`` is found during the flight (case E with a least-squares law).
        ``"recursive"`` (default): the recursive law alone, the cheapest; it ends near, not at, the
        maximum-likelihood estimate (the output-error cost has local minima; BENCHMARKS.md §11).
        ``"global"``: also the output-error fit of the data so far, every ``period_s`` (2 s) from
        10 s on, spread over the steps (:class:`estimators.refinement.OnlineRefinement`, a fixed
        amount of work per step); each accepted fit is loaded into the recursive law, which
        continues from it. Online (data up to t only), but a step costs more (BENCHMARKS.md §11).
        A loaded fit whose output errors become less likely than those of the recursive law run
        alone beside it is rolled back (:attr:`fit_guard`, :class:`estimators.fit_guard.FitGuard`;
        ``identify_kwargs={"guard_threshold": math.inf}`` turns that off).
    identify_kwargs : dict, optional
        Arguments of :class:`estimators.refinement.OnlineRefinement` (``first_s``, ``period_s``,
        ``work_per_step``, ...) for ``identify="global"``.
    episode_start : {"auto", "continue", "reopen", "restart"}
        What ``theta_hat`` carries into an unseeded episode
        (:func:`estimators.wrapper_base.episode_start_mode`): ``"continue"`` the estimate and its
        covariance, ``"reopen"`` the estimate with the covariance opened to its initial width,
        ``"restart"`` neither. ``"auto"`` (default): ``"continue"`` for a fixed aircraft,
        ``"reopen"`` where the env's ``theta_spread`` draws one per reset (BENCHMARKS.md §4b).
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
        identify: str = "recursive",
        identify_kwargs: dict | None = None,
        episode_start: str = "auto",
        **gains: Any,
    ) -> None:
        preset = get_case(case)
        episode_start = episode_start_mode(episode_start, getattr(getattr(env.unwrapped, "config", None), "theta_spread", None))
        if refine not in _REFINE_MODES:
            raise ValueError(f"`refine` must be one of {list(_REFINE_MODES)}, got {refine!r}")
        if identify not in IDENTIFY_MODES:
            raise ValueError(f"`identify` must be one of {list(IDENTIFY_MODES)}, got {identify!r}")
        if identify_kwargs and identify != "global":
            raise ValueError(f'`identify_kwargs` needs identify="global", got identify={identify!r}')
        for option, value in (("refine", refine), ("identify", identify)):
            if value in ("never", "recursive"):
                continue
            if law not in ("rpem", "rls"):
                raise ValueError(f"`{option}`={value!r} needs a least-squares law ('rpem' or 'rls'), got law={law!r}")
            if option == "identify" and case != "E":
                raise ValueError(f'`identify="global"` fits the physical model of case E, got case={case!r}')
            gains["record"] = True
        base = env.unwrapped
        for attribute in ("dt", "noise_cov", "g_sign", "action_limits"):
            if not hasattr(base, attribute):
                raise ValueError(f"`env` must be an F16Lateral-v0 env (it has no `{attribute}`), got {base}")
        # the least-squares laws weight by R^-1: a noise-free env's R gets a floor (with a warning)
        r = env_noise_covariance(env, floor=_NOISE_FLOOR, estimator="CLOE estimator") if noise_cov is None else noise_cov
        estimator = make_estimator(case, law=law, dt=base.dt, g_sign=base.g_sign, noise_cov=r, **gains)
        self._excitation = self._make_excitation(preset.tau_site, preset.tau_dim, excitation, excitation_kwargs)
        super().__init__(
            env, observation=observation, n_params=estimator.n_params, theta_bound=1e3,
            case=case, law=law, excitation=excitation, excitation_kwargs=excitation_kwargs,
            noise_cov=noise_cov, pe_window=pe_window, refine=refine, identify=identify,
            identify_kwargs=identify_kwargs, episode_start=episode_start, **gains,
        )  # fmt: skip
        self.refine_mode: Final = refine
        self.episode_start: Final = episode_start
        self.identify: Final = identify
        self.refinement: OnlineRefinement | None = None
        if identify == "global":
            self.refinement = OnlineRefinement(
                dt=base.dt, noise_cov=estimator.noise_cov, g_sign=base.g_sign, theta0=estimator.theta0,
                prior_std=REFINE_PRIOR_STD, **(identify_kwargs or {}),
            )  # fmt: skip
        # identify="global" loading its fits: the recursive law alone beside them, to roll one back
        self.fit_guard: FitGuard | None = None
        if self.refinement is not None and self.refinement.feed_back and math.isfinite(self.refinement.guard_threshold):
            shadow = make_estimator(case, law=law, dt=base.dt, g_sign=base.g_sign, noise_cov=r, **{**gains, "record": False})
            self.fit_guard = FitGuard(shadow, dt=base.dt, threshold=self.refinement.guard_threshold, window_s=self.refinement.guard_window_s)
        self.case: Final = case
        self.law: Final = law
        self.estimator = estimator
        self._tau_on_input: Final = preset.tau_site == "input"
        self._limits = np.asarray(base.action_limits, dtype=float)
        self._pe = PEMonitor(1, estimator.n_params, window=pe_window, dt=base.dt, n_out=4, store_regressor=False)
        self._tau_table = TabulatedSignal(self._excitation, base.dt)
        p = estimator.n_params
        self._tau_units = np.zeros(2)  # tau of the next action in action units (_env_action)
        self._last_finite = np.zeros(4 + p)  # the last finite [x_hat, theta_hat] (returned after a divergence)
        self._n_out = 9 + 2 * p + preset.tau_dim
        self._n_obs = 8 + p
        self._out_slices = (slice(0, 4), slice(4, 4 + p), slice(4 + p, 4 + 2 * p), slice(4 + 2 * p, 8 + 2 * p), 8 + 2 * p, slice(9 + 2 * p, None))
        # the gradient laws' theta_std is a pseudo-inverse of the information, computed in Python
        self._std_in_kernel: Final = estimator._law.covariance != "information"
        # case E with the default law, the configuration most steps run: one compiled call a step
        self._one_call: Final = estimator._steps_by_physical_rpem_row and estimator._chooser is None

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
        if self._reports_fit:
            return self.refinement.fit.theta.copy()
        return self.estimator.theta_hat[0]

    @property
    def theta_std(self) -> np.ndarray:
        """Standard errors of ``theta_hat``, (p,)."""
        if self._reports_fit:
            return self.refinement.theta_std
        return self.estimator.theta_std[0]

    @property
    def _loads_fit(self) -> bool:
        """The accepted fit is to be loaded: the refinement's gate, and the guard's after a rollback."""
        refinement, guard = self.refinement, self.fit_guard
        return refinement is not None and refinement.loads_fit and (guard is None or guard.allows(refinement.n_determined))

    @property
    def _reports_fit(self) -> bool:
        """``identify="global"`` with an accepted fit that is not loaded (``feed_back=False``,
        ``load_min_determined`` not reached yet, or no more determined than a fit the guard rolled
        back): ``theta_hat`` is the fit."""
        return self.refinement is not None and self.refinement.fit is not None and not self._loads_fit

    @property
    def excitation(self) -> Excitation:
        """The excitation signal tau."""
        return self._excitation

    def _reset_estimator(self, info: dict, *, reset_parameters: bool) -> None:
        reset_parameters = reset_parameters or self.episode_start == "restart"
        # "reopen": the last estimate (the fit where that is what the agent saw) starts a wide covariance
        reopen_at = self.theta_hat.copy() if self.episode_start == "reopen" and not reset_parameters else None
        self._excitation.reset(self.env.unwrapped.np_random)
        self._tau_table.clear()
        max_steps = getattr(self.spec, "max_episode_steps", None)
        if max_steps:  # the record sized now, not doubled (a copy of the flight) in a step
            self.estimator.reserve_record(max_steps + 1)
        if self.refinement is not None:
            self.refinement.reset()
            if self.fit_guard is not None:
                self.fit_guard.reset()
            if max_steps:  # the online fit's 1 ms step budget (issue #11): no step tabulates
                self.refinement.reserve(max_steps + 1)
                self._tau_table.prefill(max_steps + 1)
                if hasattr(self.env.unwrapped, "tabulate_reference"):
                    self.env.unwrapped.tabulate_reference(max_steps + 1)
        tau = self._tau_at(info)
        self.estimator.reset(
            info["measurement"][None], x_d=info["reference"][None], tau=tau[None], reset_theta=reset_parameters or reopen_at is not None,
            theta0=reopen_at,
        )  # fmt: skip
        if self._tau_on_input:
            self._tau_units[:] = tau / self._limits  # added to the next action (_env_action)
        self._pe.reset()

    def _prepare_kernel_clone(self) -> None:
        """The throwaway copy arms its fit guard, so that the shadow's step (first called when a
        fit is loaded, mid-flight) is loaded at reset too."""
        if self.fit_guard is not None:
            self.fit_guard.arm(self.estimator, 0, 0)

    def _tau_at(self, info: dict) -> np.ndarray:
        """The excitation at ``info["time"]``; tabulates the next chunk when needed.

        The excitation is tabulated on the env's grid: a closed-form multi-sine per step costs
        more than the rest of the wrapper.
        """
        table = self._tau_table
        return table.at(int(round(info["time"] / table.dt)))

    def _env_action(self, action: Any) -> Any:
        """eq. (48): the agent's action clipped to [-1, 1] plus tau (in action units, ``_tau_units``).

        Anything but two finite numbers is passed on as it is, for the env to raise its own clear
        error. In Python floats: cheaper than a compiled call (which boxes a new array) for two
        numbers.
        """
        if not self._tau_on_input:
            return action
        try:
            values = action if type(action) is np.ndarray and action.dtype.kind == "f" else np.asarray(action, dtype=np.float64)
            a0, a1 = values.tolist()  # ValueError unless two entries
            if not (-math.inf < a0 < math.inf and -math.inf < a1 < math.inf):
                return action
        except (TypeError, ValueError):
            return action
        t0, t1 = self._tau_units.tolist()
        a0 = 1.0 if a0 > 1.0 else (-1.0 if a0 < -1.0 else a0)
        a1 = 1.0 if a1 > 1.0 else (-1.0 if a1 < -1.0 else a1)
        return np.array((a0 + t0, a1 + t1))

    def _update_estimator(self, info: dict) -> None:
        self._estimate(info)  # the base class's hook; this wrapper fuses it with the observation

    def _estimate(self, info: dict) -> tuple[Any, int]:
        """Absorb one env step and build the observation; returns it and the divergence status."""
        est = self.estimator
        z, u, x_d = info["measurement"], info["applied_action"], info["reference"]
        if not (_is_row(z, 4) and _is_row(u, 2) and _is_row(x_d, 4)):  # not the env's own arrays
            z, u, x_d = (_as_row(info, key, size) for key, size in (("measurement", 4), ("applied_action", 2), ("reference", 4)))
        z, u, x_d = z[None], u[None], x_d[None]
        if self._one_call:  # case E, default law: the step and the observation in one compiled call
            obs, out = np.empty(self._n_obs, dtype=np.float32), np.empty(self._n_out)
            table = self._tau_table
            for _ in range(2):  # -1: tau's table does not reach this step (nothing changed): tabulate it
                status = _case_e_rpem_step(
                    est.config, est.state, est.reset_times, z, u, x_d, float(info["time"]), table._values, table._start,
                    table.dt, self.training, self._pe.window_state, self._pe.scale, self._limits, self._tau_units,
                    self._high, self._last_finite, obs, out,
                )  # fmt: skip
                if status >= 0:
                    break
                self._tau_at(info)
            else:
                raise RuntimeError(f"the excitation table does not reach t = {info['time']} s (info['time'])")
            if est.record:
                est._append(z, u)
                self._refine_online(z, u, x_d, info)
            return self._publish(info, obs, out), status
        tau = self._tau_at(info)[None]
        est._advance(z, u, x_d, tau, self.training)  # the estimator's step (validated above)
        if est.record:
            est._append(z, u)
            self._refine_online(z, u, x_d, info)
        return self._observe(info, tau, update_window=True)

    def _refine_online(self, z: np.ndarray, u: np.ndarray, x_d: np.ndarray, info: dict) -> None:
        """``identify="global"``: this step's share of the online fit; load an accepted one.

        With a fit loaded, the guard first steps the recursive law alone on the same data
        (``z``, ``u``, ``x_d`` of shape (1, .), the step the estimator has just absorbed) and rolls
        the fit back if the law alone predicts the flight better (:class:`FitGuard`).
        """
        refinement = self.refinement
        if refinement is None or not self.training:
            return
        est, guard = self.estimator, self.fit_guard
        if guard is not None and guard.armed:
            guard.step(est, 0, z, u, x_d, self._tau_at(info)[None], adapt=True, time=float(info["time"]))
        n = est._rec_n
        if refinement.step(est._rec_z[:n, 0], est._rec_u[: n - 1, 0], est._theta[0]) and self._loads_fit:
            if guard is not None:
                guard.arm(est, 0, refinement.n_determined)
            est.load_fit(0, refinement.fit.theta, refinement.fit.covariance[: est.n_params, : est.n_params])

    def _finish(self, info: dict) -> tuple[Any, str]:
        obs, status = self._observe(info, self._tau_at(info)[None], update_window=False)
        return obs, _divergence_reason(status)

    def _observe(self, info: dict, tau: np.ndarray, *, update_window: bool) -> tuple[Any, int]:
        """The PE window (eq. 49), the observation and the info entries, in one compiled call."""
        obs, out = np.empty(self._n_obs, dtype=np.float32), np.empty(self._n_out)
        tau_units = self._tau_units if self._tau_on_input else _NO_UNITS
        status = _observe(
            self.estimator.state, self._pe.window_state, self._pe.scale, update_window, tau[0], self._limits,
            tau_units, self._high, self._last_finite, obs, out,
        )  # fmt: skip
        return self._publish(info, obs, out), status

    def _publish(self, info: dict, obs: np.ndarray, out: np.ndarray) -> Any:
        """Put the estimator's outputs (slices of ``out``, fresh every step) into ``info``; the observation."""
        s_x, s_theta, s_std, s_err, i_pe, s_tau = self._out_slices
        if not self._std_in_kernel:
            out[s_std] = self.estimator.theta_std[0]
        if self._reports_fit:
            refinement = self.refinement
            out[s_theta] = refinement.fit.theta
            out[s_std] = refinement.theta_std
            high = self._high[8:]
            obs[8:] = np.clip(refinement.fit.theta, -high, high)
        info["x_hat"] = out[s_x]
        info["theta_hat"] = out[s_theta]
        info["theta_std"] = out[s_std]
        info["error"] = out[s_err]
        info["pe_level"] = out.item(i_pe)
        info["tau"] = out[s_tau]
        if self.observation_mode == "flat":
            return obs
        return {"x_hat": obs[:4], "reference": obs[4:8], "theta_hat": obs[8:]}  # _split_observation, inlined

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step the env and the estimator; with ``refine="episode_end"`` refine at the episode's end."""
        # The base class's step with its hooks inlined (the hot path of every wrapped env step).
        _, reward, terminated, truncated, info = self.env.step(self._env_action(action))
        obs, status = self._estimate(info)
        if status and not terminated:
            terminated = True
            info["termination_reason"] = _divergence_reason(status)
        if (terminated or truncated) and self.refine_mode == "episode_end" and self.training:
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
        save_learned(path, self.case, self.law, self.estimator)

    def load(self, path: str | os.PathLike) -> None:
        """Load a file written by :meth:`save`; the case and law must match.

        With ``episode_start="reopen"`` (the default where the env draws an aircraft per reset)
        only the estimate is loaded, its covariance the initial one: the file describes another
        aircraft, as the last episode's estimate does.

        Raises
        ------
        ValueError
            If the file was saved by a wrapper of another case or law.
        """
        load_learned(path, self.case, self.law, self.estimator)
        if self.episode_start == "reopen":
            self.estimator.reset_theta(self.estimator.theta_hat.copy())


# ---- the wrapper's observation in one compiled call (batch of one) -------------------------
_NO_UNITS: Final = np.zeros(2)  # where tau is not on the input: written, never read


def _is_row(value: Any, size: int) -> bool:
    """Whether ``value`` is already a float64 array of ``size`` entries (the env's own info arrays)."""
    return type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,)


def _as_row(info: dict, key: str, size: int) -> np.ndarray:
    """``info[key]`` as a float64 array of ``size`` entries, or a ValueError naming the key."""
    arr = np.asarray(info[key], dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f"info[{key!r}] must have {size} entries, got shape {arr.shape}")
    return arr


@numba.njit(cache=True)
def _case_e_rpem_step(config, state, reset_times, z, u, x_d, time, tau_table, table_start, dt, adapt, window, scale, limits, tau_units, high, last_finite, obs, out):
    """Case E's estimator step (:func:`estimators.cloe_kernels.physical_rpem_step`, the applied
    input as the basis input, tau on the input, read from its table at ``time``) and
    :func:`_observe`, in one call: a compiled call from Python costs about what the step's
    arithmetic does, and a single env pays it at every step. Returns :func:`_observe`'s status,
    or -1 (nothing changed) when the table (from step ``table_start``) does not reach ``time``."""
    k = int(math.floor(time / dt + 0.5)) - table_start  # the step index, as round(time / dt)
    if not 0 <= k < tau_table.shape[0]:
        return -1
    tau = tau_table[k : k + 1]
    physical_rpem_step(config, state, u, False, reset_times, z, np.zeros((1, 4)), x_d, tau, adapt)
    return _observe(state, window, scale, True, tau[0], limits, tau_units, high, last_finite, obs, out)


@numba.njit(cache=True)
def _observe(state, window, scale, update_window, tau, limits, tau_units, high, last_finite, obs, out):
    """The PE window (eq. 49; a non-finite regressor is skipped) and :func:`observe_row` of the
    wrapper's one row."""
    if update_window:
        window_add_finite(window[0], state[0].phi, scale)
    return observe_row(state[0], window[0], tau, limits, tau_units, high, last_finite, obs, out)


@numba.njit(cache=True)
def observe_row(row, window_row, tau, limits, tau_units, high, last_finite, obs, out):
    """One row's ``tau`` in action units, ``obs`` (float32, clipped to the box) and ``out``.

    ``row`` is a record of the estimator's state, ``window_row`` of its PE window. ``out`` (its
    slices become the info entries) is ``[x_hat (4), theta_hat (p), theta_std (p), error (4),
    pe_level (1), tau (m)]``; ``last_finite`` holds the last finite ``[x_hat, theta_hat]``.
    Returns 0, or 1 (2) when ``x_hat`` (``theta_hat``) was not finite: the last finite one is
    returned instead. Shared by :class:`CLOEWrapper` and
    :class:`estimators.vector_cloe.CLOEVectorWrapper` (one call per row).
    """
    p = row.theta.shape[0]
    for j in range(2):  # eq. (48): tau is added to the next action, in action units
        tau_units[j] = tau[j] / limits[j] if tau.shape[0] == 2 else 0.0
    for j in range(4):
        out[j] = row.y[j] - row.tau_measurement[j]  # (25)
    for k in range(p):
        out[4 + k] = row.theta[k]
    bad_x = bad_theta = False
    for j in range(4):
        if not math.isfinite(out[j]):
            bad_x = True
    for k in range(p):
        if not math.isfinite(out[4 + k]):
            bad_theta = True
    for i in range(4 + p):  # keep the last finite estimate
        if (bad_x and i < 4) or (bad_theta and i >= 4):
            out[i] = last_finite[i]
        last_finite[i] = out[i]
    q = row.P.shape[0]
    off = q - p  # 4 when P is the joint covariance of [y, Theta]
    for k in range(p):  # sqrt(diag(P_Theta)), capped as CLOEEstimator.theta_std (the gradient laws overwrite it)
        out[4 + p + k] = min(math.sqrt(max(row.P[off + k, off + k], 0.0)), 1e6)
    for j in range(4):
        out[4 + 2 * p + j] = row.e[j]
    out[8 + 2 * p] = window_row.sum
    for j in range(tau.shape[0]):
        out[9 + 2 * p + j] = tau[j]
    _pack_observation(out[0:4], row.x_d, out[4 : 4 + p], high, obs)  # finite by now
    return 1 if bad_x else (2 if bad_theta else 0)
