"""The vector estimator wrappers: row i is the single wrapper on one env, to 1e-10.

The vector env draws every row's randomness from one generator. To drive a single env exactly as
row ``i``, the vector env's generator records every draw (``Recorder``, the same numbers as a
plain ``Generator``), each draw is split into its rows by the vector env's documented order, and
the single env draws row ``i``'s numbers from a ``Replay`` generator. The single wrapper then
runs on its own (its own physics, its own excitation draw, its own resets across the
autoresets), with the agent actions of row ``i``; its outputs must equal row ``i``'s.
"""
import pickle

import gymnasium as gym
import numpy as np
import pytest

import f16_env  # noqa: F401  (registers the env)
from estimators import (
    CLOEVectorWrapper,
    CLOEWrapper,
    EKFVectorWrapper,
    EKFWrapper,
    LowPassVectorWrapper,
    LowPassWrapper,
    RawMeasurementVectorWrapper,
    TrueStateVectorWrapper,
)

N, STEPS, MAX_STEPS = 3, 150, 60
# phi envelope 1.2 rad: row 1 (full aileron) leaves it every ~40 steps, the others truncate at 60
ENV_KWARGS = dict(envelope=(1.0, 1.2, 10.0, 10.0))
SEED = 11


class Recorder(np.random.Generator):
    """A Generator that logs every draw: ("u", uniform [0, 1) values) or ("n", standard normals)."""

    def __init__(self, seed):
        super().__init__(np.random.PCG64(seed))
        self.log = []

    def random(self, size=None):
        r = np.asarray(super().random(size))
        self.log.append(("u", r.copy()))
        return r

    def uniform(self, low=0.0, high=1.0, size=None):
        shape = np.broadcast(np.asarray(low), np.asarray(high)).shape if size is None else size
        r = np.asarray(super().random(shape))
        self.log.append(("u", r.copy()))
        return low + (np.asarray(high) - low) * r  # numpy's uniform: low + (high - low) * next_double

    def standard_normal(self, size=None, dtype=np.float64, out=None):
        r = np.asarray(super().standard_normal(size, dtype=dtype, out=out))
        self.log.append(("n", r.copy()))
        return r


class Replay(np.random.Generator):
    """Serves one row's recorded numbers to a single env, in order, per kind."""

    def __init__(self, draws):
        super().__init__(np.random.PCG64(0))
        self.queue = {kind: np.concatenate(values) if values else np.zeros(0) for kind, values in draws.items()}
        self.pos = {"u": 0, "n": 0}

    def _take(self, kind, shape):
        count = int(np.prod(shape))
        out = self.queue[kind][self.pos[kind] : self.pos[kind] + count]
        assert out.size == count, f"row ran out of recorded {kind!r} draws"
        self.pos[kind] += count
        return out.reshape(shape)

    def random(self, size=None):
        return self._take("u", () if size is None else size)

    def uniform(self, low=0.0, high=1.0, size=None):
        shape = np.broadcast(np.asarray(low), np.asarray(high)).shape if size is None else size
        return low + (np.asarray(high) - low) * self._take("u", shape)

    def standard_normal(self, size=None):
        return self._take("n", () if size is None else size)


def split_draws(entries, draws, *, stepped, reset_rows):
    """Hand the draws of one vector call to their rows: the step's noise (if any), then the resets'."""
    k = 0
    if stepped is not None:
        kind, noise = entries[0]
        assert kind == "n" and noise.shape == (N, 4)
        for i in np.flatnonzero(stepped):
            draws[i]["n"].append(noise[i].ravel())
        k = 1
    rows = np.flatnonzero(reset_rows)
    for kind, values in entries[k:]:
        assert values.shape[0] == rows.size, (kind, values.shape, rows)
        for pos, i in enumerate(rows):
            draws[i][kind].append(values[pos].ravel())


def actions_for(rng):
    a = rng.uniform(-0.3, 0.3, size=(N, 2))
    a[1] = (1.0, 0.0)  # row 1 rolls out of the envelope again and again
    return a


def run_vector(make_wrapper, mode):
    """Run the vector wrapper; return its outputs and every row's recorded draws."""
    envs = gym.make_vec("F16Lateral-v0", num_envs=N, vectorization_mode="vector_entry_point",
                        max_episode_steps=MAX_STEPS, autoreset_mode=mode, **ENV_KWARGS)  # fmt: skip
    wrapper = make_wrapper(envs)
    recorder = Recorder(SEED)
    envs.unwrapped.np_random = recorder
    draws = [{"u": [], "n": []} for _ in range(N)]
    obs, info = wrapper.reset()
    split_draws(recorder.log, draws, stepped=None, reset_rows=np.ones(N, bool))
    steps = [dict(obs=obs, info=info)]
    rng = np.random.default_rng(0)
    pending = np.zeros(N, bool)  # NEXT_STEP: rows that restart at the next step
    for _ in range(STEPS):
        actions = actions_for(rng)
        start = len(recorder.log)
        obs, reward, terminated, truncated, info = wrapper.step(actions)
        if mode == "NextStep":
            restart = pending
            split_draws(recorder.log[start:], draws, stepped=~restart, reset_rows=restart)
            pending = terminated | truncated
        else:
            restart = np.asarray(info.get("_final_obs", np.zeros(N, bool)))
            split_draws(recorder.log[start:], draws, stepped=np.ones(N, bool), reset_rows=restart)
        steps.append(dict(obs=obs, info=info, actions=actions, reward=reward, terminated=terminated, truncated=truncated, restart=restart))
    return wrapper, steps, draws


def flat(obs):
    return np.concatenate([np.ravel(v) for v in obs.values()]) if isinstance(obs, dict) else np.ravel(obs)


def row(obs, i):
    return {k: v[i] for k, v in obs.items()} if isinstance(obs, dict) else obs[i]


def assert_row(single_obs, single_info, vector_obs, info, i, keys, where):
    """Row ``i`` of a vector result against the single wrapper's (obs: float32 of values equal to 1e-10)."""
    np.testing.assert_allclose(flat(single_obs), flat(vector_obs), atol=1e-6, rtol=0, err_msg=f"{where}: obs")
    for key in keys:
        np.testing.assert_allclose(single_info[key], info[key][i], atol=1e-10, rtol=0, err_msg=f"{where}: {key}")
        assert info["_" + key][i], f"{where}: _{key}"


def check_rows(make_single, steps, draws, mode, keys):
    for i in range(N):
        env = gym.make("F16Lateral-v0", max_episode_steps=MAX_STEPS, **ENV_KWARGS)
        replay = Replay(draws[i])
        env.unwrapped.np_random = replay
        single = make_single(env)
        obs, info = single.reset()
        assert_row(obs, info, row(steps[0]["obs"], i), steps[0]["info"], i, keys, f"row {i} reset")
        episodes = 1
        for t, s in enumerate(steps[1:], 1):
            where = f"row {i} step {t}"
            if mode == "NextStep" and s["restart"][i]:  # the dummy step: the single wrapper resets
                obs, info = single.reset()
                episodes += 1
                assert s["reward"][i] == 0 and not s["terminated"][i] and not s["truncated"][i]
                assert_row(obs, info, row(s["obs"], i), s["info"], i, keys, where + " (autoreset)")
                continue
            obs, reward, terminated, truncated, info = single.step(s["actions"][i])
            assert (terminated, truncated) == (bool(s["terminated"][i]), bool(s["truncated"][i])), where
            np.testing.assert_allclose(reward, s["reward"][i], atol=1e-12, rtol=0, err_msg=where)
            if mode == "SameStep" and s["restart"][i]:  # the last step's estimate is in final_obs / final_info
                assert_row(obs, info, s["info"]["final_obs"][i], s["info"]["final_info"], i, keys, where + " (final)")
                obs, info = single.reset()
                episodes += 1
            assert_row(obs, info, row(s["obs"], i), s["info"], i, keys, where)
        assert replay.pos == {k: v.size for k, v in replay.queue.items()}, f"row {i} left recorded draws unused"
        assert episodes >= 3, f"row {i} saw {episodes} episodes"


CLOE_KEYS = ["x_hat", "theta_hat", "theta_std", "error", "pe_level", "tau", "state", "measurement"]
CASES = {
    "cloe": (lambda envs: CLOEVectorWrapper(envs, case="E"), lambda env: CLOEWrapper(env, case="E"), CLOE_KEYS),
    "cloe_reopen": (lambda envs: CLOEVectorWrapper(envs, case="E", episode_start="reopen"),
                    lambda env: CLOEWrapper(env, case="E", episode_start="reopen"), CLOE_KEYS),
    "ekf": (lambda envs: EKFVectorWrapper(envs, model="true"), lambda env: EKFWrapper(env, model="true"), ["x_hat", "x_cov", "innovation"]),
    "ekf_joint": (lambda envs: EKFVectorWrapper(envs, model="joint"), lambda env: EKFWrapper(env, model="joint"),
                  ["x_hat", "theta_hat", "theta_std", "x_cov", "innovation"]),
    "ekf_joint_reopen": (lambda envs: EKFVectorWrapper(envs, model="joint", episode_start="reopen"),
                         lambda env: EKFWrapper(env, model="joint", episode_start="reopen"), ["x_hat", "theta_hat", "theta_std", "x_cov", "innovation"]),
    "lowpass": (lambda envs: LowPassVectorWrapper(envs, observation="flat"), lambda env: LowPassWrapper(env, observation="flat"), ["x_hat"]),
}


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
@pytest.mark.parametrize("name", list(CASES))
def test_row_i_is_the_single_wrapper_across_autoresets(name, mode):
    make_vector, make_single, keys = CASES[name]
    _, steps, draws = run_vector(make_vector, mode)
    check_rows(make_single, steps, draws, mode, keys)


def make_envs(n=2, **kwargs):
    return gym.make_vec("F16Lateral-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


@pytest.mark.parametrize("observation", ["dict", "flat"])
def test_spaces_are_the_single_wrappers_batched(observation):
    vec = CLOEVectorWrapper(make_envs(3), observation=observation)
    single = CLOEWrapper(gym.make("F16Lateral-v0"), observation=observation)
    assert vec.single_observation_space == single.observation_space
    assert vec.observation_space == gym.vector.utils.batch_space(single.observation_space, 3)
    obs, info = vec.reset(seed=0)
    assert vec.observation_space.contains(obs)
    for _ in range(3):
        obs, *_, info = vec.step(np.zeros((3, 2)))
    assert vec.observation_space.contains(obs)
    assert info["x_hat"].shape == (3, 4) and info["theta_hat"].shape == info["theta_std"].shape == (3, 22)
    assert info["error"].shape == (3, 4) and info["pe_level"].shape == (3,) and info["tau"].shape == (3, 2)
    assert all(info["_" + k].all() for k in ("x_hat", "theta_hat", "theta_std", "error", "pe_level", "tau"))


def test_raw_and_oracle_sources_pass_the_entries_through():
    for cls, key in ((RawMeasurementVectorWrapper, "measurement"), (TrueStateVectorWrapper, "state")):
        vec = cls(make_envs(2), observation="flat")
        obs, info = vec.reset(seed=1)
        for _ in range(3):
            obs, *_, info = vec.step(np.full((2, 2), 0.1))
        np.testing.assert_array_equal(info["x_hat"], info[key])
        np.testing.assert_array_equal(obs[:, :4], info[key].astype(np.float32))
        np.testing.assert_array_equal(obs[:, 4:], info["reference"].astype(np.float32))


def test_training_false_freezes_theta_and_save_load_round_trip(tmp_path):
    vec = CLOEVectorWrapper(make_envs(2))
    vec.reset(seed=0)
    for _ in range(20):
        vec.step(np.zeros((2, 2)))
    vec.save(tmp_path / "cloe.npz")
    learned = vec.theta_hat
    vec.training = False
    for _ in range(5):
        *_, info = vec.step(np.zeros((2, 2)))
    np.testing.assert_array_equal(info["theta_hat"], learned)
    vec.training = True
    _, info = vec.reset(seed=5, options={"estimator_state": tmp_path / "cloe.npz"})
    np.testing.assert_array_equal(info["theta_hat"], learned)
    other = CLOEVectorWrapper(make_envs(2), law="rls")
    with pytest.raises(ValueError, match=r"law 'rpem'; this wrapper is case 'E' / law 'rls'"):
        other.load(tmp_path / "cloe.npz")


def test_pickle_restores_and_continues_bit_identically():
    vec = CLOEVectorWrapper(make_envs(2, max_episode_steps=30), observation="flat")
    vec.reset(seed=2)
    for _ in range(10):
        vec.step(np.full((2, 2), 0.2))
    clone = pickle.loads(pickle.dumps(vec))
    for k in range(40):  # an autoreset included
        a = np.full((2, 2), 0.1 * (k % 3))
        for x, y in zip(vec.step(a), clone.step(a)):
            if isinstance(x, dict):
                for key in x:
                    np.testing.assert_array_equal(x[key], y[key], err_msg=key)
            else:
                np.testing.assert_array_equal(x, y)


def test_bad_arguments():
    with pytest.raises(TypeError, match=r"`envs` must be a gymnasium.vector.VectorEnv"):
        CLOEVectorWrapper(gym.make("F16Lateral-v0"))
    with pytest.raises(ValueError, match=r"`observation` must be one of \['dict', 'flat'\], got 'box'"):
        LowPassVectorWrapper(make_envs(), observation="box")
    with pytest.raises(ValueError, match=r"`record` is not a CLOEVectorWrapper option"):
        CLOEVectorWrapper(make_envs(), record=True)
    with pytest.raises(ValueError, match=r"`identify` is not a CLOEVectorWrapper option .*CLOEWrapper"):
        CLOEVectorWrapper(make_envs(), identify="global")
    with pytest.raises(ValueError, match=r"`model` must be one of"):
        EKFVectorWrapper(make_envs(), model="linear")
    rows = np.tile(f16_env.THETA_TRUE, (2, 1))
    rows[1, 0] *= 1.1
    with pytest.raises(ValueError, match=r"`model`='true' needs one theta shared by every row"):
        EKFVectorWrapper(make_envs(theta=rows))
    with pytest.raises(ValueError, match=r"has no learned state to load"):
        LowPassVectorWrapper(make_envs()).reset(options={"estimator_state": "x.npz"})


def test_cloe_reopens_each_rows_covariance_where_the_aircraft_varies(tmp_path):
    vec = CLOEVectorWrapper(make_envs(2, max_episode_steps=50, theta_spread=0.3), observation="flat")
    assert vec.episode_start == "reopen"
    assert CLOEVectorWrapper(make_envs(2)).episode_start == "continue"
    *_, info = vec.reset(seed=0)
    initial_std = info["theta_std"].copy()
    for _ in range(50):
        *_, truncated, info = vec.step(np.zeros((2, 2)))
    assert truncated.all() and np.all(info["theta_std"] <= initial_std + 1e-9) and np.any(info["theta_std"] < 0.5 * initial_std)
    theta = info["theta_hat"].copy()
    *_, info = vec.step(np.zeros((2, 2)))  # the dummy step: each row keeps its estimate, its covariance reopened
    np.testing.assert_array_equal(info["theta_hat"], theta)
    np.testing.assert_allclose(info["theta_std"], initial_std)
    vec.save(tmp_path / "rows.npz")  # a loaded state is reopened too
    *_, info = CLOEVectorWrapper(make_envs(2, theta_spread=0.3)).reset(seed=4, options={"estimator_state": tmp_path / "rows.npz"})
    np.testing.assert_array_equal(info["theta_hat"], vec.theta_hat)
    np.testing.assert_allclose(info["theta_std"], initial_std)


def test_joint_ekf_loads_a_reopened_state_where_the_aircraft_varies(tmp_path):
    vec = EKFVectorWrapper(make_envs(2, max_episode_steps=50, theta_spread=0.3), model="joint")
    *_, info = vec.reset(seed=0)
    prior_std = info["theta_std"].copy()
    for _ in range(40):
        *_, info = vec.step(np.full((2, 2), 0.2))
    assert np.any(info["theta_std"] < 0.9 * prior_std)
    vec.save(tmp_path / "ekf.npz")
    other = EKFVectorWrapper(make_envs(2, theta_spread=0.3), model="joint")
    *_, loaded = other.reset(seed=1, options={"estimator_state": tmp_path / "ekf.npz"})
    np.testing.assert_array_equal(loaded["theta_hat"], info["theta_hat"])
    np.testing.assert_allclose(loaded["theta_std"], prior_std)


def test_joint_ekf_keeps_theta_across_an_autoreset():
    vec = EKFVectorWrapper(make_envs(2, max_episode_steps=5), model="joint", observation="flat")
    vec.reset(seed=0)
    for _ in range(5):
        *_, truncated, info = vec.step(np.full((2, 2), 0.3))
    assert truncated.all()
    theta = info["theta_hat"].copy()
    *_, info = vec.step(np.zeros((2, 2)))  # the dummy step: each row restarts, theta kept
    np.testing.assert_array_equal(info["theta_hat"], theta)
    np.testing.assert_array_equal(info["x_hat"], info["measurement"])
    np.testing.assert_array_equal(info["innovation"], 0.0)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
@pytest.mark.parametrize("case", ["E", "A"])
def test_cloe_one_pass_step_is_the_estimator_step_then_the_observation(case, mode):
    """The one compiled pass (estimator step, PE window, observation) on one core or on all,
    against the estimator's own step followed by the observation: the same numbers, bit for bit."""
    def run(parallel, one_pass):
        envs = make_envs(N, max_episode_steps=MAX_STEPS, autoreset_mode=mode, **ENV_KWARGS)
        wrapper = CLOEVectorWrapper(envs, case=case, observation="flat", parallel=parallel)
        if not one_pass:
            wrapper._one_pass = False
        rng = np.random.default_rng(3)
        out = [wrapper.reset(seed=SEED)]
        for _ in range(STEPS):
            out.append(wrapper.step(actions_for(rng)))
        return wrapper, out

    reference_wrapper, reference = run(parallel=False, one_pass=False)
    assert reference_wrapper.estimator._fused is not None  # the pair the one pass fuses
    for parallel in (False, True):
        wrapper, got = run(parallel=parallel, one_pass=True)
        assert wrapper._one_pass == (case == "E")  # case A's basis input comes from its model (a kernel)
        for t, (a, b) in enumerate(zip(reference, got)):
            obs_a, info_a, obs_b, info_b = a[0], a[-1], b[0], b[-1]
            np.testing.assert_array_equal(obs_a, obs_b, err_msg=f"step {t}")
            for key in ("x_hat", "theta_hat", "theta_std", "error", "pe_level", "tau"):
                np.testing.assert_array_equal(info_a[key], info_b[key], err_msg=f"step {t}: {key}")
        assert sum(np.asarray(s[2]).sum() for s in got[1:]) > 0  # rows left the envelope: autoresets were crossed
