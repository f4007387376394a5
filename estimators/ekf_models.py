"""Process models of the F-16 lateral aircraft for the extended Kalman filter baselines.

Contents
--------
- :class:`F16ProcessModel` -- the mean (the RK4 step of :mod:`f16_env.dynamics`) and its exact
  discrete Jacobian, for ``model="true" | "nominal" | "joint"`` with or without the input.
- :func:`make_f16_ekf` -- a :class:`~estimators.kalman.BatchEKF` over one of these models with
  the documented default covariances.
- :func:`regressor_t` -- the case-E regressor ``Phi(x, u)^T`` (4 x 22), ``dx/dt = Phi^T Theta``.
- :func:`default_process_noise` -- the default ``Q`` of each model.

The models (seed §VI, ``x = [beta, phi, p_s, r_s]``, ``u = [delta_a, delta_r]`` in deg):

``model="true"``
    The true parameters ``THETA_TRUE`` (or the aircraft's ``theta``): the filter's model is the
    plant. The plant has no process noise and the filter integrates with the environment's own
    RK4 step, so the model error is rounding only; the default ``Q = 1e-8 I`` per step is a floor
    that keeps ``P`` well conditioned and the gain from decaying to exactly zero (it lets the
    estimate follow a state error of ~1e-4 rad per step, far below the sensor noise 0.32).
``model="nominal"``
    The linear part only, ``dx/dt = A x + B u``: ``f(x)`` and ``g(x) u`` are dropped. This is a
    *structural* model error, not a parameter error: the missing ``0.7 gamma`` bias in the p_s
    and r_s rows (0.7 rad/s^2 near beta = 0) and the missing ``g u`` term, which near beta = 0
    nearly doubles the aileron's and rudder's effect (``-0.7331 - 0.7`` per deg on p_s). Its
    default ``Q`` (mostly on p_s and r_s) covers the missing acceleration at full deflection.
``model="joint"``
    The augmented state ``[x, Theta]`` (4 + 22): the case-E model ``dx/dt = Phi(x, u)^T Theta``
    with ``Theta`` a random walk, ``Theta_0 = 0`` and a wide prior: no parameter is known, only
    the basis (the same prior knowledge as CLOE's case E). The Jacobian's ``Theta`` block is the
    sensitivity ``d x_{k+1} / d Theta``, i.e. ``Phi^T`` integrated over the step through the
    variational equation. Yields ``Theta_hat = x[4:]`` and its covariance ``P[4:, 4:]``.

``use_input=True`` drives the model by the applied input ``u`` (the seed's EKF_c);
``use_input=False`` by the closed-loop law ``u = sat(-K (x - x_d))`` with the gain ``K`` known,
the reference ``x_d`` as the model's input and the input held over the step (the seed's EKF_wc).

The discrete Jacobian ``F = d x_{k+1} / d x_k`` is the exact derivative of the RK4 map: the
variational equation ``S' = J(x) S + [0 | df/du | Phi^T]`` is integrated with the same four RK4
stages as the mean, which differentiates the RK4 step itself (internal = external
differentiation for Runge-Kutta methods), so a finite-difference check agrees to rounding. It is
the kernel :func:`estimators.sensitivity.rk4_step_sensitivity` with ``z = [x_k, u, Theta]``,
shared with the Cramer-Rao bound of :mod:`estimators.crb`.

References
----------
.. [1] A. Perrusquia and W. Guo, "Physics informed trajectory inference of a class of nonlinear
       systems using a closed-loop output error technique", IEEE T-SMC: Systems 53(12), 2023,
       §VI (model), eq. (48) (case E), Fig. 9 (EKF_c, EKF_wc).
.. [2] E. Hairer, S. P. Norsett, G. Wanner, "Solving Ordinary Differential Equations I",
       §II.6 (the variational equation and internal differentiation).
"""

from __future__ import annotations

from typing import Final, Literal

import numba
import numpy as np
import numpy.typing as npt

from estimators.kalman import BatchEKF, check_covariance
from estimators.sensitivity import jacobian_and_forcing, rk4_step_sensitivity, sensitivity_work
from f16_env.model import (
    ACTION_LIMITS_DEG,
    G_SIGN_DEFAULT,
    K_SEED,
    N_INPUT,
    N_STATE,
    N_THETA,
    THETA_TRUE,
    check_g_sign,
)

__all__ = [
    "F16ProcessModel",
    "make_f16_ekf",
    "training_setup",
    "regressor_t",
    "default_process_noise",
    "MODELS",
    "THETA_NOMINAL",
]

Array = npt.NDArray[np.float64]
ModelName = Literal["true", "nominal", "joint"]
MODELS: Final = ("true", "nominal", "joint")  # the process models of make_f16_ekf

# The linear part of THETA_TRUE: the f and g coefficients (entries 16..21) set to zero.
THETA_NOMINAL: Final = np.concatenate([THETA_TRUE[:16], np.zeros(6)])
THETA_NOMINAL.setflags(write=False)

_NS = N_STATE + N_INPUT + N_THETA  # columns of the sensitivity [d/dx | d/du | d/dTheta]


@numba.njit(cache=True)
def _regressor_t(x, u, g_sign, out):
    J = np.empty((N_STATE, N_STATE))
    th = np.zeros(N_THETA)
    for i in range(x.shape[0]):
        jacobian_and_forcing(x[i], u[i], th, g_sign, -1, 0, J, out[i])


@numba.njit(cache=True)
def _propagate(x, v, theta, dt, g_sign, joint, closed_loop, K, limits, x_out, F_out):
    """Mean and Jacobian of the F-16 models for a batch (see F16ProcessModel.propagate)."""
    n = x.shape[0]
    S = np.zeros((N_STATE, _NS))  # zeros: the chain rule below reads the d/du columns
    work = sensitivity_work(_NS)
    u = np.empty(N_INPUT)
    dudx = np.zeros((N_INPUT, N_STATE))
    x4 = np.empty(N_STATE)
    dim = x.shape[1]
    # columns of the sensitivity needed: d/dx, + d/du (closed loop), + d/dTheta (joint)
    ncol = _NS if joint else (N_STATE + N_INPUT if closed_loop else N_STATE)
    for i in range(n):
        th = x[i, N_STATE:] if joint else theta[0]
        if closed_loop:
            for a in range(N_INPUT):
                ua = 0.0
                for b in range(N_STATE):
                    ua -= K[a, b] * (x[i, b] - v[i, b])  # u = -K (x - x_d)
                sat = ua > limits[a] or ua < -limits[a]
                u[a] = min(max(ua, -limits[a]), limits[a])
                for b in range(N_STATE):
                    dudx[a, b] = 0.0 if sat else -K[a, b]
        else:
            for a in range(N_INPUT):
                u[a] = v[i, a]
        for a in range(N_STATE):
            for c in range(ncol):
                S[a, c] = 1.0 if c == a else 0.0  # d x_k / d [x_k, u, Theta]
        rk4_step_sensitivity(x[i, :N_STATE], u, th, dt, g_sign, S, ncol, N_STATE, N_STATE + N_INPUT, x4, work)
        F = F_out[i]
        for a in range(N_STATE):
            for b in range(N_STATE):
                acc = S[a, b]
                if closed_loop:  # open loop leaves the d/du columns unset (never NaN * 0)
                    for c in range(N_INPUT):
                        acc += S[a, N_STATE + c] * dudx[c, b]  # chain rule through u = sat(-K(x - x_d))
                F[a, b] = acc
            x_out[i, a] = x4[a]
        if joint:
            for a in range(N_STATE):
                for c in range(N_THETA):
                    F[a, N_STATE + c] = S[a, N_STATE + N_INPUT + c]
            for a in range(N_STATE, dim):
                for b in range(dim):
                    F[a, b] = 1.0 if a == b else 0.0
                x_out[i, a] = x[i, a]  # random walk: Theta_{k+1} = Theta_k (+ noise)


def regressor_t(x: npt.ArrayLike, u: npt.ArrayLike, *, g_sign: float = G_SIGN_DEFAULT) -> Array:
    """The case-E regressor ``Phi(x, u)^T`` with ``dx/dt = Phi(x, u)^T Theta`` (seed eq. (48)).

    Parameters
    ----------
    x : array_like of shape (n_batch, 4)
        State, rad and rad/s.
    u : array_like of shape (n_batch, 2)
        Input, deg.
    g_sign : float, default -1
        Sign of ``g(x) u`` (see :mod:`f16_env.model`).

    Returns
    -------
    ndarray of shape (n_batch, 4, 22)
        Columns in Table II order.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != N_STATE:
        raise ValueError(f"`x` must have shape (n_batch, 4), got {x.shape}")
    if u.shape != (x.shape[0], N_INPUT):
        raise ValueError(f"`u` must have shape ({x.shape[0]}, 2), got {u.shape}")
    out = np.empty((x.shape[0], N_STATE, N_THETA))
    _regressor_t(x, u, check_g_sign(g_sign), out)
    return out


class F16ProcessModel:
    """One-step process model of the F-16 for :class:`~estimators.kalman.BatchEKF`.

    Parameters
    ----------
    model : {"true", "nominal", "joint"}
        See the module docstring.
    use_input : bool, default True
        Drive the model by the applied input (``dim_u = 2``, deg) or by the closed-loop law
        ``u = sat(-K (x - x_d))`` with the reference as input (``dim_u = 4``).
    theta : array_like of shape (22,), optional
        The aircraft's parameters for ``model="true"`` (default ``THETA_TRUE``); ignored otherwise
        (``"nominal"`` uses the linear part of ``THETA_TRUE``, ``"joint"`` its own state).
    g_sign : float, default -1
        Sign of ``g(x) u``.
    K : array_like of shape (2, 4), default K_SEED
        Gain of the closed-loop law (``use_input=False`` only), deg per rad.
    action_limits : (float, float) or None, default (21.5, 30.0)
        Surface limits applied by the closed-loop law, deg; None for no saturation.

    Attributes
    ----------
    dim_x : int
        4, or 26 for ``"joint"``.
    dim_u : int
        2 (applied input) or 4 (reference).
    n_dynamic : int
        4: the rows of ``F`` after the aircraft state (Theta, joint model) are the identity.
    """

    def __init__(
        self,
        *,
        model: ModelName = "true",
        use_input: bool = True,
        theta: npt.ArrayLike | None = None,
        g_sign: float = G_SIGN_DEFAULT,
        K: npt.ArrayLike = K_SEED,
        action_limits: tuple[float, float] | None = ACTION_LIMITS_DEG,
    ) -> None:
        if model not in MODELS:
            raise ValueError(f"`model` must be one of {MODELS}, got {model!r}")
        if not isinstance(use_input, (bool, np.bool_)):
            raise TypeError(f"`use_input` must be a bool, got {use_input!r}")
        self.model, self.use_input = model, bool(use_input)
        self.g_sign = check_g_sign(g_sign)
        th = THETA_TRUE if theta is None else np.asarray(theta, dtype=np.float64)
        if th.shape != (N_THETA,) or not np.all(np.isfinite(th)):
            raise ValueError(f"`theta` must be a finite array of shape (22,), got shape {th.shape}")
        self.theta = np.ascontiguousarray((THETA_NOMINAL if model == "nominal" else th)[None, :])
        K = np.array(K, dtype=np.float64)
        if K.shape != (N_INPUT, N_STATE) or not np.all(np.isfinite(K)):
            raise ValueError(f"`K` must be a finite array of shape (2, 4), got shape {K.shape}")
        self.K = K
        lim = np.full(N_INPUT, np.inf) if action_limits is None else np.array(action_limits, dtype=np.float64)
        if lim.shape != (N_INPUT,) or np.any(~(lim > 0)):
            raise ValueError(f"`action_limits` must be two positive numbers (deg) or None, got {action_limits!r}")
        self.action_limits = lim
        self._joint, self._closed_loop = model == "joint", not self.use_input
        self.dim_x = N_STATE + (N_THETA if model == "joint" else 0)
        self.n_dynamic = N_STATE  # Theta (joint) is a random walk: identity rows of F
        self.dim_u = N_INPUT if self.use_input else N_STATE

    def propagate(self, x: Array, u: Array, dt: float) -> tuple[Array, Array]:
        """Advance the mean by one RK4 step and return ``F = d x_{k+1} / d x_k``.

        Parameters
        ----------
        x : ndarray of shape (n_batch, dim_x)
            State (and, for ``"joint"``, Theta in its last 22 entries).
        u : ndarray of shape (n_batch, dim_u)
            Applied input (deg), or the reference ``x_d`` for ``use_input=False``.
        dt : float
            Step, s.

        Returns
        -------
        x_next : ndarray of shape (n_batch, dim_x)
        F : ndarray of shape (n_batch, dim_x, dim_x)
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim_x:
            raise ValueError(f"`x` must have shape (n_batch, {self.dim_x}), got {x.shape}")
        if u.shape != (x.shape[0], self.dim_u):
            raise ValueError(f"`u` must have shape ({x.shape[0]}, {self.dim_u}), got {u.shape}")
        x_next = np.empty_like(x)
        F = np.empty((x.shape[0], self.dim_x, self.dim_x))
        self.propagate_into(x, u, float(dt), x_next, F)
        return x_next, F

    def propagate_into(self, x: Array, u: Array, dt: float, x_out: Array, F_out: Array) -> None:
        """Unchecked :meth:`propagate` writing into preallocated arrays (the filter's hot path).

        Parameters
        ----------
        x : ndarray of shape (n_batch, dim_x)
        u : ndarray of shape (n_batch, dim_u)
        dt : float
            Step, s.
        x_out : ndarray of shape (n_batch, dim_x)
            Receives the new mean.
        F_out : ndarray of shape (n_batch, dim_x, dim_x)
            Receives the Jacobian.

        Notes
        -----
        All arrays must be C-contiguous float64 of those shapes; nothing is checked.
        """
        _propagate(x, u, self.theta, dt, self.g_sign, self._joint, self._closed_loop, self.K, self.action_limits, x_out, F_out)


def default_process_noise(model: ModelName, *, use_input: bool = True, param_noise: float = 1e-6) -> Array:
    """Default per-step process noise covariance of each model (dt = 0.01 s).

    With the applied input (``use_input=True``):

    - ``"true"``: ``1e-8 I`` -- a floor; the plant has no process noise and the filter's model is
      the plant (see the module docstring).
    - ``"nominal"``: ``diag(1e-4, 1e-4, 1e-1, 1e-2)`` -- the dropped ``f`` and ``g u`` terms act
      on p_s and r_s and reach ~10 rad/s^2 on p_s (0.1 rad/s per step) at full aileron. With
      the LQR on z, smaller values do a little better (0.40 with ``diag(1e-6, 1e-6, 1e-2,
      1e-3)`` against 0.47, seeds 0-3 of ``benchmarks/bench_kalman.py``), but with the LQR
      acting on the filter's own estimate those let the aircraft leave the envelope (seeds 0
      and 1), while this default holds it at 0.47.
    - ``"joint"``: ``diag(3e-5 I_4, param_noise I_22)`` -- process noise on x and a slow random
      walk on Theta, so the parameter covariance does not collapse and the filter can leave the
      wrong linearisation of its first seconds (Theta_0 = 0). Tuned together with
      ``theta_prior_std`` (default 3) by grids on seeds 0-7 of ``benchmarks/bench_kalman.py``
      (std 1-10, param_noise 0 and 1e-9 - 1e-5, x block 1e-8 - 1e-3), in three settings: LQR
      on z; LQR on the filter's own estimate with a 3 deg multi-sine on the input; the same
      without excitation. With the LQR on z, a small x block is best (0.095-0.10 with std 3-5,
      param_noise 3e-7 - 1e-6, x block 1e-8 - 1e-6); but with the LQR on the estimate an x block
      <= 1e-5 lets the aircraft drift off the estimate on seed 4 (and std 5 on 2-3 of 4 seeds),
      and std >= 8 falls into wrong local solutions even with the LQR on z. The default
      (std 3, param_noise 1e-6, x block 3e-5) kept all 8 seeds in every setting: attenuation
      0.135 (LQR on z), 0.132 (LQR on the estimate, 3 deg multi-sine) and 0.165 (no excitation),
      mean over seeds 0-7 (param_noise 1e-7 or 3e-7 give the same within 0.01). Note that a
      prior std of 3 puts A[2, 0] = -30.6 ten sigma from Theta_0 = 0: the data pull it there
      (CRB ~4 %), but the wider priors that would cover it make the filter less robust.

    Without the input (``use_input=False``) the x block is ``diag(1e-6, 1e-6, 1e-1, 1e-2)`` for
    every model: the closed-loop law ``-K (x - x_d)`` cannot know the part of the applied input
    the controller derived from its own (noisy) measurement, tens of degrees when the LQR acts on
    z. (Grid on seeds 0-3: p_s entry 1e-2 / 1e-1 / 1: 0.51 / 0.45 / 0.56 for ``"true"``.)

    Parameters
    ----------
    model : {"true", "nominal", "joint"}
    use_input : bool, default True
    param_noise : float, default 1e-6
        Per-step random-walk variance of each Theta entry (``"joint"`` only).

    Returns
    -------
    ndarray of shape (4, 4) or (26, 26)

    Raises
    ------
    ValueError
        If ``model`` is unknown.
    """
    if model not in MODELS:
        raise ValueError(f"`model` must be one of {MODELS}, got {model!r}")
    if not use_input:
        qx = np.array([1e-6, 1e-6, 1e-1, 1e-2])
    elif model == "true":
        qx = np.full(N_STATE, 1e-8)
    elif model == "nominal":
        qx = np.array([1e-4, 1e-4, 1e-1, 1e-2])
    else:
        qx = np.full(N_STATE, 3e-5)
    if model == "joint":
        return np.diag(np.r_[qx, np.full(N_THETA, float(param_noise))])
    return np.diag(qx)


def _as_cov(value: npt.ArrayLike, name: str, dim: int) -> Array:
    m = np.asarray(value, dtype=np.float64)
    if m.ndim == 0:
        m = float(m) * np.eye(dim)
    elif m.ndim == 1 and m.shape[0] == dim:
        m = np.diag(m)
    return check_covariance(m, name, dim)


def make_f16_ekf(
    *,
    model: ModelName = "true",
    use_input: bool = True,
    process_noise: npt.ArrayLike | None = None,
    param_noise: float = 1e-6,
    measurement_noise: npt.ArrayLike = 0.1,
    x0: npt.ArrayLike | None = None,
    P0: npt.ArrayLike | None = None,
    theta0: npt.ArrayLike | None = None,
    theta_prior_std: float | npt.ArrayLike = 3.0,
    dt: float = 0.01,
    n_batch: int = 1,
    **model_kwargs: object,
) -> BatchEKF:
    """A :class:`~estimators.kalman.BatchEKF` over an :class:`F16ProcessModel` with ``z = x + v``.

    Parameters
    ----------
    model, use_input
        See :class:`F16ProcessModel`.
    process_noise : float, (dim_x,) or (dim_x, dim_x), optional
        Per-step ``Q``; a scalar or vector is ``c I`` or a diagonal. Default
        :func:`default_process_noise`. For ``"joint"`` a scalar or 4-vector sets the ``x`` block
        only and ``param_noise`` the Theta block.
    param_noise : float, default 1e-6
        Per-step random-walk variance of each Theta entry (``"joint"`` only).
    measurement_noise : float, (4,) or (4, 4), default 0.1
        ``R`` (the env's ``noise_cov``); must be positive definite.
    x0 : array_like of shape (4,) or (n_batch, 4), optional
        Initial state estimate (default zeros).
    P0 : array_like of shape (4, 4), optional
        Initial covariance of the state part (default ``R``, the uncertainty of a first
        measurement).
    theta0 : array_like of shape (22,), optional
        Initial Theta for ``"joint"`` (default zeros: no parameter known).
    theta_prior_std : float or (22,), default 3.0
        Prior standard deviation of Theta for ``"joint"`` (the same for every entry: no scale
        is assumed known; see :func:`default_process_noise` for the tuning).
    dt : float, default 0.01
        Step, s.
    n_batch : int, default 1
    **model_kwargs
        ``theta``, ``g_sign``, ``K``, ``action_limits`` of :class:`F16ProcessModel`.

    Returns
    -------
    BatchEKF
        ``H = [I_4, 0]`` (the sensor measures the aircraft state only).

    Raises
    ------
    ValueError
        On an invalid covariance or argument (the message names it).
    """
    pm = F16ProcessModel(model=model, use_input=use_input, **model_kwargs)  # type: ignore[arg-type]
    d = pm.dim_x
    R = _as_cov(measurement_noise, "measurement_noise", N_STATE)
    if np.min(np.linalg.eigvalsh(R)) <= 0:
        raise ValueError("`measurement_noise` must be positive definite for the EKF")
    if process_noise is None:
        Q = default_process_noise(model, use_input=use_input, param_noise=param_noise)
    else:
        qn = np.asarray(process_noise, dtype=np.float64)
        if model == "joint" and (qn.ndim == 0 or qn.shape == (N_STATE,)):
            qx = _as_cov(qn, "process_noise", N_STATE)
            Q = np.zeros((d, d))
            Q[:N_STATE, :N_STATE] = qx
            Q[N_STATE:, N_STATE:] = _as_cov(param_noise, "param_noise", N_THETA)
        else:
            Q = _as_cov(qn, "process_noise", d)
    x0 = np.zeros(N_STATE) if x0 is None else np.asarray(x0, dtype=np.float64)
    if x0.shape not in ((N_STATE,), (n_batch, N_STATE)):
        raise ValueError(f"`x0` must have shape (4,) or ({n_batch}, 4), got {x0.shape}")
    Px = R.copy() if P0 is None else _as_cov(P0, "P0", N_STATE)
    H = np.zeros((N_STATE, d))
    H[:, :N_STATE] = np.eye(N_STATE)
    if model == "joint":
        th0 = np.zeros(N_THETA) if theta0 is None else np.asarray(theta0, dtype=np.float64)
        if th0.shape != (N_THETA,) or not np.all(np.isfinite(th0)):
            raise ValueError(f"`theta0` must be a finite array of shape (22,), got shape {th0.shape}")
        std = np.broadcast_to(np.asarray(theta_prior_std, dtype=np.float64), (N_THETA,))
        if not np.all(std > 0) or not np.all(np.isfinite(std)):
            raise ValueError(f"`theta_prior_std` must be positive and finite, got {theta_prior_std!r}")
        x0 = np.concatenate([np.broadcast_to(x0, (n_batch, N_STATE)), np.broadcast_to(th0, (n_batch, N_THETA))], axis=1)
        P0_full = np.zeros((d, d))
        P0_full[:N_STATE, :N_STATE] = Px
        P0_full[N_STATE:, N_STATE:] = np.diag(std**2)
        Px = P0_full
    return BatchEKF(process_model=pm, H=H, R=R, Q=Q, x0=x0, P0=Px, dt=dt, n_batch=n_batch)


def training_setup(ekf: BatchEKF) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """What an EKF wrapper keeps of a new filter to freeze and restart its parameters.

    Parameters
    ----------
    ekf : BatchEKF
        A filter from :func:`make_f16_ekf`, before any step.

    Returns
    -------
    (Q_train, Q_frozen, theta_prior)
        The process noise while learning; the same with the parameter block zeroed (``training =
        False``: the parameters become consider states and stop drifting); the parameters' prior
        mean and covariance (a reset that starts over restores them).
    """
    q_train = ekf.Q.copy()
    q_frozen = q_train.copy()
    q_frozen[N_STATE:, N_STATE:] = 0.0
    return q_train, q_frozen, (ekf.x[0, N_STATE:].copy(), ekf.P[0, N_STATE:, N_STATE:].copy())
