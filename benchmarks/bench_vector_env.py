"""Throughput of the native vector env against Gymnasium's CartPole vector env, in one run.

Usage::

    python -m benchmarks.bench_vector_env [--sizes 1 16 256 1024 4096 8192 16384]
        [--env-steps 1000000] [--repeats 5] [--seed 0] [--out results/bench_vector_env]

(or ``f16-cloe bench vector-env ...``). Both envs are built as a new user builds them,
``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``, and stepped with
random actions drawn before the clock starts (uniform in the action box, a pool of 16 batches
cycled), so the F-16s leave the envelope and autoreset as they would under a fresh policy. Each
size is timed ``repeats`` times; each F-16 run comes right after a CartPole run of the same size,
and the ratio of that pair is measured under the same machine load (on a shared 2-core machine
the load drifts by tens of per cent). The table gives median env-steps/s, the median and range
of the paired ratios, and the share of the F-16 env's timed steps that its
:class:`~f16_env.simulation.KernelChooser` gave the parallel kernel; ``--out`` gets ``.json``
(every run, and the machine) and ``.csv``.

The issue #10 targets: ratio >= 0.5 at N = 1024 and >= 0.3 at N = 8192.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import time
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numba
import numpy as np

import f16_env  # noqa: F401  (registers the env)

__all__ = ["measure", "run", "format_table", "main", "TARGETS"]

SIZES = (1, 16, 256, 1024, 4096, 8192, 16384)
TARGETS = {1024: 0.5, 8192: 0.3}  # issue #10: F16 / CartPole env-steps/s
_POOL = 16  # pre-drawn action batches, cycled


def measure(env_id: str, num_envs: int, steps: int, seed: int, **kwargs: Any) -> tuple[float, float | None]:
    """Env-steps per second of ``gym.make_vec(env_id, num_envs, "vector_entry_point")``.

    Parameters
    ----------
    env_id : str
        ``"F16Lateral-v0"`` or ``"CartPole-v1"``.
    num_envs : int
        Number of sub-environments N.
    steps : int
        Timed vector steps (after 10 warm-up steps: numba's cache, its thread pool).
    seed : int
        Seed of the env and of the actions.
    **kwargs
        Passed to ``gym.make_vec`` (e.g. ``autoreset_mode``).

    Returns
    -------
    rate : float
        ``num_envs * steps`` divided by the wall time of the timed steps.
    parallel_share : float or None
        The F-16 env's timed steps that ran the parallel kernel, as a fraction (None for others).
    """
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    rng = np.random.default_rng(seed)
    space = envs.single_action_space
    if isinstance(space, gym.spaces.Discrete):
        actions = [rng.integers(0, space.n, num_envs) for _ in range(_POOL)]
    else:
        actions = [rng.uniform(space.low, space.high, (num_envs, *space.shape)).astype(space.dtype) for _ in range(_POOL)]
    envs.reset(seed=seed)
    for k in range(10):
        envs.step(actions[k % _POOL])
    chooser = envs.unwrapped.kernel_chooser if env_id.startswith("F16Lateral") else None
    parallel_before = chooser.picks[True] if chooser is not None else 0
    start = time.perf_counter()
    for k in range(steps):
        envs.step(actions[k % _POOL])
    elapsed = time.perf_counter() - start
    envs.close()
    share = None if chooser is None else (chooser.picks[True] - parallel_before) / steps
    return num_envs * steps / elapsed, share


def run(sizes: Sequence[int], *, env_steps: int, repeats: int, seed: int, autoreset_mode: str) -> list[dict[str, Any]]:
    """Time both envs at every size, ``repeats`` interleaved pairs each.

    Parameters
    ----------
    sizes : sequence of int
        The N to time.
    env_steps : int
        Env-steps per run (``steps = env_steps / N``, between 20 and 5000).
    repeats : int
        Pairs of runs per size.
    seed : int
        Seed of the envs and actions.
    autoreset_mode : str
        The F16 vector env's autoreset mode.

    Returns
    -------
    list of dict
        One row per size: ``num_envs``, ``steps``, the per-run rates and ratios, and their medians.
    """
    rows = []
    for n in sizes:
        steps = int(np.clip(env_steps // n, 20, 5000))
        f16, cartpole, shares = [], [], []
        for r in range(repeats):
            cartpole.append(measure("CartPole-v1", n, steps, seed + r)[0])
            rate, share = measure("F16Lateral-v0", n, steps, seed + r, autoreset_mode=autoreset_mode)
            f16.append(rate)
            shares.append(share)
        ratios = [a / b for a, b in zip(f16, cartpole)]
        rows.append({
            "num_envs": n, "steps": steps, "f16_rates": f16, "cartpole_rates": cartpole, "ratios": ratios,
            "f16_median": float(np.median(f16)), "cartpole_median": float(np.median(cartpole)),
            "ratio_median": float(np.median(ratios)), "ratio_min": min(ratios), "ratio_max": max(ratios),
            "parallel_shares": shares, "parallel_share_median": float(np.median(shares)),
        })  # fmt: skip
    return rows


def format_table(rows: list[dict[str, Any]], repeats: int) -> str:
    """The markdown table of :func:`run`'s rows.

    Parameters
    ----------
    rows : list of dict
        From :func:`run`.
    repeats : int
        Runs per size (for the header).

    Returns
    -------
    str
        The table, one line per size, with the target where issue #10 sets one.
    """
    lines = [
        f"| N | F16Lateral-v0 env-steps/s (median of {repeats}) | ns per env-step | CartPole-v1 env-steps/s "
        "| ratio F16 / CartPole (median of the pairs) | range | F16 steps on the parallel kernel (median) | target |",
        "|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in rows:
        target = TARGETS.get(row["num_envs"])
        verdict = "" if target is None else f">= {target}: {'met' if row['ratio_median'] >= target else 'NOT met'}"
        lines.append(
            f"| {row['num_envs']} | {row['f16_median']:,.0f} | {1e9 / row['f16_median']:.0f} | {row['cartpole_median']:,.0f} "
            f"| {row['ratio_median']:.2f} | {row['ratio_min']:.2f}-{row['ratio_max']:.2f} | {row['parallel_share_median']:.2f} | {verdict} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark, print the table and write ``--out`` ``.json`` and ``.csv``.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (see the module docstring).

    Returns
    -------
    int
        0.
    """
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_vector_env", description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--env-steps", type=int, default=1_000_000, help="env-steps per run (default 1e6)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--autoreset-mode", default="NextStep", choices=("NextStep", "SameStep"))
    parser.add_argument("--out", default="results/bench_vector_env", help="path stem of the .json and .csv results")
    args = parser.parse_args(argv)
    rows = run(args.sizes, env_steps=args.env_steps, repeats=args.repeats, seed=args.seed, autoreset_mode=args.autoreset_mode)
    machine = {
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(), "python": platform.python_version(),
        "numpy": np.__version__, "numba": numba.__version__, "gymnasium": gym.__version__,
    }  # fmt: skip
    table = format_table(rows, args.repeats)
    print(f"{machine['cpu_count']} cores, numba threads {machine['numba_threads']}, autoreset {args.autoreset_mode}")
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in vars(args).items() if k != "out"}
    out.with_suffix(".json").write_text(json.dumps({"settings": settings, "machine": machine, "rows": rows}, indent=1))
    with out.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["num_envs", "steps", "f16_env_steps_per_s", "cartpole_env_steps_per_s", "ratio", "ratio_min", "ratio_max", "parallel_share"])
        for row in rows:
            writer.writerow([row["num_envs"], row["steps"], round(row["f16_median"]), round(row["cartpole_median"]),
                             round(row["ratio_median"], 4), round(row["ratio_min"], 4), round(row["ratio_max"], 4),
                             round(row["parallel_share_median"], 3)])  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
