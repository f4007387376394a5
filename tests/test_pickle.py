"""The env layer pickles and restores: a restored env continues bit-identically.

Checkpoints, Ray tasks and ``copy.deepcopy`` all go through pickle. A restored env must carry the
generator's state, the reference tables and the episode clock, so that its next steps (and its
next resets) give exactly the original's observations, rewards, flags and infos.
"""
import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import f16_env  # noqa: F401  (registers the env)
from f16_env import F16LateralVectorEnv

RESTORERS = {"pickle": lambda env: pickle.loads(pickle.dumps(env)), "deepcopy": copy.deepcopy}


def assert_same(a, b, where=""):
    """Exact equality of nested step results (tuples, dicts, arrays, scalars, object arrays)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{k}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert a.shape == b.shape, where
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{k}]")
    else:
        np.testing.assert_array_equal(a, b, err_msg=where)


def run_single(env, rng, steps):
    out = []
    for _ in range(steps):
        result = env.step(rng.uniform(-1, 1, 2))
        out.append(result)
        if result[2] or result[3]:
            out.append(env.reset())  # a reset draws from the restored generator too
    return out


@pytest.mark.parametrize("how", RESTORERS)
@pytest.mark.parametrize("reference", ["square", "random"])
def test_single_env_restored_mid_episode_continues_bit_identically(how, reference):
    env = gym.make("F16Lateral-v0", reference=reference, max_episode_steps=250)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    run_single(env, rng, 120)  # mid-episode, reference tables filled
    clone = RESTORERS[how](env)
    assert isinstance(clone, gym.wrappers.TimeLimit) and clone is not env
    assert clone.unwrapped is not env.unwrapped
    state = rng.bit_generator.state
    expected = run_single(env, rng, 400)  # past the TimeLimit: truncation and reset included
    rng.bit_generator.state = state
    assert_same(run_single(clone, rng, 400), expected)


@pytest.mark.parametrize("how", RESTORERS)
def test_rendering_env_restores_and_draws_the_same_frame(how):
    env = gym.make("F16Lateral-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.2, -0.1]))
    clone = RESTORERS[how](env)  # the figure is rebuilt, the recorded history kept
    np.testing.assert_array_equal(clone.render(), env.render())


def run_vector(envs, rng, steps):
    return [envs.step(rng.uniform(-1, 1, (envs.num_envs, 2))) for _ in range(steps)]


@pytest.mark.parametrize("how", RESTORERS)
@pytest.mark.parametrize("autoreset_mode", ["NextStep", "SameStep"])
def test_vector_env_restored_mid_episode_continues_bit_identically(how, autoreset_mode):
    envs = gym.make_vec(
        "F16Lateral-v0", num_envs=5, vectorization_mode="vector_entry_point", reference="random",
        max_episode_steps=90, autoreset_mode=autoreset_mode,
    )  # fmt: skip
    envs.reset(seed=4)
    rng = np.random.default_rng(1)
    run_vector(envs, rng, 50)
    clone = RESTORERS[how](envs)
    assert isinstance(clone, F16LateralVectorEnv) and clone.metadata["autoreset_mode"].value == autoreset_mode
    state = rng.bit_generator.state
    expected = run_vector(envs, rng, 200)  # autoresets included (every row ends at least twice)
    assert any(result[3].any() for result in expected)
    rng.bit_generator.state = state
    assert_same(run_vector(clone, rng, 200), expected)


def _wrappers():
    from estimators import CLOEEKFWrapper, CLOEWrapper, EKFWrapper, LowPassWrapper, RawMeasurementWrapper, TrueStateWrapper

    return {
        "CLOEWrapper(E)": lambda env: CLOEWrapper(env, case="E"),
        "CLOEEKFWrapper(E)": lambda env: CLOEEKFWrapper(env, case="E"),
        "EKFWrapper(true)": lambda env: EKFWrapper(env, model="true"),
        "EKFWrapper(joint)": lambda env: EKFWrapper(env, model="joint"),
        "LowPassWrapper": lambda env: LowPassWrapper(env),
        "RawMeasurementWrapper": lambda env: RawMeasurementWrapper(env),
        "TrueStateWrapper": lambda env: TrueStateWrapper(env),
        "RawMeasurementWrapper(flat)": lambda env: RawMeasurementWrapper(env, observation="flat"),
    }


@pytest.mark.parametrize("how", RESTORERS)
@pytest.mark.parametrize("name", list(_wrappers()))
def test_wrappers_restored_mid_episode_continue_bit_identically(name, how):
    env = _wrappers()[name](gym.make("F16Lateral-v0", max_episode_steps=150))
    env.reset(seed=0)
    rng = np.random.default_rng(2)
    run_single(env, rng, 60)
    clone = RESTORERS[how](env)
    state = rng.bit_generator.state
    expected = run_single(env, rng, 200)
    rng.bit_generator.state = state
    assert_same(run_single(clone, rng, 200), expected)
