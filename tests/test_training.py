"""Training runs: smoke runs of every algorithm, the run folder, resuming, evaluation, the CLI."""
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from agents.evaluation import evaluate_policy, fly  # noqa: E402
from agents.lqr import LQRPolicy  # noqa: E402
from agents.sources import SOURCES  # noqa: E402
from agents.training import ALGOS, _split_hyperparams, load_hyperparams, read_monitor, train_agent  # noqa: E402

TINY = {
    "ppo": {"n_steps": 64, "n_envs": 2, "batch_size": 64, "n_epochs": 1},
    "recurrent_ppo": {"n_steps": 64, "n_envs": 2, "batch_size": 64, "n_epochs": 1},
    "sac": {"learning_starts": 32, "batch_size": 32, "buffer_size": 1000},
    "td3": {"learning_starts": 32, "batch_size": 32, "buffer_size": 1000},
}


@pytest.mark.parametrize("algo", list(ALGOS))
@pytest.mark.parametrize("source", list(SOURCES))
def test_every_yaml_has_every_source_and_builds_a_model(algo, source):
    run, kwargs = _split_hyperparams(load_hyperparams(algo, source))
    assert run["n_timesteps"] > 0 and run["env_kwargs"]["max_episode_steps"] == 2000
    if algo == "td3":
        assert "action_noise" in kwargs and "noise_type" not in kwargs


@pytest.mark.parametrize("algo", list(ALGOS))
def test_smoke_run_of_every_algorithm(algo, tmp_path):
    source = "cloe_theta" if algo == "ppo" else "raw"
    m = train_agent(algo=algo, source=source, out=tmp_path, timesteps=128, seed=0, hyperparams=TINY[algo],
                    eval_episodes=2, eval_seconds=1.0)
    for key in ("algo", "obs", "seed", "timesteps", "wall_s", "mean_return", "std_return", "roll_rmse",
                "roll_rmse_settled", "surface_rate_rms_deg", "saturation_fraction", "terminated_fraction"):
        assert key in m, key
    assert m["algo"] == algo and m["obs"] == source and m["timesteps"] >= 128
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["mean_return"] == pytest.approx(m["mean_return"])
    for name in ("model.zip", "learning_curve.png", "run.json", "monitor/0.0.monitor.csv", "checkpoint/state.json"):
        assert (tmp_path / name).exists(), name
    assert (tmp_path / "vecnormalize.pkl").exists() == (algo in ("ppo", "recurrent_ppo"))
    if source == "cloe_theta":  # an estimator that learns: scored cold and warm, its state saved
        assert (tmp_path / "estimator.npz").exists() and "cold" in m and "warm" in m
        assert "attenuation" in m and "within_3crb" in m


def test_a_seeded_run_repeats_and_an_existing_run_is_not_overwritten(tmp_path):
    kwargs = dict(algo="ppo", source="raw", timesteps=128, seed=3, hyperparams=TINY["ppo"], eval_episodes=1,
                  eval_seconds=1.0)
    a = train_agent(out=tmp_path / "a", **kwargs)
    b = train_agent(out=tmp_path / "b", **kwargs)
    assert a["mean_return"] == b["mean_return"] and a["flights"] == b["flights"]
    with pytest.raises(ValueError, match="already holds a run"):
        train_agent(out=tmp_path / "a", **kwargs)
    # a finished run resumed is only read back
    assert train_agent(out=tmp_path / "a", resume=True, **kwargs)["mean_return"] == a["mean_return"]


def test_resume_continues_model_buffer_estimator_and_monitor(tmp_path, monkeypatch):
    # A run interrupted after a checkpoint: only checkpoint/, monitor/ and run.json are left.
    from estimators import CLOEWrapper

    kwargs = dict(algo="sac", source="cloe_theta", seed=0, hyperparams=TINY["sac"], eval_episodes=1,
                  eval_seconds=1.0, episode_steps=20)
    train_agent(out=tmp_path, timesteps=96, **kwargs)
    for name in ("metrics.json", "model.zip", "estimator.npz"):
        (tmp_path / name).unlink()
    saved_theta = np.load(tmp_path / "checkpoint" / "estimator_0.npz")["theta_hat"]
    loaded = []
    original = CLOEWrapper.load
    monkeypatch.setattr(CLOEWrapper, "load", lambda self, path: (loaded.append(str(path)), original(self, path))[1])
    m = train_agent(out=tmp_path, timesteps=192, resume=True, **kwargs)
    assert m["timesteps"] == 192
    assert any(p.endswith("checkpoint/estimator_0.npz") for p in loaded)
    assert np.any(saved_theta != 0.0)  # what was loaded had been learned
    # the replay buffer came back: it holds the steps before and after the resume
    import pickle

    with open(tmp_path / "checkpoint" / "replay_buffer.pkl", "rb") as fh:
        buffer = pickle.load(fh)
    assert buffer.size() == 192
    # the monitor log: 4 episodes of 20 steps before the checkpoint at 96, 4 after, in order
    assert sorted(p.name for p in (tmp_path / "monitor").iterdir()) == ["0.0.monitor.csv", "0.1.monitor.csv"]
    steps, _ = read_monitor(tmp_path / "monitor")
    np.testing.assert_array_equal(steps, 20 * np.arange(1, 9))
    for path in (tmp_path / "monitor").iterdir():  # the headers SB3's load_results reads
        first, second = path.read_text().splitlines()[:2]
        assert first.startswith("#{") and second == "r,l,t"


def test_resume_cuts_the_log_back_to_the_checkpoint_and_checks_the_settings(tmp_path):
    from agents.training import _find_checkpoint

    kwargs = dict(algo="ppo", source="raw", seed=0, hyperparams=TINY["ppo"], eval_episodes=1, eval_seconds=1.0,
                  episode_steps=16, checkpoint_every=64)
    train_agent(out=tmp_path, timesteps=128, **kwargs)
    state = json.loads((tmp_path / "checkpoint" / "state.json").read_text())
    assert state["num_timesteps"] == 128 and state["wall_s"] > 0
    assert state["monitor_rows"] == {"0.0.monitor.csv": 4, "1.0.monitor.csv": 4}
    # a kill mid-swap leaves the previous checkpoint as checkpoint.old: it is found
    (tmp_path / "checkpoint").rename(tmp_path / "checkpoint.old")
    assert _find_checkpoint(tmp_path / "checkpoint") == tmp_path / "checkpoint.old"
    (tmp_path / "metrics.json").unlink()
    with (tmp_path / "monitor" / "0.0.monitor.csv").open("a") as fh:
        fh.write("1.0,16,9.9\n")  # an episode flown after the checkpoint, before the kill
    with pytest.raises(ValueError, match="differs in"):
        train_agent(out=tmp_path, timesteps=256, resume=True, **{**kwargs, "seed": 1})
    m = train_agent(out=tmp_path, timesteps=256, resume=True, **kwargs)
    assert m["timesteps"] == 256
    steps, _ = read_monitor(tmp_path / "monitor")
    np.testing.assert_array_equal(steps, np.repeat(32 * np.arange(1, 9), 2))  # 2 envs x 16 steps, no orphan row


def test_bad_training_arguments(tmp_path):
    with pytest.raises(ValueError, match="`algo` must be one of"):
        train_agent(algo="dqn", source="raw", out=tmp_path)
    with pytest.raises(ValueError, match="`source` must be one of"):
        train_agent(algo="ppo", source="kalman", out=tmp_path)
    with pytest.raises(ValueError, match="`timesteps` must be a positive integer"):
        train_agent(algo="ppo", source="raw", out=tmp_path, timesteps=0)
    with pytest.raises(ValueError, match="`noise` must be"):
        train_agent(algo="ppo", source="raw", out=tmp_path, noise=-1.0)
    with pytest.raises(ValueError, match="no entry for"):
        load_hyperparams("ppo", "raw", path=_write(tmp_path / "h.yml", "Other-v0: {n_timesteps: 1}\n"))


def _write(path, text):
    path.write_text(text)
    return path


def test_evaluation_flies_full_flights_in_lockstep_like_single_flights():
    # batched flights give the same per-flight result as flying each alone
    both = fly(LQRPolicy(), source="cloe", seeds=[1_000_000, 1_000_001], seconds=1.0)
    alone = fly(LQRPolicy(), source="cloe", seeds=[1_000_001], seconds=1.0)
    np.testing.assert_array_equal(both[1]["state"], alone[0]["state"])
    assert both[0]["steps"] == 100 and not both[0]["terminated"]
    res = evaluate_policy(LQRPolicy(), source="oracle", seeds=[1_000_000], seconds=1.0)
    assert res["flights"][0]["attenuation"] == 0.0  # the oracle's x_hat is x


def test_each_evaluation_flight_keeps_its_own_aircraft():
    # with theta_spread every seeded flight flies another aircraft: its record (and its CRB score) has that one
    flights = fly(LQRPolicy(), source="cloe_theta", seeds=[1_000_000, 1_000_001], seconds=0.5, env_kwargs={"theta_spread": 0.3})
    alone = fly(LQRPolicy(), source="cloe_theta", seeds=[1_000_001], seconds=0.5, env_kwargs={"theta_spread": 0.3})
    assert not np.array_equal(flights[0]["theta"], flights[1]["theta"])
    np.testing.assert_array_equal(flights[1]["theta"], alone[0]["theta"])


class _RecordingPolicy:
    """Checks the recurrent contract: the state comes back, episode_start only at the first step."""

    def __init__(self):
        self.starts = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.starts.append(episode_start.copy())
        assert (state is None) == (len(self.starts) == 1)
        return np.zeros((obs.shape[0], 2)), ("lstm", len(self.starts))


def test_evaluation_passes_the_recurrent_state_and_episode_start():
    policy = _RecordingPolicy()
    fly(policy, source="raw", seeds=[5, 6], seconds=0.05)
    assert policy.starts[0].all() and not any(s.any() for s in policy.starts[1:])


def test_warm_evaluation_loads_the_estimator_state(tmp_path):
    from estimators import CLOEWrapper
    import gymnasium as gym

    env = CLOEWrapper(gym.make("F16Lateral-v0"), case="E")
    env.reset(seed=0)
    env.estimator._theta[:] = 0.5  # a recognisable learned state
    env.save(tmp_path / "est.npz")
    warm = fly(LQRPolicy(), source="cloe_theta", seeds=[1_000_000], seconds=0.01, estimator_state=tmp_path / "est.npz")
    cold = fly(LQRPolicy(), source="cloe_theta", seeds=[1_000_000], seconds=0.01)
    # after one step most entries are still where they started: 0.5 warm, 0 cold
    assert np.median(np.abs(warm[0]["theta_hat"] - 0.5)) < 0.05 and np.median(np.abs(cold[0]["theta_hat"])) < 0.05
    with pytest.raises(ValueError, match="no estimator that loads"):
        fly(LQRPolicy(), source="raw", seeds=[1], seconds=0.01, estimator_state=tmp_path / "est.npz")


def test_cli_train_and_evaluate(tmp_path, capsys):
    from benchmarks.main_cli import main

    out = tmp_path / "run"
    assert main(["train", "--algo", "ppo", "--obs", "oracle", "--timesteps", "128", "--out", str(out),
                 "--hyperparams", "n_steps:64", "n_envs:2", "--eval-episodes", "1", "--no-progress"]) == 0
    assert (out / "metrics.json").exists()
    assert main(["evaluate", "--model", str(out), "--episodes", "1", "--seconds", "1", "--out", str(tmp_path / "e")]) == 0
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["obs"] == "oracle"
    assert main(["evaluate", "--model", "lqr", "--obs", "cloe", "--episodes", "1", "--seconds", "1", "--warm-up", "2",
                 "--out", str(tmp_path / "l")]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "lqr on cloe" in printed and "cold estimator" in printed  # scored warm and cold, as a trained agent
    fixed = json.loads((tmp_path / "l" / "metrics.json").read_text())
    assert fixed["mean_return"] == fixed["warm"]["mean_return"] != fixed["cold"]["mean_return"]
    assert main(["evaluate", "--model", "lqr", "--obs", "cloe", "--episodes", "1", "--seconds", "1", "--warm-up", "0",
                 "--out", str(tmp_path / "c")]) == 0  # fmt: skip
    cold_only = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert "warm" not in cold_only and cold_only["mean_return"] == fixed["cold"]["mean_return"]
    assert main(["evaluate", "--model", "lqr", "--obs", "cloe", "--episodes", "1", "--warm-up", "-1"]) == 2
    assert "--warm-up must be >= 0" in capsys.readouterr().err
    assert main(["evaluate", "--model", "lqr", "--obs", "stack", "--episodes", "1"]) == 2
    assert main(["evaluate", "--model", "lqr_adaptive", "--episodes", "1", "--seconds", "0.5", "--out", str(tmp_path / "a")]) == 0
    adaptive = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert (adaptive["algo"], adaptive["obs"]) == ("lqr_adaptive", "oracle_theta")  # the default source with theta
    assert main(["evaluate", "--model", "lqr_adaptive", "--obs", "cloe", "--episodes", "1"]) == 2  # no theta_hat in it
    assert "lqr_adaptive reads theta_hat" in capsys.readouterr().err
    assert main(["evaluate", "--model", str(tmp_path), "--episodes", "1"]) == 2
    assert main(["train", "--algo", "ppo", "--obs", "oracle", "--timesteps", "128", "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_cli_env_kwargs_reach_training_and_evaluation(tmp_path, capsys):
    """rl-zoo3's --env-kwargs: merged over the YAML's env_kwargs, recorded, and passed to the env."""
    from benchmarks.main_cli import main

    out = tmp_path / "run"
    assert main(["train", "--algo", "ppo", "--obs", "oracle", "--timesteps", "128", "--out", str(out),
                 "--hyperparams", "n_steps:64", "n_envs:2", "--eval-episodes", "1", "--no-progress",
                 "--env-kwargs", "state_cost:[10, 10, 1, 1]", "action_cost:0.1"]) == 0  # fmt: skip
    run = json.loads((out / "run.json").read_text())
    assert run["env_kwargs"] == {"max_episode_steps": 2000, "state_cost": [10, 10, 1, 1], "action_cost": 0.1}
    assert run["eval_env_kwargs"] == {"state_cost": [10, 10, 1, 1], "action_cost": 0.1}
    assert main(["train", "--algo", "ppo", "--obs", "oracle", "--timesteps", "128", "--out", str(tmp_path / "bad"),
                 "--hyperparams", "n_steps:64", "n_envs:2", "--no-progress", "--env-kwargs", "state_cost:[1, 1]"]) == 2
    assert "state_cost" in capsys.readouterr().err


def test_warm_up_gives_a_fixed_controller_the_estimator_state_of_its_own_flights(tmp_path):
    from agents.evaluation import warm_up_estimator
    from agents.lqr import make_controller

    path = warm_up_estimator(make_controller("lqr_care"), source="cloe_theta", path=tmp_path / "state.npz", flights=2, seconds=3.0)
    learned = np.load(path)["theta_hat"]
    assert np.all(np.isfinite(learned)) and np.abs(learned).max() > 0  # it learned from theta_hat = 0
    # the warm flight starts from what was learned; a seeded flight without it starts cold
    [warm] = fly(make_controller("lqr_care"), source="cloe_theta", seeds=[1_000_000], seconds=0.05, estimator_state=path)
    [cold] = fly(make_controller("lqr_care"), source="cloe_theta", seeds=[1_000_000], seconds=0.05)
    assert np.abs(warm["theta_hat"] - learned.reshape(-1)).max() < np.abs(cold["theta_hat"] - learned.reshape(-1)).max()
    with pytest.raises(ValueError, match="`source` 'raw' has no estimator"):
        warm_up_estimator(make_controller("lqr_care"), source="raw", path=tmp_path / "x.npz")
    with pytest.raises(ValueError, match="`flights` must be a positive integer"):
        warm_up_estimator(make_controller("lqr_care"), source="cloe", path=tmp_path / "x.npz", flights=0)
