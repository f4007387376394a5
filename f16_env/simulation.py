"""The environment's per-step numerics, shared by the single and the vector environment.

One fused, batch-first numba kernel clips and scales the action, computes the reward
``exp(-cost)`` from the pre-step state, integrates the aircraft over the step (RK4, input
held), adds the sensor noise and checks the safe envelope. The single env is a batch of one over it.
"""

from __future__ import annotations

from typing import Final

import numba
import numpy as np

from f16_env.dynamics import _rk4_step
from f16_env.model import N_INPUT, N_STATE

__all__ = ["STATUS_OK", "STATUS_ENVELOPE", "STATUS_DIVERGED", "batch_step", "check_actions", "termination_reason"]

STATUS_OK: Final = 0
STATUS_ENVELOPE: Final = 1
STATUS_DIVERGED: Final = 2


@numba.njit(cache=True)
def _first_bad_action(actions):
    for i in range(actions.shape[0]):
        for j in range(actions.shape[1]):
            if not np.isfinite(actions[i, j]):
                return i
    return -1


@numba.njit(cache=True)
def _batch_step(
    x, actions, limits, dt, theta, g_sign, chol, std_normal, x_ref, q_cost, r_cost, envelope,
    u_out, z_out, reward_out, status_out, x_next,
):  # fmt: skip
    n = x.shape[0]
    for i in range(n):
        cost = 0.0
        for j in range(N_INPUT):
            a = min(1.0, max(-1.0, actions[i, j]))
            u_out[i, j] = a * limits[j]
            cost += r_cost[j] * a * a
        for j in range(N_STATE):
            err = x[i, j] - x_ref[i, j]
            cost += q_cost[j] * err * err
        # Bounded in (0, 1]: every step inside the envelope earns a positive reward, so leaving
        # the envelope (which ends the episode) never pays; lower cost still means more reward.
        reward_out[i] = np.exp(-cost)
    _rk4_step(x, u_out, dt, theta, g_sign, x_next)
    for i in range(n):
        status = STATUS_OK
        for j in range(N_STATE):
            if not np.isfinite(x_next[i, j]):
                status = STATUS_DIVERGED
        if status == STATUS_DIVERGED:
            status_out[i] = status
            continue  # keep the last finite state: nothing non-finite leaves the env
        for j in range(N_STATE):
            x[i, j] = x_next[i, j]
            if abs(x_next[i, j]) > envelope[j]:
                status = STATUS_ENVELOPE
        status_out[i] = status
        for j in range(N_STATE):
            acc = x[i, j]
            for k in range(j + 1):  # chol is lower-triangular
                acc += chol[j, k] * std_normal[i, k]
            z_out[i, j] = acc


def check_actions(actions: np.ndarray, n_batch: int) -> np.ndarray:
    """Return ``actions`` as a C-contiguous float64 ``(n_batch, 2)`` array.

    Parameters
    ----------
    actions : array-like
        Shape (2,) for a single env, (n_batch, 2) for a vector env.
    n_batch : int
        Number of aircraft.

    Raises
    ------
    ValueError
        If the shape is wrong or an entry is NaN or infinite (the message names the entry).
    """
    try:
        arr = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"`action` must be numeric with shape {(n_batch, 2) if n_batch > 1 else (2,)}: {err}") from None
    expected = (n_batch, N_INPUT) if n_batch > 1 else (N_INPUT,)
    if arr.shape != expected:
        raise ValueError(f"`action` must have shape {expected}, got {arr.shape}")
    arr = np.ascontiguousarray(arr.reshape(n_batch, N_INPUT))
    bad = _first_bad_action(arr)
    if bad >= 0:
        where = f" (sub-environment {bad})" if n_batch > 1 else ""
        raise ValueError(f"`action` must be finite, got {arr[bad].tolist()}{where}")
    return arr


def batch_step(
    x: np.ndarray,
    actions: np.ndarray,
    *,
    limits: np.ndarray,
    dt: float,
    theta: np.ndarray,
    g_sign: float,
    chol: np.ndarray,
    std_normal: np.ndarray,
    x_ref: np.ndarray,
    q_cost: np.ndarray,
    r_cost: np.ndarray,
    envelope: np.ndarray,
    u_out: np.ndarray,
    z_out: np.ndarray,
    reward_out: np.ndarray,
    status_out: np.ndarray,
    work: np.ndarray,
) -> None:
    """Advance a batch of aircraft by one control step, in place.

    Parameters
    ----------
    x : array (n, 4)
        True state, overwritten with the state at ``t + dt`` (kept where the step diverged).
    actions : array (n, 2)
        Validated normalised actions (see :func:`check_actions`); clipped to [-1, 1] here.
    limits : array (2,)
        Deflection of a unit action, deg.
    dt : float
        Control step, s.
    theta : array (1, 22) or (n, 22)
        Aircraft parameters.
    g_sign : float
        Sign of g.
    chol : array (4, 4)
        Lower Cholesky factor of the noise covariance R (zeros for no noise).
    std_normal : array (n, 4)
        Standard normal draws for the measurement noise at ``t + dt``.
    x_ref : array (n, 4)
        Reference at ``t`` (the cost uses the pre-step state, as Gymnasium's classic envs do).
    q_cost, r_cost : arrays (4,), (2,)
        Weights of the tracking cost (per rad^2) and of the normalised action.
    envelope : array (4,)
        Safe envelope, |x_i| <= envelope_i.
    u_out, z_out, reward_out, status_out, work
        Outputs: applied input (deg), measurement, reward, status (``STATUS_*``); scratch (n, 4).
    """
    _batch_step(
        x, actions, limits, dt, theta, g_sign, chol, std_normal, x_ref, q_cost, r_cost, envelope,
        u_out, z_out, reward_out, status_out, work,
    )  # fmt: skip


def termination_reason(status: int, x: np.ndarray, envelope: np.ndarray, names: tuple[str, ...]) -> str:
    """Human-readable reason for a non-OK ``status`` of one aircraft.

    Parameters
    ----------
    status : int
        ``STATUS_ENVELOPE`` or ``STATUS_DIVERGED``.
    x : array (4,)
        The aircraft's state.
    envelope : array (4,)
        The safe envelope.
    names : tuple of str
        State names.
    """
    if status == STATUS_DIVERGED:
        return "diverged: the integration produced a non-finite state"
    over = [f"|{names[j]}| = {abs(x[j]):.3g} > {envelope[j]:.3g}" for j in range(len(x)) if abs(x[j]) > envelope[j]]
    return "left the safe envelope: " + ", ".join(over)
