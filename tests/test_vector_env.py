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


def test_action_rate_cost_per_row_restarts_at_an_autoreset():
    # Each row charges the change from its own previous clipped action, which an autoreset zeroes
    # (as a single env's reset does); the dynamics do not depend on the weight.
    kwargs = dict(noise_cov=0.0, max_episode_steps=3)
    rated, plain = F16LateralVectorEnv(2, action_rate_cost=[1.5, 0.5], **kwargs), F16LateralVectorEnv(2, **kwargs)
    for env in (rated, plain):
        env.reset(seed=0)
    rng = np.random.default_rng(5)
    previous = np.zeros((2, 2))
    for k in range(7):  # steps 1-3, the reset step 4, steps 5-7
        actions = rng.uniform(-1.5, 1.5, size=(2, 2))
        r_rated, r_plain = rated.step(actions)[1], plain.step(actions)[1]
        if k == 3:  # NEXT_STEP's reset step: no transition, reward 0; the previous action is zero again
            np.testing.assert_array_equal(r_rated, 0.0)
            previous[:] = 0.0
            continue
        change = np.clip(actions, -1, 1) - previous
        np.testing.assert_allclose(r_rated, r_plain * np.exp(-(change**2 @ [1.5, 0.5])), rtol=1e-12)
        previous = np.clip(actions, -1, 1)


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


def test_parallel_kernel_equals_the_serial_one():
    from f16_env import simulation
    from f16_env.config import make_config

    n = 3 * simulation.PARALLEL_MIN_ROWS + 1
    cfg = make_config(action_rate_cost=0.7)  # every term of the reward in play
    rng = np.random.default_rng(0)
    x0, actions, noise, x_ref = rng.normal(size=(n, 4)) * 0.1, rng.uniform(-1, 1, (n, 2)), rng.normal(size=(n, 4)), rng.normal(size=(n, 4)) * 0.1
    outputs = []
    for kernel in (simulation.batch_step, simulation._batch_step):
        x, z, reward, status = x0.copy(), np.zeros((n, 4)), np.zeros(n), np.zeros(n, dtype=np.int64)
        u = np.full((n, 2), 5.0)  # the previous step's deflection, deg
        args = (x, u, z, actions, cfg.action_limits, cfg.dt, cfg.theta_rows, cfg.g_sign, cfg.noise_chol, noise, x_ref,
                cfg.state_cost, cfg.action_cost, cfg.action_rate_cost, cfg.envelope, x, u, z, reward, status)  # fmt: skip
        if kernel is simulation.batch_step:
            names = ("limits", "dt", "theta", "g_sign", "chol", "std_normal", "x_ref", "q_cost", "r_cost", "rate_cost",
                     "envelope", "x_out", "u_out", "z_out", "reward_out", "status_out")  # fmt: skip
            kernel(x, u, z, actions, **dict(zip(names, args[4:])))
        else:
            kernel(*args)
        outputs.append((x, u, z, reward, status))
    for parallel, serial in zip(*outputs):
        np.testing.assert_array_equal(parallel, serial)


def test_an_info_handed_out_keeps_its_values_across_resets():
    # The info's arrays are the env's own (not copies): a reset, or rows restarting within a
    # SAME_STEP step, must write into new arrays, never into ones already handed out.
    for mode in ("NextStep", "SameStep"):
        vec = F16LateralVectorEnv(4, max_episode_steps=3, autoreset_mode=mode)
        vec.reset(seed=0)
        infos = [vec.step(np.full((4, 2), 0.3))[4] for _ in range(5)]  # two episode ends
        kept = [{k: v.copy() for k, v in info.items() if isinstance(v, np.ndarray) and v.dtype != object} for info in infos]
        final = [{k: v.copy() for k, v in info["final_info"].items()} for info in infos if "final_info" in info]
        assert (mode == "SameStep") == bool(final)
        vec.reset(seed=1)
        vec.step(np.zeros((4, 2)))
        for info, values in zip(infos, kept):
            for key, value in values.items():
                np.testing.assert_array_equal(info[key], value, err_msg=f"{mode} {key}")
        for info, values in zip([i for i in infos if "final_info" in i], final):
            for key, value in values.items():
                np.testing.assert_array_equal(info["final_info"][key], value, err_msg=f"{mode} final {key}")
            # the episode's last state, not the new episode's first
            assert not np.array_equal(info["final_info"]["state"], info["state"])


def test_info_arrays_are_fresh_every_step():
    vec = F16LateralVectorEnv(4)
    obs, info = vec.reset(seed=0)
    kept = {k: v.copy() for k, v in info.items()}
    kept_obs = obs.copy()
    _, rewards, _, _, info2 = vec.step(np.full((4, 2), 0.2))
    kept_rewards = rewards.copy()
    vec.step(np.full((4, 2), -0.2))
    for key, value in kept.items():
        np.testing.assert_array_equal(info[key], value, err_msg=key)
    np.testing.assert_array_equal(obs, kept_obs)
    np.testing.assert_array_equal(rewards, kept_rewards)
    assert not np.shares_memory(info2["state"], vec.step(np.zeros((4, 2)))[4]["state"])
    # Gymnasium's own criterion (check_env's check_returned_data_not_reused), in both modes
    from itertools import combinations

    from gymnasium.utils.env_checker import data_shares_objects

    for mode in ("NextStep", "SameStep"):
        vec = F16LateralVectorEnv(3, max_episode_steps=2, autoreset_mode=mode)
        calls = [vec.reset(seed=0)] + [vec.step(np.zeros((3, 2)))[::4] for _ in range(3)]  # (obs, info)
        assert "final_info" in calls[2][1] if mode == "SameStep" else True
        for a, b in combinations(calls, 2):
            assert not data_shares_objects(a, b), mode


@pytest.mark.parametrize("mode", [gym.vector.AutoresetMode.SAME_STEP, "SameStep", gym.vector.AutoresetMode.NEXT_STEP, "NextStep"])
def test_make_vec_passes_the_autoreset_mode(mode):
    envs = gym.make_vec("F16Lateral-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode=mode)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode(mode)
    assert F16LateralVectorEnv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP  # the class default


def test_unsupported_autoreset_mode_is_an_error():
    for mode in ("Disabled", "same_step"):
        with pytest.raises(ValueError, match=r"`autoreset_mode` must be one of \['NextStep', 'SameStep'\]"):
            F16LateralVectorEnv(2, autoreset_mode=mode)


def test_same_step_final_obs_and_info_are_what_next_step_returns():
    """Both modes agree up to the end of the first episodes (the resets then draw at other times)."""
    kwargs = dict(num_envs=3, max_episode_steps=40, reference="random")
    nxt = F16LateralVectorEnv(**kwargs)
    same = F16LateralVectorEnv(**kwargs, autoreset_mode="SameStep")
    for env in (nxt, same):
        env.reset(seed=7)
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 3, 2))
    for k in range(40):
        a = nxt.step(actions[k])
        b = same.step(actions[k])
    obs, rewards, terminated, truncated, info = a
    assert truncated.all() and not terminated.any()
    s_obs, s_rewards, s_terminated, s_truncated, s_info = b
    np.testing.assert_array_equal(s_rewards, rewards)
    np.testing.assert_array_equal(s_truncated, truncated)
    np.testing.assert_array_equal(s_terminated, terminated)
    assert s_info["_final_obs"].all() and s_info["_final_info"].all()
    for i in range(3):
        np.testing.assert_array_equal(s_info["final_obs"][i], obs[i])
    final = s_info["final_info"]
    assert set(final) == set(info)
    for key in ("state", "measurement", "reference", "applied_action", "time"):
        np.testing.assert_array_equal(final[key], info[key], err_msg=key)
        assert final["_" + key].all()
    # the returned observation and info are the new episodes' first
    np.testing.assert_array_equal(s_info["time"], np.zeros(3))
    np.testing.assert_array_equal(s_obs[:, :4], s_info["measurement"].astype(np.float32))
    assert same.observation_space.contains(s_obs)
    # no dummy step follows: the next step is the new episodes' first
    _, r, te, tr, s_info = same.step(actions[0])
    np.testing.assert_allclose(s_info["time"], 0.01)
    assert "final_obs" not in s_info and not (te | tr).any() and (r > 0).all()


def test_same_step_masks_only_the_ended_rows_and_reports_why():
    vec = F16LateralVectorEnv(2, g_sign=f16_env.G_SIGN_LITERAL, noise_cov=0.0, autoreset_mode="SameStep")
    _, info = vec.reset(seed=0, options={"x0": np.array([[0.05, 0, 0, 0], [0.0, 0, 0, 0]])})
    from agents.lqr import LQRPolicy

    policy = LQRPolicy()
    for _ in range(2000):
        actions = policy(info["state"], info["reference"])
        actions[1] = 0.0  # row 1 flies open-loop and stays inside the envelope for a while
        _, _, terminated, truncated, info = vec.step(actions)
        if terminated.any():
            break
    assert terminated.tolist() == [True, False] and not truncated.any()
    assert info["_final_obs"].tolist() == [True, False] and info["final_obs"][1] is None
    final = info["final_info"]
    assert final["_state"].tolist() == [True, False]
    assert "safe envelope" in final["termination_reason"][0] and final["_termination_reason"].tolist() == [True, False]
    assert "termination_reason" not in info  # the reset row's info is its new episode's
    assert info["time"][0] == 0.0 and info["time"][1] > 0


def test_seeded_same_step_runs_repeat():
    def run():
        vec = F16LateralVectorEnv(4, reference="random", max_episode_steps=20, autoreset_mode="SameStep")
        out = [vec.reset(seed=5)[0]]
        for _ in range(50):
            obs, _, _, _, info = vec.step(np.full((4, 2), 0.1))
            out.append(obs)
            if "final_obs" in info:
                out.append(np.stack(list(info["final_obs"])))
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


def test_kernel_chooser_takes_the_faster_kernel_and_probes_the_other():
    from f16_env.simulation import PARALLEL_MIN_ROWS, KernelChooser

    chooser = KernelChooser(probe_every=10)
    assert not chooser.choose(PARALLEL_MIN_ROWS - 1) and chooser.calls == 0
    n = PARALLEL_MIN_ROWS
    picks = []
    for _ in range(40):
        parallel = chooser.choose(n)
        picks.append(parallel)
        chooser.record(parallel, 8e-3 if parallel else 2e-4)  # threads stalled by a busy core
    assert picks[:6] == [False] * 3 + [True] * 3  # a burst of each
    assert picks[6:10] == [False] * 4 and sum(picks) == 3 + 3 * 3  # then serial, but for a burst of parallel every 10 calls
    parallel_calls = sum(picks)
    picks = []
    for _ in range(20):
        parallel = chooser.choose(n)
        picks.append(parallel)
        chooser.record(parallel, 1e-4 if parallel else 2e-4)  # the cores are free again
    assert picks[-7:] == [True] * 7  # the next burst found parallel faster and kept it
    assert chooser.picks == {False: 61 - parallel_calls - sum(picks), True: parallel_calls + sum(picks)}  # every call, the small one too


def test_vector_env_uses_the_serial_kernel_when_it_is_faster():
    vec = F16LateralVectorEnv(256)
    vec.reset(seed=0)
    vec._kernel.seconds = {False: 1e-9, True: 1.0}  # as if the threads had stalled
    vec._kernel.calls = calls = 100  # past the first bursts, between two probes
    for _ in range(5):
        vec.step(np.zeros((256, 2)))
    assert vec._kernel.calls == calls + 5 and vec._kernel.seconds[True] == 1.0  # parallel not run


def test_theta_spread_draws_each_row_its_aircraft_at_each_of_its_resets():
    vec = F16LateralVectorEnv(3, theta_spread=0.2, noise_cov=0.0, max_episode_steps=2)
    vec.reset(seed=0)
    first = vec.theta_rows.copy()
    assert np.all(np.abs(first / f16_env.THETA_TRUE - 1) <= 0.2) and len({tuple(r) for r in first}) == 3
    x = vec.reset(seed=0)[1]["state"]
    np.testing.assert_array_equal(vec.theta_rows, first)  # seeded: the same aircraft
    actions = np.full((3, 2), 0.1)
    info = vec.step(actions)[4]
    u = actions * vec.config.action_limits
    from f16_env.dynamics import rk4_step

    np.testing.assert_allclose(info["state"], rk4_step(x, u, 0.01, first, -1.0), atol=1e-12)
    vec.step(actions)  # truncated: the next step starts new episodes, new aircraft
    vec.step(actions)
    assert not np.any(vec.theta_rows == first)
    with pytest.raises(ValueError, match="`theta_spread`"):
        F16LateralVectorEnv(2, theta_spread=0.1, theta=np.tile(f16_env.THETA_TRUE, (2, 1)))


def test_info_masks_are_separate_and_gymnasium_wrappers_run():
    # Each key's mask is its own writable array (rows of one allocation): Gymnasium's
    # VectorEnv._add_info writes into the mask of a key that is already there.
    from gymnasium.wrappers.vector import ClipAction, DictInfoToList, RecordEpisodeStatistics

    vec = F16LateralVectorEnv(3)
    _, info = vec.reset(seed=0)
    assert info["_state"].all() and not np.shares_memory(info["_state"], info["_time"])
    info["_state"][0] = False
    assert info["_time"].all()
    merged = vec._add_info(vec.step(np.zeros((3, 2)))[4], {"time": 0.5}, 1)
    assert merged["time"][1] == 0.5 and merged["_time"].all()
    for mode in ("NextStep", "SameStep"):
        envs = gym.make_vec("F16Lateral-v0", num_envs=4, vectorization_mode="vector_entry_point", autoreset_mode=mode, max_episode_steps=20)
        envs = DictInfoToList(RecordEpisodeStatistics(ClipAction(envs)))
        envs.reset(seed=0)
        episodes = 0
        for _ in range(45):
            infos = envs.step(np.zeros((4, 2)))[4]
            episodes += sum("episode" in row for row in infos)
        assert episodes == 8, mode  # every row ends two 20-step episodes


def test_termination_codes_name_every_state_outside_the_envelope():
    from f16_env.simulation import CODE_DIVERGED, STATUS_DIVERGED, STATUS_ENVELOPE, STATUS_OK, termination_codes, termination_texts

    envelope = np.array([1.0, 3.0, 10.0, 10.0])
    x = np.array([[1.5, 0, 0, 0], [0, -4.0, 11.0, 0], [np.inf, 0, 0, 0], [2.0, 0, 0, 0]])
    status = np.array([STATUS_ENVELOPE, STATUS_ENVELOPE, STATUS_DIVERGED, STATUS_OK])
    codes = termination_codes(status, x, envelope)
    assert codes.tolist() == [0b0001, 0b0110, CODE_DIVERGED, 0]  # a row flying on has no reason, wherever it is
    from f16_env.simulation import _termination_code

    assert [_termination_code(status[i], x[i], envelope) for i in range(4)] == codes.tolist()  # the compiled twin
    texts = termination_texts(envelope)[codes].tolist()
    assert texts == [
        "left the safe envelope: |beta| > 1 rad",
        "left the safe envelope: |phi| > 3 rad, |p_s| > 10 rad/s",
        "diverged: the integration produced a non-finite state",
        "",
    ]


def test_vector_and_single_env_give_the_same_termination_reason():
    single = gym.make("F16Lateral-v0", noise_cov=0.0, max_episode_steps=None).unwrapped
    vec = F16LateralVectorEnv(2, noise_cov=0.0)
    single.reset(seed=0, options={"x0": [0.9, 0, 0, 0]})
    vec.reset(seed=0, options={"x0": [0.9, 0, 0, 0]})
    for _ in range(500):
        _, _, done, _, info = single.step(np.array([1.0, 1.0]))
        _, _, terminated, _, vinfo = vec.step(np.ones((2, 2)))
        assert done == terminated[0]
        if done:
            break
    assert done and vinfo["termination_reason"].tolist() == [info["termination_reason"]] * 2
    assert info["termination_reason"].startswith("left the safe envelope: |")
