"""``f16-cloe reproduce``: the seed's §VI (cases A-E, Table II, Fig. 7, Fig. 8, Fig. 9) in one command.

Setup (seed §VI, project defaults): ``F16Lateral-v0`` at 100 Hz, R = 0.1 I, the seed's square-wave
roll reference through 30/(s+30), ``g_sign = -1`` (README, "The sign of g"), the seed's LQR gain
acting on the ESTIMATE ``x_hat`` of the wrapper under test (``u = -K (x_hat - x_d)``, plus the
excitation tau on the input in case E), surface limits +-21.5 / +-30 deg, ``Theta_hat_0 = 0``.
Every case A-E is flown twice: with the seed's preset (law ``"gradient"``, eq. 18, Table I gains)
and with the project's default law (``estimators.cases.DEFAULT_LAW``). The EKF comparison (Fig. 9)
flies :class:`estimators.EKFWrapper` with the approximate model ``model="nominal"`` (the linear
part A, B only), without (EKF_wc) and with (EKF_c) the applied input, in the same closed loop.

Norms (the seed does not define them precisely; these are our definitions, stated in the report):

- ``||e||``: RMS over the final window of the Euclidean norm of the output error
  ``e = x_tau - y`` of eq. (10), ``sqrt(mean_k ||e_k||^2)``. It contains the sensor noise: its
  floor, reached when ``y = x_tau`` exactly, is ``sqrt(tr R) = 0.63``. For the EKFs the same
  formula on the a-posteriori residual ``z - x_hat``.
- ``||eps||``: RMS over the final window of ``||x_hat - x||``, the noise-free part of ``e``
  (``e - omega = x + tau_meas - y = x - x_hat`` by eq. 25): the model's approximation error
  against the true trajectory, the part of eq. (17) that Theorem 1 bounds.
- final window: the last :data:`FINAL_FRACTION` of the flight; ``attenuation`` (DESIGN.md):
  ``RMSE(x_hat - x) / RMSE(z - x)`` over the second half.

Run: ``f16-cloe reproduce [--quick] [--out DIR] [--seconds S] [--seeds N]`` (or
``python -m benchmarks.reproduce``). Writes ``report.md`` and PNG figures to ``--out``.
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

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from benchmarks.bench_cloe import SEED_EPS, SEED_TABLE2_PCT
from benchmarks.harness import attenuation_of, run_episode
from estimators import CLOEWrapper, EKFWrapper
from estimators.bases import CASE_BASIS, get_basis
from estimators.cases import DEFAULT_LAW
from estimators.crb import cramer_rao_bound
from estimators.laws import SEED_TABLE_I
from estimators.pe_monitor import seed_practical_bounds
from f16_env.model import G_SIGN_DEFAULT, THETA_NAMES, THETA_TRUE

__all__ = [
    "Flight",
    "fly",
    "flight_metrics",
    "pe_bounds",
    "crb_pct",
    "run_experiment",
    "make_figures",
    "report",
    "main",
    "FINAL_FRACTION",
    "SEED_E_NORM",
    "SEED_EKF",
    "SEED_PE",
]

FINAL_FRACTION: Final = 0.2  # final window: the last 20 % of a flight
SEED_E_NORM: Final = 0.1  # the seed's ||e|| of case E (§VI)
SEED_EKF: Final = {"EKF_wc": 0.2439, "EKF_c": 3.401}  # the seed's ||e_EKF|| (§VI-A)
SEED_PE: Final = {"beta_w1": 2000.0, "beta_w2": 13800.0, "eps_bar": 0.047, "lam": 500.0, "N": 1, "p_pi": 22}
SEED_BOUNDS: Final = (0.3713, 1.9206)  # the seed's (21) and p_pi x (20), printed in §VI
CASES: Final = ("A", "B", "C", "D", "E")
LAWS: Final = ("gradient", DEFAULT_LAW)  # the seed's preset, then the project's default


@dataclass
class Flight:
    """The record of one closed-loop flight (T = samples, reset included).

    The fields are the constructor's parameters (a dataclass), listed here.

    Parameters
    ----------
    label : str
        Name in tables and plots.
    seed : int
        Env seed.
    time : ndarray (T,)
        s.
    state, measurement, reference, x_hat : ndarray (T, 4)
        True state x, measurement z, reference x_d, estimate x_hat (rad, rad/s).
    applied_action : ndarray (T, 2)
        Input applied over the step that ended at this sample, deg (zeros at reset).
    theta_hat : ndarray (T, p) or None
        Parameter estimate (CLOE only).
    error : ndarray (T, 4)
        CLOE: output error e of eq. (10); EKF: residual ``z - x_hat``.
    pe_level : ndarray (T,) or None
        Weighted PE level of eq. (49) over the last 5 s (CLOE only).
    terminated_at : float or None
        Time at which the env ended the flight early, s.
    wall_s : float
        Seconds the flight took.
    """

    label: str
    seed: int
    time: np.ndarray
    state: np.ndarray
    measurement: np.ndarray
    reference: np.ndarray
    x_hat: np.ndarray
    applied_action: np.ndarray
    error: np.ndarray
    theta_hat: np.ndarray | None = None
    pe_level: np.ndarray | None = None
    terminated_at: float | None = None
    wall_s: float = 0.0


def fly(make_wrapper: Callable[[gym.Env], gym.Env], *, label: str, seed: int, seconds: float) -> Flight:
    """Fly ``F16Lateral-v0`` under an estimator wrapper with the seed's LQR acting on ``x_hat``.

    A thin layer over :func:`benchmarks.harness.run_episode` (``controller="estimate"``, the
    env's defaults: the seed's setup).

    Parameters
    ----------
    make_wrapper : callable
        ``env -> wrapped env`` (a :class:`CLOEWrapper` or :class:`EKFWrapper`).
    label : str
        Name of the flight.
    seed : int
        Seed of the env (and so of the noise and the excitation).
    seconds : float
        Flight length, s.

    Returns
    -------
    Flight
        The flight's arrays (shorter than ``seconds`` when the env terminated it).

    Raises
    ------
    ValueError
        If ``seconds`` is not positive (from the harness).
    """
    ep = run_episode(make_wrapper, seed=seed, seconds=seconds, controller="estimate")
    cloe = "pe_level" in ep.extra
    error = ep.extra["error"] if cloe else ep.measurement - ep.x_hat
    return Flight(
        label=label, seed=seed, time=ep.time, state=ep.state, measurement=ep.measurement,
        reference=ep.reference, x_hat=ep.x_hat, applied_action=ep.applied_action, error=error,
        theta_hat=ep.theta_hat if cloe else None, pe_level=ep.extra.get("pe_level"),
        terminated_at=float(ep.time[-1]) if ep.terminated else None, wall_s=ep.seconds_wall,
    )  # fmt: skip


def _rms_norm(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(v**2, axis=-1))))


def flight_metrics(fl: Flight, theta_ref: np.ndarray | None = None) -> dict[str, float]:
    """The norms of one flight (module docstring): ``e_norm``, ``eps_norm``, ``attenuation``, ...

    Parameters
    ----------
    fl : Flight
        The flight.
    theta_ref : ndarray (p,), optional
        The parameters that reproduce the aircraft in the flight's basis
        (:meth:`estimators.bases.Basis.theta_true`); adds ``theta_err_norm`` and
        ``median_pct`` (median of ``|Theta_hat_i - Theta_i| / |Theta_i|``, %).

    Returns
    -------
    dict of float
        ``e_norm``, ``eps_norm`` (final window), ``attenuation`` (second half), ``seconds``
        (flown) and the parameter errors.
    """
    m = len(fl.time)
    fin = slice(m - max(int(round(FINAL_FRACTION * m)), 1), m)
    out = {
        "e_norm": _rms_norm(fl.error[fin]),
        "eps_norm": _rms_norm(fl.x_hat[fin] - fl.state[fin]),
        "attenuation": attenuation_of(fl.x_hat[:m], fl.measurement[:m], fl.state[:m]),
        "seconds": float(fl.time[-1]),
    }
    if theta_ref is not None and fl.theta_hat is not None:
        th = fl.theta_hat[-1]
        out["theta_err_norm"] = float(np.linalg.norm(th - theta_ref))
        nz = np.abs(theta_ref) > 1e-9
        out["median_pct"] = float(np.median(100 * np.abs(th[nz] - theta_ref[nz]) / np.abs(theta_ref[nz])))
    return out


def pe_bounds(fl: Flight, *, lam: float, eps_bar: float, window: float = 5.0) -> dict[str, float]:
    """Fig. 7 numbers of a CLOE flight: the extremes of eq. (49) and the bounds (20), (21) from them.

    ``beta_w1``, ``beta_w2`` are the minimum and maximum of the PE level once the window is full
    (``t >= window``); the bounds are :func:`estimators.pe_monitor.seed_practical_bounds` with
    ``N = 1`` and ``p_pi`` the number of parameters, as in the seed's §VI.

    Parameters
    ----------
    fl : Flight
        A CLOE flight (with ``pe_level``).
    lam : float
        The case's filter gain lambda of Table I, 1/s.
    eps_bar : float
        The approximation error put into the bounds (the flight's ``||eps||``).
    window : float
        PE window T, s.

    Returns
    -------
    dict of float
        ``beta_w1``, ``beta_w2``, ``e_bound`` (21), ``theta_bound`` (p_pi x (20)); NaN where the
        level is not positive and finite.
    """
    if fl.pe_level is None or fl.theta_hat is None:
        raise ValueError(f"`fl` must be a CLOE flight with a PE level, got {fl.label!r}")
    full = fl.pe_level[fl.time >= window - 1e-9]
    out = {"beta_w1": float("nan"), "beta_w2": float("nan"), "e_bound": float("nan"), "theta_bound": float("nan")}
    if full.size == 0:
        return out
    b1, b2 = float(np.min(full)), float(np.max(full))
    out.update(beta_w1=b1, beta_w2=b2)
    if np.isfinite(b1) and np.isfinite(b2) and b1 > 0 and np.isfinite(eps_bar):
        e_b, th_b = seed_practical_bounds(b1, b2, eps_bar, lam, 1, int(fl.theta_hat.shape[1]))
        out.update(e_bound=e_b, theta_bound=th_b)
    return out


def crb_pct(fl: Flight) -> np.ndarray:
    """CRB 1-sigma of the 22 case-E parameters for the flight's true states and applied inputs, %.

    :func:`estimators.crb.cramer_rao_bound` with R = 0.1 I and the initial state estimated too.

    Parameters
    ----------
    fl : Flight
        A flight of the physical basis (case E); its true states and applied inputs are used.

    Returns
    -------
    ndarray (22,)
        ``100 std_i / |Theta_i|`` in Table II order.
    """
    res = cramer_rao_bound(fl.state[:-1], fl.applied_action[1:], float(fl.time[1] - fl.time[0]),
                           noise_cov=0.1, include_initial_state=True)  # fmt: skip
    return 100.0 * res.std[:22] / np.abs(THETA_TRUE)


# ---- the experiment ------------------------------------------------------------------------------
def _progress(i: int, n: int, fl: Flight, met: dict[str, float]) -> None:
    stop = f" TERMINATED at {fl.terminated_at:.1f} s" if fl.terminated_at is not None else ""
    print(
        f"[{i:2d}/{n}] {fl.label:<22s} seed {fl.seed}: {met['seconds']:.0f} s flown in {fl.wall_s:.1f} s, "
        f"||e||={met['e_norm']:.3f} ||eps||={met['eps_norm']:.3f} att={met['attenuation']:.3f}{stop}",
        file=sys.stderr, flush=True,
    )  # fmt: skip


def run_experiment(*, seconds: float, seeds: Sequence[int]) -> dict[str, Any]:
    """Fly every case with both laws and the two EKFs on every seed; collect flights and metrics.

    Parameters
    ----------
    seconds : float
        Length of every flight, s.
    seeds : sequence of int
        Env seeds; the figures show the first.

    Returns
    -------
    dict
        ``"cloe"``: {(case, law): [(Flight, metrics), ...]}, ``"ekf"``: {name: [(Flight, metrics)]},
        ``"crb"``: {law: [CRB % of the case-E flight per seed]}.
    """
    specs: list[tuple[str, Any, Callable[[gym.Env], gym.Env]]] = []
    for case in CASES:
        for law in LAWS:
            specs.append((f"{case} {law}", (case, law), lambda env, c=case, l=law: CLOEWrapper(env, case=c, law=l)))
    for name, use_input in (("EKF_wc", False), ("EKF_c", True)):
        specs.append((f"{name} (nominal)", name, lambda env, u=use_input: EKFWrapper(env, model="nominal", use_input=u)))
    theta_refs = {c: get_basis(CASE_BASIS[c], g_sign=G_SIGN_DEFAULT).theta_true() for c in CASES}
    out: dict[str, Any] = {"cloe": {}, "ekf": {}, "crb": {law: [] for law in LAWS}}
    n, i = len(specs) * len(seeds), 0
    for seed in seeds:
        for label, key, make in specs:
            i += 1
            fl = fly(make, label=label, seed=seed, seconds=seconds)
            if isinstance(key, tuple):
                case, law = key
                met = flight_metrics(fl, theta_refs[case])
                met.update(pe_bounds(fl, lam=SEED_TABLE_I[case][0], eps_bar=met["eps_norm"]))
                out["cloe"].setdefault(key, []).append((fl, met))
                if case == "E":
                    out["crb"][law].append(crb_pct(fl) if fl.terminated_at is None else np.full(22, np.nan))
            else:
                met = flight_metrics(fl)
                out["ekf"].setdefault(key, []).append((fl, met))
            _progress(i, n, fl, met)
    out["theta_refs"] = theta_refs
    return out


# ---- figures ---------------------------------------------------------------------------------------
_STATE_LABELS: Final = (r"$\beta$ (rad)", r"$\phi$ (rad)", r"$p_s$ (rad/s)", r"$r_s$ (rad/s)")
_LAW_COLORS: Final = {"gradient": "tab:orange", DEFAULT_LAW: "tab:blue"}


def _figure(width: float, height: float):
    import matplotlib  # noqa: PLC0415  (only when figures are made)

    matplotlib.use("Agg")
    from matplotlib.figure import Figure  # noqa: PLC0415

    return Figure(figsize=(width, height), dpi=100, layout="constrained")


def _state_ylim(x: np.ndarray) -> tuple[float, float]:
    lo, hi = float(np.min(x)), float(np.max(x))
    pad = max(0.25 * (hi - lo), 0.05)
    return lo - pad, hi + pad


def plot_case(res: dict[str, Any], case: str, path: Path) -> None:
    """Fig. 8 analogue of one case: x, z and x_hat per state (both laws) and Theta_hat(t) per law.

    Parameters
    ----------
    res : dict
        :func:`run_experiment` output.
    case : str
        "A"-"E".
    path : Path
        PNG to write.
    """
    fig = _figure(14, 9)
    gs = fig.add_gridspec(4, 2)
    flights = {law: res["cloe"][(case, law)][0] for law in LAWS}
    ref_fl = flights[DEFAULT_LAW][0]
    for i in range(4):
        ax = fig.add_subplot(gs[i, 0])
        ax.plot(ref_fl.time, ref_fl.measurement[:, i], color="0.8", lw=0.5, label="z (measured)")
        # Drawing order: the seed preset's x_hat (it may diverge) under the true states, the
        # default law's x_hat thin on top of a wide true x, so that both stay visible.
        fl, met = flights["gradient"]
        ax.plot(fl.time, fl.x_hat[:, i], color=_LAW_COLORS["gradient"], lw=0.9, alpha=0.6,
                label=rf"$\hat x$ gradient (||eps||={met['eps_norm']:.3g})")  # fmt: skip
        for law, (fl, _) in flights.items():
            ax.plot(fl.time, fl.state[:, i], color="k" if law == DEFAULT_LAW else "saddlebrown",
                    lw=1.6 if law == DEFAULT_LAW else 0.9, ls="-" if law == DEFAULT_LAW else "--",
                    label=f"x (true, {law} flight)")  # fmt: skip
        fl, met = flights[DEFAULT_LAW]
        ax.plot(fl.time, fl.x_hat[:, i], color=_LAW_COLORS[DEFAULT_LAW], lw=0.7,
                label=rf"$\hat x$ {DEFAULT_LAW} (||eps||={met['eps_norm']:.3g})")  # fmt: skip
        ax.set_ylim(*_state_ylim(np.concatenate([fl.state[:, i] for fl, _ in flights.values()])))
        ax.set_ylabel(_STATE_LABELS[i])
        if i == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=2)
            ax.set_title(f"Case {case}: trajectory inference (z clipped to the axes)")
        if i == 3:
            ax.set_xlabel("t (s)")
    theta_ref = res["theta_refs"][case]
    for j, law in enumerate(LAWS):
        fl, met = flights[law]
        ax = fig.add_subplot(gs[2 * j : 2 * j + 2, 1])
        lines = ax.plot(fl.time, fl.theta_hat, lw=0.8)
        for line, value in zip(lines, theta_ref):  # the truth of each entry, in the entry's colour
            ax.plot([fl.time[-1]], [value], "x", color=line.get_color(), ms=6, mew=1.5)
        ax.plot([], [], "kx", label=r"$\Theta_i$ (true), at the end, in the colour of $\hat\Theta_i$")
        ax.set_yscale("symlog", linthresh=0.1)
        stop = f", terminated at {fl.terminated_at:.0f} s" if fl.terminated_at is not None else ""
        if np.nanmax(np.abs(fl.theta_hat)) >= 0.99e3:
            stop += " (hits the +-1e3 box)"
        ax.set_title(rf"$\hat\Theta$(t), law {law}{' (seed preset, Table I)' if law == 'gradient' else ' (default)'}: "
                     rf"$||\hat\Theta-\Theta||$={met.get('theta_err_norm', float('nan')):.3g}{stop}", fontsize=9)  # fmt: skip
        ax.legend(fontsize=7, loc="lower left")
        if j == 1:
            ax.set_xlabel("t (s)")
    fig.savefig(path)


def plot_pe(res: dict[str, Any], path: Path) -> None:
    """Fig. 7 analogue: the weighted PE level of eq. (49) (T = 5 s) per case, both laws.

    Parameters
    ----------
    res : dict
        :func:`run_experiment` output.
    path : Path
        PNG to write.
    """
    fig = _figure(12, 11)
    axes = fig.subplots(len(CASES), 1, sharex=True)
    for ax, case in zip(axes, CASES):
        for law in LAWS:
            fl, met = res["cloe"][(case, law)][0]
            lvl = np.where(fl.pe_level > 0, fl.pe_level, np.nan)
            ax.plot(fl.time, lvl, color=_LAW_COLORS[law], lw=1.0,
                    label=f"{law}: [beta_w1, beta_w2] = [{met['beta_w1']:.3g}, {met['beta_w2']:.3g}]")  # fmt: skip
            for b in (met["beta_w1"], met["beta_w2"]):
                if np.isfinite(b) and b > 0:
                    ax.axhline(b, color=_LAW_COLORS[law], ls=":", lw=0.8)
        ax.axvline(5.0, color="0.5", lw=0.6)
        ax.set_yscale("log")
        ax.set_ylabel(f"case {case}\n" + r"$\int w^T\Pi\Pi^T w$")
        ax.legend(fontsize=8, loc="lower right")
    axes[0].set_title("Weighted PE level, eq. (49), window T = 5 s (dotted: its min/max once the window is full)")
    axes[-1].set_xlabel("t (s)")
    fig.savefig(path)


def plot_table2(res: dict[str, Any], path: Path) -> None:
    """Table II as a chart: case-E % errors of both laws, the seed's, and the CRB 1-sigma.

    Parameters
    ----------
    res : dict
        :func:`run_experiment` output.
    path : Path
        PNG to write.
    """
    fig = _figure(14, 5.5)
    ax = fig.subplots()
    idx = np.arange(22)
    w = 0.27
    ax.bar(idx - w, SEED_TABLE2_PCT, w, color="0.6", label="seed's Table II")
    for j, law in enumerate(LAWS):
        fl, _ = res["cloe"][("E", law)][0]
        pct = 100 * np.abs(fl.theta_hat[-1] - THETA_TRUE) / np.abs(THETA_TRUE)
        ax.bar(idx + j * w, pct, w, color=_LAW_COLORS[law], label=f"this run, law {law}")
        ax.plot(idx + j * w, res["crb"][law][0], "_", color="k", ms=12, mew=2,
                label="CRB 1-sigma of that flight" if j == 1 else None)  # fmt: skip
    ax.set_yscale("log")
    ax.set_xticks(idx, THETA_NAMES, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel(r"$|\hat\Theta_i-\Theta_i|/|\Theta_i|$ (%)")
    ax.set_title("Table II, case E: parameter error after the flight (bars) and the Cramer-Rao bound (black ticks)")
    ax.legend(fontsize=8)
    fig.savefig(path)


def plot_ekf(res: dict[str, Any], path: Path) -> None:
    """Fig. 9 analogue: EKF_wc and EKF_c (approximate model) against CLOE case E, per state.

    Parameters
    ----------
    res : dict
        :func:`run_experiment` output.
    path : Path
        PNG to write.
    """
    runs = [("EKF_wc (nominal model, no input)", res["ekf"]["EKF_wc"][0], "tab:red"),
            ("EKF_c (nominal model, with input)", res["ekf"]["EKF_c"][0], "tab:green"),
            (f"CLOE case E ({DEFAULT_LAW})", res["cloe"][("E", DEFAULT_LAW)][0], "tab:blue")]  # fmt: skip
    fig = _figure(15, 9)
    axes = fig.subplots(4, len(runs), sharex=True, sharey="row")
    for j, (name, (fl, met), color) in enumerate(runs):
        for i in range(4):
            ax = axes[i, j]
            ax.plot(fl.time, fl.measurement[:, i], color="0.82", lw=0.5, label="z")
            ax.plot(fl.time, fl.state[:, i], color="k", lw=0.9, label="x (true)")
            ax.plot(fl.time, fl.x_hat[:, i], color=color, lw=0.9, label=r"$\hat x$")
            if j == 0:
                ax.set_ylabel(_STATE_LABELS[i])
        axes[0, j].set_title(f"{name}\n||e||={met['e_norm']:.3f}, ||x_hat-x||={met['eps_norm']:.3f}", fontsize=10)
        axes[0, j].legend(fontsize=7, loc="upper right", ncol=3)
        axes[-1, j].set_xlabel("t (s)")
    for i in range(4):
        axes[i, 0].set_ylim(*_state_ylim(np.concatenate([fl.state[:, i] for _, (fl, _), _ in runs])))
    fig.suptitle("EKF comparison (Fig. 9): the LQR acts on each estimator's own x_hat (z clipped to the axes)")
    fig.savefig(path)


def make_figures(res: dict[str, Any], out: Path) -> list[str]:
    """Write every PNG into ``out``.

    Parameters
    ----------
    res : dict
        :func:`run_experiment` output.
    out : Path
        Output folder.

    Returns
    -------
    list of str
        The file names written.
    """
    names = []
    for case in CASES:
        plot_case(res, case, out / f"fig8_case_{case}.png")
        names.append(f"fig8_case_{case}.png")
    for name, fn in (("fig7_pe.png", plot_pe), ("table2.png", plot_table2), ("fig9_ekf.png", plot_ekf)):
        fn(res, out / name)
        names.append(name)
    return names


# ---- report ----------------------------------------------------------------------------------------
def _med(runs: list, key: str) -> str:
    v = np.array([m.get(key, np.nan) for _, m in runs], dtype=float)
    if len(v) == 1:
        return f"{v[0]:.3g}"
    return f"{np.nanmedian(v):.3g} [{np.nanmin(v):.3g}-{np.nanmax(v):.3g}]"


def _stops(runs: list) -> str:
    t = [fl.terminated_at for fl, _ in runs if fl.terminated_at is not None]
    return f"{len(runs) - len(t)}/{len(runs)}" + (f" (ended at {', '.join(f'{x:.0f}' for x in t)} s)" if t else "")


def report(res: dict[str, Any], figures: list[str], *, seconds: float, n_seeds: int, command: str, wall_s: float) -> str:
    """The text of ``report.md``.

    Parameters
    ----------
    res : dict
        :func:`run_experiment` output.
    figures : list of str
        PNG names.
    seconds : float
        Flight length, s.
    n_seeds : int
        Number of seeds.
    command : str
        The command line, quoted in the report.
    wall_s : float
        Wall time of the flights, s.

    Returns
    -------
    str
        Markdown.
    """
    many = " (median [min-max] over the seeds)" if n_seeds > 1 else ""
    L: list[str] = [
        "# Reproduction of the seed's §VI (Perrusquia & Guo 2023)", "",
        f"Command: `{command}` -- {n_seeds} seed(s), {seconds:g} s flights, {wall_s:.0f} s wall time.", "",
        "## Setup", "",
        "`F16Lateral-v0` on defaults: 100 Hz, R = 0.1 I, the seed's square-wave roll reference (amplitude 1 rad, "
        "0.1 Hz, through 30/(s+30)), surface limits +-21.5 / +-30 deg, `g_sign = -1`. The seed's LQR gain acts on the "
        "**estimate x_hat** of the wrapper under test (`benchmarks.harness.run_episode(controller=\"estimate\")`); "
        "`Theta_hat_0 = 0`; excitation tau: a Schroeder multi-sine (0.1-3 Hz) of 3 deg on both surfaces (case E) or "
        "0.02 on every measured state (cases A-D). Each case is flown with the seed's preset (law `gradient`, eq. 18, "
        f"Table I gains) and with the project's default law (`{DEFAULT_LAW}`). Figures show seed 0.", "",
        "Norms (the seed does not define them; ours):", "",
        f"- `||e||`: RMS over the final window (last {100 * FINAL_FRACTION:.0f} % of the flight) of the Euclidean norm of "
        "the output error e = x_tau - y of eq. (10). It contains the sensor noise: with y = x_tau exactly it is "
        f"sqrt(tr R) = {np.sqrt(0.4):.3f}. For the EKFs the same formula on z - x_hat.",
        "- `||eps||`: RMS over the same window of ||x_hat - x||, the noise-free part of e (e - omega = x - x_hat by "
        "eq. 25): the approximation error against the true trajectory, the part of eq. (17) that Theorem 1 bounds.",
        "- attenuation: RMSE(x_hat - x) / RMSE(z - x) over the second half (DESIGN.md).", "",
        "## Where the project differs from the seed, and why", "",
        "- **Sign of g** (README, \"The sign of g\"): read literally (+0.7 gamma u), the seed's own K does not "
        "stabilise the aircraft (eig real part +54); the project subtracts g(x)u (`g_sign = -1`) and keeps Table II's "
        "values as the parameters.",
        "- **CLOE with output injection and a sensitivity / Gauss-Newton law** (docs/cloe_design.md): with the LQR "
        "acting on x_hat, the seed's parallel model only follows the aircraft through the open-loop modes (spiral mode "
        "~70 s) and its gradient law stalls on the badly conditioned filtered regressor. The default law "
        f"`{DEFAULT_LAW}` estimates [y, Theta] jointly by recursive Gauss-Newton on the output sensitivity dy/dTheta "
        "(the seed's filter h with the model Jacobian in place of -lambda I), whose Riccati gain is the output injection.",
        "- **Table II is below what the data can determine**: the CRB 1-sigma of the same flight (initial state "
        "estimated too) is printed next to each estimate below; docs/cloe_design.md measured a median CRB of 44 % over "
        "20 seeds (LQR on x_hat, 3 deg multi-sine) against the seed's median error of 1.9 %; `benchmarks/bench_crb.py` "
        "shows the noise / rate / excitation that would make 1.9 % reachable.",
        "- The filters of eq. (14) are discretised exactly (ZOH/FOH) since lambda dt = 5 makes Euler unstable; cases "
        "B-D's basis lists are derived from the model (the seed gives only their sizes).", "",
        f"## Cases A-E: ||eps|| and ||e||{many}", "",
        "| case | law | flights complete | ||eps|| (ours) | seed's ||eps|| | ||e|| (ours) | attenuation | ||Theta_hat - Theta|| | median param. error % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for case in CASES:
        for law in LAWS:
            runs = res["cloe"][(case, law)]
            L.append(f"| {case} | {law} | {_stops(runs)} | {_med(runs, 'eps_norm')} | {SEED_EPS[case]} | {_med(runs, 'e_norm')} | "
                     f"{_med(runs, 'attenuation')} | {_med(runs, 'theta_err_norm')} | {_med(runs, 'median_pct')} |")  # fmt: skip
    e_runs = res["cloe"][("E", DEFAULT_LAW)]
    L += ["", f"The seed's ||e|| of case E is {SEED_E_NORM}; ours sits at or above the noise floor {np.sqrt(0.4):.3f} "
          f"because e contains the sensor noise. The noise-free part, ||eps|| = ||x_hat - x||, is "
          f"{_med(e_runs, 'eps_norm')} for case E with `{DEFAULT_LAW}`, against the seed's ||eps|| = {SEED_EPS['E']} and "
          f"||e|| = {SEED_E_NORM}. Theta for cases B, C is the closed-loop basis's exact value at gamma = 1 "
          "(`Basis.theta_true`), for D the RNN weights that reproduce the model.", "",
          "## Table II: case E, final estimates (seed 0)", "",
          "| parameter | true | " + " | ".join(f"{law}: estimate | {law}: error % | {law}: CRB 1-sigma %" for law in LAWS)
          + " | seed's error % |", "|---|---|" + "---|---|---|" * len(LAWS) + "---|"]  # fmt: skip
    ests = {law: res["cloe"][("E", law)][0][0].theta_hat[-1] for law in LAWS}
    for i, name in enumerate(THETA_NAMES):
        cells = []
        for law in LAWS:
            pct = 100 * abs(ests[law][i] - THETA_TRUE[i]) / abs(THETA_TRUE[i])
            cells.append(f"{ests[law][i]:.4g} | {pct:.3g} | {res['crb'][law][0][i]:.3g}")
        L.append(f"| {name} | {THETA_TRUE[i]:.4g} | " + " | ".join(cells) + f" | {SEED_TABLE2_PCT[i]:.4g} |")
    L += ["", "| | " + " | ".join(LAWS) + " | seed |", "|---|" + "---|" * (len(LAWS) + 1)]
    for label, fn in (("median error %", np.median), ("max error %", np.max)):
        vals = [fn(100 * np.abs(ests[law] - THETA_TRUE) / np.abs(THETA_TRUE)) for law in LAWS]
        L.append(f"| {label} | " + " | ".join(f"{v:.3g}" for v in vals) + f" | {fn(SEED_TABLE2_PCT):.3g} |")
    crb_med = [float(np.nanmedian(res["crb"][law][0])) for law in LAWS]
    L.append("| median CRB 1-sigma % | " + " | ".join(f"{v:.3g}" for v in crb_med) + " | - |")
    within = [float(np.mean(np.abs(ests[law] - THETA_TRUE) <= 3 * res["crb"][law][0] / 100 * np.abs(THETA_TRUE))) for law in LAWS]
    L.append("| share within 3 CRB-sigma | " + " | ".join(f"{v:.2f}" for v in within) + " | - |")
    below = int(np.sum(SEED_TABLE2_PCT < np.array(res["crb"][DEFAULT_LAW][0])))
    L += ["", f"{below} of the seed's 22 Table II errors lie below the CRB 1-sigma of our `{DEFAULT_LAW}` flight. An "
          "efficient unbiased estimator lands within 1 sigma on about 68 % of the parameters and within 0.1 sigma on "
          "about 8 %; errors below the bound on most parameters are not what this flight's data can give.", "",
          "## Fig. 7: weighted PE condition (eq. 49, T = 5 s) and the Theorem-1 bounds", "",
          "beta_w1 / beta_w2: min / max of the level once the window is full; bounds by the seed's recipe "
          "(`estimators.pe_monitor.seed_practical_bounds`: eq. (21), and eq. (20) times p_pi, N = 1, lambda of Table I, "
          "eps_bar = our ||eps||). The seed's own numbers, reproduced: beta_w1 = 2000, beta_w2 = 13800, lambda = 500, "
          "p_pi = 22 and eps_bar = 0.047 give " + ", ".join(f"{b:.4f}" for b in seed_practical_bounds(
              SEED_PE["beta_w1"], SEED_PE["beta_w2"], SEED_PE["eps_bar"], SEED_PE["lam"], SEED_PE["N"], SEED_PE["p_pi"]))
          + f" (the seed prints {SEED_BOUNDS[0]} and {SEED_BOUNDS[1]}).", "",
          "| case | law | p | beta_w1 | beta_w2 | ||e|| bound (21) | ||e|| measured | holds | ||Theta~|| bound p x (20) | ||Theta~|| measured | holds |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    yes = lambda v, b: "yes" if v <= b else ("no" if np.isfinite(b) else "-")  # noqa: E731
    for case in CASES:
        for law in LAWS:
            fl, m = res["cloe"][(case, law)][0]
            th = m.get("theta_err_norm", float("nan"))
            L.append(f"| {case} | {law} | {fl.theta_hat.shape[1]} | {m['beta_w1']:.4g} | {m['beta_w2']:.4g} | {m['e_bound']:.3g} | "
                     f"{m['e_norm']:.3g} | {yes(m['e_norm'], m['e_bound'])} | {m['theta_bound']:.3g} | {th:.3g} | "
                     f"{yes(th, m['theta_bound'])} |")  # fmt: skip
    L += ["", "The weighted level w^T S_1 w lies between the extreme eigenvalues of the PE matrix S_1 of eq. (7), so bounds "
          "from it need not bound anything (pe_monitor module docstring); the table shows where they fail. Our ||e|| "
          "contains the sensor noise, which (21) with eps_bar = ||eps|| does not account for. For the default "
          "law the regressor behind eq. (49) is the output sensitivity, not the filtered h.", "",
          f"## Fig. 9: EKF comparison{many}", "",
          "EKF with the approximate model `model=\"nominal\"` (the linear part A, B of the seed's model only: f and g u "
          "missing), without the input (EKF_wc: a closed-loop model u = sat(-K (x - x_d))) and with the applied input "
          "(EKF_c); the LQR acts on each filter's own x_hat, as for CLOE.", "",
          "| estimator | flights complete | ||e|| (ours) | seed's ||e|| | ||x_hat - x|| | attenuation |", "|---|---|---|---|---|---|"]  # fmt: skip
    for name in ("EKF_wc", "EKF_c"):
        runs = res["ekf"][name]
        L.append(f"| {name} | {_stops(runs)} | {_med(runs, 'e_norm')} | {SEED_EKF[name]} | {_med(runs, 'eps_norm')} | {_med(runs, 'attenuation')} |")
    for law in LAWS:
        runs = res["cloe"][("E", law)]
        L.append(f"| CLOE case E, {law} | {_stops(runs)} | {_med(runs, 'e_norm')} | {SEED_E_NORM} | {_med(runs, 'eps_norm')} | {_med(runs, 'attenuation')} |")
    L += ["", "## Figures", ""]
    captions = {
        "fig7_pe.png": "Fig. 7 analogue: weighted PE level per case, both laws.",
        "table2.png": "Table II as a chart: case-E % errors (log scale), the seed's, and the CRB 1-sigma of each flight.",
        "fig9_ekf.png": "Fig. 9 analogue: EKF_wc, EKF_c and CLOE case E, x_hat against the true x.",
    }
    for name in figures:
        cap = captions.get(name, f"Fig. 8 analogue, case {name[-5]}: x, z, x_hat per state (left) and Theta_hat(t) per law (right).")
        L += [f"![{cap}]({name})", "", cap, ""]
    # "||" would split a markdown table cell: norms are written with the double bar U+2016.
    return "\n".join(L).replace("||", "\u2016") + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``f16-cloe reproduce``: fly, plot, write ``report.md``; returns 0.

    Parameters
    ----------
    argv : sequence of str, optional
        ``[--quick] [--out DIR] [--seconds S] [--seeds N]`` (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status, 0.
    """
    ap = argparse.ArgumentParser(prog="f16-cloe reproduce", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="15 s flights, one seed (for tests; well under a minute)")
    ap.add_argument("--out", default="results", help="output folder for report.md and the PNGs (default results/)")
    ap.add_argument("--seconds", type=float, default=None, help="flight length, s (default 100; --quick 15)")
    ap.add_argument("--seeds", type=int, default=None, help="number of seeds (default 3; --quick 1)")
    args = ap.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (15.0 if args.quick else 100.0)
    n_seeds = args.seeds if args.seeds is not None else (1 if args.quick else 3)
    if not (np.isfinite(seconds) and seconds >= 6.0):
        ap.error(f"--seconds must be >= 6 (the PE window is 5 s), got {seconds}")
    if n_seeds < 1:
        ap.error(f"--seeds must be >= 1, got {n_seeds}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(f"reproducing the seed's §VI: {len(CASES) * len(LAWS) + 2} flights x {n_seeds} seed(s), {seconds:g} s each", file=sys.stderr)
    res = run_experiment(seconds=seconds, seeds=list(range(n_seeds)))
    figures = make_figures(res, out)
    command = "f16-cloe reproduce " + " ".join(argv if argv is not None else sys.argv[1:])
    text = report(res, figures, seconds=seconds, n_seeds=n_seeds, command=command.strip(), wall_s=time.perf_counter() - t0)
    (out / "report.md").write_text(text)
    print(f"wrote {out / 'report.md'} and {len(figures)} figures in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
