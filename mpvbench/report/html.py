"""The HTML report of a results folder: one self-contained page, figures embedded as PNG.

>>> from mpvbench.report import build_report
>>> build_report("results/case2-qcontrol")          # doctest: +SKIP
PosixPath('results/case2-qcontrol/report.html')

What the page shows, in this order:

* **the headline** (the first screen): per scenario, its MPVs (number, kWp) and batteries
  (number, kWh, kW) and each criterion of :data:`mpvbench.report._headline.CRITERIA` - EN 50160
  band, the MPVs' voltage rise against VDE-AR-N 4105's 3 %, line and transformer loading,
  reverse flow at the transformer, losses - with pass/fail, the value, where and when it binds
  (bus, line or step in local time with its zone) and the same without MPVs. The beta = 0
  baseline is the study's own scenarios without MPVs where it has them, else the baseline study
  :func:`mpvbench.simulate.baseline.ensure_baseline` runs once into
  ``RESULTS_DIR/baseline-beta0/`` (labelled on the page; a second report reuses it);
* with per-step tables: the voltage along each feeder
  (:func:`mpvbench.report.figures.feeder_profile_figure`) and heat maps of the bus voltages and
  of the MPVs' voltage rise, buses ordered by feeder and distance, for the first
  ``max_figures`` scenarios;
* a metrics table (one row per scenario: the swept parameters, the paper's four figures
  ``paper_*`` and the main indicators; labels with units, columns without any value left out)
  and the MPV data sources;
* the paper's figures where the study swept their parameters: Fig. 4 (beta), Fig. 5
  (``qcontrol.mode``, with per-step tables), Fig. 6 (``strategy``, with per-step tables).

The page has no script and loads nothing from outside: the PNGs are ``data:`` URIs.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.report import figures
from mpvbench.report._context import LEGACY_COLUMNS, ReportContext, build_context
from mpvbench.report._headline import CRITERIA
from mpvbench.report._time import local_time, zone_label

__all__ = ["build_report", "REPORT_FILE", "TABLE_COLUMNS", "COLUMN_LABELS"]

logger = logging.getLogger(__name__)

#: file name of the report inside the results folder (default output)
REPORT_FILE = "report.html"
#: metric columns of the table, in this order, when present
TABLE_COLUMNS = (
    "alpha",
    "alpha_pide",
    "pv_penetration_pide",
    "paper_vm_pu",
    "paper_gl_mwh",
    "paper_tl_percent",
    "paper_ll_percent",
    "vm_min_pu",
    "vm_max_pu",
    "en50160_over_count",
    "vde4105_rise_count",
    "line_overload_count",
    "reverse_flow_mwh",
    "q_pv_mvarh",
    "self_sufficiency",
    "bes_cycles",
)
#: column of scenarios/metrics -> (label, unit) of the metrics table
COLUMN_LABELS = {
    "scenario_id": ("scenario", ""),
    "beta": ("β: share of load buses with an MPV", "-"),
    "gamma1_w": ("γ1: MPV inverter limit", "W"),
    "gamma2_wp": ("γ2: MPV module power", "Wp"),
    "alpha_target": ("target MPV penetration", "-"),
    "strategy": ("battery strategy", ""),
    "qcontrol.mode": ("reactive power control", ""),
    "alpha": ("α: MPV energy / load energy", "-"),
    "alpha_pide": ("α as the authors' code computes it", "-"),
    "pv_penetration_pide": ("PV penetration as the authors' code computes it", "-"),
    "paper_vm_pu": ("VM: mean bus voltage", "pu"),
    "paper_gl_mwh": ("GL: line and transformer losses", "MWh"),
    "paper_tl_percent": ("TL: mean transformer loading", "%"),
    "paper_ll_percent": ("LL: mean line loading", "%"),
    "vm_min_pu": ("lowest bus voltage", "pu"),
    "vm_max_pu": ("highest bus voltage", "pu"),
    "en50160_over_count": ("bus-steps above 1.10 pu (EN 50160)", "count"),
    "vde4105_rise_count": (
        "bus-steps more than 3 % above the MV slack voltage (not the MPVs' rise: see the headline)",
        "count",
    ),
    "line_overload_count": ("line-steps above 100 %", "count"),
    "reverse_flow_mwh": ("reverse flow at the transformer", "MWh"),
    "q_pv_mvarh": ("reactive energy of the PV inverters", "Mvarh"),
    "self_sufficiency": ("self-sufficiency of the grid", "-"),
    "bes_cycles": ("battery full cycles", "-"),
}
#: kept for results written before the paper columns existed (see compare.py)
_LEGACY = LEGACY_COLUMNS

_CSS = """
body { font-family: sans-serif; margin: 1.2em auto; max-width: 1240px; color: #222;
       padding: 0 0.6em; }
h1 { font-size: 1.4em; margin: 0.2em 0; }
h2 { font-size: 1.15em; margin-top: 1.8em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.8em; }
td, th { border: 1px solid #ccc; padding: 2px 6px; text-align: right; vertical-align: top; }
th { background: #f3f3f3; white-space: normal; overflow-wrap: break-word; hyphens: auto; }
img { max-width: 100%; display: block; margin: 0.5em 0; }
.wide { overflow-x: auto; }
.note { color: #555; font-size: 0.85em; margin: 0.3em 0; }
th .unit { font-weight: normal; }
th code { font-weight: normal; font-size: 0.85em; color: #666; word-break: break-all; }
table.metrics th { min-width: 6.5em; max-width: 11em; }
table.headline { width: 100%; table-layout: fixed; font-size: 0.78em; }
table.headline td, table.headline th { text-align: left; overflow-wrap: break-word; }
table.headline th.criterion { width: 12.5%; }
table.headline th.scenario { width: 12%; }
table.headline th.kit { width: 9%; }
td.pass { background: #eef8ee; } td.fail { background: #fcebea; }
td.unknown { background: #f4f4f4; }
.verdict { font-weight: bold; padding: 0 4px; border-radius: 3px; color: white; }
td.pass .verdict { background: #2e7d32; } td.fail .verdict { background: #c62828; }
td.unknown .verdict { background: #757575; }
.where, .base, .small { color: #444; font-size: 0.92em; }
p.summary { font-size: 0.9em; margin: 0.4em 0; }
dl.criteria { font-size: 0.8em; color: #444; margin: 0.4em 0; }
dl.criteria dt { font-weight: bold; float: left; clear: left; margin-right: 0.4em; }
dl.criteria dd { margin: 0 0 0.15em 0; }
"""

_NOT_LOCATED = 'not located: no per-step tables (outputs = "metrics")'


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(alt)}">'


def _read(path: Path, name: str, columns: list[str], scenario_ids=None) -> pd.DataFrame:
    file = path / f"{name}.parquet"
    if not file.is_file():
        return pd.DataFrame(columns=columns)
    from mpvbench.simulate.study import read_results_table

    filters = [("scenario_id", "in", list(scenario_ids))] if scenario_ids is not None else None
    return read_results_table(file, columns=columns, filters=filters)


def _label(row: pd.Series, keys: list[str]) -> str:
    return ", ".join(f"{k}={row[k]}" for k in keys) if keys else str(row["scenario_id"])


def _e(text: Any) -> str:
    return html.escape(str(text))


def _finite(x: Any) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def _energy(mwh: float, unit: str = "MWh") -> str:
    if not _finite(mwh):
        return "n/a"
    return f"{mwh * 1e3:.3g} kWh" if unit == "kWh" else f"{mwh:,.3f} MWh"


def _energy_units(ctx: ReportContext) -> dict[str, str]:
    """One energy unit per criterion for the whole table: kWh when every value is below 1 MWh."""
    units = {}
    for key in ("reverse_flow", "losses"):
        values = [
            abs(float(r[k]))
            for rows in ctx.headline.values()
            for r in rows
            if r["criterion"] == key
            for k in ("value", "baseline_value")
            if _finite(r[k])
        ]
        units[key] = "kWh" if values and max(values) < 1.0 else "MWh"
    return units


def _hours(h: float) -> str:
    return f"{h:g} h" if _finite(h) else "n/a"


# --- headline ------------------------------------------------------------------------------------


def _value_text(row: dict[str, Any], unit: str = "MWh") -> tuple[str, str]:
    """(main figure, the same without MPVs) of one headline row, as HTML; ``unit`` of energy."""
    c, v, v2 = row["criterion"], row["value"], row["value2"]
    b, b2 = row["baseline_value"], row["baseline_value2"]
    has_base = _finite(b)
    if c == "en50160":
        main = f"highest {v:.3f} pu, lowest {v2:.3f} pu"
        base = f"β = 0: {b:.3f} / {b2:.3f} pu" if has_base else ""
    elif c == "vde4105":
        if not _finite(v):
            main = "n/a"
        elif row["note"].startswith("upper bound"):
            main = f"at most {100 * v:.2f} %"
        else:
            main = f"{100 * v:.2f} % ({v:.4f} pu)"
            if _finite(v2) and v2 > 0:
                main += f"; {int(v2)} bus-steps above 3 %"
        base = "against the same steps without MPVs" if row["verdict"] != "unknown" else ""
    elif c in ("line", "trafo"):
        main = f"peak {v:.1f} %, mean {v2:.1f} %" if _finite(v) else "n/a"
        base = f"β = 0: peak {b:.1f} %, mean {b2:.1f} %" if has_base else ""
    elif c == "reverse_flow":
        main = f"{_hours(v2)}, {_energy(v, unit)}"
        base = f"β = 0: {_hours(b2)}, {_energy(b, unit)}" if has_base else ""
    else:  # losses
        main = _energy(v, unit)
        if has_base and b > 0:
            main += f" ({100 * (v - b) / b:+.1f} % against β = 0)"
        base = f"β = 0: {_energy(b, unit)}" if has_base else ""
    return _e(main), _e(base)


def _criterion_cell(row: dict[str, Any], unit: str = "MWh") -> str:
    verdict = row["verdict"]
    main, base = _value_text(row, unit)
    value = row["value"]
    lines = [f'<span class="verdict">{verdict.upper()}</span> <b>{main}</b>']
    if row["where"]:
        lines.append(f'<span class="where">{_e(row["where"])}</span>')
    if row["note"]:
        lines.append(f'<span class="small">{_e(row["note"])}</span>')
    if base:
        lines.append(f'<span class="base">{base}</span>')
    data_value = repr(float(value)) if _finite(value) else ""
    return (
        f'<td class="{verdict}" data-criterion="{row["criterion"]}" data-verdict="{verdict}" '
        f'data-value="{data_value}">' + "<br>".join(lines) + "</td>"
    )


def _mpv_cell(fact: dict[str, Any]) -> str:
    n = fact["n_mpv"]
    if n is None:
        return "<td>not recorded</td>"
    if n == 0:
        return '<td data-mpv="0">none</td>'
    text = (
        f"<b>{n} × {fact['mpv_wp'] / 1e3:.2f} kWp = {fact['mpv_kwp']:.1f} kWp</b><br>"
        f'<span class="small">inverters {n} × {fact["mpv_va"]:g} VA</span>'
    )
    return f'<td data-mpv="{n}" data-kwp="{fact["mpv_kwp"]:.6g}">{text}</td>'


def _bes_cell(fact: dict[str, Any]) -> str:
    n = fact["n_bes"]
    if n is None:
        return "<td>grid not readable</td>"
    if n == 0:
        return '<td data-bes="0">none</td>'
    units = "1 unit" if n == 1 else f"{n} units"
    text = f"<b>{units}: {fact['bes_kwh']:.1f} kWh, {fact['bes_kw']:.1f} kW</b>"
    if fact["n_pv"]:
        pv = f"other PV: {fact['n_pv']} systems, {fact['pv_kwp']:.1f} kWp"
        text += f'<br><span class="small">{pv}</span>'
    return f'<td data-bes="{n}" data-kwh="{fact["bes_kwh"]:.6g}">{text}</td>'


def _summary(ctx: ReportContext) -> str:
    n = len(ctx.headline)
    titles = {c.key: c.title for c in CRITERIA}
    failed, unknown, passed = [], [], []
    for c in CRITERIA:
        fails = [s for s, rows in ctx.headline.items() if _by(rows, c.key)["verdict"] == "fail"]
        unk = [s for s, rows in ctx.headline.items() if _by(rows, c.key)["verdict"] == "unknown"]
        if fails:
            ids = ", ".join(fails[:5]) + (", ..." if len(fails) > 5 else "")
            failed.append(f"{titles[c.key]} in {len(fails)} of {n} ({ids})")
        elif unk:
            unknown.append(f"{titles[c.key]} in {len(unk)} of {n}")
        else:
            passed.append(titles[c.key])
    parts = []
    if failed:
        parts.append("<b>Fails:</b> " + _e("; ".join(failed)) + ".")
    if passed:
        parts.append("<b>Passes in every scenario:</b> " + _e(", ".join(passed)) + ".")
    if unknown:
        parts.append("<b>Not decided:</b> " + _e("; ".join(unknown)) + ".")
    return '<p class="summary">' + " ".join(parts) + "</p>"


def _by(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    return next(r for r in rows if r["criterion"] == key)


_DEFINITIONS = {
    "en50160": "every LV bus voltage (15-minute means) inside 0.90-1.10 pu; binds at the side "
    "with the smaller margin",
    "vde4105": "the voltage rise the MPVs cause, each bus and step against the same scenario "
    "without MPVs (β = 0), at most 3 % of nominal (VDE-AR-N 4105 5.3.2)",
    "line": "the most loaded line at its worst step at most 100 %; mean over lines and steps "
    "(the paper's LL) beside it",
    "trafo": "the MV/LV transformer at its worst step at most 100 %; mean over the steps (TL)",
    "reverse_flow": "hours and energy of power fed back through the transformer into the MV grid; "
    "the criterion is none at all",
    "losses": "line and transformer losses over the period, not above those without MPVs",
}


def _headline_html(ctx: ReportContext) -> list[str]:
    config = ctx.result.config
    parts = [
        '<h2 id="headline">Does the grid meet its limits? What do the MPVs change?</h2>',
        f'<p class="note baseline">{_e(ctx.baseline_note)}</p>',
    ]
    if len(ctx.headline) > 1:
        parts.append(_summary(ctx))
    head = (
        '<tr><th class="scenario">scenario</th><th class="kit">MPVs</th>'
        '<th class="kit">batteries</th>'
        + "".join(
            f'<th class="criterion" data-criterion="{c.key}">{_e(c.title)}'
            f'<br><span class="unit">{_e(c.limit)}</span></th>'
            for c in CRITERIA
        )
        + "</tr>"
    )
    rows = [f'<table class="headline">{head}']
    units = _energy_units(ctx)
    for _, scenario in ctx.table.iterrows():
        sid = str(scenario["scenario_id"])
        fact = ctx.facts[sid]
        label = ctx.labels.get(sid, "")
        name = f"<b>{_e(sid)}</b>" + (f"<br>{_e(label)}" if label and label != sid else "")
        if fact["dead_band"]:
            name += f'<br><span class="small deadband">{_e(fact["dead_band"])}</span>'
        cells = "".join(
            _criterion_cell(r, units.get(r["criterion"], "MWh")) for r in ctx.headline[sid]
        )
        rows.append(
            f'<tr data-scenario="{_e(sid)}"><td>{name}</td>{_mpv_cell(fact)}{_bes_cell(fact)}'
            f"{cells}</tr>"
        )
    rows.append("</table>")
    parts.extend(rows)
    times = "start of the 15-minute step"
    if ctx.has_steps:
        ts = ctx.steps(str(ctx.table["scenario_id"].iloc[0])).bus["ts"]
        times += f", local time {zone_label(ts)}"
    else:
        times = _NOT_LOCATED.replace(
            "not located", "where and when a criterion binds is not located"
        )
    parts.append(
        '<dl class="criteria">'
        + "".join(f"<dt>{_e(c.title)}:</dt><dd>{_e(_DEFINITIONS[c.key])}</dd>" for c in CRITERIA)
        + f"<dt>Times:</dt><dd>{_e(times)}; {config.base.n_steps} steps from "
        f"{_e(config.base.start)}</dd></dl>"
    )
    return parts


# --- figures of one scenario ---------------------------------------------------------------------


def _bus_order(grid) -> tuple[list[int], list[str], list[tuple[int, str]]]:
    """Buses by feeder (busbar first) and distance, their labels, and the feeder groups."""
    frame = pd.DataFrame({"distance_km": grid.distance_km, "feeder": grid.feeder})
    frame["group"] = frame["feeder"].where(frame["feeder"] >= 0, -1)
    frame = frame.sort_values(["group", "distance_km"], kind="stable")
    order = [int(b) for b in frame.index]
    labels = [f"bus {b} · {frame.at[b, 'distance_km']:.2f} km" for b in order]
    groups, seen = [], set()
    for i, (_, row) in enumerate(frame.iterrows()):
        zone = int(row["feeder"])
        if zone not in seen:
            seen.add(zone)
            groups.append((i, "busbar" if zone < 0 else f"feeder {zone + 1}"))
    return order, labels, groups


def _scenario_figures(ctx: ReportContext, sid: str) -> tuple[list[str], list[str]]:
    """HTML of the feeder profile and of the heat maps of one scenario."""
    steps = ctx.steps(sid)
    grid = ctx.grids.get(sid)
    label = ctx.labels.get(sid, "")
    title = f"{sid}: {label}" if label and label != sid else sid
    if steps is None or steps.empty:
        return [], []
    bus = steps.bus
    if grid is not None:
        bus = bus[bus["bus"].isin(grid.lv_buses)]
    base = ctx.base_steps(sid)
    rise = None
    if base is not None and not base.empty:
        merged = bus.merge(
            base.bus[["step", "bus", "vm_pu"]], on=["step", "bus"], suffixes=("", "_0")
        )
        merged["rise_pu"] = merged["vm_pu"] - merged["vm_pu_0"]
        rise = merged
    window = f"{bus['step'].nunique()} steps, {_local_span(bus['ts'])}" if len(bus) else ""
    profile_html, heat_html = [], []
    if grid is not None and len(grid.distance_km):
        per_bus = bus.groupby("bus")["vm_pu"].agg(["min", "max"])
        profile = pd.DataFrame(
            {
                "distance_km": grid.distance_km,
                "feeder": grid.feeder,
                "vm_min_pu": per_bus["min"],
                "vm_max_pu": per_bus["max"],
            }
        )
        if rise is not None:
            profile["base_vm_max_pu"] = rise.groupby("bus")["vm_pu_0"].max()
            profile["rise_max_pu"] = rise.groupby("bus")["rise_pu"].max()
        mark = None
        top = next((r for r in ctx.headline.get(sid, []) if r["criterion"] == "en50160"), None)
        if top is not None and top["bus"] >= 0 and top["where"].startswith("highest"):
            when = local_time(top["ts"]) if not pd.isna(top["ts"]) else ""
            mark = (int(top["bus"]), f"highest {top['value']:.3f} pu: bus {top['bus']}, {when}")
        png = figures.feeder_profile_figure(
            profile,
            grid.edges,
            heads=grid.feeder_head,
            title=f"{title}: voltage over {window}",
            mark=mark,
        )
        if png is not None:
            profile_html.append(_img(png, f"voltage profile along the feeders of {sid} ({label})"))
        order, labels, groups = _bus_order(grid)
    else:
        order, labels, groups = None, None, ()
    png = figures.voltage_heatmap(
        bus, title=f"{title}: bus voltage", order=order, row_labels=labels, groups=groups
    )
    if png is not None:
        heat_html.append(_img(png, f"voltage heat map of {sid} ({label})"))
    if rise is not None:
        png = figures.voltage_heatmap(
            rise,
            value="rise_pu",
            title=f"{title}: voltage rise by the MPVs (against β = 0)",
            order=order,
            row_labels=labels,
            groups=groups,
        )
        if png is not None:
            heat_html.append(_img(png, f"MPV voltage rise heat map of {sid} ({label})"))
    return profile_html, heat_html


def _local_span(ts: pd.Series) -> str:
    """``2016-07-25 10:00-13:45 CEST`` within a day and a zone, else ``... to ...``."""
    first, last = local_time(ts.min()), local_time(ts.max())
    if first[:10] == last[:10] and first.split()[-1] == last.split()[-1]:
        return f"{first[:16]}-{last[11:]}"
    return f"{first} to {last}"


# --- metrics table -------------------------------------------------------------------------------


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "<td></td>"
    if isinstance(value, (float, np.floating)):
        return f"<td>{float(value):.5g}</td>"
    return f"<td>{_e(value)}</td>"


def _metrics_html(ctx: ReportContext) -> list[str]:
    table = ctx.table
    cols = ["scenario_id", *ctx.swept] + [
        c for c in TABLE_COLUMNS if c in table.columns and c not in ctx.swept
    ]
    dropped = [c for c in cols if c != "scenario_id" and table[c].isna().all()]
    cols = [c for c in cols if c not in dropped]
    head = []
    for c in cols:
        name, unit = COLUMN_LABELS.get(c, (c, ""))
        unit_html = f'<br><span class="unit">[{_e(unit)}]</span>' if unit else ""
        code = f"<br><code>{_e(c)}</code>" if name != c else ""
        head.append(f'<th title="{_e(c)}">{_e(name)}{unit_html}{code}</th>')
    rows = ['<div class="wide"><table class="metrics"><tr>' + "".join(head) + "</tr>"]
    for _, r in table.iterrows():
        rows.append("<tr>" + "".join(_cell(r[c]) for c in cols) + "</tr>")
    rows.append("</table></div>")
    conventions = str(getattr(ctx.result.config.base, "conventions", "mpvbench"))
    note = (
        "VM, GL, TL, LL are the paper's four figures as the "
        f'"{conventions}" conventions define them (docs/conventions.md); the column names of '
        "metrics.parquet are given in grey."
    )
    if dropped:
        note += " Left out, without a value in any scenario: " + ", ".join(dropped) + "."
    return ["<h2>Metrics</h2>", f'<p class="note">{_e(note)}</p>', *rows]


#: the metrics whose Monte Carlo spread the report tables per sweep point
SPREAD_COLUMNS = (
    "alpha",
    "vm_max_pu",
    "vde4105_rise_max_pu",
    "line_loading_max_percent",
    "trafo_loading_max_percent",
    "reverse_flow_mwh",
    "gl_mwh",
)


def _spread_html(ctx: ReportContext) -> list[str]:
    """Per sweep point, the mean and 5th-95th percentile of the main metrics over the repeats."""
    result = ctx.result
    if int(getattr(result.config, "repeats", 1)) <= 1:
        return []
    spread = result.summary()
    swept = [k for k in result.config.sweep if k in spread.columns]
    names = [c for c in SPREAD_COLUMNS if c in set(spread["metric"]) and c not in swept]
    spread = spread[spread["metric"].isin(names)]
    if spread.empty:
        return []
    head = []
    for c in [*swept, *names]:
        name, unit = COLUMN_LABELS.get(c, (c, ""))
        unit_html = f'<br><span class="unit">[{_e(unit)}]</span>' if unit else ""
        head.append(f'<th title="{_e(c)}">{_e(name)}{unit_html}</th>')
    rows = ['<div class="wide"><table class="metrics"><tr>' + "".join(head) + "</tr>"]
    for _, part in spread.groupby("point", sort=True):
        by = part.set_index("metric")
        cells = [_cell(part.iloc[0][k]) for k in swept]
        for c in names:
            if c not in by.index or int(by.at[c, "n"]) == 0:
                cells.append("<td></td>")
                continue
            r = by.loc[c]
            cells.append(
                f'<td>{float(r["mean"]):.4g}<br><span class="unit">'
                f"{float(r['p5']):.4g} - {float(r['p95']):.4g}</span></td>"
            )
        rows.append("<tr>" + "".join(cells) + "</tr>")
    rows.append("</table></div>")
    n = int(spread["n"].max())
    note = (
        f"Each sweep point ran {result.config.repeats} times with independent seeded placements, "
        "battery parameters and noise: the mean and, below it, the 5th - 95th percentile over "
        f"the repetitions (up to {n} finite values; linear interpolation). Every metric's spread "
        "is in summary.parquet."
    )
    return [
        "<h2>Spread over the Monte Carlo repetitions</h2>",
        f'<p class="note">{_e(note)}</p>',
        *rows,
    ]


def _sources_html(table: pd.DataFrame) -> list[str]:
    parts = ["<h2>MPV data sources</h2>"]
    source_cols = [c for c in ("profile_source_used", "mpv_fallback_steps") if c in table]
    if "profile_source_used" in table:
        counts = table["profile_source_used"].replace("", "none").value_counts()
        parts.append("<table><tr><th>profile source</th><th>scenarios</th></tr>")
        parts.extend(f"<tr><th>{_e(k)}</th><td>{int(v)}</td></tr>" for k, v in counts.items())
        parts.append("</table>")
    if "mpv_fallback_steps" in table:
        parts.append(
            f"<p>Store steps filled from SimBench profiles: "
            f"{int(table['mpv_fallback_steps'].sum())} (summed over scenarios and zones).</p>"
        )
    value_cols = [c for c in table.columns if c.startswith("mpv_values_")]
    if value_cols:
        totals = table[value_cols].fillna(0).sum()
        n = float(totals.sum()) or 1.0
        parts.append(
            "<table><tr><th>MPV values from the store's profiles</th><th>count</th>"
            "<th>share [%]</th></tr>"
        )
        for col, value in totals.items():
            parts.append(
                f"<tr><th>{_e(col.removeprefix('mpv_values_'))}</th>"
                f"<td>{int(value):,}</td><td>{100 * value / n:.1f}</td></tr>"
            )
        parts.append("</table>")
    if "profile_note" in table:
        for note in sorted({str(x) for x in table["profile_note"] if isinstance(x, str) and x}):
            parts.append(f'<p class="note">{_e(note)}</p>')
    if not source_cols and not value_cols:
        parts.append('<p class="note">These results do not record their data sources.</p>')
    return parts


def _paper_figures(ctx: ReportContext) -> list[str]:
    config, path, table, labels = ctx.result.config, ctx.path, ctx.table, ctx.labels
    parts = []
    if "beta" in config.sweep:
        png = figures.sensitivity_figure(table)
        if png is not None:
            parts.append("<h2>Sensitivity to the MPV concentration (paper Fig. 4)</h2>")
            parts.append(_img(png, "paper metrics against beta"))
    if "qcontrol.mode" in config.sweep and ctx.has_steps:
        bus = _read(path, "bus", ["scenario_id", "ts", "bus", "vm_pu"])
        element = _read(path, "element", ["scenario_id", "ts", "element_type", "q_mvar"])
        dead = {
            sid: "inside the dead band at every step"
            for sid, fact in ctx.facts.items()
            if "at any of the" in fact["dead_band"] or "at any step" in fact["dead_band"]
        }
        png = figures.qcontrol_figure(bus, element, labels, dead_band=dead)
        if png is not None:
            parts.append("<h2>Reactive power control modes (paper Fig. 5)</h2>")
            parts.append(_img(png, "mean voltage and DER reactive power per Q mode"))
            for sid in dead:
                note = f"{labels.get(sid, sid)}: {ctx.facts[sid]['dead_band']}."
                parts.append(f'<p class="note">{_e(note)}</p>')
    if "strategy" in config.sweep and ctx.has_steps:
        storage = _read(path, "storage", ["scenario_id", "ts", "storage", "bus", "soc", "p_mw"])
        line = _read(path, "line", ["scenario_id", "ts", "line", "loading_percent"])
        png = figures.strategy_figure(storage, line, labels)
        if png is not None:
            parts.append("<h2>BES strategies (paper Fig. 6)</h2>")
            parts.append(_img(png, "BES power, SoC and line loading per strategy"))
    return parts


def build_report(
    results_dir: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    max_figures: int = 6,
    baseline: str = "auto",
    progress: Any = False,
    max_heatmaps: int | None = None,
) -> Path:
    """Write the HTML report of a results folder.

    Parameters
    ----------
    results_dir : path
        A folder written by :func:`mpvbench.simulate.run_study`.
    out : path, optional
        The HTML file to write [default: ``RESULTS_DIR/report.html``].
    max_figures : int
        Feeder profiles and heat maps for at most this many scenarios (the first ones).
    baseline : {"auto", "existing", "none"}
        The beta = 0 baseline: "auto" runs it when the study has none (once: it is kept in
        ``RESULTS_DIR/baseline-beta0/``); "existing" only uses what is there; "none" leaves the
        MPVs' voltage rise and the change of the losses undecided.
    progress : bool or callable
        Progress bar (or callback) of a baseline run, see :func:`mpvbench.simulate.run_study`.
    max_heatmaps : int, optional
        Former name of ``max_figures``.

    Returns
    -------
    Path
        The report file.

    Raises
    ------
    MpvbenchError
        ``results_dir`` is not a results folder.
    """
    from mpvbench import __version__

    if max_heatmaps is not None:
        max_figures = max_heatmaps
    path = Path(results_dir)
    ctx = build_context(path, baseline=baseline, progress=progress)
    config = ctx.result.config
    scenarios = ctx.result.scenarios
    conventions = str(getattr(config.base, "conventions", "mpvbench"))
    parts: list[str] = [
        f"<h1>{_e(config.name)}</h1>",
        '<p class="note">'
        + _e(
            f"{len(scenarios)} scenarios on {config.base.grid}, {config.base.n_steps} steps of "
            f"{config.base.step_minutes} min from {config.base.start}; conventions "
            f'"{conventions}"; outputs "{config.outputs}". Report by mpvbench {__version__}, '
            f"{dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC."
        )
        + "</p>",
        *_headline_html(ctx),
    ]

    ids = [str(s) for s in scenarios["scenario_id"][:max_figures]]
    profiles, heats = [], []
    for sid in ids:
        p, h = _scenario_figures(ctx, sid)
        profiles.extend(p)
        heats.extend(h)
    parts.append("<h2>Voltage along the feeders</h2>")
    if profiles:
        parts.append(
            '<p class="note">Distance from the transformer\'s LV bus along the lines '
            "(pandapower.topology.calc_distance_to_bus on the scenario's saved grid), a colour "
            "per feeder; per bus the band from its lowest to its highest voltage over the steps; "
            "below, the largest rise the MPVs cause at each bus.</p>"
        )
        parts.extend(profiles)
    elif not ctx.has_steps:
        parts.append(
            f'<p class="note">No feeder profiles: {_e(_NOT_LOCATED.split(": ", 1)[1])}.</p>'
        )
    else:
        parts.append('<p class="note">No feeder profiles: the saved grids are not readable.</p>')
    parts.append("<h2>Bus voltages per step</h2>")
    if ctx.has_steps:
        parts.append(
            '<p class="note">Buses from the busbar down each feeder by distance; the colour scale '
            "is fitted to the values (the limits are marked in red where they fall inside it, "
            "and outlined where the values cross them).</p>"
        )
        parts.extend(heats)
        if len(scenarios) > len(ids):
            parts.append(
                f'<p class="note">Figures of the first {len(ids)} of {len(scenarios)} '
                "scenarios (--max-figures).</p>"
            )
    else:
        parts.append('<p class="note">No per-step tables in this folder (outputs = "metrics").</p>')

    parts.extend(_spread_html(ctx))
    parts.extend(_metrics_html(ctx))
    parts.extend(_sources_html(ctx.table))
    parts.extend(_paper_figures(ctx))

    out_path = Path(out) if out is not None else path / REPORT_FILE
    write_page(out_path, f"{config.name} - mpvbench report", parts)
    logger.debug("report written to %s", out_path)
    return out_path


def write_page(out_path: Path, title: str, parts: list[str], css: str = "") -> None:
    """Write one self-contained HTML page: ``title``, the report's style sheet (plus ``css``)
    and the body ``parts`` (HTML fragments, already escaped); atomically (a temporary file in the
    same folder, then renamed)."""
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{html.escape(title)}</title>"
        '<link rel="icon" href="data:,">'
        f"<style>{_CSS}{css}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n"
    )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.name}.tmp-{os.getpid()}")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, out_path)
