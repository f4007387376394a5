"""Flight summaries for agents: :func:`summarise` over per-flight records.

The tracking metrics themselves (:func:`settled_mask`, :func:`tracking_metrics`) live in
:mod:`f16_env.tracking` and are re-exported here.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from f16_env.tracking import ROLL, SWITCH_THRESHOLD_RAD, TRACKING_KEYS, settled_mask, tracking_metrics

__all__ = ["SWITCH_THRESHOLD_RAD", "TRACKING_KEYS", "ROLL", "settled_mask", "tracking_metrics", "summarise"]


def summarise(flights: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Aggregate per-flight records: means of every numeric metric, the return's spread.

    Parameters
    ----------
    flights : sequence of dict
        Per-flight records with ``"return"``, ``"terminated"`` and numeric metrics.

    Returns
    -------
    dict
        ``mean_return``, ``std_return``, ``terminated_fraction``, ``n_flights`` and the mean
        (NaN-ignoring) of every other numeric key of the records but ``seed``.
    """
    if not flights:
        raise ValueError("`flights` must not be empty")
    returns = np.array([f["return"] for f in flights], dtype=np.float64)
    out: dict[str, float] = {
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "terminated_fraction": float(np.mean([bool(f["terminated"]) for f in flights])),
        "n_flights": len(flights),
    }
    for key, value in flights[0].items():
        if key in ("seed", "return", "terminated") or isinstance(value, (str, bool)) or not np.isscalar(value):
            continue
        values = np.array([f[key] for f in flights], dtype=np.float64)
        out[key] = float(np.nanmean(values)) if np.any(np.isfinite(values)) else float("nan")
    return out
