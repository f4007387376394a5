"""Accuracy of the Kalman-filter baselines on the seed's scenario (seeded; prints a table).

Scenario (seed §VI): 100 Hz, R = 0.1 I, the seed's LQR ``u = -K_SEED (z - x_d)`` acting on the
noisy measurement (or, with ``--loop estimate``, on each filter's own estimate), surface limits
+-21.5 / +-30 deg, the seed's square-wave roll reference (amplitude 1 rad, 0.1 Hz, prefilter
30/(s+30)), x0 = 0, 100 s. The plant is simulated directly with :mod:`f16_env.dynamics`
(``z_k = x_k + omega_k``, ``u_k`` held over ``[t_k, t_k + dt]``).

Metric: attenuation = RMSE(x_hat - x) / RMSE(z - x) over the second half of the episode; NEES
(median over seeds of the mean of (x_hat - x)^T P^-1 (x_hat - x) over the second half; 4 when the
filter's covariance is consistent); for the joint EKF also the parameter error
|Theta_hat_i - Theta_i| / |Theta_i| (median, max, in %) and the shares of parameters within 3 of
the filter's own standard deviations and within 3 Cramer-Rao standard deviations of the same
flight (:func:`estimators.crb.cramer_rao_bound`, true state and applied input).

Usage::

    python -m benchmarks.bench_kalman [--seeds 10 11 12 13 14] [--duration 100] [--loop z|estimate] [--tau 3]
    python -m benchmarks.bench_kalman --speed

The defaults of the EKFs were tuned on seeds 0-7 (see ``estimators.ekf_models``); the table's
default seeds 10-14 are held out. "lost": the filter diverged or the aircraft left the estimate.
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import numpy as np

from benchmarks.harness import attenuation_of
from estimators.ekf_models import make_f16_ekf
from estimators.excitation import MultiSine
from estimators.kalman import BatchEKF, FilterDivergenceError
from estimators.crb import cramer_rao_bound
from estimators.lowpass import lowpass
from estimators.smoother import ekf_rts_smooth
from f16_env.dynamics import rk4_step
from f16_env.model import ACTION_LIMITS_DEG, G_SIGN_DEFAULT, K_SEED, THETA_TRUE
from f16_env.references import SquareReference

DT = 0.01  # s


def simulate(
    *,
    seed: int,
    duration: float = 100.0,
    noise_cov: float = 0.1,
    estimator: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    tau_deg: float = 0.0,
) -> dict[str, np.ndarray]:
    """Fly the seed's scenario; the LQR acts on ``z`` or, given ``estimator``, on its output.

    ``estimator(z_k, u_{k-1}, xd_{k-1}) -> x_hat_k`` is called once per step (the first call
    with zeros for ``u_{-1}`` and ``xd_0`` for ``xd_{-1}``). ``tau_deg`` > 0 adds a
    Schroeder multi-sine (0.05-3 Hz, that peak in deg on both surfaces) to the LQR's command,
    as CLOE's case E does.
    """
    rng = np.random.default_rng(seed)
    tau = MultiSine(dim=2, amplitude=tau_deg, f_min=0.05, f_max=3.0, period=20.0) if tau_deg > 0 else None
    if tau is not None:
        tau.reset(np.random.default_rng(seed + 1000))
    n = int(round(duration / DT))
    t = np.arange(n + 1) * DT
    xd = SquareReference()(t)
    lim = np.asarray(ACTION_LIMITS_DEG)
    chol = np.sqrt(noise_cov)
    x = np.zeros((n + 1, 4))
    z = np.zeros((n + 1, 4))
    u = np.zeros((n + 1, 2))
    xh = np.zeros((n + 1, 4))
    for k in range(n + 1):
        z[k] = x[k] + chol * rng.standard_normal(4)
        if estimator is None:
            xh[k] = z[k]
        else:
            xh[k] = estimator(z[k], u[k - 1] if k else np.zeros(2), xd[k - 1] if k else xd[0])
        u[k] = -K_SEED @ (xh[k] - xd[k]) + (0.0 if tau is None else tau(t[k]))
        u[k] = np.clip(u[k], -lim, lim)
        if k < n:
            x[k + 1] = rk4_step(x[k][None], u[k][None], DT, THETA_TRUE, G_SIGN_DEFAULT)[0]
    return {"t": t, "x": x, "z": z, "u": u, "xd": xd, "x_hat": xh}


def attenuation(x_hat: np.ndarray, x: np.ndarray, z: np.ndarray) -> float:
    """RMSE(x_hat - x) / RMSE(z - x) over the second half (:func:`benchmarks.harness.attenuation_of`).

    Parameters
    ----------
    x_hat, x, z : arrays (T + 1, 4)
        Estimate, true state and measurement, time on axis 0.
    """
    return attenuation_of(x_hat, z, x)


def ekf_estimator(ekf: BatchEKF, use_input: bool) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """Wrap an F-16 EKF as ``estimator(z_k, u_{k-1}, xd_{k-1})`` (update with z_0 first)."""
    state = {"first": True}
    covs: list[np.ndarray] = []

    def step(z_k: np.ndarray, u_prev: np.ndarray, xd_prev: np.ndarray) -> np.ndarray:
        if state["first"]:
            ekf.update(z_k[None])
        else:
            ekf.predict_update((u_prev if use_input else xd_prev)[None], z_k[None])
        state["first"] = False
        covs.append(ekf.P[0, :4, :4].copy())
        return ekf.x[0, :4].copy()

    step.covs = covs  # type: ignore[attr-defined]  # P of x_hat per step, for the NEES
    return step


def nees(x_hat: np.ndarray, x: np.ndarray, covs: list[np.ndarray]) -> float:
    """Mean normalised estimation error squared over the second half (4 for a consistent filter)."""
    h = x.shape[0] // 2
    e = x_hat[h:] - x[h:]
    return float(np.mean(np.einsum("ti,ti->t", e, np.linalg.solve(np.array(covs[h:]), e[..., None])[..., 0])))


def run_offline(sim: dict[str, np.ndarray], ekf: BatchEKF, use_input: bool) -> np.ndarray:
    """Run ``ekf`` over recorded data; returns x_hat of shape (n + 1, 4)."""
    est = ekf_estimator(ekf, use_input)
    n = sim["z"].shape[0]
    out = np.empty((n, 4))
    for k in range(n):
        out[k] = est(sim["z"][k], sim["u"][k - 1] if k else np.zeros(2), sim["xd"][k - 1] if k else sim["xd"][0])
    run_offline.last_covs = est.covs  # type: ignore[attr-defined]
    return out


def theta_scores(ekf: BatchEKF, crb_std: np.ndarray | None = None) -> tuple[float, ...]:
    """Joint EKF's Theta_hat: (median %, max %, share within 3 own sd, share within 3 CRB sd)."""
    th = ekf.x[0, 4:]
    sd = np.sqrt(np.diag(ekf.P[0])[4:])
    err = np.abs(th - THETA_TRUE)
    rel = err / np.abs(THETA_TRUE) * 100
    in_crb = float("nan") if crb_std is None else float(np.mean(err <= 3 * crb_std))
    return float(np.median(rel)), float(np.max(rel)), float(np.mean(err <= 3 * sd)), in_crb


CONFIGS: dict[str, dict] = {
    "EKF true (default Q = 1e-8 I)": dict(model="true"),
    "EKF true (Q = 1e-12 I)": dict(model="true", process_noise=1e-12),
    "EKF true (Q = 1e-4 I)": dict(model="true", process_noise=1e-4),
    "EKF true, no input (EKF_wc)": dict(model="true", use_input=False),
    "EKF nominal (default)": dict(model="nominal"),
    "EKF nominal, no input (EKF_wc)": dict(model="nominal", use_input=False),
    "EKF joint (default)": dict(model="joint"),
    "EKF joint, no input (EKF_wc)": dict(model="joint", use_input=False),
}


def _fmt(vals: list[float]) -> str:
    a = np.array(vals, dtype=float)
    if np.all(np.isfinite(a)):
        return f"{np.mean(a):.4f} [{np.min(a):.4f}, {np.max(a):.4f}]"
    return f"{np.nanmean(a) if np.any(np.isfinite(a)) else float('nan'):.4f} ({int(np.sum(~np.isfinite(a)))} lost)"


def speed(n_steps: int = 5000, repeats: int = 3) -> None:
    """Print env steps per second, raw and under each baseline wrapper, measured in one run.

    A fixed sequence of random actions (seed 0); the best of ``repeats`` timings per wrapper.
    """
    import gymnasium as gym

    import f16_env  # noqa: F401  (registers F16Lateral-v0)
    from estimators.baseline_wrappers import EKFWrapper, LowPassWrapper, RawMeasurementWrapper

    actions = np.random.default_rng(0).uniform(-1, 1, (n_steps, 2)).astype(np.float32)
    makers: dict[str, Callable[[], gym.Env]] = {
        "raw env (gym.make)": lambda: gym.make("F16Lateral-v0"),
        "RawMeasurementWrapper": lambda: RawMeasurementWrapper(gym.make("F16Lateral-v0")),
        "LowPassWrapper": lambda: LowPassWrapper(gym.make("F16Lateral-v0")),
        "EKFWrapper true": lambda: EKFWrapper(gym.make("F16Lateral-v0"), model="true"),
        "EKFWrapper nominal": lambda: EKFWrapper(gym.make("F16Lateral-v0"), model="nominal"),
        "EKFWrapper true, no input": lambda: EKFWrapper(gym.make("F16Lateral-v0"), model="true", use_input=False),
        "EKFWrapper joint (26 states)": lambda: EKFWrapper(gym.make("F16Lateral-v0"), model="joint"),
    }
    rates = {}
    for name, make in makers.items():
        env = make()
        best = np.inf
        for _ in range(repeats):
            env.reset(seed=0)
            t = time.perf_counter()
            for a in actions:
                env.step(a)
            best = min(best, time.perf_counter() - t)
        rates[name] = n_steps / best
    raw = rates["raw env (gym.make)"]
    print(f"{'env':32s} {'steps/s':>10s} {'us/step':>8s} {'ratio to raw':>12s}")
    for name, r in rates.items():
        print(f"{name:32s} {r:10.0f} {1e6 / r:8.1f} {r / raw:12.2f}")


def main(argv: list[str] | None = None) -> None:
    """Print the accuracy table (or, with ``--speed``, the throughput table)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[10, 11, 12, 13, 14])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--loop", choices=("z", "estimate"), default="z", help="what the LQR acts on")
    ap.add_argument("--tau", type=float, default=0.0, help="multi-sine excitation peak on the input, deg")
    ap.add_argument("--speed", action="store_true", help="measure wrapper throughput instead")
    args = ap.parse_args(argv)
    if args.speed:
        speed()
        return
    rows: dict[str, list] = {}
    nees_values: dict[str, list] = {}
    t0 = time.perf_counter()
    for seed in args.seeds:
        base = simulate(seed=seed, duration=args.duration, tau_deg=args.tau) if args.loop == "z" else None
        for name, cfg in CONFIGS.items():
            use_input = cfg.get("use_input", True)
            ekf = make_f16_ekf(**cfg)
            th = None
            try:
                if base is None:
                    est = ekf_estimator(ekf, use_input)
                    sim = simulate(seed=seed, duration=args.duration, tau_deg=args.tau, estimator=est)
                    xh, covs = sim["x_hat"], est.covs  # type: ignore[attr-defined]
                else:
                    sim, xh = base, run_offline(base, ekf, use_input)
                    covs = run_offline.last_covs  # type: ignore[attr-defined]
                # an estimate the aircraft has left (|x| > 5 rad or rad/s) counts as lost
                a = attenuation(xh, sim["x"], sim["z"]) if np.abs(sim["x"]).max() < 5 else float("inf")
                nees_values.setdefault(name, []).append(nees(xh, sim["x"], covs))
                if cfg["model"] == "joint" and np.isfinite(a):
                    crb = cramer_rao_bound(sim["x"], sim["u"], DT, noise_cov=0.1).std
                    th = theta_scores(ekf, crb)
            except FilterDivergenceError:
                a = float("nan")
            rows.setdefault(name, []).append((a, th))
        if base is not None:
            for fc in (1.0, 3.0, 10.0):
                xh = lowpass(base["z"], cutoff_hz=fc, dt=DT)
                rows.setdefault(f"low-pass {fc:g} Hz", []).append((attenuation(xh, base["x"], base["z"]), None))
            for q in (1e-8, 1e-12):
                xs, _ = ekf_rts_smooth(make_f16_ekf(model="true", process_noise=q), base["z"][:, None], base["u"][:-1, None])
                key = f"RTS smoother, true model, Q = {q:g} I (offline)"
                rows.setdefault(key, []).append((attenuation(xs[:, 0], base["x"], base["z"]), None))
    print(f"LQR on {args.loop}; tau {args.tau:g} deg; seeds {args.seeds}; {args.duration:g} s at {1 / DT:g} Hz; R = 0.1 I")
    print(f"{'estimator':46s} {'attenuation mean [min, max]':28s} {'NEES':>8s}  Theta: err % median / max; in 3 own sd; in 3 CRB sd")
    for name, vals in rows.items():
        ne = f"{np.median(nees_values[name]):8.2f}" if name in nees_values else " " * 8
        extra = ""
        ths = [v[1] for v in vals if v[1] is not None]
        if ths:
            m = np.array(ths)
            extra = f"{np.mean(m[:, 0]):.0f} / {np.mean(m[:, 1]):.0f}; {np.mean(m[:, 2]) * 100:.0f} %; {np.mean(m[:, 3]) * 100:.0f} %"
        print(f"{name:46s} {_fmt([v[0] for v in vals]):28s} {ne}  {extra}")
    print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
