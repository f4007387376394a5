"""numba loads a kernel on its first call (10-25 ms from the cache): the env and the estimator
wrappers call theirs in the first reset, on a throwaway copy, so that no ``step`` pays for it
(issue #11: no step over 1 ms), and the copy changes none of their numbers."""

import subprocess
import sys
import threading

import gymnasium as gym
import numpy as np
import pytest

import f16_env  # noqa: F401  (registers F16Lateral-v0)
from estimators import CLOEWrapper, EKFWrapper

# In a fresh process (here the kernels of earlier tests are loaded already): after the first
# reset, no step adds a signature to any of the project's compiled functions. The global fit is
# flown until its guard is armed (a fit loaded, about t = 19 s), whose shadow steps a kernel that
# only steps after that reach.
_SCRIPT = r"""
import sys
import gymnasium as gym
import numpy as np
from numba.core.registry import CPUDispatcher
import f16_env
from agents.lqr import LQRPolicy
from estimators import CLOEWrapper, EKFWrapper, LowPassWrapper

def signatures():
    return {
        (name, attr): len(obj.signatures)
        for name, module in list(sys.modules.items())
        if name.split(".")[0] in ("f16_env", "estimators", "agents")
        for attr, obj in vars(module).items()
        if isinstance(obj, CPUDispatcher)
    }

def check(label, make, steps, until=None):
    env = make(gym.make("F16Lateral-v0", noise_cov=0.1, max_episode_steps=steps + 1))
    policy = LQRPolicy(action_limits=env.unwrapped.action_limits)
    _, info = env.reset(seed=0)
    before = signatures()
    after_until = 10  # steps flown once `until` holds
    for _ in range(steps):
        x = info.get("x_hat", info["measurement"])
        _, _, terminated, _, info = env.step(policy(x, info["reference"]))
        assert not terminated, label
        if until is not None and until(env):
            after_until -= 1
            if not after_until:
                break
    else:
        assert until is None, f"{label}: the flight never reached the steps under test"
    new = sorted(key for key, n in signatures().items() if n != before.get(key, 0))
    assert not new, f"{label}: loaded in a step: {new}"

# first: a kernel that a wrapper flown before loads would not show as new
check("CLOEWrapper(identify='global')", lambda env: CLOEWrapper(env, case="E", identify="global"), 4000,
      until=lambda env: env.fit_guard.armed)
check("raw env", lambda env: env, 50)
check("EKFWrapper", lambda env: EKFWrapper(env), 50)
check("LowPassWrapper", lambda env: LowPassWrapper(env), 50)
check("CLOEWrapper", lambda env: CLOEWrapper(env, case="E"), 50)
check("CLOEWrapper(case A)", lambda env: CLOEWrapper(env, case="A"), 50)
"""


def test_no_step_loads_a_compiled_kernel():
    subprocess.run([sys.executable, "-c", _SCRIPT], check=True, timeout=600)


def _flight(env: gym.Env, steps: int = 200) -> np.ndarray:
    _, info = env.reset(seed=3)
    rows = []
    for k in range(steps):
        _, reward, _, _, info = env.step(np.array([0.1 * np.sin(0.05 * k), -0.05]))
        rows.append(np.concatenate([info["measurement"], info.get("x_hat", info["state"]), info.get("theta_hat", []), [reward]]))
    return np.array(rows)


def _skipping_the_copy(env: gym.Env) -> gym.Env:
    env.unwrapped._kernels_loaded = True
    if env is not env.unwrapped:
        env._kernels_loaded = True
    return env


def test_the_throwaway_step_changes_no_number():
    for make in (
        lambda: gym.make("F16Lateral-v0", noise_cov=0.1),
        lambda: EKFWrapper(gym.make("F16Lateral-v0", noise_cov=0.1)),
        lambda: CLOEWrapper(gym.make("F16Lateral-v0", noise_cov=0.1, max_episode_steps=300), case="E", identify="global"),
    ):
        np.testing.assert_array_equal(_flight(make()), _flight(_skipping_the_copy(make())))


class _HoldsALock(gym.Wrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.lock = threading.Lock()  # cannot be copied


def test_a_chain_that_cannot_be_copied_still_resets_and_steps():
    env = CLOEWrapper(_HoldsALock(gym.make("F16Lateral-v0", noise_cov=0.1)), case="E")
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert np.all(np.isfinite(info["x_hat"]))


def test_an_error_of_the_first_step_is_raised_by_the_step_not_by_reset():
    class Breaks(gym.Wrapper):
        def step(self, action):
            raise RuntimeError("broken below the estimator")

    env = CLOEWrapper(Breaks(gym.make("F16Lateral-v0")), case="E")
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="broken below"):
        env.step(np.zeros(2))
