"""SB3VecEnv: SB3's VecEnv contract over the native vector env and a vector estimator wrapper."""
import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecMonitor  # noqa: E402

import f16_env  # noqa: F401,E402  (registers the env)
from agents.sb3_vec_env import SB3VecEnv  # noqa: E402
from estimators import CLOEVectorWrapper, RawMeasurementVectorWrapper  # noqa: E402


def make_envs(n=4, max_steps=30, mode="SameStep"):
    return gym.make_vec("F16Lateral-v0", num_envs=n, vectorization_mode="vector_entry_point",
                        max_episode_steps=max_steps, autoreset_mode=mode)  # fmt: skip


def test_next_step_env_is_refused_with_a_fix():
    with pytest.raises(ValueError, match=r"autoreset_mode='SameStep'"):
        SB3VecEnv(make_envs(mode="NextStep"))
    with pytest.raises(TypeError, match=r"`envs` must be a gymnasium.vector.VectorEnv"):
        SB3VecEnv(gym.make("F16Lateral-v0"))


@pytest.mark.parametrize("observation", ["dict", "flat"])
def test_reset_in_the_same_step_with_the_terminal_observation(observation):
    """Each done row: terminal_observation is its episode's last, the returned obs its next episode's first."""
    reference = RawMeasurementVectorWrapper(make_envs(), observation=observation)  # the same run, stepped directly
    venv = SB3VecEnv(RawMeasurementVectorWrapper(make_envs(), observation=observation), info_keys=("x_hat",))
    venv.seed(3)
    obs = venv.reset()
    ref_obs, _ = reference.reset(seed=3)
    space = venv.observation_space
    assert isinstance(obs, dict) == (observation == "dict")
    assert space.contains({k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0])
    rng = np.random.default_rng(0)
    n_done = 0
    for _ in range(70):
        actions = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        r_obs, r_rewards, term, trunc, r_info = reference.step(actions)
        assert rewards.dtype == np.float32 and dones.dtype == bool and len(infos) == 4
        np.testing.assert_array_equal(dones, term | trunc)
        np.testing.assert_allclose(rewards, r_rewards.astype(np.float32))
        flat = (lambda o: np.concatenate([o[k] for k in sorted(o)], axis=-1)) if observation == "dict" else (lambda o: o)
        np.testing.assert_array_equal(flat(obs), flat(r_obs))
        for i in range(4):
            np.testing.assert_array_equal(infos[i]["x_hat"], r_info["x_hat"][i])
            if dones[i]:
                n_done += 1
                terminal = infos[i]["terminal_observation"]
                assert space.contains(terminal)
                np.testing.assert_array_equal(flat(terminal), flat(r_info["final_obs"][i]))
                assert infos[i]["TimeLimit.truncated"] == bool(trunc[i] and not term[i])
                assert r_info["time"][i] == 0.0  # the returned observation is the new episode's first
            else:
                assert "terminal_observation" not in infos[i]
    assert n_done >= 8  # two truncations per row


def test_attributes_and_seeding():
    venv = SB3VecEnv(make_envs())
    assert venv.get_attr("num_envs") == [4] * 4 and venv.env_is_wrapped(gym.Wrapper) == [False] * 4
    with pytest.raises(ValueError, match=r"acts on the whole vector env"):
        venv.set_attr("foo", 1, indices=[0])
    venv.seed(7)
    first = venv.reset()
    venv.seed(7)
    np.testing.assert_array_equal(venv.reset(), first)
    with pytest.raises(RuntimeError, match=r"step_async"):
        venv.step_wait()


def test_ppo_trains_on_the_vector_cloe_wrapper():
    envs = CLOEVectorWrapper(make_envs(n=4, max_steps=40), observation="flat")
    venv = VecMonitor(SB3VecEnv(envs))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=384)
    assert model.num_timesteps >= 384
    assert len(model.ep_info_buffer) >= 8  # VecMonitor saw the episodes end (40 steps each)
    assert all(ep["l"] <= 40 for ep in model.ep_info_buffer)
