"""Constants of the F-16 lateral/directional model of Perrusquia & Guo (2023), §VI.

Units, declared once for the whole package:

- state ``x = [beta, phi, p_s, r_s]``: sideslip (rad), roll angle (rad), stability-axis roll
  rate (rad/s) and yaw rate (rad/s);
- input ``u = [delta_a, delta_r]``: aileron and rudder deflection in **degrees** (the seed's B
  and K are per degree);
- time in seconds.

The model is

.. math::  \\dot x = A x + B u + f(x) + s_g\\, g(x) u

with ``gamma(x) = exp(-beta^2 / (2 * 1.5^2))`` and ``c(x) = cos(0.1 p_s - 1.5) sin(0.1 r_s)``,
``f(x) = [0, 0, 0.7 gamma + 0.075 c, 0.7 gamma + 0.01 c]`` and
``g(x) u = [0, 0, 0.7 gamma delta_a, 0.7 gamma delta_r]``.

The sign ``s_g``: read literally (``s_g = +1``) the seed's own LQR gain does not stabilise the
origin (an eigenvalue of ``A - (B + g(0)) K`` has real part +54), which breaks its Assumption 4.
With ``s_g = -1`` every frozen ``gamma`` in [0, 1] gives a stable closed loop, so the package uses
``G_SIGN_DEFAULT = -1`` and keeps Table II's values (+0.7) as the parameters. ``G_SIGN_LITERAL``
reproduces the literal reading. See ``tests/test_model.py::test_g_sign_stability``.

The 22 parameters ``THETA_TRUE`` are in the order of the seed's Table II: the 12 non-zero entries
of A row by row, the 4 non-zero entries of B row by row, the two ``f`` coefficients of the p_s
row, the two of the r_s row, then the two entries of g.
"""

from __future__ import annotations

from typing import Final

import numpy as np

__all__ = [
    "A_MATRIX",
    "B_MATRIX",
    "K_SEED",
    "THETA_TRUE",
    "THETA_NAMES",
    "THETA_DESCRIPTIONS",
    "STATE_NAMES",
    "STATE_UNITS",
    "INPUT_NAMES",
    "N_STATE",
    "N_INPUT",
    "N_THETA",
    "G_SIGN_DEFAULT",
    "G_SIGN_LITERAL",
    "ACTION_LIMITS_DEG",
    "AIRSPEED_FTPS",
    "ALPHA_TRIM_DEG",
    "GAMMA_WIDTH_RAD",
    "theta_to_matrices",
    "check_g_sign",
]

N_STATE: Final = 4
N_INPUT: Final = 2
N_THETA: Final = 22

STATE_NAMES: Final = ("beta", "phi", "p_s", "r_s")
STATE_UNITS: Final = ("rad", "rad", "rad/s", "rad/s")
INPUT_NAMES: Final = ("delta_a", "delta_r")  # deg, deg

AIRSPEED_FTPS: Final = 502.0  # true airspeed of the trim point, ft/s (sea level)
ALPHA_TRIM_DEG: Final = 2.11  # trim angle of attack, deg
GAMMA_WIDTH_RAD: Final = 1.5  # width of gamma(x) = exp(-beta^2 / (2 * 1.5^2)), rad

# Physical surface limits of the F-16, deg (aileron, rudder).
ACTION_LIMITS_DEG: Final = (21.5, 30.0)

# State matrix, 1/s (rows: d beta, d phi, d p_s, d r_s).
A_MATRIX: Final = np.array(
    [
        [-0.322, 0.064, 0.0364, -0.9917],
        [0.0, 0.0, 1.0, 0.0393],
        [-30.6490, 0.0, -3.6784, 0.6646],
        [8.5395, 0.0, -0.0254, -0.4764],
    ]
)
A_MATRIX.setflags(write=False)

# Input matrix, (rad/s^2 or rad/s) per deg.
B_MATRIX: Final = np.array([[0.0, 0.0], [0.0, 0.0], [-0.7331, 0.1315], [-0.0319, -0.062]])
B_MATRIX.setflags(write=False)

# The seed's LQR gain, deg per rad (per rad/s), u = -K (x - x_d).
K_SEED: Final = np.array(
    [
        [36.0977, -98.2690, -94.5559, -20.8372],
        [2.2735, 19.2498, 19.1944, -91.8249],
    ]
)
K_SEED.setflags(write=False)

G_SIGN_DEFAULT: Final = -1.0  # g(x) u enters with a minus sign: the seed's K stabilises
G_SIGN_LITERAL: Final = 1.0  # the seed's text read literally: the seed's K does not stabilise

# (row, column) of A and B for the first 16 entries of theta, in Table II order.
_A_INDEX: Final = ((0, 0), (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 0), (2, 2), (2, 3), (3, 0), (3, 2), (3, 3))
_B_INDEX: Final = ((2, 0), (2, 1), (3, 0), (3, 1))

THETA_NAMES: Final = (
    "A_beta_beta", "A_beta_phi", "A_beta_p", "A_beta_r",
    "A_phi_p", "A_phi_r",
    "A_p_beta", "A_p_p", "A_p_r",
    "A_r_beta", "A_r_p", "A_r_r",
    "B_p_da", "B_p_dr", "B_r_da", "B_r_dr",
    "f_p_gamma", "f_p_cs", "f_r_gamma", "f_r_cs",
    "g_p_da", "g_r_dr",
)  # fmt: skip

THETA_DESCRIPTIONS: Final = tuple(
    [f"A[{i},{j}]: d{STATE_NAMES[i]}/dt per {STATE_NAMES[j]}" for i, j in _A_INDEX]
    + [f"B[{i},{j}]: d{STATE_NAMES[i]}/dt per deg of {INPUT_NAMES[j]}" for i, j in _B_INDEX]
    + [
        "coefficient of gamma(x) in d p_s/dt",
        "coefficient of cos(0.1 p_s - 1.5) sin(0.1 r_s) in d p_s/dt",
        "coefficient of gamma(x) in d r_s/dt",
        "coefficient of cos(0.1 p_s - 1.5) sin(0.1 r_s) in d r_s/dt",
        "coefficient of g_sign * gamma(x) * delta_a in d p_s/dt",
        "coefficient of g_sign * gamma(x) * delta_r in d r_s/dt",
    ]
)

THETA_TRUE: Final = np.array(
    [A_MATRIX[i, j] for i, j in _A_INDEX]
    + [B_MATRIX[i, j] for i, j in _B_INDEX]
    + [0.7, 0.075, 0.7, 0.01, 0.7, 0.7]
)
THETA_TRUE.setflags(write=False)


def theta_to_matrices(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a parameter vector into ``(A, B, nonlinear)``.

    Parameters
    ----------
    theta : array of shape (22,) or (n_batch, 22)
        Parameters in Table II order.

    Returns
    -------
    A : array of shape (..., 4, 4)
    B : array of shape (..., 4, 2)
    nonlinear : array of shape (..., 6)
        ``[f_p_gamma, f_p_cs, f_r_gamma, f_r_cs, g_p_da, g_r_dr]``.

    Examples
    --------
    >>> A, B, nl = theta_to_matrices(THETA_TRUE)
    >>> bool(np.array_equal(A, A_MATRIX)), bool(np.array_equal(B, B_MATRIX))
    (True, True)
    """
    theta = np.asarray(theta, dtype=float)
    if theta.shape[-1] != N_THETA:
        raise ValueError(f"`theta` must have {N_THETA} entries in its last axis, got shape {theta.shape}")
    lead = theta.shape[:-1]
    a = np.zeros(lead + (N_STATE, N_STATE))
    b = np.zeros(lead + (N_STATE, N_INPUT))
    for k, (i, j) in enumerate(_A_INDEX):
        a[..., i, j] = theta[..., k]
    for k, (i, j) in enumerate(_B_INDEX):
        b[..., i, j] = theta[..., 12 + k]
    return a, b, theta[..., 16:].copy()


def check_g_sign(g_sign: float) -> float:
    """Return ``g_sign`` as a float, raising unless it is +1 or -1.

    Parameters
    ----------
    g_sign : float
        The sign of g(x) u in the dynamics.

    Raises
    ------
    ValueError
        If ``g_sign`` is not -1 (default, stabilising) or +1 (the seed read literally).
    """
    if not isinstance(g_sign, (int, float, np.floating, np.integer)) or float(g_sign) not in (-1.0, 1.0):
        raise ValueError(
            f"`g_sign` must be -1.0 (G_SIGN_DEFAULT, stabilising) or +1.0 (G_SIGN_LITERAL), got {g_sign!r}"
        )
    return float(g_sign)
