"""The estimator-wrapper contract, on a minimal subclass (x_hat = z)."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import f16_env  # noqa: F401
from estimators.wrapper_base import EstimatorWrapper


class Passthrough(EstimatorWrapper):
    def __init__(self, env, *, observation="dict", n_params=0, blow_up_at=None):
        super().__init__(env, observation=observation, n_params=n_params, blow_up_at=blow_up_at)
        self.blow_up_at = blow_up_at
        self.resets = []
        self._z = np.zeros(4)
        self._k = 0

    @property
    def x_hat(self):
        return self._z if self.blow_up_at is None or self._k < self.blow_up_at else self._z * np.nan

    @property
    def theta_hat(self):
        return np.full(self.n_params, 0.5) if self.n_params else None

    def _reset_estimator(self, info, *, reset_parameters):
        self.resets.append(reset_parameters)
        self._z = info["measurement"]
        self._k = 0

    def _update_estimator(self, info):
        self._z = info["measurement"]
        self._k += 1


@pytest.mark.parametrize("observation", ["dict", "flat"])
@pytest.mark.parametrize("n_params", [0, 3])
def test_contract_and_checker(observation, n_params):
    env = Passthrough(gym.make("F16Lateral-v0"), observation=observation, n_params=n_params)
    with pytest.warns(UserWarning, match="different from the unwrapped"):
        check_env(env, skip_render_check=True)  # the checker warns on any wrapper, and only that
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["x_hat"], info["measurement"])
    obs, _, _, _, info = env.step(np.zeros(2))
    assert env.observation_space.contains(obs)
    if observation == "dict":
        np.testing.assert_allclose(obs["x_hat"], info["measurement"], rtol=1e-6)
        np.testing.assert_allclose(obs["reference"], info["reference"], rtol=1e-6)
        assert ("theta_hat" in obs) == bool(n_params)
    else:
        assert obs.shape == (8 + n_params,)
        np.testing.assert_allclose(obs[:4], info["measurement"], rtol=1e-6)
    assert ("theta_hat" in info) == bool(n_params)


def test_reset_estimator_option_is_consumed():
    env = Passthrough(gym.make("F16Lateral-v0"))
    env.reset(seed=0)
    env.reset()
    env.reset(options={"reset_estimator": True})
    assert env.resets == [True, False, True]  # a seeded reset starts over too
    with pytest.raises(ValueError, match="unknown `options` keys"):
        env.reset(options={"nonsense": 1})


def test_non_finite_estimate_ends_episode_with_reason():
    env = Passthrough(gym.make("F16Lateral-v0"), blow_up_at=3)
    env.reset(seed=0)
    for k in range(3):
        obs, _, terminated, _, info = env.step(np.zeros(2))
    assert terminated and info["termination_reason"].startswith("estimator diverged")
    assert np.all(np.isfinite(obs["x_hat"])) and np.all(np.isfinite(info["x_hat"]))


def test_bad_arguments():
    with pytest.raises(ValueError, match="`observation` must be one of"):
        Passthrough(gym.make("F16Lateral-v0"), observation="tuple")
    with pytest.raises(ValueError, match="`env` must be an F16Lateral-v0"):
        Passthrough(gym.make("Pendulum-v1"))


def test_records_constructor_args():
    env = Passthrough(gym.make("F16Lateral-v0"), observation="flat")
    assert env._saved_kwargs["observation"] == "flat"
