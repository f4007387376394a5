"""Identification, case E, 100 s, measured through ``CLOEWrapper`` against the CRB of the same flight.

The "Identification, case E, 100 s" criterion of issue #3, flown the way a user runs it:
``CLOEWrapper(gym.make("F16Lateral-v0", noise_cov=0.1), case="E")`` (100 Hz, R = 0.1 I, the
env's square roll reference and random initial state, the wrapper's default 3 deg multi-sine
``tau`` added to the agent's clipped action, eq. 48), :class:`agents.lqr.LQRPolicy` acting on the
wrapper's ``x_hat``, ``Theta_hat_0 = 0``, one 100 s episode per seed
(:func:`benchmarks.harness.run_episode`).

For each seed the Cramer-Rao bound of the 22 parameters is computed on the recorded flight
itself (true states and applied inputs, R, initial state estimated too;
:func:`estimators.crb.cramer_rao_bound`, as ``benchmarks.bench_cloe.fly`` does) and the estimate
at the episode's last step (``info["theta_hat"]``, ``info["theta_std"]``) is scored against it:

- ``in3CRB``: fraction of the parameters with ``|theta_hat_i - Theta_i| <= 3 CRB_i``;
- ``tight ok``: every parameter whose CRB is under 2 % of ``|Theta_i|`` is within 6 % of it;
- ``in3std``: fraction with ``|theta_hat_i - Theta_i| <= 3 theta_std_i``;
- ``std/CRB``: median over the parameters of ``theta_std_i / CRB_i``;
- the attenuation ``RMSE(x_hat - x) / RMSE(z - x)`` over the second half
  (:func:`benchmarks.harness.attenuation_of`), the estimator's guard count and the termination.

Configurations (:data:`CONFIGURATIONS`): (a) ``CLOEWrapper(case="E")`` (online rpem law,
``refine="never"``); (b) ``CLOEWrapper(case="E", refine="episode_end")`` (the batch output-error
refinement at the episode's end; the final ``info`` carries it). The recursive flight of (b) is
the same as (a)'s; only the last step's estimate differs, and only when the refined fit passes
the wrapper's chi-square check (``chi2 z``: ``(cost - dof) / sqrt(2 dof)``, ``dof = 4 n - 26``).

For (b) a diagnostic that only a simulation allows: the same fit (same data, prior and
Levenberg-Marquardt) started at the true parameters. ``gap`` is the refinement's cost minus that
fit's: about 0 (or negative) when the refinement reached the truth's basin, so that a miss of the
criterion is statistical, and > 0 when it stopped in another local minimum of the output-error
cost (a search failure: ``exp(gap / 2)`` is the likelihood ratio).

Usage::

    python -m benchmarks.bench_identification [--seeds 20] [--seconds 100] [--noise 0.1] [--quick]
    python -m benchmarks.bench_identification --grid [--quick] [--out DIR] [--workers N] [--seeds K]

``--grid`` runs issue #11's grid instead (:mod:`benchmarks.identification_grid`).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Final, Sequence

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from benchmarks.harness import Episode, attenuation_of, run_episode, time_to_converge
from estimators import CLOEWrapper
from estimators.cloe import REFINE_PRIOR_STD
from estimators.crb import CRBResult, cramer_rao_bound
from estimators.laws import refine_output_error
from f16_env.model import THETA_TRUE

__all__ = [
    "CONFIGURATIONS",
    "flight_data",
    "crb_of_episode",
    "score_estimate",
    "measure",
    "run_configuration",
    "format_table",
    "verdict_lines",
    "main",
]

NOISE_COV: Final = 0.1  # R = 0.1 I (rad^2, (rad/s)^2)
CRB_SIGMAS: Final = 3.0  # "within 3 CRB-sigma"
STD_SIGMAS: Final = 3.0  # "within 3 theta_std"
TIGHT_CRB_PCT: Final = 2.0  # a parameter is "tight" when its CRB is under 2 % of |Theta_i|
TIGHT_ERR_PCT: Final = 6.0  # ... and must then be within 6 %
TARGET_FRACTION: Final = 0.9  # at least 90 % of the parameters
STD_OVER_CRB_MAX: Final = 3.0  # theta_std no wider than 3x the CRB (median)
ATTENUATION_TARGET: Final = 0.08  # the denoising criterion, reported alongside
CONFIGURATIONS: Final = {
    "a": ("CLOEWrapper(case='E'): online rpem, refine='never' (default)", {}),
    "b": ("CLOEWrapper(case='E', refine='episode_end')", {"refine": "episode_end"}),
}


class _LastInfo(gym.Wrapper):
    """Keep the last ``step`` info (``refine_cost`` is only in the final one)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.last_info: dict = {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        out = self.env.step(action)
        self.last_info = out[4]
        return out


def flight_data(ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    """The states and inputs of a recorded flight in the CRB's convention.

    Parameters
    ----------
    ep : Episode
        A flight of :func:`benchmarks.harness.run_episode` with ``T >= 1`` steps.

    Returns
    -------
    states : ndarray of shape (T, 4)
        ``x_0 .. x_{T-1}`` (rad, rad/s), the true states.
    inputs : ndarray of shape (T, 2)
        ``u_k`` held over ``[t_k, t_{k+1}]`` (deg, after the env's clipping): entry ``k + 1`` of
        ``ep.applied_action``, so that ``rk4(states[k], inputs[k]) = x_{k+1}``.

    Raises
    ------
    ValueError
        If the episode has no step.
    """
    m = ep.n_steps
    if m < 1:
        raise ValueError(f"`ep` must have at least 1 step, got {m}")
    return ep.state[:m], ep.applied_action[1 : m + 1]


def crb_of_episode(ep: Episode, *, noise_cov: npt.ArrayLike = NOISE_COV, dt: float = 0.01) -> CRBResult:
    """Cramer-Rao bound of the 22 parameters on the recorded flight, initial state estimated too.

    The same computation as ``benchmarks.bench_cloe.fly``: :func:`estimators.crb.cramer_rao_bound`
    of the true states ``x_0 .. x_{T-1}`` and the inputs held after them (:func:`flight_data`),
    at ``THETA_TRUE``.

    Parameters
    ----------
    ep : Episode
        The flight.
    noise_cov : float, array (4,) or (4, 4)
        Measurement covariance R of the flight.
    dt : float
        Step of the flight, s.

    Returns
    -------
    CRBResult
        ``std[:22]`` is the CRB 1-sigma of the parameters (Table II order).
    """
    states, inputs = flight_data(ep)
    return cramer_rao_bound(states, inputs, dt, noise_cov=noise_cov, include_initial_state=True)


def score_estimate(
    theta_hat: npt.ArrayLike,
    theta_std: npt.ArrayLike,
    crb_std: npt.ArrayLike,
    theta_true: npt.ArrayLike = THETA_TRUE,
) -> dict[str, Any]:
    """Score one parameter estimate against the truth, its own standard errors and the CRB.

    Parameters
    ----------
    theta_hat : array_like of shape (p,)
        The estimate.
    theta_std : array_like of shape (p,)
        Its reported standard errors.
    crb_std : array_like of shape (p,)
        CRB 1-sigma of the flight (``inf`` where unidentified).
    theta_true : array_like of shape (p,)
        The aircraft's parameters (no zero entries).

    Returns
    -------
    dict
        ``frac_3crb``, ``frac_3std`` (fractions in [0, 1]), ``std_over_crb`` (median of
        ``theta_std / crb_std``), ``tight_ok`` (bool), ``n_tight`` (parameters with a CRB under
        2 %), ``median_err_pct``, ``max_err_pct``, ``median_crb_pct`` (%), and the per-parameter
        arrays ``err_pct`` and ``crb_pct``.

    Raises
    ------
    ValueError
        If the shapes differ, ``theta_true`` has a zero or non-finite entry, or ``crb_std`` is
        not positive.
    """
    true = np.asarray(theta_true, dtype=np.float64)
    if true.ndim != 1 or not np.all(np.isfinite(true)) or np.any(true == 0.0):
        raise ValueError(f"`theta_true` must be a finite 1-D array without zeros, got shape {true.shape}")
    arrays = {}
    for name, value in (("theta_hat", theta_hat), ("theta_std", theta_std), ("crb_std", crb_std)):
        a = np.asarray(value, dtype=np.float64)
        if a.shape != true.shape:
            raise ValueError(f"`{name}` must have shape {true.shape} like `theta_true`, got {a.shape}")
        arrays[name] = a
    th, sd, crb = arrays["theta_hat"], arrays["theta_std"], arrays["crb_std"]
    if not np.all(crb > 0.0):
        raise ValueError(f"`crb_std` must be > 0 (inf allowed), got min {np.min(crb)!r}")
    err = np.abs(th - true)
    err_pct = 100.0 * err / np.abs(true)
    crb_pct = 100.0 * crb / np.abs(true)
    tight = crb_pct < TIGHT_CRB_PCT
    return {
        "frac_3crb": float(np.mean(err <= CRB_SIGMAS * crb)),
        "frac_3std": float(np.mean(err <= STD_SIGMAS * sd)),
        "std_over_crb": float(np.median(sd / crb)),
        "tight_ok": bool(np.all(err_pct[tight] <= TIGHT_ERR_PCT)),
        "n_tight": int(tight.sum()),
        "median_err_pct": float(np.median(err_pct)),
        "max_err_pct": float(np.max(err_pct)),
        "median_crb_pct": float(np.median(crb_pct)),
        "err_pct": err_pct,
        "crb_pct": crb_pct,
    }


_NAN_SCORE: Final = {
    "frac_3crb": float("nan"), "frac_3std": float("nan"), "std_over_crb": float("nan"), "tight_ok": False,
    "n_tight": 0, "median_err_pct": float("nan"), "max_err_pct": float("nan"), "median_crb_pct": float("nan"),
}  # fmt: skip


def measure(
    seed: int,
    *,
    seconds: float = 100.0,
    noise_cov: float = NOISE_COV,
    training: bool = True,
    **wrapper_kwargs: Any,
) -> dict[str, Any]:
    """Fly one episode of ``CLOEWrapper(case="E", **wrapper_kwargs)`` and score its last estimate.

    Parameters
    ----------
    seed : int
        Seed of the reset (noise, initial state, excitation phases); a seeded reset starts
        ``theta_hat`` at the wrapper's ``theta0`` (0 by default).
    seconds : float
        Episode length, s (100 Hz).
    noise_cov : float
        R = ``noise_cov`` I of the env (the wrapper assumes the env's R).
    training : bool
        The wrapper's ``training`` flag (False freezes ``theta_hat`` at ``theta0``: a reference).
    **wrapper_kwargs
        Arguments of :class:`estimators.CLOEWrapper` (``refine``, ``theta0``, ...).

    Returns
    -------
    dict
        :func:`score_estimate`'s entries (NaN, ``tight_ok=False`` for a terminated flight, whose
        CRB is not computed), plus ``seed``, ``n_steps``, ``terminated``, ``reason``,
        ``attenuation``, ``n_guard``, ``refine_cost`` and ``chi2_z`` (NaN without a refinement),
        ``theta_hat``, ``theta_std``, ``crb_std`` (arrays (22,)), ``wall_s`` (the flight, s),
        ``crb_s`` (the CRB, s), ``truth_fit_cost``, ``truth_fit_frac_3crb`` and ``cost_gap``
        (the refinement's fit started at the truth, and ``refine_cost`` minus its cost; NaN
        without a refinement or for a terminated flight) and ``t_converge_s``: the time to converge (DESIGN.md's metric) of
        the parameters this flight determines, the first time after which every parameter with a
        CRB under 2 % stays within 6 % of the truth (the issue's criterion for them), s; NaN if
        one never does or there is none. With ``refine`` the last estimate is the refined one, so a
        run whose recursive estimate never converges but whose refinement does converges at the
        end.
    """
    holder: dict[str, Any] = {}

    def make(env: gym.Env) -> gym.Env:
        wrapper = CLOEWrapper(env, case="E", **wrapper_kwargs)
        wrapper.training = training
        holder["cloe"], holder["outer"] = wrapper, _LastInfo(wrapper)
        return holder["outer"]

    ep = run_episode(make, env_kwargs={"noise_cov": noise_cov}, seed=seed, seconds=seconds)
    theta_hat, theta_std = ep.theta_hat[-1], ep.theta_std[-1]
    out: dict[str, Any] = {
        "seed": int(seed), "n_steps": ep.n_steps, "terminated": ep.terminated, "reason": ep.reason,
        "attenuation": attenuation_of(ep.x_hat, ep.measurement, ep.state),
        "n_guard": int(holder["cloe"].estimator.n_guard[0]), "theta_hat": theta_hat, "theta_std": theta_std,
        "wall_s": ep.seconds_wall, "refine_cost": float("nan"), "chi2_z": float("nan"),
        "truth_fit_cost": float("nan"), "truth_fit_frac_3crb": float("nan"), "cost_gap": float("nan"),
    }  # fmt: skip
    cost = holder["outer"].last_info.get("refine_cost")
    if cost is not None:
        dof = 4 * (ep.n_steps + 1) - 26  # the refinement's chi-square degrees of freedom
        out["refine_cost"] = float(cost)
        out["chi2_z"] = float((cost - dof) / np.sqrt(2.0 * dof))
    t0 = time.perf_counter()
    if ep.terminated:
        out.update(_NAN_SCORE, crb_std=np.full(THETA_TRUE.shape, np.nan))
    else:
        crb_std = crb_of_episode(ep, noise_cov=noise_cov).std[: THETA_TRUE.shape[0]]
        out.update(score_estimate(theta_hat, theta_std, crb_std), crb_std=crb_std)
        if np.isfinite(out["refine_cost"]):
            out.update(_truth_fit(holder["cloe"].estimator, out["refine_cost"], crb_std))
    out["crb_s"] = time.perf_counter() - t0
    out["t_converge_s"] = float("nan")
    tight = np.isfinite(out["crb_std"]) & (100.0 * out["crb_std"] / np.abs(THETA_TRUE) < TIGHT_CRB_PCT)
    if tight.any():  # the latest of the per-parameter times: every one stays within 6 % from then on
        times = [time_to_converge(ep.time, ep.theta_hat[:, [k]], THETA_TRUE[[k]], TIGHT_ERR_PCT) for k in np.flatnonzero(tight)]
        out["t_converge_s"] = float(np.max(times))  # NaN if any never converges
    return out


def _truth_fit(est: Any, refine_cost: float, crb_std: np.ndarray) -> dict[str, float]:
    """The refinement's fit of the recorded episode started at the true parameters (see the module docstring)."""
    z, u = est.recorded()
    theta, _, _, cost = refine_output_error(
        z[:, 0], u[:, 0], THETA_TRUE.copy(), z[0, 0].copy(), dt=est.dt, noise_cov=est.noise_cov,
        g_sign=est.basis.g_sign, iters=40, prior_precision=1.0 / REFINE_PRIOR_STD**2, prior_mean=est.theta0,
    )  # fmt: skip
    frac = float(np.mean(np.abs(theta - THETA_TRUE) <= CRB_SIGMAS * crb_std))
    return {"truth_fit_cost": float(cost), "truth_fit_frac_3crb": frac, "cost_gap": float(refine_cost - cost)}


def run_configuration(
    key: str, seeds: Sequence[int], *, seconds: float = 100.0, noise_cov: float = NOISE_COV
) -> list[dict[str, Any]]:
    """:func:`measure` every seed under one of :data:`CONFIGURATIONS`.

    Parameters
    ----------
    key : {"a", "b"}
        The configuration.
    seeds : sequence of int
        Seeds, one episode each.
    seconds : float
        Episode length, s.
    noise_cov : float
        R = ``noise_cov`` I.

    Returns
    -------
    list of dict
        One :func:`measure` result per seed.

    Raises
    ------
    ValueError
        If ``key`` is unknown.
    """
    if key not in CONFIGURATIONS:
        raise ValueError(f"`key` must be one of {list(CONFIGURATIONS)}, got {key!r}")
    return [measure(s, seconds=seconds, noise_cov=noise_cov, **CONFIGURATIONS[key][1]) for s in seeds]


def _f(v: float, spec: str) -> str:
    return "-" if not np.isfinite(v) else format(v, spec)


def _median(rows: list[dict[str, Any]], key: str) -> float:
    vals = [r[key] for r in rows if np.isfinite(r[key])]
    return float(np.median(vals)) if vals else float("nan")


def format_table(rows: list[dict[str, Any]], *, refine: bool = False) -> str:
    """A markdown table: one row per seed and a summary row (medians and counts).

    Parameters
    ----------
    rows : list of dict
        :func:`measure` results.
    refine : bool
        Add the refinement's ``chi2 z`` and ``gap`` (to the truth-started fit) columns (configuration b).

    Returns
    -------
    str
        The table, lines joined by newlines.
    """
    n = len(rows)
    head = ["seed", "in3CRB", "tight ok (n)", "tight converged, s", "in3std", "std/CRB", "med err %", "max err %",
            "med CRB %", "att", "guard", "end"] + (["chi2 z", "gap to truth fit"] if refine else [])  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        end = f"terminated at {r['n_steps']}: {r['reason']}" if r["terminated"] else f"{r['n_steps']} steps"
        cells = [str(r["seed"]), _f(r["frac_3crb"], ".2f"), f"{'yes' if r['tight_ok'] else 'no'} ({r['n_tight']})",
                 _f(r["t_converge_s"], ".1f"), _f(r["frac_3std"], ".2f"), _f(r["std_over_crb"], ".2f"), _f(r["median_err_pct"], ".1f"),
                 _f(r["max_err_pct"], ".0f"), _f(r["median_crb_pct"], ".1f"), _f(r["attenuation"], ".3f"),
                 str(r["n_guard"]), end] + ([_f(r["chi2_z"], ".1f"), _f(r["cost_gap"], ".1f")] if refine else [])  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    count = lambda pred: f"{sum(bool(pred(r)) for r in rows)}/{n}"  # noqa: E731
    summary = [
        "median / count", f"{_f(_median(rows, 'frac_3crb'), '.2f')}; >=0.9: {count(lambda r: r['frac_3crb'] >= TARGET_FRACTION)}",
        f"{count(lambda r: r['tight_ok'])}",
        f"{_f(_median(rows, 't_converge_s'), '.1f')}; never: {count(lambda r: not np.isfinite(r['t_converge_s']))}",
        f"{_f(_median(rows, 'frac_3std'), '.2f')}; >=0.9: {count(lambda r: r['frac_3std'] >= TARGET_FRACTION)}",
        f"{_f(_median(rows, 'std_over_crb'), '.2f')}; <=3: {count(lambda r: r['std_over_crb'] <= STD_OVER_CRB_MAX)}",
        _f(_median(rows, "median_err_pct"), ".1f"), _f(_median(rows, "max_err_pct"), ".0f"),
        _f(_median(rows, "median_crb_pct"), ".1f"),
        f"{_f(_median(rows, 'attenuation'), '.3f')}; <=0.08: {count(lambda r: r['attenuation'] <= ATTENUATION_TARGET)}",
        f"sum {sum(r['n_guard'] for r in rows)}", f"terminated {count(lambda r: r['terminated'])}",
    ] + ([f"{_f(_median(rows, 'chi2_z'), '.1f')}; <=3: {count(lambda r: r['chi2_z'] <= 3.0)}",
          f"{_f(_median(rows, 'cost_gap'), '.1f')}; >1: {count(lambda r: r['cost_gap'] > 1.0)}"] if refine else [])  # fmt: skip
    lines.append("| " + " | ".join(f"**{c}**" for c in summary) + " |")
    return "\n".join(lines)


def _status(k: int, n: int) -> str:
    return "met" if k == n else ("not met" if k == 0 else "partly met")


def verdict_lines(rows: list[dict[str, Any]], label: str) -> list[str]:
    """The issue's criteria for one configuration: met / partly met / not met, with the numbers.

    A criterion is "met" when every seed meets it, "not met" when none does, "partly met"
    otherwise; a terminated flight meets none.

    Parameters
    ----------
    rows : list of dict
        :func:`measure` results.
    label : str
        Name of the configuration, at the start of each line.

    Returns
    -------
    list of str
        One line per criterion.
    """
    n = len(rows)
    checks = [
        (">= 90 % of the 22 parameters within 3 CRB-sigma", lambda r: r["frac_3crb"] >= TARGET_FRACTION,
         f"median fraction {_f(_median(rows, 'frac_3crb'), '.2f')}"),
        ("every parameter with CRB < 2 % within 6 %", lambda r: r["tight_ok"],
         f"median {_median(rows, 'n_tight'):.0f} such parameters per run"),
        (">= 90 % within 3 theta_std", lambda r: r["frac_3std"] >= TARGET_FRACTION,
         f"median fraction {_f(_median(rows, 'frac_3std'), '.2f')}"),
        ("theta_std no wider than 3x the CRB (median over parameters)", lambda r: r["std_over_crb"] <= STD_OVER_CRB_MAX,
         f"median std/CRB {_f(_median(rows, 'std_over_crb'), '.2f')}"),
        ("(denoising, for reference) attenuation <= 0.08", lambda r: r["attenuation"] <= ATTENUATION_TARGET,
         f"median {_f(_median(rows, 'attenuation'), '.3f')}"),
    ]  # fmt: skip
    out = []
    for text, pred, figure in checks:
        k = sum(bool(pred(r)) and not r["terminated"] for r in rows)
        out.append(f"- ({label}) {text}: **{_status(k, n)}** on {k}/{n} seeds ({figure})")
    bounded = sum(not r["terminated"] and bool(np.all(np.isfinite(r["theta_hat"]))) for r in rows)
    out.append(f"- ({label}) bounded (finite theta_hat, not terminated): {bounded}/{n} seeds; "
               f"guard activations {sum(r['n_guard'] for r in rows)} in all")  # fmt: skip
    gaps = [r for r in rows if np.isfinite(r["cost_gap"])]
    if gaps:  # the refinement's search, judged by the fit started at the truth
        stuck = [r for r in gaps if r["cost_gap"] > 1.0]
        out.append(f"- ({label}) diagnostic: the refined fit's cost above the truth-started fit's by more than 1 "
                   f"(another local minimum) on {len(stuck)}/{len(gaps)} seeds"
                   + (f" ({', '.join(str(r['seed']) for r in stuck)}; the truth-started fits there: within 3 CRB-sigma "
                      f"{', '.join(_f(r['truth_fit_frac_3crb'], '.2f') for r in stuck)})" if stuck else ""))  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> None:
    """Print the tables and verdict lines of both configurations.

    Parameters
    ----------
    argv : list of str, optional
        ``[--seeds N] [--seconds S] [--noise R] [--quick]`` (default ``sys.argv[1:]``);
        ``--quick`` is 2 seeds of 20 s. With ``--grid`` the arguments go to
        :func:`benchmarks.identification_grid.main` instead (issue #11's grid: references x
        noise levels x seeds, scored at 50 and 100 s; ``--quick``, ``--out DIR``, ``--workers N``,
        ``--seeds K``); with ``--refine-basins`` to :func:`benchmarks.refine_basins.main`
        (``refine()``'s rejections and basins over a grid).
    """
    args_in = sys.argv[1:] if argv is None else list(argv)
    if "--refine-basins" in args_in:
        from benchmarks import refine_basins

        refine_basins.main(args_in)
        return
    if "--grid" in args_in:
        from benchmarks import identification_grid

        identification_grid.main(args_in)
        return
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--grid", action="store_true", help="issue #11's grid benchmark (see `--grid --help`)")
    ap.add_argument("--refine-basins", action="store_true", help="refine()'s rejections and basins (see `--refine-basins --help`)")
    ap.add_argument("--seeds", type=int, default=20, help="number of seeds (0 .. N-1), default 20")
    ap.add_argument("--seconds", type=float, default=100.0, help="episode length in s, default 100")
    ap.add_argument("--noise", type=float, default=NOISE_COV, help=f"R = NOISE I of the env, default {NOISE_COV}")
    ap.add_argument("--quick", action="store_true", help="2 seeds of 20 s")
    args = ap.parse_args(args_in)
    n_seeds, seconds = (2, 20.0) if args.quick else (args.seeds, args.seconds)
    if n_seeds < 1 or not seconds > 0 or not args.noise > 0:
        ap.error(f"--seeds must be >= 1, --seconds and --noise > 0, got {n_seeds}, {seconds} and {args.noise}")
    seeds = list(range(n_seeds))
    print(f"# Identification, case E, {seconds:g} s, through CLOEWrapper ({n_seeds} seeds: 0..{n_seeds - 1})")
    print(f"F16Lateral-v0, 100 Hz, R = {args.noise:g} I, square reference, LQR (K_SEED) on info['x_hat'], "
          "Theta_hat_0 = 0; CRB of the same flight (true states, applied inputs, initial state estimated).")  # fmt: skip
    results = {}
    for key, (label, _) in CONFIGURATIONS.items():
        t0 = time.perf_counter()
        rows = run_configuration(key, seeds, seconds=seconds, noise_cov=args.noise)
        results[key] = rows
        wall = time.perf_counter() - t0
        print(f"\n## ({key}) {label}\n")
        print(format_table(rows, refine="refine" in CONFIGURATIONS[key][1]))
        print(f"\n({len(rows)} flights in {wall:.1f} s wall, flight loop median {np.median([r['wall_s'] for r in rows]):.2f} s)")
    if "a" in results and "b" in results:
        kept = sum(not np.array_equal(ra["theta_hat"], rb["theta_hat"]) for ra, rb in zip(results["a"], results["b"]))
        same = all(ra["attenuation"] == rb["attenuation"] for ra, rb in zip(results["a"], results["b"]))
        print(f"\n(b) refinement kept (final theta_hat differs from (a)'s) on {kept}/{len(seeds)} seeds; "
              f"the recursive flights of (a) and (b) are {'identical' if same else 'DIFFERENT'} (attenuation).")
    print("\n## Verdict (issue #3, identification, case E)\n")
    for key in results:
        print("\n".join(verdict_lines(results[key], key)))


if __name__ == "__main__":
    main()
