"""State feedback for the aircraft: the LQR gain from the CARE and the law ``u = -K (x - x_d)``.

It lives in the env layer because every layer above flies the aircraft with it: the agents'
:class:`agents.lqr.LQRPolicy`, the estimators' excitation design (which may not import the
agents) and the benchmarks' controllers.

Contents
--------
- :func:`effective_input_matrix` -- ``B + g_sign g`` at a frozen ``gamma``, the input matrix an LQR sees.
- :func:`lqr_gain` -- ``K = R^-1 B^T S``, S from the continuous algebraic Riccati equation (scipy).
- :func:`state_feedback_action` -- ``clip(-K (x - x_d) / limits, -1, 1)``, the env's normalised action.

Examples
--------
>>> import numpy as np
>>> from f16_env.model import ACTION_LIMITS_DEG, K_SEED
>>> state_feedback_action(np.zeros(4), np.array([0.0, 0.1, 0.0, 0.0]), K_SEED, ACTION_LIMITS_DEG).round(3)
array([-0.457,  0.064])
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import solve_continuous_are

from f16_env.model import B_MATRIX, G_SIGN_DEFAULT, N_INPUT, N_STATE, check_g_sign

__all__ = ["check_matrix", "effective_input_matrix", "lqr_gain", "state_feedback_action"]


def check_matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    """``value`` as a finite float array of ``shape``; raises ``ValueError`` naming ``name`` otherwise."""
    arr = np.array(value, dtype=float, ndmin=2)
    if arr.shape != shape:
        raise ValueError(f"`{name}` must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite")
    return arr


def effective_input_matrix(g_sign: float = G_SIGN_DEFAULT, gamma: float = 1.0) -> np.ndarray:
    """``B + g_sign g`` at a frozen ``gamma`` (1 at zero sideslip): the input matrix the LQR sees.

    Parameters
    ----------
    g_sign : float
        Sign of g.
    gamma : float
        Frozen value of ``gamma(x)`` in [0, 1].
    """
    b = np.array(B_MATRIX)
    b[2, 0] += check_g_sign(g_sign) * 0.7 * gamma
    b[3, 1] += g_sign * 0.7 * gamma
    return b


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
