"""Two runs of a study side by side (``mpvbench report RESULTS_DIR --compare OTHER_DIR``).

>>> from mpvbench.report import build_comparison
>>> build_comparison("results/demo", "results/demo-rerun-3f2a9c1e")    # doctest: +SKIP
PosixPath('results/demo/compare-demo-rerun-3f2a9c1e.html')

The typical pair is a study and its re-run on a newer data release
(``mpvbench simulate --rerun RESULTS_DIR --store NEW_STORE``). The page shows:

* the data identity of each run (``run.json``): store path, MPVBench release ids, the content
  hash of the store's profile files, ingest ids and the mpvbench version, and the differences of
  the two studies as run (none for a re-run);
* a metrics table, one row per scenario and metric: the value of run A, of run B, the difference
  ``B - A`` and the relative change ``(B - A) / |A|`` [%] (empty where ``A`` is 0 and ``B`` is
  not); scenarios only one run holds are listed below it;
* one figure: the paper's four metrics per scenario, a bar for each run.

Like the single-folder report the page has no script and loads nothing from outside.
"""

from __future__ import annotations

import datetime as dt
import html
import logging
import math
import os
from pathlib import Path

import pandas as pd

from mpvbench.errors import MpvbenchError
from mpvbench.report import figures
from mpvbench.report.html import _LEGACY, TABLE_COLUMNS, _img, _label, write_page

__all__ = ["build_comparison", "comparison_table", "RUN_LABELS"]

logger = logging.getLogger(__name__)

#: how the page names the two runs
RUN_LABELS = ("A", "B")
#: metric columns compared, in this order, when both runs have them
COMPARE_COLUMNS = tuple(c for c in TABLE_COLUMNS if c != "alpha_pide")


def _metrics(result) -> pd.DataFrame:
    metrics = result.metrics.copy()
    for new, old in _LEGACY.items():
        if new not in metrics.columns and old in metrics.columns:
            metrics[new] = metrics[old]
    return metrics


def _relative_percent(a: float, b: float) -> float:
    """``(b - a) / |a|`` [%]; 0 when both are 0, NaN when only ``a`` is 0 or either is NaN."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if a == 0.0:
        return 0.0 if b == 0.0 else math.nan
    return 100.0 * (b - a) / abs(a)


def comparison_table(metrics_a: pd.DataFrame, metrics_b: pd.DataFrame) -> pd.DataFrame:
    """One row per scenario (in both runs) and metric: the two values, difference, change.

    Parameters
    ----------
    metrics_a, metrics_b : DataFrame
        ``metrics.parquet`` of the two runs.

    Returns
    -------
    DataFrame
        ``scenario_id, metric, a, b, difference`` (``b - a``, in the metric's unit) and
        ``relative_percent`` (``(b - a) / |a|`` [%]), scenarios in the order of run A, metrics
        in the order of :data:`COMPARE_COLUMNS`.
    """
    cols = [
        c
        for c in COMPARE_COLUMNS
        if c in metrics_a.columns
        and c in metrics_b.columns
        and not (metrics_a[c].isna().all() and metrics_b[c].isna().all())
    ]
    both = metrics_a[["scenario_id", *cols]].merge(
        metrics_b[["scenario_id", *cols]], on="scenario_id", suffixes=("_a", "_b"), sort=False
    )
    rows = []
    for _, row in both.iterrows():
        for c in cols:
            a, b = float(row[f"{c}_a"]), float(row[f"{c}_b"])
            rows.append(
                {
                    "scenario_id": row["scenario_id"],
                    "metric": c,
                    "a": a,
                    "b": b,
                    "difference": b - a,
                    "relative_percent": _relative_percent(a, b),
                }
            )
    return pd.DataFrame(
        rows, columns=["scenario_id", "metric", "a", "b", "difference", "relative_percent"]
    )


def _fmt(x: float, spec: str = ".6g") -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _identity_rows(results: list) -> list[str]:
    def store(r, key):
        return (r.identity.get("store") or {}).get(key)

    def ids(values) -> str:
        if values is None:
            return "not recorded"
        return ", ".join(values) if values else "none"

    fields = [
        ("results folder", lambda r: str(r.path)),
        ("store", lambda r: store(r, "path") or "none (SimBench PV profiles)"),
        ("release ids", lambda r: ids(store(r, "release_ids"))),
        ("profiles sha256", lambda r: store(r, "profiles_sha256") or "not recorded"),
        ("ingest ids", lambda r: ids(store(r, "ingest_ids"))),
        ("mpvbench", lambda r: str(r.identity.get("mpvbench") or "not recorded")),
    ]
    rows = ["<tr><th></th>" + "".join(f"<th>run {x}</th>" for x in RUN_LABELS) + "</tr>"]
    for name, get in fields:
        cells = "".join(f'<td class="id">{html.escape(get(r))}</td>' for r in results)
        rows.append(f"<tr><th>{html.escape(name)}</th>{cells}</tr>")
    return rows


def _study_differences(a, b) -> list[str]:
    from mpvbench.simulate.config import _flatten

    fa, fb = _flatten(a.config.to_dict()), _flatten(b.config.to_dict())
    return [
        f"{key}: {fa.get(key, '<unset>')!r} in A, {fb.get(key, '<unset>')!r} in B"
        for key in sorted(set(fa) | set(fb))
        if fa.get(key, "<unset>") != fb.get(key, "<unset>")
    ]


def build_comparison(
    results_a: str | os.PathLike[str],
    results_b: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
) -> Path:
    """Write the HTML page that puts two results folders side by side.

    Parameters
    ----------
    results_a, results_b : path
        Folders written by :func:`mpvbench.simulate.run_study` (run A, usually the first run,
        and run B, e.g. its re-run on a newer store).
    out : path, optional
        The HTML file to write [default: ``RESULTS_A/compare-<name of RESULTS_B>.html``].

    Returns
    -------
    Path
        The page.

    Raises
    ------
    MpvbenchError
        A folder is not a results folder, or the two runs have no scenario in common.
    """
    from mpvbench import __version__
    from mpvbench.simulate.study import open_results

    results = []
    for folder in (results_a, results_b):
        path = Path(folder)
        if not path.is_dir():
            raise MpvbenchError(f"results folder not found: {path}")
        results.append(open_results(path))
    ra, rb = results
    ma, mb = _metrics(ra), _metrics(rb)
    table = comparison_table(ma, mb)
    ids_a, ids_b = list(ma["scenario_id"]), list(mb["scenario_id"])
    common = [s for s in ids_a if s in set(ids_b)]
    if not common:
        raise MpvbenchError(
            f"{ra.path} and {rb.path} have no scenario in common: not runs of the same study"
        )
    swept = [k for k in ra.config.sweep if k in ra.scenarios.columns]
    labels = {r["scenario_id"]: _label(r, swept) for _, r in ra.scenarios.iterrows() if swept} or {
        s: s for s in common
    }

    parts = [
        f"<h1>{html.escape(ra.config.name)}: two runs compared</h1>",
        '<p class="note">'
        + html.escape(
            f"Run A: {ra.path}; run B: {rb.path}. {len(common)} scenarios in both. Report by "
            f"mpvbench {__version__}, {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC."
        )
        + "</p>",
        "<h2>Data of each run</h2>",
        '<table class="identity">',
        *_identity_rows(results),
        "</table>",
    ]
    diffs = _study_differences(ra, rb)
    if diffs:
        parts.append(
            '<p class="note">The studies differ: ' + html.escape("; ".join(diffs)) + ".</p>"
        )
    else:
        parts.append('<p class="note">Both runs ran the same study.</p>')

    parts.append("<h2>Metrics</h2>")
    parts.append(
        '<p class="note">Difference = B - A in the metric\'s unit; change = (B - A) / |A| [%] '
        "(empty where A is 0 and B is not). paper_* are the paper's four figures (VM, GL, TL, "
        "LL; docs/conventions.md).</p>"
    )
    head = (
        "<tr><th>scenario</th><th>parameters</th><th>metric</th><th>run A</th><th>run B</th>"
        "<th>difference</th><th>change [%]</th></tr>"
    )
    rows = [f'<div class="wide"><table class="compare">{head}']
    for _, r in table.iterrows():
        sid = r["scenario_id"]
        rows.append(
            f"<tr><td>{html.escape(sid)}</td><td>{html.escape(labels.get(sid, ''))}</td>"
            f"<td>{html.escape(r['metric'])}</td><td>{_fmt(r['a'])}</td><td>{_fmt(r['b'])}</td>"
            f"<td>{_fmt(r['difference'], '+.4g')}</td>"
            f"<td>{_fmt(r['relative_percent'], '+.3g')}</td></tr>"
        )
    rows.append("</table></div>")
    parts.extend(rows)
    only = [(x, sorted(set(i) - set(j))) for x, i, j in (("A", ids_a, ids_b), ("B", ids_b, ids_a))]
    for x, missing in only:
        if missing:
            parts.append(f'<p class="note">Only in run {x}: {html.escape(", ".join(missing))}.</p>')

    wide = (
        table.pivot_table(index="scenario_id", columns="metric", values=["a", "b"], sort=False)
        if len(table)
        else None
    )
    png = None
    if wide is not None:
        runs = {x: wide[key].reindex(common) for x, key in zip(RUN_LABELS, ("a", "b"), strict=True)}
        png = figures.comparison_figure(runs, labels=[labels.get(s, s) for s in common])
    if png is not None:
        parts.append("<h2>The paper's metrics per scenario, both runs</h2>")
        parts.append(_img(png, "paper metrics per scenario, run A and run B"))

    out_path = Path(out) if out is not None else ra.path / f"compare-{rb.path.name}.html"
    write_page(
        out_path,
        f"{ra.config.name} - two runs compared - mpvbench report",
        parts,
        css="td.id { text-align: left; font-family: monospace; }\n",
    )
    logger.debug("comparison written to %s", out_path)
    return out_path
