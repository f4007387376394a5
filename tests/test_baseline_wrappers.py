"""Tests of estimators.baseline_wrappers: Gymnasium's checker, the output contract, determinism,
and the wrapped filters against the same filters run by hand on the env's info stream."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from estimators.baseline_wrappers import EKFWrapper, LowPassWrapper, RawMeasurementWrapper
from estimators.ekf_models import make_f16_ekf
from estimators.kalman import FilterDivergenceError
from estimators.lowpass import lowpass

CASES = [
    (RawMeasurementWrapper, {}),
    (LowPassWrapper, {"cutoff_hz": 2.0}),
    (EKFWrapper, {"model": "true"}),
    (EKFWrapper, {"model": "nominal", "use_input": False}),
    (EKFWrapper, {"model": "joint"}),
    (EKFWrapper, {"model": "joint", "observation": "flat"}),
]


def _lqr(obs_x_hat: np.ndarray, reference: np.ndarray) -> np.ndarray:
    from f16_env.model import K_SEED

    return np.clip(-K_SEED @ (obs_x_hat - reference) / np.array([21.5, 30.0]), -1, 1).astype(np.float32)


def _roll(env: gym.Env, n: int, seed: int = 0) -> list[dict]:
    _, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(n):
        _, _, terminated, truncated, info = env.step(_lqr(info["x_hat"], info["reference"]))
        infos.append(info)
        assert not (terminated or truncated)
    return infos


@pytest.mark.parametrize(("cls", "kwargs"), CASES)
def test_gymnasium_checker_and_output_contract(cls: type, kwargs: dict) -> None:
    env = cls(gym.make("F16Lateral-v0"), **kwargs)
    with pytest.warns(UserWarning, match="different from the unwrapped"):
        check_env(env, skip_render_check=True)  # the checker warns on any wrapper, and only that
    obs, info = env.reset(seed=1)
    joint = kwargs.get("model") == "joint"
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(_lqr(info["x_hat"], info["reference"]))
    assert env.observation_space.contains(obs)
    assert isinstance(reward, float) and terminated is False and truncated is False
    for key in ("state", "measurement", "reference", "applied_action", "time", "x_hat"):
        assert key in info
    x_obs = obs["x_hat"] if isinstance(obs, dict) else obs[:4]
    np.testing.assert_allclose(x_obs, info["x_hat"], rtol=1e-6, atol=1e-7)
    assert ("theta_hat" in info) == joint
    if isinstance(obs, dict):
        assert ("theta_hat" in obs) == joint
    else:
        assert obs.shape == (8 + 22 * joint,)
    if cls is EKFWrapper:
        assert info["x_cov"].shape == (4, 4) and info["innovation"].shape == (4,)
        assert ("theta_std" in info) == joint


@pytest.mark.parametrize(("cls", "kwargs"), CASES)
def test_seeded_runs_are_deterministic(cls: type, kwargs: dict) -> None:
    a = _roll(cls(gym.make("F16Lateral-v0"), **kwargs), 30, seed=5)
    env = cls(gym.make("F16Lateral-v0"), **kwargs)
    _roll(env, 10, seed=9)  # an earlier episode must not leak into a seeded one
    b = _roll(env, 30, seed=5)
    for ia, ib in zip(a, b):
        np.testing.assert_array_equal(ia["x_hat"], ib["x_hat"])


@pytest.mark.parametrize(("model", "use_input"), [("true", True), ("nominal", False), ("joint", True)])
def test_ekf_wrapper_equals_the_filter_run_by_hand(model: str, use_input: bool) -> None:
    env = EKFWrapper(gym.make("F16Lateral-v0"), model=model, use_input=use_input)
    infos = _roll(env, 200, seed=2)
    ekf = make_f16_ekf(model=model, use_input=use_input)
    x0 = infos[0]["measurement"]
    if model == "joint":
        P0 = ekf.P[0].copy()
        P0[:4, :4] = 0.1 * np.eye(4)
        ekf.reset(x0=np.r_[x0, np.zeros(22)], P0=P0)
    else:
        ekf.reset(x0=x0, P0=0.1 * np.eye(4))
    np.testing.assert_array_equal(infos[0]["x_hat"], x0)
    for prev, info in zip(infos[:-1], infos[1:]):
        ekf.predict((info["applied_action"] if use_input else prev["reference"])[None])
        ekf.update(info["measurement"][None])
        np.testing.assert_allclose(info["x_hat"], ekf.x[0, :4], rtol=0, atol=1e-12)
    if model == "joint":
        np.testing.assert_allclose(infos[-1]["theta_hat"], ekf.x[0, 4:], atol=1e-12)
        np.testing.assert_allclose(infos[-1]["theta_std"], np.sqrt(np.diag(ekf.P[0])[4:]), atol=1e-12)


def test_ekf_true_denoises_far_below_the_sensor() -> None:
    infos = _roll(EKFWrapper(gym.make("F16Lateral-v0"), model="true"), 1000, seed=3)
    x = np.array([i["state"] for i in infos[500:]])
    err = np.array([i["x_hat"] for i in infos[500:]]) - x
    noise = np.array([i["measurement"] for i in infos[500:]]) - x
    assert np.sqrt(np.mean(err**2)) < 0.1 * np.sqrt(np.mean(noise**2))


def test_lowpass_and_raw_wrappers_match_their_definitions() -> None:
    infos = _roll(LowPassWrapper(gym.make("F16Lateral-v0"), cutoff_hz=2.0), 100, seed=4)
    z = np.array([i["measurement"] for i in infos])
    np.testing.assert_allclose(np.array([i["x_hat"] for i in infos]), lowpass(z, cutoff_hz=2.0, dt=0.01), atol=1e-12)
    for info in _roll(RawMeasurementWrapper(gym.make("F16Lateral-v0")), 20, seed=4):
        np.testing.assert_array_equal(info["x_hat"], info["measurement"])


def test_joint_ekf_episode_start_reopens_the_covariance_where_the_aircraft_varies(tmp_path) -> None:
    assert EKFWrapper(gym.make("F16Lateral-v0"), model="joint").episode_start == "continue"
    env = EKFWrapper(gym.make("F16Lateral-v0", theta_spread=0.3), model="joint")
    assert env.episode_start == "reopen"
    prior = env.reset(seed=0)[1]["theta_std"].copy()
    learned = _roll(env, 100)[-1]
    assert np.any(learned["theta_std"] < 0.9 * prior)
    _, info = env.reset()  # unseeded: the estimate kept, its covariance the prior's
    np.testing.assert_array_equal(info["theta_hat"], learned["theta_hat"])
    np.testing.assert_allclose(info["theta_std"], prior)
    env.save(tmp_path / "ekf.npz")  # a loaded state is reopened too (it describes another aircraft)
    other = EKFWrapper(gym.make("F16Lateral-v0", theta_spread=0.3), model="joint")
    _, info = other.reset(seed=3, options={"estimator_state": tmp_path / "ekf.npz"})
    np.testing.assert_array_equal(info["theta_hat"], learned["theta_hat"])
    np.testing.assert_allclose(info["theta_std"], prior)
    restart = EKFWrapper(gym.make("F16Lateral-v0"), model="joint", episode_start="restart")
    _roll(restart, 100, seed=0)
    np.testing.assert_array_equal(restart.reset()[1]["theta_hat"], 0.0)
    with pytest.raises(ValueError, match="`episode_start`"):
        EKFWrapper(gym.make("F16Lateral-v0"), model="joint", episode_start="carry")


def test_theta_persists_across_reset_and_training_flag_freezes_it(tmp_path) -> None:
    env = EKFWrapper(gym.make("F16Lateral-v0"), model="joint")
    infos = _roll(env, 100, seed=0)
    learned = infos[-1]["theta_hat"]
    assert np.abs(learned).max() > 0
    _, info = env.reset()  # unseeded: Theta_hat persists
    np.testing.assert_array_equal(info["theta_hat"], learned)
    env.training = False
    cov = env.theta_cov
    for _ in range(20):
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_array_equal(info["theta_hat"], learned)  # frozen (Schmidt consider states)
    np.testing.assert_allclose(env.theta_cov, cov, rtol=1e-9)
    assert not np.allclose(info["x_hat"], 0.0)
    env.save(tmp_path / "ekf.npz")
    _, info = env.reset(options={"reset_estimator": True})
    np.testing.assert_array_equal(info["theta_hat"], 0.0)
    x_hat_now = env.x_hat.copy()
    env.load(tmp_path / "ekf.npz")
    np.testing.assert_array_equal(env.theta_hat, learned)
    # the state estimate stays this episode's: the saved one belongs to another flight
    np.testing.assert_array_equal(env.x_hat, x_hat_now)
    P = env.filter.P[0]
    np.testing.assert_array_equal(P[:4, 4:], 0.0)
    # a warm start through reset: the first observation already shows the learned parameters
    _, info = env.reset(seed=5, options={"estimator_state": tmp_path / "ekf.npz"})
    np.testing.assert_array_equal(info["theta_hat"], learned)
    with pytest.raises(ValueError, match="has no learned state to load"):
        LowPassWrapper(gym.make("F16Lateral-v0")).reset(options={"estimator_state": tmp_path / "ekf.npz"})
    with pytest.raises(ValueError, match="holds a 'joint' filter, this wrapper's model is 'true'"):
        EKFWrapper(gym.make("F16Lateral-v0"), model="true").load(tmp_path / "ekf.npz")


def test_divergence_ends_the_episode_and_the_next_reset_recovers(monkeypatch: pytest.MonkeyPatch) -> None:
    env = EKFWrapper(gym.make("F16Lateral-v0"), model="joint")
    env.reset(seed=0)

    def boom(u=None, z=None):
        raise FilterDivergenceError("test")

    monkeypatch.setattr(env.filter, "predict_update", boom)
    obs, _, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert terminated and info["termination_reason"].startswith("estimator diverged")
    assert np.all(np.isfinite(obs["x_hat"])) and np.all(np.isfinite(info["x_hat"]))
    monkeypatch.undo()
    _, info = env.reset()
    np.testing.assert_array_equal(info["theta_hat"], 0.0)  # restarted after the divergence
    _, _, terminated, _, _ = env.step(np.zeros(2, dtype=np.float32))
    assert not terminated


def test_noise_free_env_and_bad_arguments() -> None:
    with pytest.warns(UserWarning, match="noise_cov is singular"):
        env = EKFWrapper(gym.make("F16Lateral-v0", noise_cov=0.0), model="true")
    infos = _roll(env, 50, seed=0)
    np.testing.assert_allclose(infos[-1]["x_hat"], infos[-1]["state"], atol=1e-6)
    with pytest.raises(ValueError, match=r"`model` must be one of \('true', 'nominal', 'joint'\), got 'exact'"):
        EKFWrapper(gym.make("F16Lateral-v0"), model="exact")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`cutoff_hz` must be a positive finite number"):
        LowPassWrapper(gym.make("F16Lateral-v0"), cutoff_hz=0.0)
    env = EKFWrapper(gym.make("F16Lateral-v0"), model="nominal", process_noise=0.01)
    assert env._saved_kwargs["model"] == "nominal" and env._saved_kwargs["process_noise"] == 0.01


def test_docstring_examples_run() -> None:
    import doctest

    import estimators.baseline_wrappers as module

    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_the_true_model_ekf_follows_the_aircraft_of_each_episode():
    # with the env's theta_spread each reset draws an aircraft: model="true" is that one's model
    env = EKFWrapper(gym.make("F16Lateral-v0", theta_spread=0.3), model="true")
    for seed in (0, 1):
        env.reset(seed=seed)
        np.testing.assert_array_equal(env.filter.process_model.theta[0], env.unwrapped.theta)
    env.reset()
    np.testing.assert_array_equal(env.filter.process_model.theta[0], env.unwrapped.theta)
