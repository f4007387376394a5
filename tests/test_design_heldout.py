"""``f16-cloe bench design-heldout``: the study's signals on more held-out seeds."""

import json
import math

import numpy as np
import pytest

from benchmarks import design_heldout as bench
from benchmarks.study import DESIGN_SLICE_SEEDS, SEARCH_SEEDS, read_rows
from estimators.input_design import pooled_rms


def _row(signal, seed, cost, lost=False, noise=0.5, amplitude=3.0):
    return {"excitation": signal, "seed": seed, "noise": noise, "info_cost": cost, "lost": lost, "amplitude_deg": 0.0 if signal == "off" else amplitude}


def test_compare_pairs_by_seed_and_scores_a_lost_flight_the_worst():
    costs = {  # seed -> D.1 of designed, tuned_prbs, tuned_multisine, multisine, off
        30: (20.0, 21.0, 19.0, 22.0, 20.0),
        31: (20.0, 22.0, 21.0, 23.0, 21.0),
        32: (20.0, 19.0, 21.0, 21.0, 21.0),
    }
    rows = [_row(s, seed, c) for seed, values in costs.items() for s, c in zip(bench.SIGNALS, values)]
    rows.append(_row("designed", 33, 30.0))
    rows += [_row(s, 33, 10.0, lost=True) for s in bench.SIGNALS[1:]]  # lost: worse than any D.1
    rows += [_row(s, 34, 1.0, lost=True) for s in bench.SIGNALS]  # every signal lost: ties
    rows.append(_row("designed", 35, 1.0))  # a seed not every signal flew: left out
    rows.append(_row("designed", 30, 1.0, noise=0.1))  # another noise level: left out
    rows.append(_row("designed", 31, 100.0, amplitude=6.0))  # another budget: left out (it would lose seed 31 to every signal)
    c = bench.compare(rows, 0.5)
    assert c["n_seeds"] == 5
    assert c["signals"]["designed"]["median"] == 20.0 and c["signals"]["designed"]["lost"] == 1
    assert c["signals"]["tuned_prbs"]["median"] == 22.0 and c["signals"]["tuned_prbs"]["lost"] == 2
    prbs, off = c["against"]["tuned_prbs"], c["against"]["off"]
    assert (prbs["wins"], prbs["ties"]) == (3, 1)  # seeds 30, 31, 33 won; 32 lost; 34 a tie
    assert prbs["p_sign"] == pytest.approx(0.3125)  # P(X >= 3), X ~ Binomial(4, 1/2)
    assert prbs["median_diff"] == 1.0  # other - designed: +1, +2, -1, +inf, 0
    assert (off["wins"], off["ties"]) == (3, 2)  # seed 30 is a tie (20 = 20), so is 34
    assert c["against"]["tuned_multisine"]["wins"] == 3  # seed 30 lost (19 < 20)
    assert bench.compare(rows, 0.5, seeds=[30, 31])["n_seeds"] == 2  # only the seeds asked for


def test_holm_adjusts_step_down():
    assert bench.holm([0.01, 0.04, 0.03, 0.5]) == pytest.approx([0.04, 0.09, 0.09, 0.5])
    assert bench.holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])  # 2 x 0.8 capped at 1, then monotone


def test_a_short_run_flies_every_signal_resumes_and_keeps_other_rows(tmp_path):
    lines = []
    (c,) = bench.run(tmp_path, noise_levels=(0.1,), seeds=(20, 21), seconds=12.0, log=lines.append)
    rows = read_rows(tmp_path / "rows.csv")
    assert sorted({(r["excitation"], r["seed"]) for r in rows}) == sorted((s, k) for s in bench.SIGNALS for k in (20, 21))
    assert c["n_seeds"] == 2 and set(c["signals"]) == set(bench.SIGNALS)
    assert all(math.isfinite(c["signals"][s]["median"]) or c["signals"][s]["lost"] for s in bench.SIGNALS)
    report = (tmp_path / "report.md").read_text()
    assert "| 0.1 | 2 |" in report and "Holm" in report
    assert set(json.loads((tmp_path / "designs.json").read_text())["0.1"]) == {"designed", "tuned_prbs", "tuned_multisine"}
    lines.clear()
    bench.run(tmp_path, noise_levels=(0.1,), seeds=(20, 21), seconds=12.0, log=lines.append)
    assert lines == [f"10 of 10 flights already in {tmp_path / 'rows.csv'}; flying 0 (local, 1 worker(s))"]
    bench.run(tmp_path, noise_levels=(0.1,), seeds=(22,), seconds=6.0, log=lines.append)  # another length: flown beside
    rows = read_rows(tmp_path / "rows.csv")
    assert len(rows) == 15 and sum(r["seconds"] == 12.0 for r in rows) == 10  # the 12 s rows kept


def test_bad_arguments_are_named(tmp_path):
    for seeds in ((SEARCH_SEEDS[0],), (DESIGN_SLICE_SEEDS[0],), ()):
        with pytest.raises(ValueError, match="seeds"):
            bench.plan((0.1,), seeds)
    with pytest.raises(ValueError, match="designs_path"):
        bench.run(tmp_path, noise_levels=(0.1,), seeds=(20,), designs_path=tmp_path / "none.json")
    with pytest.raises(ValueError, match="designs_path"):
        bench.run(tmp_path, noise_levels=(0.3,), seeds=(20,))  # the study designed nothing at R = 0.3
    quick = json.loads(bench.DEFAULT_DESIGNS.read_text())
    for record in quick["0.1"].values():
        record["quick"] = True
    (tmp_path / "quick.json").write_text(json.dumps(quick))
    with pytest.raises(ValueError, match="designs_path"):  # a --quick study's searches are no design
        bench.run(tmp_path / "q", noise_levels=(0.1,), seeds=(20,), designs_path=tmp_path / "quick.json")
    other = json.loads(bench.DEFAULT_DESIGNS.read_text())
    other["0.1"]["designed"]["parameters"]["f_max"] = 4.0
    (tmp_path / "other.json").write_text(json.dumps(other))
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "designs.json").write_text(json.dumps({"0.1": {n: other["0.1"][n] for n in ("designed", "tuned_prbs", "tuned_multisine")}}))
    with pytest.raises(ValueError, match="designs_path"):  # the folder flew other signals
        bench.run(tmp_path / "o", noise_levels=(0.1,), seeds=(20,))
    with pytest.raises(SystemExit):
        bench.main(["--seeds", "30", "20", "--out", str(tmp_path)])
    assert np.isfinite(bench.holm([0.2])[0])


def test_another_budget_searches_its_signals_and_compares_at_that_budget(tmp_path, monkeypatch):
    from benchmarks import study

    found = json.loads(bench.DEFAULT_DESIGNS.read_text())["0.1"]
    searched = []

    def fake_search(args):  # the study's signal shapes, recorded as searched at the asked budget (a real search takes minutes)
        name, noise, quick, amplitude = args
        searched.append((name, noise, quick, amplitude))
        return {**found[name], "budget_rms_deg": study.budget_rms_deg(amplitude), "quick": quick, "loop": study.DESIGN_LOOP}

    monkeypatch.setattr(study, "_search", fake_search)
    with pytest.raises(ValueError, match="amplitude_deg"):  # the repository's signals were searched at 3 deg
        bench.run(tmp_path / "no", noise_levels=(0.1,), seeds=(20,), amplitude_deg=6.0, seconds=6.0)
    (c,) = bench.run(tmp_path, noise_levels=(0.1,), seeds=(20,), amplitude_deg=6.0, search=True, seconds=6.0, log=lambda line: None)
    assert sorted(searched) == sorted((name, 0.1, False, 6.0) for name in study.DESIGNED)
    rows = read_rows(tmp_path / "rows.csv")
    assert sorted((r["excitation"], r["amplitude_deg"]) for r in rows) == sorted((s, 0.0 if s == "off" else 6.0) for s in bench.SIGNALS)
    designed = next(r for r in rows if r["excitation"] == "designed")
    assert designed["tau_rms_deg"] > 1.5 * study.budget_rms_deg(3.0)  # flown at the larger budget (6 s of it)
    designs = json.loads((tmp_path / "search" / "designs.json").read_text())
    tau = study.make_excitation("designed", 6.0, "input", designs, 0.1)
    assert pooled_rms(tau, seconds=study.SECONDS) == pytest.approx(study.budget_rms_deg(6.0))
    assert c["n_seeds"] == 1 and c["amplitude_deg"] == 6.0
    assert bench.compare(rows, 0.1)["n_seeds"] == 0  # nothing flew at 3 deg
    assert "3.134 deg pooled RMS" in (tmp_path / "report.md").read_text()
    searched.clear()
    bench.run(tmp_path, noise_levels=(0.1,), seeds=(20,), amplitude_deg=6.0, search=True, seconds=6.0, log=lambda line: None)
    assert searched == []  # resumed: the searches are on disk
    with pytest.raises(ValueError, match="another budget"):
        bench.run(tmp_path, noise_levels=(0.1,), seeds=(20,), amplitude_deg=12.0, search=True, seconds=6.0, log=lambda line: None)
    with pytest.raises(ValueError, match="amplitude_deg"):
        bench.plan((0.1,), (20,), amplitude_deg=0.0)
    with pytest.raises(ValueError, match="designs_path.*search"):
        bench.run(tmp_path / "both", noise_levels=(0.1,), seeds=(20,), designs_path=bench.DEFAULT_DESIGNS, search=True)
