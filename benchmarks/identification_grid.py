"""Online identification across references and noise levels: the grid benchmark of issue #11.

``python -m benchmarks.bench_identification --grid`` (``f16-cloe bench identification --grid``)
flies every cell of the grid and scores the online estimate the way issue #11 ("How it is
scored") asks:

- references ``square`` (the env's default), ``sine`` (frequency and amplitude drawn per seed,
  uniform in 0.1-0.3 Hz and 0.3-1 rad, :func:`reference_kwargs`), ``doublet`` and ``random``
  (:func:`f16_env.references.make_reference`'s defaults) x ``R = 0.01, 0.05, 0.1, 0.5`` (scalar
  ``noise_cov``) x 10 seeds; 100 s at 100 Hz;
- ``CLOEWrapper(gym.make("F16Lateral-v0", noise_cov=R, reference=...), case="E")`` with its
  default law (``rpem``), online (``refine="never"``), ``Theta_hat_0 = 0``, the seed's LQR
  (:class:`agents.lqr.LQRPolicy`) on ``info["x_hat"]``, one episode per seed, flown by
  :func:`benchmarks.harness.run_episode`;
- at t = 50 s and t = 100 s the estimate ``info["theta_hat"]``, ``info["theta_std"]`` (data up to
  t only) is scored against the Cramer-Rao bound of the data up to t
  (:func:`crb_up_to`: :func:`estimators.crb.cramer_rao_bound` on the flight's true states and
  applied inputs ``x_0 .. x_k``, initial state estimated too).

Per run and scoring time (:func:`score_at`): the parameters the flight determines (CRB under 30 %
of ``|Theta_i|``, :data:`estimators.metrics.DETERMINED_CRB_PCT`), the fraction of them within 3
CRB-sigma (:func:`estimators.metrics.determined_within_crb`), whether every parameter whose CRB is
under 2 % is within 6 %, the calibration (fractions of the determined parameters within 1, 2, 3
``theta_std``, :func:`estimators.metrics.calibration_within_std`) and their median
``theta_std / CRB``, the identifiable directions (eigenvectors of the relative Fisher
information, :func:`estimators.crb.identifiable_directions`: how many have a relative CRB under
30 % and the fraction of them on which the projected error is within 3 sigma,
:func:`estimators.metrics.directions_within_crb`), two times to converge (of the tight
parameters, within 6 % from then on; of the criterion, >= 90 % of the determined parameters
within 3 CRB-sigma from then on), the flight's termination and the estimator's guard count, and
the wall time of every env step under the wrapper (median, 99.9th percentile and max).

Rows go to ``grid.csv`` (one per run and scoring time) as each run finishes, and the markdown
report ``report.md`` (a table per cell, the grid-level verdicts of issue #11) is rewritten after
each run, so both are valid at any point; a re-run skips the runs whose rows are all there.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import math
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Final, Iterable, Sequence

import gymnasium as gym
import numpy as np

from benchmarks.csv_rows import read_csv, write_csv, write_text
from benchmarks.harness import Episode, run_episode, time_to_converge
from benchmarks.host_noise import calibrate, constant_work_flight
from benchmarks.machine import machine_line
from estimators import CLOEWrapper
from estimators.crb import CRBResult, cramer_rao_bound, identifiable_directions
from estimators.fit_guard import GUARD_THRESHOLD
from estimators.refinement import WORK_PER_STEP, OnlineRefinement
from estimators.metrics import DETERMINED_CRB_PCT, calibration_within_std, determined_within_crb, directions_within_crb
from f16_env.model import THETA_TRUE

__all__ = [
    "REFERENCES",
    "NOISE_LEVELS",
    "FIELDS",
    "reference_kwargs",
    "crb_up_to",
    "score_at",
    "fly_run",
    "read_rows",
    "run_grid",
    "cell_summary",
    "grid_verdicts",
    "format_report",
    "main",
]

REFERENCES: Final = ("square", "sine", "doublet", "random")
NOISE_LEVELS: Final = (0.01, 0.05, 0.1, 0.5)  # R = c I, rad^2 and (rad/s)^2
N_SEEDS: Final = 10
SECONDS: Final = 100.0  # s per flight
SCORE_TIMES: Final = (50.0, 100.0)  # s
DT: Final = 0.01  # s, the env's step
SINE_FREQUENCY_HZ: Final = (0.1, 0.3)  # drawn uniformly per seed
SINE_AMPLITUDE_RAD: Final = (0.3, 1.0)
SINE_STREAM: Final = 11  # the sine draw's generator is default_rng((SINE_STREAM, seed)): the issue's number
CRB_SIGMAS: Final = 3.0
TIGHT_CRB_PCT: Final = 2.0  # "parameters whose CRB is under 2 % ..."
TIGHT_ERR_PCT: Final = 6.0  # "... within 6 %"
RUN_FRACTION: Final = 0.9  # a run passes with >= 90 % of its determined parameters within 3 CRB-sigma
GRID_PASS: Final = 0.9  # ... in >= 90 % of all runs
CELL_PASS: Final = 0.7  # ... and >= 70 % of every cell's
CALIBRATION_BANDS: Final = ((0.60, 0.76), (0.90, 0.98), (0.97, 1.0))  # pooled coverage at 1, 2, 3 theta_std
STD_OVER_CRB_MAX: Final = 1.5
STEP_LIMIT_US: Final = 1000.0  # no env step over 1 ms
QUICK: Final = {"references": ("square", "sine"), "noise_levels": (0.1,), "n_seeds": 1, "seconds": 5.0, "score_times": (2.5, 5.0)}

# The CSV's columns and how to read them back (arrays are space-separated floats, Table II order).
FIELDS: Final = {
    "reference": str, "noise_cov": float, "seed": int, "seconds": float, "t_s": float, "reference_kwargs": str,
    "n_steps": int, "lost": "bool", "reason": str, "scored": "bool", "n_determined": int, "n_within_3crb": int,
    "frac_3crb": float, "n_tight": int, "tight_ok": "bool", "n_within_1std": int, "n_within_2std": int,
    "n_within_3std": int, "std_over_crb": float, "n_directions": int, "n_dir_within_3": int, "frac_dir_3": float,
    "t_conv_tight_s": float, "t_conv_3crb_s": float, "median_err_det_pct": float, "crb_median_pct": float,
    "n_guard": int, "step_median_us": float, "step_p999_us": float, "step_max_us": float, "step_cpu_p999_us": float,
    "step_cpu_max_us": float, "timing_repeats": int, "step_cost_p999_us": float, "step_cost_max_us": float, "probe_work_us": float, "probe_cpu_p999_us": float, "probe_cpu_max_us": float, "flight_wall_s": float, "identify": str, "work_per_step": int, "load_min_determined": int, "guard_threshold": float, "guard_rollbacks": int, "refine_cycles": int, "refine_replaced": int,
    "crb_wall_s": float, "code": str, "theta_hat": "array", "theta_std": "array", "crb_std": "array",
}  # fmt: skip


_BLANK: Final = {"array": lambda: np.full(THETA_TRUE.shape, np.nan), int: lambda: 0, "bool": lambda: False,
                 float: lambda: float("nan"), str: lambda: ""}  # an unscored row's entries  # fmt: skip


def reference_kwargs(reference: str, seed: int) -> dict[str, float]:
    """The reference's parameters for one run: the defaults, but a per-seed sine.

    Parameters
    ----------
    reference : str
        A name of :mod:`f16_env.references`.
    seed : int
        The run's seed; the sine's frequency and amplitude are drawn from
        ``np.random.default_rng((SINE_STREAM, seed))``, uniform in :data:`SINE_FREQUENCY_HZ` and
        :data:`SINE_AMPLITUDE_RAD` (rounded to 0.001 Hz and 0.01 rad).

    Returns
    -------
    dict
        ``reference_kwargs`` of the env (empty for the other references).

    Examples
    --------
    >>> reference_kwargs("square", 0)
    {}
    >>> kw = reference_kwargs("sine", 3)
    >>> 0.1 <= kw["frequency"] <= 0.3 and 0.3 <= kw["amplitude"] <= 1.0
    True
    """
    if reference != "sine":
        return {}
    u = np.random.default_rng((SINE_STREAM, int(seed))).random(2)
    f_lo, f_hi = SINE_FREQUENCY_HZ
    a_lo, a_hi = SINE_AMPLITUDE_RAD
    return {"frequency": round(f_lo + (f_hi - f_lo) * float(u[0]), 3), "amplitude": round(a_lo + (a_hi - a_lo) * float(u[1]), 2)}


class _StepTimer(gym.Wrapper):
    """Time every ``step`` of the wrapped env (wall and this thread's CPU time, ns) and keep the
    estimator's guard count at given steps. On a shared machine the wall time includes the steps
    during which the process was descheduled; the CPU time does not."""

    def __init__(self, env: gym.Env, cloe: CLOEWrapper, snapshot_steps: Iterable[int]) -> None:
        super().__init__(env)
        self.cloe = cloe
        self.snapshot_steps = frozenset(int(k) for k in snapshot_steps)
        self.durations_ns: list[int] = []
        self.cpu_ns: list[int] = []
        self.guard_at: dict[int, int] = {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        out = self.env.step(action)
        self.durations_ns.append(time.perf_counter_ns() - t0)
        self.cpu_ns.append(time.thread_time_ns() - c0)
        if len(self.durations_ns) in self.snapshot_steps:
            self.guard_at[len(self.durations_ns)] = int(self.cloe.estimator.n_guard[0])
        return out


def crb_up_to(ep: Episode, k: int, *, noise_cov: float, theta: np.ndarray = THETA_TRUE) -> CRBResult:
    """Cramer-Rao bound of the 22 parameters from the data up to entry ``k`` of a flight.

    The measurements ``z_0 .. z_k`` of the true states ``x_0 .. x_k``, with the inputs held over
    each step (entry ``j + 1`` of ``ep.applied_action`` over ``[t_j, t_{j+1}]``) and the initial
    state estimated too -- what the estimate ``ep.theta_hat[k]`` has seen.

    Parameters
    ----------
    ep : Episode
        The flight.
    k : int
        Last entry used, ``1 <= k <= ep.n_steps``.
    noise_cov : float
        R = ``noise_cov`` I of the flight.
    theta : ndarray of shape (22,)
        The aircraft flown (``env.unwrapped.theta``; another one per episode with ``theta_spread``).

    Returns
    -------
    CRBResult
        ``std[:22]`` the parameters' CRB 1-sigma; ``fisher`` (26, 26) with the initial state.

    Raises
    ------
    ValueError
        If ``k`` is outside ``[1, ep.n_steps]``.
    """
    if not 1 <= k <= ep.n_steps:
        raise ValueError(f"`k` must be in [1, {ep.n_steps}] (the flight's steps), got {k}")
    inputs = np.vstack([ep.applied_action[1 : k + 1], ep.applied_action[k : k + 1]])  # the last row is not used
    return cramer_rao_bound(ep.state[: k + 1], inputs, DT, theta=theta, noise_cov=noise_cov, include_initial_state=True)


def _first_time_staying(t: np.ndarray, ok: np.ndarray) -> float:
    """``t[j]`` for the smallest j with ``ok`` from j on; NaN if the last entry is not ok."""
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return float(t[0])
    return float("nan") if bad[-1] == t.shape[0] - 1 else float(t[bad[-1] + 1])


def score_at(ep: Episode, k: int, crb: CRBResult, theta_true: np.ndarray = THETA_TRUE) -> dict[str, Any]:
    """Score the online estimate at entry ``k`` against the CRB of the data up to ``k`` (issue #11).

    Parameters
    ----------
    ep : Episode
        The flight (``theta_hat`` and ``theta_std`` recorded).
    k : int
        The scoring entry (``t = ep.time[k]``).
    crb : CRBResult
        :func:`crb_up_to` of the same ``k``.
    theta_true : ndarray of shape (22,)
        The aircraft's parameters.

    Returns
    -------
    dict
        The score columns of :data:`FIELDS` (``n_determined`` ... ``crb_median_pct``) and the arrays
        ``theta_hat``, ``theta_std``, ``crb_std``.
    """
    p = theta_true.shape[0]
    th, sd, crb_std = ep.theta_hat[k], ep.theta_std[k], crb.std[:p]
    det = determined_within_crb(th, crb_std, theta_true, sigmas=CRB_SIGMAS)
    cal = calibration_within_std(th, sd, crb_std, theta_true)
    rel_std, directions = identifiable_directions(crb.fisher, theta_true)
    dirs = directions_within_crb(th, theta_true, rel_std, directions, sigmas=CRB_SIGMAS)
    crb_pct = 100.0 * crb_std / np.abs(theta_true)
    determined = crb_pct < DETERMINED_CRB_PCT
    err_pct = 100.0 * np.abs(th - theta_true) / np.abs(theta_true)
    tight = crb_pct < TIGHT_CRB_PCT
    t, hist = ep.time[: k + 1], ep.theta_hat[: k + 1]
    t_tight = float("nan")
    if tight.any():  # the latest of the tight parameters' times (bench_identification's definition)
        t_tight = float(max(time_to_converge(t, hist[:, [j]], theta_true[[j]], TIGHT_ERR_PCT) for j in np.flatnonzero(tight)))
    t_crit = float("nan")
    if determined.any():
        inside = np.abs(hist[:, determined] - theta_true[determined]) <= CRB_SIGMAS * crb_std[determined]
        t_crit = _first_time_staying(t, inside.mean(axis=1) >= RUN_FRACTION)
    n = det["n_determined"]
    n_in = int(np.sum(np.abs(th - theta_true)[determined] <= CRB_SIGMAS * crb_std[determined]))  # determined_within_crb's count
    return {
        "n_determined": n, "n_within_3crb": n_in, "frac_3crb": det["within_3crb"],
        "n_tight": int(tight.sum()), "tight_ok": bool(np.all(err_pct[tight] <= TIGHT_ERR_PCT)),
        "n_within_1std": cal["n_within"][0], "n_within_2std": cal["n_within"][1], "n_within_3std": cal["n_within"][2],
        "std_over_crb": cal["std_over_crb_median"], "n_directions": dirs["n_directions"], "n_dir_within_3": dirs["n_within"],
        "frac_dir_3": dirs["within"], "t_conv_tight_s": t_tight, "t_conv_3crb_s": t_crit,
        "median_err_det_pct": float(np.median(err_pct[determined])) if n else float("nan"),
        "crb_median_pct": det["crb_median_pct"], "theta_hat": th.copy(), "theta_std": sd.copy(), "crb_std": crb_std.copy(),
    }  # fmt: skip


def fly_run(
    reference: str,
    noise_cov: float,
    seed: int,
    *,
    seconds: float = SECONDS,
    score_times: Sequence[float] = SCORE_TIMES,
    identify: str = "recursive",
    work_per_step: int | None = None,
    load_min_determined: int = 0,
    guard_threshold: float | None = None,
    timing_repeats: int = 1,
    host_probe: bool = False,
) -> list[dict[str, Any]]:
    """Fly one run of the grid and score it at each of ``score_times``.

    Parameters
    ----------
    reference : str
        The env's reference (its parameters from :func:`reference_kwargs`).
    noise_cov : float
        R = ``noise_cov`` I.
    seed : int
        Seed of the reset (noise, initial state, excitation, the random reference's levels).
    seconds : float
        Flight length, s.
    score_times : sequence of float
        Scoring times, s, in ``(0, seconds]``.
    identify : {"recursive", "global"}
        ``CLOEWrapper``'s ``identify`` (the recursive law alone, or with the online output-error
        fit of :class:`estimators.refinement.OnlineRefinement`).
    work_per_step : int, optional
        That fit's work units per env step (default: ``OnlineRefinement``'s).
    load_min_determined : int
        With ``identify="global"``: the fit is loaded into the recursive law only once it
        determines this many parameters (``OnlineRefinement``'s ``load_min_determined``).
    guard_threshold : float, optional
        With ``identify="global"``: the threshold of the guard that rolls a loaded fit back
        (:class:`estimators.fit_guard.FitGuard`; default the package's, ``math.inf`` off).
    timing_repeats : int
        Fly the run this many times in all and keep, per step, the least CPU time of the
        flights (``step_cost_*`` columns): a seeded flight does the same work every time (the
        repeats must give the same ``theta_hat``, or this raises), so the least time is the step's
        own cost and the rest is the machine's (the thread's CPU clock also counts interrupts and
        a shared host's slowdowns). 1: the single flight's CPU time.
    host_probe : bool
        After the flight, fly a constant-work flight in this worker (``probe_*`` columns;
        :func:`benchmarks.host_noise.constant_work_flight`): as many steps, each a fixed compiled
        chain of the flight's median step's CPU time, on the same clock. Its steps over their work
        are the machine's alone: the control for the flight's steps over 1 ms. NaN when off.

    Returns
    -------
    list of dict
        One row (the keys of :data:`FIELDS`) per scoring time; a time after the flight was lost
        has ``scored=False`` and NaN scores.

    Raises
    ------
    ValueError
        If a scoring time is outside ``(0, seconds]``, or ``timing_repeats`` is below 1.
    RuntimeError
        If a repeat of the flight ends with another ``theta_hat`` (the flight is not deterministic).
    """
    if timing_repeats < 1:
        raise ValueError(f"`timing_repeats` must be >= 1, got {timing_repeats!r}")
    steps = [int(round(t / DT)) for t in score_times]
    n_total = int(round(seconds / DT))
    if any(not 1 <= k <= n_total for k in steps):
        raise ValueError(f"`score_times` must be in (0, {seconds}] s, got {list(score_times)}")
    ref_kw = reference_kwargs(reference, seed)
    holder: dict[str, _StepTimer] = {}

    def make(env: gym.Env) -> gym.Env:
        options = {"work_per_step": work_per_step} if work_per_step is not None else {}
        if load_min_determined:
            options["load_min_determined"] = load_min_determined
        if guard_threshold is not None:
            options["guard_threshold"] = guard_threshold
        kwargs = {"identify_kwargs": options} if options else {}
        cloe = CLOEWrapper(env, case="E", identify=identify, **kwargs)
        holder["timer"] = _StepTimer(cloe, cloe, steps)
        return holder["timer"]

    env_kwargs = {"noise_cov": noise_cov, "reference": reference, "reference_kwargs": ref_kw or None}
    ep = run_episode(make, env_kwargs=env_kwargs, seed=seed, seconds=seconds)
    timer = holder["timer"]
    durations_us = np.asarray(timer.durations_ns, dtype=np.float64) / 1e3
    cpu_us = np.asarray(timer.cpu_ns, dtype=np.float64) / 1e3
    cost_us = cpu_us.copy()
    for _ in range(timing_repeats - 1):
        again = run_episode(make, env_kwargs=env_kwargs, seed=seed, seconds=seconds)
        if again.n_steps != ep.n_steps or not np.array_equal(again.theta_hat, ep.theta_hat, equal_nan=True):
            raise RuntimeError(f"a repeat of the flight ({reference}, R={noise_cov:g}, seed {seed}) gave another theta_hat: not deterministic")
        cost_us = np.minimum(cost_us, np.asarray(holder["timer"].cpu_ns, dtype=np.float64) / 1e3)
    final_guard = int(timer.cloe.estimator.n_guard[0])
    probe_work, probe_us = math.nan, None
    if host_probe and cpu_us.size:
        probe_work = float(np.median(cpu_us))
        probe_us = constant_work_flight(calibrate(probe_work), cpu_us.size)
    rows = []
    for t_s, k in zip(score_times, steps):
        row: dict[str, Any] = {
            "reference": reference, "noise_cov": float(noise_cov), "seed": int(seed), "seconds": float(seconds),
            "t_s": float(t_s), "reference_kwargs": ";".join(f"{a}={b}" for a, b in ref_kw.items()),
            "n_steps": ep.n_steps, "lost": ep.terminated, "reason": ep.reason, "scored": k <= ep.n_steps,
            "flight_wall_s": ep.seconds_wall, "identify": identify,
        }  # fmt: skip
        refinement = timer.cloe.refinement
        row["work_per_step"] = refinement.work_per_step if refinement is not None else 0
        row["load_min_determined"] = refinement.load_min_determined if refinement is not None else 0
        guard = timer.cloe.fit_guard
        row["guard_threshold"] = guard.threshold if guard is not None else math.inf
        row["guard_rollbacks"] = sum(t <= t_s for t in guard.rollbacks) if guard is not None else 0
        row["refine_cycles"] = refinement.n_cycles if refinement is not None else 0
        row["refine_replaced"] = refinement.n_replaced if refinement is not None else 0
        used = durations_us[: min(k, durations_us.size)]
        row.update(step_median_us=float(np.median(used)), step_p999_us=float(np.percentile(used, 99.9)), step_max_us=float(used.max()))
        used = cpu_us[: min(k, cpu_us.size)]
        row.update(step_cpu_p999_us=float(np.percentile(used, 99.9)), step_cpu_max_us=float(used.max()))
        used = cost_us[: min(k, cost_us.size)]
        row.update(timing_repeats=int(timing_repeats), step_cost_p999_us=float(np.percentile(used, 99.9)), step_cost_max_us=float(used.max()))
        if probe_us is None:
            row.update(probe_work_us=math.nan, probe_cpu_p999_us=math.nan, probe_cpu_max_us=math.nan)
        else:
            used = probe_us[: min(k, probe_us.size)]
            row.update(probe_work_us=probe_work, probe_cpu_p999_us=float(np.percentile(used, 99.9)), probe_cpu_max_us=float(used.max()))
        t0 = time.perf_counter()
        if row["scored"]:
            row.update(score_at(ep, k, crb_up_to(ep, k, noise_cov=noise_cov)))
            row["n_guard"] = timer.guard_at.get(k, final_guard)
        else:
            row.update({f: _BLANK[kind]() for f, kind in FIELDS.items() if f not in row})
            row["n_guard"] = final_guard
        row["crb_wall_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


# ---- the CSV ---------------------------------------------------------------------------------------
def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """Read a grid CSV back, dropping any row that is not complete (e.g. a run killed mid-write).

    A column that the CSV's header lacks (a CSV written before the column existed) reads as its
    blank value (``identify`` as ``"recursive"``).

    Parameters
    ----------
    path : str or Path
        The CSV (missing: no rows).

    Returns
    -------
    list of dict
        Rows with the types of :data:`FIELDS`.
    """
    absent = {f: _BLANK[kind]() for f, kind in FIELDS.items()}
    # written before the columns existed: no guard, and each run flown once
    absent.update(identify="recursive", guard_threshold=math.inf, timing_repeats=1)
    return [row for row in read_csv(path, FIELDS, absent=absent) if row["theta_hat"].shape == THETA_TRUE.shape]


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    write_csv(path, rows, FIELDS)


def _run_key(row: dict[str, Any]) -> tuple:
    # the estimator's configuration too: a folder resumed with another one re-flies, never mixes
    return (row["reference"], float(row["noise_cov"]), int(row["seed"]), float(row["seconds"]), row["identify"], int(row["work_per_step"]),
            int(row["load_min_determined"]), float(row["guard_threshold"]))  # fmt: skip


def _effective_work(identify: str, work_per_step: int | None) -> int:
    """The online fit's work units per step a run flies with (0: no online fit)."""
    if identify != "global":
        return 0
    return WORK_PER_STEP if work_per_step is None else int(work_per_step)


def _effective_guard(identify: str, guard_threshold: float | None) -> float:
    """The guard threshold a run flies with (``math.inf``: no guard)."""
    if identify != "global":
        return math.inf
    return GUARD_THRESHOLD if guard_threshold is None else float(guard_threshold)


def _finished(rows: list[dict[str, Any]], score_times: Sequence[float]) -> set[tuple]:
    times: dict[tuple, set[float]] = {}
    for r in rows:
        times.setdefault(_run_key(r), set()).add(float(r["t_s"]))
    return {key for key, ts in times.items() if set(map(float, score_times)) <= ts}


def _warm_up(identify: str = "recursive") -> None:
    """Load the compiled kernels (a 1 s flight, its CRB, with ``identify="global"`` a small online
    fit) so that no timed step pays for it."""
    fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,))
    if identify != "global":
        return
    refinement = OnlineRefinement(dt=DT, noise_cov=0.1 * np.eye(4), first_s=0.1, period_s=0.1)
    z, u = np.zeros((30, 4)), np.zeros((29, 2))
    for k in range(2, 31):
        refinement.step(z[:k], u[: k - 1], THETA_TRUE)


def _job(args: tuple) -> list[dict[str, Any]]:
    reference, noise_cov, seed, seconds, score_times, identify, work_per_step, load_min_determined, guard_threshold, timing_repeats, host_probe = args
    return fly_run(reference, noise_cov, seed, seconds=seconds, score_times=score_times, identify=identify, work_per_step=work_per_step,
                   load_min_determined=load_min_determined, guard_threshold=guard_threshold, timing_repeats=timing_repeats,
                   host_probe=host_probe)  # fmt: skip


def run_grid(
    out_dir: str | Path,
    *,
    references: Sequence[str] = REFERENCES,
    noise_levels: Sequence[float] = NOISE_LEVELS,
    seeds: Sequence[int] = tuple(range(N_SEEDS)),
    seconds: float = SECONDS,
    score_times: Sequence[float] = SCORE_TIMES,
    workers: int = 1,
    identify: str = "recursive",
    work_per_step: int | None = None,
    load_min_determined: int = 0,
    guard_threshold: float | None = None,
    timing_repeats: int = 1,
    host_probe: bool = False,
    command: str = "",
    log: Any = print,
) -> list[dict[str, Any]]:
    """Fly the runs of the grid not yet in ``out_dir/grid.csv``, writing rows and report as they arrive.

    Runs go seed by seed (every cell gets its first seed before any gets its second), so that a
    partial grid covers every cell. The CSV is rewritten atomically after each run (complete
    runs only), and ``out_dir/report.md`` with it (:func:`format_report`).

    Parameters
    ----------
    out_dir : str or Path
        Folder of ``grid.csv`` and ``report.md`` (created).
    references : sequence of str
        Reference names.
    noise_levels : sequence of float
        Scalar ``noise_cov`` values.
    seeds : sequence of int
        Seeds.
    seconds : float
        Flight length, s.
    score_times : sequence of float
        Scoring times, s.
    workers : int
        Processes flying runs (1: this one).
    identify : {"recursive", "global"}
        The estimator's ``identify`` (:func:`fly_run`).
    work_per_step : int, optional
        With ``identify="global"``, the online fit's work units per step (:func:`fly_run`).
    load_min_determined : int
        With ``identify="global"``, the fit's loading gate (:func:`fly_run`).
    guard_threshold : float, optional
        With ``identify="global"``, the guard's threshold (:func:`fly_run`).
    timing_repeats : int
        Flights per run for the step's own cost (:func:`fly_run`); not part of a run's identity
        (the estimates are the same), so rows resumed with another count keep theirs.
    host_probe : bool
        After each flight, a constant-work flight at its median step in the same worker
        (:func:`fly_run`); not part of a run's identity either.
    command : str
        The command line, for the report.
    log : callable
        Called with one line per finished run.

    Returns
    -------
    list of dict
        Every row of the CSV (the earlier runs' too).

    Raises
    ------
    ValueError
        If ``workers`` or ``timing_repeats`` is below 1.
    """
    if workers < 1:
        raise ValueError(f"`workers` must be >= 1, got {workers!r}")
    if timing_repeats < 1:
        raise ValueError(f"`timing_repeats` must be >= 1, got {timing_repeats!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, report_path = out / "grid.csv", out / "report.md"
    work = _effective_work(identify, work_per_step)  # as the rows record it
    config = {"references": tuple(references), "noise_levels": tuple(float(r) for r in noise_levels), "seeds": tuple(seeds),
              "seconds": float(seconds), "score_times": tuple(float(t) for t in score_times), "workers": workers,
              "identify": identify, "work_per_step": work, "load_min_determined": int(load_min_determined),
              "guard_threshold": _effective_guard(identify, guard_threshold), "timing_repeats": int(timing_repeats), "host_probe": bool(host_probe), "command": command, "started": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}  # fmt: skip
    code, diff = _code_state()
    if diff:  # the uncommitted changes the runs of this start fly with (the CSV's `code` column names them)
        (out / f"code-{code}.diff").write_bytes(diff)
    rows = read_rows(csv_path)
    done = _finished(rows, score_times)
    rows = [r for r in rows if _run_key(r) in done]  # drop the rows of a run that did not finish
    jobs = [(ref, float(r), int(s), float(seconds), tuple(score_times), identify, work_per_step, int(load_min_determined), guard_threshold,
             int(timing_repeats), bool(host_probe)) for s in seeds for ref in references for r in noise_levels]  # fmt: skip
    guard = _effective_guard(identify, guard_threshold)
    todo = [j for j in jobs if (*j[:4], identify, work, int(load_min_determined), guard) not in done]
    log(f"{len(jobs) - len(todo)} of {len(jobs)} runs already in {csv_path}; flying {len(todo)} with {workers} worker(s)")
    _write_csv(csv_path, rows)
    write_text(report_path, format_report(rows, config))

    def arrived(new: list[dict[str, Any]], i: int) -> None:
        rows.extend({**r, "code": code} for r in new)
        _write_csv(csv_path, rows)
        write_text(report_path, format_report(rows, config))
        last = new[-1]
        log(f"[{i}/{len(todo)}] {last['reference']:7s} R={last['noise_cov']:<5g} seed={last['seed']:<2d} "
            f"det={last['n_determined']:2d} in3CRB={last['frac_3crb']:.2f} cal3={_ratio(last['n_within_3std'], last['n_determined']):.2f} "
            f"lost={last['lost']} step max={last['step_max_us']:.0f}us cost max={last['step_cost_max_us']:.0f}us wall={last['flight_wall_s']:.1f}s")  # fmt: skip

    if not todo:
        return rows
    if workers == 1:
        _warm_up(identify)
        for i, job in enumerate(todo, 1):
            arrived(_job(job), i)
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_warm_up, initargs=(identify,)) as pool:
            futures = [pool.submit(_job, job) for job in todo]
            for i, fut in enumerate(as_completed(futures), 1):
                arrived(fut.result(), i)
    return rows


# ---- summaries and the report ----------------------------------------------------------------------
def _ratio(a: float, b: float) -> float:
    return float(a) / float(b) if b else float("nan")


def _med(values: Iterable[float]) -> float:
    v = [float(x) for x in values if np.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def _f(v: float, spec: str) -> str:
    return "-" if not np.isfinite(v) else format(v, spec)


def _determined_ratios(rows: list[dict[str, Any]]) -> np.ndarray:
    """``theta_std / CRB`` of every determined parameter of the scored rows, pooled."""
    out = [r["theta_std"][m] / r["crb_std"][m] for r in rows if r["scored"]
           for m in [100.0 * r["crb_std"] / np.abs(THETA_TRUE) < DETERMINED_CRB_PCT]]  # fmt: skip
    return np.concatenate(out) if out else np.empty(0)


def _lost_by(r: dict[str, Any]) -> bool:
    """The flight was terminated at or before the row's scoring time."""
    return bool(r["lost"] and r["n_steps"] <= int(round(r["t_s"] / DT)))


def _passes(r: dict[str, Any]) -> bool:
    return bool(r["scored"] and not _lost_by(r) and np.isfinite(r["frac_3crb"]) and r["frac_3crb"] >= RUN_FRACTION)


def cell_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Summary of the rows of one cell (or any set of rows) at one scoring time.

    A run lost (terminated) by the scoring time counts as a run that does not pass; one lost later
    is scored on its estimate at that time.

    Parameters
    ----------
    rows : list of dict
        Rows of :data:`FIELDS`, one scoring time.

    Returns
    -------
    dict
        ``runs``, ``n_pass`` and ``pass_fraction`` (runs with >= 90 % of their determined parameters
        within 3 CRB-sigma), ``median_frac``, ``median_n_det``, ``n_tight_ok``, ``calibration``
        (pooled fractions within 1, 2, 3 ``theta_std``), ``std_over_crb`` (median over the pooled
        determined parameters), ``median_n_dir`` and ``dir_within`` (pooled fraction of the
        identifiable directions within 3 sigma), ``t_conv_tight`` and ``t_crit`` (medians, s) with
        ``never_tight`` and ``never_crit`` (runs that never converge; for the former among the
        ``with_tight`` runs that have a parameter with a CRB under 2 %), ``lost``, ``guard``, ``rollbacks`` (loaded fits rolled back),
        ``median_crb_pct``; ``lost`` counts the flights terminated by the scoring time.
    """
    scored = [r for r in rows if r["scored"]]
    n_det = sum(r["n_determined"] for r in scored)
    n = len(rows)
    n_pass = sum(_passes(r) for r in rows)
    return {
        "runs": n, "n_pass": n_pass, "pass_fraction": _ratio(n_pass, n),
        "median_frac": _med(r["frac_3crb"] for r in scored), "median_n_det": _med(r["n_determined"] for r in scored),
        "n_tight_ok": sum(bool(r["scored"] and r["tight_ok"] and not _lost_by(r)) for r in rows),
        "calibration": tuple(_ratio(sum(r[f"n_within_{k}std"] for r in scored), n_det) for k in (1, 2, 3)),
        "std_over_crb": _med(_determined_ratios(rows)), "median_n_dir": _med(r["n_directions"] for r in scored),
        "dir_within": _ratio(sum(r["n_dir_within_3"] for r in scored), sum(r["n_directions"] for r in scored)),
        "t_conv_tight": _med(r["t_conv_tight_s"] for r in scored),
        "never_tight": sum(r["n_tight"] > 0 and not np.isfinite(r["t_conv_tight_s"]) for r in scored),
        "with_tight": sum(r["n_tight"] > 0 for r in scored),
        "t_crit": _med(r["t_conv_3crb_s"] for r in scored), "never_crit": sum(not np.isfinite(r["t_conv_3crb_s"]) for r in scored),
        "lost": sum(_lost_by(r) for r in rows), "guard": sum(int(r["n_guard"]) for r in rows),
        "rollbacks": sum(int(r.get("guard_rollbacks", 0)) for r in rows),
        "median_crb_pct": _med(r["crb_median_pct"] for r in scored),
    }  # fmt: skip


def _cell_table(rows: list[dict[str, Any]], t_s: float, references: Sequence[str], noise_levels: Sequence[float]) -> str:
    head = ["reference", "R", "runs", ">= 90 % det. in 3 CRB-sigma (runs)", "median fraction", "median n det.",
            "CRB < 2 % within 6 %: runs ok (runs with one)", "calibration 1/2/3 std (pooled)", "median std/CRB",
            "directions < 30 %: median n; in 3 sigma (pooled)", "t conv. tight, s (never)", "t to criterion, s (never)", "lost", "guard", "fits rolled back"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for ref in references:
        for R in noise_levels:
            cell = [r for r in rows if r["reference"] == ref and r["noise_cov"] == R and r["t_s"] == t_s]
            if not cell:
                lines.append(f"| {ref} | {R:g} | 0 |" + " |" * (len(head) - 3))
                continue
            s = cell_summary(cell)
            cal = "/".join(_f(c, ".2f") for c in s["calibration"])
            lines.append(
                f"| {ref} | {R:g} | {s['runs']} | {s['n_pass']}/{s['runs']} | {_f(s['median_frac'], '.2f')} | "
                f"{_f(s['median_n_det'], '.0f')} | {s['n_tight_ok']}/{s['runs']} ({s['with_tight']}) | {cal} | {_f(s['std_over_crb'], '.2f')} | "
                f"{_f(s['median_n_dir'], '.0f')}; {_f(s['dir_within'], '.2f')} | {_f(s['t_conv_tight'], '.1f')} ({s['never_tight']}) | "
                f"{_f(s['t_crit'], '.1f')} ({s['never_crit']}) | {s['lost']} | {s['guard']} | {s['rollbacks']} |"
            )  # fmt: skip
    return "\n".join(lines)


def grid_verdicts(rows: list[dict[str, Any]], *, t_s: float, n_planned: int) -> list[str]:
    """The goal of issue #11 at one scoring time, each criterion met or not met with its figure.

    Parameters
    ----------
    rows : list of dict
        Every row of the grid.
    t_s : float
        The scoring time (the issue's: the flight's end, 100 s).
    n_planned : int
        Number of runs the grid has (a partial grid is said to be partial).

    Returns
    -------
    list of str
        Markdown bullet lines.
    """
    at = [r for r in rows if r["t_s"] == t_s]
    if not at:
        return ["- no finished run yet"]
    s = cell_summary(at)
    mark = lambda ok: "**met**" if ok else "**not met**"  # noqa: E731
    cells: dict[tuple, list] = {}
    for r in at:
        cells.setdefault((r["reference"], r["noise_cov"]), []).append(r)
    fractions = {c: cell_summary(v)["pass_fraction"] for c, v in cells.items()}
    worst = sorted(fractions.items(), key=lambda kv: kv[1])
    under = [f"{ref} R={R:g} ({f:.2f})" for (ref, R), f in worst if f < CELL_PASS]
    cal = s["calibration"]
    cal_ok = [lo <= c <= hi for c, (lo, hi) in zip(cal, CALIBRATION_BANDS)]
    steps_max = max(r["step_max_us"] for r in at)
    p999 = [r["step_p999_us"] for r in at]
    over = sum(r["step_max_us"] > STEP_LIMIT_US for r in at)
    cpu_max = max(r["step_cpu_max_us"] for r in at)
    cpu_p999 = [r["step_cpu_p999_us"] for r in at]
    cpu_over = sum(r["step_cpu_max_us"] > STEP_LIMIT_US for r in at)
    out = [
        f"- runs scored: {len(at)} of the grid's {n_planned}" + ("" if len(at) == n_planned else " (**partial grid**: verdicts on the runs done)"),
        f"- >= 90 % of the determined parameters within 3 CRB-sigma in >= 90 % of all runs: {mark(s['pass_fraction'] >= GRID_PASS)} "
        f"({s['n_pass']}/{s['runs']} = {s['pass_fraction']:.2f} of the runs; median fraction {_f(s['median_frac'], '.2f')})",
        f"- ... and in >= 70 % of the runs of every cell: {mark(not under)} (lowest cell {worst[0][0][0]} R={worst[0][0][1]:g}: "
        f"{worst[0][1]:.2f}; {len(under)}/{len(cells)} cells under 0.7" + (f": {', '.join(under)}" if under else "") + ")",
        f"- every parameter whose CRB is under 2 % within 6 %: {mark(s['n_tight_ok'] == s['runs'])} ({s['n_tight_ok']}/{s['runs']} runs; "
        f"{s['with_tight']} runs have such a parameter, a lost flight fails)",
        f"- calibration, pooled fraction of the determined parameters within 1 / 2 / 3 theta_std in [0.60, 0.76] / [0.90, 0.98] / >= 0.97: "
        f"{mark(all(cal_ok))} ({' / '.join(_f(c, '.3f') + ('' if ok else ' (out)') for c, ok in zip(cal, cal_ok))}; "
        f"{sum(r['n_determined'] for r in at if r['scored'])} parameter estimates)",
        f"- median theta_std <= 1.5x the CRB (pooled over the determined parameters): {mark(s['std_over_crb'] <= STD_OVER_CRB_MAX)} "
        f"(median {_f(s['std_over_crb'], '.2f')}; per-run medians: median {_f(_med(r['std_over_crb'] for r in at), '.2f')})",
        f"- identifiable directions (relative CRB < 30 %): median {_f(s['median_n_dir'], '.0f')} per run; pooled fraction with the "
        f"projected error within 3 sigma {_f(s['dir_within'], '.2f')} (reported; the issue sets no target)",
        f"- no lost flight: {mark(s['lost'] == 0)} ({s['lost']}/{s['runs']} flights terminated; guard activations {s['guard']}; loaded fits rolled back {s['rollbacks']})",
        f"- no env step over 1 ms, wall time: {mark(over == 0)} (max {steps_max:.0f} us over all flights; {over}/{len(at)} flights with a step "
        f"over 1 ms; per-flight 99.9th percentile median {_med(p999):.0f} us, max {max(p999):.0f} us; median step "
        f"{_med(r['step_median_us'] for r in at):.0f} us); in the thread's CPU time (without the time the process "
        f"was descheduled): {mark(cpu_over == 0)} (max {cpu_max:.0f} us, {cpu_over}/{len(at)} flights with a step over 1 ms, 99.9th percentile median "
        f"{_med(cpu_p999):.0f} us, max {max(cpu_p999):.0f} us)",
        _step_cost_verdict(at, mark),
        _host_probe_line(at),
        f"- time to converge, per cell in the table: median {_f(s['t_conv_tight'], '.1f')} s for the tight parameters "
        f"(never in {s['never_tight']} of the {s['with_tight']} runs that have one), {_f(s['t_crit'], '.1f')} s to the criterion "
        f"(never in {s['never_crit']} of {len([r for r in at if r['scored']])})",
        "- not measured here: `refine()` rejections and basins (online runs, `refine=\"never\"`), the seed's Table II item",
    ]  # fmt: skip
    return out


def _step_cost_verdict(at: list[dict[str, Any]], mark: Callable[[bool], str]) -> str:
    """The 1 ms line on the step's own cost: per step the least CPU time over the repeats of a flight."""
    timed = [r for r in at if r.get("timing_repeats", 1) >= 2]
    if not timed:
        return "- no env step over 1 ms, the step's own cost (least CPU time over repeats of the same flight): not measured (`--timing-repeats K`)"
    over = sum(r["step_cost_max_us"] > STEP_LIMIT_US for r in timed)
    repeats = sorted({r["timing_repeats"] for r in timed})
    return (f"- no env step over 1 ms, the step's own cost (per step the least CPU time of {'/'.join(map(str, repeats))} flights of the same "
            f"seed, which do the same work): {mark(over == 0)} ({over}/{len(timed)} flights with a step over 1 ms; slowest step "
            f"{max(r['step_cost_max_us'] for r in timed):.0f} us, median over flights of the slowest {_med(r['step_cost_max_us'] for r in timed):.0f} us, "
            f"99.9th percentile median {_med(r['step_cost_p999_us'] for r in timed):.0f} us"
            + ("" if len(timed) == len(at) else f"; left out: {len(at) - len(timed)} of {len(at)} flights, timed once") + ")")  # fmt: skip


def _host_probe_line(at: list[dict[str, Any]]) -> str:
    """The control of the 1 ms line: constant-work flights at each flight's median step (``--host-probe``)."""
    probed = [r for r in at if np.isfinite(r.get("probe_cpu_max_us", math.nan))]
    if not probed:
        return "- the machine's share of the clock (constant-work flights at each flight's median step): not measured (`--host-probe`)"
    over = sum(r["probe_cpu_max_us"] > STEP_LIMIT_US for r in probed)
    flights_over = sum(r["step_cpu_max_us"] > STEP_LIMIT_US for r in probed)
    return (f"- the machine's share of the clock: a constant-work flight after each flight, in the same worker, every step a fixed compiled "
            f"chain of that flight's median step (median {_med(r['probe_work_us'] for r in probed):.0f} us): {over}/{len(probed)} of them "
            f"with a step over 1 ms of CPU (slowest {max(r['probe_cpu_max_us'] for r in probed):.0f} us, 99.9th percentile median "
            f"{_med(r['probe_cpu_p999_us'] for r in probed):.0f} us), against {flights_over}/{len(probed)} of the flights themselves"
            + ("" if len(probed) == len(at) else f"; left out: {len(at) - len(probed)} of {len(at)} flights, not probed"))  # fmt: skip


def _code_state() -> tuple[str, bytes]:
    """``HEAD[+sha1 of the uncommitted diff of the packages]`` and that diff: the code measured, exactly."""
    try:
        run = lambda *cmd: subprocess.run(["git", *cmd], capture_output=True, timeout=10).stdout  # noqa: E731
        head = run("rev-parse", "--short", "HEAD").decode().strip()
        diff = run("diff", "HEAD", "--", *_PACKAGES)
        for path in sorted(run("ls-files", "--others", "--exclude-standard", "--", *_PACKAGES).decode().split()):
            diff += f"\n=== untracked file {path}\n".encode() + Path(path).read_bytes()
    except (OSError, subprocess.SubprocessError):
        return "unknown", b""
    return (f"{head}+{hashlib.sha1(diff).hexdigest()[:12]}" if diff else head) or "unknown", diff


_PACKAGES: Final = ("f16_env", "estimators", "agents", "benchmarks")


def format_report(rows: list[dict[str, Any]], config: dict[str, Any]) -> str:
    """The markdown report: configuration, a table per scoring time (one line per cell), the verdicts.

    Parameters
    ----------
    rows : list of dict
        Rows of :data:`FIELDS` (those of other configurations are left out).
    config : dict
        ``references``, ``noise_levels``, ``seeds``, ``seconds``, ``score_times``, ``workers``,
        ``command``, ``started`` (as :func:`run_grid` builds it).

    Returns
    -------
    str
        The report.
    """
    times, refs, levels = config["score_times"], config["references"], config["noise_levels"]
    identify = config.get("identify", "recursive")
    work = _effective_work(identify, config.get("work_per_step"))
    mine = [r for r in rows if r["seconds"] == config["seconds"] and r["t_s"] in times and r["reference"] in refs
            and r["identify"] == identify and r["work_per_step"] == work and r["load_min_determined"] == config.get("load_min_determined", 0)
            and r["guard_threshold"] == config.get("guard_threshold", _effective_guard(identify, None))
            and r["noise_cov"] in levels and r["seed"] in config["seeds"]]  # fmt: skip
    n_planned = len(refs) * len(levels) * len(config["seeds"])
    done = len({_run_key(r) for r in mine})
    lines = [
        "# Online identification grid (issue #11)", "",
        f"Command: `{config['command'] or 'python -m benchmarks.bench_identification --grid'}` ({config['workers']} worker(s)); "
        f"started {config['started']}, report written {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}.",
        f"Machine: {machine_line(load=True)}. Code (git HEAD+sha1 of the uncommitted diff, the CSV's `code` column): "
        f"{', '.join(sorted({r['code'] for r in mine})) or _code_state()[0]}.", "",
        f"Grid: references {', '.join(refs)} x R = {', '.join(f'{r:g}' for r in levels)} (scalar `noise_cov`) x seeds "
        f"{min(config['seeds'])}..{max(config['seeds'])}; {config['seconds']:g} s at 100 Hz; `CLOEWrapper(case='E', "
        f"identify={identify!r})` (online fit's work units per step: {work or 'none'}), default law, `refine='never'`, Theta_hat_0 = 0, the seed's LQR on `info['x_hat']`. Sine: frequency and amplitude drawn per seed "
        f"in {SINE_FREQUENCY_HZ[0]}-{SINE_FREQUENCY_HZ[1]} Hz and {SINE_AMPLITUDE_RAD[0]}-{SINE_AMPLITUDE_RAD[1]} rad "
        "(`reference_kwargs` column of the CSV). Scored against the CRB of the data up to t (true states and applied inputs, "
        "initial state estimated); determined = CRB under 30 % of |Theta_i|.", "",
        f"Runs finished: {done}/{n_planned}.", "",
        "Columns: runs passing = >= 90 % of the determined parameters within 3 CRB-sigma (a lost flight does not pass); "
        "calibration = fractions of the determined parameters within 1/2/3 `theta_std`, pooled over the cell's runs (Gaussian "
        "0.68/0.95/0.997); median std/CRB over the cell's determined parameters; directions = eigenvectors of the relative "
        "Fisher information (initial state marginalised) with a relative CRB under 30 %, and the pooled fraction on which the "
        "projected relative error is within 3 sigma; t conv. tight = the latest time after which each parameter with a CRB "
        "under 2 % stays within 6 % (median over runs; never = runs with such a parameter where one does not); t to criterion = the time after which "
        ">= 90 % of the determined parameters stay within 3 CRB-sigma; lost = flights terminated by t; guard = the "
        "estimator's guard activations up to t, summed; fits rolled back = the loaded fits `FitGuard` rolled back by t, summed.",
    ]  # fmt: skip
    for t_s in times:
        lines += ["", f"## At t = {t_s:g} s", "", _cell_table(mine, t_s, refs, levels)]
    lines += ["", f"## Verdicts (issue #11's goal, at t = {times[-1]:g} s, online)", ""]
    lines += grid_verdicts(mine, t_s=times[-1], n_planned=n_planned)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Run the grid (or its ``--quick`` smoke version) and print where the results are.

    Parameters
    ----------
    argv : list of str, optional
        ``[--grid] [--quick] [--out DIR] [--workers N] [--seeds K] [--seconds S] [--references a,b]
        [--noise r1,r2] [--timing-repeats K] [--report-only]`` (default ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(prog="bench_identification --grid", description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--grid", action="store_true", help="(accepted: this is the grid benchmark)")
    ap.add_argument("--quick", action="store_true", help="smoke grid: square and sine x R = 0.1 x 1 seed x 5 s, scored at 2.5 and 5 s")
    ap.add_argument("--out", default=None, help="results folder (default results/identification_grid, or ..._quick)")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--seeds", type=int, default=None, help=f"seeds 0..K-1 (default {N_SEEDS})")
    ap.add_argument("--seconds", type=float, default=None, help=f"flight length, s (default {SECONDS:g}; scored at half and at the end)")
    ap.add_argument("--references", default=None, help=f"comma-separated subset of {','.join(REFERENCES)}")
    ap.add_argument("--noise", default=None, help="comma-separated noise_cov values (default 0.01,0.05,0.1,0.5)")
    ap.add_argument("--identify", choices=("recursive", "global"), default="recursive",
                    help="CLOEWrapper's identify: the recursive law alone (default) or with the online output-error fit")
    ap.add_argument("--load-min-determined", type=int, default=0,
                    help="with --identify global: load the online fit only once it determines this many parameters")
    ap.add_argument("--guard-threshold", type=float, default=None,
                    help="with --identify global: the threshold of the guard that rolls a loaded fit back (default 50; inf: off)")
    ap.add_argument("--work-per-step", type=int, default=None,
                    help="with --identify global: the online fit's work units per env step (default 600)")
    ap.add_argument("--timing-repeats", type=int, default=1,
                    help="fly each run K times and report, per step, the least CPU time (the step's own cost; default 1)")
    ap.add_argument("--host-probe", action="store_true",
                    help="after each flight, a constant-work flight at its median step in the same worker: the machine's share of the clock")
    ap.add_argument("--report-only", action="store_true", help="rewrite report.md from grid.csv without flying")
    args = ap.parse_args(argv)
    base = dict(QUICK) if args.quick else {"references": REFERENCES, "noise_levels": NOISE_LEVELS, "n_seeds": N_SEEDS,
                                            "seconds": SECONDS, "score_times": SCORE_TIMES}  # fmt: skip
    if args.references:
        base["references"] = tuple(args.references.split(","))
    if args.noise:
        base["noise_levels"] = tuple(float(v) for v in args.noise.split(","))
    if args.seeds is not None:
        base["n_seeds"] = args.seeds
    if args.seconds is not None:
        base["seconds"] = args.seconds
        base["score_times"] = (args.seconds / 2.0, args.seconds)
    bad = [r for r in base["references"] if r not in REFERENCES]
    if args.timing_repeats < 1:
        ap.error(f"--timing-repeats must be >= 1, got {args.timing_repeats}")
    if bad or base["n_seeds"] < 1 or not base["seconds"] > 0 or args.workers < 1 or not all(r > 0 for r in base["noise_levels"]):
        ap.error(f"--references must be in {list(REFERENCES)} (got {bad or 'ok'}), --seeds and --workers >= 1, --seconds and "
                 f"--noise > 0; got seeds={base['n_seeds']}, workers={args.workers}, seconds={base['seconds']}, noise={base['noise_levels']}")  # fmt: skip
    default_out = "results/identification_grid" + ("_global" if args.identify == "global" else "") + ("_quick" if args.quick else "")
    out = Path(args.out or default_out)
    command = "python -m benchmarks.bench_identification --grid " + " ".join(a for a in (argv if argv is not None else sys.argv[1:]) if a != "--grid")
    kwargs = dict(references=base["references"], noise_levels=base["noise_levels"], seeds=tuple(range(base["n_seeds"])),
                  seconds=base["seconds"], score_times=base["score_times"])  # fmt: skip
    if args.report_only:
        kwargs.update(identify=args.identify, work_per_step=args.work_per_step, load_min_determined=args.load_min_determined)
        kwargs["guard_threshold"] = _effective_guard(args.identify, args.guard_threshold)
        config = {**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in kwargs.items()}, "workers": args.workers,
                  "command": command.strip(), "started": "(report only)"}  # fmt: skip
        config["noise_levels"] = tuple(float(r) for r in config["noise_levels"])
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "report.md", format_report(read_rows(out / "grid.csv"), config))
    else:
        if args.work_per_step is not None and (args.identify != "global" or args.work_per_step < 1):
            ap.error(f"--work-per-step needs --identify global and a count >= 1, got {args.work_per_step}")
        if args.load_min_determined and args.identify != "global":
            ap.error(f"--load-min-determined needs --identify global, got {args.load_min_determined}")
        if args.guard_threshold is not None and (args.identify != "global" or not args.guard_threshold > 0):
            ap.error(f"--guard-threshold needs --identify global and a value > 0 (inf: off), got {args.guard_threshold}")
        run_grid(out, workers=args.workers, identify=args.identify, work_per_step=args.work_per_step,
                 load_min_determined=args.load_min_determined, guard_threshold=args.guard_threshold, timing_repeats=args.timing_repeats,
                 host_probe=args.host_probe, command=command.strip(),
                 log=lambda s: print(s, flush=True), **kwargs)  # fmt: skip
    print(f"results: {out / 'grid.csv'}, report: {out / 'report.md'}")


if __name__ == "__main__":
    main()
