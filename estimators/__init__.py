"""Estimators for F16Lateral: CLOE (Perrusquia & Guo 2023) and Kalman-filter baselines.

Contents
--------
- :mod:`estimators.bases` -- basis libraries of the seed's cases A-E.
- :mod:`estimators.excitation`, :mod:`estimators.pe_monitor` -- excitation signals and the PE level.
- :mod:`estimators.state_param`, :mod:`estimators.laws`, :mod:`estimators.cloe`,
  :mod:`estimators.cases` -- the CLOE core (free of Gymnasium) and its presets.
- :mod:`estimators.sensitivity` -- one RK4 step of the model with its exact sensitivities (the CRB
  and the joint EKF).
- :mod:`estimators.crb` -- the Cramer-Rao bound of the identification.
- :mod:`estimators.refinement`, :mod:`estimators.fit_guard` -- the online output-error fit of
  ``identify="global"`` and the guard that rolls a loaded fit back.
- :mod:`estimators.kalman`, :mod:`estimators.ekf_models`, :mod:`estimators.smoother`,
  :mod:`estimators.lowpass` -- the Kalman-filter baselines.
- The Gymnasium wrappers, one output contract (:mod:`estimators.wrapper_base`):
  :class:`CLOEWrapper`, :class:`CLOEEKFWrapper` (CLOE's theta_hat as an EKF's model), :class:`EKFWrapper`, :class:`LowPassWrapper`, :class:`RawMeasurementWrapper`,
  :class:`TrueStateWrapper` (the oracle).
- The vector wrappers over the native vector env, the same contract batched
  (:mod:`estimators.vector_base`, :mod:`estimators.vector_wrappers`): :class:`CLOEVectorWrapper`,
  :class:`EKFVectorWrapper`, :class:`LowPassVectorWrapper`, :class:`RawMeasurementVectorWrapper`,
  :class:`TrueStateVectorWrapper`; per-row excitation in :mod:`estimators.vector_excitation`.
"""

from estimators.adaptive_wrapper import CLOEEKFWrapper
from estimators.baseline_wrappers import EKFWrapper, LowPassWrapper, RawMeasurementWrapper, TrueStateWrapper
from estimators.cloe_wrapper import CLOEWrapper
from estimators.vector_wrappers import (
    CLOEVectorWrapper,
    EKFVectorWrapper,
    EstimatorVectorWrapper,
    LowPassVectorWrapper,
    RawMeasurementVectorWrapper,
    TrueStateVectorWrapper,
)
from estimators.wrapper_base import EstimatorWrapper

__all__ = [
    "CLOEWrapper",
    "CLOEEKFWrapper",
    "EKFWrapper",
    "LowPassWrapper",
    "RawMeasurementWrapper",
    "TrueStateWrapper",
    "EstimatorWrapper",
    "CLOEVectorWrapper",
    "EKFVectorWrapper",
    "LowPassVectorWrapper",
    "RawMeasurementVectorWrapper",
    "TrueStateVectorWrapper",
    "EstimatorVectorWrapper",
]
