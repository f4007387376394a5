"""CLOE estimator benchmark: identification vs the CRB, denoising, boundedness, seed preset, speed.

Closed loop of issue #3 (the env's contract, simulated directly): 100 Hz, the plant with
``THETA_TRUE`` and ``g_sign = -1`` (RK4 of :mod:`f16_env.dynamics`, input held over the step),
``z_{k+1} = x_{k+1} + chol(R) N(0, I)`` (one draw per step from a seeded Generator), the seed's
square-wave roll reference (or a sine / steps), surface limits +-21.5 / +-30 deg, and the LQR
acting on the ESTIMATE: ``u = clip(-K_SEED (x_hat - x_d) + tau_in)``; no parameter known in
advance (``Theta_hat_0 = 0``).

Metrics (DESIGN.md names): attenuation ``RMSE(x_hat - x) / RMSE(z - x)`` over the second half;
the parameter errors in CRB-sigma (``estimators.crb.cramer_rao_bound`` of the same run, initial
state estimated too) and in ``theta_std``; boundedness (finite Theta_hat, ``|beta| < 1``,
``|phi| < 3``, ``|p|, |r| < 10``); the step time of a batch of one.

Run: ``python -m benchmarks.bench_cloe`` (full, several minutes on one core) or
``python -m benchmarks.bench_cloe --quick``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from benchmarks.harness import attenuation_of
from estimators.cases import get_case, make_estimator
from estimators.crb import cramer_rao_bound
from estimators.excitation import MultiSine
from f16_env.dynamics import as_theta_rows, rk4_step_into
from f16_env.model import ACTION_LIMITS_DEG, G_SIGN_DEFAULT, K_SEED, THETA_TRUE
from f16_env.references import make_reference

# The seed's Table II errors of its case-E estimates, % (median 1.9, max 43).
SEED_TABLE2_PCT = np.array([
    3.2303, 1.8838, 0.5229, 2.3175, 0.0295, 0.455, 6.2805, 0.1107, 33.3158, 0.6984, 23.8192,
    43.252, 0.4635, 12.3504, 0.4651, 2.1263, 1.5714, 4.0, 1.7143, 9.0, 1.2857, 2.1429,
])  # fmt: skip
SEED_EPS = {"A": 0.0755, "B": 0.107, "C": 0.153, "D": 0.0707, "E": 0.0477}  # seed's ||eps||
LIMITS = np.asarray(ACTION_LIMITS_DEG)
TERMINATION = np.array([1.0, 3.0, 10.0, 10.0])  # |beta|, |phi|, |p|, |r| bounds


def _reference(name: str, t: np.ndarray) -> np.ndarray:
    if name == "steps":
        ref = make_reference("random", amplitude=0.8, hold=5.0)
        ref.reset(np.random.default_rng(123))
    else:
        ref = make_reference(name)
    return np.asarray(ref(t))


def fly(
    case: str = "E",
    law: str = "rpem",
    *,
    seed: int = 0,
    noise: float = 0.1,
    reference: str = "square",
    duration: float = 100.0,
    dt: float = 0.01,
    tau_amp: float | None = None,
    crb: bool = True,
    refine: bool = True,
    refine_at: tuple[float, ...] = (),
    **gains: Any,
) -> dict[str, Any]:
    """One closed-loop flight with the CLOE estimator in the loop; returns the metrics."""
    preset = get_case(case)
    rng = np.random.default_rng(seed)
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    xd = _reference(reference, t)
    if tau_amp is None:
        tau_amp = 3.0 if preset.tau_site == "input" else 0.02
    tau = MultiSine(dim=preset.tau_dim, amplitude=tau_amp, f_min=0.1, f_max=3.0, period=10.0).reset(rng)(t)
    refine = refine and crb and case == "E" and law in ("rpem", "rls")
    est = make_estimator(case, law=law, noise_cov=noise, record=refine or bool(refine_at), **gains)
    refine_steps = {int(round(t_r / dt)) for t_r in refine_at}
    chol = np.sqrt(noise) * np.eye(4)
    theta_true = as_theta_rows(THETA_TRUE, 1)
    x = np.zeros((1, 4))
    x_new = np.empty((1, 4))
    u = np.empty((1, 2))
    states, inputs, zs, xhats = (np.zeros((n + 1, 4)), np.zeros((n, 2)), np.zeros((n + 1, 4)), np.zeros((n + 1, 4)))
    z = x[0] + chol @ rng.standard_normal(4)
    est.reset(z[None], x_d=xd[:1], tau=tau[:1], reset_theta=True)
    states[0], zs[0], xhats[0] = x[0], z, est.x_hat[0]
    tau_in = tau if preset.tau_site == "input" else np.zeros((n + 1, 2))
    terminated = -1
    step_time = 0.0
    for k in range(n):
        u[0] = np.clip(-K_SEED @ (xhats[k] - xd[k]) + tau_in[k], -LIMITS, LIMITS)
        inputs[k] = u[0]
        rk4_step_into(x, u, dt, theta_true, G_SIGN_DEFAULT, x_new)
        x, x_new = x_new, x
        z = x[0] + chol @ rng.standard_normal(4)
        t0 = time.perf_counter()
        est.step(z[None], u=u, x_d=xd[k + 1 : k + 2], tau=tau[k + 1 : k + 2])
        step_time += time.perf_counter() - t0
        if k + 1 in refine_steps:  # mid-flight ML refinement (a one-off cost of a few s)
            est.refine()
        states[k + 1], zs[k + 1], xhats[k + 1] = x[0], z, est.x_hat[0]
        if terminated < 0 and np.any(np.abs(x[0]) >= TERMINATION):
            terminated = k + 1
            break
    m = terminated if terminated > 0 else n
    att = attenuation_of(xhats[: m + 1], zs[: m + 1], states[: m + 1])  # second half of t = 0..m dt
    theta_hat, theta_std = est.theta_hat[0], est.theta_std[0]
    out: dict[str, Any] = {
        "case": case, "law": law, "seed": seed, "noise": noise, "reference": reference,
        "terminated": terminated, "attenuation": att, "finite": bool(np.all(np.isfinite(theta_hat))),
        "n_guard": int(est.n_guard[0]), "step_us": 1e6 * step_time / max(m, 1),
        "theta_hat": theta_hat, "theta_std": theta_std,
        "e_rms": float(np.sqrt(np.mean(est.error**2))),
    }  # fmt: skip
    if case in ("A", "E"):
        err_pct = 100 * np.abs(theta_hat - THETA_TRUE) / np.abs(THETA_TRUE)
        out.update(err_pct=err_pct, median_pct=float(np.median(err_pct)), max_pct=float(err_pct.max()))
        out["theta_err_norm"] = float(np.linalg.norm(theta_hat - THETA_TRUE))
    if crb and case == "E" and terminated < 0:
        res = cramer_rao_bound(states[:m], inputs[:m], dt, noise_cov=noise, include_initial_state=True)
        crb_std = res.std[:22]
        out["crb_std"] = crb_std
        out["crb_pct"] = 100 * crb_std / np.abs(THETA_TRUE)
        z_crb = np.abs(theta_hat - THETA_TRUE) / crb_std
        z_std = np.abs(theta_hat - THETA_TRUE) / theta_std
        tight = out["crb_pct"] < 2.0
        out.update(
            frac_3crb=float(np.mean(z_crb <= 3.0)),
            frac_3std=float(np.mean(z_std <= 3.0)),
            std_over_crb=float(np.median(theta_std / crb_std)),
            tight_ok=bool(np.all(out["err_pct"][tight] <= 6.0)),
            n_tight=int(tight.sum()),
            median_crb_pct=float(np.median(out["crb_pct"])),
        )
        if refine:
            t0 = time.perf_counter()
            est.refine()
            out["refine_s"] = time.perf_counter() - t0
            th_r, sd_r = est.theta_hat[0], est.theta_std[0]
            err_r = 100 * np.abs(th_r - THETA_TRUE) / np.abs(THETA_TRUE)
            out.update(
                ref_frac_3crb=float(np.mean(np.abs(th_r - THETA_TRUE) <= 3.0 * crb_std)),
                ref_frac_3std=float(np.mean(np.abs(th_r - THETA_TRUE) <= 3.0 * sd_r)),
                ref_std_over_crb=float(np.median(sd_r / crb_std)),
                ref_tight_ok=bool(np.all(err_r[tight] <= 6.0)),
                ref_median_pct=float(np.median(err_r)),
            )
    return out


def _fmt(r: dict[str, Any]) -> str:
    s = (
        f"{r['case']} {r['law']:>19s} seed={r['seed']:<3d} R={r['noise']:<5g} ref={r['reference']:<6s} "
        f"term={r['terminated']:<6d} att={r['attenuation']:.3f} guard={r['n_guard']}"
    )
    if "median_pct" in r:
        s += f" med%={r['median_pct']:.1f} max%={r['max_pct']:.0f}"
    if "frac_3crb" in r:
        s += (
            f" in3CRB={r['frac_3crb']:.2f} in3std={r['frac_3std']:.2f} std/CRB={r['std_over_crb']:.2f}"
            f" tight({r['n_tight']})ok={r['tight_ok']} medCRB%={r['median_crb_pct']:.1f}"
        )
    if "ref_frac_3crb" in r:
        s += (
            f" | refined: in3CRB={r['ref_frac_3crb']:.2f} in3std={r['ref_frac_3std']:.2f}"
            f" std/CRB={r['ref_std_over_crb']:.2f} tight ok={r['ref_tight_ok']} med%={r['ref_median_pct']:.1f}"
            f" ({r['refine_s']:.1f}s)"
        )
    return s + f" step={r['step_us']:.1f}us"


def _speed(n_steps: int = 20000) -> dict[str, float]:
    """Batch-of-one step time (us) of each law, case E, in a tight loop."""
    out = {}
    z, u = np.zeros((1, 4)), np.zeros((1, 2))
    for law in ("rpem", "rls", "normalized_gradient", "gradient"):
        est = make_estimator("E", law=law)
        est.reset(z)
        for _ in range(100):
            est.step(z, u=u)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            est.step(z, u=u)
        out[law] = 1e6 * (time.perf_counter() - t0) / n_steps
    return out


def _wrapped_speed(n_steps: int = 5000) -> str:
    """Raw F16Lateral-v0 vs the lead's CLOEWrapper (case E), us per step, interleaved in one run."""
    try:
        import gymnasium as gym

        import f16_env  # noqa: F401  (registers the env)
        from estimators import CLOEWrapper
    except ImportError as err:  # the wrapper is another module's; report instead of failing
        return f"skipped ({err})"

    def run(env: Any) -> float:
        env.reset(seed=0)
        a = np.zeros(2, dtype=np.float32)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        return 1e6 * (time.perf_counter() - t0) / n_steps

    raw, wrapped = gym.make("F16Lateral-v0"), CLOEWrapper(gym.make("F16Lateral-v0"), case="E")
    run(raw), run(wrapped)  # warm-up (compilation)
    r, w = run(raw), run(wrapped)
    return f"raw {r:.1f} us/step, CLOEWrapper(case E) {w:.1f} us/step, rate ratio {r / w:.2f}"


def _summary(rs: list[dict[str, Any]]) -> str:
    ok = [r for r in rs if "frac_3crb" in r]
    med = lambda key: float(np.median([r[key] for r in ok])) if ok else float("nan")
    frac = lambda key: float(np.mean([r[key] for r in ok])) if ok else float("nan")
    return (
        f"runs={len(rs)} bounded={sum(r['terminated'] < 0 and r['finite'] for r in rs)} "
        f"median: in3CRB={med('frac_3crb'):.2f} in3std={med('frac_3std'):.2f} std/CRB={med('std_over_crb'):.2f} "
        f"att={float(np.median([r['attenuation'] for r in rs])):.3f} param-err%={med('median_pct'):.0f} "
        f"medCRB%={med('median_crb_pct'):.0f}; runs meeting: in3CRB>=0.9 {sum(r['frac_3crb'] >= 0.9 for r in ok)}, "
        f"in3std>=0.9 {sum(r['frac_3std'] >= 0.9 for r in ok)}, tight<=6% {sum(r['tight_ok'] for r in ok)}, "
        f"att<=0.08 {sum(r['attenuation'] <= 0.08 for r in rs)}; best att={min(r['attenuation'] for r in rs):.3f}"
        f" (frac tight ok {frac('tight_ok'):.2f})"
        + (
            f"\n  after refine(): median in3CRB={med('ref_frac_3crb'):.2f} in3std={med('ref_frac_3std'):.2f} "
            f"std/CRB={med('ref_std_over_crb'):.2f} param-err%={med('ref_median_pct'):.1f}; runs meeting: "
            f"in3CRB>=0.9 {sum(r['ref_frac_3crb'] >= 0.9 for r in ok)}, in3std>=0.9 "
            f"{sum(r['ref_frac_3std'] >= 0.9 for r in ok)}, tight<=6% {sum(r['ref_tight_ok'] for r in ok)}"
            if ok and "ref_frac_3crb" in ok[0] else ""
        )
    )


def main(argv: list[str] | None = None) -> None:
    """Print the target table of issue #3."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 seeds instead of 20, fewer scenarios")
    args = ap.parse_args(argv)
    seeds = list(range(3 if args.quick else 20))
    print(f"== speed, batch of one, case E (us per step): {_speed(5000 if args.quick else 20000)}")
    print(f"== wrapped env speed: {_wrapped_speed(2000 if args.quick else 5000)}")
    print("== identification + denoising, case E, law rpem (default), square reference, R = 0.1 I, tau 3 deg")
    rs = [fly("E", "rpem", seed=s) for s in seeds]
    for r in rs:
        print("  " + _fmt(r))
    print("  summary: " + _summary(rs))
    print("== best denoising configuration: case E, rpem + refine() once at t = 30 s (then recursive again)")
    rs = [fly("E", "rpem", seed=s, refine_at=(30.0,)) for s in seeds]
    att = [r["attenuation"] for r in rs]
    print(f"  attenuation median {np.median(att):.3f}, range {min(att):.3f}-{max(att):.3f}, "
          f"<= 0.08 in {sum(a <= 0.08 for a in att)}/{len(att)}; bounded {sum(r['terminated'] < 0 for r in rs)}/{len(rs)}")
    print("  per seed: " + " ".join(f"{a:.3f}" for a in att))
    print("  summary: " + _summary(rs))
    print("== robustness (case E, rpem)")
    scen = [dict(noise=0.01), dict(noise=0.5), dict(reference="sine"), dict(reference="steps"), dict(tau_amp=6.0)]
    for kw in scen:
        rs = [fly("E", "rpem", seed=s, **kw) for s in seeds[:3]]
        print(f"  {kw}: " + _summary(rs))
    print("== every case: boundedness on the seeds (rpem) / 3 seeds (other laws); the seed preset is 'gradient'")
    for case in "ABCDE":
        for law in ("rpem", "rls", "normalized_gradient", "gradient"):
            rs = [fly(case, law, seed=s, crb=False) for s in (seeds if law == "rpem" else seeds[:3])]
            bounded = sum(r["terminated"] < 0 and r["finite"] for r in rs)
            att = np.median([r["attenuation"] for r in rs])
            extra = ""
            if case in "AE":
                extra = (f" param err% median={np.median([r['median_pct'] for r in rs]):.1f}"
                         f" max={np.median([r['max_pct'] for r in rs]):.0f}"
                         f" ||Theta_hat-Theta||={np.median([r['theta_err_norm'] for r in rs]):.2f}")
            print(f"  {case} {law:>19s} bounded {bounded}/{len(rs)} att={att:.3f}"
                  f" e_rms={np.median([r['e_rms'] for r in rs]):.3f}{extra}"
                  f" guard={sum(r['n_guard'] for r in rs)}  [seed: ||eps||={SEED_EPS[case]}"
                  + (", Table II median 1.9 % max 43 %]" if case == "E" else "]"))


if __name__ == "__main__":
    main()
