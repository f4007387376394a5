"""Throughput of the vector estimator wrappers (issue #10, section 2), ratios in one run.

Usage::

    python -m benchmarks.bench_vector_estimators [--sizes 1 4 16 64 256 1024 4096 16384]
        [--env-steps 200000] [--repeats 3] [--seed 0] [--out results/bench_vector_estimators]
        [--figure docs/figures/vector_scaling.png]

Case E, the default law, random actions drawn before the clock starts (a pool of 16 batches,
cycled; the aircraft leave the envelope and autoreset as under a fresh policy). Every figure is
the median of ``repeats`` timed runs; the paired ratios are taken run by run.

- (a) At N = 4096: the vector CLOE path's cost per env-step (``CLOEVectorWrapper.step``,
  env included) against the bare estimator's per-row cost (``CLOEEstimator.step`` on synthetic
  arrays of the same shapes) plus the bare vector env's per-row cost. Target: <= 1.5x.
- (b) At N = 256: the vector CLOE wrapper's env-steps/s against ``gymnasium.vector.SyncVectorEnv``
  over 256 ``CLOEWrapper``-wrapped single envs. Target: >= 10x.
- (c) The scaling curve, env-steps/s of the env alone, env + CLOE and env + EKF (``model="true"``)
  for each N; ``--out`` gets ``.json`` (every run and the machine) and ``.csv``, ``--figure`` the plot.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numba
import numpy as np

import f16_env  # noqa: F401  (registers the env)
from estimators import CLOEVectorWrapper, CLOEWrapper, EKFVectorWrapper
from estimators.cases import make_estimator

__all__ = ["measure_path", "measure_estimator", "measure_sync", "run", "format_table", "plot", "main", "TARGETS"]

SIZES = (1, 4, 16, 64, 256, 1024, 4096, 16384)
TARGETS = {"a_overhead_max": 1.5, "b_speedup_min": 10.0}
_POOL = 16  # pre-drawn action batches, cycled
_MAX_STEPS = 2000  # vector steps per timed run at most (small N)
_MIN_STEPS = 20


def _steps_for(num_envs: int, env_steps: int) -> int:
    return int(min(_MAX_STEPS, max(_MIN_STEPS, env_steps // num_envs)))


def _vector_env(num_envs: int) -> gym.vector.VectorEnv:
    return gym.make_vec("F16Lateral-v0", num_envs=num_envs, vectorization_mode="vector_entry_point")


def _time_steps(step: Callable[[np.ndarray], Any], actions: list[np.ndarray], steps: int) -> float:
    for k in range(10):  # warm-up: numba's cache, its thread pool, the first tables
        step(actions[k % _POOL])
    start = time.perf_counter()
    for k in range(steps):
        step(actions[k % _POOL])
    return time.perf_counter() - start


def measure_path(kind: str, num_envs: int, steps: int, seed: int) -> float:
    """Seconds per env-step of the native vector env alone (``"env"``) or wrapped (``"cloe"``, ``"ekf"``).

    Parameters
    ----------
    kind : {"env", "cloe", "ekf"}
        What is stepped.
    num_envs : int
        Number of rows N.
    steps : int
        Timed vector steps.
    seed : int
        Seed of the env and of the actions.

    Returns
    -------
    float
        Wall time of the timed steps divided by ``num_envs * steps``.
    """
    envs = _vector_env(num_envs)
    if kind == "cloe":
        envs = CLOEVectorWrapper(envs, case="E", observation="flat")
    elif kind == "ekf":
        envs = EKFVectorWrapper(envs, model="true", observation="flat")
    rng = np.random.default_rng(seed)
    actions = [rng.uniform(-1, 1, (num_envs, 2)).astype(np.float32) for _ in range(_POOL)]
    envs.reset(seed=seed)
    elapsed = _time_steps(envs.step, actions, steps)
    envs.close()
    return elapsed / (num_envs * steps)


def measure_estimator(num_envs: int, steps: int, seed: int) -> float:
    """Seconds per row-step of the bare ``CLOEEstimator.step`` (case E, default law) on synthetic arrays.

    The inputs are a pool of measurement-like arrays (state of a few hundredths plus the env's
    noise, inputs of a few degrees), drawn before the clock starts.

    Parameters
    ----------
    num_envs : int
        Number of rows.
    steps : int
        Timed steps.
    seed : int
        Seed of the synthetic inputs.

    Returns
    -------
    float
    """
    est = make_estimator("E", n_batch=num_envs, dt=0.01, noise_cov=0.1)
    rng = np.random.default_rng(seed)
    z = [0.05 * rng.standard_normal((num_envs, 4)) + np.sqrt(0.1) * rng.standard_normal((num_envs, 4)) for _ in range(_POOL)]
    u = [3.0 * rng.standard_normal((num_envs, 2)) for _ in range(_POOL)]
    x_d = np.zeros((num_envs, 4))
    tau = [rng.uniform(-3, 3, (num_envs, 2)) for _ in range(_POOL)]
    est.reset(z[0], x_d=x_d, tau=tau[0])
    counter = iter(range(1 << 62))

    def step(_: Any) -> None:
        k = next(counter) % _POOL
        est.step(z[k], u=u[k], x_d=x_d, tau=tau[k])

    return _time_steps(step, [None] * _POOL, steps) / (num_envs * steps)


def measure_sync(num_envs: int, steps: int, seed: int) -> float:
    """Seconds per env-step of ``SyncVectorEnv`` over ``num_envs`` ``CLOEWrapper``-wrapped single envs.

    Parameters
    ----------
    num_envs : int
        Number of single envs.
    steps : int
        Timed vector steps.
    seed : int
        Seed of the envs and of the actions.

    Returns
    -------
    float
    """
    envs = gym.vector.SyncVectorEnv([lambda: CLOEWrapper(gym.make("F16Lateral-v0"), case="E", observation="flat") for _ in range(num_envs)])
    rng = np.random.default_rng(seed)
    actions = [rng.uniform(-1, 1, (num_envs, 2)).astype(np.float32) for _ in range(_POOL)]
    envs.reset(seed=seed)
    elapsed = _time_steps(envs.step, actions, steps)
    envs.close()
    return elapsed / (num_envs * steps)


def run(sizes: Sequence[int], env_steps: int, repeats: int, seed: int) -> dict[str, Any]:
    """Every measurement of (a), (b) and (c), ``repeats`` times, interleaved.

    Parameters
    ----------
    sizes : sequence of int
        The N of the scaling curve.
    env_steps : int
        Env-steps per timed run (vector steps = env_steps / N, clipped to 20-2000).
    repeats : int
        Timed runs of each measurement.
    seed : int
        Seed of the first repeat (repeat r uses seed + r).

    Returns
    -------
    dict
        ``runs`` (every timed run), ``medians``, ``sizes``, ``machine`` and ``settings``.
    """
    runs: dict[str, list[float]] = {}

    def add(key: str, value: float) -> None:
        runs.setdefault(key, []).append(value)

    a_n, b_n = 4096, 256
    for r in range(repeats):
        s = seed + r
        # (a): path, bare estimator and bare env back to back, under the same load
        steps = _steps_for(a_n, env_steps)
        path, est, env = measure_path("cloe", a_n, steps, s), measure_estimator(a_n, steps, s), measure_path("env", a_n, steps, s)
        add("a_path", path), add("a_estimator", est), add("a_env", env), add("a_ratio", path / (est + env))
        # (b): the vector wrapper against SyncVectorEnv of single wrappers
        vec = measure_path("cloe", b_n, _steps_for(b_n, env_steps), s)
        sync = measure_sync(b_n, max(_MIN_STEPS, _steps_for(b_n, env_steps) // 10), s)
        add("b_vector", vec), add("b_sync", sync), add("b_speedup", sync / vec)
        # (c): the scaling curve
        for n in sizes:
            for kind in ("env", "cloe", "ekf"):
                add(f"c_{kind}_{n}", measure_path(kind, n, _steps_for(n, env_steps), s))
    medians = {key: statistics.median(values) for key, values in runs.items()}
    return {
        "runs": runs,
        "medians": medians,
        "sizes": list(sizes),
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpu_count": os.cpu_count(),
                    "numba_threads": numba.config.NUMBA_NUM_THREADS, "python": platform.python_version()},  # fmt: skip
        "settings": {"env_steps": env_steps, "repeats": repeats, "seed": seed},
    }


def format_table(result: dict[str, Any]) -> str:
    """The markdown tables of (a), (b) and (c).

    Parameters
    ----------
    result : dict
        What :func:`run` returns.

    Returns
    -------
    str
    """
    m, runs = result["medians"], result["runs"]
    lines = [
        "| (a) N = 4096, case E, rpem | us per env-step |",
        "|---|---|",
        f"| vector CLOE path (`CLOEVectorWrapper.step`, env included) | {1e6 * m['a_path']:.3f} |",
        f"| bare `CLOEEstimator.step` per row | {1e6 * m['a_estimator']:.3f} |",
        f"| bare vector env per row | {1e6 * m['a_env']:.3f} |",
        f"| ratio path / (estimator + env), median [range] | {m['a_ratio']:.2f} [{min(runs['a_ratio']):.2f}, {max(runs['a_ratio']):.2f}] (target <= {TARGETS['a_overhead_max']}) |",
        "",
        "| (b) N = 256 | env-steps/s |",
        "|---|---|",
        f"| `CLOEVectorWrapper` | {1 / m['b_vector']:,.0f} |",
        f"| `SyncVectorEnv` of 256 `CLOEWrapper` | {1 / m['b_sync']:,.0f} |",
        f"| speed-up, median [range] | {m['b_speedup']:.1f}x [{min(runs['b_speedup']):.1f}, {max(runs['b_speedup']):.1f}] (target >= {TARGETS['b_speedup_min']:g}x) |",
        "",
        "| (c) N | env alone | env + CLOE | env + EKF | (env-steps/s) |",
        "|---|---|---|---|---|",
    ]
    for n in result["sizes"]:
        lines.append(f"| {n} | {1 / m[f'c_env_{n}']:,.0f} | {1 / m[f'c_cloe_{n}']:,.0f} | {1 / m[f'c_ekf_{n}']:,.0f} | |")
    return "\n".join(lines)


def plot(result: dict[str, Any], path: Path) -> None:
    """The scaling curve (c), env-steps/s against N (log-log), to ``path`` (PNG).

    Parameters
    ----------
    result : dict
        What :func:`run` returns.
    path : Path
        The PNG file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes, m = result["sizes"], result["medians"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for kind, label in (("env", "env alone"), ("cloe", "env + CLOE (case E, rpem)"), ("ekf", "env + EKF (true model)")):
        ax.loglog(sizes, [1 / m[f"c_{kind}_{n}"] for n in sizes], "o-", label=label)
    ax.set_xlabel("number of sub-environments N")
    ax.set_ylabel("env-steps / s")
    ax.set_title(f"F16Lateral-v0 native vector env, {result['machine']['cpu_count']} cores")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (``python -m benchmarks.bench_vector_estimators``).

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--env-steps", type=int, default=200_000, help="env-steps per timed run (vector steps = this / N, 20-2000)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("results/bench_vector_estimators"))
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/vector_scaling.png"))
    args = parser.parse_args(argv)
    result = run(args.sizes, args.env_steps, args.repeats, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    with args.out.with_suffix(".csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["N", "env_steps_per_s_env", "env_steps_per_s_cloe", "env_steps_per_s_ekf"])
        for n in result["sizes"]:
            writer.writerow([n] + [1 / result["medians"][f"c_{kind}_{n}"] for kind in ("env", "cloe", "ekf")])
    plot(result, args.figure)
    print(format_table(result))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
