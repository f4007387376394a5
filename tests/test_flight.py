"""The closed-loop episode loop shared by the harness and the excitation design (f16_env.flight)."""
import gymnasium as gym
import numpy as np
import pytest

import f16_env  # noqa: F401  (registers the env)
from f16_env.flight import fly
from f16_env.model import ACTION_LIMITS_DEG, K_SEED


def _lqr(obs, info):
    # the seed's LQR on the measurement (open loop leaves the envelope within seconds)
    return np.clip(-(info["measurement"] - info["reference"]) @ K_SEED.T / np.array(ACTION_LIMITS_DEG), -1, 1)


class _SometimesKey(gym.Wrapper):
    """Adds info["odd"] at odd steps only, and a string entry at every step."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.k = 0
        return obs, {**info, "odd": 1.0, "label": "x"}

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self.k += 1
        info = {**info, "label": "x"}
        if self.k % 2:
            info["odd"] = 1.0
        return obs, r, term, trunc, info


def test_fly_until_the_time_limit_keeps_complete_numeric_keys():
    env = _SometimesKey(gym.make("F16Lateral-v0", max_episode_steps=1500, noise_cov=0.01))
    obs, info = env.reset(seed=2)
    flight = fly(env, _lqr, obs, info, steps=2000)  # the time limit ends it first
    assert flight.n_steps == 1500 and not flight.terminated and flight.reason == ""
    assert "odd" not in flight.info and "label" not in flight.info  # missing at some steps; not numeric
    np.testing.assert_allclose(flight.info["time"], np.arange(1501) * 0.01)
    assert flight.info["state"].shape == (1501, 4) and np.all(np.isfinite(flight.info["state"]))


def test_fly_ends_on_termination_with_the_reason():
    env = gym.make("F16Lateral-v0", max_episode_steps=3000)
    obs, info = env.reset(seed=0)
    flight = fly(env, lambda obs, info: np.ones(2), obs, info, steps=3000, keys=("state",))  # full deflection: leaves the envelope
    assert flight.terminated and flight.reason and flight.n_steps < 3000
    assert list(flight.info) == ["state"]
    with pytest.raises(ValueError, match="steps"):
        fly(env, lambda obs, info: np.zeros(2), obs, info, steps=0)
    with pytest.raises(ValueError, match="nothing_here"):
        fly(env, lambda obs, info: np.zeros(2), obs, info, steps=10, keys=("nothing_here",))
