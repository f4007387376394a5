"""benchmarks.accuracy (the quick run, the mismatch draw, the table) and benchmarks.cli (dispatch)."""

import numpy as np
import pytest

from benchmarks import accuracy, cli
from f16_env.model import THETA_TRUE


def test_quick_run_writes_the_table(tmp_path, capsys):
    out = tmp_path / "acc.md"
    assert accuracy.main(["--quick", "--out", str(out)]) == 0
    text = out.read_text()
    assert text in capsys.readouterr().out
    for name in list(accuracy.ESTIMATORS) + [accuracy.SMOOTHER]:
        assert f"| {name} |" in text, name
    assert "### seed (R = 0.1, square)" in text and "### theta +-10-30 %" in text
    # raw z has attenuation 1 by definition; the offline smoother with the true model is the floor
    rows = {line.split("|")[1].strip(): line.split("|")[2].strip() for line in text.splitlines() if line.startswith("| ")}
    assert rows["raw z"].startswith("1.000")


def test_benchmark_scores_are_consistent():
    res = accuracy.run_benchmark(["seed"], [0], 2.0)["seed"]
    raw = res["raw z"][0]
    assert raw["attenuation"] == pytest.approx(1.0) and not raw["lost"]
    assert res[accuracy.SMOOTHER][0]["attenuation"] < res["low-pass 3 Hz"][0]["attenuation"] < 1.0
    assert np.isfinite(res["EKF true"][0]["nees"]) and np.isnan(res["CLOE E (rpem)"][0]["nees"])
    assert np.isfinite(res["CLOE E (rpem)"][0]["theta_pct"]) and np.isnan(res["EKF true"][0]["theta_pct"])
    assert "EKF oracle" not in res  # mismatch scenarios only
    with pytest.raises(ValueError, match="`scenarios` must be keys"):
        accuracy.run_benchmark(["nope"], [0], 1.0)


def test_mismatched_theta_is_10_to_30_percent_off_and_stabilised():
    a, b = accuracy.mismatched_theta(3), accuracy.mismatched_theta(3)
    np.testing.assert_array_equal(a, b)  # seeded
    rel = np.abs(a / THETA_TRUE - 1.0)
    assert np.all((rel >= 0.1 - 1e-12) & (rel <= 0.3 + 1e-12))
    assert accuracy._closed_loop_stable(a) and accuracy._closed_loop_stable(THETA_TRUE)
    assert not np.array_equal(a, accuracy.mismatched_theta(4))


def test_cell_format():
    assert accuracy._cell([3.0, 1.0, 2.0, np.nan]) == "2.000 [1.000, 3.000]"
    assert accuracy._cell([np.nan]) == "--"
    assert accuracy._cell([0.5]) == "0.500"


def test_cli_dispatches_to_each_module(monkeypatch, capsys):
    calls = []

    def reads_sys_argv(name):
        def main():
            import sys

            calls.append((name, sys.argv[1:]))

        return main

    def takes_argv(name):
        def main(argv=None):
            calls.append((name, list(argv)))
            return 0

        return main

    for name, (module, _) in cli.COMMANDS.items():
        mod = __import__(module, fromlist=["main"])
        monkeypatch.setattr(mod, "main", reads_sys_argv(name) if name == "crb" else takes_argv(name))
    for name in cli.COMMANDS:
        assert cli.main([name, "--x", "1"]) == 0
    assert calls == [(name, ["--x", "1"]) for name in cli.COMMANDS]
    assert cli.main(["nope"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_cli_passes_help_and_exit_codes(capsys):
    assert cli.main(["accuracy", "--help"]) == 0
    assert "f16-cloe bench accuracy" in capsys.readouterr().out
    assert cli.main(["accuracy", "--bogus"]) == 2


def test_f16_cloe_console_script_reaches_bench(capsys):
    from benchmarks.main_cli import main

    assert main(["bench", "accuracy", "--help"]) == 0
    assert "--quick" in capsys.readouterr().out
