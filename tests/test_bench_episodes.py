"""``f16-cloe bench episodes``: consecutive episodes with one CLOEWrapper, per-episode scores."""
import json

import numpy as np
import pytest

from benchmarks.bench_episodes import fly_episodes, main


@pytest.mark.parametrize("estimator", ["cloe", "joint_ekf"])
def test_each_episode_is_scored_against_its_own_aircraft(estimator):
    runs = fly_episodes(0, 2, seconds=3.0, theta_spread=0.3, episode_start="reopen", estimator=estimator)
    assert [sorted(r) for r in runs] == [["attenuation", "median_pct", "reason", "steps", "terminated", "within_3crb"]] * 2
    for r in runs:
        assert r["steps"] == 300 and not r["terminated"]
        assert 0 < r["attenuation"] < 1 and 0 <= r["within_3crb"] <= 1
    # the first episode is seeded: the same numbers whatever the later episodes carry
    again = fly_episodes(0, 1, seconds=3.0, theta_spread=0.3, episode_start="restart", estimator=estimator)
    assert again[0] == runs[0]
    # scored against the episode's aircraft, not the nominal one: a nominal-theta run differs
    nominal = fly_episodes(0, 1, seconds=3.0, score_crb=False, estimator=estimator)
    assert nominal[0]["median_pct"] != runs[0]["median_pct"] and np.isnan(nominal[0]["within_3crb"])


def test_main_prints_the_table_and_writes_json(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("benchmarks.bench_episodes.fly_episodes", lambda seed, episodes, refine, **kw: [
        {"attenuation": 0.1 * (e + 1), "median_pct": 10.0, "within_3crb": float("nan"), "terminated": False, "reason": "", "steps": 1}
        for e in range(episodes)
    ])
    assert main(["--seeds", "0", "1", "--episodes", "2", "--theta-spread", "0.5", "--no-crb", "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "theta_spread 0.5" in out and "| 2 | 0.200 [0.200, 0.200] | 10.0 [10.0, 10.0] | - | 0/2 |" in out
    assert json.loads((tmp_path / "r.json").read_text())["args"]["theta_spread"] == 0.5
    with pytest.raises(SystemExit):
        main(["--episode-start", "keep"])
    with pytest.raises(ValueError, match="`estimator`"):
        fly_episodes(0, 1, estimator="ukf")
