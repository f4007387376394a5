"""``f16-cloe bench vector-env``: a smoke run, and the kernel share it reports."""

import csv
import json

from benchmarks import bench_vector_env as bench
from f16_env.simulation import PARALLEL_MIN_ROWS


def test_the_benchmark_runs_and_reports_the_parallel_share(tmp_path, capsys):
    n = PARALLEL_MIN_ROWS
    assert bench.main(["--sizes", "16", str(n), "--env-steps", str(40 * n), "--repeats", "1", "--out", str(tmp_path / "vec")]) == 0
    out = capsys.readouterr().out
    assert "F16 steps on the parallel kernel" in out
    rows = json.loads((tmp_path / "vec.json").read_text())["rows"]
    small, large = rows
    assert small["parallel_shares"] == [0.0]  # below PARALLEL_MIN_ROWS the serial kernel always runs
    assert 0.0 <= large["parallel_shares"][0] <= 1.0 and large["steps"] == 40
    assert all(rate > 0 for row in rows for rate in row["f16_rates"] + row["cartpole_rates"])
    with (tmp_path / "vec.csv").open() as f:
        assert [r["num_envs"] for r in csv.DictReader(f)] == ["16", str(n)]
