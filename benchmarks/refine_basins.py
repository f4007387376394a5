"""``refine()`` across the grid of issue #11: how often it rejects every fit, and which basin it ends in.

``python -m benchmarks.bench_identification --refine-basins [--quick] [--seeds K] [--noise r1,r2]
[--references a,b] [--out DIR]`` flies each run of the grid (:mod:`benchmarks.identification_grid`:
the reference, R, the seed's LQR on ``x_hat``, 100 s) through
``CLOEWrapper(case="E", refine="episode_end")``, so that at the episode's end ``refine()`` replaces
the recursive estimate by the batch output-error fit if one is consistent with the noise. For each
run it then fits the same recorded data from the truth (``Theta``, the true initial state) and
reports:

- ``rejected``: ``refine()`` kept the recursive estimate although the fit from the truth is
  consistent (issue #11's target: 0);
- ``other_basin``: ``refine()`` accepted a fit whose cost is more than 1 above the truth-started
  fit's (a different, worse local minimum);
- the fraction of the determined parameters (CRB under 30 %) within 3 CRB-sigma, of the recursive
  and of the refined estimate.

Rows go to ``refine.csv`` as each run finishes (a re-run skips the finished runs).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path
from typing import Any, Final, Sequence

import gymnasium as gym
import numpy as np

from agents.lqr import LQRPolicy
from benchmarks.identification_grid import DT, REFERENCES, reference_kwargs
from estimators import CLOEWrapper
from estimators.cloe import REFINE_PRIOR_STD
from estimators.crb import cramer_rao_bound
from estimators.laws import refine_output_error
from estimators.metrics import determined_within_crb
from f16_env.model import THETA_TRUE

__all__ = ["check_run", "summary", "main"]

SECONDS: Final = 100.0
FIELDS: Final = ("reference", "noise_cov", "seed", "lost", "refine_cost", "truth_cost", "limit", "accepted",
                 "rejected", "other_basin", "frac_3crb_recursive", "frac_3crb_refined", "n_determined", "run_s")  # fmt: skip


def check_run(reference: str, noise_cov: float, seed: int, *, seconds: float = SECONDS, continuation: bool = True) -> dict[str, Any]:
    """Fly one run with ``refine="episode_end"`` and compare ``refine()`` with the fit from the truth.

    Parameters
    ----------
    reference : str
        The env's reference (parameters from :func:`benchmarks.identification_grid.reference_kwargs`).
    noise_cov : float
        R = ``noise_cov`` I.
    seed : int
        Seed of the reset.
    seconds : float
        Flight length, s.
    continuation : bool
        ``refine()`` with its prediction-error continuation candidate (the default) or without
        (``continuation=()``, the method before issue #11's work).

    Returns
    -------
    dict
        The columns of :data:`FIELDS`.
    """
    kw = reference_kwargs(reference, seed)
    n_steps = int(round(seconds / DT))
    base = gym.make("F16Lateral-v0", noise_cov=noise_cov, reference=reference, reference_kwargs=kw or None, max_episode_steps=n_steps)
    env = CLOEWrapper(base, case="E", refine="episode_end")
    if not continuation:  # refine() as the wrapper calls it, without the continuation candidate
        estimator = env.estimator
        plain = estimator.refine
        estimator.refine = lambda **kw: plain(**{"continuation": (), **kw})
    policy = LQRPolicy(action_limits=env.unwrapped.action_limits)
    _, info = env.reset(seed=seed)
    states, actions = [info["state"].copy()], []
    theta_recursive = info["theta_hat"].copy()
    terminated = truncated = False
    while not (terminated or truncated):
        theta_recursive = info["theta_hat"].copy()
        _, _, terminated, truncated, info = env.step(policy(info["x_hat"], info["reference"]))
        states.append(info["state"].copy())
        actions.append(info["applied_action"].copy())
    z, u = env.estimator.recorded()
    z, u = z[:, 0], u[:, 0]
    refined = np.asarray(info["theta_hat"], dtype=np.float64)
    truth = refine_output_error(z, u, THETA_TRUE, states[0], dt=DT, noise_cov=noise_cov * np.eye(4), prior_precision=1.0 / REFINE_PRIOR_STD**2)
    dof = 4 * z.shape[0] - 26
    limit = dof + 3.0 * np.sqrt(2.0 * dof)
    inputs = np.vstack([np.asarray(actions), np.asarray(actions[-1:])])
    crb = cramer_rao_bound(np.asarray(states), inputs, DT, noise_cov=noise_cov, include_initial_state=True).std[:22]
    rec, ref = determined_within_crb(theta_recursive, crb, THETA_TRUE), determined_within_crb(refined, crb, THETA_TRUE)
    refine_cost = float(info["refine_cost"])
    accepted = refine_cost <= limit  # refine()'s own rule (its cost is the best fit's, kept or not)
    return {
        "reference": reference, "noise_cov": float(noise_cov), "seed": int(seed), "lost": bool(terminated),
        "refine_cost": refine_cost, "truth_cost": float(truth[3]), "limit": float(limit), "accepted": accepted,
        "rejected": (not accepted) and truth[3] <= limit, "other_basin": accepted and refine_cost > truth[3] + 1.0,
        "frac_3crb_recursive": rec["within_3crb"], "frac_3crb_refined": ref["within_3crb"], "n_determined": rec["n_determined"],
        "run_s": float("nan"),
    }  # fmt: skip


def summary(rows: Sequence[dict[str, str]]) -> dict[str, int]:
    """Counts of accepted, rejected (with a consistent truth-started fit), other-basin and lost runs,
    recomputed from each row's costs.

    Parameters
    ----------
    rows : sequence of dict
        Rows of ``refine.csv`` (strings, as :class:`csv.DictReader` gives them).
    """
    count = {"accepted": 0, "rejected": 0, "other_basin": 0, "lost": 0}
    for r in rows:
        cost, truth, limit = float(r["refine_cost"]), float(r["truth_cost"]), float(r["limit"])
        accepted = cost <= limit
        count["accepted"] += accepted
        count["rejected"] += (not accepted) and truth <= limit
        count["other_basin"] += accepted and cost > truth + 1.0
        count["lost"] += r["lost"] == "True"
    return count


def main(argv: Sequence[str] | None = None) -> None:
    """Run the check over a grid and print a summary line per run and the totals.

    Parameters
    ----------
    argv : sequence of str, optional
        ``[--quick] [--seeds K] [--noise r1,r2] [--references a,b] [--out DIR] [--no-continuation]``.
    """
    ap = argparse.ArgumentParser(prog="bench_identification --refine-basins", description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--refine-basins", action="store_true", help="(accepted: this is the refine() check)")
    ap.add_argument("--quick", action="store_true", help="one 20 s square flight at R = 0.1")
    ap.add_argument("--seeds", type=int, default=4, help="seeds 0..K-1 (default 4)")
    ap.add_argument("--noise", default="0.1,0.5", help="comma-separated noise_cov values (default 0.1,0.5)")
    ap.add_argument("--references", default=",".join(REFERENCES), help="comma-separated references")
    ap.add_argument("--out", default="results/refine_basins", help="results folder")
    ap.add_argument("--no-continuation", action="store_true", help="refine() without its continuation candidate (the earlier method)")
    args = ap.parse_args(argv)
    refs = ("square",) if args.quick else tuple(args.references.split(","))
    levels = (0.1,) if args.quick else tuple(float(v) for v in args.noise.split(","))
    seeds, seconds = (range(1) if args.quick else range(args.seeds)), (20.0 if args.quick else SECONDS)
    bad = [r for r in refs if r not in REFERENCES] + [str(r) for r in levels if not r > 0]
    if bad or args.seeds < 1:
        ap.error(f"--references must be in {list(REFERENCES)}, --noise > 0, --seeds >= 1; got {bad or args.seeds}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "refine.csv"
    rows: list[dict[str, str]] = list(csv.DictReader(path.open())) if path.exists() else []
    done = {(r["reference"], float(r["noise_cov"]), int(r["seed"])) for r in rows}
    for seed in seeds:
        for ref in refs:
            for level in levels:
                if (ref, float(level), seed) in done:
                    continue
                t0 = time.perf_counter()
                row = check_run(ref, level, seed, seconds=seconds, continuation=not args.no_continuation)
                row["run_s"] = time.perf_counter() - t0
                rows.append({k: str(v) for k, v in row.items()})
                with path.open("w", newline="") as fh:
                    writer = csv.DictWriter(fh, fieldnames=FIELDS)
                    writer.writeheader()
                    writer.writerows(rows)
                print(f"{ref:7s} R={level:<5g} seed={seed} accepted={row['accepted']} rejected={row['rejected']} "
                      f"other_basin={row['other_basin']} cost-truth={row['refine_cost'] - row['truth_cost']:.1f} "
                      f"in3CRB {row['frac_3crb_recursive']:.2f} -> {row['frac_3crb_refined']:.2f} ({row['run_s']:.1f} s flight + refine + checks)", flush=True)  # fmt: skip
    n = len(rows)
    count = summary(rows)
    print(f"{n} runs: accepted {count['accepted']}, rejected with a consistent truth fit {count['rejected']} (target 0), "
          f"in another basin than the truth-started fit {count['other_basin']}, lost {count['lost']}; rows: {path}")  # fmt: skip
