"""Residual policy learning: the agent's action corrects a fixed controller's."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import FlattenObservation, FrameStackObservation

import agents.sources  # noqa: F401  (registers the source ids)
from agents.evaluation import fly
from agents.lqr import LQRPolicy, make_controller
from agents.residual import ResidualAction

RESIDUAL = [{"agents.residual.ResidualAction": {"controller": "lqr_care", "scale": 0.2}}]


class _DictObs(gym.ObservationWrapper):
    """The observation as a Dict, which the controller cannot read as [x_hat, x_d]."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Dict({"obs": env.observation_space})

    def observation(self, observation):
        return {"obs": observation}


class _Constant:
    """A policy that always answers ``action``."""

    def __init__(self, action):
        self.action = np.asarray(action, dtype=np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.tile(self.action, (len(obs), 1)), None


@pytest.mark.parametrize("source, controller", [("cloe", "lqr_care"), ("raw", "lqr"), ("oracle_theta", "lqr_adaptive")])
def test_a_zero_residual_flies_the_controller(source, controller):
    plain = fly(make_controller(controller), source=source, seeds=[1_000_000, 1_000_001], seconds=1.0)
    residual = fly(_Constant([0.0, 0.0]), source=source, seeds=[1_000_000, 1_000_001], seconds=1.0,
                   env_wrapper=lambda env: ResidualAction(env, controller=controller, scale=0.3))  # fmt: skip
    for a, b in zip(plain, residual):
        np.testing.assert_array_equal(a["state"], b["state"])
        assert a["return"] == b["return"]


def test_on_stacked_frames_the_controller_reads_the_newest():
    # The newest frame of `stack` is raw's [z, x_d]: a zero residual flies the controller on `raw`.
    seeds = [1_000_000, 1_000_001]
    plain = fly(make_controller("lqr_care"), source="raw", seeds=seeds, seconds=1.0)
    residual = fly(_Constant([0.0, 0.0]), source="stack", seeds=seeds, seconds=1.0,
                   env_wrapper=lambda env: ResidualAction(env, controller="lqr_care"))  # fmt: skip
    for a, b in zip(plain, residual):
        np.testing.assert_array_equal(a["state"], b["state"])
        assert a["return"] == b["return"]


def test_the_residual_is_scaled_and_the_sum_clipped():
    env = ResidualAction(gym.make("F16Lateral-oracle-v0"), controller="lqr_care", scale=0.25)
    obs, _ = env.reset(seed=3)
    limits = env.unwrapped.config.action_limits
    base = LQRPolicy.from_model()(obs[:4], obs[4:8])
    _, _, _, _, info = env.step(np.array([1.0, -4.0], dtype=np.float32))  # the residual is clipped to [-1, 1] first
    np.testing.assert_allclose(info["base_action"], base, rtol=1e-6)
    np.testing.assert_allclose(info["applied_action"] / limits, np.clip(base + 0.25 * np.array([1.0, -1.0]), -1, 1), rtol=1e-5)
    obs = env.reset(seed=3)[0]
    _, _, _, _, info = env.step(np.array([1.0, 1.0], dtype=np.float32))
    assert env.action_space.shape == (2,) and np.all(np.abs(info["applied_action"] / limits) <= 1.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="`controller` must be one of"):
        ResidualAction(gym.make("F16Lateral-oracle-v0"), controller="pid")
    for scale in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="`scale` must be a finite number > 0"):
            ResidualAction(gym.make("F16Lateral-oracle-v0"), scale=scale)
    with pytest.raises(ValueError, match="starting with \\[x_hat, x_d\\]"):
        ResidualAction(_DictObs(gym.make("F16Lateral-oracle-v0")))
    twice = FlattenObservation(FrameStackObservation(gym.make("F16Lateral-stack-v0"), stack_size=2))
    with pytest.raises(ValueError, match="stacks frames twice"):
        ResidualAction(twice)
    with pytest.raises(gym.error.ResetNeeded):
        ResidualAction(gym.make("F16Lateral-oracle-v0")).step(np.zeros(2))


def test_training_a_residual_agent_from_the_yaml_entry(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("rl_zoo3")
    from agents.training import train_agent

    hp = {"n_steps": 64, "n_envs": 2, "batch_size": 64, "n_epochs": 1, "env_wrapper": RESIDUAL}
    m = train_agent(algo="ppo", source="cloe", out=tmp_path / "run", timesteps=128, seed=0, hyperparams=hp,
                    eval_episodes=1, eval_seconds=0.5)  # fmt: skip
    assert 0 < m["mean_return"] <= 50 and m["terminated_fraction"] == 0.0
