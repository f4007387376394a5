"""Tests of ``f16-cloe reproduce`` (benchmarks/reproduce.py): one quick run, checked end to end."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from benchmarks import reproduce
from benchmarks.bench_cloe import SEED_EPS
from estimators.pe_monitor import seed_practical_bounds

SECTIONS = (
    "# Reproduction of the seed's §VI",
    "## Setup",
    "## Where the project differs from the seed, and why",
    "## Cases A-E: \u2016eps\u2016 and \u2016e\u2016",
    "## Table II: case E, final estimates",
    "## Fig. 7: weighted PE condition",
    "## Fig. 9: EKF comparison",
    "## Figures",
)
FIGURES = [f"fig8_case_{c}.png" for c in "ABCDE"] + ["fig7_pe.png", "table2.png", "fig9_ekf.png"]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, str]:
    out = tmp_path_factory.mktemp("reproduce")
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = reproduce.main(["--quick", "--out", str(out)])
    assert rc == 0
    return out, (out / "report.md").read_text(), err.getvalue()


def _table_rows(text: str, heading: str) -> list[list[str]]:
    """Data rows of the first markdown table after ``heading``."""
    part = text.split(heading, 1)[1]
    rows = []
    for line in part.splitlines()[1:]:
        if line.startswith("## "):
            break
        if line.startswith("|") and not line.startswith("|---"):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows[1:]  # drop the header


def test_report_and_figures_exist(quick_run):
    out, text, _ = quick_run
    for name in FIGURES:
        path = out / name
        assert path.is_file() and path.stat().st_size > 10_000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({name})" in text  # embedded in the report
    for heading in SECTIONS:
        assert heading in text, heading
    assert "||" not in text  # a double pipe would split a markdown table cell


def test_progress_one_line_per_flight(quick_run):
    _, _, err = quick_run
    lines = [ln for ln in err.splitlines() if re.match(r"\[\s*\d+/12\]", ln)]
    assert len(lines) == 12  # 5 cases x 2 laws + 2 EKFs, one seed


def test_case_table_is_complete_and_finite(quick_run):
    _, text, _ = quick_run
    rows = _table_rows(text, "## Cases A-E")
    assert [(r[0], r[1]) for r in rows] == [(c, law) for c in "ABCDE" for law in reproduce.LAWS]
    for r in rows:
        eps, seed_eps, e_norm = float(r[3]), float(r[4]), float(r[5])
        assert np.isfinite(eps) and eps > 0 and np.isfinite(e_norm)
        assert seed_eps == SEED_EPS[r[0]]
    # The default law keeps every case bounded; its ||e|| cannot go below the sensor noise by much
    # (e contains omega: sqrt(tr R) = 0.632) over a 3 s window.
    for r in rows:
        if r[1] == reproduce.DEFAULT_LAW:
            assert r[2].startswith("1/1")
            assert 0.4 < float(r[5]) < 1.5


def test_table2_has_22_finite_rows_and_the_seed_column(quick_run):
    _, text, _ = quick_run
    rows = _table_rows(text, "## Table II")[:22]
    assert len(rows) == 22
    seed_col = np.array([float(r[-1]) for r in rows])
    np.testing.assert_allclose(seed_col, reproduce.SEED_TABLE2_PCT, rtol=1e-3)
    values = np.array([[float(c) for c in r[1:]] for r in rows])
    assert np.all(np.isfinite(values))
    crb = values[:, [3, 6]]  # the CRB column of each law (after "true")
    assert np.all(crb > 0)


def test_seed_bounds_reproduced_in_report(quick_run):
    _, text, _ = quick_run
    e_b, th_b = seed_practical_bounds(2000, 13800, 0.047, 500, 1, 22)
    assert f"{e_b:.4f}, {th_b:.4f}" in text
    assert "0.3713, 1.9206" in text  # = the seed's printed numbers
    rows = _table_rows(text, "## Fig. 7")
    assert len(rows) == 10
    for r in rows:
        assert float(r[3]) > 0 and float(r[4]) >= float(r[3])  # beta_w1 <= beta_w2


def test_ekf_table(quick_run):
    _, text, _ = quick_run
    rows = _table_rows(text, "## Fig. 9")
    names = [r[0] for r in rows]
    assert names[:2] == ["EKF_wc", "EKF_c"]
    assert [float(r[3]) for r in rows[:2]] == [0.2439, 3.401]
    assert all(np.isfinite(float(r[2])) for r in rows)


def test_metrics_against_a_direct_computation():
    """flight_metrics on a synthetic flight equals the formulas of the module docstring."""
    rng = np.random.default_rng(0)
    t = np.arange(101) * 0.01
    x = rng.normal(size=(101, 4))
    z = x + rng.normal(scale=0.3, size=(101, 4))
    xh = x + rng.normal(scale=0.1, size=(101, 4))
    err = rng.normal(size=(101, 4))
    fl = reproduce.Flight(label="syn", seed=0, time=t, state=x, measurement=z, reference=np.zeros((101, 4)),
                          x_hat=xh, applied_action=np.zeros((101, 2)), error=err)  # fmt: skip
    m = reproduce.flight_metrics(fl)
    last = slice(101 - 20, 101)
    assert m["e_norm"] == pytest.approx(np.sqrt(np.mean(np.sum(err[last] ** 2, axis=1))))
    assert m["eps_norm"] == pytest.approx(np.sqrt(np.mean(np.sum((xh - x)[last] ** 2, axis=1))))
    half = slice(50, 101)
    att = np.sqrt(np.mean((xh - x)[half] ** 2) / np.mean((z - x)[half] ** 2))
    assert m["attenuation"] == pytest.approx(att)


def test_bad_arguments_exit():
    with pytest.raises(SystemExit):
        reproduce.main(["--seconds", "2"])
    with pytest.raises(ValueError, match="CLOE flight"):
        fl = reproduce.Flight(label="x", seed=0, time=np.zeros(2), state=np.zeros((2, 4)), measurement=np.zeros((2, 4)),
                              reference=np.zeros((2, 4)), x_hat=np.zeros((2, 4)), applied_action=np.zeros((2, 2)),
                              error=np.zeros((2, 4)))  # fmt: skip
        reproduce.pe_bounds(fl, lam=500.0, eps_bar=0.1)
