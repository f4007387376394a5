"""Benchmarks, the command line and the scoring API.

``from benchmarks import score`` gives :func:`benchmarks.scoring.score` (with :class:`Scenario`,
:class:`ScoreTable`, :data:`SCENARIO_SETS` and :data:`SCENARIO_VERSION`). They are loaded on first
use, so that ``import benchmarks.main_cli`` (the ``f16-cloe`` command) does not pay for the
estimators it may not need.
"""

from typing import Any

__all__ = ["score", "Scenario", "ScoreTable", "SCENARIO_SETS", "SCENARIO_VERSION"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from benchmarks import scoring

        return getattr(scoring, name)
    raise AttributeError(f"module 'benchmarks' has no attribute {name!r}")
