"""CLOE across episodes: what the persisting ``theta_hat`` buys from the second episode on.

The aircraft does not change between episodes, so ``CLOEWrapper`` keeps ``theta_hat`` (and its
covariance) across ``reset()``. With ``refine="episode_end"`` the estimate is replaced at the end
of each episode by the batch output-error estimate of that flight. This script flies
``--episodes`` consecutive 100 s episodes per seed (the seed's setup: R = 0.1 I, 100 Hz, square
reference, LQR acting on ``x_hat``, ``theta_hat_0 = 0``) and prints, per episode, the
attenuation ``RMSE(x_hat - x) / RMSE(z - x)`` over its second half and the median parameter
error at its end.

Usage::

    python -m benchmarks.bench_episodes [--seeds 0 1 2 3 4] [--episodes 3] [--refine episode_end]
"""

from __future__ import annotations

import argparse
from typing import Sequence

import gymnasium as gym
import numpy as np

import f16_env
from agents.lqr import LQRPolicy
from benchmarks.harness import attenuation_of
from estimators import CLOEWrapper

__all__ = ["fly_episodes", "main"]


def fly_episodes(seed: int, episodes: int, refine: str, seconds: float = 100.0) -> list[dict[str, float]]:
    """Fly consecutive episodes with one persisting ``CLOEWrapper``; one dict of metrics each.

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
    """
    env = CLOEWrapper(gym.make("F16Lateral-v0", max_episode_steps=int(round(seconds / 0.01))), case="E", refine=refine)
    policy = LQRPolicy()
    out = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed) if episode == 0 else env.reset()
        log = {key: [info[key]] for key in ("x_hat", "measurement", "state")}
        terminated = False
        for _ in range(int(round(seconds / 0.01))):
            obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
            for key, values in log.items():
                values.append(info[key])
            if terminated or truncated:
                break
        pct = 100 * np.abs(info["theta_hat"] - f16_env.THETA_TRUE) / np.abs(f16_env.THETA_TRUE)
        out.append({
            "attenuation": attenuation_of(*(np.array(log[key]) for key in ("x_hat", "measurement", "state"))),
            "median_pct": float(np.median(pct)),
            "terminated": bool(terminated),
        })  # fmt: skip
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the per-episode table (markdown).

    Parameters
    ----------
    argv : sequence of str, optional
        ``--seeds ... --episodes N --refine MODE``.
    """
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_episodes", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--refine", choices=("never", "episode_end"), default="episode_end")
    args = parser.parse_args(argv)
    runs = {seed: fly_episodes(seed, args.episodes, args.refine) for seed in args.seeds}
    print(f"CLOEWrapper(case='E', refine={args.refine!r}), seeds {args.seeds}: median [min, max] over seeds")
    print("| episode | attenuation | median parameter error, % | terminated |")
    print("|---:|---|---|---:|")
    for ep in range(args.episodes):
        att = np.array([runs[s][ep]["attenuation"] for s in args.seeds])
        med = np.array([runs[s][ep]["median_pct"] for s in args.seeds])
        term = sum(runs[s][ep]["terminated"] for s in args.seeds)
        print(f"| {ep + 1} | {np.median(att):.3f} [{att.min():.3f}, {att.max():.3f}] | "
              f"{np.median(med):.1f} [{med.min():.1f}, {med.max():.1f}] | {term}/{len(args.seeds)} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
