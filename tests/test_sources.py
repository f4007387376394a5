"""Observation sources: every registered id builds, passes the checkers, and shows what it says."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agents.sources import DEFAULT_STACK_SIZE, SOURCES, ColdStarts, EstimateOnly, env_id, estimator_of, make_source_env
from estimators import CLOEWrapper, TrueStateWrapper

SHAPES = {"stack": 8 * DEFAULT_STACK_SIZE, "cloe_theta": 30, "cloe_theta_cold": 30, "cloe_global": 30, "oracle_theta": 30}


@pytest.mark.parametrize("source", list(SOURCES))
def test_every_source_is_a_registered_env(source):
    env = gym.make(env_id(source), max_episode_steps=20)
    obs, info = env.reset(seed=0)
    assert obs.shape == (SHAPES.get(source, 8),) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        steps += 1
        assert 0.0 < reward <= 1.0 and "state" in info
        if terminated or truncated:
            break
    assert truncated and steps == 20  # the TimeLimit over the source's wrappers
    assert (estimator_of(env) is None) == (source in ("raw", "stack"))


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
@pytest.mark.parametrize("source", ["raw", "stack", "cloe", "oracle"])
def test_gymnasium_checker_passes(source):
    check_env(make_source_env(source), skip_render_check=True)


def test_what_each_source_observes():
    # raw: z; oracle: the true state; cloe: CLOE's x_hat; the reference follows in all
    for source, key in (("raw", "measurement"), ("oracle", "state"), ("cloe", "x_hat"), ("lowpass", "x_hat")):
        env = gym.make(env_id(source))
        obs, info = env.reset(seed=1)
        for _ in range(5):
            obs, _, _, _, info = env.step(np.array([0.1, -0.1], dtype=np.float32))
        np.testing.assert_allclose(obs[:4], info[key], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(obs[4:8], info["reference"], rtol=1e-6, atol=1e-6)
    # the stack holds the last 8 raw observations, oldest first
    env = gym.make(env_id("stack"))
    obs, info = env.reset(seed=1)
    zs = [info["measurement"]] * DEFAULT_STACK_SIZE
    for _ in range(10):
        obs, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        zs.append(info["measurement"])
    frames = obs.reshape(DEFAULT_STACK_SIZE, 8)
    np.testing.assert_allclose(frames[:, :4], np.array(zs[-DEFAULT_STACK_SIZE:]), rtol=1e-6, atol=1e-6)


def test_cloe_sources_differ_as_named():
    notau = estimator_of(gym.make(env_id("cloe_notau")))
    cloe = estimator_of(gym.make(env_id("cloe")))
    assert isinstance(notau, CLOEWrapper) and isinstance(cloe, CLOEWrapper)
    env = gym.make(env_id("cloe_notau"))
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_array_equal(info["applied_action"], 0.0)  # tau off: the action is applied as is
    env = gym.make(env_id("cloe"))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert np.any(info["applied_action"] != 0.0)  # the multi-sine tau is added to the action
    assert isinstance(estimator_of(gym.make(env_id("oracle"))), TrueStateWrapper)


def test_source_kwargs_reach_the_wrapper():
    env = gym.make(env_id("stack"), source_kwargs={"stack_size": 3})
    assert env.observation_space.shape == (24,)
    env = gym.make(env_id("cloe"), source_kwargs={"law": "rls"})
    assert estimator_of(env).law == "rls"
    env = gym.make(env_id("raw"), noise_cov=0.5)
    np.testing.assert_allclose(env.unwrapped.noise_cov, 0.5 * np.eye(4))


def test_bad_source_arguments():
    with pytest.raises(ValueError, match="`source` must be one of"):
        env_id("kalman")
    with pytest.raises(ValueError, match="`stack_size` must be a positive integer"):
        make_source_env("stack", source_kwargs={"stack_size": 0})
    with pytest.raises(ValueError, match="flat Box observation"):
        EstimateOnly(CLOEWrapper(gym.make("F16Lateral-v0")))  # a Dict observation


def _episode_theta(env, steps=30, **reset_kwargs):
    """theta_hat at the first step of an episode after ``steps`` steps of it."""
    _, info = env.reset(**reset_kwargs)
    first = np.array(info["theta_hat"])
    for _ in range(steps):
        _, _, _, _, info = env.step(np.array([0.2, -0.1], dtype=np.float32))
    return first, np.array(info["theta_hat"])


def test_cold_starts_restart_some_automatic_resets_only():
    env = ColdStarts(CLOEWrapper(gym.make("F16Lateral-v0"), case="E", observation="flat"), probability=0.5)
    first, learned = _episode_theta(env, seed=3)
    assert np.all(first == 0.0) and np.any(learned != 0.0)
    starts = []
    for _ in range(12):  # automatic resets: theta_hat carried over, or back to 0 on a cold start
        before = env.cold_starts
        first, learned = _episode_theta(env)
        cold = env.cold_starts > before
        assert np.all(first == 0.0) == cold
        starts.append(cold)
    assert 0 < sum(starts) < len(starts)
    # a seeded reset replays the same cold starts; one with options (an evaluation) is never touched
    again = ColdStarts(CLOEWrapper(gym.make("F16Lateral-v0"), case="E", observation="flat"), probability=0.5)
    _episode_theta(again, seed=3)
    replay = []
    for _ in range(12):
        before = again.cold_starts
        _episode_theta(again, steps=1)
        replay.append(again.cold_starts > before)
    assert replay == starts
    never = ColdStarts(CLOEWrapper(gym.make("F16Lateral-v0"), case="E", observation="flat"), probability=1.0)
    _episode_theta(never, seed=0)
    first, _ = _episode_theta(never, options={"reset_estimator": False})
    assert np.any(first != 0.0) and never.cold_starts == 0
    with pytest.raises(ValueError, match="`probability` must be a number in \\[0, 1\\]"):
        ColdStarts(never, probability=1.5)


def test_cloe_theta_cold_source_is_cloe_theta_with_cold_starts():
    env = gym.make(env_id("cloe_theta_cold"), source_kwargs={"cold_start_probability": 0.25})
    layer = env
    while not isinstance(layer, ColdStarts):
        layer = layer.env
    assert layer.probability == 0.25
    assert isinstance(estimator_of(env), CLOEWrapper)
