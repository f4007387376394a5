"""The closed-loop output error (CLOE) estimator core: batch-first, free of Gymnasium.

Contents
--------
- :class:`CLOEEstimator` -- the estimated model ``y`` (eq. 6/16), the output error ``e``
  (eq. 10), the update law and the denoised state ``x_hat`` (eq. 25) for a batch of independent
  aircraft; with ``record=True`` its :meth:`~CLOEEstimator.refine` turns the recorded episode
  into the batch output-error (ML) estimate (see docs/cloe_design.md, §5).

Its memory is two structured arrays with named fields (:mod:`estimators.cloe_state`): the
settings ``config`` and the per-row ``state`` (``state[i].theta``, ``state[i].P``, ...). One step
``t_k -> t_{k+1}`` (the wrapper calls :meth:`CLOEEstimator.step` once per env step with the
measurement ``z_{k+1}``, the input applied over the step, and the reference and excitation at
``t_{k+1}``) is three compiled stages chosen by name (:mod:`estimators.cloe_kernels`):

1. the **input source** -- the basis input ``s_k``: the applied action ``u_k`` ("applied"), the
   seed's model input ``v_k = -K (y_k - x_d - tau_meas) + tau_in`` ("model", eq. 27/48),
   ``x_d + tau`` ("reference", case B) or ``tau`` ("none", case C); held over the step;
2. the **basis** -- the model at ``(y_k, s_k)``:

   - for a law on the seed's filter regressor: ``Phi(y_k, s_k)``; the law then forms ``h`` by
     the exact low-pass filter (14) and ``y`` by the parameterisation (16)
     (see :mod:`estimators.state_param`);
   - for the sensitivity regressor (``"rpem"``): ``y^-`` by RK4 of ``Phi(y, s_k)^T Theta_hat``
     and the transition of ``h = dy/dTheta``, ``dS/dt = J S + Phi^T`` with the model's Jacobian J;

3. the **law** -- the output error ``e = x_tau - y^-`` with ``x_tau = z_{k+1} + tau_meas``
   (eq. 8, 10); the increment ``Delta Theta``, projected onto the parameter box; the model after
   the update with its output injection (``y += k_x (x_tau - y)``, ``k_x = 1 - e^{-ell(t) dt}``
   for the filter laws; the Riccati gain of the joint ``(y, Theta)`` covariance for ``"rpem"``);
   the guards: a non-finite value or ``|y| > y_max`` anywhere in a row keeps that row's last
   finite ``Theta_hat`` and covariance, re-starts its model at the measurement and counts the
   event in :attr:`CLOEEstimator.n_guard`.

References
----------
.. [1] A. Perrusquia and W. Guo, IEEE T-SMC: Systems 53(12), 2023, §III-V.
.. [2] L. Ljung and T. Soderstrom, "Theory and Practice of Recursive Identification", 1983, §3.8.
"""

from __future__ import annotations

import math
import time
from typing import Final

import numpy as np
import numpy.typing as npt

from estimators.cloe_kernels import BASES, FUSED_STEPS, INPUT_SOURCES, LAWS, physical_rpem_step
from estimators.cloe_state import config_dtype, state_dtype
from estimators.laws import refine_output_error
from estimators.refinement import CONTINUATION_GAINS, FitResult, _grown, output_error_fit, run_fit
from f16_env.config import noise_covariance
from f16_env.model import K_SEED, N_STATE
from f16_env.simulation import PARALLEL_MIN_ROWS, KernelChooser

__all__ = ["CLOEEstimator", "INPUT_SOURCES", "REFINE_PRIOR_STD", "TAU_SITES"]

Array = npt.NDArray[np.float64]

_SNAPSHOT_STEPS: Final = 500  # steps between the recorded theta_hat snapshots (refine's fallback starts)
REFINE_PRIOR_STD: Final = 30.0  # std of refine()'s weak prior N(theta0, std^2 I), parameter units
TAU_SITES: Final = ("measurement", "input")


def _simulate_ok(x0: Array, u: Array, dt: float, theta: Array, g_sign: float, out: Array) -> bool:
    from estimators.laws import _simulate

    return bool(_simulate(np.asarray(x0, dtype=float), np.ascontiguousarray(u), float(dt), theta[None, :], float(g_sign), out))


def _positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a real number, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        raise ValueError(f"`{name}` must be finite and {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def _vector(name: str, value: npt.ArrayLike, size: int) -> Array:
    arr = np.asarray(value, dtype=np.float64)
    try:
        arr = np.broadcast_to(arr, (size,))
    except ValueError:
        raise ValueError(f"`{name}` must be a scalar or have shape ({size},), got shape {arr.shape}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite, got {arr}")
    return np.ascontiguousarray(arr)

class CLOEEstimator:
    """Batched CLOE estimator: estimated model, update law, denoised state and parameter errors.

    Parameters
    ----------
    basis : estimators.bases.Basis
        Regressor library (``get_basis(case)``); ``dy/dt = Phi(y, s)^T Theta``.
    n_batch : int
        Number of independent rows (sub-environments).
    dt : float
        Step, s (the env's control period).
    law : str
        One of ``LAW_NAMES``: ``"rpem"`` (default; sensitivity regressor, Gauss-Newton),
        ``"rls"``, ``"normalized_gradient"`` or ``"gradient"`` (the seed's eq. 18).
    input_source : str
        Where the basis input comes from: ``"applied"`` (the action applied to the plant, passed
        to :meth:`step` as ``u``), ``"model"`` (``v = -K (y - x_d - tau) (+ tau)``, eq. 27/48),
        ``"reference"`` (``x_d + tau``, eq. 31) or ``"none"`` (``tau``, eq. 38).
    tau_site : str
        ``"measurement"`` (cases A-D: ``x_tau = z + tau``, ``x_hat = y - tau``, tau has 4 entries)
        or ``"input"`` (case E: tau, 2 entries in deg, is part of the control input).
    K : array of shape (2, 4)
        Control gain of the ``"model"`` input, deg/rad.
    noise_cov : float or array of shape (4,) or (4, 4)
        Measurement covariance R; the weighting of the least-squares laws (and of ``theta_std``).
    theta0 : array of shape (p,)
        Initial parameter estimate (default zeros: nothing known).
    lam : float
        Filter gain lambda of eq. (14), 1/s (regressor ``"filter"`` only).
    gamma : float or array of shape (p,)
        Gain Gamma of the gradient laws (diagonal).
    nu : float
        Normalisation of ``"normalized_gradient"`` (``1 + nu ||h||^2``).
    p0 : float
        Initial covariance ``P0 = p0 I`` of the least-squares laws (units of Theta squared).
    forgetting, forgetting_final, forgetting_time : float
        Forgetting factor at t = 0, its final value and the time constant (s) of
        ``lambda_f(t) = final + (initial - final) e^{-t / time}``.
    injection, injection_final, injection_time : float
        Schedule ``ell(t) = final + (initial - final) e^{-t / time}``. For the filter-regressor
        laws it is the output-injection rate (1/s) of step 5. For ``"rpem"`` it is the intensity
        of the process noise assumed on ``y`` (rad^2/s per unit of ``process_noise_shape``): the
        injection gain then comes from the Riccati recursion of the joint (y, Theta) covariance
        and decays to zero with it (pure output error, the efficient estimator) once the model
        is identified.
    theta_bound : float or array of shape (p,)
        Projection box ``|Theta_i - theta0_i| <= theta_bound_i``.
    trace_max : float
        Covariance bound ``trace(P) <= trace_max``.
    y_max : float
        A model state beyond this (any entry) triggers the guard.
    reset_times : sequence of float
        Times (s since reset) at which the covariance is re-set to ``p_reset I`` (covariance
        resetting: discards the information gathered while Theta_hat was far off).
    p_reset : float
        Covariance after a reset (default ``p0``).
    process_noise_shape : float or array of shape (4,)
        ``"rpem"``: per-state weights of the process noise ``ell(t) dt diag(shape)``.
    record : bool
        Keep the episode's measurements and applied inputs (since the last :meth:`reset`) for
        :meth:`refine` (case-E setting: physical basis, ``input_source="applied"``).
    parallel : bool, optional
        Spread the rows over the cores (numba ``prange``; ``NUMBA_NUM_THREADS`` sets how many,
        e.g. 1 when one process runs per core). Default: from
        :data:`f16_env.simulation.PARALLEL_MIN_ROWS` rows on, whenever the parallel step is
        measured to be faster than the serial one (:class:`f16_env.simulation.KernelChooser`, as
        the vector env does: threads that wait for a busy core make it many times slower). The
        rows are independent: the estimates do not depend on it.

    Attributes
    ----------
    x_hat : array (n_batch, 4)
        Denoised state, eq. (25).
    y : array (n_batch, 4)
        Estimated-model output.
    theta_hat : array (n_batch, p)
    theta_std : array (n_batch, p)
        Standard errors ``sqrt(diag(P))`` (least-squares laws) or ``sqrt(diag(F^-1))`` from the
        accumulated information of the filtered regressor (gradient laws; not calibrated;
        refreshed every 0.5 s of simulated time, a pseudo-inverse costs ~0.1 ms).
    error : array (n_batch, 4)
        Output error e of eq. (10) before the update of the last step.
    n_guard : array (n_batch,) of int
        How many times the non-finite/overflow guard fired in each row.

    Raises
    ------
    ValueError
        On an unknown ``law``, ``input_source`` or ``tau_site``, or a gain out of range.
    """
    def __init__(
        self,
        basis: object,
        *,
        n_batch: int = 1,
        dt: float = 0.01,
        law: str = "rpem",
        input_source: str = "applied",
        tau_site: str = "input",
        K: npt.ArrayLike = K_SEED,
        noise_cov: npt.ArrayLike = 0.1,
        theta0: npt.ArrayLike | None = None,
        lam: float = 500.0,
        gamma: npt.ArrayLike = 500.0,
        nu: float = 0.0,
        p0: float = 100.0,
        forgetting: float = 0.995,
        forgetting_final: float = 1.0,
        forgetting_time: float = 20.0,
        injection: float = 5.0,
        injection_final: float = 0.5,
        injection_time: float = 10.0,
        theta_bound: npt.ArrayLike = 1000.0,
        trace_max: float = 1e6,
        y_max: float = 100.0,
        reset_times: npt.ArrayLike = (),
        p_reset: float | None = None,
        process_noise_shape: npt.ArrayLike = 1.0,
        record: bool = False,
        parallel: bool | None = None,
    ) -> None:
        if law not in LAWS:
            raise ValueError(f"`law` must be one of {list(LAWS)}, got {law!r}")
        if input_source not in INPUT_SOURCES:
            raise ValueError(f"`input_source` must be one of {list(INPUT_SOURCES)}, got {input_source!r}")
        if tau_site not in TAU_SITES:
            raise ValueError(f"`tau_site` must be one of {list(TAU_SITES)}, got {tau_site!r}")
        if isinstance(n_batch, bool) or not isinstance(n_batch, (int, np.integer)) or n_batch < 1:
            raise ValueError(f"`n_batch` must be a positive integer, got {n_batch!r}")
        if getattr(basis, "name", None) not in BASES:
            raise ValueError(f"`basis` must come from estimators.bases.get_basis (one of {list(BASES)}), got {basis!r}")
        self.basis = basis
        self.n_batch = n = int(n_batch)
        self.n_params = p = int(basis.n_params)
        self.law, self.input_source, self.tau_site = law, input_source, tau_site
        self._law = LAWS[law]
        self._source = INPUT_SOURCES[input_source]
        self._basis_kernels = BASES[basis.name]
        self.dt = _positive("dt", dt)
        K = np.ascontiguousarray(K, dtype=np.float64)
        if K.shape != (2, N_STATE):
            raise ValueError(f"`K` must have shape (2, 4), got {K.shape}")
        if basis.input_dim != self._source.width:
            raise ValueError(
                f"`input_source`={input_source!r} gives a {self._source.width}-entry input but the basis "
                f"{basis.name!r} takes input_dim={basis.input_dim}"
            )
        if input_source in ("reference", "none") and tau_site != "measurement":
            raise ValueError(f"`input_source`={input_source!r} needs `tau_site`='measurement', got {tau_site!r}")
        try:
            r = noise_covariance(noise_cov, definite=True)  # the least-squares laws weight by R^-1
        except ValueError:
            raise ValueError(f"`noise_cov` must be a positive scalar, (4,) or SPD (4, 4), got {noise_cov!r}") from None
        self.theta0 = np.zeros(p) if theta0 is None else _vector("theta0", theta0, p).copy()
        bound = _vector("theta_bound", theta_bound, p)
        if np.any(bound <= 0):
            raise ValueError(f"`theta_bound` must be > 0, got {theta_bound!r}")
        gamma = _vector("gamma", gamma, p)
        if np.any(gamma < 0):
            raise ValueError(f"`gamma` must be >= 0, got {gamma!r}")
        self.p0 = _positive("p0", p0)
        for name, val in (("forgetting", forgetting), ("forgetting_final", forgetting_final)):
            if not 0.0 < float(val) <= 1.0:
                raise ValueError(f"`{name}` must be in (0, 1], got {val!r}")
        self.forgetting = float(forgetting)
        shape = _vector("process_noise_shape", process_noise_shape, N_STATE)
        if np.any(shape < 0):
            raise ValueError(f"`process_noise_shape` must be >= 0, got {process_noise_shape!r}")
        self.reset_times = np.ascontiguousarray(np.atleast_1d(np.asarray(reset_times, dtype=np.float64)))
        if self.reset_times.ndim != 1 or not np.all(np.isfinite(self.reset_times)) or np.any(self.reset_times <= 0):
            raise ValueError(f"`reset_times` must be a 1-D sequence of positive times (s), got {reset_times!r}")
        self._q = self._law.covariance_size(p)
        # ---- the compiled steps' memory: one settings record, one record per row (cloe_state)
        self.config = np.zeros(1, dtype=config_dtype(p))
        c = self.config[0]
        c["dt"], c["lam"], c["nu"] = self.dt, _positive("lam", lam), _positive("nu", nu, allow_zero=True)
        c["forgetting_final"] = float(forgetting_final)
        c["forgetting_rate"] = math.exp(-self.dt / _positive("forgetting_time", forgetting_time))
        c["injection"] = _positive("injection", injection, allow_zero=True)
        c["injection_final"] = _positive("injection_final", injection_final, allow_zero=True)
        c["injection_time"] = _positive("injection_time", injection_time)
        c["trace_max"], c["p_floor"] = _positive("trace_max", trace_max), 0.0
        c["y_max"], c["fd_step"] = _positive("y_max", y_max), 1e-6
        c["p_reset"] = self.p0 if p_reset is None else _positive("p_reset", p_reset)
        c["g_sign"] = float(basis.g_sign)
        c["process_noise_shape"], c["gamma"], c["K"] = shape, gamma, K
        c["noise_cov"] = (r + r.T) / 2
        c["noise_info"] = np.linalg.inv(c["noise_cov"])
        c["theta_lo"], c["theta_hi"] = self.theta0 - bound, self.theta0 + bound
        self.state = np.zeros(n, dtype=state_dtype(p, self._q, self._source.width))
        self._zeros = {width: np.zeros((n, width)) for width in (2, N_STATE)}  # inputs a case does not use (read only)
        self._s = np.zeros((n, self._source.width))  # the basis input s_k of an input source with a kernel
        self.record = bool(record)
        if self.record and (basis.name != "physical" or input_source != "applied"):
            raise ValueError(
                f"`record` needs the physical basis and input_source='applied' (case E), got {basis.name!r} / {input_source!r}"
            )
        self._rec_z = np.zeros((1024 if self.record else 0, n, N_STATE))
        self._rec_u = np.zeros((1024 if self.record else 0, n, 2))
        self._rec_n = 0  # number of recorded measurements (inputs: one fewer)
        self._rec_theta: list[tuple[int, Array]] = []  # (measurements so far, theta_hat) every _SNAPSHOT_STEPS
        self._std_cache: Array | None = None
        self._std_time = np.zeros(n)
        self._tau_in = tau_site == "input"
        # rows over the cores: fixed, or chosen step by step by measured time (large batches only)
        self.parallel = parallel if parallel is None else bool(parallel)
        self._chooser = KernelChooser() if parallel is None and self.n_batch >= PARALLEL_MIN_ROWS else None
        self._fused = FUSED_STEPS.get((basis.name, law))  # stages 2 and 3 in one call
        # A step is physical_rpem_row on the applied input (case E, default law): the one row
        # function the wrappers can run in their own compiled call, with their observation.
        self._steps_by_physical_rpem_row = (self._fused is not None and self._fused.serial is physical_rpem_step
                                            and self._source.kernel is None and not self._source.follows_model)  # fmt: skip
        self.reset_theta()

    # ------------------------------------------------------------------ settings
    @property
    def noise_cov(self) -> Array:
        """Measurement covariance R assumed by the estimator, (4, 4)."""
        return self.config[0]["noise_cov"]

    @property
    def K(self) -> Array:
        """Control gain of the ``"model"`` input, (2, 4), deg/rad."""
        return self.config[0]["K"]

    @property
    def gamma(self) -> Array:
        """Diagonal of the gradient laws' gain Gamma, (p,)."""
        return self.config[0]["gamma"]

    @property
    def _theta(self) -> Array:
        return self.state["theta"]  # a view: writes reach the state

    @property
    def _P(self) -> Array:
        return self.state["P"]

    @property
    def n_guard(self) -> Array:
        """How many times the non-finite/overflow guard fired in each row, (n_batch,) int (a view)."""
        return self.state["n_guard"]

    # ------------------------------------------------------------------ state
    def reset_theta(self, theta0: npt.ArrayLike | None = None, *, rows: npt.ArrayLike | None = None) -> None:
        """Re-start the parameter estimate (and its covariance / information) at ``theta0``.

        Parameters
        ----------
        theta0 : array of shape (p,) or (n_batch, p), optional
            Default: the constructor's ``theta0``.
        rows : array of bool, shape (n_batch,), optional
            Only these rows (default: all).
        """
        mask = self._rows("rows", rows)
        th = self.theta0 if theta0 is None else np.asarray(theta0, dtype=np.float64)
        try:
            th = np.broadcast_to(th, self._theta.shape)
        except ValueError:
            raise ValueError(f"`theta0` must have shape ({self.n_params},) or {self._theta.shape}, got {th.shape}") from None
        self.state["theta"][mask] = th[mask]
        self._std_cache = None
        self.state["P"][mask] = self._law.initial_covariance(self.n_params, self.p0, self.noise_cov)
        self.state["forgetting"][mask] = self.forgetting
        self.state["n_guard"][mask] = 0

    def _rows(self, name: str, rows: npt.ArrayLike | None) -> Array:
        if rows is None:
            return np.ones(self.n_batch, dtype=bool)
        mask = np.asarray(rows)
        if mask.dtype != bool or mask.shape != (self.n_batch,):
            raise ValueError(f"`{name}` must be a boolean mask of shape ({self.n_batch},), got {mask.dtype} {mask.shape}")
        return mask

    def _batch(self, name: str, value: npt.ArrayLike, width: int) -> Array:
        if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (self.n_batch, width) and value.flags.c_contiguous:
            return value  # fast path: already a float64 batch of the right shape
        arr = np.ascontiguousarray(value, dtype=np.float64)
        if arr.ndim == 1 and self.n_batch == 1:
            arr = arr[None, :]
        if arr.shape != (self.n_batch, width):
            raise ValueError(f"`{name}` must have shape ({self.n_batch}, {width}), got {arr.shape}")
        return arr

    def reset(
        self,
        z0: npt.ArrayLike,
        *,
        x_d: npt.ArrayLike | None = None,
        tau: npt.ArrayLike | None = None,
        reset_theta: bool = False,
        theta0: npt.ArrayLike | None = None,
        rows: npt.ArrayLike | None = None,
    ) -> None:
        """Start a new episode: the model at the (excited) first measurement, filters at zero.

        ``Theta_hat`` and its covariance persist unless ``reset_theta`` is True.

        Parameters
        ----------
        z0 : array of shape (n_batch, 4)
            First measurement.
        x_d : array of shape (n_batch, 4), optional
            Reference at t = 0 (default zeros).
        tau : array of shape (n_batch, 4) or (n_batch, 2), optional
            Excitation at t = 0 (its width set by ``tau_site``; default zeros).
        reset_theta : bool
            Re-start ``Theta_hat`` at ``theta0`` too.
        theta0 : array of shape (p,), optional
            With ``reset_theta``: the new initial estimate.
        rows : array of bool, shape (n_batch,), optional
            Reset only these rows (a vector env's sub-environments that start over), taking their
            entries of ``z0``, ``x_d`` and ``tau``; the other rows are untouched. Not with
            ``record=True`` (the recording is one episode of every row).

        Raises
        ------
        ValueError
            If an array has the wrong shape, or ``rows`` is given with ``record=True``.
        """
        mask = self._rows("rows", rows)
        if rows is not None and self.record:
            raise ValueError("`rows`: an estimator built with record=True resets every row at once")
        z0 = self._batch("z0", z0, N_STATE)
        x_d = np.zeros((self.n_batch, N_STATE)) if x_d is None else self._batch("x_d", x_d, N_STATE)
        width = 2 if self._tau_in else N_STATE
        tau = np.zeros((self.n_batch, width)) if tau is None else self._batch("tau", tau, width)
        if reset_theta:
            self.reset_theta(theta0, rows=mask)
        st = self.state
        st["x_d"][mask] = x_d[mask]
        st["tau_input" if self._tau_in else "tau_measurement"][mask] = tau[mask]
        y0 = z0[mask] + st["tau_measurement"][mask]
        st["y"][mask] = y0
        if self._law.covariance == "joint":  # the model state starts at the measurement, uncorrelated with Theta
            P = st["P"][mask]
            P[:, :N_STATE, :] = 0.0
            P[:, :, :N_STATE] = 0.0
            P[:, :N_STATE, :N_STATE] = self.noise_cov
            st["P"][mask] = P
        st["free"][mask] = y0
        st["h"][mask] = 0.0
        st["l"][mask] = 0.0
        st["t"][mask] = 0.0
        st["e"][mask] = 0.0
        if self.record:
            self._rec_n = 0
            self._rec_theta = []
            self._append(z0, None)
        self._std_cache = None

    def step(
        self,
        z_next: npt.ArrayLike,
        *,
        u: npt.ArrayLike | None = None,
        x_d: npt.ArrayLike | None = None,
        tau: npt.ArrayLike | None = None,
        adapt: bool = True,
    ) -> None:
        """Advance the estimator over one step ``t_k -> t_k + dt``.

        Three compiled calls over every row (:mod:`estimators.cloe_kernels`): the input source
        writes ``s_k``, the basis evaluates the model at ``(y_k, s_k)``, the law updates.

        Parameters
        ----------
        z_next : array of shape (n_batch, 4)
            Measurement at ``t_{k+1}``.
        u : array of shape (n_batch, 2), optional
            Input applied over the step (deg); required for ``input_source="applied"``.
        x_d : array of shape (n_batch, 4), optional
            Reference at ``t_{k+1}`` (kept for the next step; default: unchanged).
        tau : array of shape (n_batch, 4) or (n_batch, 2), optional
            Excitation at ``t_{k+1}`` (default: unchanged).
        adapt : bool
            False freezes ``Theta_hat`` and its covariance (the model and ``x_hat`` still run).

        Raises
        ------
        ValueError
            If an array has the wrong shape, or ``u`` is missing for the "applied" source.
        """
        state = self.state
        z_next = self._batch("z_next", z_next, N_STATE)
        if self._source.needs_applied_input:
            if u is None:
                raise ValueError("`u` (the applied input) is required with input_source='applied'")
            u = self._batch("u", u, 2)
        else:
            u = self._zeros[2]
        # x_d and tau at t_{k+1}; omitted: as at t_k
        x_d = np.ascontiguousarray(state["x_d"]) if x_d is None else self._batch("x_d", x_d, N_STATE)
        site = "tau_input" if self._tau_in else "tau_measurement"
        tau = np.ascontiguousarray(state[site]) if tau is None else self._batch("tau", tau, 2 if self._tau_in else N_STATE)
        self._advance(z_next, u, x_d, tau, bool(adapt))
        if self.record:
            self._append(z_next, u)


    def _advance(self, z_next: Array, u: Array, x_d: Array, tau: Array, adapt: bool) -> None:
        """The three compiled stages of one step, on validated (n_batch, .) float64 arrays."""
        if self._chooser is None:
            self._stages(z_next, u, x_d, tau, adapt, bool(self.parallel))
            return
        parallel = self._chooser.choose(self.n_batch)
        start = time.perf_counter()
        self._stages(z_next, u, x_d, tau, adapt, parallel)
        self._chooser.record(parallel, time.perf_counter() - start)

    def _stages(self, z_next: Array, u: Array, x_d: Array, tau: Array, adapt: bool, parallel: bool) -> None:
        state, config = self.state, self.config
        tau_input, tau_measurement = (tau, self._zeros[N_STATE]) if self._tau_in else (self._zeros[2], tau)
        s = u  # s_k: the applied input, or the input source's
        if self._source.kernel is not None:
            s = self._s
            self._source.kernel(config, state, u, s)
        if self._fused is not None:
            fused = self._fused.parallel if parallel else self._fused.serial
            fused(config, state, s, self._source.follows_model, self.reset_times, z_next, tau_measurement, x_d, tau_input, adapt)
            return
        if self._law.regressor == "sensitivity":  # y^-_{k+1}, Phi, M, G
            prediction = self._basis_kernels.prediction_parallel if parallel else self._basis_kernels.prediction
            prediction(config, state, s, self._source.follows_model)
        else:  # Phi
            self._basis_kernels.regressor(config, state, s)
        law_step = self._law.parallel_step if parallel and self._law.parallel_step is not None else self._law.step
        law_step(config, state, self.reset_times, z_next, tau_measurement, x_d, tau_input, adapt)

    def reserve_record(self, n: int) -> None:
        """Make room in the record for ``n`` measurements per row, now rather than in a step.

        The record doubles when it is full: a copy of the flight so far (0.6 ms at 8192
        steps), which lands on one env step. A wrapper that knows its episode's length reserves it
        at reset, outside the steps (issue #11's 1 ms budget). A no-op without ``record=True`` or
        when the record is already that long.

        Parameters
        ----------
        n : int
            Measurements per row to make room for.
        """
        if self.record and n > self._rec_z.shape[0]:
            self._grow_record(int(n))

    def _grow_record(self, capacity: int) -> None:
        n = self._rec_n
        self._rec_z, self._rec_u = _grown(self._rec_z, capacity, n), _grown(self._rec_u, capacity, max(n - 1, 0))

    def _append(self, z: Array, u: Array | None) -> None:
        if self._rec_n >= self._rec_z.shape[0]:
            self._grow_record(2 * self._rec_z.shape[0])
        self._rec_z[self._rec_n] = z
        if u is not None:
            self._rec_u[self._rec_n - 1] = u
        self._rec_n += 1
        if self._rec_n % _SNAPSHOT_STEPS == 0:  # the recursive estimate along the flight: refine()'s fallback starts
            self._rec_theta.append((self._rec_n, self._theta.copy()))

    def recorded(self) -> tuple[Array, Array]:
        """The episode recorded since the last :meth:`reset` (``record=True``), as copies.

        Returns
        -------
        z : array of shape (T + 1, n_batch, 4)
            The measurements ``z_0 .. z_T``.
        u : array of shape (T, n_batch, 2)
            The input applied over each step, deg.

        Raises
        ------
        ValueError
            If the estimator was built without ``record=True``.
        """
        if not self.record:
            raise ValueError("`recorded` needs an estimator built with record=True")
        n = self._rec_n
        return self._rec_z[:n].copy(), self._rec_u[: max(n - 1, 0)].copy()

    def _earlier_estimates(self, row: int, n_z: int) -> list[Array]:
        """``theta_hat`` of ``row`` as recorded nearest to 1/2 and 1/4 of ``n_z`` measurements (none if not yet)."""
        out = []
        for frac in (0.5, 0.25):
            snaps = [th for n, th in self._rec_theta if n <= frac * n_z]
            if snaps and not any(np.array_equal(snaps[-1][row], o) for o in out):
                out.append(snaps[-1][row].copy())
        return out

    def refine(
        self,
        *,
        iters: int = 20,
        schedules: tuple[tuple[float, ...], ...] = (
            (1.0,),
            (0.1, 0.2, 0.4, 0.7, 1.0),
            (0.3, 0.6, 1.0),
            (0.02, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0),
        ),
        continuation: tuple[float, ...] = CONTINUATION_GAINS,
        chi2_sigmas: float = 3.0,
        prior_std: float = REFINE_PRIOR_STD,
    ) -> Array:
        """Replace ``theta_hat`` by the output-error (ML) estimate of the recorded episode.

        Levenberg-Marquardt on the episode since the last :meth:`reset`
        (:func:`estimators.laws.refine_output_error`), warm-started at the current recursive
        estimate and at the first measurement; the initial state is estimated too. The
        fit keeps a weak prior ``N(theta0, prior_std^2 I)``: the directions the flight determines
        are (to within a negligible shrinkage) the ML estimate, the others stay bounded instead of
        wandering. The parameter covariance becomes the inverse of the Fisher information plus
        the prior precision (the CRB of the determined directions); the model state keeps the
        filter's estimate, with its covariance re-opened to R so that it re-converges under the
        refined model.
        Costs seconds per row for 100 s of data (4-9 s on one core before the continuation
        candidate was added, which costs about 3 s more, BENCHMARKS.md §11b).

        Parameters
        ----------
        iters : int
            Maximum number of accepted Gauss-Newton steps per window.
        schedules : tuple of tuples of float
            Window schedules, each a sequence of fractions of the episode fitted one after the
            other, each warm-started by the previous (an unstable start cannot run away on a
            short window); every schedule starts from the recursive estimate. The cost has local
            minima, and a chi-square-consistent one can still be far from the ML estimate (a
            likelihood ratio of e^250 on one seed of BENCHMARKS.md §3b): all schedules run and the
            lowest cost wins. If none of them gives a chi-square-consistent fit (the recursive
            estimate's simulation can diverge), they run again from the recursive estimate at
            half and at a quarter of the episode (earlier points of the filter's own path, before
            it drifted into that basin), then from the prior mean ``theta0``, until one does.
        continuation : tuple of float
            One more candidate from each start: the whole episode fitted at these predictor gains
            in turn, ending at 0, the output-error cost (:func:`estimators.refinement.output_error_fit`:
            a positive gain keeps any model on the aircraft, so a start whose simulation runs away
            can still reach the ML estimate's basin; docs/cloe_design.md §9). ``()``: none.
        chi2_sigmas : float
            The refined estimate is kept only if its cost (a chi-square variable with
            ``4 n - 26`` degrees of freedom for a correct model) is within this many standard
            deviations of its mean; otherwise the row keeps its recursive estimate (and the
            returned cost shows why).
        prior_std : float
            Standard deviation of the weak prior, in parameter units (30: wider than any
            physical parameter of the model, ``|A_p_beta| = 30.6``).

        Returns
        -------
        array of shape (n_batch,)
            The final weighted least-squares cost of each row.

        Raises
        ------
        ValueError
            If the estimator was built without ``record=True``, its law keeps no covariance,
            fewer than 2 measurements were recorded, or ``continuation`` is not a gain sequence
            ending with 0.
        """
        if not self.record:
            raise ValueError("`refine` needs an estimator built with record=True")
        if self._law.covariance == "information":
            raise ValueError(f"`refine` needs a least-squares law ('rpem' or 'rls'), got law={self.law!r}")
        n_z = self._rec_n
        if n_z < 2:
            raise ValueError(f"`refine` needs at least 2 recorded measurements, got {n_z}")
        if continuation and (continuation[-1] != 0.0 or any(not 0.0 <= g < 1.0 for g in continuation)):
            raise ValueError(f"`continuation` gains must be in [0, 1) and end with 0, got {continuation!r}")
        costs = np.empty(self.n_batch)
        for i in range(self.n_batch):
            z = self._rec_z[:n_z, i]
            u = self._rec_u[: n_z - 1, i]
            dof = N_STATE * n_z - 26  # chi-square degrees of freedom of a correct fit
            cost, theta, x0, cov = np.inf, self._theta[i].copy(), z[0].copy(), np.full((26, 26), np.nan)
            limit = dof + chi2_sigmas * np.sqrt(2.0 * dof)
            # Start at the recursive estimate; if no fit from there is consistent (its simulation,
            # without the filter's correction, can diverge), start again at the recursive
            # estimate earlier in the flight, then at the prior mean.
            for start in (self._theta[i].copy(), *self._earlier_estimates(i, n_z), self.theta0):
                if cost <= limit:
                    break
                for schedule in schedules:
                    th_s, x0_s, cov_s, cost_s = start.copy(), z[0].copy(), cov, np.inf
                    for frac in schedule:  # growing windows
                        n_w = max(2, int(round(frac * (n_z - 1)))) + 1
                        th_s, x0_s, cov_s, cost_s = refine_output_error(
                            z[:n_w], u[: n_w - 1], th_s, x0_s, dt=self.dt, noise_cov=self.noise_cov,
                            g_sign=self.basis.g_sign, iters=iters, prior_precision=1.0 / prior_std**2,
                            prior_mean=self.theta0,
                        )  # fmt: skip
                        if not np.isfinite(cost_s):
                            break
                    if np.isfinite(cost_s) and n_w == n_z and cost_s < cost:
                        cost, theta, x0, cov = cost_s, th_s, x0_s, cov_s
                if continuation:
                    fit = FitResult(start.copy(), z[0].copy(), cov, np.inf, 0)
                    for gain in continuation:
                        fit = run_fit(output_error_fit(
                            z, u, fit.theta, fit.x0, dt=self.dt, noise_cov=self.noise_cov, g_sign=self.basis.g_sign,
                            iters=iters, prior_precision=1.0 / prior_std**2, prior_mean=self.theta0, gain=gain,
                        ))  # fmt: skip
                        if not np.isfinite(fit.cost):
                            break
                    if np.isfinite(fit.cost) and fit.cost < cost:
                        cost, theta, x0, cov = fit.cost, fit.theta, fit.x0, fit.covariance
            # keep only a fit consistent with white noise of covariance R
            xs = np.empty((n_z, N_STATE))
            ok = bool(np.isfinite(cost) and np.all(np.isfinite(cov)) and cost <= limit)
            ok = ok and _simulate_ok(x0, u, self.dt, theta, self.basis.g_sign, xs)
            costs[i] = cost
            if ok:
                self.load_fit(i, theta, cov[: self.n_params, : self.n_params])
        return costs

    def load_fit(self, row: int, theta: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """Continue ``row``'s recursive law from a batch fit: its parameters and their covariance.

        The parameters are clipped to the law's box; their covariance replaces the parameter
        block, uncorrelated with the model state, and the filter keeps its own state estimate with
        its covariance re-opened to R, so that it re-converges under the new model (what
        :meth:`refine` and ``identify="global"`` do with an accepted fit).

        Raises
        ------
        ValueError
            If the law keeps no covariance, or the shapes do not match.
        """
        if self._law.covariance == "information":
            raise ValueError(f"`load_fit` needs a least-squares law ('rpem' or 'rls'), got law={self.law!r}")
        theta, covariance = np.asarray(theta, dtype=np.float64), np.asarray(covariance, dtype=np.float64)
        if theta.shape != (self.n_params,) or covariance.shape != (self.n_params, self.n_params):
            raise ValueError(f"`theta` ({self.n_params},) and `covariance` ({self.n_params}, {self.n_params}) expected, got {theta.shape}, {covariance.shape}")
        off = self._q - self.n_params
        self._theta[row] = np.clip(theta, self.config[0]["theta_lo"], self.config[0]["theta_hi"])
        self._P[row, off:, :] = 0.0
        self._P[row, :, off:] = 0.0
        self._P[row, off:, off:] = covariance
        if off:  # the filter's own state estimate is kept; its covariance re-opened to R
            self._P[row, :off, :off] = self.noise_cov

    def copy_row(self, row: int, source: CLOEEstimator, source_row: int = 0) -> None:
        """Make ``row`` continue exactly as ``source``'s ``source_row`` would: its whole state.

        The state of a row (model, filters, ``Theta_hat``, covariance) is one record of
        :attr:`state`; ``source`` must be an estimator of the same configuration (what
        :class:`estimators.fit_guard.FitGuard` keeps beside a loaded fit). The record of the
        episode (``record=True``) is not copied.

        Raises
        ------
        ValueError
            If ``source`` keeps another state layout.
        """
        if source.state.dtype != self.state.dtype:
            raise ValueError("`source` must be an estimator of the same case, law and input source")
        self.state[row] = source.state[source_row]
        self._std_cache = None

    # ------------------------------------------------------------------ outputs
    @property
    def y(self) -> Array:
        """Estimated-model output ``y`` (n_batch, 4), a copy."""
        return self.state["y"].copy()

    @property
    def x_hat(self) -> Array:
        """Denoised state ``x_hat = y - tau`` (n_batch, 4), eq. (25)."""
        return self.state["y"] - self.state["tau_measurement"]  # (25)

    @property
    def theta_hat(self) -> Array:
        """Parameter estimate (n_batch, p), a copy."""
        return self._theta.copy()

    @property
    def error(self) -> Array:
        """Output error e of eq. (10) of the last step, before its update (n_batch, 4)."""
        return self.state["e"].copy()

    @property
    def time(self) -> Array:
        """Time since the last reset, s (n_batch,)."""
        return self.state["t"].copy()

    @property
    def covariance(self) -> Array:
        """``P`` (least-squares laws) or the information matrix (gradient laws), (n_batch, p, p)."""
        return self._P.copy()

    @property
    def regressor(self) -> Array:
        """The basis regressor ``Phi(y_k, s_k)`` of the last step, (n_batch, p, 4) (for eq. 49), a copy."""
        return self.state["phi"].copy()

    def learned_state(self) -> dict[str, Array]:
        """What persists across episodes: ``theta_hat``, the covariance and the guard counts.

        Returns
        -------
        dict of str to array
            ``{"theta_hat": (n_batch, p), "covariance": (n_batch, q, q), "n_guard": (n_batch,)}``.
        """
        return {"theta_hat": self._theta.copy(), "covariance": self._P.copy(), "n_guard": self.n_guard.copy()}

    def load_learned_state(self, state: dict[str, npt.ArrayLike]) -> None:
        """Restore a :meth:`learned_state` dictionary: ``theta_hat``, its covariance, the guard counts.

        With ``"rpem"`` the covariance's model-state block and its cross-covariance are not
        restored: they describe the saved flight's state, not the parameters; the current
        episode's state block is kept, uncorrelated with the loaded parameters (as after
        :meth:`reset`).

        Raises
        ------
        ValueError
            If a key is missing, or an array has another shape or non-finite entries.
        """
        for key, target in (("theta_hat", self._theta), ("covariance", self._P), ("n_guard", self.n_guard)):
            if key not in state:
                raise ValueError(f"`state` must hold {key!r}, got keys {sorted(state)}")
            arr = np.asarray(state[key])
            if arr.shape != target.shape or not np.all(np.isfinite(arr)):
                raise ValueError(f"`state[{key!r}]` must be finite with shape {target.shape}, got {arr.shape}")
        self._theta[:] = np.asarray(state["theta_hat"])
        self.n_guard[:] = np.asarray(state["n_guard"])
        cov = np.asarray(state["covariance"])
        off = self._q - self.n_params  # 4 for "rpem": the model state's block belongs to this episode
        self._P[:, off:, off:] = cov[:, off:, off:]
        if off:  # the parameters' covariance is learned; the state block stays, uncorrelated with them
            self._P[:, :off, off:] = 0.0
            self._P[:, off:, :off] = 0.0
        self._std_cache = None

    @property
    def theta_std(self) -> Array:
        """Standard errors of ``theta_hat`` (n_batch, p); finite (capped at 1e6)."""
        if self._law.covariance != "information":  # least squares: sqrt(diag(P)) of the parameter block
            off = self._q - self.n_params
            var = np.diagonal(self._P[:, off:, off:], axis1=1, axis2=2)
        else:  # gradient laws: from the information matrix, refreshed every 0.5 s (a pseudo-inverse)
            if self._std_cache is None or np.any(np.abs(self.state["t"] - self._std_time) >= 0.5):
                info = self._P + 1e-12 * np.eye(self.n_params)
                self._std_cache = np.diagonal(np.linalg.pinv(info, hermitian=True), axis1=1, axis2=2).copy()
                self._std_time = self.state["t"].copy()
            var = self._std_cache
        return np.minimum(np.sqrt(np.maximum(var, 0.0)), 1e6)
