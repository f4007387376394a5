"""Excitation designed for information (estimators.input_design): the signal, the flights, the criterion, the searches."""
import copy
import json

import numpy as np
import pytest

from estimators.excitation import PRBS, MultiSine, design as design_signal
from estimators.input_design import (
    DesignResult,
    ShapedMultiSine,
    at_rms,
    design,
    evaluate_excitation,
    information_cost,
    pooled_rms,
    simulate_flights,
    tune_prbs,
)
from f16_env.dynamics import rk4_step
from f16_env.model import ACTION_LIMITS_DEG, K_SEED, THETA_TRUE
from f16_env.references import make_reference


def test_shaped_multisine_meets_its_rms_and_follows_its_band_gains():
    sig = ShapedMultiSine(band_gains=[[1.0, 0.0], [0.0, 2.0]], rms=1.5, f_min=0.1, f_max=2.0, period=20.0)
    assert pooled_rms(sig, seconds=20.0) == pytest.approx(1.5, rel=1e-9)
    edge = np.sqrt(0.1 * 2.0)  # the two log bands meet at the geometric mean
    omega, channel, gain = sig.lines
    freq = omega / (2 * np.pi)
    assert np.all(gain[(channel == 0) & (freq >= edge)] == 0) and np.all(gain[(channel == 0) & (freq < edge)] > 0)
    assert np.all(gain[(channel == 1) & (freq < edge)] == 0) and np.all(gain[(channel == 1) & (freq >= edge)] > 0)
    flat = ShapedMultiSine(band_gains=np.ones((2, 3)), rms=1.0, f_min=0.1, f_max=3.0, period=10.0)
    assert np.all(flat.crest_factor() < 2.5)  # Schroeder phases: far below sqrt(2 K) of aligned phases
    shifted = copy.deepcopy(flat).reset(np.random.default_rng(0))  # a reset keeps the spectrum (a time shift)
    assert pooled_rms(shifted, seconds=10.0) == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("gains, match", [([[1.0, 1.0]], "shape"), ([[1.0], [-1.0]], ">= 0"), ([[0.0], [0.0]], "not all zero")])
def test_shaped_multisine_rejects_bad_band_gains(gains, match):
    with pytest.raises(ValueError, match=match):
        ShapedMultiSine(band_gains=gains)


def test_at_rms_scales_every_kind_of_signal():
    for sig in (MultiSine(2, amplitude=[1.0, 2.0]), PRBS(2, amplitude=[1.0, 3.0]), ShapedMultiSine(band_gains=np.ones((2, 2)), rms=5.0)):
        scaled = at_rms(sig, 0.7)
        assert pooled_rms(scaled) == pytest.approx(0.7, rel=1e-6)
    prbs = at_rms(PRBS(2, amplitude=[1.0, 3.0]), 2.0)
    assert prbs.amplitude[1] / prbs.amplitude[0] == pytest.approx(3.0)  # the channels keep their ratio
    with pytest.raises(ValueError, match="silent"):
        at_rms(MultiSine(2, amplitude=0.0), 1.0)
    with pytest.raises(ValueError, match="rms"):
        at_rms(MultiSine(2), -1.0)


def test_information_cost_counts_the_determined_parameters_at_their_median():
    crb = np.r_[np.full(10, 5.0), np.full(12, np.inf)]
    cost, n, median = information_cost(crb)
    assert (n, median) == (10, 5.0) and cost == pytest.approx((10 * 5.0 + 12 * 30.0) / 22)
    assert information_cost(np.full(22, 40.0))[0] == 30.0  # nothing determined: the threshold


def test_simulated_flight_is_the_env_flown_by_the_lqr_on_the_true_state():
    """Noise-free, tau off: the batched model flight equals a plain RK4 loop of u = clip(-K (x - x_d))."""
    flights = simulate_flights(None, seeds=(3,), noise_cov=0.0, seconds=5.0, feedback_noise=0.0)
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.05, 0.05, 4)[None]
    ref = make_reference("square")
    ref.reset(rng)
    limits = np.asarray(ACTION_LIMITS_DEG)
    for k in range(500):
        np.testing.assert_allclose(flights.states[0, k], x[0], atol=1e-12)
        u = np.clip(-(x - ref(k * 0.01)) @ K_SEED.T / limits, -1, 1) * limits
        np.testing.assert_allclose(flights.inputs[0, k], u[0], atol=1e-12)
        x = rk4_step(x, u, 0.01, THETA_TRUE, -1.0)
    assert not flights.lost[0] and flights.n_steps[0] == 500


def test_simulated_tau_is_added_to_the_clipped_command():
    sig = PRBS(2, amplitude=[2.0, 1.0], clock_period=0.1)
    flights = simulate_flights(sig, seeds=(0,), noise_cov=0.0, seconds=3.0, feedback_noise=0.0)
    limits = np.asarray(ACTION_LIMITS_DEG)
    command = np.clip(-(flights.states[0] - flights.reference[0]) @ K_SEED.T / limits, -1, 1) * limits
    tau = flights.inputs[0] - command
    unclipped = np.all(np.abs(flights.inputs[0]) < limits, axis=1)
    assert unclipped.mean() > 0.5
    np.testing.assert_allclose(np.abs(tau[unclipped]), np.broadcast_to([2.0, 1.0], tau[unclipped].shape), atol=1e-9)


def test_a_flight_that_leaves_the_envelope_is_lost_and_costs_infinity():
    score = evaluate_excitation(None, seeds=(0,), seconds=5.0, gain=-np.asarray(K_SEED), feedback_noise=0.0)  # positive feedback
    assert score.n_lost == 1 and score.cost == np.inf


def test_excitation_adds_information_on_a_denoised_loop():
    off = evaluate_excitation(None, seeds=(1000, 1001), seconds=50.0)
    tau = evaluate_excitation(MultiSine(2, amplitude=3.0, f_min=0.1, f_max=3.0, period=10.0), seeds=(1000, 1001), seconds=50.0)
    assert tau.cost < off.cost and tau.rms_deg == pytest.approx(1.567, abs=0.01) and off.rms_deg == 0.0


def test_design_is_deterministic_admissible_and_no_worse_than_its_start(tmp_path):
    kwargs = {"budget_rms_deg": 1.5, "max_evaluations": 4, "seconds": 10.0, "seeds": (1000,)}
    a, b = design(**kwargs), design(**kwargs)
    assert a.parameters == b.parameters and a.score == b.score
    assert a.n_evaluations == 4 and len(a.history) == 4
    assert a.score.cost <= a.history[0][1]  # the flat start
    assert pooled_rms(a.excitation, seconds=100.0) == pytest.approx(1.5, rel=1e-9)  # over its 100 s period
    assert a.score.roll_rmse_settled <= 1.1 * a.baseline.roll_rmse_settled
    path = tmp_path / "d.json"
    path.write_text(json.dumps(a.parameters))
    rebuilt = DesignResult.build(json.loads(path.read_text()))
    t = np.linspace(0, 10, 1001)
    np.testing.assert_allclose(rebuilt(t), a.excitation(t), atol=1e-12)
    assert isinstance(design_signal(**kwargs), ShapedMultiSine)  # estimators.excitation.design


def test_tuned_prbs_keeps_the_budget_and_reports_no_admissible_signal_clearly():
    res = tune_prbs(budget_rms_deg=1.0, clock_periods=(0.5,), aileron_shares=(0.5,), seconds=10.0, seeds=(1000,))
    assert res.parameters["kind"] == "prbs" and pooled_rms(res.excitation, seconds=10.0) == pytest.approx(1.0, rel=1e-6)
    with pytest.raises(RuntimeError, match="no candidate met the constraints"):
        tune_prbs(budget_rms_deg=15.0, clock_periods=(2.0,), aileron_shares=(0.5,), seconds=10.0, seeds=(1000,), tracking_tolerance=0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"budget_rms_deg": 0.0}, "budget_rms_deg"), ({"budget_rms_deg": 1.0, "tracking_tolerance": -1.0}, "tracking_tolerance"),
     ({"budget_rms_deg": 1.0, "n_bands": 0}, "n_bands"), ({"budget_rms_deg": 1.0, "max_evaluations": 0}, "max_evaluations")],
)  # fmt: skip
def test_design_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        design(**kwargs)


def test_simulate_flights_rejects_bad_arguments():
    with pytest.raises(ValueError, match="seeds"):
        simulate_flights(None, seeds=())
    with pytest.raises(ValueError, match="dim 2"):
        simulate_flights(MultiSine(4), seconds=1.0)
    with pytest.raises(ValueError, match="feedback_noise"):
        simulate_flights(None, seconds=1.0, feedback_noise=2.0)
    with pytest.raises(ValueError, match="gain"):
        simulate_flights(None, seconds=1.0, gain=np.zeros((4, 2)))


def test_the_cloe_loop_is_the_harness_flight_of_cloe_under_the_seeds_lqr():
    """fly_cloe_flights against benchmarks.harness.run_episode (the study's own flight path)."""
    import copy as _copy

    from benchmarks.harness import run_episode
    from estimators import CLOEWrapper
    from estimators.input_design import fly_cloe_flights

    sig = PRBS(2, amplitude=[2.0, 1.0], clock_period=0.1)
    flights = fly_cloe_flights(sig, seeds=(4,), seconds=2.0, noise_cov=0.1)
    ep = run_episode(lambda env: CLOEWrapper(env, case="E", excitation=_copy.deepcopy(sig)), env_kwargs={"noise_cov": 0.1}, seed=4, seconds=2.0)
    np.testing.assert_array_equal(flights.states[0], ep.state)
    np.testing.assert_array_equal(flights.inputs[0, :-1], ep.applied_action[1:])
    np.testing.assert_array_equal(flights.reference[0], ep.reference)
    with pytest.raises(ValueError, match="`loop` must be"):
        evaluate_excitation(None, seconds=1.0, loop="wind_tunnel")
