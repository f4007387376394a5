"""The ``f16-cloe`` command line: ``demo``, ``reproduce`` (:mod:`benchmarks.reproduce`), ``bench``
(:mod:`benchmarks.cli`), ``train`` / ``evaluate`` (:mod:`agents.cli`), ``study`` (:mod:`benchmarks.study`) and ``rl-study``
(:mod:`benchmarks.rl_study`).

It lives in the top layer, ``benchmarks``, because it drives every other one: the environment
package ``f16_env`` imports neither ``estimators``, ``agents`` nor ``benchmarks``.
``python -m benchmarks.main_cli`` runs it without the installed ``f16-cloe`` script.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["main", "fly_lqr_episode"]


def fly_lqr_episode(*, seconds: float, seed: int, on: str = "measurement", **env_kwargs) -> dict[str, np.ndarray]:
    """Fly one episode of ``F16Lateral-v0`` with the seed's LQR acting on ``z`` or the true state.

    Parameters
    ----------
    seconds : float
        Episode length, s.
    seed : int
        Seed of the env.
    on : {"measurement", "state"}
        What the LQR acts on.
    **env_kwargs
        Arguments of the env.

    Returns
    -------
    dict with ``time`` (T,), ``state``, ``measurement``, ``reference`` (T, 4), ``applied_action``
    (T, 2) and ``reward`` (T,).
    """
    import gymnasium as gym

    import f16_env  # noqa: F401  (registers the env)
    from agents.lqr import LQRPolicy

    if on not in ("measurement", "state"):
        raise ValueError(f"`on` must be 'measurement' or 'state', got {on!r}")
    env = gym.make("F16Lateral-v0", **env_kwargs)
    policy = LQRPolicy(action_limits=env.unwrapped.action_limits)
    _, info = env.reset(seed=seed)
    keys = ("time", "state", "measurement", "reference", "applied_action")
    log = {k: [info[k]] for k in keys}
    log["reward"] = [0.0]
    for _ in range(int(round(seconds / env.unwrapped.dt))):
        _, reward, terminated, truncated, info = env.step(policy(info[on], info["reference"]))
        for k in keys:
            log[k].append(info[k])
        log["reward"].append(reward)
        if terminated or truncated:
            break
    return {k: np.asarray(v) for k, v in log.items()}


def _demo(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from f16_env.rendering import plot_episode

    log = fly_lqr_episode(seconds=args.seconds, seed=args.seed, on=args.on)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(10, 6), dpi=100)
    plot_episode(
        fig, log["time"], log["state"], log["measurement"], log["reference"],
        title=f"F16Lateral-v0, seed's LQR acting on the {args.on}, {log['time'][-1]:.0f} s, seed {args.seed}",
    )  # fmt: skip
    fig.tight_layout()
    fig.savefig(out)
    rmse = np.sqrt(np.mean((log["state"][:, 1] - log["reference"][:, 1]) ** 2))
    print(f"saved {out}  (roll tracking RMSE {rmse:.3f} rad, return {log['reward'].sum():.1f})")
    return 0


def _delegate(module: str, function: str = "main") -> "callable":
    def run(args: argparse.Namespace) -> int:
        import importlib

        try:
            target = importlib.import_module(module)
        except ModuleNotFoundError as err:
            print(f"this command is not available in this version ({err.name} is missing)", file=sys.stderr)
            return 2
        return int(getattr(target, function)(args.rest) or 0)

    return run


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``f16-cloe``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    parser = argparse.ArgumentParser(prog="f16-cloe", description="F16Lateral: F-16 lateral env and CLOE estimators")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="fly one episode with the seed's LQR and save a figure")
    demo.add_argument("--seconds", type=float, default=30.0, help="episode length, s (default 30)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--on", choices=("measurement", "state"), default="measurement", help="what the LQR acts on")
    demo.add_argument("--out", default="results/demo.png", help="figure path (default results/demo.png)")
    demo.set_defaults(func=_demo)
    for name, module, function, text in (
        ("reproduce", "benchmarks.reproduce", "main", "reproduce the seed's §VI (cases A-E, Table II, Fig. 7, Fig. 9)"),
        ("bench", "benchmarks.cli", "main", "run the accuracy and speed benchmarks"),
        ("train", "agents.cli", "train_main", "train an RL agent on an observation source (the `rl` extra)"),
        ("evaluate", "agents.cli", "evaluate_main", "score a trained agent or the LQR on full flights"),
        ("rl-study", "benchmarks.rl_study", "main", "the RL study: every observation source, several seeds"),
        ("study", "benchmarks.study", "main", "the estimator under varied controllers and excitation (issue #12)"),
    ):
        cmd = sub.add_parser(name, help=text, add_help=False)
        cmd.set_defaults(func=_delegate(module, function), delegated=True)
    # The delegated commands parse their own options (argparse.REMAINDER would drop a leading
    # "--out"), so everything this parser does not know is handed on.
    args, rest = parser.parse_known_args(argv)
    if rest and not getattr(args, "delegated", False):
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
