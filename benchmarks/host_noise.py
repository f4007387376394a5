"""How often does this machine's clock make a step of *fixed* work pass 1 ms? (issue #11's floor)

Issue #11 asks that no env step take longer than 1 ms. A seeded flight does the same work every
time, so per step the least CPU time of repeated flights is the step's own cost
(``f16-cloe bench identification --timing-repeats``), and what one flight's clock spends above it
is the machine's: the thread's CPU clock also counts time its code does not spend (interrupt
handling is charged to the running thread, and a shared host's neighbours slow the same
instructions). This benchmark measures that floor directly. A *constant-work flight* is a 100 s
flight's number of steps (10,000 at 100 Hz), each step a compiled chain of floating-point
operations calibrated to take ``work_us`` of CPU time and touching no memory, timed with the same
clock as the grid's steps (``time.thread_time_ns``). Its work never changes, so every step over
``work_us`` is the machine's, and the flights with a step over 1 ms at a given ``work_us`` are
what any code whose steps cost ``work_us`` would see here.

Usage::

    python -m benchmarks.host_noise [--work-us 20 150 300 500] [--flights 40] [--workers 2]
        [--out results/host_noise] [--report-only]

(or ``f16-cloe bench host-noise ...``). The flights of the work levels are interleaved (flight i
of every level before flight i + 1 of any), so a slow phase of the machine falls on all of them;
``--workers 2`` flies two at once, as the identification grid does. Rows go to ``rows.csv`` as
they arrive (a rerun flies only the missing ones); the table of flights ``0 .. flights - 1`` is
printed and written to ``report.md`` (``--report-only``: of every stored flight at the levels
asked, flying nothing). ``f16-cloe bench identification --host-probe`` flies one such flight after each
grid flight, at that flight's median step, in the same worker.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numba
import numpy as np

from benchmarks.csv_rows import read_csv, write_csv, write_text
from benchmarks.task_pool import add_pool_arguments, check_pool_arguments, run_tasks

__all__ = ["FIELDS", "calibrate", "constant_work_flight", "flight_summary", "summarise", "format_report", "run", "main"]

FIELDS = {
    "work_us": float, "flight": int, "steps": int, "step_median_us": float, "step_p999_us": float, "step_max_us": float,
    "steps_over_1ms": int, "iterations": int,
}  # fmt: skip
STEPS = 10_000  # a 100 s flight at 100 Hz
BUDGET_US = 1000.0


@numba.njit(cache=True, nogil=True)
def _spin(iterations: int, x: float) -> float:
    """``iterations`` dependent multiply-adds: fixed CPU work that touches no memory (each depends
    on the last, so the compiler can neither vectorise nor shorten the chain)."""
    for _ in range(iterations):
        x = x * 0.999999937 + 1.0e-7
    return x


def calibrate(work_us: float, *, repeats: int = 50) -> int:
    """The iterations of the fixed-work kernel that take ``work_us`` of this thread's CPU time.

    Parameters
    ----------
    work_us : float
        The wanted CPU time of one step, microseconds (> 0).
    repeats : int
        Timings of a 200,000-iteration chain (about 0.4 ms); the least is taken (the machine
        only ever adds time).

    Returns
    -------
    int
        Iterations per step.
    """
    if not (np.isfinite(work_us) and work_us > 0):
        raise ValueError(f"`work_us` must be a finite number > 0, got {work_us!r}")
    probe = 200_000
    _spin(10, 0.5)  # compile or load from the cache outside the timing
    least = np.inf
    for _ in range(repeats):
        c0 = time.thread_time_ns()
        _spin(probe, 0.5)
        least = min(least, time.thread_time_ns() - c0)
    return max(1, int(round(probe * work_us * 1e3 / least)))


def constant_work_flight(iterations: int, steps: int = STEPS) -> np.ndarray:
    """Time ``steps`` steps of fixed work (``iterations`` of the kernel each) on this thread's CPU clock.

    Parameters
    ----------
    iterations : int
        Work per step (:func:`calibrate`).
    steps : int
        Steps of the flight (10,000: 100 s at 100 Hz).

    Returns
    -------
    numpy.ndarray
        CPU time of each step, microseconds.
    """
    if iterations < 1 or steps < 1:
        raise ValueError(f"`iterations` and `steps` must be >= 1, got {iterations!r} and {steps!r}")
    cpu_ns = np.empty(steps, dtype=np.int64)
    x = 0.5
    for k in range(steps):
        c0 = time.thread_time_ns()
        x = _spin(iterations, x)
        cpu_ns[k] = time.thread_time_ns() - c0
    return cpu_ns / 1e3


def flight_summary(cpu_us: np.ndarray) -> dict[str, float]:
    """One flight's step times: median, 99.9th percentile, slowest, and the steps over 1 ms.

    Parameters
    ----------
    cpu_us : numpy.ndarray
        CPU time of each step, microseconds.

    Returns
    -------
    dict
    """
    return {"step_median_us": float(np.median(cpu_us)), "step_p999_us": float(np.percentile(cpu_us, 99.9)),
            "step_max_us": float(cpu_us.max()), "steps_over_1ms": int(np.sum(cpu_us > BUDGET_US))}  # fmt: skip


def _flight(task: tuple[float, int, int]) -> dict[str, Any]:
    """One constant-work flight (a task): calibrated in the worker that flies it."""
    work_us, flight, steps = task
    iterations = calibrate(work_us)
    return {"work_us": float(work_us), "flight": int(flight), "steps": int(steps), "iterations": iterations,
            **flight_summary(constant_work_flight(iterations, steps))}  # fmt: skip


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per work level: flights, flights with a step over 1 ms and 2 ms, the median flight's 99.9th
    percentile and slowest step, and the slowest of all.

    Parameters
    ----------
    rows : list of dict
        Rows of :data:`FIELDS`.

    Returns
    -------
    list of dict
        One per ``work_us``, in increasing order.
    """
    out = []
    for w in sorted({r["work_us"] for r in rows}):
        at = [r for r in rows if r["work_us"] == w]
        slowest = np.array([r["step_max_us"] for r in at])
        out.append({"work_us": w, "flights": len(at), "over_1ms": int(np.sum(slowest > BUDGET_US)), "over_2ms": int(np.sum(slowest > 2 * BUDGET_US)),
                    "median_step_us": float(np.median([r["step_median_us"] for r in at])),
                    "p999_us": float(np.median([r["step_p999_us"] for r in at])), "slowest_median_us": float(np.median(slowest)),
                    "slowest_us": float(slowest.max())})  # fmt: skip
    return out


def format_report(summary: list[dict[str, Any]], command: str, started: str) -> str:
    """``report.md``: one line per work level.

    Parameters
    ----------
    summary : list of dict
        :func:`summarise`'s rows.
    command, started : str
        The command line and when it started (or "report only"), for the header.

    Returns
    -------
    str
        Markdown.
    """
    lines = ["# Constant-work flights: the machine's share of a step's clock (issue #11)", "", f"Command: `{command}` ({started})", "",
             "Each flight: 10,000 steps of fixed compiled work, timed on the thread's CPU clock; every step over its work is the machine's.", "",
             "| work per step (us) | flights | median step (us) | flights with a step over 1 ms | over 2 ms | 99.9th pct. of a step, median flight (us) | slowest step, median flight (us) | slowest step (us) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for s in summary:
        lines.append(f"| {s['work_us']:g} | {s['flights']} | {s['median_step_us']:.0f} | {s['over_1ms']} | {s['over_2ms']} | {s['p999_us']:.0f} | "
                     f"{s['slowest_median_us']:.0f} | {s['slowest_us']:.0f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def run(
    out_dir: str | Path,
    *,
    work_us: Sequence[float] = (20.0, 150.0, 300.0, 500.0),
    flights: int = 40,
    steps: int = STEPS,
    workers: int = 2,
    backend: str = "local",
    address: str | None = None,
    report_only: bool = False,
    command: str = "python -m benchmarks.host_noise",
    log: Callable[[str], None] = functools.partial(print, flush=True),
) -> list[dict[str, Any]]:
    """Fly the constant-work flights not yet in ``out_dir/rows.csv``, then write ``report.md``.

    Parameters
    ----------
    out_dir : str or Path
        Folder of ``rows.csv`` and ``report.md`` (created).
    work_us : sequence of float
        CPU time of a step, microseconds, one level each.
    flights : int
        Flights per level.
    steps : int
        Steps per flight.
    workers, backend, address
        Where the flights run (:func:`benchmarks.task_pool.run_tasks`; each worker is single-threaded).
    report_only : bool
        Fly nothing: rewrite ``report.md`` from every row of ``rows.csv`` at the ``work_us`` levels
        and ``steps`` (however many flights each has; e.g. after runs of different ``flights``).
    command : str
        The command line, for the report.
    log : callable
        Receives a line per flight.

    Returns
    -------
    list of dict
        :func:`summarise` of the rows of flights ``0 .. flights - 1`` (with ``report_only``: of every
        row) at the ``work_us`` levels and ``steps``.
    """
    check_pool_arguments(workers, backend)
    if flights < 1 or steps < 1:
        raise ValueError(f"`flights` and `steps` must be >= 1, got {flights!r} and {steps!r}")
    if not len(work_us) or any(not (np.isfinite(w) and w > 0) for w in work_us):
        raise ValueError(f"`work_us` must be finite numbers > 0, got {list(work_us)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "rows.csv"
    rows = read_csv(csv_path, FIELDS) if csv_path.exists() else []
    levels = list(dict.fromkeys(float(w) for w in work_us))  # each level once
    done = {(r["work_us"], r["flight"]) for r in rows if r["steps"] == steps}
    todo = [] if report_only else [(w, i, int(steps)) for i in range(flights) for w in levels if (w, i) not in done]  # interleaved
    started = "report only" if report_only else time.strftime("started %Y-%m-%d %H:%M UTC", time.gmtime())
    log(f"{len(done)} flights already in {csv_path}; flying {len(todo)} ({workers} worker(s))")
    for n, (task, row) in enumerate(run_tasks(_flight, todo, workers=workers, backend=backend, address=address, in_process=False), 1):
        rows.append(row)
        write_csv(csv_path, rows, FIELDS)
        log(f"[{n}/{len(todo)}] work {task[0]:g} us, flight {task[1]}: slowest step {row['step_max_us']:.0f} us")
    summary = summarise([r for r in rows if r["steps"] == steps and r["work_us"] in levels and (report_only or r["flight"] < flights)])
    write_text(out / "report.md", format_report(summary, command, started))
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """``f16-cloe bench host-noise``: fly the missing constant-work flights, print and write the table.

    Parameters
    ----------
    argv : sequence of str, optional
        ``[--work-us W ...] [--flights N] [--steps K] [--workers N] [--backend B] [--address A] [--out DIR]
        [--report-only]``
        (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 (a bad argument exits through argparse with its message).
    """
    prog = "python -m benchmarks.host_noise"
    command = prog + " " + " ".join(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--work-us", type=float, nargs="+", default=[20.0, 150.0, 300.0, 500.0], help="CPU time of a step, us, one level each")
    p.add_argument("--flights", type=int, default=40, help="flights per level")
    p.add_argument("--steps", type=int, default=STEPS, help="steps per flight (10,000: 100 s at 100 Hz)")
    add_pool_arguments(p, workers=2)
    p.add_argument("--out", default="results/host_noise")
    p.add_argument("--report-only", action="store_true", help="rewrite report.md from every stored flight at these levels, flying nothing")
    args = p.parse_args(argv)
    try:
        run(args.out, work_us=args.work_us, flights=args.flights, steps=args.steps, workers=args.workers, backend=args.backend,
            address=args.address, report_only=args.report_only, command=command)  # fmt: skip
    except ValueError as err:
        p.error(str(err))
    print((Path(args.out) / "report.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
