"""``f16-cloe bench design-heldout``: the study's signals on more held-out seeds."""

import pytest

from benchmarks import design_heldout as bench
from benchmarks.study import SEARCH_SEEDS


def test_a_short_run_flies_every_signal_resumes_and_compares(tmp_path):
    lines = []
    comparisons = bench.run(tmp_path, noise_levels=(0.1,), seeds=(20, 21), seconds=12.0, log=lines.append)
    rows = bench.read_rows(tmp_path / "rows.csv")
    assert sorted({(r["excitation"], r["seed"]) for r in rows}) == sorted((s, k) for s in bench.SIGNALS for k in (20, 21))
    (c,) = comparisons
    assert c["n_seeds"] == 2 and set(c["signals"]) == set(bench.SIGNALS)
    for other, a in c["against"].items():  # the wins are the seeds where the designed signal's D.1 is lower
        cost = {(r["excitation"], r["seed"]): r["info_cost"] for r in rows}
        assert a["wins"] == sum(cost["designed", k] < cost[other, k] for k in (20, 21))
        assert 0.0 <= a["p_sign"] <= 1.0
    report = (tmp_path / "report.md").read_text()
    assert "| 0.1 | 2 |" in report and "designed against" in report
    lines.clear()
    bench.run(tmp_path, noise_levels=(0.1,), seeds=(20, 21), seconds=12.0, log=lines.append)
    assert lines[0].startswith("10 of 10 flights already") and len(lines) == 1  # nothing flown again


def test_bad_arguments_are_named(tmp_path):
    with pytest.raises(ValueError, match="seeds"):
        bench.plan((0.1,), (SEARCH_SEEDS[0],))
    with pytest.raises(ValueError, match="designs_path"):
        bench.run(tmp_path, noise_levels=(0.1,), seeds=(20,), designs_path=tmp_path / "none.json")
    with pytest.raises(ValueError, match="designs_path"):
        bench.run(tmp_path, noise_levels=(0.3,), seeds=(20,))  # the study designed nothing at R = 0.3
    with pytest.raises(SystemExit):
        bench.main(["--seeds", "30", "20", "--out", str(tmp_path)])
