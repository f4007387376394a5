"""The LQR baseline policies: ``u = -K (x_hat - x_d)``, mapped to the env's normalised action.

The law and the gain design live in :mod:`f16_env.control` (the estimators' excitation design flies
the same law); ``lqr_gain``, ``effective_input_matrix`` and ``design_model`` are re-exported here.

:data:`CONTROLLERS` names the fixed (untrained) references of the RL study and of
``f16-cloe evaluate --model NAME``:

| name | gain |
|---|---|
| ``lqr`` | the seed's ``K_SEED`` |
| ``lqr_care`` | the CARE design on the nominal model (:data:`~f16_env.control.CARE_Q`, :data:`~f16_env.control.CARE_R`) |
| ``lqr_adaptive`` | the same design re-done from the parameters in the observation (certainty equivalence, :class:`AdaptiveLQRPolicy`) |
"""

from __future__ import annotations

from typing import Any, Callable, Final

import numpy as np
import numpy.typing as npt

from f16_env.control import CARE_Q, CARE_R, care_gain, check_matrix, design_model, effective_input_matrix, lqr_gain, state_feedback_action
from f16_env.model import ACTION_LIMITS_DEG, A_MATRIX, G_SIGN_DEFAULT, K_SEED, N_INPUT, N_STATE, N_THETA, THETA_TRUE

__all__ = ["LQRPolicy", "AdaptiveLQRPolicy", "ADAPTIVE_SOURCES", "CONTROLLERS", "design_model", "make_controller", "lqr_gain", "effective_input_matrix"]

# The sources the study flies AdaptiveLQRPolicy on: flat observations [x_hat, x_d, theta_hat] (``cloe_theta_cold``
# has the same layout but differs from ``cloe_theta`` only in training, so it adds nothing for a fixed controller).
ADAPTIVE_SOURCES: Final = ("cloe_theta", "cloe_global", "oracle_theta")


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
        Q: npt.ArrayLike = CARE_Q,
        R: npt.ArrayLike = CARE_R,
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


class AdaptiveLQRPolicy:
    """Certainty-equivalence LQR: the gain re-designed from the parameters the agent is handed.

    Each row of the observation ``[x_hat, x_d, theta_hat]`` (30 entries: the ``cloe_theta``,
    ``cloe_global`` and ``oracle_theta`` sources) is flown with ``u = -K(theta_hat) (x_hat - x_d)``,
    ``K(theta)`` from :func:`f16_env.control.care_gain` (the CARE on the linearisation at zero
    sideslip). The gain is designed again when an entry of the model the design sees, ``A`` or
    ``B + g`` (:func:`f16_env.control.design_model`), has moved by more than ``tolerance`` of
    its own size since the row's last try (entries under 1 % of their matrix's largest count as
    that 1 %, so that the small input entries are watched as closely as the large ones); an
    estimate with no stabilising design (``theta_hat = 0`` at a cold start, or a wrong one) keeps
    the row's last gain, and the nominal design before any (counted in ``fallbacks``). This is the classic
    indirect adaptive controller, the model-based answer to "what is ``theta_hat`` worth to a
    controller"; it trusts every estimate it can design with (no gating on ``theta_std``).

    Parameters
    ----------
    Q, R : arrays (4, 4) and (2, 2)
        Weights of the design (default those of ``lqr_care``).
    tolerance : float
        Relative change of an entry of the design model that triggers a new design.
    g_sign : float
        Sign of g in the design model.
    action_limits : (2,) array
        Deflection of a unit action, deg.

    Examples
    --------
    >>> from f16_env.model import THETA_TRUE
    >>> policy = AdaptiveLQRPolicy()
    >>> obs = np.concatenate([np.zeros(4), [0.0, 0.1, 0.0, 0.0], THETA_TRUE])
    >>> bool(np.allclose(policy.predict(obs[None])[0], LQRPolicy.from_model()(obs[:4], obs[4:8])))
    True
    """

    def __init__(
        self,
        *,
        Q: npt.ArrayLike = CARE_Q,
        R: npt.ArrayLike = CARE_R,
        tolerance: float = 0.01,
        g_sign: float = G_SIGN_DEFAULT,
        action_limits: npt.ArrayLike = ACTION_LIMITS_DEG,
    ) -> None:
        if not np.isfinite(tolerance) or tolerance < 0:
            raise ValueError(f"`tolerance` must be a finite number >= 0, got {tolerance!r}")
        self.Q = check_matrix("Q", Q, (N_STATE, N_STATE))
        self.R = check_matrix("R", R, (N_INPUT, N_INPUT))
        self.tolerance = float(tolerance)
        self.g_sign = g_sign
        self.nominal = LQRPolicy(care_gain(THETA_TRUE, self.Q, self.R, g_sign=g_sign), action_limits=action_limits)
        self.redesigns = 0  # designs done
        self.fallbacks = 0  # estimates with no stabilising design
        self._designs: dict[int, tuple[tuple[np.ndarray, np.ndarray], np.ndarray]] = {}  # row -> ((A, B) last tried, K flown)

    def gain(self, theta_hat: npt.ArrayLike, row: int = 0) -> np.ndarray:
        """Row ``row``'s gain for ``theta_hat``: its last design, or a new one if ``theta_hat`` moved.

        Parameters
        ----------
        theta_hat : array of shape (22,)
            The parameters the row is handed.
        row : int
            The flight's index in the batch.

        Returns
        -------
        K : (2, 4) array
        """
        theta_hat = np.asarray(theta_hat, dtype=float)
        last = self._designs.get(row)
        model = design_model(theta_hat, g_sign=self.g_sign) if np.all(np.isfinite(theta_hat)) else None
        if last is not None and model is not None and not _moved(model, last[0], self.tolerance):
            return last[1]
        try:
            gain = care_gain(theta_hat, self.Q, self.R, g_sign=self.g_sign)
            self.redesigns += 1
        except ValueError:  # no stabilising design for this estimate: keep the gain flown so far
            self.fallbacks += 1
            gain = self.nominal.K if last is None else last[1]
        if model is not None:
            self._designs[row] = (model, gain)
        return gain

    def predict(
        self,
        observation: np.ndarray | dict,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style ``predict``: ``(action, None)`` for a batch of observations (or one).

        Parameters
        ----------
        observation : array (..., 30) or dict
            ``[x_hat, x_d, theta_hat]`` rows, or a Dict observation with ``"x_hat"``,
            ``"reference"`` and ``"theta_hat"``.
        state : None
            Unused (no recurrent state).
        episode_start : array of bool, optional
            Rows that start a flight forget their last design.
        deterministic : bool
            Unused (the law is deterministic).
        """
        if isinstance(observation, dict):
            obs = np.concatenate([np.asarray(observation[k], dtype=float) for k in ("x_hat", "reference", "theta_hat")], axis=-1)
        else:
            obs = np.asarray(observation, dtype=float)
        if obs.shape[-1] != 2 * N_STATE + N_THETA:
            raise ValueError(f"`observation` must have {2 * N_STATE + N_THETA} entries [x_hat, x_d, theta_hat] in its last axis, got {obs.shape}")
        rows = obs.reshape(-1, obs.shape[-1])
        if episode_start is not None:
            for i in np.flatnonzero(np.reshape(episode_start, -1)):
                self._designs.pop(int(i), None)
        actions = np.empty((rows.shape[0], N_INPUT), dtype=np.float32)
        for i, row in enumerate(rows):
            k = self.gain(row[2 * N_STATE :], i)
            actions[i] = state_feedback_action(row[:N_STATE], row[N_STATE : 2 * N_STATE], k, self.nominal.action_limits)
        return actions.reshape(obs.shape[:-1] + (N_INPUT,)), None


def _moved(model: tuple[np.ndarray, np.ndarray], last: tuple[np.ndarray, np.ndarray], tolerance: float) -> bool:
    """Whether an entry of ``model`` moved by more than ``tolerance`` of its size in ``last``."""
    for new, old in zip(model, last):
        size = np.maximum(np.abs(old), 0.01 * np.max(np.abs(old)))
        if np.any(np.abs(new - old) > tolerance * size):
            return True
    return False


CONTROLLERS: Final[dict[str, tuple[Callable[[], Any], str]]] = {
    "lqr": (LQRPolicy, "the seed's LQR gain K_SEED"),
    "lqr_care": (LQRPolicy.from_model, "the LQR gain of the CARE on the nominal model (Q = diag(1, 100, 1, 1), R = 0.01 I)"),
    "lqr_adaptive": (AdaptiveLQRPolicy, "lqr_care's design re-done from the observation's theta_hat (certainty equivalence)"),
}


def make_controller(name: str) -> Any:
    """A fresh fixed controller of :data:`CONTROLLERS` by name.

    Parameters
    ----------
    name : str
        ``"lqr"``, ``"lqr_care"`` or ``"lqr_adaptive"``.

    Returns
    -------
    LQRPolicy or AdaptiveLQRPolicy

    Raises
    ------
    ValueError
        If ``name`` is not a key of :data:`CONTROLLERS`.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"`name` must be one of {list(CONTROLLERS)}, got {name!r}")
    return CONTROLLERS[name][0]()
