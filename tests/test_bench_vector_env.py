"""``f16-cloe bench vector-env``: a smoke run, and the kernel share it reports."""

import csv
import json

from benchmarks import bench_vector_env as bench
from f16_env.simulation import PARALLEL_MIN_ROWS, KernelChooser


def test_the_benchmark_runs_and_reports_the_parallel_share(tmp_path, capsys):
    n = PARALLEL_MIN_ROWS
    assert bench.main(["--sizes", "16", str(n), "--env-steps", str(40 * n), "--repeats", "1", "--out", str(tmp_path / "vec")]) == 0
    out = capsys.readouterr().out
    assert "F16 steps on the parallel kernel" in out
    rows = json.loads((tmp_path / "vec.json").read_text())["rows"]
    small, large = rows
    assert small["parallel_shares"] == [0.0]  # below PARALLEL_MIN_ROWS the serial kernel always runs
    share = large["parallel_shares"][0]
    assert large["steps"] == 40 and 0.0 <= share <= 1.0 and (share * 40) % 1 == 0  # a count of the 40 timed steps
    assert all(rate > 0 for row in rows for rate in row["f16_rates"] + row["cartpole_rates"])
    with (tmp_path / "vec.csv").open() as f:
        assert [r["num_envs"] for r in csv.DictReader(f)] == ["16", str(n)]


def test_the_share_counts_the_timed_steps_only(monkeypatch):
    def always_parallel(self, n_rows):
        self.picks[True] += 1
        return True

    monkeypatch.setattr(KernelChooser, "choose", always_parallel)
    rate, share = bench.measure("F16Lateral-v0", PARALLEL_MIN_ROWS, 20, seed=0)
    assert rate > 0 and share == 1.0  # 20 of the 20 timed steps, not the 10 warm-up steps too
    assert bench.measure("CartPole-v1", 16, 20, seed=0)[1] is None
