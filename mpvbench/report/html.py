"""The HTML report of a results folder: one self-contained page, figures embedded as PNG.

>>> from mpvbench.report import build_report
>>> build_report("results/case2-qcontrol")          # doctest: +SKIP
PosixPath('results/case2-qcontrol/report.html')

What the page shows, depending on what the study swept and wrote:

* always: the study's name, conventions and size, a metrics table (one row per scenario: the
  swept parameters, the paper's four figures ``paper_*`` and the main indicators) and the counts
  of the MPV data sources the scenarios used (``profile_source_used``, and the store steps filled
  from SimBench, ``mpv_fallback_steps``, where the results record them);
* a sweep over ``beta``: paper Fig. 4 (:func:`mpvbench.report.figures.sensitivity_figure`);
* a sweep over ``qcontrol.mode`` with per-step tables: paper Fig. 5;
* a sweep over ``strategy`` with per-step tables: paper Fig. 6;
* per-step tables: a voltage heat map (bus x step) for the first ``max_heatmaps`` scenarios.

The page has no script and loads nothing from outside: the PNGs are ``data:`` URIs.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import logging
import os
from pathlib import Path

import pandas as pd

from mpvbench.errors import MpvbenchError
from mpvbench.report import figures

__all__ = ["build_report", "REPORT_FILE", "TABLE_COLUMNS"]

logger = logging.getLogger(__name__)

#: file name of the report inside the results folder (default output)
REPORT_FILE = "report.html"
#: metric columns of the table, in this order, when present
TABLE_COLUMNS = (
    "alpha",
    "alpha_pide",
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
#: stand-ins for the paper columns in results written before they existed
_LEGACY = {
    "paper_vm_pu": "vm_mean_pu",
    "paper_gl_mwh": "gl_mwh",
    "paper_tl_percent": "tl_mean_percent",
    "paper_ll_percent": "ll_mean_percent",
}

_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.8em; }
td, th { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
th { background: #f3f3f3; }
img { max-width: 100%; display: block; margin: 0.5em 0; }
.wide { overflow-x: auto; }
.note { color: #555; font-size: 0.9em; }
"""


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


def build_report(
    results_dir: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    max_heatmaps: int = 6,
) -> Path:
    """Write the HTML report of a results folder.

    Parameters
    ----------
    results_dir : path
        A folder written by :func:`mpvbench.simulate.run_study`.
    out : path, optional
        The HTML file to write [default: ``RESULTS_DIR/report.html``].
    max_heatmaps : int
        Voltage heat maps for at most this many scenarios (the first ones).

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
    from mpvbench.simulate.study import open_results

    path = Path(results_dir)
    if not path.is_dir():
        raise MpvbenchError(f"results folder not found: {path}")
    result = open_results(path)
    config = result.config
    scenarios = result.scenarios
    metrics = result.metrics.copy()
    for new, old in _LEGACY.items():
        if new not in metrics.columns and old in metrics.columns:
            metrics[new] = metrics[old]
    swept = [k for k in config.sweep if k in scenarios.columns]
    table = scenarios.merge(metrics.drop(columns=["alpha"], errors="ignore"), on="scenario_id")
    labels = pd.Series(
        [_label(r, swept) for _, r in table.iterrows()], index=table["scenario_id"].to_numpy()
    )
    conventions = str(getattr(config.base, "conventions", "mpvbench"))
    parts: list[str] = [
        f"<h1>{html.escape(config.name)}</h1>",
        '<p class="note">'
        + html.escape(
            f"{len(scenarios)} scenarios on {config.base.grid}, {config.base.n_steps} steps of "
            f"{config.base.step_minutes} min from {config.base.start}; conventions "
            f'"{conventions}"; outputs "{config.outputs}". Report by mpvbench {__version__}, '
            f"{dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC."
        )
        + "</p>",
    ]

    # metrics table
    cols = ["scenario_id", *swept] + [
        c for c in TABLE_COLUMNS if c in table.columns and c not in swept
    ]
    parts.append("<h2>Metrics</h2>")
    parts.append(
        '<p class="note">paper_* are the paper\'s four figures (VM, GL, TL, LL) as the '
        f'"{html.escape(conventions)}" conventions define them (docs/conventions.md).</p>'
    )
    parts.append(
        '<div class="wide">'
        + table[cols].to_html(index=False, float_format=lambda x: f"{x:.5g}", border=0)
        + "</div>"
    )

    # data sources
    parts.append("<h2>MPV data sources</h2>")
    source_cols = [c for c in ("profile_source_used", "mpv_fallback_steps") if c in table]
    if "profile_source_used" in table:
        counts = table["profile_source_used"].replace("", "none").value_counts()
        rows = [
            f"<tr><th>{html.escape(str(k))}</th><td>{int(v)}</td></tr>" for k, v in counts.items()
        ]
        parts.append("<table><tr><th>profile source</th><th>scenarios</th></tr>")
        parts.extend(rows)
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
            "<th>share</th></tr>"
        )
        for col, value in totals.items():
            parts.append(
                f"<tr><th>{html.escape(col.removeprefix('mpv_values_'))}</th>"
                f"<td>{int(value):,}</td><td>{100 * value / n:.1f} %</td></tr>"
            )
        parts.append("</table>")
    notes = table["profile_note"] if "profile_note" in table else None
    if notes is not None:
        for note in sorted({str(x) for x in notes if isinstance(x, str) and x}):
            parts.append(f'<p class="note">{html.escape(note)}</p>')
    if not source_cols and not value_cols:
        parts.append('<p class="note">These results do not record their data sources.</p>')

    # paper figures
    if "beta" in config.sweep:
        png = figures.sensitivity_figure(table)
        if png is not None:
            parts.append("<h2>Sensitivity to the MPV concentration (paper Fig. 4)</h2>")
            parts.append(_img(png, "paper metrics against beta"))
    has_steps = (path / "bus.parquet").is_file()
    if "qcontrol.mode" in config.sweep and has_steps:
        bus = _read(path, "bus", ["scenario_id", "ts", "bus", "vm_pu"])
        element = _read(path, "element", ["scenario_id", "ts", "element_type", "q_mvar"])
        png = figures.qcontrol_figure(bus, element, labels)
        if png is not None:
            parts.append("<h2>Reactive power control modes (paper Fig. 5)</h2>")
            parts.append(_img(png, "mean voltage and DER reactive power per Q mode"))
    if "strategy" in config.sweep and has_steps:
        storage = _read(path, "storage", ["scenario_id", "ts", "storage", "bus", "soc", "p_mw"])
        line = _read(path, "line", ["scenario_id", "ts", "line", "loading_percent"])
        png = figures.strategy_figure(storage, line, labels)
        if png is not None:
            parts.append("<h2>BES strategies (paper Fig. 6)</h2>")
            parts.append(_img(png, "BES power, SoC and line loading per strategy"))

    # heat maps
    parts.append("<h2>Bus voltages per step</h2>")
    if has_steps:
        ids = list(scenarios["scenario_id"][:max_heatmaps])
        bus = _read(path, "bus", ["scenario_id", "step", "bus", "vm_pu"], scenario_ids=ids)
        for sid in ids:
            png = figures.voltage_heatmap(
                bus[bus["scenario_id"] == sid], title=f"{sid}: {labels.get(sid, '')}"
            )
            if png is not None:
                parts.append(_img(png, f"voltage heat map of {sid} ({labels.get(sid, '')})"))
        if len(scenarios) > len(ids):
            parts.append(
                f'<p class="note">Heat maps of the first {len(ids)} of {len(scenarios)} '
                "scenarios.</p>"
            )
    else:
        parts.append('<p class="note">No per-step tables in this folder (outputs = "metrics").</p>')

    out_path = Path(out) if out is not None else path / REPORT_FILE
    write_page(out_path, f"{config.name} - mpvbench report", parts)
    logger.info("report written to %s", out_path)
    return out_path


def write_page(out_path: Path, title: str, parts: list[str], css: str = "") -> None:
    """Write one self-contained HTML page: ``title``, the report's style sheet (plus ``css``)
    and the body ``parts`` (HTML fragments, already escaped)."""
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title>"
        '<link rel="icon" href="data:,">'
        f"<style>{_CSS}{css}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n"
    )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(page, encoding="utf-8")
