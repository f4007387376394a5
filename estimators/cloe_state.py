"""The CLOE estimator's memory: named fields, one record per batch row.

A :class:`~estimators.cloe.CLOEEstimator` keeps two NumPy structured arrays that the compiled
steps (:mod:`estimators.cloe_kernels`) read and write by name:

- ``config`` -- one record of settings shared by every row (:func:`config_dtype`);
- ``state`` -- one record per row, ``state[i].theta``, ``state[i].P``: the batch axis is the
  record axis (:func:`state_dtype`).

Structured arrays are ordinary arrays: numba caches the kernels compiled for them on disk, and
the estimator pickles, copies and saves like any array.

``state`` fields (per row)
--------------------------
========================= ================ ===================================================
field                     shape            meaning
========================= ================ ===================================================
``y``                     (4,)             estimated-model output y (eq. 6/16)
``theta``                 (p,)             parameter estimate Theta_hat
``P``                     (q, q)           covariance (least squares; for ``"rpem"`` of
                                           ``[y, Theta]``, q = p + 4) or information matrix
                                           (gradient laws)
``h``                     (p, 4)           filtered regressor h of eq. (14) (filter laws)
``free``                  (4,)             free response ``e^{-lambda t} x_tau(0)`` of eq. (16)
``l``                     (4,)             filtered model state l of eq. (14)
``t``                     ()               time since the row's reset, s
``forgetting``            ()               forgetting factor lambda_f(t)
``e``                     (4,)             output error of eq. (10) of the last step
``phi``                   (p, 4)           basis regressor ``Phi(y_k, s_k)`` of the last step
``x_d``                   (4,)             reference at t_k
``tau_measurement``       (4,)             excitation on the measurement at t_k (cases A-D)
``tau_input``             (2,)             excitation on the input at t_k, deg (case E)
``n_guard``               ()               how often the non-finite/overflow guard fired
``y_pred``                (4,)             this step's prediction y^-_{k+1} (work)
``M``, ``G``              (4, 4)           this step's ``dy_{k+1}/dy_k`` and input-to-state
                                           integral (work, ``"rpem"``)
others                                     scratch of the kernels (work, no meaning between
                                           steps)
========================= ================ ===================================================
"""

from __future__ import annotations

import numpy as np

__all__ = ["config_dtype", "state_dtype"]


def config_dtype(p: int) -> np.dtype:
    """The settings record of an estimator with ``p`` parameters.

    Parameters
    ----------
    p : int
        Number of parameters.

    Fields: ``dt`` (s), ``lam`` (filter gain of eq. 14, 1/s), ``nu`` (normalisation of the
    gradient law), ``forgetting_final`` and ``forgetting_rate`` (``lambda_f`` moves to its final
    value by this factor per step), ``injection``, ``injection_final``, ``injection_time`` (the
    schedule ``ell(t)``), ``trace_max``, ``p_floor``, ``y_max``, ``fd_step`` (relative step of the
    input derivative), ``p_reset``, ``process_noise_shape`` (4,), ``g_sign``, ``gamma`` (p,),
    ``noise_cov`` (4, 4) = R, ``noise_info`` (4, 4) = R^-1, ``theta_lo``, ``theta_hi`` (p,: the
    projection box) and ``K`` (2, 4, the gain of the ``"model"`` input, deg/rad).
    """
    scalars = (
        "dt", "lam", "nu", "forgetting_final", "forgetting_rate", "injection", "injection_final",
        "injection_time", "trace_max", "p_floor", "y_max", "fd_step", "p_reset", "g_sign",
    )  # fmt: skip
    fields = [(name, np.float64) for name in scalars]
    fields += [
        ("process_noise_shape", np.float64, (4,)),
        ("gamma", np.float64, (p,)),
        ("noise_cov", np.float64, (4, 4)),
        ("noise_info", np.float64, (4, 4)),
        ("theta_lo", np.float64, (p,)),
        ("theta_hi", np.float64, (p,)),
        ("K", np.float64, (2, 4)),
    ]
    return np.dtype(fields, align=True)


def state_dtype(p: int, q: int, m: int) -> np.dtype:
    """The per-row record of an estimator (see the module docstring for the fields).

    Parameters
    ----------
    p : int
        Number of parameters.
    q : int
        Side of the covariance ``P`` (p, or p + 4 for the joint covariance of ``"rpem"``).
    m : int
        Width of the basis input ``s``.
    """
    q_max = max(q, p + 4)
    return np.dtype(
        [
            ("y", np.float64, (4,)),
            ("theta", np.float64, (p,)),
            ("P", np.float64, (q, q)),
            ("h", np.float64, (p, 4)),
            ("free", np.float64, (4,)),
            ("l", np.float64, (4,)),
            ("t", np.float64),
            ("forgetting", np.float64),
            ("e", np.float64, (4,)),
            ("phi", np.float64, (p, 4)),
            ("x_d", np.float64, (4,)),
            ("tau_measurement", np.float64, (4,)),
            ("tau_input", np.float64, (2,)),
            ("n_guard", np.int64),
            # this step's intermediates, passed from one compiled stage to the next
            ("y_pred", np.float64, (4,)),
            ("M", np.float64, (4, 4)),
            ("G", np.float64, (4, 4)),
            # scratch of the kernels (per row, so that rows can run in parallel)
            ("s_shifted", np.float64, (m,)),
            ("vec", np.float64, (9, 4)),
            ("theta_new", np.float64, (p,)),
            ("dtheta", np.float64, (p,)),
            ("h_new", np.float64, (p, 4)),
            ("phi_work", np.float64, (p, 4)),
            ("dphi_work", np.float64, (p, 4, 4)),
            ("jac", np.float64, (4, 4)),
            ("P_old", np.float64, (q, q)),
            ("Ph", np.float64, (p, 4)),
            ("S", np.float64, (4, 4)),
            ("gn_rows", np.float64, (3, 4, q_max)),
            ("gn_small", np.float64, (4, 4, 4)),
        ],
        align=True,
    )
