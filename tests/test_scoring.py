"""benchmarks.scoring: a third-party wrapper plugs in, the scores, the lost flights and the errors.

Most tests fly a tiny custom scenario set (3 s flights); the "standard" set is flown once, with
one seed and the cheap low-pass filter.
"""
import dataclasses
import math
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import benchmarks.cli
from benchmarks import scoring
from benchmarks.scoring import COLUMNS, SCENARIO_SETS, SCENARIO_VERSION, TIMING_COLUMNS, Scenario, ScoreTable, score
from estimators import CLOEWrapper, LowPassWrapper

TINY = (
    Scenario(name="square-3s", reference="square", noise_cov=0.1, seconds=3.0),
    Scenario(name="sine-3s", reference="sine", reference_kwargs={"frequency": 0.2, "amplitude": 0.5}, noise_cov=0.01, seconds=3.0),
)


class MovingAverage(gym.Wrapper):
    """A third-party estimator: ``x_hat`` an exponential moving average of the measurements.

    It knows nothing of the package but the output contract: ``info["x_hat"]`` from ``reset``
    and ``step``, and the Dict ``{"x_hat", "reference"}`` (or flat ``[x_hat, reference]``)
    observation. (A mean over the last 8 samples lags enough for the LQR acting on it to excite
    the roll rate: attenuation > 1.) ``gain`` and ``bias`` make a broken one:
    ``x_hat = gain * average + bias``.
    """

    def __init__(self, env, *, alpha=0.17, observation="dict", gain=1.0, bias=0.0):
        super().__init__(env)
        self.alpha, self.mode, self.gain, self.bias = alpha, observation, gain, bias
        box = env.observation_space
        if observation == "dict":
            halves = {"x_hat": slice(0, 4), "reference": slice(4, 8)}
            self.observation_space = spaces.Dict({k: spaces.Box(box.low[i], box.high[i]) for k, i in halves.items()})
        else:
            self.observation_space = box
        self.average = None

    def _observe(self, info):
        z = np.asarray(info["measurement"], dtype=np.float64)
        self.average = z if self.average is None else self.average + self.alpha * (z - self.average)
        info["x_hat"] = self.gain * self.average + self.bias
        x_hat, ref = info["x_hat"].astype(np.float32), np.asarray(info["reference"], dtype=np.float32)
        return {"x_hat": x_hat, "reference": ref} if self.mode == "dict" else np.concatenate([x_hat, ref])

    def reset(self, *, seed=None, options=None):
        _, info = self.env.reset(seed=seed, options=options)
        self.average = None
        return self._observe(info), info

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(info), reward, terminated, truncated, info


def same(a, b):
    """Equal, with NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def test_standard_set_is_versioned_and_well_formed():
    assert isinstance(SCENARIO_VERSION, str) and SCENARIO_VERSION == "1"
    standard = SCENARIO_SETS["standard"]
    assert [(s.name, s.reference, dict(s.reference_kwargs), s.noise_cov, s.seconds) for s in standard] == [
        ("square-R0.1", "square", {}, 0.1, 100.0),
        ("sine-R0.01", "sine", {"amplitude": 0.5, "frequency": 0.2}, 0.01, 100.0),
        ("doublet-R0.5", "doublet", {}, 0.5, 100.0),
        ("random-R0.1", "random", {}, 0.1, 100.0),
    ]
    with pytest.raises(dataclasses.FrozenInstanceError):
        standard[0].noise_cov = 0.2
    assert standard[1].env_kwargs == {"reference": "sine", "reference_kwargs": {"amplitude": 0.5, "frequency": 0.2}, "noise_cov": 0.01}
    assert standard[0].env_kwargs["reference_kwargs"] is None
    assert hash(standard[1]) == hash(Scenario(name="sine-R0.01", reference="sine", reference_kwargs={"frequency": 0.2, "amplitude": 0.5}, noise_cov=0.01))


@pytest.mark.parametrize("observation", ["dict", "flat"])
def test_third_party_wrapper_plugs_in(observation, tmp_path):
    table = score(lambda env: MovingAverage(env, observation=observation), scenarios=TINY, seeds=(0, 1), label="moving average")
    assert isinstance(table, ScoreTable) and len(table.rows) == 4
    assert [(r["scenario"], r["seed"]) for r in table.rows] == [("square-3s", 0), ("square-3s", 1), ("sine-3s", 0), ("sine-3s", 1)]
    for row in table.rows:
        assert list(row) == list(COLUMNS)
        assert (row["wrapper"], row["scenario_set"], row["scenario_version"]) == ("moving average", "custom", "")
        assert row["n_steps"] == 300 and not row["lost"] and row["reason"] == ""
        assert 0.0 < row["attenuation"] < 1.0  # a smoothing filter beats the raw sensor
        assert all(math.isnan(row[k]) for k in ("n_determined", "within_3crb", "crb_median_pct"))  # no theta_hat
        assert row["speed_ratio"] > 0 and row["steps_per_s"] > 0 and row["raw_steps_per_s"] > 0
    summary = table.summary()
    assert [s["scenario"] for s in summary] == ["square-3s", "sine-3s"]
    assert summary[0]["n_flights"] == 2 and summary[0]["n_lost"] == 0
    assert summary[0]["attenuation"] == pytest.approx(np.median([r["attenuation"] for r in table.rows[:2]]))
    assert math.isnan(summary[0]["within_3crb"])
    text = table.to_markdown(per_flight=True)
    assert "`moving average`" in text and "| square-3s | square | 0.1 | 3 |" in text and "sine(amplitude=0.5, frequency=0.2)" in text
    assert text.count("\n| square-3s |") == 3  # the summary line and two flights
    path = table.to_csv(tmp_path / "sub" / "score.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(COLUMNS) and len(lines) == 5


@pytest.fixture(scope="module")
def cloe_tables():
    sine = TINY[1:]  # a 3 s sine determines a few parameters; the square 1
    make = lambda env: CLOEWrapper(env, case="E")  # noqa: E731
    return score(make, scenarios=sine, seeds=(0, 1)), score(make, scenarios=sine, seeds=(0, 1))


def test_cloe_gets_parameter_columns(cloe_tables):
    for row in cloe_tables[0].rows:
        assert not row["lost"] and row["attenuation"] < 1.0
        assert isinstance(row["n_determined"], int) and row["n_determined"] >= 1
        assert 0.0 <= row["within_3crb"] <= 1.0 and math.isfinite(row["crb_median_pct"])
    assert 0.0 <= cloe_tables[0].summary()[0]["within_3crb"] <= 1.0


def test_seeded_call_repeats_everything_but_the_timing(cloe_tables):
    first, second = cloe_tables
    for a, b in zip(first.rows, second.rows):
        assert all(same(a[k], b[k]) for k in COLUMNS if k not in TIMING_COLUMNS), (a, b)
    again = [score(lambda env: MovingAverage(env), scenarios=TINY[:1], seeds=(3,)).rows[0] for _ in range(2)]
    assert all(same(again[0][k], again[1][k]) for k in COLUMNS if k not in TIMING_COLUMNS)


def test_a_wrapper_that_crashes_the_aircraft_counts_lost_flights():
    table = score(lambda env: MovingAverage(env, gain=0.0, bias=5.0), scenarios=TINY, seeds=(0, 1))
    assert all(r["lost"] and r["n_steps"] < 300 and r["reason"] for r in table.rows)
    assert all(math.isfinite(r["attenuation"]) and r["attenuation"] > 1.0 for r in table.rows)  # over what was flown
    assert [s["n_lost"] for s in table.summary()] == [2, 2]
    assert "| 2/2 |" in table.to_markdown()
    flight = next(line for line in table.to_markdown(per_flight=True).splitlines() if line.startswith("| square-3s | 0 |"))
    assert len(re.findall(r"(?<!\\)\|", flight)) == len(COLUMNS) - 3 + 1  # the reason's "|beta|" is escaped


def test_standard_set_with_one_seed():
    table = score(lambda env: LowPassWrapper(env), seeds=(0,))
    assert [r["scenario"] for r in table.rows] == [s.name for s in SCENARIO_SETS["standard"]]
    assert all(r["scenario_set"] == "standard" and r["scenario_version"] == SCENARIO_VERSION for r in table.rows)
    assert all(r["n_steps"] == 10_000 and not r["lost"] and r["attenuation"] < 1.0 for r in table.rows)
    assert f"scenario set `standard` v{SCENARIO_VERSION}" in table.to_markdown()


class _NoEstimate(gym.Wrapper):
    """Wraps the env but never adds info["x_hat"] after a step."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = spaces.Dict({"x_hat": spaces.Box(-1, 1, (4,)), "reference": spaces.Box(-1, 1, (4,))})

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info["x_hat"] = info["measurement"]
        return obs, info


class _NarrowObservation(MovingAverage):
    def __init__(self, env):
        super().__init__(env)
        self.observation_space = spaces.Box(-1, 1, (4,))


def test_errors_name_the_argument():
    quick = TINY[:1]
    with pytest.raises(TypeError, match="`wrapper_factory` must be a callable"):
        score(LowPassWrapper(gym.make("F16Lateral-v0")), scenarios=quick)
    with pytest.raises(TypeError, match="`wrapper_factory` must return a gymnasium.Env"):
        score(lambda env: "not an env", scenarios=quick)
    with pytest.raises(ValueError, match=r"`wrapper_factory` must return an estimator wrapper with the output contract .* after reset got info keys"):
        score(lambda env: env, scenarios=quick)
    with pytest.raises(ValueError, match=r"output contract .* after step 1 got info keys"):
        score(_NoEstimate, scenarios=quick)
    with pytest.raises(ValueError, match="got the observation space"):
        score(_NarrowObservation, scenarios=quick)
    with pytest.raises(ValueError, match=r"`scenarios` must be one of the scenario sets \['standard'\].*got 'nonsense'"):
        score(LowPassWrapper, scenarios="nonsense")
    with pytest.raises(ValueError, match="`scenarios` must be a set name"):
        score(LowPassWrapper, scenarios=[])
    with pytest.raises(TypeError, match="`scenarios` must hold benchmarks.scoring.Scenario"):
        score(LowPassWrapper, scenarios=[{"name": "x"}])
    with pytest.raises(ValueError, match="`scenarios` must have distinct names"):
        score(LowPassWrapper, scenarios=[quick[0], quick[0]])
    with pytest.raises(ValueError, match="`seeds` must hold at least one seed"):
        score(LowPassWrapper, scenarios=quick, seeds=())
    with pytest.raises(ValueError, match="`seeds` must be distinct"):
        score(LowPassWrapper, scenarios=quick, seeds=(1, 1))
    with pytest.raises(ValueError, match="`seeds` must be non-negative ints"):
        score(LowPassWrapper, scenarios=quick, seeds=(0.5,))
    with pytest.raises(TypeError, match="`seeds` must be a sequence of int"):
        score(LowPassWrapper, scenarios=quick, seeds=3)


def test_scenario_checks_its_fields():
    with pytest.raises(ValueError, match="`name` must be a non-empty str"):
        Scenario(name="")
    with pytest.raises(ValueError, match="`reference` must be one of .*'square'.* got 'zigzag'"):
        Scenario(name="x", reference="zigzag")
    with pytest.raises(TypeError, match="`reference` must be a str or a callable"):
        Scenario(name="x", reference=3)
    with pytest.raises(TypeError, match="`reference_kwargs` must be a mapping"):
        Scenario(name="x", reference_kwargs=[1, 2])
    with pytest.raises(ValueError, match=r"`noise_cov` must be a positive finite float \(R = noise_cov I\), got 0"):
        Scenario(name="x", noise_cov=0)
    with pytest.raises(ValueError, match="`seconds` must be a finite number >= 0.02 s"):
        Scenario(name="x", seconds=0.01)


def test_command_line_writes_the_tables(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(scoring.SCENARIO_SETS, "tiny", TINY[:1])
    argv = ["score", "--wrapper", "estimators:LowPassWrapper", "--wrapper-kwargs", '{"cutoff_hz": 3.0}']
    argv += ["--scenarios", "tiny", "--seeds", "0", "--out", str(tmp_path)]
    assert benchmarks.cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert 'estimators:LowPassWrapper {"cutoff_hz": 3.0}' in printed and "| square-3s |" in printed
    md = (tmp_path / "LowPassWrapper_cutoff_hz-3.0.md").read_text()
    assert md.startswith("Command: `") and "f16-cloe bench score --wrapper estimators:LowPassWrapper" in md.splitlines()[0]
    assert (tmp_path / "LowPassWrapper_cutoff_hz-3.0.csv").read_text().startswith("wrapper,")
    with pytest.raises(ValueError, match="`--wrapper` must be 'module:attr'"):
        scoring.main(["--wrapper", "estimators.LowPassWrapper", "--scenarios", "tiny"])
    with pytest.raises(ValueError, match="`--wrapper-kwargs` must be a JSON object"):
        scoring.main(["--wrapper", "estimators:LowPassWrapper", "--wrapper-kwargs", "[1]", "--scenarios", "tiny"])
