"""CLOEWrapper: the Gymnasium/SB3 contract, persistence of theta_hat, excitation, save/load."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import f16_env
from agents.lqr import LQRPolicy
from estimators import CLOEWrapper
from estimators.excitation import get_excitation


def make(**kwargs):
    env_kwargs = kwargs.pop("env_kwargs", {})
    return CLOEWrapper(gym.make("F16Lateral-v0", **env_kwargs), **kwargs)


def fly(env, steps, seed=None, policy=LQRPolicy()):
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        if terminated or truncated:
            break
    return obs, info


@pytest.mark.parametrize("case", ["A", "B", "C", "D", "E"])
@pytest.mark.parametrize("observation", ["dict", "flat"])
def test_checker_and_contract(case, observation):
    env = make(case=case, observation=observation)
    with pytest.warns(UserWarning, match="different from the unwrapped"):
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    for key in ("x_hat", "theta_hat", "theta_std", "error", "pe_level", "tau", "state", "reference", "applied_action"):
        assert key in info, key
    obs, info = fly(env, 50)
    assert env.observation_space.contains(obs)
    p = env.n_params
    assert info["theta_hat"].shape == (p,) and np.all(np.isfinite(info["theta_hat"]))
    assert p == {"A": 22, "B": 26, "C": 26, "D": 48, "E": 22}[case]


def test_case_e_adds_tau_to_the_action():
    env = make(case="E")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    previous_tau = env.excitation(0.0)
    np.testing.assert_allclose(info["applied_action"], np.clip(previous_tau, -env._limits, env._limits), atol=1e-12)
    assert np.abs(info["applied_action"]).max() > 0.1  # the excitation is really there


@pytest.mark.parametrize(
    "action",
    [np.array([np.nan, 0.0]), np.array([0.0, np.inf]), np.array([-np.inf, 0.0], dtype=np.float32), [np.nan, 0.0],
     np.zeros(3), np.zeros((1, 2)), np.zeros((2, 2)), np.float64(0.5), np.array(["a", "b"], dtype=object)],
)
def test_a_bad_action_raises_and_loses_nothing(action):
    env = make(case="E")
    env.reset(seed=0)
    before = env.theta_hat.copy(), env.x_hat.copy()
    with pytest.raises(ValueError, match="`action`"):
        env.step(action)
    np.testing.assert_array_equal(env.theta_hat, before[0])
    np.testing.assert_array_equal(env.x_hat, before[1])
    _, _, terminated, _, info = env.step(np.zeros(2))  # the episode goes on
    assert not terminated and np.all(np.isfinite(info["x_hat"]))


def test_tau_follows_the_excitation_across_the_table_chunks():
    # the compiled step reads tau from a table of 1000 steps; past its end the wrapper refills it
    env = make(case="E")
    obs, _ = env.reset(seed=1)
    chunk, policy = env._tau_table.chunk, LQRPolicy()
    limits = env.unwrapped.action_limits
    previous = env.excitation(0.0)
    for _ in range(chunk + 2):
        action = policy.predict(obs)[0]
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)
        np.testing.assert_allclose(info["tau"], env.excitation(info["time"]), atol=1e-12)
        np.testing.assert_allclose(info["applied_action"], np.clip(action + previous / limits, -1, 1) * limits, atol=1e-9)
        previous = info["tau"]
    assert env._tau_table._start == chunk  # the second chunk was tabulated


def test_theta_hat_persists_across_reset_unless_asked():
    env = make(case="E")
    _, info = fly(env, 200, seed=0)
    learned = info["theta_hat"].copy()
    assert np.linalg.norm(learned) > 0
    _, info = env.reset()
    np.testing.assert_array_equal(info["theta_hat"], learned)
    _, info = env.reset(options={"reset_estimator": True})
    np.testing.assert_array_equal(info["theta_hat"], 0.0)


@pytest.mark.parametrize("spread, expected", [(0.0, "continue"), (0.3, "reopen")])
def test_episode_start_auto_follows_whether_the_aircraft_varies(spread, expected):
    assert make(env_kwargs={"theta_spread": spread}).episode_start == expected
    assert make(env_kwargs={"theta_spread": spread}, episode_start="restart").episode_start == "restart"
    with pytest.raises(ValueError, match="`episode_start`"):
        make(episode_start="keep")


def test_episode_start_modes_carry_what_they_name():
    """continue: estimate and covariance; reopen: the estimate, the initial covariance; restart: neither."""
    carried = {}
    for mode in ("continue", "reopen", "restart"):
        env = make(case="E", episode_start=mode)
        _, info = fly(env, 300, seed=0)
        learned, learned_std = info["theta_hat"].copy(), info["theta_std"].copy()
        _, info = env.reset()  # unseeded: the mode decides
        carried[mode] = (learned, learned_std, info["theta_hat"].copy(), info["theta_std"].copy())
    initial_std = make(case="E").reset(seed=0)[1]["theta_std"]
    learned, learned_std, theta, std = carried["continue"]
    np.testing.assert_array_equal(theta, learned)
    np.testing.assert_allclose(std, learned_std)
    assert np.all(std <= initial_std + 1e-9) and np.sum(std < 0.5 * initial_std) >= 5  # narrowed over 3 s of flight
    learned, _, theta, std = carried["reopen"]
    np.testing.assert_array_equal(theta, learned)
    np.testing.assert_allclose(std, initial_std)
    _, _, theta, std = carried["restart"]
    np.testing.assert_array_equal(theta, 0.0)
    np.testing.assert_allclose(std, initial_std)
    for mode in ("continue", "reopen"):  # a seeded reset starts the experiment over in every mode
        env = make(case="E", episode_start=mode)
        fly(env, 100, seed=0)
        np.testing.assert_array_equal(env.reset(seed=1)[1]["theta_hat"], 0.0)


def test_a_loaded_state_is_reopened_where_the_aircraft_varies(tmp_path):
    varied = {"theta_spread": 0.3}
    env = make(case="E", env_kwargs=varied)
    _, info = fly(env, 300, seed=0)
    env.save(tmp_path / "cloe.npz")
    initial_std = make(case="E").reset(seed=0)[1]["theta_std"]
    _, warm = make(case="E", env_kwargs=varied).reset(seed=5, options={"estimator_state": tmp_path / "cloe.npz"})
    np.testing.assert_array_equal(warm["theta_hat"], info["theta_hat"])
    np.testing.assert_allclose(warm["theta_std"], initial_std)
    _, kept = make(case="E", env_kwargs=varied, episode_start="continue").reset(seed=5, options={"estimator_state": tmp_path / "cloe.npz"})
    np.testing.assert_allclose(kept["theta_std"], info["theta_std"])


def test_training_false_freezes_theta_hat():
    env = make(case="E")
    _, info = fly(env, 100, seed=0)
    env.training = False
    frozen = info["theta_hat"].copy()
    _, info = fly(env, 100)
    np.testing.assert_array_equal(info["theta_hat"], frozen)
    assert np.all(np.isfinite(info["x_hat"]))


def test_save_and_load_round_trip(tmp_path):
    env = make(case="E")
    _, info = fly(env, 300, seed=0)
    env.save(tmp_path / "cloe.npz")
    other = make(case="E")
    other.load(tmp_path / "cloe.npz")
    other.env.reset(seed=3)
    _, info2 = other.reset()  # a seeded reset would start over
    np.testing.assert_array_equal(info2["theta_hat"], info["theta_hat"])
    np.testing.assert_allclose(info2["theta_std"], info["theta_std"])
    # a warm start in one call: the seeded reset, then the saved state, in the first observation
    obs, info3 = make(case="E", observation="flat").reset(seed=3, options={"estimator_state": tmp_path / "cloe.npz"})
    np.testing.assert_array_equal(info3["theta_hat"], info["theta_hat"])
    np.testing.assert_allclose(obs[8:], info["theta_hat"], rtol=1e-6)
    with pytest.raises(ValueError, match="holds case 'E'"):
        make(case="A").load(tmp_path / "cloe.npz")


def test_seeded_runs_repeat_exactly():
    a = fly(make(case="E"), 300, seed=4)[1]
    b = fly(make(case="E"), 300, seed=4)[1]
    np.testing.assert_array_equal(a["x_hat"], b["x_hat"])
    np.testing.assert_array_equal(a["theta_hat"], b["theta_hat"])


def test_denoises_on_a_short_flight():
    env = make(case="E")
    obs, info = env.reset(seed=0)
    err_hat, err_z = [], []
    for k in range(3000):
        obs, _, terminated, _, info = env.step(LQRPolicy().predict(obs)[0])
        assert not terminated
        if k >= 1500:
            err_hat.append(info["x_hat"] - info["state"])
            err_z.append(info["measurement"] - info["state"])
    attenuation = np.sqrt(np.mean(np.square(err_hat)) / np.mean(np.square(err_z)))
    assert attenuation < 0.5


def test_excitation_options():
    assert make(case="E", excitation="none").excitation(1.0).tolist() == [0.0, 0.0]
    env = make(case="A", excitation="prbs", excitation_kwargs={"amplitude": 0.01})
    assert env.excitation.dim == 4
    with pytest.raises(ValueError, match="`excitation` must have dim 2"):
        make(case="E", excitation=get_excitation("multisine", dim=4))
    with pytest.raises(ValueError, match="`name` must be one of"):
        make(case="E", excitation="chirp")


@pytest.mark.parametrize("kwargs, message", [({"case": "F"}, "`case` must be one of"), ({"law": "magic"}, "`law` must be one of"),
                                             ({"p0": -1.0}, "`p0`"), ({"observation": "tuple"}, "`observation`")])
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make(**kwargs)


def test_works_in_gym_make_and_sb3_make_vec_env():
    env = CLOEWrapper(gym.make("F16Lateral-v0"), case="E", observation="flat")
    assert env.observation_space.shape == (30,)
    # The wrapper is recorded in the spec's additional_wrappers: gym.make rebuilds the stack.
    assert env.spec.additional_wrappers[-1].kwargs["case"] == "E"
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, CLOEWrapper) and rebuilt.observation_space == env.observation_space
    sb3 = pytest.importorskip("stable_baselines3.common.env_util")
    venv = sb3.make_vec_env("F16Lateral-v0", n_envs=2, wrapper_class=CLOEWrapper, wrapper_kwargs={"case": "E", "observation": "flat"})
    obs = venv.reset()
    assert obs.shape == (2, 30)
    assert f16_env.THETA_TRUE.shape == (22,)


def test_refine_at_episode_end_replaces_theta_hat():
    env = CLOEWrapper(gym.make("F16Lateral-v0", max_episode_steps=1500), case="E", refine="episode_end")
    obs, info = env.reset(seed=0)
    recursive = None
    for _ in range(1500):
        recursive = info["theta_hat"]
        obs, _, terminated, truncated, info = env.step(LQRPolicy().predict(obs)[0])
        if terminated or truncated:
            break
    assert truncated and np.isfinite(info["refine_cost"])
    np.testing.assert_allclose(obs["theta_hat"], info["theta_hat"], rtol=1e-6)
    assert np.all(np.isfinite(info["theta_hat"])) and np.all(np.isfinite(info["theta_std"]))
    # The fit was accepted (its quality is tested in tests/test_cloe.py): theta_hat moved, and the
    # next episode starts from it.
    assert not np.allclose(info["theta_hat"], recursive)
    _, info2 = env.reset()
    np.testing.assert_array_equal(info2["theta_hat"], info["theta_hat"])


def test_refine_needs_recording():
    with pytest.raises(ValueError, match="`refine` must be one of"):
        make(case="E", refine="always")
    with pytest.raises(ValueError, match="refine=\"episode_end\""):
        make(case="E").refine()


def test_refine_needs_a_least_squares_law():
    with pytest.raises(ValueError, match="needs a least-squares law"):
        make(case="E", law="gradient", refine="episode_end")


def test_naming_the_default_excitation_gives_the_default():
    a, b = make(case="E"), make(case="E", excitation="multisine")
    t = np.arange(0, 10, 0.001)  # one period of the default multi-sine
    np.testing.assert_array_equal(a.excitation(t), b.excitation(t))
    assert np.abs(a.excitation(t)).max() == pytest.approx(3.0, rel=0.01)


def test_cloe_ekf_rejects_refine():
    from estimators import CLOEEKFWrapper

    with pytest.raises(ValueError, match="`refine` is not supported"):
        CLOEEKFWrapper(gym.make("F16Lateral-v0"), refine="episode_end")


def test_noise_free_env_gets_a_floor_with_a_warning():
    """R = 0 cannot weight the least-squares laws: the wrapper says what it assumes instead."""
    with pytest.warns(UserWarning, match=r"noise_cov is singular.*CLOE estimator assumes R = noise_cov \+ 1e-06 I"):
        env = CLOEWrapper(gym.make("F16Lateral-v0", noise_cov=0.0), case="E")
    np.testing.assert_allclose(env.estimator.noise_cov, 1e-6 * np.eye(4))
    _, info = env.reset(seed=0)
    for _ in range(50):
        _, _, terminated, _, info = env.step(np.zeros(2))
    assert not terminated and np.all(np.isfinite(info["x_hat"]))


def test_training_false_also_skips_the_episode_end_refinement():
    env = CLOEWrapper(gym.make("F16Lateral-v0", max_episode_steps=200), case="E", refine="episode_end")
    env.reset(seed=0)
    env.training = False
    theta0 = env.theta_hat.copy()
    truncated, info = False, {}
    while not truncated:
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        assert not terminated
    assert "refine_cost" not in info
    np.testing.assert_array_equal(env.theta_hat, theta0)


def test_a_wrongly_sized_measurement_in_info_raises():
    # the compiled step views info's arrays without a size check of its own: it must raise
    class Truncate(gym.Wrapper):
        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            info["measurement"] = np.zeros(5)
            return obs, reward, terminated, truncated, info

    env = CLOEWrapper(Truncate(gym.make("F16Lateral-v0")), case="E")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="info\\['measurement'\\]"):
        env.step(np.zeros(2, dtype=np.float32))


@pytest.mark.parametrize("case", ["E", "B"])
def test_wrapper_pickles_mid_episode_and_continues_bit_identically(case):
    import copy
    import pickle

    env = make(case=case, observation="flat")
    obs, info = env.reset(seed=3)
    policy = LQRPolicy()
    for _ in range(40):
        obs, _, _, _, info = env.step(policy(info["x_hat"], info["reference"]))
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    runs = [env, *clones]
    infos = [info] * 3
    for _ in range(40):
        steps = [e.step(policy(i["x_hat"], i["reference"])) for e, i in zip(runs, infos)]
        infos = [s[4] for s in steps]
        for s in steps[1:]:
            np.testing.assert_array_equal(s[0], steps[0][0])
            for key in ("x_hat", "theta_hat", "theta_std", "measurement", "tau"):
                np.testing.assert_array_equal(s[4][key], steps[0][4][key])
    assert not np.array_equal(infos[0]["theta_hat"], env.estimator.theta0)  # it learned meanwhile
