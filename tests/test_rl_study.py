"""The RL study: its plan, its statistics, and a smoke run that resumes without re-running."""
import json

import numpy as np
import pytest

from benchmarks.rl_study import BUDGETS, bootstrap_ci, iqm, plan, read_results, run_study


def test_plan_covers_the_issue_s_grid():
    runs = plan("full")
    count = lambda **kw: sum(all(getattr(r, k) == v for k, v in kw.items()) for r in runs)  # noqa: E731
    for obs in ("raw", "stack", "cloe", "oracle"):
        assert count(algo="ppo", obs=obs, noise=0.1) == 5
    assert count(algo="recurrent_ppo", obs="raw") == 5
    for obs in ("lowpass", "ekf", "joint_ekf", "cloe_notau", "cloe_theta", "cloe_theta_cold", "cloe_global", "oracle_theta"):
        assert count(algo="ppo", obs=obs, noise=0.1) == 3
    for noise in (0.01, 0.5):
        for obs in ("raw", "cloe"):
            assert count(algo="ppo", obs=obs, noise=noise) == 3
        assert count(algo="ppo", obs="oracle", noise=noise) == 0  # R does not reach the oracle
        for obs in ("raw", "cloe", "oracle"):
            assert count(algo="lqr", obs=obs, noise=noise) == 1
            assert count(algo="lqr_care", obs=obs, noise=noise) == 1
    for obs in ("cloe_theta", "cloe_global", "oracle_theta"):  # the certainty-equivalence LQR reads theta
        assert count(algo="lqr_adaptive", obs=obs, noise=0.1) == 1 and count(algo="lqr_adaptive", obs=obs) == 1
    assert count(algo="lqr_adaptive") == 3
    assert len({r.key for r in runs}) == len(runs)
    assert {r.timesteps for r in runs if r.algo.startswith("lqr")} == {0}
    assert {r.timesteps for r in runs if not r.algo.startswith("lqr")} == {BUDGETS["full"].timesteps}
    more = plan("full", other_seeds=6, only=["ppo:cloe_theta", "ppo:cloe"])
    assert sorted(r.seed for r in more if r.obs == "cloe_theta") == list(range(6))
    assert sorted(r.seed for r in more if r.obs == "cloe" and r.noise == 0.1) == list(range(5))  # the main sources keep theirs
    with pytest.raises(ValueError, match="`other_seeds` must be a positive integer"):
        plan("full", other_seeds=0)
    with pytest.raises(ValueError, match="`budget` must be one of"):
        plan("huge")


def test_plan_extends_seeds_and_keeps_only_some_agents():
    full = plan("full")
    more = plan("full", main_seeds=10)
    assert {r.key for r in full} < {r.key for r in more}  # an extension: every finished run is kept
    some = plan("full", main_seeds=10, only=["ppo:stack", "recurrent_ppo:raw"])
    assert sorted({r.seed for r in some}) == list(range(10)) and {(r.algo, r.obs) for r in some} == {("ppo", "stack"), ("recurrent_ppo", "raw")}
    assert all(r.noise == 0.1 for r in some)  # neither is in the noise sweep
    with pytest.raises(ValueError, match="`only` entries \\['sac:raw'\\] name no run"):
        plan("full", only=["sac:raw"])
    with pytest.raises(ValueError, match="`main_seeds` must be a positive integer"):
        plan("full", main_seeds=0)


def test_iqm_and_bootstrap_against_scipy():
    from scipy.stats import trim_mean

    rng = np.random.default_rng(0)
    for n in (3, 4, 5, 8, 20):
        x = rng.normal(size=n)
        assert iqm(x) == pytest.approx(trim_mean(x, 0.25))  # rliable's definition
    assert iqm([0.0, 1.0, 2.0, 3.0, 100.0]) == pytest.approx(2.0)  # robust to the outlier
    assert iqm([0.0, 1.0, 5.0]) == pytest.approx(2.0)  # three runs: nothing is cut
    assert np.isnan(iqm([np.nan]))
    small, large = rng.normal(size=20), rng.normal(size=320)
    lo, hi = bootstrap_ci(small)
    assert lo < iqm(small) < hi
    lo_l, hi_l = bootstrap_ci(large)
    assert 2.5 < (hi - lo) / (hi_l - lo_l) < 6.5  # the interval shrinks like 1/sqrt(n): 4x for 16x the runs
    assert bootstrap_ci([1.0, 1.0, 1.0]) == (1.0, 1.0)


def test_a_failed_run_is_reported_not_raised_in_its_worker(tmp_path):
    """One failed run must not stop the study's others: the worker returns it as an error."""
    from benchmarks import rl_study
    from benchmarks.task_pool import run_tasks

    bad = rl_study.RunSpec(algo="ppo", obs="no_such_source", noise=0.1, seed=0, timesteps=64)
    [(_, (row, error))] = list(run_tasks(rl_study._worker_task, [(bad, str(tmp_path), "smoke", False, {}, {})], in_process=False))
    assert row is None and error.startswith("ppo_no_such_source_R0.1_s0: ") and "no_such_source" in error[30:]


def test_smoke_study_writes_its_outputs_and_resumes(tmp_path):
    rows = run_study(budget="smoke", out=tmp_path, workers=2, progress=False)
    assert len(rows) == len(plan("smoke"))
    report = (tmp_path / "report.md").read_text()
    assert "## R = 0.1 I" in report and "| ppo | cloe |" in report and "| recurrent_ppo | raw |" in report
    assert (tmp_path / "learning_curves.png").stat().st_size > 0
    for r in rows:
        assert np.isfinite(r["mean_return"]) and np.isfinite(r["roll_rmse_settled"])
    # a fixed controller on an estimator source is scored warm (its own warm-up) and cold, as PPO is
    fixed = {(r["algo"], r["obs"]): r for r in rows if r["algo"].startswith("lqr") and r["noise"] == 0.1}
    for key in [("lqr", "cloe"), ("lqr_care", "cloe"), ("lqr_adaptive", "cloe_theta")]:
        assert np.isfinite(fixed[key]["cold_mean_return"]), key
    assert fixed[("lqr_adaptive", "cloe_theta")]["cold_mean_return"] != fixed[("lqr_adaptive", "cloe_theta")]["mean_return"]
    assert not np.isfinite(fixed[("lqr", "raw")]["cold_mean_return"]) and not np.isfinite(fixed[("lqr", "oracle")]["cold_mean_return"])
    # an interrupted study: drop the last finished row; the re-run completes it, adds no duplicate
    with open(tmp_path / "results.csv") as fh:
        lines = fh.readlines()
    (tmp_path / "results.csv").write_text("".join(lines[:-1]))
    again = run_study(budget="smoke", out=tmp_path, workers=1, progress=False)
    assert len(again) == len(rows)
    keys = [(r["algo"], r["obs"], r["noise"], r["seed"]) for r in read_results(tmp_path / "results.csv")]
    assert len(set(keys)) == len(keys)
    # re-scoring one source from its saved models replaces its row, trains nothing
    mtime = (tmp_path / "runs" / "ppo_cloe_theta_R0.1_s0" / "model.zip").stat().st_mtime
    def adaptive():
        return [(r["mean_return"], r["wall_s"]) for r in read_results(tmp_path / "results.csv")
                if r["algo"] == "lqr_adaptive" and r["obs"] == "cloe_theta"]  # fmt: skip

    before = adaptive()
    again = run_study(budget="smoke", out=tmp_path, workers=1, progress=False, reevaluate=["cloe_theta"])
    assert len(again) == len(rows) and sum(r["obs"] == "cloe_theta" and r["algo"] == "ppo" for r in again) == 1
    # the fixed controller's row is kept as it was (not flown again: its wall_s would differ)
    assert len(before) == 1 and adaptive() == before
    assert (tmp_path / "runs" / "ppo_cloe_theta_R0.1_s0" / "model.zip").stat().st_mtime == mtime
    with pytest.raises(ValueError, match="another budget"):
        run_study(budget="full", out=tmp_path, workers=1, progress=False)
    with pytest.raises(ValueError, match="`workers`"):
        run_study(budget="smoke", out=tmp_path, workers=0)


def test_plan_keeps_only_some_noise_levels():
    some = plan("full", only=["ppo:cloe", "lqr:cloe"], noise=[0.1])
    assert {r.noise for r in some} == {0.1} and {(r.algo, r.obs) for r in some} == {("ppo", "cloe"), ("lqr", "cloe")}
    assert sum(r.algo == "ppo" for r in some) == 5  # the sweep's runs at 0.01 and 0.5 are gone
    with pytest.raises(ValueError, match=r"`noise` levels \[0.2\] name no run"):
        plan("full", noise=[0.2])


def test_plan_and_study_take_a_training_budget(tmp_path):
    """--timesteps: every trained run gets it, the LQR none; the folder pins it."""
    runs = plan("full", timesteps=300_000, only=["ppo:cloe", "lqr:cloe"], noise=[0.1])
    assert {r.timesteps for r in runs if r.algo == "ppo"} == {300_000} and {r.timesteps for r in runs if r.algo == "lqr"} == {0}
    for bad in (0, -5, 1.5, True):
        with pytest.raises(ValueError, match="`timesteps` must be a positive integer"):
            plan("full", timesteps=bad)
    only = dict(only=["lqr:oracle"], noise=[0.1], workers=1, progress=False)
    run_study(budget="smoke", out=tmp_path, timesteps=256, **only)
    assert json.loads((tmp_path / "study.json").read_text())["timesteps"] == 256
    assert "256 steps per run" in (tmp_path / "report.md").read_text()
    run_study(budget="smoke", out=tmp_path, timesteps=256, **only)  # the same budget: continues
    with pytest.raises(ValueError, match="holds a study of 256 training steps per run, not 128"):
        run_study(budget="smoke", out=tmp_path, **only)


def test_study_hyperparams_reach_the_trained_runs_and_pin_the_folder(tmp_path):
    """--hyperparams: the YAML entry is overridden in the run (its run.json), the folder keeps it."""
    only = dict(only=["ppo:raw"], noise=[0.1], workers=1, progress=False)
    run_study(budget="smoke", out=tmp_path, hyperparams={"gamma": 0.9}, **only)
    run = json.loads((tmp_path / "runs" / "ppo_raw_R0.1_s0" / "run.json").read_text())
    assert run["hyperparams"]["gamma"] == 0.9 and run["hyperparams"]["n_steps"] == BUDGETS["smoke"].hyperparams["n_steps"]
    assert json.loads((tmp_path / "study.json").read_text())["hyperparams"] == {"gamma": 0.9}
    assert '"gamma": 0.9' in (tmp_path / "report.md").read_text()
    with pytest.raises(ValueError, match="holds a study with hyperparams"):
        run_study(budget="smoke", out=tmp_path, **only)
    with pytest.raises(ValueError, match="must not set n_timesteps"):
        run_study(budget="smoke", out=tmp_path / "other", hyperparams={"n_timesteps": 10}, **only)


def test_study_env_kwargs_reach_every_run_and_pin_the_folder(tmp_path):
    """A study under another reward: the LQR's return changes, the folder remembers the arguments."""
    from benchmarks.rl_study import check_env_kwargs, main

    only = dict(only=["lqr:oracle"], noise=[0.1], workers=1, progress=False)
    [plain] = run_study(budget="smoke", out=tmp_path / "plain", **only)
    [rated] = run_study(budget="smoke", out=tmp_path / "rated", env_kwargs={"action_rate_cost": 5.0}, **only)
    assert rated["mean_return"] < plain["mean_return"]  # the LQR moves its surfaces: the rate is charged
    assert rated["roll_rmse"] == plain["roll_rmse"]  # the same flight, only its reward differs
    assert '"action_rate_cost": 5.0' in (tmp_path / "rated" / "report.md").read_text()
    with pytest.raises(ValueError, match="holds a study with env_kwargs"):
        run_study(budget="smoke", out=tmp_path / "rated", **only)
    with pytest.raises(ValueError, match="must not set noise_cov"):
        check_env_kwargs({"noise_cov": 0.5})
    with pytest.raises(ValueError, match="`action_rate_cost` must be"):
        check_env_kwargs({"action_rate_cost": -1.0})
    with pytest.raises(ValueError, match="unexpected keyword argument 'bogus'"):
        check_env_kwargs({"bogus": 1})
    assert main(["--budget", "smoke", "--out", str(tmp_path / "bad"), "--env-kwargs", "action_rate_cost"]) == 2


def test_probability_of_improvement_is_the_mann_whitney_fraction():
    from scipy.stats import mannwhitneyu

    from benchmarks.rl_study import improvement_table, probability_of_improvement

    rng = np.random.default_rng(1)
    x, y = rng.normal(1.0, 1.0, 12), rng.normal(0.0, 1.0, 9)
    p, lo, hi = probability_of_improvement(x, y)
    assert p == pytest.approx(mannwhitneyu(x, y).statistic / (x.size * y.size))
    assert lo < p < hi and lo > 0.5  # a clear improvement: the interval is above a coin toss
    assert probability_of_improvement([1.0, 2.0], [1.0, 2.0])[0] == 0.5  # ties count a half
    assert probability_of_improvement([5.0, 6.0, 7.0], [1.0, 2.0])[:2] == (1.0, 1.0)
    p_same, lo_same, hi_same = probability_of_improvement(y, y[::-1])
    assert p_same == 0.5 and lo_same < 0.5 < hi_same
    assert np.isnan(probability_of_improvement([np.nan], [1.0])[0])
    rows = [{"algo": a, "obs": o, "noise": 0.1, "mean_return": v} for a, o, vals in
            (("ppo", "cloe", (9.0, 8.0)), ("ppo", "stack", (1.0, 2.0)), ("lqr", "cloe", (5.0,))) for v in vals]
    table = "\n".join(improvement_table(rows))
    assert "| ppo on stack | 2 / 2 | 1.00 |" in table and "lqr" not in table.split("|---|")[-1]
    assert improvement_table([r for r in rows if r["obs"] != "cloe"]) == []


def test_run_outcomes_tell_crashes_from_slack_policies():
    from benchmarks.rl_study import outcome_table, run_outcome

    def row(seed, terminated, settled, algo="ppo", obs="cloe"):
        return {"algo": algo, "obs": obs, "noise": 0.1, "seed": float(seed), "terminated_fraction": terminated, "roll_rmse_settled": settled}

    rows = [row(0, 0.0, 0.1), row(1, 0.0, 2.5), row(2, 0.9, 2.0), row(3, 0.5, 0.1), row(4, 0.4, 0.6), row(0, 0.0, 0.1, algo="lqr")]
    assert [run_outcome(r) for r in rows[:5]] == ["tracks", "slack", "crash", "crash", "slack"]
    table = outcome_table(rows)
    assert "| 0.1 | ppo | cloe | 5 | 1 | 2 (1, 4) | 2 (2, 3) |" in table
    assert not any("lqr" in line for line in table)  # the fixed references are not trained runs
    assert outcome_table([rows[-1]]) == []
