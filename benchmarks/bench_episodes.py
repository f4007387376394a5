"""CLOE across episodes: what ``theta_hat`` carries from one episode into the next.

For a fixed aircraft ``CLOEWrapper`` keeps ``theta_hat`` (and its covariance) across ``reset()``;
with ``refine="episode_end"`` the estimate is replaced at the end of each episode by the batch
output-error estimate of that flight. With ``--theta-spread s`` the env draws another aircraft at
every reset (domain randomisation), and ``--episode-start`` chooses what the estimate carries
over (``continue``, ``reopen``, ``restart``; :func:`estimators.wrapper_base.episode_start_mode`).

This script flies ``--episodes`` consecutive 100 s episodes per seed (the seed's setup: R = 0.1 I,
100 Hz, square reference, LQR acting on ``x_hat``, ``theta_hat_0 = 0``; the first reset seeded,
the later ones not, as an agent's training loop resets) and prints, per episode, the attenuation
``RMSE(x_hat - x) / RMSE(z - x)`` over its second half, the median parameter error at its end and
the fraction of the determined parameters (CRB under 30 %) within 3 CRB-sigma of the episode's own
aircraft, against the CRB of that episode's data.

Usage::

    f16-cloe bench episodes [--seeds 0 1 2 3 4] [--episodes 3] [--refine episode_end]
        [--theta-spread 0.5] [--episode-start auto] [--identify recursive] [--estimator cloe] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from agents.lqr import LQRPolicy
from benchmarks.harness import Episode, attenuation
from benchmarks.identification_grid import crb_up_to
from estimators import CLOEWrapper, EKFWrapper
from estimators.metrics import determined_within_crb
from estimators.wrapper_base import EPISODE_START_MODES

__all__ = ["fly_episodes", "main"]

_DT = 0.01


def fly_episodes(
    seed: int,
    episodes: int,
    refine: str = "never",
    seconds: float = 100.0,
    *,
    theta_spread: float = 0.0,
    episode_start: str = "auto",
    identify: str = "recursive",
    noise: float = 0.1,
    score_crb: bool = True,
    estimator: str = "cloe",
) -> list[dict[str, Any]]:
    """Fly consecutive episodes with one estimator wrapper kept across them; one dict of metrics each.

    Parameters
    ----------
    seed : int
        Seed of the first reset (later resets are unseeded: the env's generator continues).
    episodes : int
        Number of consecutive episodes.
    refine : {"never", "episode_end"}
        The wrapper's ``refine`` mode.
    seconds : float
        Episode length, s.
    theta_spread : float
        The env's domain randomisation (0: the same aircraft every episode).
    episode_start : str
        The wrapper's ``episode_start``.
    identify : {"recursive", "global"}
        The wrapper's ``identify``.
    noise : float
        R = ``noise`` I.
    score_crb : bool
        Score ``within_3crb`` (a CRB of each episode's data, about a second per episode).
    estimator : {"cloe", "joint_ekf"}
        ``CLOEWrapper(case="E")`` or the augmented-state ``EKFWrapper(model="joint")`` (which
        takes ``episode_start`` and ignores ``refine`` and ``identify``).

    Returns
    -------
    list of dict
        Per episode: ``attenuation``, ``median_pct``, ``within_3crb`` (NaN unless ``score_crb``),
        ``terminated``, ``reason``, ``steps``.
    """
    n = int(round(seconds / _DT))
    env = gym.make("F16Lateral-v0", max_episode_steps=n, noise_cov=noise, theta_spread=theta_spread)
    if estimator == "joint_ekf":
        env = EKFWrapper(env, model="joint", episode_start=episode_start)
    elif estimator == "cloe":
        env = CLOEWrapper(env, case="E", refine=refine, identify=identify, episode_start=episode_start)
    else:
        raise ValueError(f"`estimator` must be 'cloe' or 'joint_ekf', got {estimator!r}")
    policy = LQRPolicy()
    out = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed) if episode == 0 else env.reset()
        theta = env.unwrapped.theta.copy()
        log = {key: [info[key]] for key in ("time", "x_hat", "measurement", "state", "reference", "applied_action")}
        terminated = False
        for _ in range(n):
            obs, _, terminated, truncated, info = env.step(policy(info["x_hat"], info["reference"]))
            for key, values in log.items():
                values.append(info[key])
            if terminated or truncated:
                break
        ep = Episode(**{key: np.array(values) for key, values in log.items()})
        theta_hat = np.asarray(info["theta_hat"], dtype=float)  # refine="episode_end": the refined estimate
        pct = 100 * np.abs(theta_hat - theta) / np.abs(theta)
        w3 = float("nan")
        if score_crb:
            crb = crb_up_to(ep, ep.n_steps, noise_cov=noise, theta=theta)
            w3 = float(determined_within_crb(theta_hat, crb.std[: theta.shape[0]], theta, sigmas=3.0)["within_3crb"])
        out.append({
            "attenuation": attenuation(ep),
            "median_pct": float(np.median(pct)),
            "within_3crb": w3,
            "terminated": bool(terminated),
            "reason": str(info.get("termination_reason", "")) if terminated else "",
            "steps": ep.n_steps,
        })  # fmt: skip
    env.close()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the per-episode table (markdown).

    Parameters
    ----------
    argv : sequence of str, optional
        ``--seeds ... --episodes N --refine MODE --theta-spread S --episode-start MODE
        --identify MODE --estimator NAME --noise R --no-crb --json FILE``.
    """
    parser = argparse.ArgumentParser(prog="f16-cloe bench episodes", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--refine", choices=("never", "episode_end"), default="episode_end")
    parser.add_argument("--theta-spread", type=float, default=0.0, help="domain randomisation of the aircraft per reset")
    parser.add_argument("--episode-start", choices=EPISODE_START_MODES, default="auto")
    parser.add_argument("--identify", choices=("recursive", "global"), default="recursive")
    parser.add_argument("--estimator", choices=("cloe", "joint_ekf"), default="cloe")
    parser.add_argument("--noise", type=float, default=0.1, help="R = noise I")
    parser.add_argument("--no-crb", action="store_true", help="skip the CRB score (faster)")
    parser.add_argument("--json", default=None, help="also write every episode's metrics here")
    args = parser.parse_args(argv)
    runs = {
        seed: fly_episodes(
            seed, args.episodes, args.refine, theta_spread=args.theta_spread, episode_start=args.episode_start,
            identify=args.identify, noise=args.noise, score_crb=not args.no_crb, estimator=args.estimator,
        )
        for seed in args.seeds
    }  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "runs": {str(s): r for s, r in runs.items()}}, f, indent=1)
    print(
        (f"EKFWrapper(model='joint', episode_start={args.episode_start!r}), " if args.estimator == "joint_ekf" else
         f"CLOEWrapper(case='E', refine={args.refine!r}, identify={args.identify!r}, episode_start={args.episode_start!r}), ")
        +
        f"theta_spread {args.theta_spread}, R = {args.noise} I, seeds {args.seeds}: median [min, max] over seeds"
    )
    print("| episode | attenuation | median parameter error, % | within 3 CRB-sigma | terminated |")
    print("|---:|---|---|---|---:|")
    for ep in range(args.episodes):
        att, med, w3 = (np.array([runs[s][ep][key] for s in args.seeds]) for key in ("attenuation", "median_pct", "within_3crb"))
        term = sum(runs[s][ep]["terminated"] for s in args.seeds)
        w3_text = "-" if np.isnan(w3).all() else f"{np.median(w3):.2f} [{w3.min():.2f}, {w3.max():.2f}]"
        print(f"| {ep + 1} | {np.median(att):.3f} [{att.min():.3f}, {att.max():.3f}] | "
              f"{np.median(med):.1f} [{med.min():.1f}, {med.max():.1f}] | {w3_text} | {term}/{len(args.seeds)} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
