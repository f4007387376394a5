"""Issue #12: is the designed tau's miss at R = 0.5 I the search's over-fitting of its noise draws?

The study searches each design on 8 noise draws (``benchmarks.study.SEARCH_SEEDS``). At R = 0.5 I
the designed signal beat the default multi-sine on those draws (D.1 25.88 against 26.64) but not
on the 20 held-out seeds (26.52 against 26.52). This script searches the same design on more
draws, then flies it on the study's 20 held-out seeds beside the default multi-sine and the
study's own design, paired by seed.

Usage::

    python -m benchmarks.design_draws [--draws 16] [--noise 0.5] [--out results/design_more_draws]

Writes ``design.json`` (the search) and ``rows.csv`` (one row per signal and seed); prints the
medians and the paired wins.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from benchmarks.csv_rows import write_csv
from benchmarks.study import DEFAULT_AMPLITUDE_DEG, DESIGN_LOOP, DESIGN_SLICE_SEEDS, SEARCH_SEEDS, StudyRun, budget_rms_deg, fly_study_run
from estimators.input_design import design

__all__ = ["main", "ROW_FIELDS"]

ROW_FIELDS = {"signal": str, "seed": int, "info_cost": float, "n_determined": int, "roll_rmse_settled": float, "lost": "bool", "tau_rms_deg": float}


def main(argv: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Search, fly, compare (see the module docstring); returns each signal's D.1 per held-out seed.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``); ``--quick`` is a smoke run (3
        candidates, 12 s flights, 2 held-out seeds).
    """
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=16)
    p.add_argument("--noise", type=float, default=0.5)
    p.add_argument("--study-designs", default="docs/study/designs.json", help="the study's designs (its 8-draw one is flown too)")
    p.add_argument("--out", default="results/design_more_draws")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    if args.draws < 1:
        p.error(f"--draws must be >= 1, got {args.draws}")
    seconds, evaluations, held_out = (12.0, 3, DESIGN_SLICE_SEEDS[:2]) if args.quick else (100.0, 120, DESIGN_SLICE_SEEDS)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    key = f"{args.noise:g}"
    found = out / "design.json"
    if found.exists():
        record = json.loads(found.read_text())
    else:
        seeds = tuple(SEARCH_SEEDS[0] + k for k in range(args.draws))  # the study's 8 and more, never flown by it
        t0 = time.perf_counter()
        res = design(budget_rms_deg=budget_rms_deg(DEFAULT_AMPLITUDE_DEG), noise_cov=args.noise, loop=DESIGN_LOOP, seeds=seeds,
                     seconds=seconds, max_evaluations=evaluations)  # fmt: skip
        record = {"parameters": res.parameters, "cost": res.score.cost, "baseline_cost": res.baseline.cost,
                  "seeds": list(seeds), "n_evaluations": res.n_evaluations, "wall_s": time.perf_counter() - t0}  # fmt: skip
        found.write_text(json.dumps(record, indent=1))
    study = json.loads(Path(args.study_designs).read_text())[key]["designed"]
    designs = {key: {"designed": record}}
    signals = {"designed_more_draws": ("designed", designs), "designed_study": ("designed", {key: {"designed": study}}),
               "multisine": ("multisine", None)}  # fmt: skip
    rows = []
    for label, (excitation, table) in signals.items():
        for seed in held_out:
            run = StudyRun("lqr", "x_hat", "cloe", "E", excitation, DEFAULT_AMPLITUDE_DEG, "input", args.noise, seed)
            row = fly_study_run(run, designs=table, seconds=seconds)
            rows.append({"signal": label, "seed": seed, "info_cost": row["info_cost"], "n_determined": row["n_determined"],
                         "roll_rmse_settled": row["roll_rmse_settled"], "lost": row["lost"], "tau_rms_deg": row["tau_rms_deg"]})  # fmt: skip
    write_csv(out / "rows.csv", rows, ROW_FIELDS)
    cost = {label: np.array([r["info_cost"] for r in rows if r["signal"] == label]) for label in signals}
    print(f"R = {args.noise:g} I, search on {len(record['seeds'])} draws: search cost {record['cost']:.2f} (flat start {record['baseline_cost']:.2f})")
    for label, c in cost.items():
        print(f"  {label:20s} median D.1 {np.median(c):.2f}  mean {np.mean(c):.2f}")
    for other in ("designed_study", "multisine"):
        wins = int(np.sum(cost["designed_more_draws"] < cost[other]))
        print(f"  designed_more_draws lower than {other} on {wins}/{len(held_out)} seeds")
    return cost


if __name__ == "__main__":
    main()
