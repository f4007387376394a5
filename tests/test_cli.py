"""The f16-cloe command line."""
import subprocess
import sys

import numpy as np
import pytest

from benchmarks.main_cli import fly_lqr_episode, main


def test_demo_writes_a_figure(tmp_path, capsys):
    out = tmp_path / "demo.png"
    assert main(["demo", "--seconds", "2", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "roll tracking RMSE" in capsys.readouterr().out


def test_fly_lqr_episode_logs_everything():
    log = fly_lqr_episode(seconds=1.0, seed=0, on="state", noise_cov=0.0)
    assert log["state"].shape == (101, 4) and log["applied_action"].shape == (101, 2)
    np.testing.assert_array_equal(log["state"], log["measurement"])
    with pytest.raises(ValueError, match="`on`"):
        fly_lqr_episode(seconds=1.0, seed=0, on="estimate")


def test_console_script_help():
    result = subprocess.run([sys.executable, "-m", "benchmarks.main_cli", "--help"], capture_output=True, text=True, check=True)
    assert "demo" in result.stdout and "reproduce" in result.stdout


def test_delegated_commands_receive_their_options(monkeypatch):
    import benchmarks.reproduce

    seen = {}
    monkeypatch.setattr(benchmarks.reproduce, "main", lambda argv: seen.setdefault("argv", argv) and 0)
    assert main(["reproduce", "--quick", "--out", "somewhere"]) == 0
    assert seen["argv"] == ["--quick", "--out", "somewhere"]
    with pytest.raises(SystemExit):
        main(["demo", "--nonsense"])
