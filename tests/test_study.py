"""f16-cloe study: the plan, the runs' scores, resuming, the backends (local processes and Ray), the CLI."""
import dataclasses
import json
import math
import os

import numpy as np
import pytest

from agents.lqr import effective_input_matrix
from benchmarks import study
from benchmarks.study import FIELDS, StudyRun, controller_gain, fly_study_run, make_excitation, plan, read_rows, run_study
from benchmarks.task_pool import run_tasks
from estimators.input_design import pooled_rms
from f16_env.model import A_MATRIX, K_SEED


def _run(**changes):
    base = StudyRun("lqr", "x_hat", "cloe", "E", "multisine", 3.0, "input", 0.1, 0)
    return dataclasses.replace(base, **changes)


def test_the_plan_covers_every_slice_once_in_seed_order():
    runs = plan()
    assert len(runs) == len(set(runs)) == 870
    assert [r.seed for r in runs] == sorted(r.seed for r in runs)
    seen = lambda **kw: [r for r in runs if all(getattr(r, k) == v for k, v in kw.items())]  # noqa: E731
    assert {r.controller for r in runs} == {"lqr", "lqr_care", "lqr_fast", "lqr_slow", "lqr_loose"}
    assert {r.noise for r in runs} == {0.01, 0.1, 0.5} and {r.acts_on for r in runs} == {"z", "x_hat"}
    assert {r.amplitude_deg for r in seen(controller="lqr_loose")} == {6.0}  # the largest tau
    assert {r.case for r in seen(site="measurement")} == {"A", "B", "C", "D"}
    assert len(seen(excitation="designed")) == 60 and {r.seed for r in seen(excitation="designed")} == set(range(20))
    assert {r.excitation for r in seen(controller="lqr", acts_on="z", noise=0.5)} >= {"off", "multisine", "prbs", "exp_sine"}
    assert len(seen(estimator="cloe_global")) == 30
    assert len(plan(policy=True)) == 900 and all(r.controller != "sb3" for r in plan(quick=True))
    assert len(plan(quick=True)) == 21


def test_the_care_controllers_are_stabilising_and_ordered_by_speed():
    gains = {name: controller_gain(name) for name in ("lqr_loose", "lqr_slow", "lqr_care", "lqr_fast")}
    np.testing.assert_array_equal(controller_gain("lqr"), K_SEED)
    for gain in gains.values():
        for gamma in (0.0, 1.0):  # every frozen gamma of the envelope's range
            assert np.linalg.eigvals(A_MATRIX - effective_input_matrix(gamma=gamma) @ gain).real.max() < 0
    roll_gain = [abs(g[0, 1]) for g in gains.values()]
    assert roll_gain == sorted(roll_gain)
    with pytest.raises(ValueError, match="`name` must be one of"):
        controller_gain("sb3")


def test_make_excitation_builds_each_signal_and_the_designed_at_the_budget():
    assert make_excitation("off", 0.0, "input").dim == 2
    assert make_excitation("prbs", 2.0, "measurement").amplitude[0] == pytest.approx(math.radians(2.0))
    designs = {"0.5": {"designed": {"parameters": {"kind": "prbs", "amplitude": [1.0, 1.0], "clock_period": 0.5, "order": 9}}}}
    budget = pooled_rms(make_excitation("multisine", 3.0, "input"))
    assert pooled_rms(make_excitation("designed", 3.0, "input", designs, noise=0.5)) == pytest.approx(budget, rel=1e-6)
    with pytest.raises(ValueError, match="'tuned_prbs' for R = 0.5 is not in `designs`"):
        make_excitation("tuned_prbs", 3.0, "input", designs, noise=0.5)
    with pytest.raises(ValueError, match="for R = 0.1 is not in"):  # searched at another noise level
        make_excitation("designed", 3.0, "input", designs, noise=0.1)
    with pytest.raises(ValueError, match="`site` must be"):
        make_excitation("multisine", 3.0, "wing")
    with pytest.raises(ValueError, match="`name` must be one of"):
        make_excitation("chirp", 3.0, "input")
    with pytest.raises(ValueError, match="`amplitude_deg`"):
        make_excitation("multisine", -1.0, "input")


def test_a_run_is_scored_and_repeats_exactly():
    row = fly_study_run(_run(), seconds=4.0)
    assert set(row) == set(FIELDS)
    assert 0 < row["attenuation"] < 1 and row["n_steps"] == 400 and not row["lost"]
    assert row["n_determined"] >= 0 and np.isfinite(row["info_cost"]) and row["tau_rms_deg"] > 0.5
    again = fly_study_run(_run(), seconds=4.0)
    assert {k: v for k, v in row.items() if k != "wall_s"} == pytest.approx({k: v for k, v in again.items() if k != "wall_s"}, nan_ok=True)
    on_z = fly_study_run(_run(acts_on="z"), seconds=4.0)
    assert on_z["surface_rate_rms_deg"] > 1.5 * row["surface_rate_rms_deg"]  # the LQR passes the raw noise on
    case_a = fly_study_run(_run(case="A", site="measurement", amplitude_deg=1.0), seconds=2.0)
    assert math.isnan(case_a["within_3crb"]) and math.isnan(case_a["crb_median_pct"]) and case_a["n_determined"] == 0
    off = fly_study_run(_run(excitation="off", amplitude_deg=0.0), seconds=2.0)
    assert off["tau_rms_deg"] == 0.0


def test_a_run_rejects_what_it_cannot_fly():
    with pytest.raises(ValueError, match="`acts_on`"):
        fly_study_run(_run(acts_on="state"), seconds=1.0)
    with pytest.raises(ValueError, match="`estimator`"):
        fly_study_run(_run(estimator="ekf"), seconds=1.0)
    with pytest.raises(ValueError, match="needs `policy`"):
        fly_study_run(_run(controller="sb3"), seconds=1.0)


def _tiny_plan(*, quick=False, policy=False):
    return [_run(seed=0), _run(seed=1, acts_on="z"), _run(seed=0, excitation="off", amplitude_deg=0.0)]


def test_the_study_writes_rows_as_they_arrive_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "plan", _tiny_plan)
    rows = run_study(tmp_path, quick=True, seconds=2.0, progress=False, log=lambda line: None)
    assert len(rows) == 3 and len(read_rows(tmp_path / "study.csv")) == 3
    assert (tmp_path / "report.md").exists() and (tmp_path / "designs.json").exists() and (tmp_path / "tradeoff.png").exists()
    # a run killed mid-write: the last row is cut; the study flies only that run again
    text = (tmp_path / "study.csv").read_text().splitlines()
    (tmp_path / "study.csv").write_text("\n".join(text[:-1] + [text[-1][:20]]) + "\n")
    flown = []
    rows = run_study(tmp_path, quick=True, seconds=2.0, progress=False, log=flown.append)
    assert len(rows) == 3 and "2 of 3 runs already" in flown[0]
    assert "runs" in (tmp_path / "report.md").read_text()


def test_a_rerun_at_another_flight_length_keeps_the_rows_of_the_first(tmp_path, monkeypatch):
    """study.csv loses nothing: the 2 s rows stay when a 1 s study flies into the same folder."""
    monkeypatch.setattr(study, "plan", _tiny_plan)
    run_study(tmp_path, quick=True, seconds=2.0, progress=False, log=lambda line: None)
    short = run_study(tmp_path, quick=True, seconds=1.0, progress=False, log=lambda line: None)
    assert len(short) == 3 and {r["seconds"] for r in short} == {1.0}  # the report's rows: this length only
    on_disk = read_rows(tmp_path / "study.csv")
    assert sorted(r["seconds"] for r in on_disk) == [1.0] * 3 + [2.0] * 3
    flown = []
    again = run_study(tmp_path, quick=True, seconds=2.0, progress=False, log=flown.append)
    assert len(again) == 3 and "3 of 3 runs already" in flown[0]  # the 2 s rows still count as done
    assert study.main(["--quick", "--out", str(tmp_path), "--report-only", "--seconds", "1"]) == 0
    assert "3 runs, 0 lost" in (tmp_path / "report.md").read_text()  # the 1 s rows alone, not all 6
    report = (tmp_path / "report.md").read_text()
    assert study.main(["--quick", "--out", str(tmp_path), "--report-only"]) == 2  # 12 s: no such rows; refused, not emptied
    assert (tmp_path / "report.md").read_text() == report


def test_report_only_reports_a_folder_of_one_flight_length_at_that_length(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "plan", _tiny_plan)
    run_study(tmp_path, quick=True, seconds=1.0, progress=False, log=lambda line: None)
    (tmp_path / "report.md").unlink()
    assert study.main(["--out", str(tmp_path), "--report-only"]) == 0  # neither --quick nor --seconds: its one length
    assert "3 runs, 0 lost" in (tmp_path / "report.md").read_text()


def test_a_folder_holds_one_kind_of_search(tmp_path):
    full = {"0.1": {"designed": {"parameters": {}, "quick": False, "loop": study.DESIGN_LOOP}}}
    (tmp_path / "designs.json").write_text(json.dumps(full))
    with pytest.raises(ValueError, match="out_dir.*full searches"):
        study.make_designs(tmp_path, noise_levels=(0.1,), quick=True, log=lambda line: None)
    assert json.loads((tmp_path / "designs.json").read_text()) == full  # untouched
    quick = {"0.1": {"designed": {"parameters": {}, "quick": True, "loop": study.DESIGN_LOOP}}}
    (tmp_path / "designs.json").write_text(json.dumps(quick))
    with pytest.raises(ValueError, match="out_dir.*quick searches"):
        study.make_designs(tmp_path, noise_levels=(0.1,), quick=False, log=lambda line: None)
    # a record of an older loop is stale, whatever its kind: searched again, not refused
    stale = {"0.1": {name: {"parameters": {}, "quick": False, "loop": "model"} for name in study.DESIGNED}}
    (tmp_path / "designs.json").write_text(json.dumps(stale))
    designs = study.make_designs(tmp_path, noise_levels=(0.1,), quick=True, log=lambda line: None)
    assert all(designs["0.1"][name]["quick"] and designs["0.1"][name]["loop"] == study.DESIGN_LOOP for name in study.DESIGNED)


def test_a_folder_holds_searches_at_one_budget(tmp_path):
    record = {"parameters": {}, "quick": True, "loop": study.DESIGN_LOOP, "budget_rms_deg": study.budget_rms_deg(6.0)}
    assert study.searched_as_here(record, quick=True, amplitude_deg=6.0) and not study.searched_as_here(record, quick=True)
    assert study.searched_as_here({"quick": True, "loop": study.DESIGN_LOOP}, quick=True)  # no budget recorded: the study's
    (tmp_path / "designs.json").write_text(json.dumps({"0.1": {"designed": record}}))
    with pytest.raises(ValueError, match="another budget"):
        study.make_designs(tmp_path, noise_levels=(0.1,), quick=True, log=lambda line: None)
    assert json.loads((tmp_path / "designs.json").read_text()) == {"0.1": {"designed": record}}  # untouched
    for bad in (0.0, -3.0, float("inf")):
        with pytest.raises(ValueError, match="amplitude_deg"):
            study.make_designs(tmp_path / "x", noise_levels=(0.1,), quick=True, amplitude_deg=bad)


def test_fly_missing_flies_a_run_once_and_rejects_a_bad_length(tmp_path):
    rows = study.fly_missing(tmp_path / "rows.csv", [_run(seed=0), _run(seed=0)], seconds=1.0)
    assert len(rows) == 1 and len(read_rows(tmp_path / "rows.csv")) == 1
    with pytest.raises(ValueError, match="seconds"):
        study.fly_missing(tmp_path / "rows.csv", [_run(seed=0)], seconds=0.0)


def test_the_process_pool_gives_the_rows_of_this_process(tmp_path):
    runs = [(_run(seed=s), None, 2.0, None) for s in (0, 1)]
    here = {t[0].seed: r for t, r in run_tasks(study._task, runs)}
    threads = os.environ.get("NUMBA_NUM_THREADS")
    there = {t[0].seed: r for t, r in run_tasks(study._task, runs, workers=2)}
    assert os.environ.get("NUMBA_NUM_THREADS") == threads  # the workers' one thread each is theirs, not this process's
    for seed in (0, 1):
        assert {k: v for k, v in here[seed].items() if k != "wall_s"} == pytest.approx(
            {k: v for k, v in there[seed].items() if k != "wall_s"}, nan_ok=True)


def test_the_ray_backend_runs_the_same_tasks_on_a_local_ray_instance():
    pytest.importorskip("ray")
    runs = [(_run(seed=s), None, 1.0, None) for s in (0, 1)]
    here = {t[0].seed: r["attenuation"] for t, r in run_tasks(study._task, runs)}
    there = {t[0].seed: r["attenuation"] for t, r in run_tasks(study._task, runs, workers=1, backend="ray")}
    assert there == here


def test_a_failed_task_drops_the_queued_ones(tmp_path):
    """The pool stops at the first failure: the queued tasks are not run (a re-run resumes them)."""
    import subprocess

    tasks = [["sh", "-c", "exit 3"]] + [["sh", "-c", f"sleep 0.3; mkdir {tmp_path / str(i)}"] for i in range(20)]
    with pytest.raises(subprocess.CalledProcessError):
        list(run_tasks(subprocess.check_call, tasks, workers=2))
    assert len(list(tmp_path.iterdir())) < 20


def test_one_worker_runs_in_this_process_or_in_a_single_threaded_child(monkeypatch):
    import os

    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    assert [r for _, r in run_tasks(os.getenv, ["OMP_NUM_THREADS"])] == ["7"]
    assert [r for _, r in run_tasks(os.getenv, ["OMP_NUM_THREADS"], in_process=False)] == ["1"]
    assert os.environ["OMP_NUM_THREADS"] == "7"  # the caller keeps its own


def test_run_tasks_rejects_bad_arguments():
    with pytest.raises(ValueError, match="`workers`"):
        list(run_tasks(abs, [1], workers=0))
    with pytest.raises(ValueError, match="`backend`"):
        list(run_tasks(abs, [1], backend="dask"))
    with pytest.raises(ValueError, match="`address` is for backend='ray'"):
        list(run_tasks(abs, [1], address="auto"))


def test_a_trained_agent_flies_as_a_controller(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents.training import train_agent

    train_agent(algo="ppo", source="raw", out=tmp_path / "agent", timesteps=64, seed=0,
                hyperparams={"n_steps": 32, "n_envs": 2, "batch_size": 32, "n_epochs": 1}, eval_episodes=1, eval_seconds=0.5)  # fmt: skip
    row = fly_study_run(_run(controller="sb3"), seconds=1.0, policy=str(tmp_path / "agent"))
    assert row["controller"] == "sb3" and row["n_steps"] >= 1
    by_file = fly_study_run(_run(controller="sb3"), seconds=1.0, policy=str(tmp_path / "agent" / "model.zip"))
    assert by_file["attenuation"] == row["attenuation"]  # the model file names the same run
    train_agent(algo="ppo", source="cloe_theta", out=tmp_path / "theta", timesteps=64, seed=0,
                hyperparams={"n_steps": 32, "n_envs": 2, "batch_size": 32, "n_epochs": 1}, eval_episodes=1, eval_seconds=0.5)  # fmt: skip
    with pytest.raises(ValueError, match="observes 30 entries"):
        fly_study_run(_run(controller="sb3"), seconds=1.0, policy=str(tmp_path / "theta"))


def test_the_quick_study_from_the_command_line(tmp_path, capsys):
    """``f16-cloe study --quick``: every slice once, in well under two minutes on a warm cache (not timed here)."""
    from benchmarks.main_cli import main

    assert main(["study", "--quick", "--out", str(tmp_path), "--no-progress"]) == 0
    rows = read_rows(tmp_path / "study.csv")
    assert len(rows) == len(plan(quick=True)) and not any(r["lost"] for r in rows)
    report = (tmp_path / "report.md").read_text()
    for heading in ("## Controllers", "## Excitation: spectrum", "## tau on the measurement", "## Excitation designed for information"):
        assert heading in report
    assert main(["study", "--quick", "--out", str(tmp_path), "--report-only"]) == 0
    assert main(["study", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert "`workers` must be" in capsys.readouterr().err


def test_design_with_more_draws_smoke(tmp_path):
    from benchmarks import design_draws

    cost = design_draws.main(["--quick", "--noise", "0.1", "--draws", "1", "--out", str(tmp_path)])
    assert set(cost) == {"designed_more_draws", "designed_study", "multisine"}
    assert all(c.shape == (2,) and np.all(np.isfinite(c)) for c in cost.values())
    record = json.loads((tmp_path / "design.json").read_text())
    assert record["seeds"] == [1000] and record["n_evaluations"] <= 3
    assert len((tmp_path / "rows.csv").read_text().splitlines()) == 1 + 3 * 2
