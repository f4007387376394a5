"""What drawing the sensor noise costs the native vector env, and what per-aircraft generators would save.

Usage::

    python -m benchmarks.bench_noise_draws [--sizes 1024 8192] [--repeats 5] [--out results/bench_noise_draws]

(or ``f16-cloe bench noise-draws ...``). Issue #10 allows the noise to come from per-aircraft
generators drawn inside the compiled step, rows in parallel, if that makes the vector env fast
enough. This benchmark measures, in one run and per aircraft (4 standard normals a step), the
ways of drawing it against the physics they would sit beside:

- ``numpy``: the env's scheme, one stream, ``np_random.standard_normal(out=...)`` (serial);
- ``numba_generator``: the same stream drawn in a compiled loop through numba's support of NumPy
  Generators (the same numbers, checked here): what drawing in the kernel would cost;
- ``philox_serial`` / ``philox_parallel``: a counter-based generator per aircraft (Philox4x32-10,
  Salmon et al. 2011, keyed by the aircraft, counted by its step) with the Box-Muller transform,
  on one thread and on all of numba's threads (the issue's allowance);
- ``physics_serial`` / ``physics_parallel``: :func:`f16_env.simulation.batch_step` itself.

Each is timed ``repeats`` times in turn; the table gives medians in ns per aircraft. ``--out``
gets ``.json`` (every repeat and the machine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numba
import numpy as np

import f16_env  # noqa: F401  (registers the env)
from f16_env.simulation import batch_step

__all__ = ["philox4x32", "standard_normal_rows", "measure", "format_table", "main"]

# Philox4x32-10's constants (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3", SC 2011).
_MULTIPLIERS = (np.uint64(0xD2511F53), np.uint64(0xCD9E8D57))
_WEYL = (np.uint64(0x9E3779B9), np.uint64(0xBB67AE85))
_LOW32 = np.uint64(0xFFFFFFFF)
_SHIFT32 = np.uint64(32)
_ROUNDS = 10


@numba.njit(cache=True, inline="always")
def philox4x32(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10: the four 32-bit words of counter ``c`` encrypted under key ``k``.

    Each round multiplies two words by fixed constants and mixes the high halves of the products
    into the other two words with the key, which a Weyl sequence bumps between rounds. Words are
    held in uint64 so that a 32 x 32-bit product is exact.

    Parameters
    ----------
    c0, c1, c2, c3 : uint64
        The counter's words (each under 2**32).
    k0, k1 : uint64
        The key's words (each under 2**32).

    Returns
    -------
    tuple of 4 uint64
        The output block's words.
    """
    for _ in range(_ROUNDS):
        p0 = _MULTIPLIERS[0] * c0
        p1 = _MULTIPLIERS[1] * c2
        c0, c1, c2, c3 = ((p1 >> _SHIFT32) ^ c1 ^ k0) & _LOW32, p1 & _LOW32, ((p0 >> _SHIFT32) ^ c3 ^ k1) & _LOW32, p0 & _LOW32
        k0 = (k0 + _WEYL[0]) & _LOW32
        k1 = (k1 + _WEYL[1]) & _LOW32
    return c0, c1, c2, c3


@numba.njit(cache=True, inline="always")
def _uniform(high, low):
    """A double in (0, 1] from two 32-bit words (53 bits of them)."""
    return ((((high << _SHIFT32) | low) >> np.uint64(11)) + np.uint64(1)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, inline="always")
def _box_muller_row(keys, counters, i, out):
    """Row ``i``'s four standard normals: two Philox blocks of its counter, two Box-Muller pairs."""
    counter = counters[i]
    for block in range(2):
        w0, w1, w2, w3 = philox4x32(counter & _LOW32, counter >> _SHIFT32, np.uint64(block), np.uint64(0), keys[i, 0], keys[i, 1])
        radius = math.sqrt(-2.0 * math.log(_uniform(w0, w1)))
        angle = 2.0 * math.pi * _uniform(w2, w3)
        out[i, 2 * block] = radius * math.cos(angle)
        out[i, 2 * block + 1] = radius * math.sin(angle)
    counters[i] = counter + np.uint64(1)


@numba.njit(cache=True)
def _rows_serial(keys, counters, out):
    for i in range(out.shape[0]):
        _box_muller_row(keys, counters, i, out)


@numba.njit(cache=True, parallel=True)
def _rows_parallel(keys, counters, out):
    for i in numba.prange(out.shape[0]):
        _box_muller_row(keys, counters, i, out)


def standard_normal_rows(keys: np.ndarray, counters: np.ndarray, out: np.ndarray, parallel: bool = False) -> np.ndarray:
    """Four standard normals per aircraft from its own counter-based generator (Philox4x32-10 +
    Box-Muller); each row's counter advances by one. The rows are independent, so serial and
    parallel give the same numbers.

    Parameters
    ----------
    keys : uint64 array (n, 2)
        Each aircraft's key, two 32-bit words.
    counters : uint64 array (n,)
        Each aircraft's draw count (advanced in place).
    out : float64 array (n, 4)
        Written in place.
    parallel : bool
        Rows over numba's threads.

    Returns
    -------
    array (n, 4)
        ``out``.
    """
    (_rows_parallel if parallel else _rows_serial)(keys, counters, out)
    return out


@numba.njit(cache=True)
def _numba_generator_fill(rng, out):
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = rng.standard_normal()


def _time(call: Callable[[], Any], calls: int) -> float:
    call()
    start = time.perf_counter()
    for _ in range(calls):
        call()
    return (time.perf_counter() - start) / calls


def _physics(n: int, seed: int) -> Callable[[bool], Callable[[], None]]:
    """``parallel -> call``: one :func:`batch_step` of ``n`` aircraft of a seeded vector env (noise given)."""
    envs = gym.make_vec("F16Lateral-v0", num_envs=n, vectorization_mode="vector_entry_point")
    envs.reset(seed=seed)
    env, cfg = envs.unwrapped, envs.unwrapped.config
    actions = np.random.default_rng(seed).uniform(-1, 1, (n, 2))
    noise = np.random.default_rng(seed).standard_normal((n, 4))
    outputs = dict(x_out=np.empty((n, 4)), u_out=np.empty((n, 2)), z_out=np.empty((n, 4)), reward_out=np.empty(n), status_out=np.empty(n, dtype=np.int64))
    step_args = dict(limits=cfg.action_limits, dt=cfg.dt, theta=env.theta_rows, g_sign=cfg.g_sign, chol=cfg.noise_chol, std_normal=noise,
                     x_ref=np.zeros((n, 4)), q_cost=cfg.state_cost, r_cost=cfg.action_cost, rate_cost=cfg.action_rate_cost, envelope=cfg.envelope)  # fmt: skip
    x, u, z = env._x.copy(), env._u.copy(), env._z.copy()
    return lambda parallel: (lambda: batch_step(x, u, z, actions, **step_args, **outputs, parallel=parallel))


def measure(n: int, repeats: int, seed: int = 0, calls: int | None = None) -> dict[str, Any]:
    """Every scheme's time per aircraft at ``n`` aircraft, ``repeats`` rounds in turn.

    Parameters
    ----------
    n : int
        Number of aircraft.
    repeats : int
        Rounds; each times every scheme once.
    seed : int
        Seed of the generators, the keys and the env.
    calls : int, optional
        Timed calls per scheme and round (default: 2e6 aircraft-draws, 20-2000 calls).

    Returns
    -------
    dict
        ``num_envs``, ``ns_per_aircraft`` (scheme -> list over repeats) and ``same_numbers`` (the
        compiled Generator loop reproduces NumPy's stream).
    """
    out = np.empty((n, 4))
    numpy_rng, numba_rng = np.random.default_rng(seed), np.random.default_rng(seed)
    keys = np.random.default_rng(seed).integers(0, 2**32, (n, 2), dtype=np.uint64)
    counters = np.zeros(n, dtype=np.uint64)
    physics = _physics(n, seed)
    schemes = {
        "numpy": lambda: numpy_rng.standard_normal(out=out),
        "numba_generator": lambda: _numba_generator_fill(numba_rng, out),
        "philox_serial": lambda: standard_normal_rows(keys, counters, out, parallel=False),
        "philox_parallel": lambda: standard_normal_rows(keys, counters, out, parallel=True),
        "physics_serial": physics(False),
        "physics_parallel": physics(True),
    }
    expected, drawn = np.random.default_rng(seed + 1).standard_normal((n, 4)), np.empty((n, 4))
    _numba_generator_fill(np.random.default_rng(seed + 1), drawn)
    calls = int(np.clip(2_000_000 // n, 20, 2000)) if calls is None else int(calls)
    times: dict[str, list[float]] = {name: [] for name in schemes}
    for _ in range(repeats):
        for name, call in schemes.items():
            times[name].append(_time(call, calls) / n * 1e9)
    return {"num_envs": n, "calls": calls, "ns_per_aircraft": times, "same_numbers": bool(np.array_equal(expected, drawn))}


def format_table(rows: list[dict[str, Any]]) -> str:
    """The markdown table of :func:`measure`'s rows: median ns per aircraft, and the range.

    Parameters
    ----------
    rows : list of dict
        From :func:`measure`.

    Returns
    -------
    str
        One line per size.
    """
    names = list(rows[0]["ns_per_aircraft"])
    lines = ["| N | " + " | ".join(names) + " |", "|---:|" + "---:|" * len(names)]
    for row in rows:
        cells = []
        for name in names:
            values = row["ns_per_aircraft"][name]
            cells.append(f"{np.median(values):.0f} [{min(values):.0f}, {max(values):.0f}]")
        lines.append(f"| {row['num_envs']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``f16-cloe bench noise-draws``: time every scheme at each ``--sizes``, print the table of
    medians, and write every repeat with the machine to ``--out`` ``.json``.

    Parameters
    ----------
    argv : sequence of str, optional
        ``--sizes``, ``--repeats``, ``--seed``, ``--calls``, ``--out`` (the module docstring).

    Returns
    -------
    int
        0 (bad arguments exit through argparse, naming them).
    """
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_noise_draws", description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 8192])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--calls", type=int, default=None, help="timed calls per scheme and round (default 20-2000 by N)")
    parser.add_argument("--out", default="results/bench_noise_draws", help="path stem of the .json result")
    args = parser.parse_args(argv)
    if min(args.sizes) < 1 or args.repeats < 1 or (args.calls is not None and args.calls < 1):
        parser.error(f"--sizes, --repeats and --calls must be at least 1, got {args.sizes}, {args.repeats}, {args.calls}")
    rows = [measure(n, args.repeats, args.seed, args.calls) for n in args.sizes]
    machine = {"platform": platform.platform(), "cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(),
               "numpy": np.__version__, "numba": numba.__version__}  # fmt: skip
    print(f"{machine['cpu_count']} cores, numba threads {machine['numba_threads']}; ns per aircraft, median [range] of {args.repeats}")
    print(format_table(rows))
    print("numba's Generator loop draws NumPy's numbers:", all(row["same_numbers"] for row in rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"settings": vars(args), "machine": machine, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
