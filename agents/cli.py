"""``f16-cloe train`` and ``f16-cloe evaluate``: RL agents on an observation source.

Examples
--------
::

    f16-cloe train --algo ppo --obs cloe --timesteps 300000 --seed 0 --out runs/ppo_cloe_0
    f16-cloe train --algo ppo --obs cloe --timesteps 300000 --seed 0 --out runs/ppo_cloe_0 --resume
    f16-cloe evaluate --model runs/ppo_cloe_0 --obs cloe --episodes 10 --seed 1000000
    f16-cloe evaluate --model lqr --obs oracle --episodes 10
    f16-cloe evaluate --model lqr_adaptive --obs cloe_theta --episodes 10
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

__all__ = ["main", "train_main", "evaluate_main"]

_SUMMARY_KEYS = ("mean_return", "std_return", "roll_rmse", "roll_rmse_settled", "roll_offset_settled",
                 "roll_jitter_settled", "surface_rate_rms_deg", "saturation_fraction", "terminated_fraction",
                 "attenuation", "within_3crb")  # fmt: skip


def _print_summary(label: str, summary: dict[str, Any]) -> None:
    parts = [f"{k} {summary[k]:.4g}" for k in _SUMMARY_KEYS if k in summary]
    print(f"{label}: " + ", ".join(parts))


def _hyperparams(items: Sequence[str], *, flag: str = "--hyperparams") -> dict[str, Any]:
    """``key:value`` pairs as rl-zoo3's ``--hyperparams`` and ``--env-kwargs`` (values parsed as YAML)."""
    from agents.training import parse_key_values

    try:
        return parse_key_values(items, flag=flag)
    except ValueError as err:
        raise SystemExit(str(err)) from None


def train_main(argv: Sequence[str] | None = None) -> int:
    """``f16-cloe train``: train an agent on a source and save the run (see :func:`agents.training.train_agent`).

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status (2 on a usage or argument error).
    """
    from agents.sources import SOURCES
    from agents.training import ALGOS, train_agent

    p = argparse.ArgumentParser(prog="f16-cloe train", description="train an SB3 agent on an observation source")
    p.add_argument("--algo", choices=list(ALGOS), default="ppo")
    p.add_argument("--obs", choices=list(SOURCES), default="cloe", help="observation source")
    p.add_argument("--timesteps", type=int, default=None, help="training env steps (default: the YAML's n_timesteps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=None, help="parallel sub-envs (default: the YAML's n_envs)")
    p.add_argument("--noise", type=float, default=None, help="sensor noise R = NOISE * I (default 0.1)")
    p.add_argument("--out", default=None, help="run folder (default runs/<algo>_<obs>_<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY:VALUE", help="override YAML entries")
    p.add_argument("--conf", default=None, help="another rl-zoo3 YAML file")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE",
                   help="env arguments over the YAML's env_kwargs, for training and evaluation (e.g. state_cost:[10,10,1,1])")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    out = args.out or f"runs/{args.algo}_{args.obs}_{args.seed}"
    try:
        metrics = train_agent(
            algo=args.algo, source=args.obs, out=out, timesteps=args.timesteps, seed=args.seed, n_envs=args.n_envs,
            noise=args.noise, resume=args.resume, hyperparams=_hyperparams(args.hyperparams),
            hyperparams_file=args.conf, env_kwargs=_hyperparams(args.env_kwargs, flag="--env-kwargs"),
            eval_episodes=args.eval_episodes, progress_bar=not args.no_progress,
        )  # fmt: skip
    except ValueError as err:
        print(f"f16-cloe train: {err}", file=sys.stderr)
        return 2
    _print_summary(f"{args.algo} on {args.obs}, {metrics['timesteps']} steps, {metrics['wall_s']} s", metrics)
    if "cold" in metrics and "warm" in metrics:
        _print_summary("  cold estimator", metrics["cold"])
    print(f"saved {out}/")
    return 0


def evaluate_main(argv: Sequence[str] | None = None) -> int:
    """``f16-cloe evaluate``: score a saved run, or the seed's LQR, on held-out flights.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status (2 on a usage or argument error).
    """
    from agents.evaluation import EVAL_SEED_BASE, evaluate_untrained, headline_metrics
    from agents.lqr import ADAPTIVE_SOURCES, CONTROLLERS, make_controller
    from agents.sources import SOURCES
    from agents.training import evaluate_run

    p = argparse.ArgumentParser(prog="f16-cloe evaluate", description="score a policy on full flights")
    p.add_argument("--model", required=True,
                   help=f"a run folder of `f16-cloe train` (or its model.zip), or a fixed controller: {', '.join(CONTROLLERS)}")
    p.add_argument("--obs", choices=list(SOURCES), default=None, help="observation source (default: the run's)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=EVAL_SEED_BASE, help="first flight's seed")
    p.add_argument("--seconds", type=float, default=100.0)
    p.add_argument("--noise", type=float, default=None, help="sensor noise R = NOISE * I (default 0.1)")
    p.add_argument("--warm-up", type=int, default=10, metavar="FLIGHTS",
                   help="a fixed controller on an estimator source: training flights its estimator learns in before the warm score (0: cold only)")
    p.add_argument("--out", default=None, help="folder for metrics.json")
    args = p.parse_args(argv)
    if args.episodes < 1:
        print(f"f16-cloe evaluate: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    if args.warm_up < 0:
        print(f"f16-cloe evaluate: --warm-up must be >= 0, got {args.warm_up}", file=sys.stderr)
        return 2
    env_kwargs = {} if args.noise is None else {"noise_cov": args.noise}
    if args.model in CONTROLLERS:
        source = args.obs or ("oracle_theta" if args.model == "lqr_adaptive" else "raw")
        if source == "stack":
            print("f16-cloe evaluate: the LQR reads [x_hat, x_d]; --obs stack has no such layout", file=sys.stderr)
            return 2
        if args.model == "lqr_adaptive" and source not in ADAPTIVE_SOURCES:
            print(f"f16-cloe evaluate: lqr_adaptive reads theta_hat; --obs must be one of {', '.join(ADAPTIVE_SOURCES)}", file=sys.stderr)
            return 2
        seeds = [args.seed + k for k in range(args.episodes)]
        res = evaluate_untrained(lambda: make_controller(args.model), source=source, seeds=seeds, seconds=args.seconds,
                                 env_kwargs=env_kwargs, warm_up_flights=args.warm_up)  # fmt: skip
        algo, obs = args.model, source
    else:
        run_dir = Path(args.model)
        run_dir = run_dir.parent if run_dir.suffix == ".zip" else run_dir
        if not (run_dir / "run.json").exists():
            print(f"f16-cloe evaluate: --model {args.model!r} is not a run folder of `f16-cloe train`", file=sys.stderr)
            return 2
        cfg = json.loads((run_dir / "run.json").read_text())
        if args.obs is not None and args.obs != cfg["obs"]:
            print(f"f16-cloe evaluate: the run was trained on --obs {cfg['obs']}, not {args.obs}", file=sys.stderr)
            return 2
        res = evaluate_run(run_dir, episodes=args.episodes, seconds=args.seconds, seed=args.seed, env_kwargs=env_kwargs)
        algo, obs = cfg["algo"], cfg["obs"]
    metrics: dict[str, Any] = {"algo": algo, "obs": obs, **headline_metrics(res)}
    _print_summary(f"{metrics['algo']} on {metrics['obs']}", metrics)
    if "warm" in metrics:
        _print_summary("  cold estimator", metrics["cold"])
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1, default=float))
        print(f"saved {out / 'metrics.json'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``train`` / ``evaluate`` (``argv[0]``).

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status (2 on a usage or argument error).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"train": train_main, "evaluate": evaluate_main}
    if not argv or argv[0] not in commands:
        print(f"usage: f16-cloe {{{','.join(commands)}}} ...", file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1:])
