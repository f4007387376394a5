"""State feedback for the aircraft: the LQR gain from the CARE and the law ``u = -K (x - x_d)``.

It lives in the env layer because every layer above flies the aircraft with it: the agents'
:class:`agents.lqr.LQRPolicy`, the estimators' excitation design (which may not import the
agents) and the benchmarks' controllers.

Contents
--------
- :func:`effective_input_matrix` -- ``B + g_sign g`` at a frozen ``gamma``, the input matrix an LQR sees.
- :func:`lqr_gain` -- ``K = R^-1 B^T S``, S from the continuous algebraic Riccati equation (scipy).
- :func:`design_model` -- ``(A, B + g)`` of an aircraft ``theta`` at zero sideslip, the model an LQR design sees.
- :func:`care_gain` -- the LQR gain of an aircraft ``theta`` (of its :func:`design_model`).
- :func:`state_feedback_action` -- ``clip(-K (x - x_d) / limits, -1, 1)``, the env's normalised action.
- :func:`reward_optimal_hold` -- the steady state and action that cost least, per the env's reward,
  while the roll reference holds: what the reward asks of a settled controller.

Examples
--------
>>> import numpy as np
>>> from f16_env.model import ACTION_LIMITS_DEG, K_SEED
>>> state_feedback_action(np.zeros(4), np.array([0.0, 0.1, 0.0, 0.0]), K_SEED, ACTION_LIMITS_DEG).round(3)
array([-0.457,  0.064])
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
import numpy.typing as npt
from scipy.linalg import solve_continuous_are

from f16_env.config import DEFAULT_ACTION_COST, DEFAULT_STATE_COST, make_config
from f16_env.model import ACTION_LIMITS_DEG, B_MATRIX, G_SIGN_DEFAULT, N_INPUT, N_STATE, N_THETA, THETA_TRUE, check_g_sign, theta_to_matrices

__all__ = [
    "CARE_Q",
    "CARE_R",
    "care_gain",
    "check_matrix",
    "check_theta",
    "design_model",
    "effective_input_matrix",
    "lqr_gain",
    "reward_optimal_hold",
    "state_feedback_action",
]

# The weights of the CARE designs (``LQRPolicy.from_model``, ``lqr_care``): the seed's roll
# emphasis (the reference is a roll angle), inputs per degree.
CARE_Q: Final = np.diag([1.0, 100.0, 1.0, 1.0])
CARE_R: Final = 0.01 * np.eye(2)


def check_matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    """``value`` as a finite float array of ``shape``; raises ``ValueError`` naming ``name`` otherwise.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : array_like
        The matrix.
    shape : tuple of int
        Its required shape.
    """
    arr = np.array(value, dtype=float, ndmin=2)
    if arr.shape != shape:
        raise ValueError(f"`{name}` must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite")
    return arr


def effective_input_matrix(g_sign: float = G_SIGN_DEFAULT, gamma: float = 1.0, theta: npt.ArrayLike | None = None) -> np.ndarray:
    """``B + g_sign g`` at a frozen ``gamma`` (1 at zero sideslip): the input matrix the LQR sees.

    Parameters
    ----------
    g_sign : float
        Sign of g.
    gamma : float
        Frozen value of ``gamma(x)`` in [0, 1].
    theta : array of shape (22,), optional
        The aircraft's parameters (Table II order), whose B entries and g coefficients are used;
        default the seed's (``THETA_TRUE``).
    """
    if theta is None:
        b, g = np.array(B_MATRIX), (0.7, 0.7)
    else:
        _, b, nonlinear = theta_to_matrices(check_theta(theta))
        g = (nonlinear[4], nonlinear[5])
    b[2, 0] += check_g_sign(g_sign) * g[0] * gamma
    b[3, 1] += g_sign * g[1] * gamma
    return b


def design_model(theta: npt.ArrayLike = THETA_TRUE, *, g_sign: float = G_SIGN_DEFAULT) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B + g_sign g)`` of the aircraft ``theta`` at zero sideslip (``gamma = 1``): the
    model :func:`care_gain` designs with.

    Parameters
    ----------
    theta : array of shape (22,)
        Parameters in Table II order (default the seed's).
    g_sign : float
        Sign of g.

    Returns
    -------
    A : (4, 4) array
    B : (4, 2) array
    """
    theta = check_theta(theta)
    return theta_to_matrices(theta)[0], effective_input_matrix(g_sign, 1.0, theta)


def care_gain(
    theta: npt.ArrayLike = THETA_TRUE, Q: npt.ArrayLike = CARE_Q, R: npt.ArrayLike = CARE_R, *, g_sign: float = G_SIGN_DEFAULT
) -> np.ndarray:
    """The LQR gain of the aircraft ``theta``: :func:`lqr_gain` of its :func:`design_model` (its
    ``A`` and :func:`effective_input_matrix` at ``gamma = 1``, the linearisation at zero sideslip).

    Parameters
    ----------
    theta : array of shape (22,)
        Parameters in Table II order (default the seed's).
    Q, R : arrays (4, 4) and (2, 2)
        Weights of the design (default :data:`CARE_Q`, :data:`CARE_R`, ``LQRPolicy.from_model``'s).
    g_sign : float
        Sign of g.

    Returns
    -------
    K : (2, 4) array, deg per rad (rad/s)

    Raises
    ------
    ValueError
        If ``theta`` is not 22 finite numbers, or the Riccati equation has no stabilising
        solution for this aircraft (e.g. ``theta = 0``: no input reaches the state).
    """
    a, b = design_model(theta, g_sign=g_sign)
    try:
        gain = lqr_gain(a, b, Q, R)
    except np.linalg.LinAlgError as err:  # no stabilising solution of the Riccati equation
        raise ValueError(f"no LQR gain for this `theta`: {err}") from err
    if not np.all(np.isfinite(gain)) or np.linalg.eigvals(a - b @ gain).real.max() >= 0.0:
        raise ValueError("no stabilising LQR gain for this `theta`")
    return gain


def check_theta(theta: npt.ArrayLike) -> np.ndarray:
    """``theta`` as a finite float array of shape (22,); raises ``ValueError`` naming it otherwise.

    Parameters
    ----------
    theta : array_like
        A parameter vector in Table II order.
    """
    arr = np.array(theta, dtype=float)
    if arr.shape != (N_THETA,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"`theta` must be {N_THETA} finite numbers, got shape {arr.shape}")
    return arr


def lqr_gain(A: npt.ArrayLike, B: npt.ArrayLike, Q: npt.ArrayLike, R: npt.ArrayLike) -> np.ndarray:
    """Continuous-time LQR gain ``K = R^-1 B^T S`` with S from the algebraic Riccati equation.

    .. math:: \\min \\int_0^\\infty x^T Q x + u^T R u \\, dt, \\quad
              A^T S + S A - S B R^{-1} B^T S + Q = 0

    Parameters
    ----------
    A : (4, 4) array
    B : (4, 2) array
    Q : (4, 4) array, symmetric positive semi-definite
    R : (2, 2) array, symmetric positive definite

    Returns
    -------
    K : (2, 4) array

    Raises
    ------
    ValueError
        If a matrix has the wrong shape, or Q/R are not symmetric (semi-)definite.
    """
    a = check_matrix("A", A, (N_STATE, N_STATE))
    b = check_matrix("B", B, (N_STATE, N_INPUT))
    q = check_matrix("Q", Q, (N_STATE, N_STATE))
    r = check_matrix("R", R, (N_INPUT, N_INPUT))
    if not np.allclose(q, q.T) or np.linalg.eigvalsh(q).min() < -1e-12:
        raise ValueError(f"`Q` must be symmetric positive semi-definite, got {q.tolist()}")
    if not np.allclose(r, r.T) or np.linalg.eigvalsh(r).min() <= 0:
        raise ValueError(f"`R` must be symmetric positive definite, got {r.tolist()}")
    s = solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ s)


def state_feedback_action(x: npt.ArrayLike, x_d: npt.ArrayLike, gain: np.ndarray, action_limits: npt.ArrayLike) -> np.ndarray:
    """The env's normalised action of the law ``u = -K (x - x_d)`` (deg), clipped to [-1, 1].

    Parameters
    ----------
    x, x_d : array_like of shape (..., 4)
        The state the law acts on (true, measured or estimated) and the reference.
    gain : (2, 4) array
        ``K`` in deg per rad (rad/s); not checked here (callers check it once).
    action_limits : (2,) array_like
        Deflection of a unit action, deg.

    Returns
    -------
    ndarray of shape (..., 2), float64
    """
    command_deg = -(np.asarray(x, dtype=float) - np.asarray(x_d, dtype=float)) @ gain.T
    return np.clip(command_deg / action_limits, -1.0, 1.0)


def reward_optimal_hold(
    roll_reference: float,
    *,
    state_cost: npt.ArrayLike = DEFAULT_STATE_COST,
    action_cost: float | npt.ArrayLike = DEFAULT_ACTION_COST,
    theta: npt.ArrayLike = THETA_TRUE,
    g_sign: float = G_SIGN_DEFAULT,
    action_limits: npt.ArrayLike = ACTION_LIMITS_DEG,
) -> dict[str, Any]:
    """The equilibrium that the env's reward prefers while the roll reference holds at a value.

    Minimises the per-step cost of the reward ``exp(-cost)``, ``(x - x_d)^T diag(state_cost)
    (x - x_d) + action_cost |a|^2`` with ``x_d = (0, roll_reference, 0, 0)``, over the steady
    states ``f(x, a) = 0`` of the true dynamics (a normalised action ``a`` in [-1, 1]): the best
    a settled controller can do for that reward (``action_rate_cost`` plays no part: a steady
    state does not move its surfaces). Holding a bank needs some yaw rate and surface, so the
    optimum may trade roll error against them; where it does not, a steady roll offset of a
    learned policy is its own, not the reward's.

    Parameters
    ----------
    roll_reference : float
        The held roll reference, rad.
    state_cost, action_cost, theta, g_sign, action_limits
        The env's (``F16LateralEnv`` arguments of the same names).

    Returns
    -------
    dict
        ``state`` (4,), ``action`` (2,) normalised, ``cost`` and ``reward`` per step.

    Raises
    ------
    ValueError
        If ``roll_reference`` is not finite, an env argument is invalid (as the env says), or no
        steady state is found.
    """
    from scipy.optimize import minimize

    from f16_env.dynamics import state_derivative

    if not np.isfinite(roll_reference):
        raise ValueError(f"`roll_reference` must be finite, got {roll_reference!r}")
    # The env's own validation and broadcasting of its arguments.
    cfg = make_config(state_cost=state_cost, action_cost=action_cost, theta=theta, g_sign=g_sign, action_limits=action_limits)
    q, r, limits, th, g = cfg.state_cost, cfg.action_cost, cfg.action_limits, cfg.theta, cfg.g_sign
    x_d = np.array([0.0, float(roll_reference), 0.0, 0.0])

    def cost(v: np.ndarray) -> float:
        return float(q @ (v[:N_STATE] - x_d) ** 2 + r @ v[N_STATE:] ** 2)

    def steady(v: np.ndarray) -> np.ndarray:
        return state_derivative(v[None, :N_STATE], (v[N_STATE:] * limits)[None], th, g)[0]

    res = minimize(cost, np.r_[x_d, 0.0, 0.0], method="SLSQP", constraints=[{"type": "eq", "fun": steady}],
                   bounds=[(None, None)] * N_STATE + [(-1.0, 1.0)] * N_INPUT, options={"maxiter": 500, "ftol": 1e-14})  # fmt: skip
    if not res.success or np.max(np.abs(steady(res.x))) > 1e-9:
        raise ValueError(f"no steady state found for `roll_reference` {roll_reference!r}: {res.message}")
    return {"state": res.x[:N_STATE].copy(), "action": res.x[N_STATE:].copy(), "cost": float(res.fun), "reward": float(np.exp(-res.fun))}
