"""The throughput benchmark builds and steps every configuration (the timings are not tested)."""

import numpy as np

from benchmarks import speed


def test_every_configuration_steps_and_the_python_only_variant_matches_the_contract():
    configs = speed.configurations()
    assert "F16Lateral-v0 (raw)" in configs and any("skipped" in name for name in configs)
    for name, factory in configs.items():
        assert speed.measure(factory, 30) > 0, name
    # the diagnostic variant keeps the wrapper's contract; only the estimate does not move
    env = speed._python_only_cloe(speed.gym.make("F16Lateral-v0"))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert set(info) >= {"x_hat", "theta_hat", "theta_std", "error", "pe_level", "tau"}
    np.testing.assert_array_equal(info["theta_hat"], env.estimator.theta0)  # the estimator never stepped


def test_only_that_matches_nothing_is_an_error():
    import pytest

    with pytest.raises(SystemExit):
        speed.main(["--steps", "10", "--repeats", "1", "--only", "no such configuration"])


def test_closed_loop_configurations_fly_the_lqr_and_stay_up():
    configs = speed.closed_loop_configurations()
    assert any("global" in name for name in configs)
    for name, factory in configs.items():
        assert speed.measure_closed_loop(factory, 300) > 0, name
    env = configs["CLOEWrapper(case E, identify='global')"]()
    from agents.lqr import LQRPolicy

    policy = LQRPolicy(action_limits=env.unwrapped.action_limits)
    _, info = env.reset(seed=0)
    for _ in range(1000):  # 10 s under the LQR: the aircraft stays in the envelope (a fixed action loses it)
        _, _, terminated, _, info = env.step(policy(info["x_hat"], info["reference"]))
        assert not terminated
