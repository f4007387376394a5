"""rl-zoo3 reads the package's hyper-parameter files: its own train script runs on every source."""
import sys
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

from agents.sources import SOURCES, env_id  # noqa: E402
from agents.training import ALGOS, HYPERPARAMS_DIR  # noqa: E402


def _zoo_train(monkeypatch, tmp_path, algo, source, hyperparams):
    import rl_zoo3.train

    argv = ["rl_zoo3.train", "--algo", algo, "--env", env_id(source), "--gym-packages", "agents.sources",
            "-conf", str(HYPERPARAMS_DIR / f"{algo}.yml"), "-n", "64", "--eval-freq", "-1", "-f", str(tmp_path),
            "--seed", "0", "--hyperparams", *hyperparams]
    monkeypatch.setattr(sys, "argv", argv)
    rl_zoo3.train.train()
    return list(Path(tmp_path, algo).glob(f"{env_id(source)}_*/{env_id(source)}.zip"))


@pytest.mark.parametrize("source", list(SOURCES))
def test_rl_zoo3_trains_ppo_on_every_source(monkeypatch, tmp_path, source):
    assert _zoo_train(monkeypatch, tmp_path, "ppo", source, ["n_steps:32", "n_envs:1", "batch_size:32", "n_epochs:1"])


@pytest.mark.parametrize("algo", [a.zoo_name for a in ALGOS.values() if a.zoo_name != "ppo"])
def test_rl_zoo3_trains_the_other_algorithms(monkeypatch, tmp_path, algo):
    tiny = ["n_steps:32", "n_envs:1", "batch_size:32", "n_epochs:1"] if algo == "ppo_lstm" else [
        "learning_starts:16", "batch_size:16", "buffer_size:200"]
    assert _zoo_train(monkeypatch, tmp_path, algo, "raw", tiny)
