"""Accuracy benchmark: every estimator wrapper x scenarios x seeds, as a markdown table.

Each flight is one closed-loop episode of ``F16Lateral-v0`` (:func:`benchmarks.harness.run_episode`)
with the seed's LQR acting on the estimator's own ``x_hat`` (the issue's setting: the agent sees
only the estimate), plus, for the seed's scenario, the variant with the LQR acting on the raw
measurement ``z`` (the estimator then only listens). Surface limits +-21.5 / +-30 deg, x0 drawn
by the env (uniform +-0.05), 100 Hz.

Estimators and what each knows (``theta`` = the 22 parameters, Table II order):

=========================== =======================================================================
raw z                       nothing (``x_hat = z``; attenuation 1 by definition)
low-pass 3 Hz               nothing (first-order filter of z)
EKF true                    ``THETA_TRUE`` (Table II) and the applied input; under model mismatch it
                            keeps ``THETA_TRUE``, not the perturbed aircraft's ``theta``
EKF true, no input          ``THETA_TRUE`` and the LQR gain (closed-loop model, the seed's EKF_wc)
EKF nominal (+/- input)     the linear part (A, B) of ``THETA_TRUE`` only
EKF joint (+/- input)       the case-E basis, no parameter (``Theta_0 = 0``): CLOE's peer
CLOE E (rpem)               the case-E basis, no parameter; 3 deg multi-sine tau on the input
CLOE E (gradient, seed)     the same with the seed's preset law (eq. 18, Table I gains)
CLOE+EKF                    CLOE's ``Theta_hat`` as the model of an EKF (:class:`~estimators.adaptive_wrapper.CLOEEKFWrapper`)
EKF oracle                  the aircraft's own (perturbed) ``theta``; model-mismatch scenarios only
RTS smoother (offline)      the aircraft's own ``theta``, all of the episode's z and inputs, run on
                            the flight of "EKF true" ("EKF oracle" under mismatch): the floor
=========================== =======================================================================

Scenarios: ``seed`` (R = 0.1 I, the seed's square wave), ``seed, LQR on z``, noise levels
``R = 0.01 / 0.05 / 0.5 I``, references ``sine`` / ``doublet`` / ``random`` (the env's defaults),
and ``mismatch``: the aircraft's theta is ``THETA_TRUE * (1 + s_i m_i)``, ``m_i ~ U(0.1, 0.3)``,
``s_i = +-1``, drawn per seed (``default_rng(1000 + seed)``; a draw whose linearisation at
beta = 0 is not stabilised by the seed's K is redrawn).

Metrics (DESIGN.md): attenuation (second half), per-state RMSE, final parameter error against
the aircraft's theta (median over entries), NEES for the Kalman filters (4 when consistent).
The us/step column is the wall time of each flight's loop per step (env, wrapper, LQR and the
harness's recording; median over seeds, after one short warm-up flight per estimator that loads
the compiled kernels; on whatever else the machine was running). Cells are
the median over seeds with [min, max]; a flight that ended early (aircraft out of the
envelope or filter diverged) counts as "lost" and is left out of the statistics.

Usage::

    python -m benchmarks.accuracy [--seeds 10 11 12] [--seconds 100] [--scenarios seed mismatch]
                                  [--out results/accuracy.md] [--quick]

Seeds 10-12 are held out: the defaults of the filters were tuned on seeds 0-7.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Final, Sequence

import gymnasium as gym
import numpy as np

from benchmarks.harness import Episode, attenuation, nees, parameter_error, per_state_rmse, run_episode, smooth_offline
from estimators import CLOEWrapper, EKFWrapper, LowPassWrapper
from estimators.adaptive_wrapper import CLOEEKFWrapper
from f16_env.model import K_SEED, THETA_TRUE

__all__ = ["Scenario", "SCENARIOS", "ESTIMATORS", "mismatched_theta", "run_benchmark", "format_tables", "main"]

MakeWrapper = Callable[[gym.Env], gym.Env] | None


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario.

    Attributes
    ----------
    name : str
        Label in the tables.
    env_kwargs : dict
        Arguments of the env (``theta`` is added per seed for ``mismatch``).
    controller : str
        What the LQR acts on (:data:`benchmarks.harness.CONTROLLERS`).
    mismatch : bool
        Perturb the aircraft's theta by +-10-30 % (see :func:`mismatched_theta`).
    """

    name: str
    env_kwargs: dict
    controller: str = "estimate"
    mismatch: bool = False


SCENARIOS: Final = {
    "seed": Scenario("seed (R = 0.1, square)", {}),
    "seed_z": Scenario("seed, LQR on z", {}, controller="measurement"),
    "noise_0.01": Scenario("R = 0.01", {"noise_cov": 0.01}),
    "noise_0.05": Scenario("R = 0.05", {"noise_cov": 0.05}),
    "noise_0.5": Scenario("R = 0.5", {"noise_cov": 0.5}),
    "sine": Scenario("sine reference", {"reference": "sine"}),
    "doublet": Scenario("doublet reference", {"reference": "doublet"}),
    "random": Scenario("random steps", {"reference": "random"}),
    "mismatch": Scenario("theta +-10-30 %", {}, mismatch=True),
}


def _ekf_table_ii(**kwargs: Any) -> Callable[[gym.Env], gym.Env]:
    """An EKFWrapper(model="true") that keeps THETA_TRUE whatever the aircraft's theta is."""

    def make(env: gym.Env) -> gym.Env:
        w = EKFWrapper(env, model="true", **kwargs)
        w.filter.process_model.theta[0] = THETA_TRUE
        return w

    return make


# name -> (wrapper factory, is a Kalman filter (NEES), mismatch scenarios only)
ESTIMATORS: Final[dict[str, tuple[MakeWrapper, bool, bool]]] = {
    "raw z": (None, False, False),
    "low-pass 3 Hz": (lambda env: LowPassWrapper(env, cutoff_hz=3.0), False, False),
    "EKF true": (_ekf_table_ii(), True, False),
    "EKF true, no input": (_ekf_table_ii(use_input=False), True, False),
    "EKF nominal": (lambda env: EKFWrapper(env, model="nominal"), True, False),
    "EKF nominal, no input": (lambda env: EKFWrapper(env, model="nominal", use_input=False), True, False),
    "EKF joint": (lambda env: EKFWrapper(env, model="joint"), True, False),
    "EKF joint, no input": (lambda env: EKFWrapper(env, model="joint", use_input=False), True, False),
    "CLOE E (rpem)": (lambda env: CLOEWrapper(env, case="E"), False, False),
    "CLOE E (gradient, seed)": (lambda env: CLOEWrapper(env, case="E", law="gradient"), False, False),
    "CLOE+EKF": (lambda env: CLOEEKFWrapper(env, case="E"), True, False),
    "EKF oracle": (lambda env: EKFWrapper(env, model="true"), True, True),
}
SMOOTHER: Final = "RTS smoother (offline)"


def _closed_loop_stable(theta: np.ndarray) -> bool:
    A = np.zeros((4, 4))
    A[0, :] = theta[0:4]
    A[1, 2:] = theta[4:6]
    A[2, [0, 2, 3]] = theta[6:9]
    A[3, [0, 2, 3]] = theta[9:12]
    B = np.array([[0.0, 0.0], [0.0, 0.0], [theta[12] - theta[20], theta[13]], [theta[14], theta[15] - theta[21]]])
    return bool(np.max(np.linalg.eigvals(A - B @ K_SEED).real) < 0.0)


def mismatched_theta(seed: int, *, low: float = 0.1, high: float = 0.3) -> np.ndarray:
    """The aircraft's parameters of the ``mismatch`` scenario: each entry off by 10-30 %.

    Parameters
    ----------
    seed : int
        Flight seed; the draw uses ``np.random.default_rng(1000 + seed)``.
    low, high : float
        Range of the relative perturbation magnitude.

    Returns
    -------
    ndarray of shape (22,)
        ``THETA_TRUE * (1 + s m)`` with ``m ~ U(low, high)`` and random signs ``s``; redrawn
        (up to 100 times) until the seed's K stabilises the linearisation at beta = 0
        (``g_sign = -1``, gamma = 1).

    Raises
    ------
    RuntimeError
        If no stabilised draw was found.
    """
    rng = np.random.default_rng(1000 + seed)
    for _ in range(100):
        theta = THETA_TRUE * (1.0 + rng.choice([-1.0, 1.0], size=22) * rng.uniform(low, high, size=22))
        if _closed_loop_stable(theta):
            return theta
    raise RuntimeError(f"no perturbed theta stabilised by K_SEED in 100 draws (seed {seed})")


def _scores(ep: Episode, theta_true: np.ndarray, kalman: bool) -> dict[str, Any]:
    out: dict[str, Any] = {"lost": ep.terminated, "attenuation": np.nan, "rmse": np.full(4, np.nan), "nees": np.nan, "theta_pct": np.nan}
    out["us_per_step"] = ep.seconds_wall / max(ep.n_steps, 1) * 1e6
    if ep.terminated:
        return out
    out["attenuation"] = attenuation(ep)
    out["rmse"] = per_state_rmse(ep)
    if kalman:
        out["nees"] = nees(ep)
    if ep.theta_hat is not None:
        out["theta_pct"] = parameter_error(ep.theta_hat[-1], theta_true)["median_pct"]
    return out


def run_benchmark(
    scenarios: Sequence[str], seeds: Sequence[int], seconds: float, *, log: Callable[[str], None] | None = None
) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Fly every estimator in every scenario for every seed.

    Parameters
    ----------
    scenarios : sequence of str
        Keys of :data:`SCENARIOS`.
    seeds : sequence of int
        Flight seeds.
    seconds : float
        Episode length, s.
    log : callable, optional
        Receives one progress line per scenario and seed.

    Returns
    -------
    dict
        ``results[scenario][estimator]`` is a list (one per seed) of dicts with ``"lost"``,
        ``"attenuation"``, ``"rmse"`` (4,), ``"nees"``, ``"theta_pct"`` and ``"us_per_step"`` (wall
        time of the flight loop per step, env and policy included; NaN for the offline smoother).

    Raises
    ------
    ValueError
        On an unknown scenario name.
    """
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown:
        raise ValueError(f"`scenarios` must be keys of {list(SCENARIOS)}, got {unknown}")
    results: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for make, _, _ in ESTIMATORS.values():  # load the compiled kernels before any flight is timed
        run_episode(make, seed=0, seconds=0.05)
    for key in scenarios:
        sc = SCENARIOS[key]
        table = results.setdefault(key, {})
        for seed in seeds:
            t0 = time.perf_counter()
            env_kwargs = dict(sc.env_kwargs)
            theta_true = THETA_TRUE
            if sc.mismatch:
                theta_true = mismatched_theta(seed)
                env_kwargs["theta"] = theta_true
            floor_source = "EKF oracle" if sc.mismatch else "EKF true"
            floor_ep = None
            for name, (make, kalman, mismatch_only) in ESTIMATORS.items():
                if mismatch_only and not sc.mismatch:
                    continue
                ep = run_episode(make, env_kwargs=env_kwargs, seed=seed, seconds=seconds, controller=sc.controller)
                table.setdefault(name, []).append(_scores(ep, theta_true, kalman))
                if name == floor_source:
                    floor_ep = ep
            floor = {"lost": True, "attenuation": np.nan, "rmse": np.full(4, np.nan), "nees": np.nan, "theta_pct": np.nan, "us_per_step": np.nan}
            if floor_ep is not None and not floor_ep.terminated:
                smoothed = Episode(**{**floor_ep.__dict__, "x_hat": smooth_offline(floor_ep, env_kwargs), "extra": {}})
                floor = _scores(smoothed, theta_true, False)
                floor["us_per_step"] = np.nan
            table.setdefault(SMOOTHER, []).append(floor)
            if log is not None:
                log(f"{sc.name}: seed {seed} done in {time.perf_counter() - t0:.1f} s")
    return results


def _cell(values: list[float], fmt: str = "{:.3f}") -> str:
    a = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    if a.size == 0:
        return "--"
    if a.size == 1:
        return fmt.format(a[0])
    return f"{fmt.format(np.median(a))} [{fmt.format(a.min())}, {fmt.format(a.max())}]"


def format_tables(results: dict[str, dict[str, list[dict[str, Any]]]], *, seeds: Sequence[int], seconds: float) -> str:
    """Markdown: a summary (attenuation per estimator and scenario), then one table per scenario.

    Parameters
    ----------
    results : dict
        Output of :func:`run_benchmark`.
    seeds : sequence of int
        The seeds flown (for the caption).
    seconds : float
        Episode length, s (for the caption).

    Returns
    -------
    str
        The markdown text.
    """
    keys = list(results)
    names = list(dict.fromkeys(n for k in keys for n in results[k]))
    lines = [
        f"Accuracy: median over seeds {list(seeds)} [min, max]; {seconds:g} s episodes at 100 Hz; LQR on each "
        "estimator's own x_hat unless the scenario says otherwise; metrics over the second half.",
        "",
        "### Attenuation RMSE(x_hat - x) / RMSE(z - x) (median over seeds; lost flights in parentheses)",
        "",
        "| estimator | " + " | ".join(SCENARIOS[k].name for k in keys) + " |",
        "|---|" + "---|" * len(keys),
    ]
    for name in names:
        cells = []
        for k in keys:
            rows = results[k].get(name)
            if rows is None:
                cells.append("")
                continue
            med = _cell([r["attenuation"] for r in rows]).split(" [")[0]
            lost = sum(r["lost"] for r in rows)
            cells.append(med + (f" ({lost} lost)" if lost else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for k in keys:
        lines += [
            "",
            f"### {SCENARIOS[k].name}",
            "",
            "| estimator | attenuation | RMSE beta (rad) | RMSE phi (rad) | RMSE p_s (rad/s) | RMSE r_s (rad/s) "
            "| Theta err median % | NEES | us/step | lost |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, rows in results[k].items():
            rmse = np.array([r["rmse"] for r in rows])
            lines.append(
                f"| {name} | {_cell([r['attenuation'] for r in rows])} | "
                + " | ".join(_cell(list(rmse[:, j]), "{:.4f}") for j in range(4))
                + f" | {_cell([r['theta_pct'] for r in rows], '{:.0f}')} | {_cell([r['nees'] for r in rows], '{:.1f}')}"
                + f" | {_cell([r['us_per_step'] for r in rows], '{:.0f}').split(' [')[0]} | {sum(r['lost'] for r in rows)}/{len(rows)} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print (and optionally write) the markdown tables.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``); see the module docstring.

    Returns
    -------
    int
        0.
    """
    ap = argparse.ArgumentParser(prog="f16-cloe bench accuracy", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[10, 11, 12])
    ap.add_argument("--seconds", type=float, default=100.0, help="episode length, s (default 100)")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    ap.add_argument("--out", default=None, help="markdown file to write")
    ap.add_argument("--quick", action="store_true", help="2 s episodes, one seed, two scenarios (for tests)")
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.seconds, args.scenarios = args.seeds[:1], 2.0, ["seed", "mismatch"]
    t0 = time.perf_counter()
    results = run_benchmark(args.scenarios, args.seeds, args.seconds, log=lambda s: print(s, file=sys.stderr, flush=True))
    text = format_tables(results, seeds=args.seeds, seconds=args.seconds)
    text += f"\n({time.perf_counter() - t0:.0f} s wall on this machine: `python -m benchmarks.accuracy {' '.join(argv or sys.argv[1:])}`)\n"
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
