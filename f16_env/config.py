"""Validated configuration shared by :class:`F16LateralEnv` and :class:`F16LateralVectorEnv`."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from f16_env.dynamics import as_theta_rows
from f16_env.model import ACTION_LIMITS_DEG, G_SIGN_DEFAULT, N_STATE, N_THETA, THETA_TRUE, check_g_sign
from f16_env.references import Reference, make_reference

__all__ = ["EnvConfig", "ReferenceFactory", "draw_theta", "make_config", "noise_covariance", "DEFAULT_ENVELOPE", "DEFAULT_STATE_COST"]

# Safe envelope |beta|, |phi| (rad), |p_s|, |r_s| (rad/s): far outside the seed's small-angle
# flight but inside what the linearised aerodynamics can claim to describe.
DEFAULT_ENVELOPE = (1.0, 3.0, 10.0, 10.0)
DEFAULT_STATE_COST = (1.0, 1.0, 0.1, 0.1)  # per rad^2 (beta, phi) and (rad/s)^2 (p_s, r_s)
DEFAULT_ACTION_COST = 0.01  # per unit normalised action squared


def noise_covariance(noise_cov: Any, name: str = "noise_cov", *, definite: bool = False) -> np.ndarray:
    """Return the sensor-noise covariance R (4x4) from a scalar, a 4-vector or a 4x4 matrix.

    Parameters
    ----------
    noise_cov : float, array (4,) or array (4, 4)
        ``c`` (R = c I), the diagonal, or the matrix.
    name : str
        Argument name used in error messages.
    definite : bool
        Require positive definiteness (estimators weighting by ``R^-1``), not semi-definiteness.

    Raises
    ------
    ValueError
        Unless the result is finite, symmetric and positive semi-definite (0 means no noise), or
        positive definite with ``definite=True``.

    Examples
    --------
    >>> noise_covariance(0.1).diagonal().tolist()
    [0.1, 0.1, 0.1, 0.1]
    """
    try:
        arr = np.asarray(noise_cov, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"`{name}` must be a scalar, a 4-vector or a 4x4 matrix, got {noise_cov!r}") from None
    if arr.ndim == 0:
        cov = float(arr) * np.eye(N_STATE)
    elif arr.shape == (N_STATE,):
        cov = np.diag(arr)
    elif arr.shape == (N_STATE, N_STATE):
        cov = arr.copy()
    else:
        raise ValueError(f"`{name}` must be a scalar, a 4-vector or a 4x4 matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(cov)):
        raise ValueError(f"`{name}` must be finite, got {noise_cov!r}")
    if not np.allclose(cov, cov.T, rtol=0, atol=1e-12 * max(1.0, np.abs(cov).max())):
        raise ValueError(f"`{name}` must be symmetric, got {cov.tolist()}")
    eig_min = float(np.linalg.eigvalsh(cov).min())
    if definite and eig_min <= 0.0:
        raise ValueError(f"`{name}` must be positive definite (R^-1 is used); smallest eigenvalue {eig_min:.3g}")
    if eig_min < -1e-12 * max(1.0, np.abs(cov).max()):
        raise ValueError(f"`{name}` must be positive semi-definite (0 means no noise); smallest eigenvalue {eig_min:.3g}")
    return cov


def _cholesky_psd(cov: np.ndarray) -> np.ndarray:
    """Lower factor L with L L^T = cov, also for singular (e.g. zero) covariances."""
    w, v = np.linalg.eigh(cov)
    factor = v * np.sqrt(np.clip(w, 0.0, None))
    _, r = np.linalg.qr(factor.T)  # factor factor^T = r^T r, r upper-triangular
    lower = r.T
    return np.ascontiguousarray(lower * np.sign(np.where(np.diag(lower) == 0, 1.0, np.diag(lower))))


def _positive_vector(name: str, value: Any, size: int, allow_zero: bool = False) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy() if np.ndim(value) == 0 else np.asarray(value, dtype=float)
    bad = arr.shape != (size,) or not np.all(np.isfinite(arr)) or np.any(arr < 0 if allow_zero else arr <= 0)
    if bad:
        rule = "non-negative" if allow_zero else "positive"
        raise ValueError(f"`{name}` must be a {rule} finite scalar or {size}-vector, got {value!r}")
    return arr


class ReferenceFactory:
    """Builds a fresh reference per call: ``make_reference(reference, **kwargs)``, or a copy of a
    :class:`Reference` instance (every sub-environment draws its own randomness).

    A class rather than a closure, so that a config, and the env holding it, pickles.

    Parameters
    ----------
    reference : str, callable or Reference
        As accepted by :func:`f16_env.references.make_reference`.
    kwargs : dict
        Parameters of a named reference.
    """

    def __init__(self, reference: Any, kwargs: dict) -> None:
        self.reference = reference
        self.kwargs = dict(kwargs)

    def __call__(self) -> Reference:
        """A new reference object."""
        if isinstance(self.reference, Reference):
            return copy.deepcopy(self.reference)
        return make_reference(self.reference, **self.kwargs)


@dataclass(frozen=True)
class EnvConfig:
    """Validated environment settings (see :class:`f16_env.env.F16LateralEnv` for meanings).

    Attributes
    ----------
    dt : float
        Control step, s.
    noise_cov, noise_chol : arrays (4, 4)
        Sensor-noise covariance R and its lower factor.
    action_limits : array (2,)
        Deflection of a unit action, deg.
    g_sign : float
        Sign of g.
    theta, theta_rows : arrays (22,), (1, 22)
        The aircraft's parameters.
    reference_factory : callable
        Builds a fresh reference object (one per sub-environment).
    initial_state_range, envelope, state_cost : arrays (4,)
        Half-width of the uniform initial state, safe envelope, reward weights of the state.
    action_cost : array (2,)
        Reward weights of the normalised action.
    action_rate_cost : array (2,)
        Reward weights of the normalised action's change over a step (0: off).
    theta_spread : array (22,)
        Relative half-width of each parameter's uniform draw at every reset (0: the aircraft
        ``theta`` in every episode; see :func:`draw_theta`).
    """

    dt: float
    noise_cov: np.ndarray
    noise_chol: np.ndarray
    action_limits: np.ndarray
    g_sign: float
    theta: np.ndarray
    theta_rows: np.ndarray
    reference_factory: Callable[[], Reference]
    initial_state_range: np.ndarray
    envelope: np.ndarray
    state_cost: np.ndarray
    action_cost: np.ndarray
    action_rate_cost: np.ndarray
    theta_spread: np.ndarray


def make_config(
    *,
    dt: float = 0.01,
    noise_cov: Any = 0.1,
    reference: Any = "square",
    reference_kwargs: dict | None = None,
    action_limits: Any = ACTION_LIMITS_DEG,
    g_sign: float = G_SIGN_DEFAULT,
    theta: Any = None,
    initial_state_range: Any = 0.05,
    envelope: Any = DEFAULT_ENVELOPE,
    state_cost: Any = DEFAULT_STATE_COST,
    action_cost: Any = DEFAULT_ACTION_COST,
    action_rate_cost: Any = 0.0,
    theta_spread: Any = 0.0,
) -> EnvConfig:
    """Validate the environment's arguments; every error names the argument and the value.

    Parameters
    ----------
    dt, noise_cov, reference, reference_kwargs, action_limits, g_sign, theta
        See :class:`f16_env.env.F16LateralEnv` (its Arguments table).
    initial_state_range, envelope, state_cost, action_cost, action_rate_cost, theta_spread
        See :class:`f16_env.env.F16LateralEnv`.

    Returns
    -------
    EnvConfig

    Raises
    ------
    ValueError, TypeError
        For any invalid argument.
    """
    if not isinstance(dt, (int, float, np.floating)) or not np.isfinite(dt) or not 0 < dt <= 0.1:
        raise ValueError(f"`dt` must be a number in (0, 0.1] s, got {dt!r}")
    cov = noise_covariance(noise_cov)
    kwargs = dict(reference_kwargs or {})
    make_reference(reference, **kwargs)  # validate now, not at the first reset

    theta_arr = np.array(THETA_TRUE if theta is None else theta, dtype=float)
    if theta_arr.shape != THETA_TRUE.shape or not np.all(np.isfinite(theta_arr)):
        raise ValueError(f"`theta` must be None or a finite vector of 22 parameters (Table II order), got shape {theta_arr.shape}")
    return EnvConfig(
        dt=float(dt),
        noise_cov=cov,
        noise_chol=_cholesky_psd(cov),
        action_limits=_positive_vector("action_limits", action_limits, 2),
        g_sign=check_g_sign(g_sign),
        theta=theta_arr,
        theta_rows=as_theta_rows(theta_arr, 1),
        reference_factory=ReferenceFactory(reference, kwargs),
        initial_state_range=_positive_vector("initial_state_range", initial_state_range, N_STATE, allow_zero=True),
        envelope=_positive_vector("envelope", envelope, N_STATE),
        state_cost=_positive_vector("state_cost", state_cost, N_STATE, allow_zero=True),
        action_cost=_positive_vector("action_cost", action_cost, 2, allow_zero=True),
        action_rate_cost=_positive_vector("action_rate_cost", action_rate_cost, 2, allow_zero=True),
        theta_spread=_theta_spread(theta_spread),
    )


def _theta_spread(value: Any) -> np.ndarray:
    spread = _positive_vector("theta_spread", value, N_THETA, allow_zero=True)
    if np.any(spread >= 1.0):
        # a spread of 1 or more can draw a parameter of the other sign (a rudder that rolls the other way)
        raise ValueError(f"`theta_spread` must be in [0, 1): each parameter keeps its sign, got {value!r}")
    return spread


def draw_theta(theta: np.ndarray, spread: np.ndarray, rng: np.random.Generator, n: int = 1) -> np.ndarray:
    """Aircraft for ``n`` new episodes: ``theta_i (1 + spread_i u_i)``, ``u_i ~ U(-1, 1)`` independent.

    Domain randomisation over the model's parameters: each episode flies another aircraft of
    the same structure (every parameter keeps its sign), the one an estimator's ``theta_hat``
    is then to find.

    Parameters
    ----------
    theta : array (22,)
        The nominal aircraft.
    spread : array (22,)
        Relative half-widths, in [0, 1).
    rng : numpy.random.Generator
        The env's generator.
    n : int
        Number of aircraft.

    Returns
    -------
    array (n, 22)
    """
    return theta * (1.0 + spread * rng.uniform(-1.0, 1.0, (n, theta.shape[0])))
