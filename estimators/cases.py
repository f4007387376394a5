"""The seed's five cases as presets of the CLOE estimator (seed §IV-V).

A case is not code: it is a choice of basis, of where the basis input comes from, of where the
excitation tau is added, and of default gains.

===== ================== ================ ============= ==========================================
case  basis (p)          input source     tau site      seed section / equations
===== ================== ================ ============= ==========================================
A     physical (22)      ``"model"``      measurement   §IV-A, known K and x_d: v = -K(y-x_d-tau) (27)
B     closed_loop (26)   ``"reference"``  measurement   §IV-B, unknown K: input x_d + tau (31)
C     closed_loop (26)   ``"none"``       measurement   §IV-C, unknown K and x_d: input tau (38)
D     rnn (48 = 12x4)    ``"model"``      measurement   §V-A, RNN W^T Phi_w(y, v) (43), law (47)
E     physical (22)      ``"applied"``    input         §V-B, identification: u = -K(x_hat-x_d)+tau
===== ================== ================ ============= ==========================================

Case E uses the applied input (known to a wrapper, which passes the action to the env); the
seed's own reading, ``v = -K (y - x_d) + tau`` (eq. 48), is ``input_source="model"``, and with the
LQR acting on ``x_hat = y`` the two coincide except where the surfaces saturate.

Default gains: the seed's Table I for the gradient laws (:func:`estimators.laws.seed_gains`) and
the measured defaults of docs/cloe_design.md for the least-squares laws.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from estimators.bases import get_basis
from estimators.cloe import CLOEEstimator
from estimators.cloe_kernels import LAWS
from estimators.laws import seed_gains
from f16_env.model import G_SIGN_DEFAULT

__all__ = ["CasePreset", "CASES", "get_case", "make_estimator", "DEFAULT_LAW", "RPEM_DEFAULTS", "RLS_DEFAULTS"]

DEFAULT_LAW: Final = "rpem"

# Defaults of the least-squares laws (chosen by measurement, docs/cloe_design.md).
RPEM_DEFAULTS: Final = {
    "p0": 30.0,
    "forgetting": 1.0,
    "forgetting_final": 1.0,
    "forgetting_time": 20.0,
    "injection": 1.0,
    "injection_final": 0.0,
    "injection_time": 5.0,
}
# Case E ("rpem"): a tighter prior and no process noise on beta (its measurement is mostly noise:
# sigma 0.32 rad against a signal of a few hundredths), full on phi (the integrator that keeps an
# initial error), a tenth on the rates. Chosen by measurement, docs/cloe_design.md.
INPUT_TAU_RPEM: Final = {"p0": 10.0, "process_noise_shape": (0.0, 1.0, 0.1, 0.1)}
# Cases A-D (tau on the measurement): final process-noise intensity of the "rpem" law, rad^2/s.
MEASUREMENT_TAU_Q_FINAL: Final = 0.1
# The least-squares law on the seed's filter regressor needs an output injection (no Riccati).
RLS_DEFAULTS: Final = {**RPEM_DEFAULTS, "injection": 20.0, "injection_final": 0.2, "injection_time": 10.0}


@dataclass(frozen=True)
class CasePreset:
    """One seed case.

    Attributes
    ----------
    name : str
        ``"A"``-``"E"``.
    basis : str
        Basis name for :func:`estimators.bases.get_basis`.
    input_source : str
        ``"applied"``, ``"model"``, ``"reference"`` or ``"none"``.
    tau_site : str
        ``"measurement"`` or ``"input"``.
    tau_dim : int
        Width of tau (4 on the measurement, 2 on the input, deg).
    description : str
        One line.
    """

    name: str
    basis: str
    input_source: str
    tau_site: str
    tau_dim: int
    description: str


CASES: Final = {
    "A": CasePreset("A", "physical", "model", "measurement", 4, "known K and trajectory (seed §IV-A)"),
    "B": CasePreset("B", "closed_loop", "reference", "measurement", 4, "unknown K, known trajectory (§IV-B)"),
    "C": CasePreset("C", "closed_loop", "none", "measurement", 4, "unknown K and trajectory (§IV-C)"),
    "D": CasePreset("D", "rnn", "model", "measurement", 4, "physics-informed RNN (§V-A)"),
    "E": CasePreset("E", "physical", "applied", "input", 2, "identification, tau on the input (§V-B)"),
}


def get_case(case: str) -> CasePreset:
    """Return the preset of a case.

    Parameters
    ----------
    case : str
        ``"A"``-``"E"``.

    Returns
    -------
    CasePreset

    Raises
    ------
    ValueError
        If ``case`` is not one of ``"A"``-``"E"``.
    """
    if case not in CASES:
        raise ValueError(f"`case` must be one of {sorted(CASES)}, got {case!r}")
    return CASES[case]


def make_estimator(
    case: str = "E",
    *,
    law: str = DEFAULT_LAW,
    n_batch: int = 1,
    dt: float = 0.01,
    g_sign: float = G_SIGN_DEFAULT,
    noise_cov: npt.ArrayLike = 0.1,
    **gains: Any,
) -> CLOEEstimator:
    """Build the CLOE estimator of a case with its default gains (overridable).

    Parameters
    ----------
    case : str
        ``"A"``-``"E"``.
    law : str
        A registered law (:data:`estimators.cloe_kernels.LAWS`). The gradient laws default to
        Table I (lambda, Gamma), with no output injection (the seed); the least-squares laws to
        ``RPEM_DEFAULTS``; a law added with :func:`~estimators.cloe_kernels.register_law` to the
        estimator's own defaults and ``gains``.
    n_batch : int
        Batch size.
    dt : float
        Step, s.
    g_sign : float
        Sign of g in the physical basis.
    noise_cov : float or array
        Measurement covariance R.
    **gains
        Any keyword of :class:`~estimators.cloe.CLOEEstimator` (``input_source`` and
        ``tau_site`` too, to depart from the preset).

    Returns
    -------
    CLOEEstimator

    Raises
    ------
    ValueError
        On an unknown case or law.

    Examples
    --------
    >>> est = make_estimator("E", law="rpem")
    >>> est.n_params, est.input_source, est.tau_site
    (22, 'applied', 'input')
    """
    preset = get_case(case)
    if law not in LAWS:
        raise ValueError(f"`law` must be one of {list(LAWS)}, got {law!r}")
    basis = get_basis(preset.basis, g_sign=g_sign)
    kwargs: dict[str, Any] = {"input_source": preset.input_source, "tau_site": preset.tau_site}
    if law in ("gradient", "normalized_gradient"):
        lam, gamma = seed_gains(case, basis.n_params)
        kwargs.update(lam=lam, gamma=gamma, injection=0.0, injection_final=0.0)
        if law == "normalized_gradient":
            kwargs.update(nu=1.0, gamma=np.full(basis.n_params, 1000.0))
    elif law in ("rls", "rpem"):
        kwargs.update(RPEM_DEFAULTS)
        if law == "rls":
            kwargs.update(RLS_DEFAULTS, lam=seed_gains(case, basis.n_params)[0])
        elif preset.tau_site == "measurement":
            # rpem: tau on the measurement is not a trajectory of the model, so the process noise
            # (``injection_final`` is its intensity under this law) keeps a floor
            kwargs.update(injection_final=MEASUREMENT_TAU_Q_FINAL)
        else:
            kwargs.update(INPUT_TAU_RPEM)
    kwargs.update(gains)
    return CLOEEstimator(basis, n_batch=n_batch, dt=dt, law=law, noise_cov=noise_cov, **kwargs)
