"""Score any estimator wrapper on a fixed, versioned scenario set (issue #12).

:func:`score` flies ``wrapper_factory(env)`` -- anything with the single wrappers' output contract
(:class:`estimators.EstimatorWrapper`: ``info["x_hat"]`` of shape (4,) from ``reset`` and
``step``, a Dict ``{"x_hat", "reference"[, "theta_hat"]}`` or flat Box observation) -- in closed
loop with the seed's LQR acting on ``info["x_hat"]`` (:func:`benchmarks.harness.run_episode`),
on every scenario of a set and every seed, and returns a :class:`ScoreTable`: per flight the
attenuation, the roll tracking error, the parameter score against the Cramer-Rao bound (where
``info["theta_hat"]`` holds the 22 physical parameters), the speed ratio against the raw env and
whether the flight was lost.

Contents
--------
- :class:`Scenario` -- one flight setup (reference, its parameters, R, length).
- :data:`SCENARIO_SETS`, :data:`SCENARIO_VERSION` -- the named sets (``"standard"``) and their
  version, recorded in every row.
- :func:`score`, :class:`ScoreTable` -- the scoring call and its table.
- :func:`main` -- ``f16-cloe bench score --wrapper module:attr ...``.

Docs: ``docs/scoring.md``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import re
import shlex
import sys
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, Final, Iterable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.lqr import LQRPolicy
from f16_env.tracking import tracking_metrics
from benchmarks.csv_rows import write_csv
from benchmarks.harness import Episode, attenuation, run_episode
from benchmarks.identification_grid import crb_up_to
from benchmarks.machine import machine_line
from estimators.metrics import determined_within_crb
from f16_env.model import ACTION_LIMITS_DEG, THETA_TRUE
from f16_env.references import REFERENCE_NAMES

__all__ = ["Scenario", "SCENARIO_SETS", "SCENARIO_VERSION", "DEFAULT_SEEDS", "COLUMNS", "TIMING_COLUMNS", "ScoreTable", "score", "main"]

WrapperFactory = Callable[[gym.Env], gym.Env]

DT: Final = 0.01  # s, the env's default step (the scenarios keep it)
SCENARIO_VERSION: Final = "1"  # bump when any named set's flights change
DEFAULT_SEEDS: Final = (0, 1, 2)
CRB_SIGMAS: Final = 3.0
PROBE_STEPS: Final = 100  # steps of the contract check, which also warms the wrapper's compiled code
CUSTOM: Final = "custom"  # the scenario_set of a user's own sequence of scenarios
COLUMNS: Final = (
    "wrapper", "scenario_set", "scenario_version", "scenario", "seed", "seconds", "n_steps", "lost", "reason",
    "attenuation", "roll_rmse_settled", "n_determined", "within_3crb", "crb_median_pct", "steps_per_s", "raw_steps_per_s",
    "speed_ratio",
)  # fmt: skip
TIMING_COLUMNS: Final = ("steps_per_s", "raw_steps_per_s", "speed_ratio")  # the only columns a seeded call does not repeat
_CONTRACT: Final = (
    "an estimator wrapper with the output contract of estimators.EstimatorWrapper: info['x_hat'] of shape (4,) "
    "from reset and every step (info['theta_hat'] of shape (22,) to be scored on the parameters), and a Dict "
    "observation with 'x_hat' and 'reference' or a flat Box [x_hat, reference, theta_hat]"
)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One flight setup of a scenario set: ``F16Lateral-v0`` with a reference and ``R = noise_cov I``.

    Attributes
    ----------
    name : str
        Label in the tables (unique within a set).
    reference : str or callable, default "square"
        A name of :mod:`f16_env.references` (``"square"`` is the seed's) or a callable ``t -> x_d``.
    reference_kwargs : mapping of str to float, default empty
        The reference's parameters; stored as a sorted tuple of ``(name, value)`` pairs.
    noise_cov : float, default 0.1
        R = ``noise_cov`` I (rad^2, (rad/s)^2), positive (the attenuation divides by the noise).
    seconds : float, default 100
        Flight length, s (at the env's 0.01 s step).

    Raises
    ------
    ValueError
        If ``name`` is empty, ``reference`` is an unknown name, ``noise_cov`` is not positive or
        ``seconds`` is shorter than two steps.
    TypeError
        If ``reference`` is neither a str nor callable, or ``reference_kwargs`` is not a mapping.
    """

    name: str
    reference: str | Callable[[float], Any] = "square"
    reference_kwargs: Mapping[str, float] | tuple[tuple[str, float], ...] = ()
    noise_cov: float = 0.1
    seconds: float = 100.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"`name` must be a non-empty str, got {self.name!r}")
        if isinstance(self.reference, str):
            if self.reference not in REFERENCE_NAMES:
                raise ValueError(f"`reference` must be one of {list(REFERENCE_NAMES)} or a callable, got {self.reference!r}")
        elif not callable(self.reference):
            raise TypeError(f"`reference` must be a str or a callable t -> x_d, got {type(self.reference).__name__}")
        kwargs = self.reference_kwargs
        if not isinstance(kwargs, Mapping):
            if not isinstance(kwargs, tuple) or any(not (isinstance(p, tuple) and len(p) == 2) for p in kwargs):
                raise TypeError(f"`reference_kwargs` must be a mapping of parameter names to values, got {kwargs!r}")
            kwargs = dict(kwargs)
        object.__setattr__(self, "reference_kwargs", tuple(sorted((str(k), v) for k, v in kwargs.items())))
        r = self.noise_cov
        if isinstance(r, bool) or not isinstance(r, (int, float, np.floating, np.integer)) or not (math.isfinite(r) and r > 0):
            raise ValueError(f"`noise_cov` must be a positive finite float (R = noise_cov I), got {r!r}")
        object.__setattr__(self, "noise_cov", float(r))
        s = self.seconds
        if isinstance(s, bool) or not isinstance(s, (int, float, np.floating, np.integer)) or not (math.isfinite(s) and s >= 2 * DT):
            raise ValueError(f"`seconds` must be a finite number >= {2 * DT} s (two steps), got {s!r}")
        object.__setattr__(self, "seconds", float(s))

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The arguments of ``gym.make("F16Lateral-v0", ...)`` for this scenario."""
        return {"reference": self.reference, "reference_kwargs": dict(self.reference_kwargs) or None, "noise_cov": self.noise_cov}

    def describe(self) -> str:
        """The reference as text, e.g. ``"sine(amplitude=0.5, frequency=0.2)"``."""
        ref = self.reference if isinstance(self.reference, str) else getattr(self.reference, "__name__", "callable")
        args = ", ".join(f"{k}={v}" for k, v in self.reference_kwargs)
        return f"{ref}({args})" if args else ref


SCENARIO_SETS: Final[dict[str, tuple[Scenario, ...]]] = {
    # v1: the seed's setup; a smooth reference at low noise; a short manoeuvre then regulation at
    # high noise; the random steps. 100 s, as the README's headline table and issue #11's grid.
    "standard": (
        Scenario(name="square-R0.1", reference="square", noise_cov=0.1, seconds=100.0),
        Scenario(name="sine-R0.01", reference="sine", reference_kwargs={"frequency": 0.2, "amplitude": 0.5}, noise_cov=0.01, seconds=100.0),
        Scenario(name="doublet-R0.5", reference="doublet", noise_cov=0.5, seconds=100.0),
        Scenario(name="random-R0.1", reference="random", noise_cov=0.1, seconds=100.0),
    ),
}  # fmt: skip


def _median(values: Iterable[float]) -> float:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(finite)) if finite else float("nan")


def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else ""
    if isinstance(value, (float, np.floating)):
        return "-" if not math.isfinite(value) else f"{value:.3g}"
    return str(value).replace("|", "\\|")  # a termination reason reads "|beta| > 1 rad"


@dataclass
class ScoreTable:
    """The result of :func:`score`: one row per scenario x seed.

    Attributes
    ----------
    rows : list of dict
        Keys :data:`COLUMNS`, in scenario then seed order. ``attenuation`` is ``RMSE(x_hat - x) /
        RMSE(z - x)`` over the second half of what was flown; ``roll_rmse_settled`` the RMSE of
        the true roll against the reference over the second half of each hold of the reference,
        rad (:func:`f16_env.tracking.tracking_metrics`); ``n_determined``, ``within_3crb`` (fraction of
        the parameters whose CRB is under 30 % that lie within 3 CRB-sigma) and
        ``crb_median_pct`` at the last step flown, NaN when the wrapper reports no 22-parameter
        ``theta_hat``; ``lost`` when the flight terminated early (``reason`` says why);
        ``speed_ratio`` the wrapped env's steps/s over the raw env's on the same scenario and
        seed, flown right before and after it (:data:`TIMING_COLUMNS` are the only columns that
        vary between calls).
    wrapper : str
        Label of the wrapper.
    scenario_set : str
        The set's name, or ``"custom"``.
    scenario_version : str
        :data:`SCENARIO_VERSION` for a named set, ``""`` for a custom one.
    seeds : tuple of int
        The seeds flown.
    scenarios : tuple of Scenario
        The scenarios flown.
    """

    rows: list[dict[str, Any]]
    wrapper: str
    scenario_set: str
    scenario_version: str
    seeds: tuple[int, ...]
    scenarios: tuple[Scenario, ...] = field(default_factory=tuple)

    def summary(self) -> list[dict[str, Any]]:
        """Per scenario: medians over the seeds and the number of lost flights.

        Returns
        -------
        list of dict
            ``scenario``, ``reference``, ``noise_cov``, ``seconds``, ``n_flights``, ``n_lost`` and
            the medians (over every flight, lost ones included, NaN entries left out)
            ``attenuation``, ``roll_rmse_settled``, ``within_3crb``, ``n_determined``, ``speed_ratio``.
        """
        out = []
        for sc in self.scenarios:
            rows = [r for r in self.rows if r["scenario"] == sc.name]
            entry: dict[str, Any] = {
                "scenario": sc.name, "reference": sc.describe(), "noise_cov": sc.noise_cov, "seconds": sc.seconds,
                "n_flights": len(rows), "n_lost": sum(bool(r["lost"]) for r in rows),
            }  # fmt: skip
            for key in ("attenuation", "roll_rmse_settled", "within_3crb", "n_determined", "speed_ratio"):
                entry[key] = _median(r[key] for r in rows)
            out.append(entry)
        return out

    def to_markdown(self, *, per_flight: bool = False) -> str:
        """The summary (and optionally every flight) as markdown tables.

        Parameters
        ----------
        per_flight : bool, default False
            Add a table with one line per flight.

        Returns
        -------
        str
            A header line (wrapper, scenario set and version, seeds) and the tables; NaN is ``-``.
        """
        version = f" v{self.scenario_version}" if self.scenario_version else ""
        lines = [
            f"Wrapper `{self.wrapper}`, scenario set `{self.scenario_set}`{version}, seeds {' '.join(map(str, self.seeds))}.",
            "",
            "| scenario | reference | R | s | attenuation | settled roll RMSE (rad) | within 3 CRB | determined | lost | speed ratio |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for s in self.summary():
            cells = [s["scenario"], s["reference"], s["noise_cov"], s["seconds"], s["attenuation"], s["roll_rmse_settled"],
                     s["within_3crb"], s["n_determined"], f"{s['n_lost']}/{s['n_flights']}", s["speed_ratio"]]  # fmt: skip
            lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
        if per_flight:
            keys = [c for c in COLUMNS if c not in ("wrapper", "scenario_set", "scenario_version")]
            lines += ["", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
            lines += ["| " + " | ".join(_cell(r[k]) for k in keys) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write :attr:`rows` (columns :data:`COLUMNS`) to a CSV file.

        Parameters
        ----------
        path : str or os.PathLike
            The file; its folder is created.

        Returns
        -------
        Path
            The file written.
        """
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_csv(out, self.rows, dict.fromkeys(COLUMNS))
        return out


def _resolve_scenarios(scenarios: str | Sequence[Scenario]) -> tuple[str, str, tuple[Scenario, ...]]:
    if isinstance(scenarios, str):
        if scenarios not in SCENARIO_SETS:
            raise ValueError(f"`scenarios` must be one of the scenario sets {list(SCENARIO_SETS)} or a sequence of Scenario, got {scenarios!r}")
        return scenarios, SCENARIO_VERSION, SCENARIO_SETS[scenarios]
    if not isinstance(scenarios, Sequence) or not scenarios:
        raise ValueError(f"`scenarios` must be a set name {list(SCENARIO_SETS)} or a non-empty sequence of Scenario, got {scenarios!r}")
    bad = [s for s in scenarios if not isinstance(s, Scenario)]
    if bad:
        raise TypeError(f"`scenarios` must hold benchmarks.scoring.Scenario objects, got {bad[0]!r}")
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise ValueError(f"`scenarios` must have distinct names, got {names}")
    return CUSTOM, "", tuple(scenarios)


def _resolve_seeds(seeds: Sequence[int]) -> tuple[int, ...]:
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Iterable):
        raise TypeError(f"`seeds` must be a sequence of int, got {seeds!r}")
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError("`seeds` must hold at least one seed, got an empty sequence")
    if any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in seeds):
        raise ValueError(f"`seeds` must be non-negative ints, got {list(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"`seeds` must be distinct, got {list(seeds)}")
    return tuple(int(s) for s in seeds)


def _check_info(info: dict, where: str) -> None:
    if "x_hat" not in info or np.shape(info["x_hat"]) != (4,):
        got = f"info['x_hat'] of shape {np.shape(info['x_hat'])}" if "x_hat" in info else f"info keys {sorted(info)}"
        raise ValueError(f"`wrapper_factory` must return {_CONTRACT}; after {where} got {got}")


def _check_contract(wrapper_factory: WrapperFactory, scenario: Scenario, seed: int) -> None:
    """Build the wrapper once, check its output contract over a short flight (which also
    compiles or loads whatever it compiles, before anything is timed)."""
    env = gym.make("F16Lateral-v0", max_episode_steps=PROBE_STEPS, disable_env_checker=True, **scenario.env_kwargs)
    wrapped = wrapper_factory(env)
    if not isinstance(wrapped, gym.Env):
        raise TypeError(f"`wrapper_factory` must return a gymnasium.Env (the wrapped env), got {type(wrapped).__name__}")
    space = wrapped.observation_space
    dict_ok = isinstance(space, spaces.Dict) and {"x_hat", "reference"} <= set(space.spaces)
    flat_ok = isinstance(space, spaces.Box) and len(space.shape) == 1 and space.shape[0] >= 8
    if not (dict_ok or flat_ok):
        raise ValueError(f"`wrapper_factory` must return {_CONTRACT}; got the observation space {space}")
    policy = LQRPolicy(action_limits=wrapped.unwrapped.action_limits)
    _, info = wrapped.reset(seed=seed)
    _check_info(info, "reset")
    for k in range(PROBE_STEPS):
        _, _, terminated, truncated, info = wrapped.step(policy(info["x_hat"], info["reference"]))
        _check_info(info, f"step {k + 1}")
        if terminated or truncated:
            break
    wrapped.close()


def _parameter_score(ep: Episode, noise_cov: float) -> dict[str, float]:
    """The CRB score at the last entry flown, or NaN where there is no 22-parameter theta_hat."""
    nan = {"n_determined": float("nan"), "within_3crb": float("nan"), "crb_median_pct": float("nan")}
    if ep.theta_hat is None or ep.theta_hat.shape[1:] != THETA_TRUE.shape:
        return nan
    k = ep.n_steps  # a lost flight is scored on what it flew (its states stay within the envelope plus a step)
    crb = crb_up_to(ep, k, noise_cov=noise_cov)
    return determined_within_crb(ep.theta_hat[k], crb.std[: THETA_TRUE.shape[0]], THETA_TRUE, sigmas=CRB_SIGMAS)


def _rate(ep: Episode) -> float:
    return ep.n_steps / ep.seconds_wall if ep.seconds_wall > 0 else float("nan")


def _fly(wrapper_factory: WrapperFactory, scenario: Scenario, seed: int) -> dict[str, Any]:
    """One row: the wrapped flight between two raw flights of the same scenario and seed."""
    env_kwargs = scenario.env_kwargs
    raw_before = run_episode(None, env_kwargs=env_kwargs, seed=seed, seconds=scenario.seconds)
    ep = run_episode(wrapper_factory, env_kwargs=env_kwargs, seed=seed, seconds=scenario.seconds)
    raw_after = run_episode(None, env_kwargs=env_kwargs, seed=seed, seconds=scenario.seconds)
    raw_rate = _median([_rate(raw_before), _rate(raw_after)])
    rate = _rate(ep)
    row: dict[str, Any] = {
        "scenario": scenario.name, "seed": seed, "seconds": scenario.seconds, "n_steps": ep.n_steps,
        "lost": ep.terminated, "reason": ep.reason,
        "attenuation": attenuation(ep) if ep.n_steps >= 1 else float("nan"),
        "roll_rmse_settled": tracking_metrics(ep.state, ep.reference, ep.applied_action, ACTION_LIMITS_DEG)["roll_rmse_settled"],
    }  # fmt: skip
    score_theta = _parameter_score(ep, scenario.noise_cov)
    row.update({k: score_theta[k] for k in ("n_determined", "within_3crb", "crb_median_pct")})
    row.update(steps_per_s=rate, raw_steps_per_s=raw_rate, speed_ratio=rate / raw_rate)
    return row


def score(
    wrapper_factory: WrapperFactory,
    *,
    scenarios: str | Sequence[Scenario] = "standard",
    seeds: Sequence[int] = DEFAULT_SEEDS,
    label: str | None = None,
) -> ScoreTable:
    """Fly an estimator wrapper on every scenario x seed of a set and score each flight.

    Each flight is :func:`benchmarks.harness.run_episode` with the seed's LQR acting on the
    wrapper's ``info["x_hat"]``, a fresh ``wrapper_factory(gym.make("F16Lateral-v0", ...))`` per
    flight and ``reset(seed=seed)``. Before anything is flown the wrapper is built once and
    stepped for 1 s to check its output contract (and compile what it compiles, so that no timed
    flight pays for it). Every column but :data:`TIMING_COLUMNS` is a function of the wrapper,
    the scenarios and the seeds only.

    Parameters
    ----------
    wrapper_factory : callable ``env -> wrapped env``
        Builds the estimator wrapper around the env, e.g. ``lambda env: CLOEWrapper(env,
        case="E")``. The wrapper must have the output contract of
        :class:`estimators.EstimatorWrapper` (``info["x_hat"]`` of shape (4,) from ``reset`` and
        ``step``; ``info["theta_hat"]`` of shape (22,), Table II order, to be scored on the
        parameters; a Dict observation with ``"x_hat"`` and ``"reference"`` or a flat Box).
    scenarios : str or sequence of Scenario, default "standard"
        A key of :data:`SCENARIO_SETS`, or the user's own scenarios.
    seeds : sequence of int, default (0, 1, 2)
        Seeds of the flights (noise, initial state, the random reference's levels, excitation).
    label : str, optional
        Name of the wrapper in the table (default the factory's ``__qualname__`` or ``repr``).

    Returns
    -------
    ScoreTable
        One row per scenario x seed (:data:`COLUMNS`).

    Raises
    ------
    TypeError
        If ``wrapper_factory`` is not callable or does not return a ``gymnasium.Env``, ``seeds``
        is not a sequence or ``scenarios`` holds something other than :class:`Scenario`.
    ValueError
        If ``scenarios`` names an unknown set or is empty, ``seeds`` is empty, negative or
        repeated, or the wrapper breaks the output contract (no ``info["x_hat"]`` of shape (4,),
        or an observation space that is neither the Dict nor the flat Box).

    Examples
    --------
    >>> from estimators import LowPassWrapper
    >>> quick = [Scenario(name="square-1s", seconds=1.0)]
    >>> table = score(lambda env: LowPassWrapper(env), scenarios=quick, seeds=[0])
    >>> row = table.rows[0]
    >>> row["n_steps"], row["lost"], bool(row["attenuation"] < 1.0), math.isnan(row["within_3crb"])
    (100, False, True, True)
    """
    if not callable(wrapper_factory):
        raise TypeError(f"`wrapper_factory` must be a callable env -> wrapped env, got {type(wrapper_factory).__name__}")
    set_name, version, chosen = _resolve_scenarios(scenarios)
    seed_tuple = _resolve_seeds(seeds)
    if label is None:
        label = getattr(wrapper_factory, "__qualname__", None) or repr(wrapper_factory)
    _check_contract(wrapper_factory, chosen[0], seed_tuple[0])
    run_episode(None, env_kwargs=chosen[0].env_kwargs, seed=seed_tuple[0], seconds=PROBE_STEPS * DT)  # warm the raw env too
    rows = []
    for scenario in chosen:
        for seed in seed_tuple:
            row = {"wrapper": label, "scenario_set": set_name, "scenario_version": version}
            row.update(_fly(wrapper_factory, scenario, seed))
            rows.append({k: row[k] for k in COLUMNS})
    return ScoreTable(rows=rows, wrapper=label, scenario_set=set_name, scenario_version=version, seeds=seed_tuple, scenarios=chosen)


# ---- the command line -------------------------------------------------------------------------------


def _load_factory(spec: str, kwargs: dict[str, Any]) -> WrapperFactory:
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"`--wrapper` must be 'module:attr' (e.g. 'estimators:CLOEWrapper'), got {spec!r}")
    target: Any = importlib.import_module(module_name)
    for part in attr.split("."):
        target = getattr(target, part)
    if not callable(target):
        raise TypeError(f"`--wrapper` {spec!r} must name a callable env -> wrapped env, got {type(target).__name__}")
    return partial(target, **kwargs) if kwargs else target


def _stem(spec: str, kwargs: dict[str, Any]) -> str:
    text = spec.split(":")[-1] + "".join(f"_{k}-{v}" for k, v in kwargs.items())
    return re.sub(r"[^A-Za-z0-9_.-]+", "", text.replace(" ", ""))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``f16-cloe bench score``.

    Parameters
    ----------
    argv : sequence of str, optional
        ``--wrapper module:attr [--wrapper-kwargs JSON] [--scenarios NAME] [--seeds S ...]
        [--out DIR] [--per-flight]``. The markdown goes to stdout and, with ``--out``, to
        ``DIR/<attr>[_<key>-<value>...].md`` (with the command line on top) and its rows to the
        ``.csv`` beside it.

    Returns
    -------
    int
        0 on success (argparse exits with 2 on a usage error).

    Raises
    ------
    ValueError
        If ``--wrapper`` is not ``module:attr`` or ``--wrapper-kwargs`` is not a JSON object.
    """
    args_in = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="f16-cloe bench score", description="Score an estimator wrapper on a fixed, versioned scenario set.")
    ap.add_argument("--wrapper", required=True, help="module:attr of a callable env -> wrapped env (e.g. estimators:CLOEWrapper)")
    ap.add_argument("--wrapper-kwargs", default="{}", help='JSON object of keyword arguments (e.g. \'{"case": "E"}\')')
    ap.add_argument("--scenarios", default="standard", choices=list(SCENARIO_SETS))
    ap.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    ap.add_argument("--out", default=None, help="folder for the .md and .csv (default: print only)")
    ap.add_argument("--per-flight", action="store_true", help="add a table with one line per flight")
    args = ap.parse_args(args_in)
    kwargs = json.loads(args.wrapper_kwargs)
    if not isinstance(kwargs, dict):
        raise ValueError(f"`--wrapper-kwargs` must be a JSON object, got {args.wrapper_kwargs!r}")
    label = args.wrapper + (f" {json.dumps(kwargs)}" if kwargs else "")
    table = score(_load_factory(args.wrapper, kwargs), scenarios=args.scenarios, seeds=args.seeds, label=label)
    text = table.to_markdown(per_flight=args.per_flight)
    print(text, end="")
    if args.out is not None:
        env = " ".join(f"{k}={os.environ[k]}" for k in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS") if k in os.environ)
        command = " ".join(filter(None, [env, "f16-cloe bench score", shlex.join(args_in)]))
        machine = f"{machine_line()}, one process"
        out = Path(args.out)
        stem = _stem(args.wrapper, kwargs)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{stem}.md").write_text(f"Command: `{command}`\n\nMachine: {machine}.\n\n{text}")
        table.to_csv(out / f"{stem}.csv")
    return 0
