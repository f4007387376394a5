"""Issue #12 with more held-out flights: does the designed tau beat the tuned and default signals?

The study (:mod:`benchmarks.study`) compares its signals on 20 held-out seeds, where at R = 0.1 I
the designed tau wins 13-15 of 20 paired seeds (one-sided sign test p = 0.13 to 0.02, before any
correction for the four comparisons) and at R = 0.5 I 10-12. This benchmark flies the study's own
signals (read from its ``designs.json``, no search) on more seeds that neither the searches nor
the study used, so that the paired comparison has the power to tell a small gain from none.

Usage::

    python -m benchmarks.design_heldout [--noise 0.01 0.1 0.5] [--seeds 20 120] [--workers 2]
        [--designs docs/study/designs.json] [--amplitude 3 [--search]] [--out results/design_heldout]

(or ``f16-cloe bench design-heldout ...``). Each flight is the study's design slice: the seed's LQR on
CLOE's ``x_hat``, case E, 100 s, the signal at the default multi-sine's RMS budget (``--amplitude``
its peak, 3 deg; for another budget, ``--search`` first searches the designed and tuned signals
at it, as the study does at 3 deg, into ``OUT/search/designs.json``). Rows go to
``rows.csv`` as they arrive (the study's columns), and a rerun flies only the missing ones;
``report.md`` gives, per noise level, each signal's median criterion D.1 with a bootstrap interval,
and for the designed signal against each other one: the seeds it wins, a one-sided sign test (raw,
and Holm-adjusted over the four comparisons) and the median paired difference with its bootstrap
interval. A lost flight scores the worst D.1 (+inf), as the search scores a candidate
(:func:`benchmarks.study_report.design_cost`).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy import stats

from benchmarks.csv_rows import write_text
from benchmarks.study import (
    DEFAULT_AMPLITUDE_DEG, DESIGN_SLICE_SEEDS, DESIGNED, NOISE_LEVELS, SEARCH_SEEDS, budget_rms_deg, fly_missing, make_designs, noise_key,
    runs_over, searched_as_here,
)  # fmt: skip
from benchmarks.study_report import design_cost
from benchmarks.task_pool import add_pool_arguments, check_pool_arguments

__all__ = ["SIGNALS", "DEFAULT_DESIGNS", "plan", "holm", "compare", "format_report", "run", "main"]

SIGNALS = ("designed", "tuned_prbs", "tuned_multisine", "multisine", "off")  # the study's design slice
_BOOTSTRAP = 2000
DEFAULT_DESIGNS = Path(__file__).resolve().parents[1] / "docs" / "study" / "designs.json"  # the study's, in the repository


def plan(noise_levels: Sequence[float], seeds: Sequence[int], amplitude_deg: float = DEFAULT_AMPLITUDE_DEG) -> list:
    """The flights: every signal at every noise level and seed (the study's design slice).

    Parameters
    ----------
    noise_levels : sequence of float
        R = c I.
    seeds : sequence of int
        Held-out seeds (none of them a search seed).
    amplitude_deg : float
        The budget: every signal at the pooled RMS of the default multi-sine at this peak (the
        study's 3 deg).

    Returns
    -------
    list of benchmarks.study.StudyRun
    """
    if not len(seeds) or not len(noise_levels):
        raise ValueError(f"`seeds` and `noise_levels` must not be empty, got {list(seeds)} and {list(noise_levels)}")
    if not (np.isfinite(amplitude_deg) and amplitude_deg > 0):
        raise ValueError(f"`amplitude_deg` must be a finite number > 0, got {amplitude_deg!r}")
    clash = sorted(set(seeds) & (set(SEARCH_SEEDS) | set(DESIGN_SLICE_SEEDS)))
    if clash:
        raise ValueError(f"`seeds` must be held out: not the searches' noise draws {SEARCH_SEEDS[0]}-{SEARCH_SEEDS[-1]} "
                         f"nor the study's seeds {DESIGN_SLICE_SEEDS[0]}-{DESIGN_SLICE_SEEDS[-1]}, got {clash}")  # fmt: skip
    return runs_over(("lqr",), ("x_hat",), ("cloe",), ("E",), SIGNALS, (float(amplitude_deg),), noise_levels, seeds)


def _median_interval(values: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the median (its ends taken from the draws: +-inf where lost flights reach them)."""
    draws = rng.choice(values, size=(_BOOTSTRAP, values.size), replace=True)
    low, high = np.percentile(np.median(draws, axis=1), [2.5, 97.5], method="nearest")
    return float(low), float(high)


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of p-values for several comparisons (family-wise error).

    Parameters
    ----------
    p_values : sequence of float
        The raw p-values.

    Returns
    -------
    list of float
        The adjusted p-values, in the input's order.
    """
    p = np.asarray(p_values, dtype=float)
    order = np.argsort(p)
    adjusted = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (p.size - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()


def compare(
    rows: list[dict[str, Any]], noise: float, seeds: Sequence[int] | None = None, seed: int = 0, amplitude_deg: float = DEFAULT_AMPLITUDE_DEG
) -> dict[str, Any]:
    """The designed signal against each other one at one noise level, paired by seed.

    Each flight is scored by :func:`benchmarks.study_report.design_cost` (a lost flight the worst);
    two lost flights of a pair are a tie, left out of the sign test.

    Parameters
    ----------
    rows : list of dict
        Rows of ``rows.csv``.
    noise : float
        The noise level to compare at.
    seeds : sequence of int, optional
        The seeds to compare on (default: every seed in ``rows``); each must have flown every signal.
    seed : int
        Seed of the bootstrap.
    amplitude_deg : float
        The budget compared at (the signals' ``amplitude_deg``; tau off has none).

    Returns
    -------
    dict
        ``n_seeds`` (seeds every signal flew), ``signals`` (name -> median D.1, its interval, lost
        flights among those seeds) and ``against`` (name -> wins of the designed signal, ties, the
        sign test's p-value raw and Holm-adjusted over the comparisons, the median of
        ``other - designed`` and its interval).
    """
    rng = np.random.default_rng(seed)
    wanted = None if seeds is None else set(seeds)
    flights: dict[str, dict[int, dict[str, Any]]] = {s: {} for s in SIGNALS}
    for r in rows:
        at_budget = r["excitation"] == "off" or math.isclose(r["amplitude_deg"], amplitude_deg)
        if r["noise"] == noise and r["excitation"] in flights and at_budget and (wanted is None or r["seed"] in wanted):
            flights[r["excitation"]][r["seed"]] = r
    common = sorted(set.intersection(*(set(f) for f in flights.values())))
    table = {s: np.array([design_cost(flights[s][k]) for k in common]) for s in SIGNALS}
    out: dict[str, Any] = {"noise": noise, "amplitude_deg": float(amplitude_deg), "n_seeds": len(common), "signals": {}, "against": {}}
    if not common:
        return out
    for s, values in table.items():
        lost = sum(bool(flights[s][k]["lost"]) for k in common)
        out["signals"][s] = {"median": float(np.median(values)), "interval": _median_interval(values, rng), "lost": lost}
    designed = table["designed"]
    for s in SIGNALS[1:]:
        with np.errstate(invalid="ignore"):  # inf - inf where both were lost: a tie, set below
            diff = table[s] - designed  # > 0: the designed signal informs more
        diff[np.isinf(table[s]) & np.isinf(designed)] = 0.0
        wins, ties = int(np.sum(diff > 0)), int(np.sum(diff == 0))
        trials = len(diff) - ties
        p = float(stats.binomtest(wins, trials, 0.5, alternative="greater").pvalue) if trials else 1.0
        out["against"][s] = {"wins": wins, "ties": ties, "p_sign": p, "median_diff": float(np.median(diff)),
                             "interval": _median_interval(diff, rng)}  # fmt: skip
    for s, p_holm in zip(out["against"], holm([a["p_sign"] for a in out["against"].values()])):
        out["against"][s]["p_holm"] = p_holm
    return out


def format_report(comparisons: list[dict[str, Any]], command: str) -> str:
    """``report.md``: a table of medians and one of paired comparisons per noise level.

    Parameters
    ----------
    comparisons : list of dict
        :func:`compare` at each noise level.
    command : str
        The command line, for the header.

    Returns
    -------
    str
        Markdown.
    """
    lines = ["# The designed tau on more held-out seeds (issue #12)", "", f"Command: `{command}`", "",
             "D.1: the study's information criterion (lower = more information; a lost flight the worst, inf). Medians over the "
             "seeds every signal flew, [95 % bootstrap interval]; paired: the designed signal against each other one on the same "
             "seed (same noise draw).", ""]  # fmt: skip
    amplitudes = sorted({c.get("amplitude_deg", DEFAULT_AMPLITUDE_DEG) for c in comparisons})
    lines += [f"Budget: every signal at {', '.join(f'{budget_rms_deg(a):.3f}' for a in amplitudes)} deg pooled RMS (the default "
              f"multi-sine's at {', '.join(f'{a:g}' for a in amplitudes)} deg peak).", ""]  # fmt: skip
    lines += ["| R | seeds | " + " | ".join(SIGNALS) + " |", "|---|---:|" + "---:|" * len(SIGNALS)]
    for c in comparisons:
        if c["n_seeds"]:
            cells = [f"{v['median']:.2f} [{v['interval'][0]:.2f}, {v['interval'][1]:.2f}]" + (f", {v['lost']} lost" if v["lost"] else "")
                     for v in c["signals"].values()]  # fmt: skip
            lines.append(f"| {c['noise']:g} | {c['n_seeds']} | " + " | ".join(cells) + " |")
    lines += ["", "| R | designed against | seeds it has the lower D.1 (ties) | one-sided sign test p | p, Holm over the 4 | median (other - designed) [95 %] |",
              "|---|---|---:|---:|---:|---:|"]  # fmt: skip
    for c in comparisons:
        for s, a in c["against"].items():
            lines.append(f"| {c['noise']:g} | {s} | {a['wins']}/{c['n_seeds']} ({a['ties']}) | {a['p_sign']:.2g} | {a['p_holm']:.2g} | "
                         f"{a['median_diff']:+.2f} [{a['interval'][0]:+.2f}, {a['interval'][1]:+.2f}] |")  # fmt: skip
    return "\n".join(lines) + "\n"


def run(
    out_dir: str | Path,
    *,
    noise_levels: Sequence[float] = NOISE_LEVELS,
    seeds: Sequence[int] = tuple(range(20, 120)),
    designs_path: str | Path | None = None,
    amplitude_deg: float = DEFAULT_AMPLITUDE_DEG,
    search: bool = False,
    seconds: float = 100.0,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    command: str = "python -m benchmarks.design_heldout",
    log: Callable[[str], None] = functools.partial(print, flush=True),
) -> list[dict[str, Any]]:
    """Fly the flights of :func:`plan` not yet in ``out_dir/rows.csv``, then write ``report.md``.

    Parameters
    ----------
    out_dir : str or Path
        Folder of ``rows.csv`` and ``report.md`` (created).
    noise_levels : sequence of float
        R = c I; each needs the study's signals in ``designs_path``.
    seeds : sequence of int
        Held-out seeds.
    designs_path : str or Path, optional
        The study's ``designs.json`` (default: the repository's ``docs/study/designs.json``); its
        signals are copied into ``out_dir`` at the first run, and a rerun with other signals is
        refused (its rows would mix them). Not with ``search``.
    amplitude_deg : float
        The budget: every signal at the pooled RMS of the default multi-sine at this peak (the
        study's 3 deg); the designs must have been searched at it.
    search : bool
        Search the designed and tuned signals at this budget first, into
        ``out_dir/search/designs.json`` (:func:`benchmarks.study.make_designs`; an interrupted
        search resumes there), instead of reading ``designs_path``.
    seconds : float
        Flight length.
    workers : int
        Parallel flights.
    backend : {"local", "ray"}
        Where they run (:func:`benchmarks.task_pool.run_tasks`).
    address : str, optional
        A Ray cluster to join.
    command : str
        The command line, for the report.
    log : callable
        Receives a line per flight.

    Returns
    -------
    list of dict
        :func:`compare` at each noise level.

    Raises
    ------
    ValueError
        On an invalid argument (the message names it).
    """
    check_pool_arguments(workers, backend)
    if seconds <= 0:
        raise ValueError(f"`seconds` must be positive, got {seconds!r}")
    runs = plan(noise_levels, seeds, amplitude_deg)
    out = Path(out_dir)
    if search and designs_path is not None:
        raise ValueError(f"`designs_path` ({str(designs_path)!r}) and `search` exclude each other: the search writes its own signals")
    if search:
        out.mkdir(parents=True, exist_ok=True)
        designs = make_designs(out / "search", noise_levels=noise_levels, amplitude_deg=amplitude_deg, workers=workers, backend=backend,
                               address=address, log=log)  # fmt: skip
    else:
        path = Path(DEFAULT_DESIGNS if designs_path is None else designs_path)
        if not path.exists():
            raise ValueError(f"`designs_path` must be the study's designs.json, got {str(path)!r} (not found)")
        designs = json.loads(path.read_text())
    missing = [noise_key(r) for r in noise_levels
               if not all(searched_as_here(designs.get(noise_key(r), {}).get(name, {}), amplitude_deg=amplitude_deg) for name in DESIGNED)]  # fmt: skip
    if missing:
        advice = "run `f16-cloe study` first" if amplitude_deg == DEFAULT_AMPLITUDE_DEG else "search them at this budget (`search`, --search)"
        raise ValueError(f"`designs_path` has no full searches of the designed signals at R = {', '.join(missing)} and the budget of "
                         f"`amplitude_deg` = {amplitude_deg:g} (--amplitude): {advice}")  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    used = {noise_key(r): {name: designs[noise_key(r)][name] for name in DESIGNED} for r in noise_levels}
    record = out / "designs.json"
    flown = json.loads(record.read_text()) if record.exists() else {}
    changed = [key for key in used if key in flown and flown[key] != used[key]]
    if changed:
        source = "the search found" if search else "`designs_path` holds"
        raise ValueError(f"{source} other signals at R = {', '.join(changed)} than the rows in {str(out)!r} flew: use another `out_dir`")
    write_text(record, json.dumps({**flown, **used}, indent=1))
    csv_path = out / "rows.csv"

    def on_start(n_done: int, n_todo: int) -> None:
        log(f"{n_done} of {len(runs)} flights already in {csv_path}; flying {n_todo} ({backend}, {workers} worker(s))")

    def on_row(i: int, n_todo: int, r: Any, row: dict[str, Any]) -> None:
        log(f"[{i}/{n_todo}] {r.excitation} R={r.noise:g} seed {r.seed}: D.1 {row['info_cost']:.2f} lost={row['lost']}")

    # every row stays on disk; only this flight length's count as done and are compared
    this_run = fly_missing(csv_path, runs, designs=designs, seconds=seconds, workers=workers, backend=backend, address=address,
                           on_start=on_start, on_row=on_row)  # fmt: skip
    comparisons = [compare(this_run, float(r), seeds=seeds, amplitude_deg=amplitude_deg) for r in noise_levels]
    write_text(out / "report.md", format_report(comparisons, command))
    return comparisons


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark from the command line (see the module docstring).

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments.

    Returns
    -------
    int
        0.
    """
    command = " ".join(["python -m benchmarks.design_heldout", *argv]) if argv is not None else " ".join(sys.argv)
    p = argparse.ArgumentParser(prog="python -m benchmarks.design_heldout", description=__doc__.splitlines()[0])
    p.add_argument("--noise", type=float, nargs="+", default=list(NOISE_LEVELS), help="R = c I (default 0.01 0.1 0.5)")
    p.add_argument("--seeds", type=int, nargs=2, default=[20, 120], metavar=("START", "STOP"), help="held-out seeds START..STOP-1")
    p.add_argument("--seconds", type=float, default=100.0)
    p.add_argument("--designs", default=None, help="the study's designs.json (default: the repository's; not with --search)")
    p.add_argument("--amplitude", type=float, default=DEFAULT_AMPLITUDE_DEG,
                   help="the budget: the default multi-sine's peak, deg, whose pooled RMS every signal gets (default 3: 1.567 deg RMS)")
    p.add_argument("--search", action="store_true", help="search the designed and tuned signals at this budget first (into OUT/search)")
    add_pool_arguments(p)
    p.add_argument("--out", default="results/design_heldout")
    args = p.parse_args(argv)
    if args.seeds[1] <= args.seeds[0]:
        p.error(f"--seeds: STOP must be above START, got {args.seeds}")
    try:
        comparisons = run(args.out, noise_levels=args.noise, seeds=range(*args.seeds), designs_path=args.designs, amplitude_deg=args.amplitude,
                          search=args.search, seconds=args.seconds,
                          workers=args.workers, backend=args.backend, address=args.address, command=command)  # fmt: skip
    except ValueError as err:
        p.error(str(err))
    print(format_report(comparisons, command))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
