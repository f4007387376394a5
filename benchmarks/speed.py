"""Throughput benchmark: env steps per second, raw and under each wrapper, as ratios in one run.

Usage::

    python -m benchmarks.speed [--steps 20000] [--repeats 5]

Every configuration is timed ``repeats`` times, interleaved, and each of its runs right after a
run of the raw ``F16Lateral-v0``: the ratio of that pair is measured under the same machine load
(on a shared 2-core machine the load drifts by tens of per cent over seconds). The table reports
the median steps/s, and the median and range of the paired ratios. ``Pendulum-v1`` through
``gym.make`` is the reference point of issue #2. ``--only TEXT`` times the configurations whose
name contains TEXT (and the raw env).

``--closed-loop`` flies the seed's LQR instead of a fixed small action (on ``info["x_hat"]``, on
the measurement for the raw env), so that the aircraft stays in the envelope for the whole run:
a fixed action loses it within seconds, and ``CLOEWrapper(identify="global")``'s online fit,
which starts after 10 s of flight, would never run. Its configurations are the raw env, the
default ``CLOEWrapper`` and ``identify="global"``; give ``--steps`` of at least 10000.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

import f16_env  # noqa: F401

__all__ = ["configurations", "closed_loop_configurations", "measure", "measure_closed_loop", "main"]


def _wrapped(factory: Callable[[gym.Env], gym.Env]) -> Callable[[], gym.Env]:
    return lambda: factory(gym.make("F16Lateral-v0"))


def _python_only_cloe(env: gym.Env) -> gym.Env:
    """``CLOEWrapper(case="E")`` whose estimator step (the three compiled stages) is skipped.

    What remains is the wrapper's Python and its compiled observation (PE window, packing): the
    share of the wrapped step's cost that no estimator law can remove.
    """
    from estimators.cloe_wrapper import CLOEWrapper

    class PythonOnly(CLOEWrapper):
        def _estimate(self, info):  # type: ignore[no-untyped-def]
            return self._observe(info, self._tau_at(info)[None], update_window=True)

    return PythonOnly(env, case="E")


def configurations() -> dict[str, Callable[[], gym.Env]]:
    """Name -> env factory for every configuration this version can build."""
    configs: dict[str, Callable[[], gym.Env]] = {
        "Pendulum-v1": lambda: gym.make("Pendulum-v1"),
        "F16Lateral-v0 (raw)": lambda: gym.make("F16Lateral-v0"),
    }
    try:
        from estimators import CLOEWrapper

        configs["CLOEWrapper(case E, default law)"] = _wrapped(lambda e: CLOEWrapper(e, case="E"))
        configs["  the same, estimator step skipped (the wrapper's Python and observation)"] = _wrapped(_python_only_cloe)
        configs["CLOEWrapper(case E, gradient)"] = _wrapped(lambda e: CLOEWrapper(e, case="E", law="gradient"))
        configs["CLOEWrapper(case D)"] = _wrapped(lambda e: CLOEWrapper(e, case="D"))
        from estimators import CLOEEKFWrapper

        configs["CLOEEKFWrapper(case E)"] = _wrapped(lambda e: CLOEEKFWrapper(e, case="E"))
    except ImportError:
        pass
    try:
        from estimators.baseline_wrappers import EKFWrapper, LowPassWrapper

        configs["EKFWrapper(true)"] = _wrapped(lambda e: EKFWrapper(e, model="true"))
        configs["EKFWrapper(joint)"] = _wrapped(lambda e: EKFWrapper(e, model="joint"))
        configs["LowPassWrapper"] = _wrapped(lambda e: LowPassWrapper(e))
    except ImportError:
        pass
    return configs


def closed_loop_configurations() -> dict[str, Callable[[], gym.Env]]:
    """Name -> env factory for ``--closed-loop`` (the raw env and the CLOE wrappers that identify)."""
    from estimators import CLOEWrapper

    return {
        "F16Lateral-v0 (raw)": lambda: gym.make("F16Lateral-v0"),
        "CLOEWrapper(case E, default law)": _wrapped(lambda e: CLOEWrapper(e, case="E")),
        "CLOEWrapper(case E, identify='global')": _wrapped(lambda e: CLOEWrapper(e, case="E", identify="global")),
        # the fit guard's share of the step (its shadow estimator runs while a fit is loaded)
        "CLOEWrapper(case E, identify='global', no fit guard)": _wrapped(
            lambda e: CLOEWrapper(e, case="E", identify="global", identify_kwargs={"guard_threshold": math.inf})
        ),
    }


def measure_closed_loop(make_env: Callable[[], gym.Env], steps: int, seed: int = 0) -> float:
    """Steps per second of one env flown by the seed's LQR (on ``x_hat``, or ``z`` without an estimator).

    The policy's own time is in the figure for every configuration alike.

    Parameters
    ----------
    make_env : callable
        Builds the (wrapped) env.
    steps : int
        Timed steps.
    seed : int
        Seed of the first reset.
    """
    from agents.lqr import LQRPolicy

    env = make_env()
    policy = LQRPolicy(action_limits=env.unwrapped.action_limits)
    _, info = env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(policy(info.get("x_hat", info["measurement"]), info["reference"]))
        if terminated or truncated:
            _, info = env.reset()
    return steps / (time.perf_counter() - start)


def measure(make_env: Callable[[], gym.Env], steps: int, seed: int = 0) -> float:
    """Steps per second of one env over ``steps`` steps of a fixed small action.

    Parameters
    ----------
    make_env : callable
        Builds the (wrapped) env.
    steps : int
        Timed steps (after 100 warm-up steps).
    seed : int
        Seed of the env.
    """
    env = make_env()
    action = np.full(env.action_space.shape, 0.05, dtype=np.float32)
    env.reset(seed=seed)
    for _ in range(100):  # warm-up: numba compilation, caches
        env.step(action)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the throughput table (markdown).

    Parameters
    ----------
    argv : sequence of str, optional
        ``--steps N --repeats R [--only TEXT] [--closed-loop]``.
    """
    parser = argparse.ArgumentParser(prog="python -m benchmarks.speed", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--only", default="", help="time only the configurations whose name contains this")
    parser.add_argument("--closed-loop", action="store_true", help="fly the seed's LQR (see the module docstring)")
    args = parser.parse_args(argv)
    raw_name = "F16Lateral-v0 (raw)"
    all_configs = closed_loop_configurations() if args.closed_loop else configurations()
    run = measure_closed_loop if args.closed_loop else measure
    configs = {k: v for k, v in all_configs.items() if args.only in k or k == raw_name}
    raw_factory = configs.pop(raw_name)
    if not configs:
        parser.error(f"--only {args.only!r} matches no configuration besides the raw env")
    rates: dict[str, list[float]] = {raw_name: [], **{name: [] for name in configs}}
    ratios: dict[str, list[float]] = {name: [] for name in configs}
    if args.closed_loop:  # compile and load every kernel first (the online fit's first cycle starts after 10 s)
        for factory in (raw_factory, *configs.values()):
            run(factory, 1200)
    for _ in range(args.repeats):
        for name, factory in configs.items():
            raw_rate = run(raw_factory, args.steps)  # the pair's reference, just before
            rate = run(factory, args.steps)
            rates[raw_name].append(raw_rate)
            rates[name].append(rate)
            ratios[name].append(rate / raw_rate)
    print(
        f"| configuration | median steps/s ({args.repeats} runs of {args.steps}) | us/step "
        "| ratio to raw F16Lateral-v0 (median of the paired runs) | range of the paired ratios |"
    )
    print("|---|---:|---:|---:|---:|")
    for name, values in rates.items():
        med = float(np.median(values))
        pair = ratios.get(name, [1.0])
        print(f"| {name} | {med:,.0f} | {1e6 / med:.1f} | {np.median(pair):.2f} | {min(pair):.2f}-{max(pair):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
