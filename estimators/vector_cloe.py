"""``CLOEVectorWrapper``: the CLOE estimator over every row of the native vector env at once."""

from __future__ import annotations

import os
import time
from typing import Any, Final

import numba
import numpy as np
from gymnasium.vector import VectorEnv

from estimators.cases import DEFAULT_LAW, get_case, make_estimator
from estimators.cloe_kernels import physical_rpem_row
from estimators.cloe_wrapper import CLOEWrapper, observe_row
from estimators.excitation import Excitation
from estimators.pe_monitor import PEMonitor, window_add_finite
from estimators.vector_base import EstimatorVectorWrapper, Mask, vector_env_config
from estimators.wrapper_base import episode_start_mode, load_learned, noise_floor, save_learned
from estimators.vector_excitation import ExcitationRows
from f16_env.simulation import KernelChooser

__all__ = ["CLOEVectorWrapper"]

_NOISE_FLOOR: Final = 1e-6  # R used by the estimator when the env is noise-free (as CLOEWrapper)


class CLOEVectorWrapper(EstimatorVectorWrapper):
    """The CLOE estimate ``x_hat`` and ``theta_hat`` of every row of a vector env, in one batch.

    Row ``i`` behaves as :class:`~estimators.CLOEWrapper` on one env: each step passes the
    agent's action (for case E with the row's excitation ``tau`` added to it, eq. 48) to the
    env, and one :class:`~estimators.cloe.CLOEEstimator` over all rows absorbs the applied
    inputs and new measurements of every row (eq. 10, 14, 16, 25 and the update law). The
    observation, ``infos["x_hat"]`` (N, 4), ``"theta_hat"``, ``"theta_std"`` (N, p), ``"error"``
    (N, 4), ``"pe_level"`` (N,) and ``"tau"`` (N, m) are the single wrapper's, batched (see
    :mod:`estimators.vector_base`).

    A row that starts a new episode (an autoreset) restarts its estimated model, filters and PE
    window from its first measurement, and draws its excitation's random part from the env's
    ``np_random`` (rows in order); what its ``theta_hat`` carries into the episode is
    ``episode_start``'s (by default the estimate and its covariance for a fixed aircraft, the
    estimate with its covariance opened again where ``theta_spread`` draws one per reset). The dummy
    transition of a ``NEXT_STEP`` autoreset is not absorbed. ``reset(seed=...)`` or
    ``reset(options={"reset_estimator": True})`` restarts every row's parameters. With
    ``training = False`` the estimates are frozen. :meth:`save` / :meth:`load` keep what every
    row learned.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        The native ``F16Lateral-v0`` vector env (``gym.make_vec(..., vectorization_mode=
        "vector_entry_point")``), NEXT_STEP or SAME_STEP autoreset.
    case, law, excitation, excitation_kwargs, observation, noise_cov, pe_window, episode_start
        As :class:`~estimators.CLOEWrapper`.
    **gains
        Keyword arguments of :func:`estimators.cases.make_estimator` (not ``record``: the
        end-of-episode refinement is a single-wrapper feature).

    Raises
    ------
    ValueError
        On an unknown case, law or excitation, invalid gains, ``record`` in ``gains``, or an env
        that is not the native vector env.

    Notes
    -----
    With a gradient law (``"gradient"``, ``"normalized_gradient"``), ``theta_std`` comes from a
    pseudo-inverse refreshed every 0.5 s of the batch's clocks
    (:attr:`estimators.cloe.CLOEEstimator.theta_std`), so it may refresh at other steps than a
    single wrapper's; every other output is row ``i``'s single-wrapper value.

    Examples
    --------
    >>> import gymnasium as gym, f16_env
    >>> envs = gym.make_vec("F16Lateral-v0", num_envs=3, vectorization_mode="vector_entry_point")
    >>> envs = CLOEVectorWrapper(envs, observation="flat")
    >>> obs, infos = envs.reset(seed=0)
    >>> obs.shape, infos["theta_hat"].shape
    ((3, 30), (3, 22))
    """

    def __init__(
        self,
        envs: VectorEnv,
        *,
        case: str = "E",
        law: str = DEFAULT_LAW,
        excitation: str | Excitation | None = None,
        excitation_kwargs: dict | None = None,
        observation: str = "dict",
        noise_cov: Any = None,
        pe_window: float = 5.0,
        episode_start: str = "auto",
        **gains: Any,
    ) -> None:
        preset = get_case(case)
        for option in ("record", "refine", "identify", "identify_kwargs"):
            if option in gains:  # the batch fits of a recorded flight run per aircraft, in CLOEWrapper
                raise ValueError(f"`{option}` is not a CLOEVectorWrapper option (refinement and identify='global' need CLOEWrapper), got {option}={gains[option]!r}")
        config = vector_env_config(envs)
        episode_start = episode_start_mode(episode_start, getattr(config, "theta_spread", None))
        r = noise_floor(config.noise_cov, floor=_NOISE_FLOOR, estimator="CLOE estimator") if noise_cov is None else noise_cov
        n = envs.num_envs
        estimator = make_estimator(case, law=law, n_batch=n, dt=config.dt, g_sign=config.g_sign, noise_cov=r, **gains)
        template = CLOEWrapper._make_excitation(preset.tau_site, preset.tau_dim, excitation, excitation_kwargs)
        super().__init__(
            envs, observation=observation, n_params=estimator.n_params, theta_bound=1e3,
            case=case, law=law, excitation=excitation, excitation_kwargs=excitation_kwargs,
            noise_cov=noise_cov, pe_window=pe_window, episode_start=episode_start, **gains,
        )  # fmt: skip
        self.episode_start: Final = episode_start
        self.case: Final = case
        self.law: Final = law
        self.estimator = estimator
        self.dt: Final = float(config.dt)
        self._excitation = template
        self._tau_rows = ExcitationRows(template, n, config.dt)
        self._tau_on_input: Final = preset.tau_site == "input"
        self._limits = np.ascontiguousarray(config.action_limits, dtype=np.float64)
        p = estimator.n_params
        self._pe = PEMonitor(n, p, window=pe_window, dt=config.dt, n_out=4, store_regressor=False)
        self._tau_units = np.zeros((n, 2))  # tau of the next action in action units (_env_actions)
        self._out = np.zeros((n, 9 + 2 * p + preset.tau_dim))  # [x_hat, theta_hat, theta_std, error, pe_level, tau] per row
        self._no_skip = np.zeros(n, dtype=bool)
        # the gradient laws' theta_std is a pseudo-inverse of the information, computed in Python
        self._std_in_kernel: Final = estimator._law.covariance != "information"
        # The default law on the physical basis with the applied input (case E): the estimator's
        # step, the PE window and the observation in one pass over the rows (_absorb_and_observe_rows).
        self._one_pass: Final = estimator._steps_by_physical_rpem_row
        self._absorb_all = np.ones(n, dtype=bool)
        # tau at the site it is not on: none (measurement-site rows are 4 wide, input-site rows 2)
        self._no_tau = np.zeros((n, 4 if self._tau_on_input else 2))
        self._chooser = KernelChooser() if estimator.parallel is None else None

    # -- estimator hooks -----------------------------------------------------------------------
    @property
    def x_hat(self) -> np.ndarray:
        """Denoised states x_hat = y - tau (eq. 25), (N, 4)."""
        return self.estimator.x_hat

    @property
    def theta_hat(self) -> np.ndarray:
        """Parameter estimates, (N, p)."""
        return self.estimator.theta_hat

    @property
    def theta_std(self) -> np.ndarray:
        """Standard errors of ``theta_hat``, (N, p)."""
        return self.estimator.theta_std

    @property
    def excitation(self) -> Excitation:
        """The excitation signal tau (every row's template; each row draws its own random part)."""
        return self._excitation

    def _steps(self, info: dict) -> np.ndarray:
        return np.rint(np.asarray(info["time"], dtype=np.float64) / self.dt).astype(np.int64)

    def _reset_rows(self, info: dict, rows: Mask, *, reset_parameters: bool) -> None:
        self._tau_rows.reset(rows, self.env.np_random)
        tau = self._tau_rows.at(self._steps(info))
        reset_parameters = reset_parameters or self.episode_start == "restart"
        # "reopen": each row's last estimate starts a wide covariance (the row flies another aircraft)
        reopen_at = self.estimator.theta_hat.copy() if self.episode_start == "reopen" and not reset_parameters else None
        self.estimator.reset(
            info["measurement"], x_d=info["reference"], tau=tau, reset_theta=reset_parameters or reopen_at is not None,
            theta0=reopen_at, rows=rows,
        )  # fmt: skip
        if self._tau_on_input:
            self._tau_units[rows] = tau[rows] / self._limits  # added to the next action (_env_actions)
        self._pe.reset(rows)

    def _update_rows(self, info: dict, skip: Mask | None) -> None:
        est = self.estimator
        tau = self._tau_rows.at(self._steps(info))
        kept = None if skip is None else est.state[skip].copy()  # the dummy transition's rows
        est.step(info["measurement"], u=info["applied_action"], x_d=info["reference"], tau=tau, adapt=self.training)
        if kept is not None:
            est.state[skip] = kept
        _window_rows(est.state, self._pe.window_state, self._pe.scale, self._no_skip if skip is None else skip)

    def _update_and_observe(self, info: dict, skip: Mask | None, obs: np.ndarray) -> None:
        """The estimator's step, the PE window and the observation of every row in one compiled
        pass (:func:`_absorb_and_observe_rows`; the same numbers as :meth:`_update_rows` then
        :meth:`_observe`): each row's 22 KB record is read once a step, while it is in cache."""
        if not self._one_pass:
            super()._update_and_observe(info, skip, obs)
            return
        est = self.estimator
        tau = self._tau_rows.at(self._steps(info))
        z = est._batch("z_next", info["measurement"], 4)
        u = est._batch("u", info["applied_action"], 2)
        x_d = est._batch("x_d", info["reference"], 4)
        tau_input, tau_measurement = (tau, self._no_tau) if self._tau_on_input else (self._no_tau, tau)
        absorb = self._absorb_all if skip is None else ~skip
        parallel = self._chooser.choose(self.num_envs) if self._chooser is not None else bool(est.parallel)
        start = time.perf_counter()
        kernel = _absorb_and_observe_rows_parallel if parallel else _absorb_and_observe_rows
        kernel(est.config, est.state, est.reset_times, (u, z, x_d, tau_measurement, tau_input), absorb, self.training,
               (self._pe.window_state, self._pe.scale), (tau, self._limits, self._high),
               (self._last_finite, self._status, obs, self._out, self._tau_units))  # fmt: skip
        if self._chooser is not None:
            self._chooser.record(parallel, time.perf_counter() - start)

    def _env_actions(self, actions: Any) -> Any:
        """eq. (48): every row's action clipped to [-1, 1] plus its tau (in action units).

        Anything but a finite (N, 2) array is passed on as it is, for the env to raise its own
        clear error.
        """
        if not self._tau_on_input:
            return actions
        values = np.asarray(actions, dtype=np.float64) if not isinstance(actions, np.ndarray) or actions.dtype.kind == "f" else actions
        if values.shape != self._tau_units.shape or values.dtype.kind != "f" or not np.isfinite(values).all():
            return actions
        return np.clip(values, -1.0, 1.0) + self._tau_units

    def _observe(self, info: dict, rows: Mask, obs: np.ndarray) -> None:
        """The observation and the info entries of ``rows``, in one compiled call (eq. 25, 49)."""
        tau = self._tau_rows.at(self._steps(info))
        _observe_rows(self.estimator.state, self._pe.window_state, rows, tau, self._limits,
                      self._high, self._last_finite, self._status, obs, self._out, self._tau_units)  # fmt: skip
        if not self._std_in_kernel:
            p = self.n_params
            self._out[rows, 4 + p : 4 + 2 * p] = self.estimator.theta_std[rows]

    def _estimator_info(self) -> dict[str, np.ndarray]:
        p, out = self.n_params, self._out
        return {
            "theta_std": out[:, 4 + p : 4 + 2 * p].copy(),
            "error": out[:, 4 + 2 * p : 8 + 2 * p].copy(),
            "pe_level": out[:, 8 + 2 * p].copy(),
            "tau": out[:, 9 + 2 * p :].copy(),
        }

    # -- persistence ---------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Save what every row learned (``theta_hat``, its covariance, case and law) to an ``.npz`` file."""
        save_learned(path, self.case, self.law, self.estimator)

    def load(self, path: str | os.PathLike) -> None:
        """Load a file written by :meth:`save` (same case, law and number of rows).

        With ``episode_start="reopen"`` only the estimates are loaded, each row's covariance the
        initial one (as :meth:`estimators.CLOEWrapper.load`).

        Raises
        ------
        ValueError
            If the file was saved by a wrapper of another case or law, or with other rows.
        """
        load_learned(path, self.case, self.law, self.estimator)
        if self.episode_start == "reopen":
            self.estimator.reset_theta(self.estimator.theta_hat.copy())


@numba.njit(cache=True)
def _window_rows(state, window, scale, skip):
    """The PE window of eq. (49) of every row but ``skip``; a non-finite regressor is skipped."""
    for i in range(state.shape[0]):
        if not skip[i]:
            window_add_finite(window[i], state[i].phi, scale)


@numba.njit(cache=True)
def _absorb_and_observe_row_of(config, state, i, reset_times, step_inputs, absorb, adapt, pe, observation_inputs, outputs):
    """Row ``i`` of the one-pass step: unless ``absorb[i]`` is False (a NEXT_STEP autoreset's
    dummy transition), :func:`estimators.cloe_kernels.physical_rpem_row` (eq. 10, 16, 25 and the
    ``rpem`` update) and the PE window of eq. (49); then :func:`observe_row`.

    ``step_inputs = (u, z_next, x_d_next, tau_measurement_next, tau_input_next)``, ``pe = (window,
    scale)``, ``observation_inputs = (tau, limits, high)``, ``outputs = (last_finite, status, obs,
    out, tau_units)``: the arguments of the two calls, by row.
    """
    u, z_next, x_d_next, tau_measurement_next, tau_input_next = step_inputs
    window, scale = pe
    tau, limits, high = observation_inputs
    last_finite, status, obs, out, tau_units = outputs
    row = state[i]
    if absorb[i]:
        physical_rpem_row(config[0], row, u[i], False, reset_times, z_next[i], tau_measurement_next[i], x_d_next[i], tau_input_next[i], adapt)
        window_add_finite(window[i], row.phi, scale)
    status[i] = observe_row(row, window[i], tau[i], limits, tau_units[i], high, last_finite[i], obs[i], out[i])


@numba.njit(cache=True)
def _absorb_and_observe_rows(config, state, reset_times, step_inputs, absorb, adapt, pe, observation_inputs, outputs):
    """:func:`_absorb_and_observe_row_of` for every row, one after the other."""
    for i in range(state.shape[0]):
        _absorb_and_observe_row_of(config, state, i, reset_times, step_inputs, absorb, adapt, pe, observation_inputs, outputs)


@numba.njit(cache=True, parallel=True)
def _absorb_and_observe_rows_parallel(config, state, reset_times, step_inputs, absorb, adapt, pe, observation_inputs, outputs):
    """:func:`_absorb_and_observe_rows` with the rows spread over the cores (``prange``)."""
    for i in numba.prange(state.shape[0]):  # rows by index: a parfor cannot hand a record to its workers
        _absorb_and_observe_row_of(config, state, i, reset_times, step_inputs, absorb, adapt, pe, observation_inputs, outputs)


@numba.njit(cache=True)
def _observe_rows(state, window, rows, tau, limits, high, last_finite, status, obs, out, tau_units):
    """:func:`estimators.cloe_wrapper.observe_row` for the rows in ``rows``; ``status[i]`` its status."""
    for i in range(state.shape[0]):
        if rows[i]:
            status[i] = observe_row(state[i], window[i], tau[i], limits, tau_units[i], high, last_finite[i], obs[i], out[i])
