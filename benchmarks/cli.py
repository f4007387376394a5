"""``f16-cloe bench {accuracy,speed,crb,kalman,cloe,episodes,identification,vector-env,vector-estimators,noise-draws,design-heldout,host-noise,score} [args]``: dispatch to the benchmark scripts.

Each subcommand is the ``main`` of one module; the arguments after the subcommand are passed on
unchanged (``f16-cloe bench accuracy --help`` shows the benchmark's own options):

- ``accuracy``: :mod:`benchmarks.accuracy`, every estimator x scenarios x seeds, markdown table;
- ``speed``: :mod:`benchmarks.speed`, env steps/s raw and under each wrapper, as ratios;
- ``crb``: :mod:`benchmarks.bench_crb`, the Cramer-Rao bound of the identification;
- ``kalman``: :mod:`benchmarks.bench_kalman`, the Kalman-filter baselines on the seed's scenario;
- ``cloe``: :mod:`benchmarks.bench_cloe`, the CLOE targets of issue #3 (the estimator core);
- ``episodes``: :mod:`benchmarks.bench_episodes`, CLOEWrapper over consecutive episodes;
- ``identification``: :mod:`benchmarks.bench_identification`, issue #3's identification
  criterion through CLOEWrapper;
- ``vector-env``: :mod:`benchmarks.bench_vector_env`, the native vector env's env-steps/s
  against Gymnasium's CartPole vector env;
- ``vector-estimators``: :mod:`benchmarks.bench_vector_estimators`, the vector estimator
  wrappers' throughput and scaling;
- ``noise-draws``: :mod:`benchmarks.bench_noise_draws`, the vector env's noise draw against
  per-aircraft counter-based generators (issue #10's allowance);
- ``design-heldout``: :mod:`benchmarks.design_heldout`, the study's designed excitation against
  the tuned and default signals on more held-out seeds (issue #12);
- ``host-noise``: :mod:`benchmarks.host_noise`, constant-work flights: the machine's share of a
  step's clock, the floor under issue #11's 1 ms;
- ``score``: :mod:`benchmarks.scoring`, any estimator wrapper (``--wrapper module:attr``) on the
  fixed, versioned scenario set (docs/scoring.md).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
from typing import Final, Sequence

__all__ = ["main", "COMMANDS"]

COMMANDS: Final = {
    "accuracy": ("benchmarks.accuracy", "every estimator x scenarios x seeds (markdown table)"),
    "speed": ("benchmarks.speed", "env steps/s raw and under each wrapper"),
    "crb": ("benchmarks.bench_crb", "Cramer-Rao bound of the identification"),
    "kalman": ("benchmarks.bench_kalman", "the Kalman-filter baselines on the seed's scenario"),
    "cloe": ("benchmarks.bench_cloe", "the CLOE estimator's targets (issue #3)"),
    "episodes": ("benchmarks.bench_episodes", "CLOEWrapper over consecutive episodes (persisting theta_hat)"),
    "identification": ("benchmarks.bench_identification", "issue #3's identification criterion through CLOEWrapper, 20 seeds"),
    "vector-env": ("benchmarks.bench_vector_env", "native vector env env-steps/s vs CartPole's vector env, N = 1 ... 16384"),
    "vector-estimators": ("benchmarks.bench_vector_estimators", "vector CLOE/EKF wrappers: overhead, SyncVectorEnv ratio, scaling"),
    "noise-draws": ("benchmarks.bench_noise_draws", "the vector env's noise draw vs per-aircraft Philox generators, ns per aircraft"),
    "design-heldout": ("benchmarks.design_heldout", "the study's designed tau vs tuned/default signals on more held-out seeds"),
    "host-noise": ("benchmarks.host_noise", "constant-work flights: how often this machine's clock puts a fixed-work step over 1 ms"),
    "score": ("benchmarks.scoring", "score any estimator wrapper (--wrapper module:attr) on the versioned scenario set"),
}


def _call(command: str, rest: list[str]) -> int:
    """Run ``module.main`` with ``rest`` as its arguments; a ``main()`` without an ``argv``
    parameter reads ``sys.argv``, which is set for the call and restored after it."""
    module = importlib.import_module(COMMANDS[command][0])
    entry = module.main
    try:
        if inspect.signature(entry).parameters:
            result = entry(rest)
        else:
            saved = sys.argv
            sys.argv = [f"f16-cloe bench {command}", *rest]
            try:
                result = entry()
            finally:
                sys.argv = saved
    except SystemExit as stop:  # argparse's --help or a usage error
        code = stop.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    return int(result or 0)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``f16-cloe bench``.

    Parameters
    ----------
    argv : sequence of str, optional
        ``[command, *args]`` (default ``sys.argv[1:]``); ``command`` is one of :data:`COMMANDS`.

    Returns
    -------
    int
        The benchmark's exit status (0 on success, 2 on a usage error).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in COMMANDS:
        return _call(argv[0], argv[1:])
    parser = argparse.ArgumentParser(prog="f16-cloe bench", description="Run one of the project's benchmarks.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(COMMANDS) + "}")
    for name, (_, text) in COMMANDS.items():
        sub.add_parser(name, help=text)
    try:
        parser.parse_args(argv)  # only reached for --help or an unknown command: prints and exits
    except SystemExit as stop:
        return stop.code if isinstance(stop.code, int) else 2
    return 2

if __name__ == "__main__":
    sys.exit(main())
