"""``f16-cloe study``: the estimator under varied controllers and excitation (issue #12).

``f16-cloe study [--quick] [--out DIR] [--workers N] [--backend local|ray] [--address ADDR]
[--policy RUN_DIR] [--seconds S]`` flies the study's runs, each a closed-loop 100 s flight of
``CLOEWrapper(gym.make("F16Lateral-v0", noise_cov=R), case=...)`` flown by
:func:`benchmarks.harness.run_episode`, and scores each one (:func:`fly_study_run`). The plan
(:func:`plan`) is a union of slices, one per question, not a full factorial:

``controllers``
    the seed's LQR (``lqr``, gain ``K_SEED``); LQRs from the CARE (``lqr_care``: Q = diag(1, 100,
    1, 1), R = 0.01 I; ``lqr_fast``: 10 Q; ``lqr_slow``: 0.1 Q), each on ``z`` and on ``x_hat``,
    with the default excitation (3 deg multi-sine); the deliberately slow ``lqr_loose`` (0.01 Q)
    with the largest tau (6 deg), the loop that lets the aircraft move most; the estimator's
    ``identify="global"`` preset under the seed's LQR; and, with ``--policy``, a trained SB3 agent.
``excitation``
    the seed's LQR on ``x_hat`` and on ``z``: tau off, and multi-sine, PRBS and the seed's
    exp-sine at 0.5, 1.5, 3 and 6 deg (peak, on each surface).
``site``
    tau on the measurement, cases A-D (their parameters are not Table II's: their rows have
    attenuation and tracking, the CRB columns blank), the default 0.02 rad (1.15 deg).
``design``
    at the pooled RMS deflection of the default 3 deg multi-sine (1.57 deg): the designed tau
    (:func:`estimators.input_design.design`), a multi-sine and a PRBS tuned for the same budget
    (:func:`~estimators.input_design.tune_multisine`, :func:`~estimators.input_design.tune_prbs`),
    the default multi-sine and tau off, on seeds and noise draws the design never saw (each signal
    is searched at the noise level it flies, with CLOE in the loop, on seeds 1000-1007
    (:data:`SEARCH_SEEDS`); the study flies the env on
    seeds 0-19), with the seed's LQR on ``x_hat``.

Every slice at R = 0.01, 0.1, 0.5 I and 5 seeds (the design slice 20). Runs are independent tasks
(:func:`benchmarks.task_pool.run_tasks`: here, a process pool, or a Ray cluster), written to
``study.csv`` as they arrive (:func:`fly_missing`); a re-run skips the runs already there at its
flight length and keeps every other row. ``report.md`` and the figures
(:mod:`benchmarks.study_report`, on the rows of that flight length) are rewritten at the end, and
at any time by ``f16-cloe study --report-only``. A folder holds one kind of search: a ``--quick``
study refuses a folder whose ``designs.json`` holds full searches, and the reverse.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import datetime as _dt
import itertools
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Final, Sequence

import gymnasium as gym
import numpy as np

from benchmarks.csv_rows import read_csv, write_csv, write_text
from benchmarks.harness import attenuation, run_episode
from benchmarks.identification_grid import crb_up_to
from benchmarks.task_pool import add_pool_arguments, check_pool_arguments, run_tasks
from estimators import CLOEWrapper
from estimators.excitation import PRBS, Excitation, ExpSine, MultiSine, NoExcitation
from estimators.input_design import DesignResult, at_rms, design, information_cost, pooled_rms, tune_multisine, tune_prbs
from estimators.metrics import determined_within_crb
from f16_env.model import ACTION_LIMITS_DEG, K_SEED, THETA_TRUE
from f16_env.tracking import tracking_metrics

__all__ = [
    "StudyRun",
    "FIELDS",
    "CONTROLLERS",
    "EXCITATIONS",
    "DESIGNED",
    "controller_gain",
    "make_excitation",
    "budget_rms_deg",
    "plan",
    "runs_over",
    "noise_key",
    "searched_as_here",
    "make_designs",
    "fly_study_run",
    "read_rows",
    "fly_missing",
    "run_study",
    "main",
]

SECONDS: Final = 100.0  # s per flight
NOISE_LEVELS: Final = (0.01, 0.1, 0.5)  # R = c I
SEEDS: Final = tuple(range(5))
DESIGN_SLICE_SEEDS: Final = tuple(range(20))
AMPLITUDES_DEG: Final = (0.5, 1.5, 3.0, 6.0)
DEFAULT_AMPLITUDE_DEG: Final = 3.0  # CLOEWrapper's default multi-sine on the surfaces
MEASUREMENT_AMPLITUDE_DEG: Final = float(np.rad2deg(0.02))  # its default on the measurement (0.02 rad)
LOOSE_AMPLITUDE_DEG: Final = 6.0
Q_CARE: Final = np.diag([1.0, 100.0, 1.0, 1.0])  # LQRPolicy.from_model's default weights
R_CARE: Final = 0.01 * np.eye(2)
CONTROLLERS: Final = {  # name -> scale of Q_CARE (None: not from the CARE)
    "lqr": None, "lqr_care": 1.0, "lqr_fast": 10.0, "lqr_slow": 0.1, "lqr_loose": 0.01, "sb3": None,
}  # fmt: skip
DESIGNED: Final = ("designed", "tuned_multisine", "tuned_prbs")  # signals found at the study's start
EXCITATIONS: Final = ("off", "multisine", "prbs", "exp_sine") + DESIGNED
ESTIMATORS: Final = {"cloe": "recursive", "cloe_global": "global"}  # name -> CLOEWrapper's identify
# the band of CLOEWrapper's default multi-sine (estimators.cloe_wrapper.default_excitation)
MULTISINE_BAND: Final = {"f_min": 0.1, "f_max": 3.0, "period": 10.0}
PRBS_CLOCK_S: Final = 0.2
# The searches fly the env with CLOE in the loop, on 8 noise draws of their own: the model's loop
# (the LQR on x + 0.1 omega) misses that tau changes how noisy x_hat is (BENCHMARKS.md §12).
DESIGN_LOOP: Final = "cloe"
SEARCH_SEEDS: Final = tuple(range(1000, 1008))


@dataclass(frozen=True)
class StudyRun:
    """One run of the study: its configuration (the CSV's first nine columns, the resume key).

    Parameters
    ----------
    controller : str
        A key of :data:`CONTROLLERS`.
    acts_on : {"z", "x_hat"}
        What the controller reads: the raw measurement or CLOE's estimate.
    estimator : str
        A key of :data:`ESTIMATORS` (``"cloe"``, ``"cloe_global"``).
    case : str
        CLOE's case, ``"A"``-``"E"``.
    excitation : str
        One of :data:`EXCITATIONS`.
    amplitude_deg : float
        Peak of tau per channel, deg; for :data:`DESIGNED` signals, the default multi-sine whose
        pooled RMS is the budget.
    site : {"input", "measurement"}
        Where tau is added (case E: the surfaces).
    noise : float
        R = ``noise`` I.
    seed : int
        The reset's seed.
    """

    controller: str
    acts_on: str  # "z" or "x_hat"
    estimator: str
    case: str
    excitation: str
    amplitude_deg: float  # peak per channel; for DESIGNED, the default multi-sine whose RMS is the budget
    site: str  # "input" (case E) or "measurement" (cases A-D)
    noise: float
    seed: int

    def key(self) -> tuple:
        """The resume key: the nine fields in order."""
        return dataclasses.astuple(self)


FIELDS: Final = {
    "controller": str, "acts_on": str, "estimator": str, "case": str, "excitation": str, "amplitude_deg": float,
    "site": str, "noise": float, "seed": int, "attenuation": float, "within_3crb": float, "n_determined": int,
    "crb_median_pct": float, "info_cost": float, "crb_median_det_pct": float, "roll_rmse": float,
    "roll_rmse_settled": float, "surface_rate_rms_deg": float, "saturation_fraction": float, "lost": "bool",
    "reason": str, "n_steps": int, "tau_rms_deg": float, "seconds": float, "wall_s": float,
}  # fmt: skip
_KEY_FIELDS: Final = tuple(f.name for f in dataclasses.fields(StudyRun))


def controller_gain(name: str) -> np.ndarray:
    """The LQR gain (2, 4) of a named controller (deg per rad, rad/s).

    Parameters
    ----------
    name : str
        ``"lqr"`` (the seed's ``K_SEED``) or an LQR from the CARE of :data:`CONTROLLERS`.

    Raises
    ------
    ValueError
        If ``name`` is not an LQR of :data:`CONTROLLERS`.
    """
    from agents.lqr import LQRPolicy

    if name == "lqr":
        return np.array(K_SEED)
    scale = CONTROLLERS.get(name)
    if scale is None:
        raise ValueError(f"`name` must be one of {[c for c, s in CONTROLLERS.items() if s is not None or c == 'lqr']}, got {name!r}")
    return LQRPolicy.from_model(Q=scale * Q_CARE, R=R_CARE).K


@functools.lru_cache(maxsize=32)
def budget_rms_deg(amplitude_deg: float) -> float:
    """The deflection budget of a designed signal: the pooled RMS (deg) of the default multi-sine at this peak.

    Parameters
    ----------
    amplitude_deg : float
        The multi-sine's peak on each surface, deg (3 deg: 1.567 deg RMS).
    """
    return pooled_rms(MultiSine(2, amplitude=amplitude_deg, **MULTISINE_BAND), seconds=SECONDS)


def make_excitation(name: str, amplitude_deg: float, site: str, designs: dict[str, dict] | None = None, noise: float = 0.1) -> Excitation:
    """Build a run's tau: ``name`` at ``amplitude_deg`` on the ``site``.

    On the surfaces (``site="input"``) tau is in deg; on the measurement each of the four states
    gets ``amplitude_deg`` converted to rad (rad/s). The multi-sine has the default band
    (0.1-3 Hz), the PRBS a 0.2 s clock, the exp-sine its default frequencies. A designed signal
    (:data:`DESIGNED`) is read from ``designs`` (the one searched at ``noise``) and scaled to the
    pooled RMS of the default multi-sine at ``amplitude_deg``.

    Parameters
    ----------
    name : str
        One of :data:`EXCITATIONS`.
    amplitude_deg : float
        Peak per channel, deg (the budget's multi-sine for a designed signal).
    site : {"input", "measurement"}
        Where tau is added.
    designs : dict, optional
        :func:`make_designs`'s signals.
    noise : float
        The run's R = ``noise`` I (which designed signal).

    Raises
    ------
    ValueError
        If ``name``, ``site`` or ``amplitude_deg`` is invalid, or a designed signal is not in ``designs``.
    """
    if site not in ("input", "measurement"):
        raise ValueError(f"`site` must be 'input' or 'measurement', got {site!r}")
    if not (np.isfinite(amplitude_deg) and amplitude_deg >= 0):
        raise ValueError(f"`amplitude_deg` must be a finite number >= 0, got {amplitude_deg!r}")
    dim = 2 if site == "input" else 4
    amplitude = amplitude_deg if site == "input" else np.deg2rad(amplitude_deg)
    if name == "off":
        return NoExcitation(dim)
    if name == "multisine":
        return MultiSine(dim, amplitude=amplitude, **MULTISINE_BAND)
    if name == "prbs":
        return PRBS(dim, amplitude=amplitude, clock_period=PRBS_CLOCK_S)
    if name == "exp_sine":
        return ExpSine(dim, amplitude=amplitude)
    if name in DESIGNED:
        if site != "input":
            raise ValueError(f"`site` must be 'input' for the designed signal {name!r}, got {site!r}")
        found = (designs or {}).get(noise_key(noise), {}).get(name)
        if found is None:
            raise ValueError(f"the designed signal {name!r} for R = {noise:g} is not in `designs` (see make_designs)")
        return at_rms(DesignResult.build(found["parameters"]), budget_rms_deg(amplitude_deg), seconds=SECONDS)
    raise ValueError(f"`name` must be one of {list(EXCITATIONS)}, got {name!r}")


def runs_over(
    controllers: Sequence[str],
    acts_on: Sequence[str],
    estimators: Sequence[str],
    cases: Sequence[str],
    excitations: Sequence[str],
    amplitudes: Sequence[float],
    noise: Sequence[float],
    seeds: Sequence[int],
) -> list[StudyRun]:
    """Every combination of the axes, as runs (tau off has amplitude 0; cases A-D have tau on the measurement).

    Parameters
    ----------
    controllers, acts_on, estimators, cases, excitations, amplitudes, noise, seeds : sequence
        The values of each of :class:`StudyRun`'s fields but ``site`` (which follows the case).

    Returns
    -------
    list of StudyRun
        In the order of :func:`itertools.product` over the axes as given.
    """
    out = []
    for c, a, e, case, x, amp, r, s in itertools.product(controllers, acts_on, estimators, cases, excitations, amplitudes, noise, seeds):
        site = "input" if case == "E" else "measurement"
        out.append(StudyRun(c, a, e, case, x, 0.0 if x == "off" else float(amp), site, float(r), int(s)))
    return out


def plan(*, quick: bool = False, policy: bool = False) -> list[StudyRun]:
    """The study's runs (module docstring), without repeats, in seed order.

    Parameters
    ----------
    quick : bool
        The smoke plan: one noise level, one seed, each slice touched once (``--quick``).
    policy : bool
        Include the SB3 agent (``--policy``).

    Returns
    -------
    list of StudyRun
    """
    noise, seeds, design_seeds = ((0.1,), (0,), (0,)) if quick else (NOISE_LEVELS, SEEDS, DESIGN_SLICE_SEEDS)
    amplitudes = (DEFAULT_AMPLITUDE_DEG,) if quick else AMPLITUDES_DEG
    both, d = ("z", "x_hat"), DEFAULT_AMPLITUDE_DEG
    lqrs = ("lqr", "lqr_slow") if quick else ("lqr", "lqr_care", "lqr_fast", "lqr_slow")
    runs = runs_over(lqrs, both, ("cloe",), ("E",), ("multisine",), (d,), noise, seeds)
    runs += runs_over(("lqr_loose",), both, ("cloe",), ("E",), ("multisine",), (LOOSE_AMPLITUDE_DEG,), noise, seeds)
    runs += runs_over(("lqr",), both, ("cloe_global",), ("E",), ("multisine",), (d,), noise, seeds)
    if policy:
        runs += runs_over(("sb3",), both, ("cloe",), ("E",), ("multisine",), (d,), noise, seeds)
    runs += runs_over(("lqr",), both, ("cloe",), ("E",), ("off",), (0.0,), noise, seeds)
    runs += runs_over(("lqr",), both, ("cloe",), ("E",), ("multisine", "prbs", "exp_sine"), amplitudes, noise, seeds)
    runs += runs_over(("lqr",), ("x_hat",), ("cloe",), ("A", "B", "C", "D"), ("multisine",), (MEASUREMENT_AMPLITUDE_DEG,), noise, seeds)
    runs += runs_over(("lqr",), ("x_hat",), ("cloe",), ("E",), ("off", "multisine") + DESIGNED, (d,), noise, design_seeds)
    unique = list(dict.fromkeys(runs))
    return sorted(unique, key=lambda r: r.seed)  # every cell gets its first seed before any its second


# ---- the designed signals ----------------------------------------------------------------------------
def noise_key(noise: float) -> str:
    """The key of a noise level in ``designs.json`` (``0.1`` -> ``"0.1"``).

    Parameters
    ----------
    noise : float
        R = ``noise`` I.

    Returns
    -------
    str
    """
    return f"{float(noise):g}"


def searched_as_here(record: dict, *, quick: bool = False, amplitude_deg: float = DEFAULT_AMPLITUDE_DEG) -> bool:
    """Whether a record of ``designs.json`` was searched the way this code searches (the same
    loop and budget, and a full search unless ``quick``): a record that is not must be searched again.

    Parameters
    ----------
    record : dict
        One signal's record (``{}`` where there is none).
    quick : bool
        Whether the smoke plan's few-candidate search is what is wanted.
    amplitude_deg : float
        The budget: the default multi-sine's peak whose pooled RMS the search was held to
        (:func:`budget_rms_deg`; the study's 3 deg unless a budget sweep asks for another).

    Returns
    -------
    bool
    """
    return record.get("quick") == quick and record.get("loop") == DESIGN_LOOP and _at_budget(record, amplitude_deg)


def _budget_of(record: dict) -> float:
    """The pooled RMS (deg) a search record was held to (one without a budget: the study's)."""
    return record.get("budget_rms_deg", budget_rms_deg(DEFAULT_AMPLITUDE_DEG))


def _at_budget(record: dict, amplitude_deg: float) -> bool:
    """Whether a search record was held to the budget of ``amplitude_deg``."""
    budget = budget_rms_deg(amplitude_deg)
    return abs(_budget_of(record) - budget) <= 1e-9 * budget


def _search(args: tuple[str, float, bool, float]) -> dict[str, Any]:
    """One search of :func:`make_designs` (a task: the nine searches run in parallel)."""
    name, noise, quick, amplitude_deg = args
    budget = budget_rms_deg(amplitude_deg)
    common: dict[str, Any] = {"budget_rms_deg": budget, "noise_cov": noise, "loop": DESIGN_LOOP, "seeds": SEARCH_SEEDS}
    if quick:
        common.update(seconds=12.0, seeds=(1000,))
    small = {"designed": {"max_evaluations": 3}, "tuned_multisine": {"bands": ((0.1, 3.0),), "aileron_shares": (0.5,)},
             "tuned_prbs": {"clock_periods": (0.2,), "aileron_shares": (0.5,)}}[name] if quick else {}  # fmt: skip
    search = {"designed": design, "tuned_multisine": tune_multisine, "tuned_prbs": tune_prbs}[name]
    t0 = time.perf_counter()
    res = search(**common, **small)
    return {
        "parameters": res.parameters, "cost": res.score.cost, "n_determined": res.score.n_determined,
        "crb_median_pct": res.score.crb_median_pct, "roll_rmse_settled": res.score.roll_rmse_settled,
        "baseline_cost": res.baseline.cost, "baseline_roll_rmse_settled": res.baseline.roll_rmse_settled,
        "n_evaluations": res.n_evaluations, "budget_rms_deg": budget, "quick": quick, "loop": DESIGN_LOOP,
        "seeds": list(common["seeds"]), "wall_s": time.perf_counter() - t0,
    }  # fmt: skip


def make_designs(
    out_dir: str | Path,
    *,
    noise_levels: Sequence[float] = NOISE_LEVELS,
    quick: bool = False,
    amplitude_deg: float = DEFAULT_AMPLITUDE_DEG,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    log: Callable[[str], None] = functools.partial(print, flush=True),
) -> dict[str, dict[str, dict]]:
    """The designed and tuned signals at a multi-sine's budget, one set per noise level.

    Each signal is searched at the noise level it will fly, on the env with CLOE in the loop (the
    seed's LQR on its ``x_hat``, :data:`DESIGN_LOOP`) and noise draws of its own
    (:data:`SEARCH_SEEDS`, never flown by the study), cached in ``designs.json``
    and read back by every later start, so a resumed study flies the same signals; only
    missing searches run (in parallel, as tasks). ``quick`` searches a few candidates on 12 s
    flights (a smoke test).

    Parameters
    ----------
    out_dir : str or Path
        The study's folder.
    noise_levels : sequence of float
        The noise levels to design for.
    quick : bool
        The smoke searches.
    amplitude_deg : float
        The budget: the pooled RMS of the default multi-sine at this peak (:func:`budget_rms_deg`;
        the study's 3 deg, 1.567 deg RMS). A folder holds searches at one budget.
    workers, backend, address
        Where the searches run (:func:`benchmarks.task_pool.run_tasks`).
    log : callable
        Receives a line per search.

    Returns
    -------
    dict
        Noise level (``f"{R:g}"``) -> name -> ``{"parameters", "cost", "n_determined",
        "crb_median_pct", "roll_rmse_settled", "baseline_cost", "n_evaluations", "quick", ...}``.

    Raises
    ------
    ValueError
        If ``designs.json`` holds current searches of the other kind (quick against full) or at
        another budget.
    """
    if not (np.isfinite(amplitude_deg) and amplitude_deg > 0):
        raise ValueError(f"`amplitude_deg` must be a finite number > 0, got {amplitude_deg!r}")
    path = Path(out_dir) / "designs.json"
    designs: dict[str, dict[str, dict]] = json.loads(path.read_text()) if path.exists() else {}
    # A folder holds one kind of search: a quick study must not mix with (or replace) a full one's minutes of
    # searches, nor the reverse. Records of an older loop are stale either way and are searched again.
    other = [f"{name} at R = {key}" for key, named in designs.items() for name, record in named.items()
             if searched_as_here(record, quick=not quick, amplitude_deg=amplitude_deg)]  # fmt: skip
    if other:
        raise ValueError(f"`out_dir` {str(out_dir)!r} holds {'full' if quick else 'quick'} searches in designs.json ({', '.join(other)}); "
                         f"a folder holds one kind: use another `out_dir` for a {'quick' if quick else 'full'} study")  # fmt: skip
    budget = budget_rms_deg(amplitude_deg)
    elsewhere = sorted({f"{_budget_of(record):.3f} deg" for named in designs.values() for record in named.values()
                        if record.get("loop") == DESIGN_LOOP and not _at_budget(record, amplitude_deg)})  # fmt: skip
    if elsewhere:
        raise ValueError(f"`out_dir` {str(out_dir)!r} holds searches at another budget ({', '.join(elsewhere)} RMS) than "
                         f"`amplitude_deg` = {amplitude_deg:g} gives ({budget:.3f} deg RMS): use another `out_dir`")  # fmt: skip
    todo = [(name, float(r), quick, float(amplitude_deg)) for r in noise_levels for name in DESIGNED
            if not searched_as_here(designs.get(noise_key(r), {}).get(name, {}), quick=quick, amplitude_deg=amplitude_deg)]  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    for (name, noise, _, _), record in run_tasks(_search, todo, workers=min(workers, max(len(todo), 1)), backend=backend, address=address):
        designs.setdefault(noise_key(noise), {})[name] = record
        write_text(path, json.dumps(designs, indent=1))
        log(f"{name} at R={noise:g}: criterion {record['cost']:.3f} % (tau off {record['baseline_cost']:.3f}), "
            f"{record['n_evaluations']} candidates, {record['wall_s']:.0f} s")  # fmt: skip
    return designs


# ---- one run -----------------------------------------------------------------------------------------
def _run_folder(policy: str | Path) -> Path:
    """The ``f16-cloe train`` folder of ``policy`` (the folder, or its ``model.zip``)."""
    path = Path(policy)
    return path.parent if path.suffix == ".zip" else path


class _AgentPolicy:
    """A trained SB3 agent from a ``f16-cloe train`` folder, acting on ``[x, x_d]`` (the first 8 entries)."""

    def __init__(self, run_dir: str | Path) -> None:
        from agents.training import load_agent, load_normalizer

        run_dir = _run_folder(run_dir)
        if not (run_dir / "run.json").exists():
            raise ValueError(f"`policy` must be a run folder of `f16-cloe train` (with run.json), got {str(run_dir)!r}")
        cfg = json.loads((run_dir / "run.json").read_text())
        self.model = load_agent(cfg["algo"], run_dir / "model.zip")
        self.normalizer = load_normalizer(run_dir / "vecnormalize.pkl")
        n_obs = int(np.prod(self.model.observation_space.shape))
        if n_obs != 8:
            raise ValueError(f"the agent in {str(run_dir)!r} observes {n_obs} entries; the study flies agents that observe [x, x_d] (8), e.g. --obs raw or cloe")
        self.state, self.start = None, np.ones(1, dtype=bool)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """SB3-style ``predict`` on one observation (the recurrent state is kept here)."""
        obs = np.asarray(observation, dtype=np.float32)[..., :8].reshape(1, 8)
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        action, self.state = self.model.predict(obs, state=self.state, episode_start=self.start, deterministic=True)
        self.start = np.zeros(1, dtype=bool)
        return action[0], None


def fly_study_run(run: StudyRun, *, designs: dict[str, dict] | None = None, seconds: float = SECONDS, policy: str | None = None) -> dict[str, Any]:
    """Fly one run and score it (the columns of :data:`FIELDS`).

    Scores: ``attenuation`` (second half, :func:`benchmarks.harness.attenuation`); for case E the
    final ``theta_hat`` against the CRB of the flight's data (:func:`benchmarks.identification_grid.crb_up_to`):
    ``within_3crb`` of the ``n_determined`` parameters (CRB under 30 %), ``crb_median_pct`` (all 22),
    the criterion ``info_cost`` (D.1 of :mod:`estimators.input_design`) and the determined ones'
    median ``crb_median_det_pct``; the tracking (:func:`f16_env.tracking.tracking_metrics`);
    ``lost`` and its ``reason``; tau's pooled RMS in deg.

    Parameters
    ----------
    run : StudyRun
        The configuration.
    designs : dict, optional
        :func:`make_designs`'s signals (for a designed excitation).
    seconds : float
        Flight length, s.
    policy : str, optional
        The ``f16-cloe train`` folder of the ``sb3`` controller.

    Raises
    ------
    ValueError
        If the run names an unknown controller, estimator or case, or ``sb3`` without ``policy``.
    """
    if run.acts_on not in ("z", "x_hat"):
        raise ValueError(f"`acts_on` must be 'z' or 'x_hat', got {run.acts_on!r}")
    if run.estimator not in ESTIMATORS:
        raise ValueError(f"`estimator` must be one of {list(ESTIMATORS)}, got {run.estimator!r}")
    if run.controller == "sb3":
        if policy is None:
            raise ValueError("the `sb3` controller needs `policy` (a `f16-cloe train` folder)")
        agent: Any = _AgentPolicy(policy)
    else:
        from agents.lqr import LQRPolicy

        agent = LQRPolicy(controller_gain(run.controller))
    excitation = make_excitation(run.excitation, run.amplitude_deg, run.site, designs, run.noise)

    def make(env: gym.Env) -> gym.Env:
        return CLOEWrapper(env, case=run.case, excitation=excitation, identify=ESTIMATORS[run.estimator], observation="flat")

    t0 = time.perf_counter()
    ep = run_episode(make, env_kwargs={"noise_cov": run.noise}, seed=run.seed, seconds=seconds,
                     controller="estimate" if run.acts_on == "x_hat" else "measurement", policy=agent)  # fmt: skip
    row: dict[str, Any] = dataclasses.asdict(run)
    row.update(attenuation=attenuation(ep), lost=ep.terminated, reason=ep.reason, n_steps=ep.n_steps, seconds=float(seconds))
    row.update({k: v for k, v in tracking_metrics(ep.state, ep.reference, ep.applied_action, ACTION_LIMITS_DEG).items() if k in FIELDS})
    nan = float("nan")
    row.update(within_3crb=nan, n_determined=0, crb_median_pct=nan, info_cost=nan, crb_median_det_pct=nan)
    if run.case == "E" and ep.theta_hat is not None and ep.n_steps >= 1:
        k = ep.n_steps
        crb = crb_up_to(ep, k, noise_cov=run.noise)
        det = determined_within_crb(ep.theta_hat[k], crb.std[: THETA_TRUE.size], THETA_TRUE)
        cost, _, median = information_cost(crb.relative_std_pct[: THETA_TRUE.size])
        row.update(within_3crb=det["within_3crb"], n_determined=det["n_determined"], crb_median_pct=det["crb_median_pct"],
                   info_cost=cost, crb_median_det_pct=median)  # fmt: skip
    tau = ep.extra.get("tau")
    tau_deg = np.zeros(1) if tau is None else (tau if run.site == "input" else np.rad2deg(tau))
    row["tau_rms_deg"] = float(np.sqrt(np.mean(tau_deg**2)))
    row["wall_s"] = time.perf_counter() - t0
    return row


def _task(args: tuple) -> dict[str, Any]:
    run, designs, seconds, policy = args
    return fly_study_run(run, designs=designs, seconds=seconds, policy=policy)


# ---- the study ---------------------------------------------------------------------------------------
def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """Read ``study.csv`` back (complete rows only), with the types of :data:`FIELDS`.

    Parameters
    ----------
    path : str or Path
        The CSV (missing: no rows).

    Returns
    -------
    list of dict
        One per complete row, in the file's order.
    """
    return read_csv(path, FIELDS)


def _key(row: dict[str, Any]) -> tuple:
    return tuple(row[f] for f in _KEY_FIELDS)


def fly_missing(
    csv_path: str | Path,
    runs: Sequence[StudyRun],
    *,
    designs: dict[str, dict] | None = None,
    seconds: float = SECONDS,
    policy: str | None = None,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    on_start: Callable[[int, int], None] | None = None,
    on_row: Callable[[int, int, StudyRun, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Fly the runs not yet in ``csv_path`` at this flight length, adding each row as it arrives.

    Every row already in the file stays, those of other flight lengths and other plans included:
    a rerun with another ``seconds`` adds to the file instead of erasing it. The file holds
    complete rows at every moment, so an interrupted call resumes where it stopped.

    Parameters
    ----------
    csv_path : str or Path
        The rows' CSV (the columns of :data:`FIELDS`; created).
    runs : sequence of StudyRun
        The runs wanted (one flight each, however often a run is listed).
    designs : dict, optional
        :func:`make_designs`'s signals (for designed excitations).
    seconds : float
        Flight length, s: a row counts as done only at this length.
    policy : str, optional
        The ``f16-cloe train`` folder of the ``sb3`` controller.
    workers, backend, address
        Where the runs go (:func:`benchmarks.task_pool.run_tasks`).
    on_start : callable, optional
        Called once as ``on_start(n_done, n_todo)`` before the first flight.
    on_row : callable, optional
        Called as ``on_row(i, n_todo, run, row)`` after each flight's row is on disk.

    Returns
    -------
    list of dict
        The file's rows of this flight length, flown before and now, in the file's order (rows
        of runs not in ``runs`` included: the report shows what the folder holds).

    Raises
    ------
    ValueError
        If ``seconds`` is not positive.
    """
    seconds = _positive_seconds(seconds)
    runs = list(dict.fromkeys(runs))  # a run asked for twice is flown once
    rows = read_rows(csv_path)
    done = {_key(r) for r in rows if r["seconds"] == seconds}
    todo = [r for r in runs if r.key() not in done]
    if on_start is not None:
        on_start(len(runs) - len(todo), len(todo))
    tasks = [(run, designs, seconds, policy) for run in todo]
    for i, (task, row) in enumerate(run_tasks(_task, tasks, workers=workers, backend=backend, address=address), 1):
        rows.append(row)
        write_csv(csv_path, rows, FIELDS)  # complete rows only, at every moment
        if on_row is not None:
            on_row(i, len(todo), task[0], row)
    return [r for r in rows if r["seconds"] == seconds]


def _positive_seconds(seconds: float) -> float:
    """A flight length as a float, or ``ValueError`` naming ``seconds``."""
    seconds = float(seconds)
    if not seconds > 0:
        raise ValueError(f"`seconds` must be positive, got {seconds!r}")
    return seconds


def _flight_seconds(seconds: float | None, quick: bool) -> float:
    """The flight length asked for (default 100 s; 12 s with ``quick``), checked."""
    return _positive_seconds(seconds if seconds is not None else (12.0 if quick else SECONDS))


def _progress(total: int, initial: int) -> Any:
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm comes with the `rl` extra; without it, one line per run
        return None
    return tqdm(total=total, initial=initial, unit="run", desc="study", dynamic_ncols=True)


def run_study(
    out_dir: str | Path,
    *,
    quick: bool = False,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    policy: str | None = None,
    seconds: float | None = None,
    progress: bool = True,
    log: Callable[[str], None] = functools.partial(print, flush=True),
) -> list[dict[str, Any]]:
    """Fly the runs of :func:`plan` not yet in ``out_dir/study.csv``; write rows, report and figures.

    Parameters
    ----------
    out_dir : str or Path
        Folder of ``study.csv``, ``designs.json``, ``report.md`` and the figures (created).
    quick : bool
        The smoke plan on 12 s flights.
    workers : int
        Parallel runs.
    backend : {"local", "ray"}
        Where the runs go (:func:`benchmarks.task_pool.run_tasks`).
    address : str, optional
        A Ray cluster to join.
    policy : str, optional
        A ``f16-cloe train`` folder or its ``model.zip``: adds the ``sb3`` controller.
    seconds : float, optional
        Flight length (default 100 s; 12 s with ``quick``).
    progress : bool
        Show a progress bar (tqdm) instead of a line per run.
    log : callable
        Receives the log lines.

    Returns
    -------
    list of dict
        The CSV's rows of this flight length (the report's); rows of other lengths stay in the file.

    Raises
    ------
    ValueError
        On an invalid argument (the message names it).
    """
    from benchmarks.study_report import write_report

    check_pool_arguments(workers, backend)  # before the searches, which may take minutes
    if policy is not None and not (_run_folder(policy) / "run.json").exists():
        raise ValueError(f"`policy` must be a run folder of `f16-cloe train` (with run.json) or its model.zip, got {policy!r}")
    seconds = _flight_seconds(seconds, quick)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "study.csv"
    designs = make_designs(out, noise_levels=(0.1,) if quick else NOISE_LEVELS, quick=quick, workers=workers, backend=backend, address=address, log=log)
    runs = plan(quick=quick, policy=policy is not None)
    config = {"quick": quick, "seconds": seconds, "workers": workers, "backend": backend, "policy": policy, "n_planned": len(runs),
              "started": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "command": " ".join(sys.argv)}  # fmt: skip
    bar: Any = None

    def on_start(n_done: int, n_todo: int) -> None:
        nonlocal bar
        log(f"{n_done} of {len(runs)} runs already in {csv_path}; flying {n_todo} ({backend}, {workers} worker(s))")
        bar = _progress(len(runs), n_done) if progress else None

    def on_row(i: int, n_todo: int, r: StudyRun, row: dict[str, Any]) -> None:
        if bar is not None:
            bar.update(1)
        else:
            log(f"[{i}/{n_todo}] {r.controller} on {r.acts_on} {r.estimator} case {r.case} {r.excitation} {r.amplitude_deg:g} deg "
                f"R={r.noise:g} seed {r.seed}: attenuation {row['attenuation']:.3f} in3CRB {row['within_3crb']:.2f} lost={row['lost']}")  # fmt: skip

    try:
        rows = fly_missing(csv_path, runs, designs=designs, seconds=seconds, policy=policy, workers=workers, backend=backend,
                           address=address, on_start=on_start, on_row=on_row)  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    write_report(rows, out, config=config, designs=designs)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """``f16-cloe study``: see the module docstring.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status (2 on an argument error).
    """
    p = argparse.ArgumentParser(prog="f16-cloe study", description="the estimator under varied controllers and excitation")
    p.add_argument("--quick", action="store_true", help="the smoke plan (one seed, one noise level, 12 s flights)")
    p.add_argument("--out", default=None, help="output folder (default results/study, results/study_quick with --quick)")
    add_pool_arguments(p)
    p.add_argument("--policy", default=None, help="a `f16-cloe train` folder or its model.zip: fly its agent as one more controller")
    p.add_argument("--seconds", type=float, default=None, help="flight length, s (default 100; 12 with --quick); rows of other lengths stay in study.csv")
    p.add_argument("--report-only", action="store_true", help="rewrite report.md and the figures from study.csv (its rows of --seconds; of its one length if it has one)")
    p.add_argument("--no-progress", action="store_true", help="a line per run instead of a progress bar")
    args = p.parse_args(argv)
    out = Path(args.out or ("results/study_quick" if args.quick else "results/study"))
    try:
        if args.report_only:
            from benchmarks.study_report import write_report

            designs_path = out / "designs.json"
            designs = json.loads(designs_path.read_text()) if designs_path.exists() else {}
            every = read_rows(out / "study.csv")
            lengths = sorted({r["seconds"] for r in every})
            # without --seconds, a folder of one flight length is reported at that length
            seconds = lengths[0] if args.seconds is None and len(lengths) == 1 else _flight_seconds(args.seconds, args.quick)
            rows = [r for r in every if r["seconds"] == seconds]
            if every and not rows:
                raise ValueError(f"`--seconds`: {out / 'study.csv'} has no rows of {seconds:g} s flights, only of "
                                 f"{', '.join(f'{x:g}' for x in lengths)} s")  # fmt: skip
            write_report(rows, out, config={"quick": args.quick, "seconds": seconds, "report_only": True}, designs=designs)
        else:
            run_study(out, quick=args.quick, workers=args.workers, backend=args.backend, address=args.address, policy=args.policy,
                      seconds=args.seconds, progress=not args.no_progress)  # fmt: skip
    except (ValueError, ImportError) as err:
        print(f"f16-cloe study: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out / 'study.csv'} and {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
