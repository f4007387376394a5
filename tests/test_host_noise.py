"""``f16-cloe bench host-noise``: constant-work flights, the machine's share of a step's clock."""

import numpy as np
import pytest

from benchmarks import host_noise as bench


def test_calibrated_work_takes_about_the_time_asked_for():
    iterations = bench.calibrate(200.0)
    cpu_us = bench.constant_work_flight(iterations, 200)
    assert cpu_us.shape == (200,) and np.all(cpu_us > 0)
    assert 100.0 < np.median(cpu_us) < 600.0  # the least of 50 calibrations; a busy machine only adds time
    assert bench.calibrate(0.01) >= 1
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="work_us"):
            bench.calibrate(bad)
    with pytest.raises(ValueError, match="iterations"):
        bench.constant_work_flight(0, 10)


def test_the_summary_counts_flights_with_a_step_over_the_budget():
    assert bench.flight_summary(np.array([10.0, 20.0, 1500.0]))["steps_over_1ms"] == 1
    rows = [{"work_us": w, "flight": i, "steps": 3, "iterations": 1, "step_median_us": w, "step_p999_us": w, "step_max_us": m,
             "steps_over_1ms": int(m > 1000)} for i, (w, m) in enumerate(((20.0, 50.0), (20.0, 2500.0), (300.0, 1200.0)))]  # fmt: skip
    low, high = bench.summarise(rows)
    assert (low["work_us"], low["flights"], low["over_1ms"], low["over_2ms"], low["slowest_us"]) == (20.0, 2, 1, 1, 2500.0)
    assert (high["flights"], high["over_1ms"], high["over_2ms"]) == (1, 1, 0)
    assert "| 300 | 1 | 300 | 1 | 0 |" in bench.format_report([high], "cmd", "now")


def test_a_run_writes_rows_as_they_arrive_and_resumes(tmp_path):
    lines = []
    summary = bench.run(tmp_path, work_us=(5.0, 50.0, 5.0), flights=2, steps=30, workers=1, log=lines.append)
    assert [s["flights"] for s in summary] == [2, 2] and len(lines) == 5  # a level asked twice flies once
    assert [line.split(":")[0] for line in lines[1:]] == [f"[{n}/4] work {w} us, flight {i}" for n, (i, w) in
                                                          enumerate(((0, 5), (0, 50), (1, 5), (1, 50)), 1)]  # interleaved  # fmt: skip
    assert (tmp_path / "report.md").read_text().count("\n| ") == 3  # the header and two levels
    lines.clear()
    bench.run(tmp_path, work_us=(5.0, 50.0), flights=3, steps=30, workers=1, log=lines.append)
    assert lines[0] == f"4 flights already in {tmp_path / 'rows.csv'}; flying 2 (1 worker(s))"
    lines.clear()
    assert [s["flights"] for s in bench.run(tmp_path, work_us=(5.0,), flights=1, steps=30, log=lines.append)] == [1]  # flights 0 .. 0
    assert [s["flights"] for s in bench.run(tmp_path, work_us=(5.0,), flights=1, steps=30, report_only=True, log=lines.append)] == [3]
    assert "(report only)" in (tmp_path / "report.md").read_text()
    lines.clear()
    bench.run(tmp_path, work_us=(5.0,), flights=1, steps=20, workers=1, log=lines.append)  # another flight length: flown anew
    assert lines[0] == f"0 flights already in {tmp_path / 'rows.csv'}; flying 1 (1 worker(s))"
    with pytest.raises(ValueError, match="work_us"):
        bench.run(tmp_path, work_us=(0.0,))
    with pytest.raises(ValueError, match="flights"):
        bench.run(tmp_path, flights=0)
    with pytest.raises(SystemExit):
        bench.main(["--flights", "0", "--out", str(tmp_path)])
