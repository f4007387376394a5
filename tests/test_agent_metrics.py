"""Tracking metrics: checked on hand-made flights and on the seed's LQR flight."""
import numpy as np
import pytest

from agents.metrics import settled_mask, summarise, tracking_metrics
from benchmarks.main_cli import fly_lqr_episode


def test_settled_mask_on_a_square_wave_and_other_references():
    t = np.arange(0, 20.0, 0.01)
    square = np.where((t // 5) % 2 == 0, 1.0, -1.0)
    mask = settled_mask(square)
    # holds start at 0, 5, 10, 15 s (the first step from 0 to 1 is at t=0: no onset inside)
    expected = ((t % 5) >= 2.5)
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_array_equal(settled_mask(np.zeros(10)), np.arange(10) >= 5)  # one hold
    with pytest.raises(ValueError, match="`roll_reference`"):
        settled_mask(np.zeros((3, 2)))


def test_tracking_metrics_by_hand():
    n = 11
    state = np.zeros((n, 4))
    ref = np.zeros((n, 4))
    state[:, 1] = 0.1  # a constant roll error of 0.1 rad
    u = np.zeros((n, 2))
    u[1:, 0] = np.where(np.arange(1, n) % 2, 21.5, -21.5)  # the aileron bangs between its limits
    m = tracking_metrics(state, ref, u, [21.5, 30.0])
    assert m["roll_rmse"] == pytest.approx(0.1) and m["roll_rmse_settled"] == pytest.approx(0.1)
    assert m["roll_offset_settled"] == pytest.approx(0.1) and m["roll_jitter_settled"] == pytest.approx(0.0, abs=1e-12)
    assert m["aileron_rate_rms_deg"] == pytest.approx(43.0) and m["rudder_rate_rms_deg"] == 0.0
    assert m["surface_rate_rms_deg"] == pytest.approx(43.0 / np.sqrt(2))
    assert m["saturation_fraction"] == pytest.approx(0.5)  # aileron always, rudder never


def test_settled_error_splits_into_each_holds_offset_and_a_jitter():
    t = np.arange(0, 20.0, 0.01)
    ref = np.zeros((t.size, 4))
    ref[:, 1] = np.where((t // 5) % 2 == 0, 1.0, -1.0)
    offsets = np.array([-0.3, 0.1, -0.2, 0.05])  # one steady offset per 5 s hold
    wiggle = 0.02 * np.where(np.arange(t.size) % 2, 1.0, -1.0)  # +-0.02 about it, every other step
    state = ref.copy()
    state[:, 1] += offsets[(t // 5).astype(int)] + wiggle
    m = tracking_metrics(state, ref, np.zeros((t.size, 2)), [21.5, 30.0])
    assert m["roll_offset_settled"] == pytest.approx(np.sqrt(np.mean(offsets**2)), rel=1e-3)
    assert m["roll_jitter_settled"] == pytest.approx(0.02, rel=1e-2)
    assert m["roll_offset_settled"] ** 2 + m["roll_jitter_settled"] ** 2 == pytest.approx(m["roll_rmse_settled"] ** 2)


def test_metrics_tell_the_seeds_lqr_on_state_from_on_measurement():
    # the figures: roll RMSE 0.614 on the true state, 0.617 on z (whole flight, 100 s);
    # the settled RMSE and the surface activity separate them
    on_x = fly_lqr_episode(seconds=100, seed=0, on="state")
    on_z = fly_lqr_episode(seconds=100, seed=0, on="measurement")
    mx = tracking_metrics(on_x["state"], on_x["reference"], on_x["applied_action"], [21.5, 30.0])
    mz = tracking_metrics(on_z["state"], on_z["reference"], on_z["applied_action"], [21.5, 30.0])
    assert mx["roll_rmse"] == pytest.approx(0.614, abs=0.002)
    assert abs(mz["roll_rmse"] - mx["roll_rmse"]) < 0.02
    assert mz["roll_rmse_settled"] > 1.3 * mx["roll_rmse_settled"]
    assert mz["surface_rate_rms_deg"] > 10 * mx["surface_rate_rms_deg"]
    assert mz["saturation_fraction"] > 0.3 > mx["saturation_fraction"]


def test_summarise():
    flights = [{"seed": 1, "return": 1.0, "terminated": False, "roll_rmse": 0.2, "reason": ""},
               {"seed": 2, "return": 3.0, "terminated": True, "roll_rmse": float("nan"), "reason": "x"}]
    s = summarise(flights)
    assert s["mean_return"] == 2.0 and s["std_return"] == 1.0 and s["terminated_fraction"] == 0.5
    assert s["roll_rmse"] == pytest.approx(0.2) and "seed" not in s and s["n_flights"] == 2
    with pytest.raises(ValueError, match="`flights`"):
        summarise([])
