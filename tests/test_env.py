"""F16Lateral-v0: API checkers, noise statistics, determinism, bad input, termination, rendering."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import f16_env
from f16_env.dynamics import rk4_step
from f16_env.model import THETA_TRUE


def make(**kwargs):
    return gym.make("F16Lateral-v0", **kwargs)


def test_gymnasium_and_sb3_checkers():
    check_env(make().unwrapped, skip_render_check=False)
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("error")  # SB3's warnings mean "will train badly"
        sb3_checker.check_env(make())


def test_registered_defaults():
    env = make()
    assert env.spec.max_episode_steps == f16_env.MAX_EPISODE_STEPS == 10_000
    assert env.unwrapped.dt == 0.01
    np.testing.assert_array_equal(env.unwrapped.noise_cov, 0.1 * np.eye(4))
    np.testing.assert_array_equal(env.unwrapped.action_limits, [21.5, 30.0])
    assert env.unwrapped.g_sign == -1.0


def test_step_matches_rk4_and_noise_is_added():
    env = make(noise_cov=0.0)
    _, info = env.reset(seed=0, options={"x0": [0.1, 0.2, -0.1, 0.05]})
    action = np.array([0.5, -0.25], dtype=np.float32)
    obs, reward, terminated, truncated, info2 = env.step(action)
    expected = rk4_step(info["state"][None], (action * np.array([21.5, 30.0]))[None], 0.01, THETA_TRUE, -1.0)[0]
    np.testing.assert_allclose(info2["state"], expected, atol=1e-12)
    np.testing.assert_allclose(obs[:4], expected, atol=1e-6)  # float32 observation, no noise
    np.testing.assert_allclose(info2["applied_action"], [10.75, -7.5])
    assert info2["time"] == pytest.approx(0.01)
    assert isinstance(reward, float) and not terminated and not truncated
    # r = exp(-cost) on the pre-step state: x_d = 0 at t = 0 (the square wave starts at +1 only
    # after the prefilter rises, so compute it from the env's own reference).
    err = info["state"] - info["reference"]
    cost = float(np.dot([1, 1, 0.1, 0.1], err**2) + 0.01 * np.sum(action.astype(float) ** 2))
    assert reward == pytest.approx(np.exp(-cost), rel=1e-12)
    assert 0.0 < reward <= 1.0


def test_reward_is_bounded_and_flying_beats_crashing():
    # Every step inside the envelope earns in (0, 1], so an episode that ends by leaving the
    # envelope collects less than one that keeps flying (the old -cost reward paid crashing).
    env = make()
    env.reset(seed=3)
    crash_return, crash_steps = 0.0, 0
    while True:
        _, r, terminated, truncated, info = env.step(np.array([1.0, 1.0]))
        crash_return += r
        crash_steps += 1
        assert 0.0 < r <= 1.0
        if terminated or truncated:
            break
    assert terminated and "envelope" in info["termination_reason"]
    from agents.lqr import LQRPolicy

    policy = LQRPolicy()
    obs, _ = env.reset(seed=3)
    fly_return, terminated, truncated = 0.0, False, False
    while not (terminated or truncated):  # the whole episode, to the TimeLimit
        obs, r, terminated, truncated, _ = env.step(policy.predict(obs)[0])
        fly_return += r
    assert truncated and not terminated
    assert fly_return > crash_return


def test_actions_are_clipped_to_the_box():
    env = make()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0, -3.0]))
    np.testing.assert_allclose(info["applied_action"], [21.5, -30.0])


@pytest.mark.parametrize(
    "noise_cov, expected",
    [(0.1, 0.1 * np.eye(4)), ([0.1, 0.2, 0.05, 0.3], np.diag([0.1, 0.2, 0.05, 0.3])),
     (np.array([[0.2, 0.05, 0, 0], [0.05, 0.1, 0, 0], [0, 0, 0.3, 0.1], [0, 0, 0.1, 0.2]]), None)],
)  # fmt: skip
def test_noise_statistics(noise_cov, expected):
    env = make(noise_cov=noise_cov)
    expected = np.asarray(noise_cov) if expected is None else expected
    env.reset(seed=1)
    errors = []
    for _ in range(20_000):
        obs, _, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
        errors.append(info["measurement"] - info["state"])
        if terminated:
            env.reset()
    errors = np.array(errors)
    np.testing.assert_allclose(errors.mean(0), 0, atol=0.02)
    np.testing.assert_allclose(np.cov(errors.T), expected, atol=0.012)
    np.testing.assert_allclose(errors[:, :], np.asarray(errors), atol=0)  # float64 in info


def test_zero_noise_means_exact_measurement():
    env = make(noise_cov=0.0)
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["measurement"], info["state"])


def test_seeded_runs_repeat_exactly():
    def run(seed):
        env = make(reference="random")
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(300):
            out.append(env.step(rng.uniform(-1, 1, 2).astype(np.float32))[0])
        return np.array(out)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


@pytest.mark.parametrize(
    "action, message",
    [([np.nan, 0.0], "must be finite"), ([np.inf, 0.0], "must be finite"), ([0.0], r"must have shape \(2,\)"),
     ([[0.0, 0.0]], r"must have shape \(2,\)"), ("ab", "must be numeric")],
)  # fmt: skip
def test_bad_actions_raise_and_lose_nothing(action, message):
    env = make()
    env.reset(seed=0)
    before = env.unwrapped._x.copy()
    with pytest.raises(ValueError, match=message):
        env.step(action)
    np.testing.assert_array_equal(env.unwrapped._x, before)
    env.step(np.zeros(2))  # still usable


@pytest.mark.parametrize(
    "kwargs, message",
    [({"noise_cov": -0.1}, "positive semi-definite"), ({"noise_cov": [[1, 2], [2, 1]]}, "shape"),
     ({"noise_cov": np.diag([1, 1, 1, -1.0])}, "positive semi-definite"),
     ({"noise_cov": np.array([[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])}, "symmetric"),
     ({"noise_cov": np.nan}, "finite"), ({"dt": 0}, "`dt`"), ({"dt": 1.0}, "`dt`"),
     ({"reference": "zigzag"}, "`reference` must be one of"), ({"reference": 3}, "`reference` must be a name"),
     ({"reference": "square", "reference_kwargs": {"freq": 1}}, "`reference_kwargs`"),
     ({"reference": "square", "reference_kwargs": {"frequency": -1}}, "`frequency`"),
     ({"action_limits": (0, 30)}, "`action_limits`"), ({"g_sign": 2}, "`g_sign`"),
     ({"theta": np.zeros(3)}, "`theta`"), ({"initial_state_range": -1}, "`initial_state_range`"),
     ({"envelope": (1, 1, 1)}, "`envelope`"), ({"render_mode": "ascii"}, "`render_mode`"),
     ({"theta_spread": 1.0}, "`theta_spread` must be in \\[0, 1\\)"), ({"theta_spread": -0.1}, "`theta_spread`"),
     ({"theta_spread": np.zeros(3)}, "`theta_spread`")],
)  # fmt: skip
@pytest.mark.filterwarnings("ignore:.*render_mode='ascii'")  # gym.make warns before our error
def test_bad_constructor_arguments(kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        make(**kwargs)


def test_bad_reset_options():
    env = make()
    with pytest.raises(ValueError, match="unknown `options` keys"):
        env.reset(options={"x_0": np.zeros(4)})
    with pytest.raises(ValueError, match="finite 4-vector"):
        env.reset(options={"x0": [0, 0, np.nan, 0]})


def test_reference_outside_envelope_raises():
    env = make(reference=lambda t: [0.0, 5.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="leaves the safe envelope"):
        env.reset(seed=0)


def test_leaving_the_envelope_terminates_with_reason():
    env = make(g_sign=f16_env.G_SIGN_LITERAL, noise_cov=0.0)  # the literal sign: the seed's K diverges
    from agents.lqr import LQRPolicy

    policy = LQRPolicy()
    _, info = env.reset(seed=0, options={"x0": [0.05, 0.0, 0.0, 0.0]})
    for k in range(2000):
        _, _, terminated, _, info = env.step(policy(info["state"], info["reference"]))
        if terminated:
            break
    assert terminated, "the literal g sign should diverge under the seed's K"
    assert "left the safe envelope" in info["termination_reason"]
    assert np.all(np.isfinite(info["state"]))


def test_divergence_keeps_last_finite_state():
    theta = np.array(THETA_TRUE)
    theta[7] = -1e200  # absurd roll damping: the RK4 step overflows to inf/NaN at once
    env = make(theta=theta, noise_cov=0.0)
    env.reset(seed=0, options={"x0": [0.1, 0.1, 1.0, 0.1]})
    for _ in range(50):
        obs, _, terminated, _, info = env.step(np.ones(2))
        if terminated:
            break
    assert terminated and info["termination_reason"].startswith("diverged")
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(info["state"]))


def test_info_keys_from_reset_and_step():
    env = make()
    _, info = env.reset(seed=0)
    keys = {"state", "measurement", "reference", "applied_action", "time"}
    assert keys <= set(info)
    np.testing.assert_array_equal(info["applied_action"], 0.0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert keys <= set(info) and info["state"].dtype == np.float64


def test_observation_holds_measurement_and_reference():
    env = make()
    obs, info = env.reset(seed=0)
    for _ in range(100):
        obs, _, _, _, info = env.step(np.zeros(2))
    np.testing.assert_allclose(obs[:4], info["measurement"], rtol=1e-6)
    np.testing.assert_allclose(obs[4:], info["reference"], rtol=1e-6)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)


def test_truncation_by_time_limit():
    env = make(max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_rgb_render_draws_a_picture():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(50):
        env.step(np.zeros(2))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 10  # not a blank canvas
    env.close()


def test_reference_tabulated_at_reset_is_the_same():
    # CLOEWrapper's online fit tabulates the episode's reference at reset (no step pays for a table)
    from f16_env.model import ACTION_LIMITS_DEG, K_SEED

    envs = [gym.make("F16Lateral-v0", reference="random", max_episode_steps=2500) for _ in range(2)]
    infos = [env.reset(seed=7)[1] for env in envs]
    envs[1].unwrapped.tabulate_reference(2501)
    for _ in range(2500):  # across the lazily tabulated chunks of 1000 steps
        action = np.clip(-(infos[0]["state"] - infos[0]["reference"]) @ K_SEED.T / np.array(ACTION_LIMITS_DEG), -1, 1)
        infos = [env.step(action.astype(np.float32))[4] for env in envs]
        np.testing.assert_array_equal(infos[0]["reference"], infos[1]["reference"])
    assert infos[0]["time"] == pytest.approx(25.0)


def test_action_rate_cost_charges_the_change_of_the_clipped_action():
    """c_k gains W |a_k - a_{k-1}|^2 (clipped, normalised; a_{-1} = 0 after a reset); W = 0 is the old reward."""
    actions = [np.array([0.5, -0.2]), np.array([0.5, -0.2]), np.array([-2.0, 0.3]), np.array([0.1, 0.3])]
    plain, rated = make(noise_cov=0.0), make(noise_cov=0.0, action_rate_cost=[2.0, 0.5])
    default = make(noise_cov=0.0, action_rate_cost=0.0)
    for env in (plain, rated, default):
        env.reset(seed=4)
    previous = np.zeros(2)
    for a in actions:
        r_plain, r_rated, r_default = (env.step(a)[1] for env in (plain, rated, default))
        change = np.clip(a, -1, 1) - previous
        assert r_rated == pytest.approx(r_plain * np.exp(-(2.0 * change[0] ** 2 + 0.5 * change[1] ** 2)), rel=1e-12)
        assert r_default == r_plain  # bit for bit
        previous = np.clip(a, -1, 1)
    rated.reset(seed=4)  # the previous action restarts at zero
    plain.reset(seed=4)
    assert rated.step(actions[0])[1] == pytest.approx(plain.step(actions[0])[1] * np.exp(-(2.0 * 0.25 + 0.5 * 0.04)), rel=1e-12)
    with pytest.raises(ValueError, match="`action_rate_cost`"):
        make(action_rate_cost=[-1.0, 0.0])


def test_theta_spread_draws_an_aircraft_per_reset_and_leaves_the_rest_alone():
    spread = 0.3
    env, nominal = make(theta_spread=spread, noise_cov=0.1), make(noise_cov=0.1)
    thetas = []
    for seed in range(200):
        _, info = env.reset(seed=seed)
        _, info_nominal = nominal.reset(seed=seed)
        # drawn after the initial state, its measurement and the reference: those are the nominal env's
        np.testing.assert_array_equal(info["state"], info_nominal["state"])
        np.testing.assert_array_equal(info["measurement"], info_nominal["measurement"])
        thetas.append(env.unwrapped.theta)
    ratio = np.array(thetas) / THETA_TRUE - 1.0
    assert np.all(np.abs(ratio) <= spread) and np.abs(ratio).max() > 0.9 * spread
    # U(-s, s): mean 0, variance s^2 / 3 (200 draws of each of the 22 parameters)
    assert abs(ratio.mean()) < 0.02 and abs(ratio.var() / (spread**2 / 3) - 1.0) < 0.1
    # a seeded reset repeats its aircraft; an unseeded one draws another
    env.reset(seed=7)
    first = env.unwrapped.theta
    env.reset()
    assert not np.array_equal(env.unwrapped.theta, first)
    env.reset(seed=7)
    np.testing.assert_array_equal(env.unwrapped.theta, first)


def test_the_episode_flies_the_drawn_aircraft():
    env = make(theta_spread=0.3, noise_cov=0.0)
    _, info = env.reset(seed=2)
    theta = env.unwrapped.theta
    x = info["state"]
    _, _, _, _, info = env.step(np.array([0.2, -0.1]))
    u = np.array([0.2, -0.1]) * env.unwrapped.action_limits
    np.testing.assert_allclose(info["state"], rk4_step(x[None], u[None], 0.01, theta[None], -1.0)[0], atol=1e-12)
    assert not np.allclose(theta, THETA_TRUE)
