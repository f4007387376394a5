"""``f16-cloe rl-study``: does CLOE help an agent learn, against the field's own answers to noise?

PPO is trained on every observation source of :mod:`agents.sources` at the same budget,
sb3-contrib's recurrent PPO on the raw measurement, and fixed controllers fly as references
(:data:`agents.lqr.CONTROLLERS`: the seed's LQR and the CARE design on the nominal model on
``raw``, ``cloe`` and ``oracle``; the certainty-equivalence LQR on the sources with
parameters, :data:`agents.lqr.ADAPTIVE_SOURCES`); every agent is scored on the same held-out 100 s flights (seeds from
:data:`agents.evaluation.EVAL_SEED_BASE`). An estimator source is scored warm (what its
estimator learned in training: for a fixed controller, in as many flights of its own as are
scored, :func:`agents.evaluation.warm_up_estimator`) and cold. A noise sweep repeats ``raw``,
``cloe`` and ``oracle`` at R = 0.01 I and 0.5 I.

Runs are independent tasks in a process pool (:func:`benchmarks.task_pool.run_tasks`; one torch,
BLAS and numba thread each, one process per run even with one worker). Each
finished run is appended to ``results.csv`` as it arrives; a re-run skips finished runs and
resumes interrupted ones from their checkpoints, so the study can be completed in chunks.
Outputs in ``--out``: ``results.csv`` (one row per run), ``report.md`` (a table per source x
algorithm: interquartile means with 95 % bootstrap confidence intervals over the training
seeds) and ``learning_curves.png`` (IQM and interquartile band per source).

Usage::

    f16-cloe rl-study --budget smoke --out results/rl_study_smoke    # CI, under 2 minutes
    f16-cloe rl-study --budget full --out results/rl_study --workers 2
    f16-cloe rl-study --budget full --env-kwargs action_rate_cost:0.1 --out results/rl_rate   # another reward

``--env-kwargs`` (rl-zoo3's flag) sets env arguments for every run, trained agents and the LQR
alike, training and evaluation; a study folder holds one set (``study.json``).

Interquartile means and their percentile-bootstrap intervals are computed here (the method of
rliable, Agarwal et al. 2021: scipy's 25 % trimmed mean over runs, resampled over runs); the
``rliable`` package itself (1.2.0) does not import here: its dependency ``arch`` 7.2.0 breaks
on pandas 3.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final, Sequence

import numpy as np

from agents.lqr import ADAPTIVE_SOURCES, CONTROLLERS
from benchmarks.task_pool import SINGLE_THREAD_ENV, check_pool_arguments, run_tasks

__all__ = ["RunSpec", "BUDGETS", "plan", "run_task", "check_env_kwargs", "iqm", "bootstrap_ci", "probability_of_improvement", "summarise_runs", "run_outcome", "outcome_table", "main"]

COLUMNS: Final = (
    "algo", "obs", "noise", "seed", "timesteps", "wall_s", "mean_return", "std_return", "roll_rmse",
    "roll_rmse_settled", "surface_rate_rms_deg", "saturation_fraction", "terminated_fraction", "attenuation",
    "within_3crb", "n_determined", "crb_median_pct", "cold_mean_return", "cold_roll_rmse_settled",
    "cold_attenuation", "cold_within_3crb", "cold_terminated_fraction",
)  # fmt: skip
REPORTED: Final = ("mean_return", "roll_rmse_settled", "roll_rmse", "surface_rate_rms_deg", "saturation_fraction",
                   "terminated_fraction")  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    """One run of the study: an agent trained (or the LQR) on a source at a noise level.

    Parameters
    ----------
    algo : str
        A key of :data:`agents.training.ALGOS`, or a fixed controller of
        :data:`agents.lqr.CONTROLLERS` (``"lqr"``, ``"lqr_care"``, ``"lqr_adaptive"``: not trained).
    obs : str
        The observation source.
    noise : float
        Sensor noise, ``R = noise I``.
    seed : int
        Training seed.
    timesteps : int
        Training steps (0 for the LQR).
    """

    algo: str
    obs: str
    noise: float
    seed: int
    timesteps: int

    @property
    def key(self) -> str:
        """The run's folder name and its identity in ``results.csv``."""
        return f"{self.algo}_{self.obs}_R{self.noise:g}_s{self.seed}"


@dataclass(frozen=True)
class Budget:
    """A study budget: training steps, seeds, evaluation flights."""

    timesteps: int
    main_seeds: int  # raw, stack, recurrent PPO, cloe, oracle
    other_seeds: int  # lowpass, ekf, joint_ekf, cloe_notau, cloe_theta, cloe_theta_cold
    sweep_seeds: int  # the noise sweep
    eval_episodes: int
    eval_seconds: float
    hyperparams: dict[str, Any]


BUDGETS: Final[dict[str, Budget]] = {
    "smoke": Budget(timesteps=128, main_seeds=1, other_seeds=1, sweep_seeds=1, eval_episodes=2, eval_seconds=2.0,
                    hyperparams={"n_steps": 64, "n_envs": 2, "batch_size": 64, "n_epochs": 1}),
    "full": Budget(timesteps=150_000, main_seeds=5, other_seeds=3, sweep_seeds=3, eval_episodes=10,
                   eval_seconds=100.0, hyperparams={}),
}  # fmt: skip
MAIN_SOURCES: Final = ("raw", "stack", "cloe", "oracle")
# oracle_theta: the upper bound for cloe_theta where the aircraft varies (env kwarg theta_spread);
# cloe_global: theta_hat from the online output-error fit, the estimator for a varied aircraft (BENCHMARKS §4b)
OTHER_SOURCES: Final = ("lowpass", "ekf", "joint_ekf", "cloe_notau", "cloe_theta", "cloe_theta_cold", "cloe_global", "oracle_theta")
SWEEP_SOURCES: Final = ("raw", "cloe")  # PPO; the LQRs fly "oracle" too
# The oracle needs no sweep run: neither its observation (the true state) nor the aircraft
# depends on R, so its runs at R = 0.01 and 0.5 repeat the R = 0.1 run to the last digit
# (checked: seed 0, return 8315.417404352596 at all three).
SWEEP_NOISE: Final = (0.01, 0.5)
NOISE: Final = 0.1


def plan(
    budget: str, *, main_seeds: int | None = None, only: Sequence[str] = (), noise: Sequence[float] = (),
    timesteps: int | None = None, other_seeds: int | None = None,
) -> list[RunSpec]:
    """Every run of the study at ``budget``, the LQR references first (they take seconds).

    Parameters
    ----------
    budget : str
        A key of :data:`BUDGETS`.
    main_seeds : int, optional
        Training seeds of the main agents (PPO on raw, stack, cloe, oracle and recurrent PPO on
        raw), 0 .. ``main_seeds`` - 1; default the budget's. More seeds in the same study folder
        extend it: the finished runs are kept.
    other_seeds : int, optional
        Training seeds of the other PPO sources (:data:`OTHER_SOURCES`); default the budget's.
    only : sequence of str
        Keep only these agents, each ``"ALGO:OBS"`` (e.g. ``"ppo:cloe"``, ``"recurrent_ppo:raw"``);
        empty: every run.
    noise : sequence of float
        Keep only the runs at these noise levels (e.g. ``[0.1]``: no noise sweep); empty: all.
    timesteps : int, optional
        Training steps of every trained run (rl-zoo3's ``--n-timesteps``); default the budget's.

    Returns
    -------
    list of RunSpec

    Raises
    ------
    ValueError
        If ``budget`` is not a key of :data:`BUDGETS`, ``main_seeds``, ``other_seeds`` or
        ``timesteps`` is not a positive integer, or an entry of ``only`` or ``noise`` names no run
        of the plan.
    """
    if budget not in BUDGETS:
        raise ValueError(f"`budget` must be one of {list(BUDGETS)}, got {budget!r}")
    b = BUDGETS[budget]
    for name, value in (("main_seeds", main_seeds), ("other_seeds", other_seeds), ("timesteps", timesteps)):  # None: the budget's
        if value is None:
            continue
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"`{name}` must be a positive integer, got {value!r}")
        b = dataclasses.replace(b, **{name: value})
    runs = [RunSpec(lqr, obs, noise, 0, 0) for lqr in ("lqr", "lqr_care") for noise in (NOISE, *SWEEP_NOISE) for obs in (*SWEEP_SOURCES, "oracle")]
    runs += [RunSpec("lqr_adaptive", obs, NOISE, 0, 0) for obs in ADAPTIVE_SOURCES]
    for seed in range(max(b.main_seeds, b.other_seeds)):  # seed-major, so that a partial study covers every source
        if seed < b.main_seeds:
            runs += [RunSpec("ppo", obs, NOISE, seed, b.timesteps) for obs in MAIN_SOURCES]
            runs.append(RunSpec("recurrent_ppo", "raw", NOISE, seed, b.timesteps))
        if seed < b.other_seeds:
            runs += [RunSpec("ppo", obs, NOISE, seed, b.timesteps) for obs in OTHER_SOURCES]
        if seed < b.sweep_seeds:
            runs += [RunSpec("ppo", obs, noise, seed, b.timesteps) for noise in SWEEP_NOISE for obs in SWEEP_SOURCES]
    if only:
        keep, agents = set(only), {f"{r.algo}:{r.obs}" for r in runs}
        unknown = sorted(keep - agents)
        if unknown:
            raise ValueError(f"`only` entries {unknown} name no run; the plan has {sorted(agents)}")
        runs = [r for r in runs if f"{r.algo}:{r.obs}" in keep]
    if len(noise):
        levels = {float(r) for r in noise}
        unknown = sorted(levels - {r.noise for r in runs})
        if unknown:
            raise ValueError(f"`noise` levels {unknown} name no run; the plan has {sorted({r.noise for r in runs})}")
        runs = [r for r in runs if r.noise in levels]
    return runs


def is_fixed(algo: str) -> bool:
    """Whether ``algo`` is a fixed controller of :data:`agents.lqr.CONTROLLERS` (evaluated, not trained).

    Parameters
    ----------
    algo : str
        A run's ``algo``.
    """
    return algo in CONTROLLERS


def _single_threaded() -> None:
    """One torch, BLAS and numba thread in this worker: the study's parallelism is its processes."""
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is in the rl extra
        pass


def _worker_task(task: tuple[RunSpec, str, str, bool, dict, dict]) -> tuple[dict[str, Any] | None, str | None]:
    """:func:`run_task` in a spawned worker; returns ``(row, None)``, or ``(None, error)`` so that one
    failed run does not stop the others (``run_tasks`` would re-raise it and drop the queue)."""
    spec, out, budget, reevaluate, env_kwargs, hyperparams = task
    _single_threaded()
    try:
        return run_task(spec, out, budget, reevaluate, env_kwargs=env_kwargs, hyperparams=hyperparams), None
    except Exception as err:  # reported and logged by run_study; a re-run retries it
        return None, f"{spec.key}: {type(err).__name__}: {err}"


def _row(spec: RunSpec, metrics: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {**asdict(spec)}
    for key in COLUMNS:
        if key.startswith("cold_"):  # only where a learned estimator state made "warm" differ
            row[key] = metrics["cold"].get(key[5:], "") if "warm" in metrics else ""
        elif key not in row:
            row[key] = metrics.get(key, "")
    row["timesteps"] = metrics.get("timesteps", spec.timesteps)
    return row


def run_task(
    spec: RunSpec, out: str, budget: str, reevaluate: bool = False, *, env_kwargs: dict[str, Any] | None = None,
    hyperparams: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run one task (train and evaluate, or fly the LQR) and return its ``results.csv`` row.

    Parameters
    ----------
    spec : RunSpec
        The run.
    out : str
        The study folder; a trained run lives in ``out/runs/<spec.key>`` and resumes from there.
    budget : str
        A key of :data:`BUDGETS`.
    reevaluate : bool
        Score a finished trained run again from its saved model (the evaluation changed), without
        training.
    env_kwargs : dict, optional
        Env arguments of the run (:func:`check_env_kwargs`), for training and evaluation; the
        run's noise level is ``spec.noise``.
    hyperparams : dict, optional
        Entries of the algorithm's YAML to override in a trained run (over the budget's own).

    Returns
    -------
    dict
    """
    b = BUDGETS[budget]
    env_kwargs = dict(env_kwargs or {})
    if is_fixed(spec.algo):
        return _fly_fixed(spec, b, env_kwargs)
    from agents.training import score_run, train_agent

    run_dir = Path(out) / "runs" / spec.key
    if reevaluate:
        old = json.loads((run_dir / "metrics.json").read_text())
        return _row(spec, score_run(run_dir, timesteps=old["timesteps"], wall_s=old["wall_s"],
                                    episodes=b.eval_episodes, seconds=b.eval_seconds))  # fmt: skip
    metrics = train_agent(
        algo=spec.algo, source=spec.obs, out=Path(out) / "runs" / spec.key, timesteps=spec.timesteps,
        seed=spec.seed, noise=spec.noise, resume=True, hyperparams={**b.hyperparams, **(hyperparams or {})}, env_kwargs=env_kwargs,
        eval_episodes=b.eval_episodes, eval_seconds=b.eval_seconds,
    )  # fmt: skip
    return _row(spec, metrics)


def _fly_fixed(spec: RunSpec, b: Budget, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """A fixed controller's row: warm (the estimator it warmed up itself) and cold, as a trained agent's."""
    from agents.evaluation import EVAL_SEED_BASE, evaluate_untrained, headline_metrics
    from agents.lqr import make_controller
    from agents.training import evaluation_env_kwargs

    start = time.perf_counter()
    # as many warm-up flights as are scored, from the run's (training) seed
    res = evaluate_untrained(lambda: make_controller(spec.algo), source=spec.obs, seconds=b.eval_seconds,
                             seeds=[EVAL_SEED_BASE + k for k in range(b.eval_episodes)], warm_up_seed=spec.seed,
                             env_kwargs={**evaluation_env_kwargs(env_kwargs), "noise_cov": spec.noise},
                             warm_up_flights=b.eval_episodes)  # fmt: skip
    return _row(spec, {**headline_metrics(res), "wall_s": round(time.perf_counter() - start, 1)})


def check_env_kwargs(env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """The study's env arguments, checked by the env's own validation before any run starts.

    Parameters
    ----------
    env_kwargs : dict, optional
        Arguments of ``gym.make("F16Lateral-v0", ...)`` for every run (e.g.
        ``{"action_rate_cost": 0.1}``); ``max_episode_steps`` sets the training episodes only.

    Returns
    -------
    dict
        A copy, as JSON reads it back (so that ``study.json`` compares equal).

    Raises
    ------
    ValueError
        On ``noise_cov`` (each run's noise is the plan's), or an argument the env rejects (the
        message names it).
    """
    from agents.training import evaluation_env_kwargs
    from f16_env.config import make_config

    env_kwargs = json.loads(json.dumps(dict(env_kwargs or {})))
    if "noise_cov" in env_kwargs:
        raise ValueError("`env_kwargs` must not set noise_cov: the study sets each run's noise (its plan's R)")
    try:
        make_config(**evaluation_env_kwargs(env_kwargs))
    except TypeError as err:  # an unknown argument
        raise ValueError(f"`env_kwargs`: {err}") from None
    return env_kwargs


def read_results(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``results.csv`` (numbers parsed; empty cells NaN)."""
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if k in ("algo", "obs"):
                    row[k] = v
                else:
                    row[k] = float(v) if v not in ("", None) else float("nan")
            rows.append(row)
    return rows


def _append(path: Path, row: dict[str, Any]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        if new:
            writer.writeheader()
        writer.writerow({k: row.get(k, "") for k in COLUMNS})


def _done_keys(rows: list[dict[str, Any]]) -> set[str]:
    return {RunSpec(r["algo"], r["obs"], r["noise"], int(r["seed"]), 0).key for r in rows}


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % of the values (rliable's aggregate).

    Parameters
    ----------
    values : sequence of float
        One score per run; non-finite entries are dropped.

    Returns
    -------
    float
        NaN when no value is finite.

    Examples
    --------
    >>> iqm([0.0, 1.0, 2.0, 3.0, 100.0])
    2.0
    """
    from scipy.stats import trim_mean

    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    # rliable's IQM is scipy's trim_mean at 25 %: int(n / 4) runs cut from each end
    return float(trim_mean(v, 0.25)) if v.size else float("nan")


def bootstrap_ci(values: Sequence[float], *, reps: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the IQM, resampling runs with replacement.

    Parameters
    ----------
    values : sequence of float
        One score per run; non-finite entries are dropped.
    reps : int
        Bootstrap resamples.
    seed : int
        Seed of the resampling.
    level : float
        Coverage of the interval.

    Returns
    -------
    (low, high) : tuple of float
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    from scipy.stats import trim_mean

    rng = np.random.default_rng(seed)
    resamples = v[rng.integers(0, v.size, size=(reps, v.size))]  # one resample of the runs per row
    stats = trim_mean(resamples, 0.25, axis=1)
    alpha = (1.0 - level) / 2.0
    return float(np.quantile(stats, alpha)), float(np.quantile(stats, 1.0 - alpha))


def probability_of_improvement(
    x: Sequence[float], y: Sequence[float], *, reps: int = 2000, seed: int = 0, level: float = 0.95,
) -> tuple[float, float, float]:
    """rliable's probability of improvement ``P(X > Y)``, with a percentile-bootstrap interval.

    The chance that a run of X scores above a run of Y (ties count a half: the Mann-Whitney U
    statistic over ``len(x) len(y)``). rliable (Agarwal et al. 2021) calls the improvement
    statistically meaningful when the interval's lower end is above 0.5. The interval resamples
    the runs of each side independently.

    Parameters
    ----------
    x, y : sequence of float
        One score per run of each agent; non-finite entries are dropped.
    reps, seed, level
        Of the bootstrap, as :func:`bootstrap_ci`'s.

    Returns
    -------
    (p, low, high) : tuple of float
        NaN when a side has no finite score.

    Examples
    --------
    >>> probability_of_improvement([3.0, 4.0], [1.0, 3.0])[0]
    0.875
    """
    a, b = (np.asarray(v, dtype=np.float64) for v in (x, y))
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return float("nan"), float("nan"), float("nan")

    def p_of(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:  # (reps, n), (reps, m) -> (reps,)
        diff = xs[:, :, None] - ys[:, None, :]
        return np.mean((diff > 0) + 0.5 * (diff == 0), axis=(1, 2))

    rng = np.random.default_rng(seed)
    resampled = p_of(a[rng.integers(0, a.size, size=(reps, a.size))], b[rng.integers(0, b.size, size=(reps, b.size))])
    alpha = (1.0 - level) / 2.0
    return float(p_of(a[None], b[None])[0]), float(np.quantile(resampled, alpha)), float(np.quantile(resampled, 1.0 - alpha))


def summarise_runs(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (algo, obs, noise): the IQM and 95 % CI of each reported metric over seeds.

    Parameters
    ----------
    rows : list of dict
        Rows of ``results.csv`` (:func:`read_results`).

    Returns
    -------
    list of dict
        ``algo, obs, noise, n`` and, per metric, ``(iqm, low, high)``.
    """
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["algo"], r["obs"], r["noise"]), []).append(r)
    out = []
    for (algo, obs, noise), members in sorted(groups.items(), key=lambda kv: (kv[0][2], not is_fixed(kv[0][0]), kv[0][0], kv[0][1])):
        entry: dict[str, Any] = {"algo": algo, "obs": obs, "noise": noise, "n": len(members)}
        for key in (*REPORTED, "attenuation", "within_3crb", "n_determined", "crb_median_pct", "cold_mean_return",
                    "cold_roll_rmse_settled", "cold_attenuation", "cold_within_3crb"):
            vals = [m[key] for m in members]
            entry[key] = (iqm(vals), *bootstrap_ci(vals))
        out.append(entry)
    return out


OUTCOMES: Final = ("tracks", "slack", "crash")
SLACK_ROLL_RAD: Final = 0.5  # a settled roll error this large on 1 rad holds: the policy does not track


def run_outcome(row: dict[str, Any]) -> str:
    """How a run's evaluation flights end: ``"crash"``, ``"slack"`` or ``"tracks"``.

    ``crash``: at least half of its flights leave the envelope. ``slack``: it flies, but its
    settled roll error is over :data:`SLACK_ROLL_RAD` (the aircraft parked off the reference: a
    local optimum PPO can stop in, since its surfaces then move, and cost, little). ``tracks``:
    the rest.

    Parameters
    ----------
    row : dict
        A row of ``results.csv``.
    """
    if row["terminated_fraction"] >= 0.5:
        return "crash"
    return "slack" if row["roll_rmse_settled"] > SLACK_ROLL_RAD else "tracks"


def outcome_table(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: per trained agent and noise level, how many runs track, slack or crash (:func:`run_outcome`).

    Parameters
    ----------
    rows : list of dict
        Rows of ``results.csv``.
    """
    groups: dict[tuple, list[tuple[str, int]]] = {}
    for r in rows:
        if not is_fixed(r["algo"]):
            groups.setdefault((r["noise"], r["algo"], r["obs"]), []).append((run_outcome(r), int(r["seed"])))
    if not groups:
        return []
    lines = ["## How the runs end", "",
             f"`crash`: half the evaluation flights or more leave the envelope; `slack`: no crash, but the settled roll "
             f"error is over {SLACK_ROLL_RAD} rad (the aircraft parked off the reference); `tracks`: the rest. Seeds in brackets.", "",
             "| R | algo | obs | runs | tracks | slack | crash |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for (noise, algo, obs), runs in sorted(groups.items()):
        cells = []
        for outcome in OUTCOMES:
            seeds = sorted(seed for o, seed in runs if o == outcome)
            cells.append(f"{len(seeds)}" + (f" ({', '.join(map(str, seeds))})" if seeds and outcome != "tracks" else ""))
        lines.append(f"| {noise:g} | {algo} | {obs} | {len(runs)} | " + " | ".join(cells) + " |")
    return lines + [""]


def _fmt(triple: tuple[float, float, float], spec: str) -> str:
    mid, lo, hi = triple
    if not np.isfinite(mid):
        return ""
    if np.isclose(lo, hi):
        return format(mid, spec)
    return f"{mid:{spec}} [{lo:{spec}}, {hi:{spec}}]"


def report(rows: list[dict[str, Any]], *, budget: str, env_kwargs: dict[str, Any] | None = None, timesteps: int | None = None,
           hyperparams: dict[str, Any] | None = None) -> str:
    """The study's markdown report: a table per noise level, a row per source x algorithm.

    Parameters
    ----------
    rows : list of dict
        Rows of ``results.csv`` (:func:`read_results`).
    budget : str
        A key of :data:`BUDGETS`.
    env_kwargs : dict, optional
        The study's env arguments, named in the header.
    timesteps : int, optional
        Training steps per run, where the study set them (default the budget's).
    hyperparams : dict, optional
        The study's YAML overrides, named in the header.

    Returns
    -------
    str
    """
    b = BUDGETS[budget]
    if timesteps is not None:
        b = dataclasses.replace(b, timesteps=int(timesteps))
    env_line = (f"Env arguments of every run: `{json.dumps(env_kwargs)}` (returns are not comparable with a study "
                "under other rewards)." if env_kwargs else "The env's default arguments.")  # fmt: skip
    if hyperparams:
        env_line += f" Hyper-parameters over the YAML files': `{json.dumps(hyperparams)}`."
    lines = [
        f"# RL study ({budget} budget)", "",
        f"PPO on every observation source, {b.timesteps} steps per run, fixed controllers as references (`lqr`: the seed's gain; `lqr_care`: the CARE design on the nominal model; `lqr_adaptive`: that design re-done from the observed theta); "
        f"{b.eval_episodes} held-out flights of {b.eval_seconds:g} s per run. Interquartile mean over the training "
        "seeds, with its 95 % percentile-bootstrap interval (resampling runs). Estimator sources are scored warm "
        "(the training's theta_hat loaded; for a fixed controller, what the estimator learned while it flew "
        f"{b.eval_episodes} training flights of {b.eval_seconds:g} s); the `cold` columns start each flight from theta_hat = 0. " + env_line, "",
    ]  # fmt: skip
    by_noise: dict[float, list[dict[str, Any]]] = {}
    for entry in summarise_runs(rows):
        by_noise.setdefault(entry["noise"], []).append(entry)
    header = ("| algo | obs | runs | return | roll_rmse_settled (rad) | roll_rmse (rad) | surface rate (deg/step) "
              "| saturation | terminated | attenuation | within 3 CRB | cold return | cold roll_rmse_settled |")  # fmt: skip
    for noise, entries in sorted(by_noise.items()):
        lines += [f"## R = {noise:g} I", "", header, "|" + "---|" * 13]
        for e in entries:
            lines.append(
                f"| {e['algo']} | {e['obs']} | {e['n']} | {_fmt(e['mean_return'], '.0f')} | "
                f"{_fmt(e['roll_rmse_settled'], '.3f')} | {_fmt(e['roll_rmse'], '.3f')} | "
                f"{_fmt(e['surface_rate_rms_deg'], '.2f')} | {_fmt(e['saturation_fraction'], '.2f')} | "
                f"{_fmt(e['terminated_fraction'], '.2f')} | {_fmt(e['attenuation'], '.3f')} | "
                f"{_fmt(e['within_3crb'], '.2f')} | {_fmt(e['cold_mean_return'], '.0f')} | "
                f"{_fmt(e['cold_roll_rmse_settled'], '.3f')} |"
            )
        lines.append("")
    lines += improvement_table(rows)
    lines += outcome_table(rows)
    lines += [
        "## The estimator under the policy that flies", "",
        "Each estimator's attenuation RMSE(x_hat - x) / RMSE(z - x) over the second half of each flight and, "
        "where it estimates theta (CLOE, the joint EKF), its theta_hat at the flight's end against the CRB of "
        "that same flight: `n determined` "
        "parameters have a CRB under 30 %; `within 3 CRB` is the fraction of them within 3 CRB-sigma; the CRB "
        "median says how much the policy's flight lets the data determine. Warm: theta_hat from training "
        "loaded at the start; cold: theta_hat = 0.", "",
        "| R | algo | obs | runs | attenuation | within 3 CRB | n determined | CRB median (%) | cold attenuation "
        "| cold within 3 CRB |",
        "|" + "---|" * 10,
    ]  # fmt: skip
    for noise, entries in sorted(by_noise.items()):
        for e in entries:
            if not np.isfinite(e["attenuation"][0]) or e["obs"] == "oracle":
                continue
            lines.append(
                f"| {noise:g} | {e['algo']} | {e['obs']} | {e['n']} | {_fmt(e['attenuation'], '.3f')} | "
                f"{_fmt(e['within_3crb'], '.2f')} | {_fmt(e['n_determined'], '.1f')} | "
                f"{_fmt(e['crb_median_pct'], '.0f')} | {_fmt(e['cold_attenuation'], '.3f')} | "
                f"{_fmt(e['cold_within_3crb'], '.2f')} |"
            )
    lines.append("")
    return "\n".join(lines)


def improvement_table(rows: list[dict[str, Any]], *, source: str = "cloe") -> list[str]:
    """Markdown lines: PPO on ``source`` against every other trained agent at R = 0.1 I, by
    rliable's probability of improvement of the return (:func:`probability_of_improvement`).

    Parameters
    ----------
    rows : list of dict
        Rows of ``results.csv``.
    source : str
        The PPO source compared with the others.

    Returns
    -------
    list of str
        Empty when ``source`` has no PPO run at R = 0.1 I.
    """
    def returns(algo: str, obs: str) -> list[float]:
        return [r["mean_return"] for r in rows if r["algo"] == algo and r["obs"] == obs and r["noise"] == NOISE]

    mine = returns("ppo", source)
    others = sorted({(r["algo"], r["obs"]) for r in rows if not is_fixed(r["algo"]) and r["noise"] == NOISE} - {("ppo", source)})
    if not mine or not others:
        return []
    lines = [f"## Is PPO on `{source}` ahead? (R = {NOISE:g} I, return)", "",
             f"P(X > Y): the chance that a run of PPO on `{source}` returns more than a run of the other agent "
             "(rliable's probability of improvement), with its 95 % bootstrap interval; an interval above 0.5 is a "
             "statistically meaningful improvement.", "",
             "| other agent | runs (theirs / ours) | P(ours > theirs) |", "|---|---|---|"]  # fmt: skip
    for algo, obs in others:
        theirs = returns(algo, obs)
        lines.append(f"| {algo} on {obs} | {len(theirs)} / {len(mine)} | {_fmt(probability_of_improvement(mine, theirs), '.2f')} |")
    return lines + [""]


def learning_curves(out: Path, rows: list[dict[str, Any]], path: Path, *, n_bins: int = 20) -> None:
    """IQM and interquartile band of the training return per source (PPO and recurrent PPO, R = 0.1 I)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from agents.training import read_monitor

    curves: dict[str, list[np.ndarray]] = {}
    edges = None
    for r in rows:
        if is_fixed(r["algo"]) or r["noise"] != NOISE:
            continue
        spec = RunSpec(r["algo"], r["obs"], r["noise"], int(r["seed"]), int(r["timesteps"]))
        steps, returns = read_monitor(out / "runs" / spec.key / "monitor")
        if steps.size == 0:
            continue
        edges = np.linspace(0, r["timesteps"], n_bins + 1) if edges is None else edges
        idx = np.clip(np.digitize(steps, edges) - 1, 0, n_bins - 1)
        binned = np.array([returns[idx == k].mean() if np.any(idx == k) else np.nan for k in range(n_bins)])
        # With n_envs sub-envs in lock-step, full-length episodes end in bursts (every
        # n_envs x 2000 steps): a bin without an episode keeps the run's last value.
        for k in range(1, n_bins):
            if np.isnan(binned[k]):
                binned[k] = binned[k - 1]
        label = r["obs"] if r["algo"] == "ppo" else f"{r['obs']} ({r['algo']})"
        curves.setdefault(label, []).append(binned)
    fig = Figure(figsize=(9, 5.5), dpi=100)
    ax = fig.add_subplot()
    if edges is not None:
        centres = 0.5 * (edges[1:] + edges[:-1])
        for label, runs in sorted(curves.items()):
            data = np.array(runs)
            mid = np.array([iqm(data[:, k]) for k in range(n_bins)])
            ax.plot(centres, mid, label=f"{label} ({data.shape[0]})")
            if data.shape[0] > 1:
                # A bin before any run's first episode ended is NaN in every run: no band there.
                seen = ~np.all(np.isnan(data), axis=0)
                lo = np.full(n_bins, np.nan)
                hi = np.full(n_bins, np.nan)
                lo[seen] = np.nanpercentile(data[:, seen], 25, axis=0)
                hi[seen] = np.nanpercentile(data[:, seen], 75, axis=0)
                ax.fill_between(centres, lo, hi, alpha=0.15)
    ax.set_xlabel("training timesteps")
    ax.set_ylabel("return of a 20 s training episode (max 2000)")
    ax.set_title("PPO per observation source, R = 0.1 I: IQM over seeds, interquartile band")
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path)


def run_study(
    *, budget: str, out: str | Path, workers: int = 2, progress: bool = True, reevaluate: Sequence[str] = (),
    main_seeds: int | None = None, only: Sequence[str] = (), noise: Sequence[float] = (),
    env_kwargs: dict[str, Any] | None = None, timesteps: int | None = None, hyperparams: dict[str, Any] | None = None,
    other_seeds: int | None = None,
) -> list[dict[str, Any]]:
    """Run (or complete) the study; returns every row of ``results.csv``.

    Parameters
    ----------
    budget : {"smoke", "full"}
        See :data:`BUDGETS`.
    out : path
        Study folder: ``results.csv``, ``report.md``, ``learning_curves.png``, ``runs/``.
    workers : int
        Parallel processes (each single-threaded).
    progress : bool
        Show a progress bar.
    reevaluate : sequence of str
        Observation sources whose finished trained runs are scored again from their saved
        models (after a change of the evaluation), their rows replaced.
    main_seeds, other_seeds, only, noise, timesteps
        Of :func:`plan`: more seeds for the main agents or the others, only some agents or noise
        levels, the training steps of every run (recorded in ``study.json``).
    hyperparams : dict, optional
        YAML entries overridden in every trained run (rl-zoo3's ``--hyperparams``), recorded in
        ``study.json``; not ``n_timesteps`` (``timesteps``) nor ``env_kwargs``.
    env_kwargs : dict, optional
        Env arguments of every run (:func:`check_env_kwargs`), recorded in ``study.json``.

    Raises
    ------
    ValueError
        On an unknown budget, a non-positive ``workers``, bad ``env_kwargs``, or an ``out`` that
        holds a study of another budget, other env arguments, training steps or hyper-parameters.
    RuntimeError
        After the other runs finished, if any run failed (listed in ``failures.log``).
    """
    specs = plan(budget, main_seeds=main_seeds, other_seeds=other_seeds, only=only, noise=noise, timesteps=timesteps)
    steps = BUDGETS[budget].timesteps if timesteps is None else int(timesteps)
    check_pool_arguments(workers, "local")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.csv"
    meta = out / "study.json"
    env_kwargs = check_env_kwargs(env_kwargs)
    hyperparams = json.loads(json.dumps(dict(hyperparams or {})))  # as study.json reads it back
    for key, flag in (("n_timesteps", "timesteps"), ("env_kwargs", "env_kwargs")):
        if key in hyperparams:
            raise ValueError(f"`hyperparams` must not set {key}: use `{flag}`")
    if meta.exists():
        saved = json.loads(meta.read_text())
        if saved["budget"] != budget:
            raise ValueError(f"`out` {str(out)!r} holds a study of another budget; use another folder")
        if saved.get("env_kwargs", {}) != env_kwargs:  # its runs were trained under another reward or env
            raise ValueError(f"`out` {str(out)!r} holds a study with env_kwargs {saved.get('env_kwargs', {})}, "
                             f"not {env_kwargs}; use another folder")  # fmt: skip
        if saved.get("timesteps", BUDGETS[budget].timesteps) != steps:
            raise ValueError(f"`out` {str(out)!r} holds a study of {saved.get('timesteps', BUDGETS[budget].timesteps)} "
                             f"training steps per run, not {steps}; use another folder")  # fmt: skip
        if saved.get("hyperparams", {}) != hyperparams:
            raise ValueError(f"`out` {str(out)!r} holds a study with hyperparams {saved.get('hyperparams', {})}, "
                             f"not {hyperparams}; use another folder")  # fmt: skip
    meta.write_text(json.dumps({"budget": budget, "env_kwargs": env_kwargs, "timesteps": steps, "hyperparams": hyperparams}))
    rows = read_results(results)
    again = [s for s in specs if not is_fixed(s.algo) and s.obs in set(reevaluate) and s.key in _done_keys(rows)]
    if again:  # their rows go; the tasks below write the new ones
        keep = [r for r in rows if _done_keys([r]).isdisjoint({s.key for s in again})]
        results.unlink()
        for r in keep:
            _append(results, {k: ("" if isinstance(v, float) and np.isnan(v) else int(v) if k in ("seed", "timesteps")
                              else v) for k, v in r.items()})  # fmt: skip
    done = _done_keys(read_results(results))
    todo = [s for s in specs if s.key not in done]
    redo = {s.key for s in again}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="rl-study", unit="run")
    failures = []
    # Every run in a spawned single-threaded worker, even with one worker: a run's numbers must not
    # depend on how many ran beside it (torch's thread count would change them).
    tasks = [(spec, str(out), budget, spec.key in redo, env_kwargs, hyperparams) for spec in todo]
    for _, (row, error) in run_tasks(_worker_task, tasks, workers=workers, in_process=False):
        if error is None:
            _append(results, row)  # written as it arrives: an interruption loses no run
        else:
            failures.append(error)
            with open(out / "failures.log", "a") as fh:
                fh.write(error + "\n")
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    rows = read_results(results)
    (out / "report.md").write_text(report(rows, budget=budget, env_kwargs=env_kwargs, timesteps=steps, hyperparams=hyperparams))
    learning_curves(out, rows, out / "learning_curves.png")
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed (see {out / 'failures.log'}; a re-run retries them): "
                           + "; ".join(failures[:3]))  # fmt: skip
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``f16-cloe rl-study``.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status (2 on a usage or argument error).
    """
    p = argparse.ArgumentParser(prog="f16-cloe rl-study", description=__doc__.splitlines()[0])
    p.add_argument("--budget", choices=list(BUDGETS), default="smoke")
    p.add_argument("--out", default=None, help="study folder (default results/rl_study_<budget>)")
    p.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--reevaluate", nargs="*", default=[], metavar="OBS",
                   help="score these sources' finished runs again from their saved models (no training)")
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="training seeds of the main agents (default: the budget's); a larger N extends a finished study")
    p.add_argument("--other-seeds", type=int, default=None, metavar="N",
                   help="training seeds of the other PPO sources (default: the budget's)")
    p.add_argument("--only", nargs="*", default=[], metavar="ALGO:OBS",
                   help="only these agents, e.g. ppo:cloe recurrent_ppo:raw")
    p.add_argument("--noise", nargs="*", type=float, default=[], metavar="R",
                   help="only the runs at these noise levels, e.g. 0.1 (no noise sweep)")
    p.add_argument("--timesteps", type=int, default=None, metavar="N",
                   help="training steps of every trained run (default: the budget's; pinned in study.json)")
    p.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY:VALUE",
                   help="override YAML entries of every trained run, e.g. gamma:0.999 (pinned in study.json)")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE",
                   help="env arguments of every run, e.g. action_rate_cost:0.1 (values parsed as YAML)")
    args = p.parse_args(argv)
    out = args.out or f"results/rl_study_{args.budget}"
    try:
        from agents.training import parse_key_values

        env_kwargs = parse_key_values(args.env_kwargs, flag="--env-kwargs")
        hyperparams = parse_key_values(args.hyperparams, flag="--hyperparams")
        rows = run_study(budget=args.budget, out=out, workers=args.workers, progress=not args.no_progress,
                         reevaluate=args.reevaluate, main_seeds=args.seeds, other_seeds=args.other_seeds, only=args.only,
                         noise=args.noise, env_kwargs=env_kwargs, timesteps=args.timesteps,
                         hyperparams=hyperparams)  # fmt: skip
    except ValueError as err:
        print(f"f16-cloe rl-study: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # some runs failed; the others are in results.csv
        print(f"f16-cloe rl-study: {err}", file=sys.stderr)
        return 1
    print(f"{len(rows)} runs in {out}/results.csv; report {out}/report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
