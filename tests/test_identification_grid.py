"""Tests of the identification grid (issue #11): the scoring functions on hand-made cases with a
known answer, the identifiable directions against the inverse of the Fisher matrix, the CRB's data
alignment, the per-cell aggregation, and the ``--quick`` grid (CSV, report, resume)."""

import re

import math

import numpy as np
import pytest

from benchmarks import bench_identification as bi
from benchmarks import identification_grid as grid
from benchmarks.harness import run_episode
from estimators import CLOEWrapper
from estimators.crb import identifiable_directions
from estimators.metrics import GAUSSIAN_COVERAGE, calibration_within_std, determined_within_crb, directions_within_crb
from f16_env.model import THETA_TRUE

P = THETA_TRUE.shape[0]


# ---- scoring functions ---------------------------------------------------------------------------
def test_calibration_of_a_hand_made_estimate():
    crb = np.where(np.arange(P) < 12, 0.1, 0.5) * np.abs(THETA_TRUE)  # 12 determined (10 %), 10 not (50 %)
    std = 2.0 * crb
    k = np.array([0.5, 0.5, 0.5, 1.4, 1.4, 1.4, 2.5, 2.5, 2.5, 3.5, 3.5, 3.5] + [10.0] * 10)  # errors in theta_std
    sign = np.where(np.arange(P) % 2 == 0, 1.0, -1.0)
    theta_hat = THETA_TRUE + sign * k * std
    cal = calibration_within_std(theta_hat, std, crb, THETA_TRUE)
    assert cal["n_determined"] == 12
    assert cal["n_within"] == (3, 6, 9)  # the undetermined ones, far outside, do not count
    assert cal["within"] == pytest.approx((0.25, 0.5, 0.75))
    assert cal["std_over_crb_median"] == pytest.approx(2.0)
    # in CRB-sigma the same errors are 1, 2.8, 5, 7: within 3 CRB-sigma 6 of 12
    det = determined_within_crb(theta_hat, crb, THETA_TRUE)
    assert det["n_determined"] == 12 and det["within_3crb"] == pytest.approx(0.5)
    none = calibration_within_std(theta_hat, std, np.full(P, np.inf), THETA_TRUE)
    assert none["n_determined"] == 0 and all(np.isnan(none["within"])) and np.isnan(none["std_over_crb_median"])


def test_calibration_of_gaussian_draws_is_68_95_99_7():
    rng = np.random.default_rng(0)
    std = 0.05 * np.abs(THETA_TRUE)
    counts, n = np.zeros(3), 0
    for _ in range(2000):  # 44000 draws: the binomial sd of a fraction is <= 0.0024
        theta_hat = THETA_TRUE + std * rng.standard_normal(P)
        cal = calibration_within_std(theta_hat, std, std, THETA_TRUE)
        counts += cal["n_within"]
        n += cal["n_determined"]
        assert cal["std_over_crb_median"] == pytest.approx(1.0)
    assert n == 2000 * P
    np.testing.assert_allclose(counts / n, GAUSSIAN_COVERAGE, atol=0.008)
    lo, hi = zip(*grid.CALIBRATION_BANDS)
    assert np.all(counts / n >= lo) and np.all(counts / n <= hi)  # a calibrated estimate meets the bands


def test_calibration_rejects_bad_shapes():
    with pytest.raises(ValueError, match="`theta_std` must have the shape of `theta_true`"):
        calibration_within_std(THETA_TRUE, np.ones(3), np.ones(P), THETA_TRUE)
    with pytest.raises(ValueError, match="`theta_true` must be a finite 1-D array with no zero entry"):
        calibration_within_std(THETA_TRUE, np.ones(P), np.ones(P), np.zeros(P))


def _fisher_with_nuisance(rng, p=5, n=2):
    a = rng.standard_normal((40, p + n)) * np.array([30.0, 10.0, 3.0, 0.5, 0.01, 5.0, 5.0])
    return a.T @ a


def test_identifiable_directions_are_the_eigenvectors_of_the_marginal_crb():
    rng = np.random.default_rng(1)
    theta = np.array([2.0, -0.5, 1.0, 3.0, -4.0])
    fisher = _fisher_with_nuisance(rng)
    rel_std, v = identifiable_directions(fisher, theta)
    # independently: the parameter block of inv(fisher), in relative coordinates
    cov = np.linalg.inv(fisher)[:5, :5] / np.outer(np.abs(theta), np.abs(theta))
    np.testing.assert_allclose(rel_std, np.sqrt(np.sort(np.linalg.eigvalsh(cov))), rtol=1e-9)
    np.testing.assert_allclose(v.T @ cov @ v, np.diag(rel_std**2), atol=1e-12 * rel_std.max() ** 2)
    np.testing.assert_allclose(v.T @ v, np.eye(5), atol=1e-12)
    assert np.all(np.diff(rel_std) >= 0)
    # a parameter the data never see: an unidentified direction (inf), along its axis
    f = np.zeros((7, 7))
    f[:4, :4] = fisher[:4, :4]
    f[5:, 5:] = np.eye(2)
    s, d = identifiable_directions(f, theta)
    assert np.isinf(s[-1]) and np.all(np.isfinite(s[:-1])) and abs(d[4, -1]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="`fisher` must be a finite square array"):
        identifiable_directions(np.eye(3), theta)


def test_directions_within_crb_counts_the_projected_error():
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    s = np.array([0.01, 0.1, 0.25, 0.5])  # three determined directions (< 30 %)
    true = np.array([1.0, -2.0, 0.5, 4.0])
    for k, expected in (([2.9, -2.9, 2.9, 100.0], 1.0), ([3.1, 2.9, -2.9, 0.0], 2 / 3), ([3.1, 3.1, 3.1, 0.0], 0.0)):
        rel_err = q @ (np.array(k) * s)  # known projections k_j s_j on the directions
        theta_hat = true + rel_err * np.abs(true)
        r = directions_within_crb(theta_hat, true, s, q)
        assert r["n_directions"] == 3 and r["within"] == pytest.approx(expected)
    with pytest.raises(ValueError, match="`directions` must have shape"):
        directions_within_crb(true, true, s, q[:, :3])


# ---- the flight's CRB and score ----------------------------------------------------------------
@pytest.fixture(scope="module")
def short_flight():
    return run_episode(lambda env: CLOEWrapper(env, case="E"), env_kwargs={"noise_cov": 0.1}, seed=3, seconds=8.0)


def test_crb_up_to_uses_the_data_up_to_k(short_flight):
    ep = short_flight
    n = ep.n_steps
    # bench_identification's CRB uses x_0 .. x_{T-1}: the same as the data up to entry T - 1
    np.testing.assert_allclose(grid.crb_up_to(ep, n - 1, noise_cov=0.1).std, bi.crb_of_episode(ep, noise_cov=0.1).std, rtol=1e-10)
    assert grid.crb_up_to(ep, n, noise_cov=0.1).n_samples == n + 1
    early, late = grid.crb_up_to(ep, n // 2, noise_cov=0.1), grid.crb_up_to(ep, n, noise_cov=0.1)
    assert np.all(late.std[:P] <= early.std[:P] * (1 + 1e-9))  # more data, no wider bound
    with pytest.raises(ValueError, match=r"`k` must be in \[1, 800\]"):
        grid.crb_up_to(ep, n + 1, noise_cov=0.1)


def test_score_at_agrees_with_the_metrics(short_flight):
    ep = short_flight
    k = ep.n_steps
    crb = grid.crb_up_to(ep, k, noise_cov=0.1)
    s = grid.score_at(ep, k, crb)
    det = determined_within_crb(ep.theta_hat[k], crb.std[:P], THETA_TRUE)
    assert s["n_determined"] == det["n_determined"] >= 1
    assert s["frac_3crb"] == det["within_3crb"] == s["n_within_3crb"] / s["n_determined"]
    cal = calibration_within_std(ep.theta_hat[k], ep.theta_std[k], crb.std[:P], THETA_TRUE)
    assert (s["n_within_1std"], s["n_within_2std"], s["n_within_3std"]) == cal["n_within"]
    assert 0 <= s["n_dir_within_3"] <= s["n_directions"] <= P
    assert np.isnan(s["t_conv_3crb_s"]) or 0.0 <= s["t_conv_3crb_s"] <= ep.time[k]
    np.testing.assert_array_equal(s["theta_hat"], ep.theta_hat[k])


def test_reference_kwargs_and_bad_times():
    draws = [grid.reference_kwargs("sine", s) for s in range(10)]
    assert draws == [grid.reference_kwargs("sine", s) for s in range(10)]  # seeded
    assert all(0.1 <= d["frequency"] <= 0.3 and 0.3 <= d["amplitude"] <= 1.0 for d in draws)
    assert len({d["frequency"] for d in draws}) == 10
    assert grid.reference_kwargs("doublet", 4) == {}
    with pytest.raises(ValueError, match="`score_times` must be in"):
        grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(2.0,))


# ---- aggregation ----------------------------------------------------------------------------------
def _row(frac, *, lost=False, scored=True, n_det=10, within=(7, 9, 10), tight_ok=True, ratio=1.0, t_s=100.0, n_steps=10000):
    crb = np.where(np.arange(P) < n_det, 0.1, 0.5) * np.abs(THETA_TRUE)
    return {
        "reference": "square", "noise_cov": 0.1, "seed": 0, "seconds": 100.0, "t_s": t_s, "lost": lost, "scored": scored, "n_steps": n_steps,
        "n_determined": n_det if scored else 0, "n_tight": 1 if scored else 0, "frac_3crb": frac, "tight_ok": tight_ok, "n_within_1std": within[0],
        "n_within_2std": within[1], "n_within_3std": within[2], "std_over_crb": ratio, "n_directions": 4, "n_dir_within_3": 3,
        "t_conv_tight_s": 30.0, "t_conv_3crb_s": float("nan"), "n_guard": 0, "crb_median_pct": 40.0, "step_max_us": 300.0,
        "code": "abc", "step_p999_us": 200.0, "step_median_us": 100.0, "step_cpu_max_us": 250.0, "step_cpu_p999_us": 150.0, "theta_std": ratio * crb, "crb_std": crb,
    }  # fmt: skip


def test_cell_summary_pools_and_counts_lost_flights_as_failures():
    rows = [_row(1.0), _row(0.9, ratio=2.0), _row(0.5), _row(float("nan"), lost=True, scored=False, within=(0, 0, 0), n_steps=5000),
            _row(0.95, lost=True)]  # lost at the last step: scored, but fails  # fmt: skip
    s = grid.cell_summary(rows)
    assert s["runs"] == 5 and s["n_pass"] == 2 and s["pass_fraction"] == pytest.approx(0.4)
    assert s["median_frac"] == pytest.approx(0.925)  # over the 4 scored rows
    assert s["calibration"] == pytest.approx((28 / 40, 36 / 40, 40 / 40))
    assert s["std_over_crb"] == pytest.approx(1.0)  # 30 ratios of 1, 10 of 2
    assert s["n_tight_ok"] == 3 and s["lost"] == 2 and s["dir_within"] == pytest.approx(0.75)
    assert s["never_crit"] == 4 and s["t_conv_tight"] == pytest.approx(30.0) and s["never_tight"] == 0 and s["with_tight"] == 4
    lines = grid.grid_verdicts(rows, t_s=100.0, n_planned=10)
    assert "partial grid" in lines[0]
    assert re.search(r"in >= 90 % of all runs: \*\*not met\*\* \(2/5 = 0.40", lines[1])
    assert "**met** (0.700 / 0.900 / 1.000" in lines[4]
    assert "no lost flight: **not met** (2/5" in lines[7]
    assert "no env step over 1 ms, wall time: **met** (max 300 us" in lines[8] and "CPU time (without the time the process was descheduled): **met** (max 250 us" in lines[8]


# ---- the quick grid --------------------------------------------------------------------------------
def test_quick_grid_writes_csv_and_report_and_resumes(tmp_path, capsys):
    out = tmp_path / "grid"
    bi.main(["--grid", "--quick", "--out", str(out)])
    log = capsys.readouterr().out
    assert "0 of 2 runs already" in log and "[2/2]" in log
    rows = grid.read_rows(out / "grid.csv")
    assert len(rows) == 4  # square and sine x 1 noise x 1 seed x 2 scoring times
    assert {(r["reference"], r["t_s"]) for r in rows} == {(a, t) for a in ("square", "sine") for t in (2.5, 5.0)}
    for r in rows:
        assert r["scored"] and not r["lost"] and r["n_steps"] == 500 and r["theta_hat"].shape == (P,)
        assert r["step_max_us"] >= r["step_p999_us"] >= r["step_median_us"] > 0
        assert r["step_cpu_max_us"] >= r["step_cpu_p999_us"] > 0
        recomputed = determined_within_crb(r["theta_hat"], r["crb_std"], THETA_TRUE)
        assert recomputed["n_determined"] == r["n_determined"]
    assert rows[-1]["reference_kwargs"].startswith("frequency=")
    report = (out / "report.md").read_text()
    assert report.count("| square | 0.1 | 1 |") == 2 and report.count("| sine | 0.1 | 1 |") == 2
    assert "Runs finished: 2/2" in report and "## Verdicts" in report
    assert len(re.findall(r"\*\*(?:met|not met)\*\*", report)) == 8

    (out / "report.md").unlink()
    bi.main(["--grid", "--quick", "--out", str(out), "--report-only"])  # the report again, from the CSV alone
    tables = lambda text: [line for line in text.splitlines() if line.startswith("|")]  # noqa: E731
    assert tables((out / "report.md").read_text()) == tables(report)
    capsys.readouterr()

    before = (out / "grid.csv").read_bytes()
    bi.main(["--grid", "--quick", "--out", str(out)])
    assert "2 of 2 runs already" in capsys.readouterr().out
    assert (out / "grid.csv").read_bytes() == before  # nothing flown again

    # a run cut short: one of its rows and a torn line; the re-run flies that run only
    lines = before.decode().splitlines(keepends=True)
    sine_rows = [i for i, line in enumerate(lines) if line.startswith("sine,")]
    kept = [line for i, line in enumerate(lines) if i != sine_rows[-1]]
    (out / "grid.csv").write_text("".join(kept) + "sine,0.1,0,5.0,5.0,freq")
    assert len(grid.read_rows(out / "grid.csv")) == 3
    bi.main(["--grid", "--quick", "--out", str(out)])
    assert "1 of 2 runs already" in capsys.readouterr().out
    again = grid.read_rows(out / "grid.csv")
    assert len(again) == 4
    square = [r for r in again if r["reference"] == "square"]
    assert [r["flight_wall_s"] for r in square] == [r["flight_wall_s"] for r in rows if r["reference"] == "square"]


def test_a_lost_flight_is_scored_until_it_ends(monkeypatch):
    import dataclasses

    real = grid.run_episode

    def lost_after_1s(make, *, env_kwargs, seed, seconds):  # the aircraft "leaves the envelope" at 1 s
        ep = real(make, env_kwargs=env_kwargs, seed=seed, seconds=1.0)
        return dataclasses.replace(ep, terminated=True, reason="test: |beta| > 1 rad")

    monkeypatch.setattr(grid, "run_episode", lost_after_1s)
    early, end = grid.fly_run("doublet", 0.5, 1, seconds=2.0, score_times=(0.5, 2.0))
    assert early["lost"] and end["lost"] and early["n_steps"] == end["n_steps"] == 100
    assert early["scored"] and early["n_guard"] >= 0 and np.all(np.isfinite(early["crb_std"]))
    assert not end["scored"] and np.isnan(end["frac_3crb"]) and end["n_determined"] == 0 and np.all(np.isnan(end["theta_hat"]))
    assert end["step_max_us"] > 0 and end["reason"] == "test: |beta| > 1 rad"
    s = grid.cell_summary([end])
    assert s["runs"] == 1 and s["n_pass"] == 0 and s["lost"] == 1 and s["n_tight_ok"] == 0
    assert grid.cell_summary([early])["lost"] == 0  # lost after 0.5 s: scored there, not lost by then


def test_global_identification_runs_with_its_work_budget(tmp_path):
    # identify="global" with a chosen work budget: recorded per row; the first cycle at 10 s runs
    (row,) = grid.fly_run("square", 0.1, 0, seconds=12.0, score_times=(12.0,), identify="global", work_per_step=300)
    assert row["identify"] == "global" and row["work_per_step"] == 300 and row["refine_cycles"] >= 1
    (plain,) = grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,))
    assert plain["identify"] == "recursive" and plain["work_per_step"] == 0 and plain["refine_cycles"] == 0
    with pytest.raises(SystemExit):  # a work budget needs the online fit
        grid.main(["--quick", "--work-per-step", "300", "--out", str(tmp_path)])


def test_timing_repeats_keep_each_steps_least_cpu_time_and_check_the_flight_repeats(monkeypatch):
    n_steps = 100  # 1 s flights
    cpu_us = np.round(np.random.default_rng(0).uniform(100.0, 900.0, (3, n_steps)), 3)  # a known CPU time per flight and step, whole ns
    cpu_us[1, 7] = 5000.0  # a host interruption in the second flight only
    calls = []

    def fake_thread_time_ns():  # the timer reads it twice a step: before and after
        pair, end = divmod(len(calls), 2)
        calls.append(1)
        flight, step = divmod(pair, n_steps)
        return int(1e9 * pair + (round(cpu_us[flight, step] * 1e3) if end else 0))

    monkeypatch.setattr(grid.time, "thread_time_ns", fake_thread_time_ns)
    (row,) = grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,), timing_repeats=3)
    assert len(calls) == 2 * 3 * n_steps
    least = cpu_us.min(axis=0)
    assert row["timing_repeats"] == 3 and row["step_cost_max_us"] == pytest.approx(least.max())
    assert row["step_cost_p999_us"] == pytest.approx(np.percentile(least, 99.9))
    assert row["step_cpu_max_us"] == pytest.approx(cpu_us[0].max())  # one flight's figures: the first's
    monkeypatch.undo()
    (once,) = grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,))
    assert once["timing_repeats"] == 1 and once["step_cost_max_us"] == once["step_cpu_max_us"]
    np.testing.assert_array_equal(row["theta_hat"], once["theta_hat"])  # the estimates do not depend on the repeats
    with pytest.raises(ValueError, match="timing_repeats"):
        grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,), timing_repeats=0)
    with pytest.raises(SystemExit):
        grid.main(["--quick", "--timing-repeats", "0"])
    import dataclasses

    real, flights = grid.run_episode, []

    def drifting(make, **kwargs):  # the second flight ends elsewhere: not the same work
        ep = real(make, **kwargs)
        flights.append(1)
        return ep if len(flights) == 1 else dataclasses.replace(ep, theta_hat=ep.theta_hat + 1e-9)

    monkeypatch.setattr(grid, "run_episode", drifting)
    with pytest.raises(RuntimeError, match="not deterministic"):
        grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,), timing_repeats=2)


def test_the_step_cost_verdict_counts_the_timed_flights_only():
    mark = lambda ok: "met" if ok else "not met"  # noqa: E731
    timed = [{"timing_repeats": 3, "step_cost_max_us": v, "step_cost_p999_us": v / 2} for v in (400.0, 1200.0)]
    verdict = grid._step_cost_verdict(timed + [{"timing_repeats": 1, "step_cost_max_us": 5000.0, "step_cost_p999_us": 1.0}], mark)
    assert ": not met (1/2 flights with a step over 1 ms; slowest step 1200 us" in verdict
    assert "least CPU time of 3 flights" in verdict and "left out: 1 of 3 flights, timed once" in verdict
    assert ": met (0/1" in grid._step_cost_verdict(timed[:1], mark)
    assert "not measured" in grid._step_cost_verdict([{"timing_repeats": 1}], mark)


def test_a_grid_csv_from_before_the_timing_columns_reads_as_flown_once(tmp_path):
    (row,) = grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,))
    new = ("timing_repeats", "step_cost_p999_us", "step_cost_max_us", "probe_work_us", "probe_cpu_p999_us", "probe_cpu_max_us")
    old_fields = {k: v for k, v in grid.FIELDS.items() if k not in new}
    from benchmarks.csv_rows import write_csv

    row["code"] = "abc"  # run_grid adds it
    write_csv(tmp_path / "grid.csv", [{k: row[k] for k in old_fields}], old_fields)
    (back,) = grid.read_rows(tmp_path / "grid.csv")
    assert back["timing_repeats"] == 1 and math.isnan(back["step_cost_max_us"]) and back["step_cpu_max_us"] == pytest.approx(row["step_cpu_max_us"])
    assert math.isnan(back["probe_cpu_max_us"]) and "not measured" in grid._host_probe_line([back])  # no probe then


def test_resuming_a_folder_with_another_configuration_flies_it(tmp_path, monkeypatch):
    # the resume key holds the estimator's configuration: a recursive run does not stand in for a global one
    flown, probed = [], []

    def fake_fly(reference, noise_cov, seed, *, seconds, score_times, identify="recursive", work_per_step=None, load_min_determined=0,
                 guard_threshold=None, timing_repeats=1, host_probe=False):  # fmt: skip
        probed.append(host_probe)
        guard = grid._effective_guard(identify, guard_threshold)
        flown.append((identify, grid._effective_work(identify, work_per_step)) + ((load_min_determined,) if load_min_determined else ())
                     + ((guard,) if guard != grid.GUARD_THRESHOLD and identify == "global" else ()))  # fmt: skip
        row = {f: grid._BLANK[kind]() for f, kind in grid.FIELDS.items()}
        row.update(reference=reference, noise_cov=noise_cov, seed=seed, seconds=seconds, t_s=score_times[0], scored=False,
                   identify=identify, work_per_step=grid._effective_work(identify, work_per_step), load_min_determined=load_min_determined,
                   guard_threshold=guard)  # fmt: skip
        return [row]

    monkeypatch.setattr(grid, "fly_run", fake_fly)
    monkeypatch.setattr(grid, "_warm_up", lambda identify="recursive": None)
    kw = dict(references=("square",), noise_levels=(0.1,), seeds=(0,), seconds=1.0, score_times=(1.0,), log=lambda s: None)
    grid.run_grid(tmp_path, **kw)
    grid.run_grid(tmp_path, **kw)  # the same configuration: nothing to fly
    grid.run_grid(tmp_path, identify="global", **kw)
    grid.run_grid(tmp_path, identify="global", work_per_step=grid.WORK_PER_STEP, **kw)  # the default, named: done
    grid.run_grid(tmp_path, identify="global", work_per_step=300, **kw)
    grid.run_grid(tmp_path, identify="global", load_min_determined=5, **kw)  # another loading gate: flown too
    grid.run_grid(tmp_path, identify="global", guard_threshold=grid.GUARD_THRESHOLD, **kw)  # the default guard, named: done
    grid.run_grid(tmp_path, identify="global", guard_threshold=math.inf, **kw)  # no guard: flown
    assert flown == [("recursive", 0), ("global", grid.WORK_PER_STEP), ("global", 300), ("global", grid.WORK_PER_STEP, 5),
                     ("global", grid.WORK_PER_STEP, math.inf)]  # fmt: skip
    assert len(grid.read_rows(tmp_path / "grid.csv")) == 5
    assert not any(probed)
    grid.run_grid(tmp_path / "probed", host_probe=True, **kw)  # the flag reaches the flight
    assert probed[-1] is True


def test_the_host_probe_flies_a_constant_work_flight_at_the_flights_median_step():
    (row,) = grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,), host_probe=True)
    assert row["probe_work_us"] > 0 and row["probe_cpu_max_us"] >= row["probe_cpu_p999_us"] > 0
    (plain,) = grid.fly_run("square", 0.1, 0, seconds=1.0, score_times=(1.0,))
    assert math.isnan(plain["probe_work_us"]) and math.isnan(plain["probe_cpu_max_us"])
    np.testing.assert_array_equal(row["theta_hat"], plain["theta_hat"])  # the probe flies after the flight: the same estimates
    rows = [{"probe_work_us": 300.0, "probe_cpu_max_us": v, "probe_cpu_p999_us": 400.0, "step_cpu_max_us": s}
            for v, s in ((500.0, 1500.0), (1100.0, 1200.0), (600.0, 700.0))]  # fmt: skip
    line = grid._host_probe_line(rows + [{"probe_cpu_max_us": math.nan, "step_cpu_max_us": 5000.0}])
    assert "1/3 of them with a step over 1 ms" in line and "against 2/3 of the flights themselves" in line and "slowest 1100 us" in line
    assert "left out: 1 of 4 flights, not probed" in line
    assert "not measured" in grid._host_probe_line([plain])
