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


class _Appended(gym.ObservationWrapper):
    """Eight more entries after the observation (over a stack: its frames are no longer the end)."""

    def __init__(self, env):
        super().__init__(env)
        n = env.observation_space.shape[0] + 8
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n,), dtype=np.float32)

    def observation(self, observation):
        return np.concatenate([observation, np.zeros(8, dtype=np.float32)])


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


class _Received(gym.Wrapper):
    """Keeps the action the env beneath ResidualAction was handed (the env clips its own too)."""

    def step(self, action):
        self.received = np.array(action)
        return self.env.step(action)


def test_the_residual_is_scaled_and_the_sum_clipped():
    for scale, residual in [(0.25, [1.0, -4.0]), (1.5, [1.0, -1.0])]:
        env = ResidualAction(_Received(gym.make("F16Lateral-oracle-v0")), controller="lqr_care", scale=scale)
        obs, _ = env.reset(seed=3)
        base = LQRPolicy.from_model()(obs[:4], obs[4:8])
        _, _, _, _, info = env.step(np.array(residual, dtype=np.float32))  # the residual is clipped to [-1, 1] first
        np.testing.assert_allclose(info["base_action"], base, rtol=1e-6)
        wanted = base + scale * np.clip(residual, -1.0, 1.0)
        np.testing.assert_allclose(env.env.received, np.clip(wanted, -1.0, 1.0), rtol=1e-6)
        assert env.action_space.shape == (2,)
    assert np.all(np.abs(wanted) > 1.0)  # the last case is clipped by the wrapper, not only by the env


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
    with pytest.raises(ValueError, match="flattened stack of frames"):
        ResidualAction(_Appended(gym.make("F16Lateral-stack-v0")))
    with pytest.raises(ValueError, match="`controller` 'lqr_adaptive' reads"):
        ResidualAction(gym.make("F16Lateral-raw-v0"), controller="lqr_adaptive")
    ResidualAction(gym.make("F16Lateral-oracle-v0"), scale=np.float32(0.2))  # numpy numbers are numbers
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

