"""SB3 smoke run: tiny training on the raw env and behind an estimator wrapper, then evaluation."""
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.lqr import LQRPolicy  # noqa: E402
from agents.sb3 import evaluate, make_training_env, train  # noqa: E402


def test_ppo_smoke_run_and_evaluate():
    model = train("PPO", total_timesteps=128, seed=0, algorithm_kwargs={"n_steps": 64, "batch_size": 32, "n_epochs": 1})
    scores = evaluate(model, n_episodes=1, max_steps=50)
    assert np.isfinite(scores["mean_return"]) and scores["episodes"] == 1


def test_make_vec_env_with_wrapper_class():
    from tests.test_wrapper_base import Passthrough

    venv = make_training_env(n_envs=2, wrapper_class=Passthrough, wrapper_kwargs={"observation": "flat"})
    obs = venv.reset()
    assert obs.shape == (2, 8)
    obs, rewards, dones, infos = venv.step(np.zeros((2, 2)))
    assert "x_hat" in infos[0] and rewards.shape == (2,)


def test_lqr_evaluates_like_a_model():
    scores = evaluate(LQRPolicy(), n_episodes=1, max_steps=200, env_kwargs={"noise_cov": 0.0})
    assert scores["terminated_fraction"] == 0 and scores["roll_rmse"] < 0.5


def test_bad_arguments():
    with pytest.raises(ValueError, match="`algorithm` must be one of"):
        train("DQN", total_timesteps=10)
    with pytest.raises(ValueError, match="`total_timesteps`"):
        train("PPO", total_timesteps=0)
