"""What can a 100 s flight determine? The Cramer-Rao bound (CRB) of the 22 case-E parameters.

Setup (seed §VI, DESIGN.md): 100 s at 100 Hz, R = 0.1 I, the seed's roll reference (square wave,
amplitude 1 rad, 0.1 Hz, through 30/(s+30)), the seed's LQR ``u = -K_SEED (z - x_d)`` acting on
the noisy measurement (or on the true state), plus a Schroeder multi-sine tau on both surfaces,
surface limits +-21.5 / +-30 deg, flown in ``F16Lateral-v0`` itself (``u_k`` held over the step,
RK4, ``z_{k+1} = x_{k+1} + omega``, one draw per step).
The CRB (:func:`estimators.crb.cramer_rao_bound`, initial state known) is printed per parameter in
% of ``|Theta_i|``, next to the seed's Table II errors; then sweeps over the noise level, the
sampling rate and the excitation amplitude answer: what would make the seed's median 1.9 %
error reachable (median CRB <= 2 %)?

Run: ``python -m benchmarks.bench_crb`` (seeded; about 45 s on one core; ``--quick`` skips 1 kHz).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from scipy import stats

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from estimators.crb import cramer_rao_bound
from estimators.excitation import MultiSine
from f16_env.model import ACTION_LIMITS_DEG, G_SIGN_DEFAULT, K_SEED, THETA_NAMES, THETA_TRUE

# The seed's Table II, percentage error |Theta~_i| / |Theta_i| of its case-E estimates (published
# figures, quoted for comparison; median 2.0 %, max 43 %).
SEED_TABLE2_PCT = np.array([
    3.2303, 1.8838, 0.5229, 2.3175, 0.0295, 0.455, 6.2805, 0.1107, 33.3158, 0.6984, 23.8192,
    43.252, 0.4635, 12.3504, 0.4651, 2.1263, 1.5714, 4.0, 1.7143, 9.0, 1.2857, 2.1429,
])  # fmt: skip


def fly(
    duration: float = 100.0,
    dt: float = 0.01,
    noise_var: float = 0.1,
    tau_deg: float = 3.0,
    feedback: str = "z",
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fly one episode of ``F16Lateral-v0`` with the seed's LQR plus a multi-sine on both surfaces.

    Returns the true states ``x_0 .. x_{T-1}`` (T, 4) and the inputs the env applied (T, 2), deg.
    The LQR acts on the measurement z (``feedback="z"``) or on the true state (``"x"``).
    """
    n = int(round(duration / dt))
    env = gym.make("F16Lateral-v0", dt=dt, noise_cov=noise_var, max_episode_steps=n + 1)
    _, info = env.reset(seed=seed, options={"x0": np.zeros(4)})
    rng = np.random.default_rng(seed)
    tau = MultiSine(dim=2, amplitude=tau_deg, f_min=0.1, f_max=3.0, period=10.0).reset(rng)(np.arange(n) * dt)
    limits = np.asarray(ACTION_LIMITS_DEG)
    states, inputs = np.zeros((n, 4)), np.zeros((n, 2))
    for k in range(n):
        states[k] = info["state"]
        fb = info["measurement"] if feedback == "z" else info["state"]
        u = np.clip(-K_SEED @ (fb - info["reference"]) + tau[k], -limits, limits)  # (48) with tau on u
        _, _, terminated, _, info = env.step(env.unwrapped.physical_to_action(u))
        inputs[k] = info["applied_action"]
        if terminated:
            raise RuntimeError(f"episode terminated at step {k}: {info.get('termination_reason')}")
    env.close()
    return states, inputs


def crb_pct(feedback: str, noise_var: float, dt: float, tau_deg: float, seed: int, duration: float = 100.0):
    states, inputs = fly(duration, dt, noise_var, tau_deg, feedback, seed)
    res = cramer_rao_bound(states, inputs, dt, THETA_TRUE, G_SIGN_DEFAULT, noise_var)
    return res, states, inputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tau-deg", type=float, default=3.0, help="multi-sine peak on each surface, deg")
    parser.add_argument("--quick", action="store_true", help="skip the 1000 Hz runs")
    args = parser.parse_args()
    t0 = time.perf_counter()
    base = {}
    for fb in ("z", "x"):
        res, states, inputs = crb_pct(fb, 0.1, 0.01, args.tau_deg, args.seed)
        base[fb] = res
        sat = np.mean(np.abs(inputs) >= np.asarray(ACTION_LIMITS_DEG) - 1e-9, axis=0) * 100
        print(f"LQR on {fb}: rank {res.rank}/22, median CRB {res.median_relative_pct:.1f} %, "
              f"state std {np.round(states.std(axis=0), 3)}, input std {np.round(inputs.std(axis=0), 1)} deg, "
              f"saturated {np.round(sat, 1)} % of steps")  # fmt: skip
    for fb in ("z", "x"):
        other = [crb_pct(fb, 0.1, 0.01, args.tau_deg, args.seed + k)[0].median_relative_pct for k in (1, 2, 3)]
        print(f"LQR on {fb}, seeds {args.seed + 1}-{args.seed + 3}: median CRB {np.round(other, 1)} %")
    states, inputs = fly(100.0, 0.01, 0.1, args.tau_deg, "z", args.seed)
    with_x0 = cramer_rao_bound(states, inputs, 0.01, THETA_TRUE, G_SIGN_DEFAULT, 0.1, include_initial_state=True)
    print(f"LQR on z, initial state estimated too: median CRB {with_x0.median_relative_pct:.1f} %")
    print(f"\nPer-parameter CRB 1-sigma, % of |Theta_i| (100 s, 100 Hz, R = 0.1 I, tau {args.tau_deg} deg peak)")
    print(f"{'parameter':<12}{'Theta':>10}{'LQR on z':>12}{'LQR on x':>12}{'seed err':>10}{'seed/CRB_z':>12}")
    for i, name in enumerate(THETA_NAMES):
        cz, cx = base["z"].relative_std_pct[i], base["x"].relative_std_pct[i]
        print(f"{name:<12}{THETA_TRUE[i]:>10.4f}{cz:>12.3g}{cx:>12.3g}{SEED_TABLE2_PCT[i]:>10.3g}{SEED_TABLE2_PCT[i] / cz:>12.3g}")
    print(f"{'median':<12}{'':>10}{base['z'].median_relative_pct:>12.3g}{base['x'].median_relative_pct:>12.3g}"
          f"{np.median(SEED_TABLE2_PCT):>10.3g}")  # fmt: skip
    for fb in ("z", "x"):
        print(f"weakest directions (LQR on {fb}):")
        for d in base[fb].weak_directions[:4]:
            comp = ", ".join(f"{n} {w:+.2f}" for n, w in d["components"])
            print(f"   {d['std_pct']:10.3g} %  [{comp}]")

    print("\nSweeps (median CRB %, and how many of 22 parameters have CRB <= 2 %):")
    print(f"{'feedback':<9}{'R':>8}{'rate Hz':>9}{'tau deg':>9}{'median %':>10}{'n<=2%':>7}")
    rows = []
    for fb in ("z", "x"):
        for r in (0.1, 0.01, 1e-3, 1e-4):
            rows.append((fb, r, 0.01, args.tau_deg))
        for dt in (0.005, 0.002, 0.001):
            rows.append((fb, 0.1, dt, args.tau_deg))
        for tau in (10.0, 20.0):
            rows.append((fb, 0.1, 0.01, tau))
        rows += [(fb, 1e-3, 0.01, 20.0), (fb, 0.1, 0.001, 20.0), (fb, 1e-2, 0.002, 20.0)]
    medians = {}
    for fb, r, dt, tau in rows:
        if args.quick and dt < 0.002:
            continue
        res, _, _ = crb_pct(fb, r, dt, tau, args.seed)
        rel = res.relative_std_pct
        medians[fb, r, dt, tau] = float(np.median(rel))
        print(f"{fb:<9}{r:>8.0e}{1 / dt:>9.0f}{tau:>9.1f}{np.median(rel):>10.3g}{int(np.sum(rel <= 2.0)):>7}")

    print("\nExtrapolation, LQR on x (its trajectory does not depend on R: CRB ~ sqrt(R) exactly, and")
    print("~ 1/sqrt(n_samples) at a fixed trajectory). With the LQR on z the noise also drives the")
    print("trajectory, so read the z rows of the sweep instead of extrapolating.")
    for tau in (args.tau_deg, 20.0):
        med = medians.get(("x", 0.1, 0.01, tau), base["x"].median_relative_pct)
        factor = (med / 2.0) ** 2
        print(f"  tau {tau:4.1f} deg: median {med:.3g} % -> median 2 % needs R <= {0.1 / factor:.2g} I "
              f"(noise std {np.sqrt(0.1 / factor):.3g}) at 100 Hz, or ~{100 * factor:.3g} Hz at R = 0.1 I")  # fmt: skip
    ratio = SEED_TABLE2_PCT / base["z"].relative_std_pct
    below = int(np.sum(ratio < 0.5))
    p_half = 2 * stats.norm.cdf(0.5) - 1  # P(|N(0, 1)| < 0.5)
    print(f"\nSeed's Table II errors in units of our CRB sigma (LQR on z): median {np.median(ratio):.2g}; "
          f"{below} of 22 below 0.5 sigma, where an efficient estimator puts {100 * p_half:.0f} % "
          f"(~{22 * p_half:.0f}); binomial tail P(>= {below}) = {stats.binom.sf(below - 1, 22, p_half):.1g} "
          "(treating the 22 errors as independent)")  # fmt: skip
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
