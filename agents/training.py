"""Train an SB3 / sb3-contrib agent on an observation source, resumably, and score it.

:func:`train_agent` is what ``f16-cloe train`` runs. Hyper-parameters come from the rl-zoo3
format YAML files of :data:`HYPERPARAMS_DIR` (one per algorithm, one entry per source's env id),
the same files ``python -m rl_zoo3.train ... --gym-packages agents.sources -conf FILE`` reads.

What ``--out DIR`` receives:

| file | what |
|---|---|
| ``model.zip`` | the trained model (SB3 ``save``) |
| ``vecnormalize.pkl`` | the frozen ``VecNormalize`` statistics, when the hyper-parameters normalise |
| ``estimator.npz`` | the estimator's learned state (sub-env 0) for a warm evaluation, where there is one |
| ``monitor/<i>.<k>.monitor.csv`` | SB3's monitor log of sub-env ``i`` in training segment ``k`` (0, then one per resume), outside the estimator wrapper |
| ``metrics.json`` | ``algo, obs, seed, timesteps, wall_s`` and the evaluation's metrics |
| ``learning_curve.png`` | training-episode return against timesteps |
| ``checkpoint/`` | everything a resumed run needs: model, statistics, replay buffer, estimators, step count |
| ``run.json`` | the run's arguments and the hyper-parameters used |

Examples
--------
A smoke run (a few hundred steps)::

    from agents.training import train_agent
    metrics = train_agent(algo="ppo", source="cloe", timesteps=512, seed=0, out="runs/ppo_cloe",
                          hyperparams={"n_steps": 128, "n_envs": 2}, eval_episodes=1, eval_seconds=2)
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Final, Sequence

import gymnasium as gym
import numpy as np
import yaml

from agents.evaluation import EVAL_SEED_BASE, evaluate_policy, headline_metrics
from agents.sources import env_id, estimator_of

__all__ = [
    "ALGOS",
    "HYPERPARAMS_DIR",
    "TRAIN_EPISODE_STEPS",
    "Algo",
    "load_hyperparams",
    "parse_key_values",
    "evaluation_env_kwargs",
    "env_wrapper",
    "train_agent",
    "read_monitor",
    "plot_learning_curve",
    "load_agent",
    "load_normalizer",
    "evaluate_run",
    "score_run",
]

HYPERPARAMS_DIR: Final = Path(__file__).with_name("hyperparams")
TRAIN_EPISODE_STEPS: Final = 2000  # 20 s training episodes (two square-wave periods); evaluation flies 100 s


@dataclass(frozen=True)
class Algo:
    """An algorithm of ``--algo``: where its class lives and its rl-zoo3 name (the YAML file's).

    Parameters
    ----------
    module, class_name : str
        The module and class of the algorithm (``"sb3_contrib"``, ``"RecurrentPPO"``).
    zoo_name : str
        rl-zoo3's name of the algorithm, also the hyper-parameter file's (``"ppo_lstm"``).
    off_policy : bool
        Whether it keeps a replay buffer (saved in checkpoints).
    recurrent : bool
        Whether its policy has a recurrent state.
    """

    module: str
    class_name: str
    zoo_name: str
    off_policy: bool
    recurrent: bool = False

    def cls(self) -> Any:
        """The algorithm's class (imports the ``rl`` extra)."""
        import importlib

        try:
            return getattr(importlib.import_module(self.module), self.class_name)
        except ImportError as err:  # pragma: no cover - depends on the install
            raise ImportError(f'--algo needs {self.module}: pip install -e ".[rl]"') from err


ALGOS: Final[dict[str, Algo]] = {
    "ppo": Algo("stable_baselines3", "PPO", "ppo", off_policy=False),
    "sac": Algo("stable_baselines3", "SAC", "sac", off_policy=True),
    "td3": Algo("stable_baselines3", "TD3", "td3", off_policy=True),
    "recurrent_ppo": Algo("sb3_contrib", "RecurrentPPO", "ppo_lstm", off_policy=False, recurrent=True),
}
_RUN_KEYS: Final = ("n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "env_wrapper")


def _check_algo(algo: str) -> Algo:
    if algo not in ALGOS:
        raise ValueError(f"`algo` must be one of {list(ALGOS)}, got {algo!r}")
    return ALGOS[algo]


def load_hyperparams(algo: str, source: str, *, path: str | Path | None = None) -> dict[str, Any]:
    """The rl-zoo3 hyper-parameters of ``algo`` on ``source`` (a fresh dict).

    Parameters
    ----------
    algo : str
        A key of :data:`ALGOS`.
    source : str
        A key of :data:`agents.sources.SOURCES`.
    path : path, optional
        Another rl-zoo3 YAML file (default ``HYPERPARAMS_DIR / "<zoo name>.yml"``).

    Raises
    ------
    ValueError
        If the algorithm or source is unknown or the file has no entry for the source's env id.
    """
    spec = _check_algo(algo)
    key = env_id(source)
    path = HYPERPARAMS_DIR / f"{spec.zoo_name}.yml" if path is None else Path(path)
    with open(path) as fh:
        table = yaml.safe_load(fh)
    if key not in table:
        raise ValueError(f"`path` {str(path)!r} has no entry for {key!r} (entries: {sorted(table)})")
    return dict(table[key])


def parse_key_values(items: Sequence[str], *, flag: str = "--hyperparams") -> dict[str, Any]:
    """``key:value`` pairs as rl-zoo3's ``--hyperparams`` and ``--env-kwargs`` take them.

    Parameters
    ----------
    items : sequence of str
        Entries ``"key:value"``; each value is parsed as YAML (``"state_cost:[10, 10, 1, 1]"``,
        ``"action_rate_cost:0.1"``).
    flag : str
        The command-line flag, named in the error.

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        On an entry without ``:`` or without a key.
    """
    out = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"{flag} entries must be key:value, got {item!r}")
        out[key] = yaml.safe_load(value)
    return out


def evaluation_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """A run's env arguments for its evaluation flights: ``max_episode_steps`` (the training
    episodes' length) dropped, since evaluation flies full flights of its own length.

    Parameters
    ----------
    env_kwargs : dict
        Arguments of ``gym.make`` for training.
    """
    return {k: v for k, v in env_kwargs.items() if k != "max_episode_steps"}


def _schedule(value: Any) -> Any:
    """rl-zoo3's ``"lin_<x>"``: linear decay from ``x`` to 0 over training."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return value


def _python_value(text: str) -> Any:
    """rl-zoo3 evaluates some entries (``policy_kwargs: "dict(net_arch=[64, 64])"``)."""
    import torch.nn as nn

    return eval(text, {"__builtins__": {}}, {"dict": dict, "nn": nn, "list": list, "tuple": tuple})  # noqa: S307


def _split_hyperparams(hp: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split rl-zoo3 entries into the run's (``n_envs`` ...) and the algorithm's keyword arguments."""
    run = {k: hp[k] for k in _RUN_KEYS if k in hp}
    algo_kwargs = {k: v for k, v in hp.items() if k not in _RUN_KEYS}
    for key in ("learning_rate", "clip_range"):
        if key in algo_kwargs:
            algo_kwargs[key] = _schedule(algo_kwargs[key])
    if isinstance(algo_kwargs.get("policy_kwargs"), str):
        algo_kwargs["policy_kwargs"] = _python_value(algo_kwargs["policy_kwargs"])
    if isinstance(algo_kwargs.get("train_freq"), list):
        algo_kwargs["train_freq"] = tuple(algo_kwargs["train_freq"])
    if "noise_type" in algo_kwargs:  # rl-zoo3's action noise of TD3/DDPG/SAC
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        kind, std = algo_kwargs.pop("noise_type"), float(algo_kwargs.pop("noise_std", 0.1))
        classes = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
        if kind not in classes:
            raise ValueError(f"`noise_type` must be one of {list(classes)}, got {kind!r}")
        n_actions = 2
        algo_kwargs["action_noise"] = classes[kind](mean=np.zeros(n_actions), sigma=std * np.ones(n_actions))
    normalize = run.get("normalize", False)
    if isinstance(normalize, str):
        normalize = _python_value(normalize)
    if normalize is True:
        normalize = {}
    if isinstance(normalize, dict) and "gamma" in algo_kwargs:
        normalize = {**normalize, "gamma": algo_kwargs["gamma"]}  # as rl-zoo3 does
    run["normalize"] = normalize if isinstance(normalize, dict) else None
    return run, algo_kwargs


def env_wrapper(entry: Any) -> Callable[[gym.Env], gym.Env] | None:
    """rl-zoo3's ``env_wrapper`` entry as a function that wraps an env (None: no entry).

    Parameters
    ----------
    entry : str, dict, list or None
        A wrapper's dotted name, ``{name: kwargs}``, or a list of them (applied in order), as
        rl-zoo3 reads them (``rl_zoo3.utils.get_wrapper_class``).

    Raises
    ------
    ValueError
        If a named wrapper cannot be imported or the entry is malformed.
    """
    if entry is None:
        return None
    from rl_zoo3.utils import get_wrapper_class

    try:
        return get_wrapper_class({"env_wrapper": entry})
    except (ImportError, AttributeError, ValueError, TypeError, AssertionError) as err:  # rl-zoo3 asserts on a malformed entry
        raise ValueError(f"`env_wrapper` {entry!r} could not be loaded: {err}") from err


def _make_env_fn(
    source: str, index: int, monitor_dir: Path, segment: int, env_kwargs: dict, source_kwargs: dict | None,
    wrap: Callable[[gym.Env], gym.Env] | None = None,
) -> Callable[[], gym.Env]:  # fmt: skip
    def make() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        env = gym.make(env_id(source), source_kwargs=source_kwargs, **env_kwargs)
        # Monitor outside the estimator wrapper: episodes a wrapper ends are recorded too. One
        # file per sub-env and training segment (a resume starts a segment), each with SB3's
        # header, so that SB3's and rl-zoo3's readers load them. The YAML's env_wrapper goes
        # outside the Monitor, as SB3's make_vec_env puts rl-zoo3's: the log keeps the env's reward.
        env = Monitor(env, str(monitor_dir / f"{index}.{segment}"))
        return env if wrap is None else wrap(env)

    return make


def _monitor_rows(monitor_dir: Path) -> dict[str, int]:
    """Episode rows in each monitor file (the two header lines excluded)."""
    return {p.name: max(0, len(p.read_text().splitlines()) - 2) for p in sorted(monitor_dir.glob("*.monitor.csv"))}


def _segment_of(path: Path) -> int:
    """The training segment of a monitor file ``<i>.<k>.monitor.csv`` (0 for ``<i>.monitor.csv``)."""
    parts = path.name[: -len(".monitor.csv")].split(".")
    return int(parts[1]) if len(parts) > 1 else 0


def _truncate_monitor(monitor_dir: Path, rows: dict[str, int]) -> None:
    """Cut the monitor files back to a checkpoint: the steps after it are flown again."""
    for path in sorted(monitor_dir.glob("*.monitor.csv")):
        if path.name not in rows:
            path.unlink()  # a segment begun after the checkpoint
            continue
        lines = path.read_text().splitlines(keepends=True)
        path.write_text("".join(lines[: 2 + rows[path.name]]))


def _estimators(venv: Any) -> list[Any]:
    """The estimator wrapper of each sub-env that learns parameters (``theta_hat``), or [].

    Only a learned parameter estimate carries over to another flight; a filter's state estimate
    (the EKF on the linear part, the low-pass) belongs to the flight it was made on.
    """
    found = [estimator_of(env) for env in venv.envs]
    return [e for e in found if e is not None and e.n_params > 0 and hasattr(e, "save")]


def _checkpoint_callback(directory: Path, every: int, wall: Callable[[], float]) -> Any:
    """An SB3 callback that calls :func:`_save_checkpoint` every ``every`` env steps.

    It saves at the start of a rollout, after the previous update: nothing collected but not
    yet trained on is lost (PPO's rollout buffer is not saved), and the count starts at the
    step the run (or its resume) started from.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class Checkpoint(BaseCallback):
        def _on_training_start(self) -> None:
            self.last = self.num_timesteps

        def _on_rollout_start(self) -> None:
            if self.num_timesteps - self.last >= every:
                self.last = self.num_timesteps
                _save_checkpoint(self.model, directory, wall_s=wall())

        def _on_step(self) -> bool:
            return True

    return Checkpoint()


def _save_checkpoint(model: Any, directory: Path, *, wall_s: float) -> None:
    """Model, VecNormalize statistics, replay buffer, estimators' state, step count, monitor rows.

    Written into a fresh folder that then replaces the previous checkpoint: a run killed at
    any moment leaves one complete checkpoint (``state.json``, written last, marks it
    complete; see :func:`_find_checkpoint`).
    """
    tmp = directory.with_name(directory.name + ".tmp")
    old = directory.with_name(directory.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    model.save(tmp / "model.zip")
    if model.get_vec_normalize_env() is not None:
        model.get_vec_normalize_env().save(str(tmp / "vecnormalize.pkl"))
    if getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
    for i, est in enumerate(_estimators(_base_venv(model.get_env()))):
        est.save(tmp / f"estimator_{i}.npz")
    state = {"num_timesteps": int(model.num_timesteps), "wall_s": float(wall_s),
             "monitor_rows": _monitor_rows(directory.parent / "monitor")}  # fmt: skip
    (tmp / "state.json").write_text(json.dumps(state))
    shutil.rmtree(old, ignore_errors=True)
    if directory.exists():
        directory.rename(old)
    tmp.rename(directory)
    shutil.rmtree(old, ignore_errors=True)


def _find_checkpoint(directory: Path) -> Path | None:
    """The complete checkpoint: ``directory``, or the one a kill left mid-swap (``.old``)."""
    for candidate in (directory, directory.with_name(directory.name + ".old")):
        if (candidate / "state.json").exists():
            return candidate
    return None


def _base_venv(venv: Any) -> Any:
    """The DummyVecEnv under a VecNormalize (or the venv itself)."""
    return venv.venv if hasattr(venv, "venv") else venv


def read_monitor(monitor_dir: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Training episodes of all sub-envs in step order: total timesteps and returns.

    Parameters
    ----------
    monitor_dir : path
        A folder of SB3 monitor files ``<env index>.<segment>.monitor.csv`` (as
        :func:`train_agent` writes them).

    Returns
    -------
    steps, returns : arrays of shape (n_episodes,)
        The run's total env steps when each episode ended (the sub-envs step in lock-step, so
        ``n_envs`` times the sub-env's own cumulative steps; an episode cut by a resume is not
        counted) and its return, sorted by steps.
    """
    per_env: dict[int, list[tuple[int, Path]]] = {}
    for path in Path(monitor_dir).glob("*.monitor.csv"):
        index = int(path.name.split(".")[0])
        per_env.setdefault(index, []).append((_segment_of(path), path))
    steps, returns = [], []
    for files in per_env.values():
        lengths, rs = [], []
        for _, path in sorted(files):
            for line in path.read_text().splitlines()[2:]:  # SB3's "#{...}" and "r,l,t" headers
                r, length = line.split(",")[:2]
                rs.append(float(r))
                lengths.append(int(length))
        steps.append(len(per_env) * np.cumsum(lengths, dtype=np.int64))
        returns.append(np.array(rs))
    if not steps:
        return np.zeros(0), np.zeros(0)
    all_steps, all_returns = np.concatenate(steps), np.concatenate(returns)
    order = np.argsort(all_steps, kind="stable")
    return all_steps[order].astype(np.float64), all_returns[order]


def plot_learning_curve(monitor_dir: str | Path, path: str | Path, *, title: str = "") -> None:
    """Save a PNG of the training return against timesteps (episodes and a moving average).

    Parameters
    ----------
    monitor_dir : path
        A folder of SB3 monitor CSV files (see :func:`read_monitor`).
    path : path
        The PNG to write.
    title : str
        The figure's title.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    steps, returns = read_monitor(monitor_dir)
    fig = Figure(figsize=(7, 4), dpi=100)
    ax = fig.add_subplot()
    if steps.size:
        ax.plot(steps, returns, ".", alpha=0.3, label="episode")
        k = max(1, steps.size // 20)
        smooth = np.convolve(returns, np.ones(k) / k, mode="valid")
        ax.plot(steps[k - 1 :], smooth, label=f"mean of {k}")
        ax.legend()
    ax.set_xlabel("timesteps")
    ax.set_ylabel(f"return per {TRAIN_EPISODE_STEPS}-step training episode")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def load_agent(algo: str, path: str | Path) -> Any:
    """Load a model saved by :func:`train_agent` (``model.zip``), on the CPU.

    Parameters
    ----------
    algo : str
        A key of :data:`ALGOS`.
    path : path
        The ``model.zip``.

    Returns
    -------
    The SB3 / sb3-contrib model.
    """
    return _check_algo(algo).cls().load(str(path), device="cpu")


def load_normalizer(path: Path) -> Any:
    """Read the frozen observation statistics of a run (``vecnormalize.pkl``; None when absent).

    Parameters
    ----------
    path : Path
        The pickle written by training.
    """
    import pickle

    if not path.exists():
        return None
    with open(path, "rb") as fh:
        vn = pickle.load(fh)  # VecNormalize pickles without its venv (SB3's __getstate__)
    vn.training = False
    vn.norm_reward = False
    return vn


def evaluate_run(
    run_dir: str | Path,
    *,
    episodes: int = 10,
    seconds: float = 100.0,
    seed: int = EVAL_SEED_BASE,
    env_kwargs: dict | None = None,
) -> dict[str, Any]:
    """Evaluate a finished run of :func:`train_agent` on held-out flights, cold and warm.

    Parameters
    ----------
    run_dir : path
        The run's ``--out`` folder.
    episodes : int
        Flights, seeds ``seed .. seed + episodes - 1``.
    seconds : float
        Flight length, s.
    seed : int
        First evaluation seed (training never uses seeds this large).
    env_kwargs : dict, optional
        Env arguments that override the run's (e.g. another ``noise_cov``).

    Returns
    -------
    dict
        ``"cold"`` and, where the source has an estimator state, ``"warm"``: each the
        ``evaluate_policy`` summary; ``"flights_cold"`` / ``"flights_warm"`` their per-flight
        scores.
    """
    run_dir = Path(run_dir)
    cfg = json.loads((run_dir / "run.json").read_text())
    model = load_agent(cfg["algo"], run_dir / "model.zip")
    normalizer = load_normalizer(run_dir / "vecnormalize.pkl")
    seeds = [seed + k for k in range(episodes)]
    common = dict(source=cfg["obs"], seeds=seeds, seconds=seconds, env_kwargs={**cfg["eval_env_kwargs"], **(env_kwargs or {})},
                  source_kwargs=cfg["source_kwargs"], normalizer=normalizer,
                  env_wrapper=env_wrapper(cfg["hyperparams"].get("env_wrapper")))  # fmt: skip
    out: dict[str, Any] = {}
    cold = evaluate_policy(model, **common)
    out["cold"], out["flights_cold"] = cold["summary"], cold["flights"]
    if (run_dir / "estimator.npz").exists():
        warm = evaluate_policy(model, estimator_state=run_dir / "estimator.npz", **common)
        out["warm"], out["flights_warm"] = warm["summary"], warm["flights"]
    return out


def train_agent(
    *,
    algo: str,
    source: str,
    out: str | Path,
    timesteps: int | None = None,
    seed: int = 0,
    n_envs: int | None = None,
    noise: float | None = None,
    resume: bool = False,
    hyperparams: dict[str, Any] | None = None,
    hyperparams_file: str | Path | None = None,
    env_kwargs: dict[str, Any] | None = None,
    source_kwargs: dict | None = None,
    episode_steps: int | None = None,
    eval_episodes: int = 10,
    eval_seconds: float = 100.0,
    checkpoint_every: int = 50_000,
    progress_bar: bool = False,
    verbose: int = 0,
) -> dict[str, Any]:
    """Train ``algo`` on ``source``, save the run into ``out`` and evaluate it.

    Parameters
    ----------
    algo : str
        A key of :data:`ALGOS` (``"ppo"``, ``"sac"``, ``"td3"``, ``"recurrent_ppo"``).
    source : str
        Observation source, a key of :data:`agents.sources.SOURCES`.
    out : path
        The run's folder (see the module docstring for what it receives).
    timesteps : int, optional
        Training env steps; default the YAML's ``n_timesteps``.
    seed : int
        Seed of the agent and of the training envs (sub-env ``i`` gets ``seed + i``).
    n_envs : int, optional
        Parallel sub-envs; default the YAML's ``n_envs``.
    noise : float, optional
        Sensor noise ``R = noise I`` of training and evaluation; default the env's (0.1).
    resume : bool
        Continue from ``out/checkpoint`` (model, statistics, replay buffer, estimators, step
        count, monitor logs cut back to the checkpoint) to ``timesteps``; a finished run's
        ``metrics.json`` is read back. The run's settings (``run.json``) must be the same.
        Without it, an ``out`` that holds a run is an error (nothing is overwritten).
    hyperparams : dict, optional
        Entries that override the YAML's (rl-zoo3's ``--hyperparams``).
    hyperparams_file : path, optional
        Another rl-zoo3 YAML file.
    env_kwargs : dict, optional
        Arguments of ``gym.make`` merged over the YAML's ``env_kwargs`` (rl-zoo3's ``--env-kwargs``),
        for training and evaluation alike, e.g. ``{"state_cost": [10, 10, 1, 1]}``.
    source_kwargs : dict, optional
        Arguments of the source's wrapper.
    episode_steps : int, optional
        Length of a training episode (``max_episode_steps``), steps; default the YAML's
        ``env_kwargs.max_episode_steps``, else :data:`TRAIN_EPISODE_STEPS`.
    eval_episodes, eval_seconds : int, float
        Held-out evaluation flights and their length.
    checkpoint_every : int
        Env steps between checkpoints.
    progress_bar : bool
        SB3's progress bar (tqdm + rich).
    verbose : int
        SB3 verbosity.

    Returns
    -------
    dict
        The content of ``metrics.json``.

    Raises
    ------
    ValueError
        On an unknown algorithm or source, a non-positive step count, an ``out`` that holds
        a run while ``resume`` is False, or a resume with other settings than the run's.
    """
    spec = _check_algo(algo)
    env_id(source)
    for name, value in (("timesteps", timesteps), ("n_envs", n_envs), ("episode_steps", episode_steps)):
        if value is not None and (not isinstance(value, (int, np.integer)) or value < 1):
            raise ValueError(f"`{name}` must be a positive integer, got {value!r}")
    if noise is not None and not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"`noise` must be a finite number >= 0, got {noise!r}")
    out = Path(out)
    ckpt = out / "checkpoint"
    found = _find_checkpoint(ckpt)
    if not resume and (found is not None or (out / "model.zip").exists()):
        raise ValueError(f"`out` {str(out)!r} already holds a run: pass resume=True (--resume) or another folder")
    if resume and (out / "metrics.json").exists():
        return json.loads((out / "metrics.json").read_text())

    hp = load_hyperparams(algo, source, path=hyperparams_file)
    hp.update(hyperparams or {})
    run, algo_kwargs = _split_hyperparams(hp)
    wrap = env_wrapper(run.get("env_wrapper"))  # a bad entry fails before the run folder is written
    n_envs = int(n_envs or run.get("n_envs", 1))
    total = int(timesteps or run["n_timesteps"])
    env_kwargs = {**(run.get("env_kwargs") or {}), **(env_kwargs or {})}
    if noise is not None:
        env_kwargs["noise_cov"] = float(noise)
    eval_env_kwargs = evaluation_env_kwargs(env_kwargs)
    if episode_steps is not None:
        env_kwargs["max_episode_steps"] = int(episode_steps)
    env_kwargs.setdefault("max_episode_steps", TRAIN_EPISODE_STEPS)
    cfg = {"algo": algo, "obs": source, "seed": int(seed), "n_envs": n_envs, "env_kwargs": env_kwargs,
           "eval_env_kwargs": eval_env_kwargs, "source_kwargs": source_kwargs,
           "hyperparams": {k: repr(v) if callable(v) else v for k, v in hp.items()}}  # fmt: skip
    cfg = json.loads(json.dumps(cfg, default=str))  # as it reads back from run.json
    monitor_dir = out / "monitor"
    if resume and found is not None:
        saved = json.loads((out / "run.json").read_text())
        changed = sorted(k for k in cfg if saved.get(k) != cfg[k])
        if changed:  # a resumed run continues the same experiment, or it is another run
            raise ValueError(f"`resume`: the run in {str(out)!r} differs in {changed}; continue it with its own "
                             "settings or train into another folder")  # fmt: skip
        state = json.loads((found / "state.json").read_text())
        if "monitor_rows" in state:  # (checkpoints of the first version did not record them)
            _truncate_monitor(monitor_dir, state["monitor_rows"])
        segment = 1 + max((_segment_of(p) for p in monitor_dir.glob("*.monitor.csv")), default=-1)
    else:
        state, segment = None, 0
        shutil.rmtree(monitor_dir, ignore_errors=True)  # a run killed before its first checkpoint restarts whole
    out.mkdir(parents=True, exist_ok=True)
    monitor_dir.mkdir(exist_ok=True)
    (out / "run.json").write_text(json.dumps(cfg, indent=1))

    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = DummyVecEnv([_make_env_fn(source, i, monitor_dir, segment, env_kwargs, source_kwargs, wrap) for i in range(n_envs)])
    cls = spec.cls()
    start = time.perf_counter()
    wall_before = 0.0 if state is None else float(state.get("wall_s", 0.0))

    def wall() -> float:
        return wall_before + time.perf_counter() - start

    if state is not None:
        if (found / "vecnormalize.pkl").exists():
            venv = VecNormalize.load(str(found / "vecnormalize.pkl"), venv)
        model = cls.load(str(found / "model.zip"), env=venv, device="cpu")
        if spec.off_policy and (found / "replay_buffer.pkl").exists():
            model.load_replay_buffer(found / "replay_buffer.pkl")
        # New random streams from the resume point on (torch, numpy, the action space and the
        # sub-envs' seeded resets; `load` re-seeded them all with the run's seed), training env
        # seeds kept below the evaluation seeds.
        model.set_random_seed((int(seed) * 1009 + 7919 * (int(model.num_timesteps) // 64 + 1)) % (EVAL_SEED_BASE // 2))
        # The seeded reset restarts the estimators; each one's learned state is loaded by that
        # same reset, so the first observation already shows it.
        estimators = _estimators(_base_venv(venv))
        if estimators:
            _base_venv(venv).set_options([{"estimator_state": str(found / f"estimator_{i}.npz")} for i in range(n_envs)])
        model._last_obs = venv.reset()
        model._last_episode_starts = np.ones(n_envs, dtype=bool)
        if isinstance(venv, VecNormalize):
            model._last_original_obs = venv.get_original_obs()
        reset_num_timesteps = False
    else:
        if run["normalize"] is not None:
            venv = VecNormalize(venv, **run["normalize"])
        policy = run.get("policy", "MlpLstmPolicy" if spec.recurrent else "MlpPolicy")
        model = cls(policy, venv, seed=int(seed), verbose=verbose, device="cpu", **algo_kwargs)
        reset_num_timesteps = True
    remaining = total - int(model.num_timesteps)
    if remaining > 0:
        callback = _checkpoint_callback(ckpt, int(checkpoint_every), wall)
        model.learn(remaining, callback=callback, reset_num_timesteps=reset_num_timesteps, progress_bar=progress_bar)
    wall_s = wall()
    _save_checkpoint(model, ckpt, wall_s=wall_s)

    model.save(out / "model.zip")
    if isinstance(venv, VecNormalize):
        venv.save(str(out / "vecnormalize.pkl"))
    estimators = _estimators(_base_venv(venv))
    if estimators:
        estimators[0].save(out / "estimator.npz")
    venv.close()
    plot_learning_curve(monitor_dir, out / "learning_curve.png", title=f"{algo} on {source}, seed {seed}")

    return score_run(out, timesteps=int(model.num_timesteps), wall_s=wall_s, episodes=eval_episodes,
                     seconds=eval_seconds)  # fmt: skip


def score_run(
    run_dir: str | Path, *, timesteps: int, wall_s: float, episodes: int = 10, seconds: float = 100.0
) -> dict[str, Any]:
    """Evaluate a trained run (:func:`evaluate_run`) and write its ``metrics.json``.

    :func:`train_agent` ends with this; call it again to re-score a run after the evaluation
    changed, without training it again.

    Parameters
    ----------
    run_dir : path
        The run's folder (``run.json``, ``model.zip``, ...).
    timesteps : int
        Steps the model was trained for.
    wall_s : float
        Wall time of its training, s.
    episodes, seconds : int, float
        Held-out flights and their length.

    Returns
    -------
    dict
        The content of ``metrics.json``: ``algo, obs, seed, timesteps, wall_s, noise``, the
        headline summary (warm where the source has an estimator state, else cold), ``"cold"``,
        ``"warm"`` and the headline's per-flight scores under ``"flights"``.
    """
    run_dir = Path(run_dir)
    cfg = json.loads((run_dir / "run.json").read_text())
    evaluation = evaluate_run(run_dir, episodes=episodes, seconds=seconds)
    metrics: dict[str, Any] = {"algo": cfg["algo"], "obs": cfg["obs"], "seed": int(cfg["seed"]),
                               "timesteps": int(timesteps), "wall_s": round(float(wall_s), 1),
                               "noise": float(cfg["eval_env_kwargs"].get("noise_cov", 0.1)),
                               "eval_seeds": [EVAL_SEED_BASE, EVAL_SEED_BASE + episodes - 1],
                               "eval_seconds": seconds, **headline_metrics(evaluation)}  # fmt: skip
    tmp = run_dir / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=1, default=_json_default))
    os.replace(tmp, run_dir / "metrics.json")  # metrics.json marks a finished run: written whole or not at all
    return metrics


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
