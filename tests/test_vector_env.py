"""The native vector env: same physics as the single env (to 1e-12), autoreset, bad input."""
import gymnasium as gym
import numpy as np
import pytest

import f16_env
from f16_env import F16LateralVectorEnv


def test_make_vec_builds_the_native_vector_env():
    envs = gym.make_vec("F16Lateral-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(envs, F16LateralVectorEnv)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (3, 8) and obs.dtype == np.float32 and envs.observation_space.contains(obs)
    assert info["state"].shape == (3, 4)


def test_batched_equals_looped_single_envs():
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=(3, 4)) * 0.1
    thetas = f16_env.THETA_TRUE * (1 + 0.1 * rng.normal(size=(3, 22)))
    vec = F16LateralVectorEnv(3, noise_cov=0.0, theta=thetas)
    singles = [gym.make("F16Lateral-v0", noise_cov=0.0, theta=thetas[i]) for i in range(3)]
    vec.reset(seed=0, options={"x0": x0})
    for i, env in enumerate(singles):
        env.reset(seed=0, options={"x0": x0[i]})
    for _ in range(150):
        actions = rng.uniform(-0.3, 0.3, size=(3, 2))
        obs, rewards, terminated, _, info = vec.step(actions)
        assert not terminated.any()
        for i, env in enumerate(singles):
            o, r, _, _, inf = env.step(actions[i])
            np.testing.assert_allclose(inf["state"], info["state"][i], atol=1e-12, rtol=0)
            np.testing.assert_allclose(r, rewards[i], atol=1e-12, rtol=0)
            np.testing.assert_array_equal(o, obs[i])


def test_next_step_autoreset_and_truncation():
    vec = F16LateralVectorEnv(2, max_episode_steps=3)
    vec.reset(seed=0)
    flags = [vec.step(np.zeros((2, 2)))[3].tolist() for _ in range(4)]
    assert flags == [[False, False], [False, False], [True, True], [False, False]]
    _, _, _, _, info = vec.step(np.zeros((2, 2)))
    np.testing.assert_allclose(info["time"], [0.01, 0.01])  # reset on step 4, then one step


def test_termination_reason_is_reported():
    vec = F16LateralVectorEnv(2, g_sign=f16_env.G_SIGN_LITERAL, noise_cov=0.0)
    _, info = vec.reset(seed=0, options={"x0": [0.05, 0, 0, 0]})
    from agents.lqr import LQRPolicy

    policy = LQRPolicy()
    for _ in range(2000):
        _, _, terminated, _, info = vec.step(policy(info["state"], info["reference"]))
        if terminated.any():
            break
    assert terminated.all()
    assert all("safe envelope" in r for r in info["termination_reason"])


def test_seeded_vector_runs_repeat():
    def run():
        vec = F16LateralVectorEnv(4, reference="random")
        out = [vec.reset(seed=5)[0]]
        for _ in range(50):
            out.append(vec.step(np.full((4, 2), 0.1))[0])
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


@pytest.mark.parametrize(
    "kwargs, message",
    [({"num_envs": 0}, "`num_envs`"), ({"num_envs": 2, "theta": np.zeros((3, 22))}, "`theta`"),
     ({"num_envs": 2, "max_episode_steps": 0}, "`max_episode_steps`"), ({"num_envs": 2, "noise_cov": -1}, "`noise_cov`")],
)  # fmt: skip
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        F16LateralVectorEnv(**kwargs)


def test_bad_actions():
    vec = F16LateralVectorEnv(2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"sub-environment 1"):
        vec.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        vec.step(np.zeros(2))


def test_reference_instance_is_copied_per_sub_env():
    from f16_env.references import RandomStepReference

    vec = F16LateralVectorEnv(3, reference=RandomStepReference(hold=1.0))
    vec.reset(seed=0)
    for _ in range(150):
        _, _, _, _, info = vec.step(np.zeros((3, 2)))
    roll = info["reference"][:, 1]
    assert len(set(np.round(roll, 9))) == 3  # three independent draws, not one shared object
