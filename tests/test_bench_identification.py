"""Tests of benchmarks.bench_identification: scoring in closed form, the CRB's data alignment
against the RK4 model, reference flights with a known answer, and the printed tables."""

import re

import numpy as np
import pytest

from benchmarks import bench_identification as bi
from benchmarks.harness import run_episode
from estimators import CLOEWrapper
from f16_env.dynamics import rk4_step
from f16_env.model import G_SIGN_DEFAULT, THETA_TRUE

P = THETA_TRUE.shape[0]


def test_score_estimate_closed_form():
    crb = 0.05 * np.abs(THETA_TRUE)  # 5 %: nothing tight yet
    k = np.where(np.arange(P) < 11, 2.9, 3.1)  # half inside 3 CRB-sigma, half outside
    sign = np.where(np.arange(P) % 2 == 0, 1.0, -1.0)
    theta_hat = THETA_TRUE + sign * k * crb
    std = np.where(np.arange(P) % 2 == 0, crb, 2.0 * crb)  # even: 3.1 sigma is outside 3 std
    s = bi.score_estimate(theta_hat, std, crb)
    assert s["frac_3crb"] == pytest.approx(0.5)
    # outside 3 std: even entries with k = 3.1, i.e. even indices >= 11 -> 12, 14, ..., 20 (5 of 22)
    assert s["frac_3std"] == pytest.approx(1.0 - 5 / P)
    assert s["std_over_crb"] == pytest.approx(1.5)  # median of 11 ones and 11 twos
    assert s["n_tight"] == 0 and s["tight_ok"]
    np.testing.assert_allclose(s["err_pct"], 5.0 * k)
    assert s["median_crb_pct"] == pytest.approx(5.0)

    crb_t = crb.copy()
    crb_t[3] = 0.015 * abs(THETA_TRUE[3])  # tight (1.5 %) ...
    th = theta_hat.copy()
    th[3] = THETA_TRUE[3] * (1 + 0.059)  # ... and within 6 %: ok
    assert bi.score_estimate(th, std, crb_t)["tight_ok"] and bi.score_estimate(th, std, crb_t)["n_tight"] == 1
    th[3] = THETA_TRUE[3] * (1 - 0.061)  # 6.1 %: not ok
    assert not bi.score_estimate(th, std, crb_t)["tight_ok"]

    crb_inf = crb.copy()
    crb_inf[0] = np.inf  # unidentified: within any number of sigmas, ratio 0
    th = THETA_TRUE + 10 * crb
    s = bi.score_estimate(th, crb, crb_inf)
    assert s["frac_3crb"] == pytest.approx(1 / P)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(theta_hat=np.zeros(3)), "`theta_hat` must have shape"),
        (dict(crb_std=np.zeros(P)), "`crb_std` must be > 0"),
        (dict(theta_true=np.zeros(P)), "`theta_true` must be a finite 1-D array without zeros"),
    ],
)
def test_score_estimate_rejects_bad_input(kwargs, match):
    args = dict(theta_hat=THETA_TRUE, theta_std=np.ones(P), crb_std=np.ones(P), theta_true=THETA_TRUE)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        bi.score_estimate(**args)


def test_flight_data_is_aligned_with_the_model():
    ep = run_episode(lambda env: CLOEWrapper(env, case="E"), env_kwargs={"noise_cov": 0.1}, seed=3, seconds=1.0)
    states, inputs = bi.flight_data(ep)
    m = ep.n_steps
    assert states.shape == (m, 4) and inputs.shape == (m, 2)
    nxt = rk4_step(states, inputs, 0.01, THETA_TRUE, G_SIGN_DEFAULT)  # the plant, batch over time
    np.testing.assert_allclose(nxt, ep.state[1:], rtol=0, atol=1e-12)
    # the other alignment (input of the step that ended at t_k) does not reproduce the flight
    wrong = rk4_step(states, ep.applied_action[:m], 0.01, THETA_TRUE, G_SIGN_DEFAULT)
    assert np.max(np.abs(wrong - ep.state[1:])) > 1e-6
    res = bi.crb_of_episode(ep)
    assert res.n_samples == m and res.std.shape == (P + 4,)
    assert res.names[-4:] == ("x0_beta", "x0_phi", "x0_p_s", "x0_r_s")


def test_frozen_truth_scores_perfectly_and_beats_zero_start():
    truth = bi.measure(0, seconds=5.0, training=False, theta0=THETA_TRUE)
    zero = bi.measure(0, seconds=5.0)
    np.testing.assert_array_equal(truth["theta_hat"], THETA_TRUE)
    assert truth["frac_3crb"] == 1.0 and truth["median_err_pct"] == 0.0 and truth["tight_ok"]
    assert zero["frac_3crb"] < truth["frac_3crb"]
    assert zero["median_err_pct"] > 1.0
    for r in (truth, zero):
        assert not r["terminated"] and r["n_steps"] == 500
        assert np.all(np.isfinite(r["theta_std"])) and np.all(r["theta_std"] > 0)
        assert np.all(r["crb_std"] > 0)
        assert np.isnan(r["chi2_z"]) and np.isnan(r["refine_cost"])
    # time to converge of the flight-determined parameters: none on 5 s; the truth at once on 20 s
    assert truth["n_tight"] == 0 and np.isnan(truth["t_converge_s"])
    longer = bi.measure(0, seconds=20.0, training=False, theta0=THETA_TRUE)
    assert longer["n_tight"] >= 1 and longer["t_converge_s"] == 0.0


def test_configurations_share_the_recursive_flight():
    (a,) = bi.run_configuration("a", [1], seconds=20.0)
    (b,) = bi.run_configuration("b", [1], seconds=20.0)
    assert a["n_steps"] == b["n_steps"] == 2000
    assert a["attenuation"] == b["attenuation"] and a["n_guard"] == b["n_guard"]
    np.testing.assert_array_equal(a["crb_std"], b["crb_std"])  # same true flight, same CRB
    assert np.isnan(a["chi2_z"]) and np.isfinite(b["chi2_z"]) and b["refine_cost"] > 0
    # the diagnostic fit started at the truth: only with a refinement; its gap is the cost difference
    assert np.isnan(a["cost_gap"]) and np.isnan(a["truth_fit_cost"])
    assert b["cost_gap"] == pytest.approx(b["refine_cost"] - b["truth_fit_cost"])
    assert 0.0 < b["truth_fit_cost"] < np.inf and 0.0 <= b["truth_fit_frac_3crb"] <= 1.0
    for r in (a, b):
        assert 0.0 <= r["frac_3crb"] <= 1.0 and 0.0 <= r["frac_3std"] <= 1.0
        assert 0.0 < r["std_over_crb"] < np.inf and 0.0 <= r["attenuation"] < 1.0
        assert np.isnan(r["t_converge_s"]) or 0.0 <= r["t_converge_s"] <= 20.0
    with pytest.raises(ValueError, match="`key` must be one of"):
        bi.run_configuration("c", [0])


def test_main_quick_tables_and_verdicts(capsys):
    bi.main(["--quick"])
    out = capsys.readouterr().out
    assert out.count("| seed | in3CRB |") == 2
    for key in ("a", "b"):
        section = out.split(f"## ({key})")[1].split("\n## ")[0]
        rows = [line.split("|")[1:-1] for line in section.splitlines() if re.match(r"^\| \d+ \|", line)]
        assert [int(r[0]) for r in rows] == [0, 1]
        frac = np.array([[float(r[1]), float(r[4])] for r in rows])
        assert np.all((frac >= 0) & (frac <= 1))
        assert section.count("**median / count**") == 1
        verdicts = re.findall(rf"^- \({key}\) (.*?): \*\*(met|partly met|not met)\*\* on (\d+)/2 seeds", out, re.M)
        assert len(verdicts) == 5
        # the verdict's count agrees with the table's rows
        assert int(verdicts[0][2]) == int(np.sum(frac[:, 0] >= 0.9))
        assert int(verdicts[2][2]) == int(np.sum(frac[:, 1] >= 0.9))
    assert "recursive flights of (a) and (b) are identical" in out
    assert out.count("| chi2 z | gap to truth fit |") == 1  # table (b) only
    assert re.search(r"^- \(b\) diagnostic: the refined fit's cost above the truth-started fit's .* on \d+/2 seeds", out, re.M)
    assert "(a) diagnostic" not in out


def test_main_rejects_a_bad_noise_level():
    with pytest.raises(SystemExit):
        bi.main(["--quick", "--noise", "0"])
