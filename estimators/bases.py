"""Basis libraries (regressors) for the seed's cases A-E.

Every basis writes the model as ``dy/dt = Phi(y, s)^T Theta`` (eq. 3/6 for A and E, eq. 30/31 for
B, eq. 37/38 for C, eq. 42/43 for D), with ``Phi`` of shape ``(p, 4)``. The input ``s`` depends
on the case: the control input ``u`` (deg, 2 entries) for A, D and E; the reference plus
excitation ``x_d + tau`` (4 entries) for B; the excitation ``tau`` alone (4 entries) for C.

The bases, derived from the model of :mod:`f16_env.model` (``gamma = exp(-beta^2/4.5)``,
``c = cos(0.1 p_s - 1.5) sin(0.1 r_s)``, ``s_g`` the sign of g):

``"physical"`` (cases A and E, 22 parameters in Table II order)
    beta row: beta, phi, p_s, r_s; phi row: p_s, r_s; p_s row: beta, p_s, r_s; r_s row: beta, p_s,
    r_s; then delta_a, delta_r in the p_s row and in the r_s row; gamma, c in the p_s row; gamma,
    c in the r_s row; ``s_g gamma delta_a`` in the p_s row; ``s_g gamma delta_r`` in the r_s row.
    Exact: ``Phi^T THETA_TRUE`` is the model.

``"closed_loop"`` (cases B and C, 26 parameters, eq. 28-29 and 35-37)
    Under ``u = -K (x - s)`` the closed loop is ``dx/dt = F(x) + G(x) s`` with
    ``F = A x + f - (B + s_g g) K x`` and ``G = (B + s_g g) K``. The beta row keeps beta, phi,
    p_s, r_s (4) and the phi row p_s, r_s (2); the p_s and r_s rows each get beta, phi, p_s, r_s,
    gamma, c and the four entries of s (10 each): 4 + 2 + 10 + 10 = 26, the seed's count. The
    products ``gamma * K x`` and ``gamma * K s`` of the g term are absorbed into the linear
    columns, exact at ``gamma = 1`` (beta = 0); the remainder is the approximation error
    ``epsilon_f`` of eq. (26), of relative size ``1 - gamma ~ beta^2 / 4.5``. For case C the
    reference is not an input: for a constant reference its effect ``G x_d`` is absorbed by the
    ``gamma`` column (``gamma ~ 1`` acts as a bias), as eq. (35) asks; a time-varying reference
    makes the parameters time-varying (the seed's Remark 2).

``"rnn"`` (case D, ``W`` of shape (12, 4), eq. 42-47)
    One basis vector for all four rows, ``Phi_w = [beta, phi, p_s, r_s, delta_a, delta_r, gamma,
    c, gamma delta_a, gamma delta_r, cos(0.1 p_s - 1.5), sin(0.1 r_s)]``: the states, inputs and
    every distinct nonlinear term of the model and its two factors (12, the seed's count). The
    flattened parameter vector is ``Theta[k * 4 + j] = W[k, j]`` and ``Phi = Phi_w (x) I_4``, so
    ``Phi^T Theta = W^T Phi_w`` (eq. 43) and the law (47) is the vector law (18) on this basis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Final

import numba
import numpy as np

from f16_env.model import (
    A_MATRIX,
    B_MATRIX,
    G_SIGN_DEFAULT,
    GAMMA_WIDTH_RAD,
    K_SEED,
    N_STATE,
    STATE_NAMES,
    THETA_NAMES,
    THETA_TRUE,
    check_g_sign,
)

__all__ = ["Basis", "get_basis", "CASE_BASIS", "BASIS_NAMES", "rnn_model_rhs_row", "rnn_model_jacobian_row"]

_GAMMA_SCALE = 1.0 / (2.0 * GAMMA_WIDTH_RAD**2)  # 1/rad^2


@numba.njit(cache=True, inline="always")
def _features(y):
    """gamma, d gamma/d beta, c, dc/dp, dc/dr at one state."""
    beta, p, r = y[0], y[2], y[3]
    gamma = math.exp(-beta * beta * _GAMMA_SCALE)
    cos_p, sin_p = math.cos(0.1 * p - 1.5), math.sin(0.1 * p - 1.5)
    cos_r, sin_r = math.cos(0.1 * r), math.sin(0.1 * r)
    return gamma, -2.0 * _GAMMA_SCALE * beta * gamma, cos_p * sin_r, -0.1 * sin_p * sin_r, 0.1 * cos_p * cos_r


# ---- physical basis (cases A, E) -------------------------------------------------------------
@numba.njit(cache=True)
def physical_regressor_row(y, inp, g_sign, out):
    """Phi(y, u) of eq. (3)/(6), shape (22, 4), for one state ``y`` and input ``u`` (deg)."""
    gamma, _, cs, _, _ = _features(y)
    out[:, :] = 0.0
    for k in range(4):
        out[k, 0] = y[k]
    out[4, 1], out[5, 1] = y[2], y[3]
    out[6, 2], out[7, 2], out[8, 2] = y[0], y[2], y[3]
    out[9, 3], out[10, 3], out[11, 3] = y[0], y[2], y[3]
    out[12, 2], out[13, 2], out[14, 3], out[15, 3] = inp[0], inp[1], inp[0], inp[1]
    out[16, 2], out[17, 2], out[18, 3], out[19, 3] = gamma, cs, gamma, cs
    out[20, 2] = g_sign * gamma * inp[0]
    out[21, 3] = g_sign * gamma * inp[1]


@numba.njit(cache=True)
def physical_regressor_jacobian_row(y, inp, g_sign, out):
    """d Phi[k, i] / d y_j of the physical basis, shape (22, 4, 4)."""
    _, dgamma, _, dcs_dp, dcs_dr = _features(y)
    out[:, :, :] = 0.0
    for k in range(4):
        out[k, 0, k] = 1.0
    out[4, 1, 2], out[5, 1, 3] = 1.0, 1.0
    out[6, 2, 0], out[7, 2, 2], out[8, 2, 3] = 1.0, 1.0, 1.0
    out[9, 3, 0], out[10, 3, 2], out[11, 3, 3] = 1.0, 1.0, 1.0
    out[16, 2, 0], out[18, 3, 0] = dgamma, dgamma
    out[17, 2, 2], out[17, 2, 3], out[19, 3, 2], out[19, 3, 3] = dcs_dp, dcs_dr, dcs_dp, dcs_dr
    out[20, 2, 0] = g_sign * dgamma * inp[0]
    out[21, 3, 0] = g_sign * dgamma * inp[1]


# ---- closed-loop basis (cases B, C) ----------------------------------------------------------
@numba.njit(cache=True)
def closed_loop_regressor_row(y, inp, g_sign, out):
    """Psi(y, s) of eq. (29)/(31) and Omega(y, tau) of eq. (37)/(38), shape (26, 4)."""
    gamma, _, cs, _, _ = _features(y)
    out[:, :] = 0.0
    for k in range(4):
        out[k, 0] = y[k]
    out[4, 1], out[5, 1] = y[2], y[3]
    for row, base in ((2, 6), (3, 16)):
        for k in range(4):
            out[base + k, row] = y[k]
            out[base + 6 + k, row] = inp[k]
        out[base + 4, row] = gamma
        out[base + 5, row] = cs


@numba.njit(cache=True)
def closed_loop_regressor_jacobian_row(y, inp, g_sign, out):
    """d Psi[k, i] / d y_j of the closed-loop basis, shape (26, 4, 4)."""
    _, dgamma, _, dcs_dp, dcs_dr = _features(y)
    out[:, :, :] = 0.0
    for k in range(4):
        out[k, 0, k] = 1.0
    out[4, 1, 2], out[5, 1, 3] = 1.0, 1.0
    for row, base in ((2, 6), (3, 16)):
        for k in range(4):
            out[base + k, row, k] = 1.0
        out[base + 4, row, 0] = dgamma
        out[base + 5, row, 2] = dcs_dp
        out[base + 5, row, 3] = dcs_dr


# ---- RNN basis (case D) ----------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _rnn_features(y, inp):
    """phi_w(y, v) of eq. (42): the RNN basis's 12 features (``_RNN_FEATURES`` order)."""
    gamma, _, cs, _, _ = _features(y)
    p, r = y[2], y[3]
    return (
        y[0], y[1], p, r, inp[0], inp[1], gamma, cs, gamma * inp[0], gamma * inp[1],
        math.cos(0.1 * p - 1.5), math.sin(0.1 * r),
    )  # fmt: skip


@numba.njit(cache=True)
def rnn_regressor_row(y, inp, g_sign, out):
    """Phi_w(y, v) (x) I_4 of eq. (42)/(43), shape (48, 4); ``Theta[k*4+j] = W[k, j]``."""
    phi_w = _rnn_features(y, inp)
    out[:, :] = 0.0
    for k in range(12):
        for j in range(4):
            out[k * 4 + j, j] = phi_w[k]


@numba.njit(cache=True, inline="always")
def _rnn_feature_derivatives(y, inp):
    """The nonzero d phi_w[k] / d y besides d phi_w[k] / d y_k = 1 (k < 4), in this order:
    ``d6/d beta, d7/dp, d7/dr, d8/d beta, d9/d beta, d10/dp, d11/dr``."""
    _, dgamma, _, dcs_dp, dcs_dr = _features(y)
    p, r = y[2], y[3]
    return dgamma, dcs_dp, dcs_dr, dgamma * inp[0], dgamma * inp[1], -0.1 * math.sin(0.1 * p - 1.5), 0.1 * math.cos(0.1 * r)


@numba.njit(cache=True)
def rnn_regressor_jacobian_row(y, inp, g_sign, out):
    """d Phi[k, i] / d y_j of the RNN basis, shape (48, 4, 4)."""
    d6, d7p, d7r, d8, d9, d10, d11 = _rnn_feature_derivatives(y, inp)
    # d phi_w[k] / d y as (k, j, value) triples.
    out[:, :, :] = 0.0
    for j in range(4):
        for k in range(4):
            out[k * 4 + j, j, k] = 1.0
        out[6 * 4 + j, j, 0] = d6
        out[7 * 4 + j, j, 2] = d7p
        out[7 * 4 + j, j, 3] = d7r
        out[8 * 4 + j, j, 0] = d8
        out[9 * 4 + j, j, 0] = d9
        out[10 * 4 + j, j, 2] = d10
        out[11 * 4 + j, j, 3] = d11


# The RNN model's right-hand side and Jacobian without forming Phi (48 x 4, 4 nonzeros per row of
# 12) or its derivative (48 x 4 x 4, 40 nonzeros): the sums of the generic Phi^T Theta over the
# nonzero terms, in the same order (so the same numbers). Case D's rpem step evaluates them four
# and once per step.
@numba.njit(cache=True)
def rnn_model_rhs_row(y, inp, theta, g_sign, out):
    """``Phi^T Theta`` of the RNN basis, eq. (43): ``out_j = sum_k W[k, j] phi_w[k]``, (4,)."""
    phi_w = _rnn_features(y, inp)
    for j in range(4):
        acc = 0.0
        for k in range(12):
            acc += phi_w[k] * theta[k * 4 + j]
        out[j] = acc


@numba.njit(cache=True)
def rnn_model_jacobian_row(y, inp, theta, g_sign, jac):
    """``d(Phi^T Theta)/dy`` of the RNN basis, (4, 4): ``sum_k W[k, j] d phi_w[k] / d y``."""
    d6, d7p, d7r, d8, d9, d10, d11 = _rnn_feature_derivatives(y, inp)
    for j in range(4):
        w = theta[j::4]  # W[:, j]
        jac[j, 0] = ((0.0 + w[0] * 1.0) + w[6] * d6 + w[8] * d8) + w[9] * d9
        jac[j, 1] = 0.0 + w[1] * 1.0
        jac[j, 2] = ((0.0 + w[2] * 1.0) + w[7] * d7p) + w[10] * d10
        jac[j, 3] = ((0.0 + w[3] * 1.0) + w[7] * d7r) + w[11] * d11


@numba.njit(cache=True)
def _regressor_batch(kernel, y, inp, g_sign, out):
    for i in range(y.shape[0]):
        kernel(y[i], inp[i], g_sign, out[i])


@numba.njit(cache=True)
def _state_jacobian_batch(jac_kernel, y, inp, theta, g_sign, work, out):
    shared = theta.shape[0] == 1
    for i in range(y.shape[0]):
        jac_kernel(y[i], inp[i], g_sign, work)
        th = theta[0] if shared else theta[i]
        for a in range(N_STATE):
            for b in range(N_STATE):
                acc = 0.0
                for k in range(th.shape[0]):
                    acc += th[k] * work[k, a, b]
                out[i, a, b] = acc


def _closed_loop_theta(K: np.ndarray, g_sign: float) -> np.ndarray:
    """Parameters of the closed-loop basis under u = -K (x - s), exact at gamma = 1."""
    g0 = np.zeros_like(B_MATRIX)
    g0[2, 0], g0[3, 1] = 0.7, 0.7
    input_gain = (B_MATRIX + g_sign * g0) @ K  # G at gamma = 1, (4, 4)
    drift = A_MATRIX - input_gain
    theta = [*A_MATRIX[0], A_MATRIX[1, 2], A_MATRIX[1, 3]]
    for row, f_cs in ((2, 0.075), (3, 0.01)):
        theta += [*drift[row], 0.7, f_cs, *input_gain[row]]
    return np.array(theta)


def _rnn_theta(g_sign: float) -> np.ndarray:
    w = np.zeros((12, 4))
    w[0:4] = A_MATRIX.T
    w[4:6] = B_MATRIX.T
    w[6, 2:4] = 0.7
    w[7, 2], w[7, 3] = 0.075, 0.01
    w[8, 2], w[9, 3] = g_sign * 0.7, g_sign * 0.7
    return w.reshape(-1)


_RNN_FEATURES: Final = (
    *STATE_NAMES, "delta_a", "delta_r", "gamma", "cs", "gamma_delta_a", "gamma_delta_r", "cos_p", "sin_r",
)  # fmt: skip
_CLOSED_LOOP_NAMES: Final = (
    *THETA_NAMES[:6],
    *[f"{row}_{col}" for row in ("p", "r") for col in (*STATE_NAMES, "gamma", "cs", "s_beta", "s_phi", "s_p", "s_r")],
)


@dataclass(frozen=True)
class Basis:
    """A regressor library ``Phi(y, s)`` with ``dy/dt = Phi^T Theta``.

    Attributes
    ----------
    name : str
        ``"physical"``, ``"closed_loop"`` or ``"rnn"``.
    n_params : int
        Number of parameters p.
    input_dim : int
        Width of the input signal ``s`` (2 for a control input, 4 for a reference/excitation).
    param_names : tuple of str
        One name per parameter.
    g_sign : float
        Sign of g used by the basis (only the physical basis depends on it).
    regressor_row : numba function
        ``(y (4,), s (input_dim,), g_sign, out (p, 4)) -> None``, for fused kernels.
    regressor_jacobian_row : numba function
        ``(y, s, g_sign, out (p, 4, 4)) -> None``, ``out[k, i, j] = d Phi[k, i] / d y_j``.
    """

    name: str
    n_params: int
    input_dim: int
    param_names: tuple[str, ...]
    g_sign: float
    regressor_row: Callable = field(repr=False)
    regressor_jacobian_row: Callable = field(repr=False)

    def _check(self, y: np.ndarray, inp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y = np.ascontiguousarray(y, dtype=np.float64)
        inp = np.ascontiguousarray(inp, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != N_STATE:
            raise ValueError(f"`y` must have shape (n_batch, 4), got {y.shape}")
        if inp.shape != (y.shape[0], self.input_dim):
            raise ValueError(f"`inp` must have shape ({y.shape[0]}, {self.input_dim}), got {inp.shape}")
        return y, inp

    def regressor(self, y: np.ndarray, inp: np.ndarray) -> np.ndarray:
        """Evaluate ``Phi(y, s)``, shape ``(n_batch, p, 4)`` (eq. 3/6, 29/31, 37/38, 42/43).

        Parameters
        ----------
        y : array of shape (n_batch, 4)
            State (rad, rad/s).
        inp : array of shape (n_batch, input_dim)
            The basis input ``s`` (deg for a control input, state units for a reference).
        """
        y, inp = self._check(y, inp)
        out = np.empty((y.shape[0], self.n_params, N_STATE))
        _regressor_batch(self.regressor_row, y, inp, self.g_sign, out)
        return out

    def state_jacobian(self, y: np.ndarray, inp: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Jacobian ``d(Phi^T Theta)/dy``, shape ``(n_batch, 4, 4)``.

        Parameters
        ----------
        y, inp
            As in :meth:`regressor`.
        theta : array of shape (p,) or (n_batch, p)
            Parameters.
        """
        y, inp = self._check(y, inp)
        theta = np.ascontiguousarray(np.atleast_2d(theta), dtype=np.float64)
        if theta.shape[1] != self.n_params or theta.shape[0] not in (1, y.shape[0]):
            raise ValueError(f"`theta` must have shape ({self.n_params},) or (n_batch, {self.n_params}), got {theta.shape}")
        out = np.empty((y.shape[0], N_STATE, N_STATE))
        work = np.empty((self.n_params, N_STATE, N_STATE))
        _state_jacobian_batch(self.regressor_jacobian_row, y, inp, theta, self.g_sign, work, out)
        return out

    def theta_true(self, K: np.ndarray = K_SEED) -> np.ndarray:
        """Parameters that reproduce the true aircraft in this basis.

        Exact for the physical and RNN bases; for the closed-loop basis exact at gamma = 1 under
        ``u = -K (x - s)`` (the remainder is eq. 26's approximation error).

        Parameters
        ----------
        K : array of shape (2, 4)
            Control gain (deg/rad), used by the closed-loop basis only.
        """
        if self.name == "physical":
            return np.array(THETA_TRUE)
        if self.name == "closed_loop":
            return _closed_loop_theta(np.asarray(K, dtype=float), self.g_sign)
        return _rnn_theta(self.g_sign)


_KERNELS: Final = {
    "physical": (22, 2, THETA_NAMES, physical_regressor_row, physical_regressor_jacobian_row),
    "closed_loop": (26, 4, _CLOSED_LOOP_NAMES, closed_loop_regressor_row, closed_loop_regressor_jacobian_row),
    "rnn": (
        48, 2, tuple(f"W_{feat}_{STATE_NAMES[j]}" for feat in _RNN_FEATURES for j in range(4)),
        rnn_regressor_row, rnn_regressor_jacobian_row,
    ),
}  # fmt: skip

BASIS_NAMES: Final = tuple(_KERNELS)
CASE_BASIS: Final = {"A": "physical", "B": "closed_loop", "C": "closed_loop", "D": "rnn", "E": "physical"}


def get_basis(name: str, *, g_sign: float = G_SIGN_DEFAULT) -> Basis:
    """Return the basis of a seed case (``"A"``-``"E"``) or by name (``"physical"``, ...).

    Parameters
    ----------
    name : str
        A case letter or a basis name.
    g_sign : float
        -1 (default) or +1, the sign of g (see :mod:`f16_env.model`).

    Raises
    ------
    ValueError
        If ``name`` is unknown or ``g_sign`` is not +-1.

    Examples
    --------
    >>> get_basis("E").n_params, get_basis("B").n_params, get_basis("D").n_params
    (22, 26, 48)
    """
    key = CASE_BASIS.get(name, name)
    if key not in _KERNELS:
        raise ValueError(f"`name` must be one of {sorted(CASE_BASIS)} or {list(_KERNELS)}, got {name!r}")
    n_params, input_dim, names, row, jac_row = _KERNELS[key]
    return Basis(key, n_params, input_dim, tuple(names), check_g_sign(g_sign), row, jac_row)
