"""Reshaped training rewards (agents.rewards) and rl-zoo3's env_wrapper entry in training and evaluation."""
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import f16_env  # noqa: F401
from agents.evaluation import fly
from agents.lqr import LQRPolicy
from agents.rewards import TrackingKernel

LAPLACE = [{"agents.rewards.TrackingKernel": {"kernel": "laplace"}}]


@pytest.mark.parametrize("cost", [0.0, 0.01, 0.25, 1.0, 4.84, 30.0])
def test_kernels_of_a_known_cost(cost):
    env = gym.make("F16Lateral-v0")
    r = math.exp(-cost)
    assert TrackingKernel(env, kernel="gaussian").reward(r) == pytest.approx(r, rel=1e-12)
    assert TrackingKernel(env, kernel="gaussian", scale=4.0).reward(r) == pytest.approx(math.exp(-cost / 4), rel=1e-12)
    assert TrackingKernel(env, kernel="laplace").reward(r) == pytest.approx(math.exp(-math.sqrt(cost)), rel=1e-12)
    assert TrackingKernel(env, kernel="laplace", scale=2.0).reward(r) == pytest.approx(math.exp(-math.sqrt(cost / 2)), rel=1e-12)


def test_kernels_keep_the_reward_bounded_and_ordered():
    env = gym.make("F16Lateral-v0")
    rewards = np.exp(-np.linspace(0.0, 50.0, 201))
    for wrapper in (TrackingKernel(env, kernel="laplace"), TrackingKernel(env, kernel="gaussian", scale=4.0)):
        shaped = np.array([wrapper.reward(r) for r in rewards] + [wrapper.reward(0.0)])
        assert np.all((shaped >= 0) & (shaped <= 1)) and shaped[0] == 1.0 and shaped[-1] == 0.0
        assert np.all(np.diff(shaped) < 0)  # more cost, less reward
    # far from the reference the Laplace kernel keeps a slope the env's kernel has lost
    far = math.exp(-4.84)  # 2.2 rad of roll error
    assert TrackingKernel(env, kernel="laplace").reward(far) > 10 * far


def test_bad_kernel_arguments():
    env = gym.make("F16Lateral-v0")
    with pytest.raises(ValueError, match="`kernel` must be one of"):
        TrackingKernel(env, kernel="huber")
    for scale in (0.0, -1.0, math.inf, math.nan, True, "2"):
        with pytest.raises(ValueError, match="`scale` must be"):
            TrackingKernel(env, scale=scale)
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        TrackingKernel(env).reward(-0.5)


def test_an_evaluated_flight_counts_the_envs_reward_beneath_the_wrapper():
    seen = []

    class Recorder(gym.Wrapper):
        def step(self, action):
            out = self.env.step(action)
            seen.append(out[1])
            return out

    plain = fly(LQRPolicy(), source="cloe", seeds=[1_000_000], seconds=0.5)[0]
    wrapped = fly(LQRPolicy(), source="cloe", seeds=[1_000_000], seconds=0.5,
                  env_wrapper=lambda env: Recorder(TrackingKernel(env, kernel="laplace")))[0]  # fmt: skip
    np.testing.assert_array_equal(wrapped["state"], plain["state"])
    assert wrapped["return"] == plain["return"]
    assert len(seen) == 50 and sum(seen) < plain["return"]  # the wrapper ran (near the reference, c < 1, it pays less)


def test_env_wrapper_goes_outside_the_monitor(tmp_path):
    from agents.training import _make_env_fn, env_wrapper

    make = _make_env_fn("raw", 0, tmp_path, 0, {"max_episode_steps": 5}, None, env_wrapper(LAPLACE))
    env = make()
    env.reset(seed=0)
    shaped = [env.step(np.array([0.5, -0.5], dtype=np.float32))[1] for _ in range(5)]
    env.close()
    logged = float((tmp_path / "0.0.monitor.csv").read_text().splitlines()[2].split(",")[0])
    env_rewards = [math.exp(-math.log(r) ** 2) for r in shaped]  # r = exp(-sqrt(c)): c = ln(r)^2
    assert logged == pytest.approx(sum(env_rewards), abs=1e-5) and sum(shaped) < logged


def test_training_applies_the_yaml_env_wrapper_in_training_and_evaluation(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("rl_zoo3")
    from agents.training import train_agent

    # rl-zoo3's TimeFeatureWrapper adds an observation entry: evaluating without it would fail
    hp = {"n_steps": 64, "n_envs": 2, "batch_size": 64, "n_epochs": 1,
          "env_wrapper": ["rl_zoo3.wrappers.TimeFeatureWrapper", *LAPLACE]}  # fmt: skip
    m = train_agent(algo="ppo", source="oracle", out=tmp_path / "run", timesteps=128, seed=0, hyperparams=hp,
                    eval_episodes=1, eval_seconds=0.5)  # fmt: skip
    assert json.loads((tmp_path / "run" / "run.json").read_text())["hyperparams"]["env_wrapper"] == hp["env_wrapper"]
    assert 0 < m["mean_return"] <= 50  # the env's reward, at most 1 a step
    with pytest.raises(ValueError, match="`env_wrapper`"):
        train_agent(algo="ppo", source="oracle", out=tmp_path / "bad", timesteps=128, hyperparams={**hp, "env_wrapper": "agents.rewards.Nope"})
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ValueError, match="`env_wrapper`"):  # two wrappers in one mapping: rl-zoo3's format error
        train_agent(algo="ppo", source="oracle", out=tmp_path / "bad", timesteps=128,
                    hyperparams={**hp, "env_wrapper": [{"agents.rewards.TrackingKernel": {}, "rl_zoo3.wrappers.TimeFeatureWrapper": {}}]})  # fmt: skip
    assert not (tmp_path / "bad").exists()
