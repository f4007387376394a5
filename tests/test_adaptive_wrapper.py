"""estimators.adaptive_wrapper.CLOEEKFWrapper: Gymnasium's checker, the output contract,
determinism, and -- with Theta fixed at the truth -- equality with EKFWrapper(model="true")."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from estimators import CLOEWrapper, EKFWrapper
from estimators.adaptive_wrapper import CLOEEKFWrapper
from f16_env.model import K_SEED, THETA_TRUE


def _lqr(x_hat: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return np.clip(-K_SEED @ (x_hat - reference) / np.array([21.5, 30.0]), -1, 1).astype(np.float32)


def _roll(env: gym.Env, n: int, seed: int) -> list[dict]:
    _, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(n):
        _, _, terminated, truncated, info = env.step(_lqr(info["x_hat"], info["reference"]))
        assert not (terminated or truncated)
        infos.append(info)
    return infos


@pytest.mark.parametrize("observation", ["dict", "flat"])
def test_checker_and_output_contract(observation: str) -> None:
    env = CLOEEKFWrapper(gym.make("F16Lateral-v0"), observation=observation)
    with pytest.warns(UserWarning, match="different from the unwrapped"):
        check_env(env, skip_render_check=True)
    keys = ("state", "measurement", "reference", "applied_action", "time", "x_hat", "theta_hat", "theta_std",
            "error", "pe_level", "tau", "x_cov", "innovation")  # fmt: skip
    obs, info = env.reset(seed=1)
    assert all(key in info for key in keys), sorted(set(keys) - set(info))  # from reset as from step
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(_lqr(info["x_hat"], info["reference"]))
    assert env.observation_space.contains(obs)
    assert isinstance(reward, float) and terminated is False and truncated is False
    for key in keys:
        assert key in info, key
    assert info["theta_hat"].shape == (22,) and info["x_cov"].shape == (4, 4)
    x_obs = obs["x_hat"] if isinstance(obs, dict) else obs[:4]
    np.testing.assert_allclose(x_obs, info["x_hat"], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(info["x_hat"], env.filter.x[0])
    np.testing.assert_array_equal(info["theta_hat"], env.cloe.theta_hat)
    assert obs.shape == (30,) if observation == "flat" else sorted(obs) == ["reference", "theta_hat", "x_hat"]


def test_seeded_runs_are_deterministic() -> None:
    a = _roll(CLOEEKFWrapper(gym.make("F16Lateral-v0")), 30, seed=5)
    env = CLOEEKFWrapper(gym.make("F16Lateral-v0"))
    _roll(env, 10, seed=9)  # an earlier episode must not leak into a seeded one
    b = _roll(env, 30, seed=5)
    for ia, ib in zip(a, b):
        np.testing.assert_array_equal(ia["x_hat"], ib["x_hat"])
        np.testing.assert_array_equal(ia["theta_hat"], ib["theta_hat"])


def test_theta_hat_is_clo_e_and_reaches_the_ekf_one_step_later() -> None:
    """CLOE inside behaves as a CLOEWrapper on the same seed (same tau on the action, same Theta_hat)."""
    env = CLOEEKFWrapper(gym.make("F16Lateral-v0"))
    ref = CLOEWrapper(gym.make("F16Lateral-v0"))
    _, info = env.reset(seed=3)
    _, info_ref = ref.reset(seed=3)
    for _ in range(50):
        action = _lqr(info_ref["x_hat"], info_ref["reference"])  # the same actions for both
        _, _, _, _, info = env.step(action)
        _, _, _, _, info_ref = ref.step(action)
        np.testing.assert_array_equal(info["applied_action"], info_ref["applied_action"])
        np.testing.assert_array_equal(info["theta_hat"], info_ref["theta_hat"])
        np.testing.assert_array_equal(env.filter.process_model.theta[0], info["theta_hat"])


def test_with_theta_fixed_at_the_truth_it_is_the_oracle_ekf() -> None:
    env = CLOEEKFWrapper(gym.make("F16Lateral-v0"), theta0=THETA_TRUE, excitation="none", process_noise=1e-8)
    env.training = False
    oracle = EKFWrapper(gym.make("F16Lateral-v0"), model="true")
    a = _roll(env, 200, seed=2)
    b = _roll(oracle, 200, seed=2)
    for ia, ib in zip(a, b):
        np.testing.assert_array_equal(ia["theta_hat"], THETA_TRUE)
        np.testing.assert_allclose(ia["x_hat"], ib["x_hat"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ia["x_cov"], ib["x_cov"], rtol=0, atol=1e-14)


def test_persistence_save_load_and_errors(tmp_path) -> None:
    env = CLOEEKFWrapper(gym.make("F16Lateral-v0"))
    learned = _roll(env, 100, seed=0)[-1]["theta_hat"]
    _, info = env.reset()  # unseeded: Theta_hat persists, the EKF uses it
    np.testing.assert_array_equal(info["theta_hat"], learned)
    np.testing.assert_array_equal(env.filter.process_model.theta[0], learned)
    env.save(tmp_path / "cloe.npz")
    env.reset(seed=0)
    assert not np.array_equal(env.theta_hat, learned)
    env.load(tmp_path / "cloe.npz")
    np.testing.assert_array_equal(env.filter.process_model.theta[0], learned)
    with pytest.raises(ValueError, match=r"`case` must be one of \['A', 'E'\]"):
        CLOEEKFWrapper(gym.make("F16Lateral-v0"), case="B")
    with pytest.raises(ValueError, match="`case` must be one of"):
        CLOEEKFWrapper(gym.make("F16Lateral-v0"), case="Z")
    with pytest.raises(ValueError, match="`update_every` must be a positive int"):
        CLOEEKFWrapper(gym.make("F16Lateral-v0"), update_every=0)


def test_update_every_holds_the_model_between_refreshes() -> None:
    env = CLOEEKFWrapper(gym.make("F16Lateral-v0"), update_every=10)
    infos = _roll(env, 25, seed=0)
    # after 25 steps the EKF holds Theta_hat of step 20
    np.testing.assert_array_equal(env.filter.process_model.theta[0], infos[20]["theta_hat"])
    assert not np.array_equal(infos[20]["theta_hat"], infos[25]["theta_hat"])
