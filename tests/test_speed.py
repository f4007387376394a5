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
