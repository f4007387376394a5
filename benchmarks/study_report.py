"""The report of ``f16-cloe study``: one table per question, and the figures.

:func:`write_report` writes ``report.md`` (the tables below, medians over seeds, lost flights
counted) and three figures into the study's folder:

- ``excitation_heatmap.png`` -- the criterion (D.1) of each spectrum and amplitude, per noise
  level and for the LQR on ``z`` and on ``x_hat``;
- ``tradeoff.png`` -- tracking cost (``roll_rmse_settled``) against information (D.1), one point
  per excitation and per controller;
- ``design.png`` -- the designed tau against the tuned and default signals, per noise level.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from benchmarks.csv_rows import write_text
from benchmarks.machine import machine_line

__all__ = ["select", "median_of", "design_cost", "write_report", "format_report"]

_METRICS = (
    ("attenuation", "attenuation", ".3f"),
    ("within_3crb", "in 3 CRB-σ", ".2f"),
    ("n_determined", "n det.", ".1f"),
    ("crb_median_pct", "CRB median %", ".1f"),
    ("info_cost", "D.1 %", ".2f"),
    ("roll_rmse_settled", "roll settled (rad)", ".4f"),
    ("surface_rate_rms_deg", "surface rate (deg)", ".3f"),
)


def select(rows: Iterable[dict[str, Any]], **where: Any) -> list[dict[str, Any]]:
    """The rows whose columns equal ``where``'s values (a tuple value: any of them).

    Parameters
    ----------
    rows : iterable of dict
        Study rows.
    **where
        Column -> value (or tuple of values).
    """
    out = []
    for r in rows:
        if all(r[k] in v if isinstance(v, tuple) else r[k] == v for k, v in where.items()):
            out.append(r)
    return out


def median_of(rows: Sequence[dict[str, Any]], key: str) -> float:
    """Median of a column over rows, NaN ignored (NaN when nothing is finite).

    Parameters
    ----------
    rows : sequence of dict
        Study rows.
    key : str
        The column.
    """
    values = np.array([r[key] for r in rows], dtype=float)
    return float(np.nanmedian(values)) if np.any(np.isfinite(values)) else float("nan")


def design_cost(row: dict[str, Any]) -> float:
    """The criterion D.1 as the design comparison scores a flight: its ``info_cost``, and +inf (the
    worst) where the flight was lost or has no estimate, as :func:`estimators.input_design.design`
    scores a candidate (the CRB of a lost flight's data up to the loss is not information gained).

    Parameters
    ----------
    row : dict
        A study row (``info_cost``, ``lost``).

    Returns
    -------
    float
    """
    cost = float(row["info_cost"])
    return float("inf") if bool(row["lost"]) or not np.isfinite(cost) else cost


def _f(value: float, spec: str) -> str:
    return "–" if not np.isfinite(value) else format(value, spec)


def _table(rows: list[dict[str, Any]], groups: Sequence[str], metrics: Sequence[tuple[str, str, str]] = _METRICS) -> list[str]:
    keys = list(dict.fromkeys(tuple(r[g] for g in groups) for r in rows))
    head = [*groups, "runs", *[m[1] for m in metrics], "lost"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in keys:
        cell = select(rows, **dict(zip(groups, key)))
        values = [_f(median_of(cell, m[0]), m[2]) for m in metrics]
        lost = sum(bool(r["lost"]) for r in cell)
        lines.append("| " + " | ".join([*map(str, key), str(len(cell)), *values, str(lost)]) + " |")
    return lines


def _paired(rows: list[dict[str, Any]], a: dict[str, Any], b: dict[str, Any], pair_on: Sequence[str]) -> tuple[int, int]:
    """How many pairs (same ``pair_on`` values) have ``a``'s :func:`design_cost` below ``b``'s, of how many."""
    left = {tuple(r[p] for p in pair_on): design_cost(r) for r in select(rows, **a)}
    right = {tuple(r[p] for p in pair_on): design_cost(r) for r in select(rows, **b)}
    common = [k for k in left if k in right]
    return sum(left[k] < right[k] for k in common), len(common)


def _controllers(rows: list[dict[str, Any]]) -> list[str]:
    sel = select(rows, estimator="cloe", case="E", excitation="multisine")
    sel = [r for r in sel if (r["controller"] == "lqr_loose") == (r["amplitude_deg"] == 6.0) and r["amplitude_deg"] in (3.0, 6.0)]
    out = ["## Controllers: what each loop lets the estimator see",
           "", "CLOE case E (default law), default 3 deg multi-sine (`lqr_loose`: 6 deg). Medians over seeds.", ""]
    out += _table(sorted(sel, key=lambda r: (r["noise"], r["controller"], r["acts_on"])), ("noise", "controller", "acts_on"))
    out += ["", "The same loops, the controller on `x_hat` against on `z` (ratio of medians, x_hat / z):", "",
            "| noise | controller | roll settled | surface rate | CRB median | attenuation |", "|---|---|---|---|---|---|"]
    for noise in sorted({r["noise"] for r in sel}):
        for c in dict.fromkeys(r["controller"] for r in sel):
            on_x, on_z = select(sel, noise=noise, controller=c, acts_on="x_hat"), select(sel, noise=noise, controller=c, acts_on="z")
            if not on_x or not on_z:
                continue
            ratio = [median_of(on_x, k) / median_of(on_z, k) for k in ("roll_rmse_settled", "surface_rate_rms_deg", "crb_median_pct", "attenuation")]
            out.append(f"| {noise:g} | {c} | " + " | ".join(_f(v, ".2f") for v in ratio) + " |")
    return out


def _estimators(rows: list[dict[str, Any]]) -> list[str]:
    sel = select(rows, controller="lqr", case="E", excitation="multisine", amplitude_deg=3.0)
    if not select(sel, estimator="cloe_global"):
        return []
    out = ["## Estimators: the recursive law against `identify=\"global\"`", "", "The seed's LQR, default multi-sine.", ""]
    return out + _table(sorted(sel, key=lambda r: (r["noise"], r["acts_on"], r["estimator"])), ("noise", "acts_on", "estimator"))


def _excitation(rows: list[dict[str, Any]]) -> list[str]:
    sel = select(rows, controller="lqr", estimator="cloe", case="E", excitation=("off", "multisine", "prbs", "exp_sine"))
    out = ["## Excitation: spectrum and amplitude", "",
           "The seed's LQR, CLOE case E. `amplitude_deg` is the peak on each surface; `tau RMS` the pooled RMS flown "
           "(a PRBS at the same peak carries about 1.9x the multi-sine's RMS). D.1 is the criterion of "
           "`estimators.input_design` (lower: more parameters determined, tighter).", ""]
    metrics = (*_METRICS, ("tau_rms_deg", "tau RMS (deg)", ".2f"))
    return out + _table(sorted(sel, key=lambda r: (r["acts_on"], r["noise"], r["excitation"], r["amplitude_deg"])),
                        ("acts_on", "noise", "excitation", "amplitude_deg"), metrics)  # fmt: skip


def _site(rows: list[dict[str, Any]]) -> list[str]:
    sel = select(rows, site="measurement")
    if not sel:
        return []
    out = ["## tau on the measurement: cases A-D", "",
           "The seed's LQR on `x_hat`, the default 0.02 rad multi-sine on each measured state. Their parameters are "
           "not Table II's, so the CRB columns are blank.", ""]
    metrics = tuple(m for m in _METRICS if m[0] in ("attenuation", "roll_rmse_settled", "surface_rate_rms_deg"))
    return out + _table(sorted(sel, key=lambda r: (r["noise"], r["case"])), ("noise", "case"), metrics)


def _design(rows: list[dict[str, Any]], designs: dict[str, dict]) -> list[str]:
    names = ("designed", "tuned_prbs", "tuned_multisine", "multisine", "off")
    sel = select(rows, controller="lqr", acts_on="x_hat", estimator="cloe", case="E", excitation=names)
    sel = [r for r in sel if r["excitation"] == "off" or r["amplitude_deg"] == 3.0]
    if not select(sel, excitation="designed"):
        return []
    out = ["## Excitation designed for information", ""]
    if designs:
        loops = {d.get("loop", "model") for by_name in designs.values() for d in by_name.values()}
        where = "the env with the LQR on CLOE's `x_hat`" if loops == {"cloe"} else "the model, the LQR on a denoised state"
        out += [f"Searched (`estimators.input_design`) at each R on {where}, noise draws of their own:", "",
                "| noise | signal | D.1 % | n det. | CRB median (det.) % | roll settled | tau off: D.1 % | tau off: roll settled | candidates | parameters |",
                "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for noise in sorted(designs, key=float):
            for name in ("designed", "tuned_prbs", "tuned_multisine"):
                d = designs[noise].get(name)
                if not d:
                    continue
                params = {k: v for k, v in d["parameters"].items() if k not in ("band_gains", "rms")}
                if "band_gains" in d["parameters"]:
                    params["band_gains"] = np.round(np.asarray(d["parameters"]["band_gains"]), 3).tolist()
                if "amplitude" in params:
                    params["amplitude"] = np.round(np.asarray(params["amplitude"]), 3).tolist()
                out.append(f"| {noise} | {name} | {d['cost']:.2f} | {d['n_determined']:.1f} | {_f(d['crb_median_pct'], '.1f')} | "
                           f"{d['roll_rmse_settled']:.4f} | {d['baseline_cost']:.2f} | {d['baseline_roll_rmse_settled']:.4f} | "
                           f"{d['n_evaluations']} | `{params}` |")  # fmt: skip
        budget = next(iter(next(iter(designs.values())).values()))["budget_rms_deg"]
        out += ["", f"Budget: {budget:.3f} deg pooled RMS (the default 3 deg multi-sine's).", ""]
    out += ["Flown on the env on seeds the design never saw, the seed's LQR on CLOE's `x_hat`:", ""]
    metrics = (*_METRICS, ("design_cost", "D.1 %, a lost flight the worst", ".2f"), ("crb_median_det_pct", "CRB median (det.) %", ".1f"),
               ("tau_rms_deg", "tau RMS (deg)", ".2f"))  # fmt: skip
    scored = [{**r, "design_cost": design_cost(r)} for r in sel]
    out += _table(sorted(scored, key=lambda r: (r["noise"], names.index(r["excitation"]))), ("noise", "excitation"), metrics)
    out += ["", "Paired by seed (same noise draw): runs where the designed tau has the lower D.1 (a lost flight the worst):", "",
            "| noise | vs tuned_prbs | vs tuned_multisine | vs multisine (default) | vs off |", "|---|---|---|---|---|"]
    for noise in sorted({r["noise"] for r in sel}):
        cells = []
        for other in names[1:]:
            wins, n = _paired(sel, {"excitation": "designed", "noise": noise}, {"excitation": other, "noise": noise}, ("seed",))
            cells.append(f"{wins}/{n}")
        out.append(f"| {noise:g} | " + " | ".join(cells) + " |")
    return out


def format_report(rows: list[dict[str, Any]], *, config: dict[str, Any] | None = None, designs: dict[str, dict] | None = None) -> str:
    """The markdown report of a study's rows (see the module docstring).

    Parameters
    ----------
    rows : list of dict
        Rows of ``study.csv``.
    config : dict, optional
        The study's settings (printed in the header).
    designs : dict, optional
        :func:`benchmarks.study.make_designs`'s signals.
    """
    config = config or {}
    lost = sum(bool(r["lost"]) for r in rows)
    out = ["# f16-cloe study", "",
           f"{len(rows)} runs" + (f" of {config['n_planned']} planned" if "n_planned" in config else "") + f", {lost} lost; machine: {machine_line()}.",
           f"Command: `{config.get('command', 'f16-cloe study')}`; settings: "
           + ", ".join(f"{k}={v}" for k, v in config.items() if k not in ("command",)), ""]  # fmt: skip
    for section in (_controllers(rows), _estimators(rows), _excitation(rows), _site(rows), _design(rows, designs or {})):
        if section:
            out += section + [""]
    lost_rows = [r for r in rows if r["lost"]]
    if lost_rows:
        out += ["## Lost flights", "", "| controller | acts_on | case | excitation | amplitude_deg | noise | seed | at step | reason |", "|---|---|---|---|---|---|---|---|---|"]
        out += [f"| {r['controller']} | {r['acts_on']} | {r['case']} | {r['excitation']} | {r['amplitude_deg']:g} | {r['noise']:g} | {r['seed']} | {r['n_steps']} | {r['reason']} |" for r in lost_rows]
    return "\n".join(out) + "\n"


def _figure(path: Path, draw: Callable[[Any], None], *, size: tuple[float, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=size)
    try:
        draw(fig)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)


def _plot_heatmap(rows: list[dict[str, Any]], fig: Any) -> None:
    sel = select(rows, controller="lqr", estimator="cloe", case="E", excitation=("off", "multisine", "prbs", "exp_sine"))
    columns = sorted({(r["excitation"], r["amplitude_deg"]) for r in sel}, key=lambda c: (c[0] != "off", c))
    noises = sorted({r["noise"] for r in sel})
    for j, acts_on in enumerate(("z", "x_hat")):
        ax = fig.add_subplot(1, 2, j + 1)
        grid = np.array([[median_of(select(sel, acts_on=acts_on, noise=n, excitation=e, amplitude_deg=a), "info_cost") for e, a in columns] for n in noises])
        image = ax.imshow(grid, aspect="auto", cmap="viridis_r")
        ax.set_xticks(range(len(columns)), [f"{e} {a:g}" if e != "off" else "off" for e, a in columns], rotation=70, fontsize=7)
        ax.set_yticks(range(len(noises)), [f"R={n:g}" for n in noises])
        ax.set_title(f"D.1 criterion (%), LQR on {acts_on}")
        fig.colorbar(image, ax=ax)


def _plot_tradeoff(rows: list[dict[str, Any]], fig: Any) -> None:
    ax = fig.add_subplot(1, 1, 1)
    sel = select(rows, estimator="cloe", case="E")
    groups = dict.fromkeys((r["controller"], r["acts_on"], r["excitation"], r["amplitude_deg"], r["noise"]) for r in sel)
    markers = {"off": "x", "multisine": "o", "prbs": "s", "exp_sine": "^", "designed": "*", "tuned_prbs": "D", "tuned_multisine": "P"}
    colours = {0.01: "tab:blue", 0.1: "tab:orange", 0.5: "tab:red"}
    for controller, acts_on, excitation, amplitude, noise in groups:
        cell = select(sel, controller=controller, acts_on=acts_on, excitation=excitation, amplitude_deg=amplitude, noise=noise)
        ax.scatter(median_of(cell, "roll_rmse_settled"), median_of(cell, "info_cost"), marker=markers.get(excitation, "o"),
                   color=colours.get(noise, "k"), alpha=0.8 if acts_on == "x_hat" else 0.35, s=40 if controller == "lqr" else 18)  # fmt: skip
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(_null_formatter())
    ax.set_xlabel("roll_rmse_settled (rad, median)")
    ax.set_ylabel("D.1 criterion (%, median; lower = more information)")
    ax.set_title("Tracking cost against information (solid: on x_hat; faint: on z; colour: R; large: seed's LQR)")
    for name, m in markers.items():
        ax.scatter([], [], marker=m, color="grey", label=name)
    for noise, colour in colours.items():
        ax.scatter([], [], marker="o", color=colour, label=f"R = {noise:g}")
    ax.legend(fontsize=7)


def _null_formatter() -> Any:
    from matplotlib.ticker import NullFormatter

    return NullFormatter()


def _plot_design(rows: list[dict[str, Any]], fig: Any) -> None:
    names = ("off", "multisine", "tuned_multisine", "tuned_prbs", "designed")
    sel = select(rows, controller="lqr", acts_on="x_hat", estimator="cloe", case="E", excitation=names)
    sel = [r for r in sel if r["excitation"] == "off" or r["amplitude_deg"] == 3.0]
    noises = sorted({r["noise"] for r in sel})
    for j, noise in enumerate(noises):
        ax = fig.add_subplot(1, len(noises), j + 1)
        data = [[r["info_cost"] for r in select(sel, noise=noise, excitation=n) if np.isfinite(r["info_cost"])] for n in names]
        ax.boxplot([d if d else [np.nan] for d in data])
        ax.set_xticks(range(1, len(names) + 1), names, rotation=45, fontsize=7)
        ax.set_title(f"R = {noise:g}: D.1 on held-out seeds")
        ax.set_ylabel("D.1 (%)")


def write_report(rows: list[dict[str, Any]], out_dir: str | Path, *, config: dict[str, Any] | None = None, designs: dict[str, dict] | None = None) -> None:
    """Write ``report.md`` and the figures (module docstring) into ``out_dir``.

    Parameters
    ----------
    rows : list of dict
        Rows of ``study.csv``.
    out_dir : str or Path
        The study's folder.
    config, designs : dict, optional
        As in :func:`format_report`.
    """
    out = Path(out_dir)
    write_text(out / "report.md", format_report(rows, config=config, designs=designs))
    if not rows:
        return
    _figure(out / "excitation_heatmap.png", lambda fig: _plot_heatmap(rows, fig), size=(12, 4))
    _figure(out / "tradeoff.png", lambda fig: _plot_tradeoff(rows, fig), size=(8, 6))
    if select(rows, excitation="designed"):
        _figure(out / "design.png", lambda fig: _plot_design(rows, fig), size=(12, 4))
