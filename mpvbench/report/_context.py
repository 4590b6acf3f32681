"""Everything the report page is made of, read once from a results folder.

:func:`build_context` opens the results, finds (or runs) the beta = 0 baseline, reads each
scenario's grid (names, feeders, distances, batteries) and computes the headline rows
(:mod:`mpvbench.report._headline`). The HTML page and :func:`mpvbench.report._headline.headline`
are both drawn from it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.errors import MpvbenchError
from mpvbench.report._headline import GridInfo, StepTables, grid_info, read_steps, scenario_headline

__all__ = ["ReportContext", "build_context", "BASELINE_MODES"]

logger = logging.getLogger(__name__)

#: what the report does about the beta = 0 baseline
BASELINE_MODES = ("auto", "existing", "none")
#: stand-ins for the paper columns in results written before they existed
LEGACY_COLUMNS = {
    "paper_vm_pu": "vm_mean_pu",
    "paper_gl_mwh": "gl_mwh",
    "paper_tl_percent": "tl_mean_percent",
    "paper_ll_percent": "ll_mean_percent",
}


@dataclass
class ReportContext:
    """A results folder as the report sees it."""

    path: Path
    result: Any  # StudyResult
    table: pd.DataFrame  # scenarios.parquet merged with metrics.parquet
    labels: pd.Series  # scenario id -> label (its swept parameters)
    swept: list[str]
    has_steps: bool
    step_hours: float
    baseline: Any = None  # mpvbench.simulate.baseline.Baseline, or None
    baseline_note: str = ""  # what the page says about the baseline
    grids: dict[str, GridInfo] = field(default_factory=dict)
    facts: dict[str, dict[str, Any]] = field(default_factory=dict)
    headline: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    _steps: dict[tuple[str, str], StepTables] = field(default_factory=dict, repr=False)

    def steps(self, scenario_id: str) -> StepTables | None:
        """The per-step tables of a scenario (None for a metrics-only study)."""
        if not self.has_steps:
            return None
        key = ("study", scenario_id)
        if key not in self._steps:
            self._steps = {k: v for k, v in self._steps.items() if k[0] != "study"}
            self._steps[key] = read_steps(self.path, scenario_id)
        return self._steps[key]

    def base_source(self, scenario_id: str) -> tuple[Any, str] | None:
        """(results, scenario id) of a scenario's baseline, or None."""
        if self.baseline is None or scenario_id not in self.baseline.pairs:
            return None
        return self.baseline.results_of[scenario_id], self.baseline.pairs[scenario_id]

    def base_metrics(self, scenario_id: str) -> pd.Series | None:
        source = self.base_source(scenario_id)
        if source is None:
            return None
        results, bid = source
        rows = results.metrics[results.metrics["scenario_id"] == bid]
        return rows.iloc[0] if len(rows) else None

    def base_steps(self, scenario_id: str) -> StepTables | None:
        source = self.base_source(scenario_id)
        if source is None:
            return None
        results, bid = source
        if not (results.path / "bus.parquet").is_file():
            return None
        key = (str(results.path), bid)
        if key not in self._steps:
            self._steps = {k: v for k, v in self._steps.items() if k[0] == "study"}
            self._steps[key] = read_steps(results.path, bid)
        return self._steps[key]


def _label(row: pd.Series, keys: list[str]) -> str:
    return ", ".join(f"{k}={row[k]}" for k in keys) if keys else str(row["scenario_id"])


def _num(x: Any) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _grid_key(row: pd.Series) -> tuple:
    return tuple(
        str(row.get(k)) for k in ("grid", "pv_at_bes_buses", "trafo_tap_pos", "conventions")
    )


def _grids(ctx: ReportContext) -> None:
    """A :class:`GridInfo` per scenario: from its saved grid, or the study's grid (metrics only)."""
    from mpvbench.simulate.grids import load_grid

    zones = None
    if (ctx.path / "zones.parquet").is_file():
        zones = pd.read_parquet(ctx.path / "zones.parquet")
    cache: dict[tuple, GridInfo | None] = {}
    for _, row in ctx.table.iterrows():
        sid = str(row["scenario_id"])
        key = _grid_key(row)
        if key not in cache:
            saved = ctx.path / "grids" / f"{sid}.json"
            zone = None
            if zones is not None:
                z = zones[zones["scenario_id"] == sid]
                zone = (
                    pd.Series(z["zone"].to_numpy(), index=z["bus"].to_numpy()) if len(z) else None
                )
            try:
                net = load_grid(saved) if saved.is_file() else load_grid(str(row["grid"]))
                cache[key] = grid_info(net, zone)
            except MpvbenchError as exc:
                logger.warning("%s: grid not readable (%s); buses named by index only", sid, exc)
                cache[key] = None
        if cache[key] is not None:
            ctx.grids[sid] = cache[key]


def _facts(ctx: ReportContext, row: pd.Series) -> None:
    """MPVs, batteries, other PV and the Q(V) dead band of a scenario."""
    sid = str(row["scenario_id"])
    grid = ctx.grids.get(sid)
    n_mpv = int(_num(row.get("n_mpv"))) if not math.isnan(_num(row.get("n_mpv"))) else None
    wp = _num(row.get("gamma2_wp_used", row.get("gamma2_wp")))
    scale = _num(row.get("bes.capacity_scale", 1.0))
    fact: dict[str, Any] = {
        "n_mpv": n_mpv,
        "mpv_kwp": None if n_mpv is None else n_mpv * wp / 1e3,
        "mpv_wp": wp,
        "mpv_va": _num(row.get("gamma1_w")),
        "n_bes": None if grid is None else grid.n_bes,
        "bes_kwh": None if grid is None else grid.bes_kwh * (1.0 if math.isnan(scale) else scale),
        "bes_kw": None if grid is None else grid.bes_kw,
        "n_pv": None if grid is None else grid.n_pv,
        "pv_kwp": None if grid is None else grid.pv_kwp,
        "dead_band": "",
    }
    mode = str(row.get("qcontrol.mode", ""))
    if mode == "qv":
        q = _num(row.get("q_pv_mvarh", math.nan)) + _num(row.get("q_bes_mvarh", 0.0))
        v2, v3 = _num(row.get("qcontrol.v2_pu")), _num(row.get("qcontrol.v3_pu"))
        band = f"{v2:.2f}-{v3:.2f} pu"
        steps = ctx.steps(sid)
        if steps is not None and not steps.element.empty and "q_mvar" in steps.element:
            der = steps.element[steps.element["element_type"].isin(["pv", "bes"])]
            per_step = der.groupby("step")["q_mvar"].apply(lambda q: float(np.abs(q).sum()))
            zero = int((per_step <= 1e-12).sum())
            if zero == len(per_step):
                fact["dead_band"] = (
                    f"Q(V) set no reactive power at any of the {zero} steps: every inverter "
                    f"voltage stayed inside the dead band {band}"
                )
            elif zero:
                fact["dead_band"] = (
                    f"Q(V) set no reactive power at {zero} of {len(per_step)} steps (inverter "
                    f"voltages inside the dead band {band})"
                )
        elif q == 0.0:
            fact["dead_band"] = (
                "Q(V) set no reactive power at any step: every inverter voltage stayed inside "
                f"the dead band {band}"
            )
    ctx.facts[sid] = fact


def _baseline(ctx: ReportContext, mode: str, progress: Any) -> None:
    from mpvbench.simulate.baseline import BASELINE_DIR, BaselineUnavailable, ensure_baseline

    scenarios = ctx.result.scenarios
    if mode == "none":
        ctx.baseline_note = (
            "No β = 0 baseline (--baseline none): the MPVs' voltage rise and the change of the "
            "losses are not evaluated."
        )
        return
    try:
        ctx.baseline = ensure_baseline(ctx.result, compute=(mode == "auto"), progress=progress)
    except BaselineUnavailable as exc:
        logger.warning("%s", exc)
        ctx.baseline_note = f"No β = 0 baseline: {exc}."
        return
    base = ctx.baseline
    n = len(scenarios)
    missing = n - len(base.pairs)
    parts = []
    if base.own:
        ids = sorted(set(base.pairs[s] for s in base.own))
        parts.append(
            f"{len(base.own)} of {n} scenarios are compared with the study's own scenarios "
            f"without MPVs ({', '.join(ids[:6])}{', ...' if len(ids) > 6 else ''})"
        )
    if base.computed is not None:
        n_in = len(set(base.pairs) - base.own)
        size = base.n_computed
        how = (
            f"computed by this report, {size} scenario{'s' if size != 1 else ''}"
            if size
            else "computed by an earlier report and reused"
        )
        parts.append(
            f"{n_in} of {n} with the baseline study beside the results in "
            f"{BASELINE_DIR}/ ({base.computed.config.name}, {how})"
        )
    if missing:
        parts.append(
            f"{missing} without a baseline"
            + (" (run the report without --baseline existing)" if mode == "existing" else "")
        )
    ctx.baseline_note = (
        "β = 0 baseline: each scenario against the same scenario without MPVs (same seed, steps, "
        "loads, PV and batteries). " + "; ".join(parts) + "."
    )


def build_context(
    path: Path, *, baseline: str = "auto", progress: Any = False, headline: bool = True
) -> ReportContext:
    """Read a results folder for the report (see the module docstring).

    Parameters
    ----------
    path : Path
        The results folder.
    baseline : {"auto", "existing", "none"}
        See :func:`mpvbench.report.build_report`.
    progress : bool or callable
        Progress of a baseline run (:func:`mpvbench.simulate.run_study`).
    headline : bool
        Compute the headline rows.
    """
    from mpvbench.simulate.study import open_results

    if baseline not in BASELINE_MODES:
        raise MpvbenchError(
            f"baseline: must be one of {', '.join(BASELINE_MODES)}, got {baseline!r}"
        )
    if not path.is_dir():
        raise MpvbenchError(f"results folder not found: {path}")
    result = open_results(path)
    config = result.config
    metrics = result.metrics.copy()
    for new, old in LEGACY_COLUMNS.items():
        if new not in metrics.columns and old in metrics.columns:
            metrics[new] = metrics[old]
    scenarios = result.scenarios
    swept = [k for k in config.sweep if k in scenarios.columns]
    table = scenarios.merge(metrics.drop(columns=["alpha"], errors="ignore"), on="scenario_id")
    labels = pd.Series(
        [_label(r, swept) for _, r in table.iterrows()], index=table["scenario_id"].to_numpy()
    )
    ctx = ReportContext(
        path=path,
        result=result,
        table=table,
        labels=labels,
        swept=swept,
        has_steps=(path / "bus.parquet").is_file(),
        step_hours=config.base.step_minutes / 60.0,
    )
    _baseline(ctx, baseline, progress)
    _grids(ctx)
    for _, row in table.iterrows():
        sid = str(row["scenario_id"])
        _facts(ctx, row)  # reads the scenario's tables once for both
        if headline:
            ctx.headline[sid] = scenario_headline(
                row,
                row,
                steps=ctx.steps(sid),
                base_metrics=ctx.base_metrics(sid),
                base_steps=ctx.base_steps(sid),
                grid=ctx.grids.get(sid),
                step_hours=ctx.step_hours,
            )
    return ctx
