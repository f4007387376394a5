"""The LQR baseline policy: ``u = -K (x_hat - x_d)``, mapped to the env's normalised action.

The law and the gain design live in :mod:`f16_env.control` (the estimators' excitation design flies
the same law); ``lqr_gain`` and ``effective_input_matrix`` are re-exported here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from f16_env.control import check_matrix, effective_input_matrix, lqr_gain, state_feedback_action
from f16_env.model import ACTION_LIMITS_DEG, A_MATRIX, K_SEED, N_INPUT, N_STATE

__all__ = ["LQRPolicy", "lqr_gain", "effective_input_matrix"]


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
        self.K = check_matrix("K", K, (N_INPUT, N_STATE))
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
        return state_feedback_action(x_hat, x_d, self.K, self.action_limits).astype(np.float32)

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
