"""The LQR baseline policy: ``u = -K (x_hat - x_d)``, mapped to the env's normalised action."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import solve_continuous_are

from f16_env.model import ACTION_LIMITS_DEG, A_MATRIX, B_MATRIX, G_SIGN_DEFAULT, K_SEED, N_INPUT, N_STATE, check_g_sign

__all__ = ["LQRPolicy", "lqr_gain", "effective_input_matrix"]


def _matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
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
    a = _matrix("A", A, (N_STATE, N_STATE))
    b = _matrix("B", B, (N_STATE, N_INPUT))
    q = _matrix("Q", Q, (N_STATE, N_STATE))
    r = _matrix("R", R, (N_INPUT, N_INPUT))
    if not np.allclose(q, q.T) or np.linalg.eigvalsh(q).min() < -1e-12:
        raise ValueError(f"`Q` must be symmetric positive semi-definite, got {q.tolist()}")
    if not np.allclose(r, r.T) or np.linalg.eigvalsh(r).min() <= 0:
        raise ValueError(f"`R` must be symmetric positive definite, got {r.tolist()}")
    s = solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ s)


class LQRPolicy:
    """State feedback ``u = -K (x_hat - x_d)`` (deg), returned as the env's normalised action.

    Parameters
    ----------
    K : (2, 4) array
        Gain in deg per rad (rad/s); default the seed's gain ``K_SEED``.
    action_limits : (2,) array
        Deflection of a unit action, deg (the env's ``action_limits``).

    Examples
    --------
    >>> policy = LQRPolicy()
    >>> policy(np.zeros(4), np.array([0.0, 0.1, 0.0, 0.0])).round(3)
    array([-0.457,  0.064], dtype=float32)
    """

    def __init__(self, K: npt.ArrayLike = K_SEED, *, action_limits: npt.ArrayLike = ACTION_LIMITS_DEG) -> None:
        self.K = _matrix("K", K, (N_INPUT, N_STATE))
        limits = np.asarray(action_limits, dtype=float)
        if limits.shape != (N_INPUT,) or not np.all(limits > 0) or not np.all(np.isfinite(limits)):
            raise ValueError(f"`action_limits` must be 2 positive numbers (deg), got {action_limits!r}")
        self.action_limits = limits

    @classmethod
    def from_model(
        cls,
        A: npt.ArrayLike = A_MATRIX,
        B: npt.ArrayLike | None = None,
        Q: npt.ArrayLike = np.diag([1.0, 100.0, 1.0, 1.0]),
        R: npt.ArrayLike = np.eye(2) * 0.01,
        *,
        action_limits: npt.ArrayLike = ACTION_LIMITS_DEG,
    ) -> "LQRPolicy":
        """Design the gain with :func:`lqr_gain`; ``B`` defaults to :func:`effective_input_matrix`."""
        b = effective_input_matrix() if B is None else B
        return cls(lqr_gain(A, b, Q, R), action_limits=action_limits)

    def input_deg(self, x_hat: npt.ArrayLike, x_d: npt.ArrayLike) -> np.ndarray:
        """Commanded deflection ``-K (x_hat - x_d)`` in deg, shape (..., 2), before clipping."""
        return -(np.asarray(x_hat, dtype=float) - np.asarray(x_d, dtype=float)) @ self.K.T

    def __call__(self, x_hat: npt.ArrayLike, x_d: npt.ArrayLike) -> np.ndarray:
        """Normalised action for the env, clipped to [-1, 1], shape (..., 2), float32."""
        return np.clip(self.input_deg(x_hat, x_d) / self.action_limits, -1.0, 1.0).astype(np.float32)

    def predict(
        self,
        observation: np.ndarray | dict,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style ``predict``: ``(action, None)``.

        ``observation`` is the raw env's ``[z, x_d]``, an estimator wrapper's flat observation
        (whose first 8 entries are ``[x_hat, x_d]``), or a Dict observation with ``"x_hat"`` and
        ``"reference"``. A leading batch axis is kept.
        """
        if isinstance(observation, dict):
            x_hat, x_d = observation["x_hat"], observation["reference"]
        else:
            obs = np.asarray(observation, dtype=float)
            if obs.shape[-1] < 2 * N_STATE:
                raise ValueError(f"`observation` must have at least 8 entries [x_hat, x_d] in its last axis, got {obs.shape}")
            x_hat, x_d = obs[..., :N_STATE], obs[..., N_STATE : 2 * N_STATE]
        return self(x_hat, x_d), None
