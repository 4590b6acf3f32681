"""The planner's question, per scenario: does the grid meet each limit, and where does it bind?

>>> from mpvbench.report._headline import headline
>>> table = headline("results/demo")                   # doctest: +SKIP
>>> table[["scenario_id", "criterion", "verdict", "value", "where"]]   # doctest: +SKIP

One row per scenario and criterion (:data:`CRITERIA`), each against its limit and against the
scenario's beta = 0 baseline (:mod:`mpvbench.simulate.baseline`):

``en50160``
    Bus voltages inside the EN 50160 band 0.90-1.10 pu (15-minute means of the LV buses; the
    standard's statistics over 10-minute means of a week are not evaluated). ``value``: the
    highest voltage [pu], ``value2``: the lowest; it binds at the bus and step of the side with
    the smaller margin (the violated side when one is violated).
``vde4105``
    Voltage rise caused by the MPVs at most 3 % (VDE-AR-N 4105 5.3.2): the difference of every
    LV bus voltage to the same bus and step without MPVs
    (:func:`mpvbench.simulate.metrics.mpv_voltage_rise`) [pu]. Without per-step tables only the
    upper bound ``max(vm) - min(vm at beta = 0)`` is known: it passes when the bound does, and is
    "unknown" otherwise.
``line``, ``trafo``
    Loading at most 100 %: ``value`` the peak over elements and steps, ``value2`` the mean over
    elements and steps (the paper's LL and TL) [%]; binds at the element and step of the peak.
``reverse_flow``
    No power flowing back through the transformer into the MV grid: ``value`` the energy [MWh],
    ``value2`` the hours; binds at the step of the largest reverse flow. That flow is the
    per-step power balance of the tables (loads + charging - generation + line and transformer
    losses), used only where its total equals the engine's ``reverse_flow_mwh``.
``losses``
    Line and transformer losses not above those without MPVs: ``value`` [MWh]; binds at the step
    with the largest losses.

``verdict`` is "pass", "fail" or "unknown" (no baseline, or a bound that cannot decide).
Times are the start of the step.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.report._time import local_time
from mpvbench.simulate.metrics import (
    EN50160_VM_MAX_PU,
    EN50160_VM_MIN_PU,
    LV_MAX_KV,
    OVERLOAD_PERCENT,
    VDE4105_RISE_LIMIT_PU,
    mpv_voltage_rise,
)

__all__ = [
    "CRITERIA",
    "Criterion",
    "GridInfo",
    "StepTables",
    "grid_info",
    "read_steps",
    "scenario_headline",
    "headline",
]

logger = logging.getLogger(__name__)

#: a reverse flow reconstructed from the tables must match the engine's within this [MWh]
_BALANCE_ABS_MWH = 1e-6
_BALANCE_REL = 1e-6
#: losses count as "above the baseline" beyond this relative excess (float noise of equal runs)
_LOSSES_REL = 1e-9


@dataclass(frozen=True)
class Criterion:
    """A criterion of the headline: its key, what the page calls it and its limit."""

    key: str
    title: str
    limit: str


#: the headline's criteria, in the order of the page
CRITERIA = (
    Criterion("en50160", "Voltage band (EN 50160)", "0.90-1.10 pu"),
    Criterion("vde4105", "Voltage rise by the MPVs (VDE-AR-N 4105)", "at most 3 %"),
    Criterion("line", "Line loading", "at most 100 %"),
    Criterion("trafo", "Transformer loading", "at most 100 %"),
    Criterion("reverse_flow", "Reverse flow at the transformer", "none"),
    Criterion("losses", "Losses (lines + transformer)", "not above those without MPVs"),
)


# --- grid ----------------------------------------------------------------------------------------


@dataclass
class GridInfo:
    """What the headline and the feeder figures need of a scenario's grid.

    ``distance_km``: distance of every LV bus from the transformer's LV bus along the lines
    (``pandapower.topology.calc_distance_to_bus`` over a graph without transformers);
    ``feeder``: the feeder zone of every bus (-1: busbar); ``edges``: the (closer bus, farther bus)
    pairs of the lines and closed bus-bus switches between LV buses.
    """

    bus_name: dict[int, str]
    lv_buses: list[int]
    line_name: dict[int, str]
    trafo_name: dict[int, str]
    n_bes: int
    bes_kwh: float  # at capacity_scale 1
    bes_kw: float  # charge power limits
    n_pv: int
    pv_kwp: float
    distance_km: pd.Series = field(default_factory=lambda: pd.Series(dtype=float))
    feeder: pd.Series = field(default_factory=lambda: pd.Series(dtype=int))
    edges: list[tuple[int, int]] = field(default_factory=list)
    feeder_head: dict[int, str] = field(default_factory=dict)


def _names(table: pd.DataFrame, kind: str) -> dict[int, str]:
    names = table["name"] if "name" in table else pd.Series(None, index=table.index)
    return {
        int(i): (str(n) if isinstance(n, str) and n else f"{kind} {i}") for i, n in names.items()
    }


def grid_info(net: Any, zones: pd.Series | None = None) -> GridInfo:
    """Names, batteries, PV, distances and feeders of a grid (see :class:`GridInfo`).

    Parameters
    ----------
    net : pandapowerNet
        A scenario's grid (``grids/<scenario_id>.json``) or the study's grid.
    zones : Series, optional
        Feeder zone of every bus (``zones.parquet``); computed from the grid when None.
    """
    import pandapower.topology as top

    from mpvbench.simulate.bes import bes_power_limits
    from mpvbench.simulate.zones import feeder_zones, substation_buses

    bus = net.bus
    lv = bus.index[(bus.vn_kv.to_numpy(dtype=float) < LV_MAX_KV) & bus.in_service.to_numpy(bool)]
    storage = net.storage[net.storage.in_service.astype(bool)] if len(net.storage) else net.storage
    charge_mw, _ = bes_power_limits(storage) if len(storage) else (np.zeros(0), None)
    sgen = net.sgen[net.sgen.in_service.astype(bool)] if len(net.sgen) else net.sgen
    pv = sgen[sgen["type"].astype(str).str.upper() != "MPV"] if len(sgen) else sgen
    pv_rating = pd.to_numeric(pv.get("sn_mva"), errors="coerce") if len(pv) else pd.Series()
    pv_kw = (pv_rating.fillna(pv["p_mw"]) if len(pv) else pv_rating).sum() * 1e3
    info = GridInfo(
        bus_name=_names(bus, "bus"),
        lv_buses=[int(b) for b in lv],
        line_name=_names(net.line, "line"),
        trafo_name=_names(net.trafo, "trafo"),
        n_bes=len(storage),
        bes_kwh=float(pd.to_numeric(storage.get("max_e_mwh"), errors="coerce").sum() * 1e3)
        if len(storage)
        else 0.0,
        bes_kw=float(np.sum(charge_mw) * 1e3),
        n_pv=len(pv),
        pv_kwp=float(pv_kw),
    )
    graph = top.create_nxgraph(
        net, respect_switches=True, include_trafos=False, include_trafo3ws=False, multi=False
    )
    sources = [b for b in substation_buses(net) if b in graph]
    if not sources:
        return info
    distance = top.calc_distance_to_bus(net, sources[0], g=graph)
    for other in sources[1:]:
        distance = np.minimum(distance, top.calc_distance_to_bus(net, other, g=graph))
    distance = distance.reindex(info.lv_buses).dropna()
    info.distance_km = distance.astype(float)
    zones = feeder_zones(net) if zones is None else zones
    info.feeder = zones.reindex(distance.index).fillna(-1).astype(int)
    lv_set = set(distance.index)
    edges = []
    for u, v in graph.edges():
        if u in lv_set and v in lv_set and u != v:
            edges.append((u, v) if distance[u] <= distance[v] else (v, u))
    info.edges = sorted({(int(u), int(v)) for u, v in edges})
    # each feeder named after the line that leaves the busbar
    busbar = {b for b in distance.index if info.feeder.get(b, -1) == -1}
    for u, v in info.edges:
        if u in busbar and info.feeder.get(v, -1) >= 0:
            zone = int(info.feeder[v])
            data = graph.get_edge_data(u, v) or {}
            key = data.get("key")
            name = None
            if isinstance(key, tuple) and len(key) == 2 and key[0] == "line":
                name = info.line_name.get(int(key[1]))
            info.feeder_head.setdefault(zone, name or f"from bus {u} to bus {v}")
    return info


# --- per-step tables ------------------------------------------------------------------------------


@dataclass
class StepTables:
    """The per-step rows of one scenario (empty frames where the folder has none)."""

    bus: pd.DataFrame
    line: pd.DataFrame
    trafo: pd.DataFrame
    element: pd.DataFrame

    @property
    def empty(self) -> bool:
        return self.bus.empty


_STEP_COLUMNS = {
    "bus": ["step", "ts", "bus", "vm_pu"],
    "line": ["step", "ts", "line", "loading_percent", "pl_mw"],
    "trafo": ["step", "ts", "trafo", "loading_percent", "pl_mw"],
    "element": ["step", "element_type", "p_mw", "q_mvar"],
}


def read_steps(folder: str | os.PathLike[str], scenario_id: str) -> StepTables:
    """The per-step tables of one scenario of a results folder (only the columns needed)."""
    folder = Path(folder)
    frames = {}
    for name, columns in _STEP_COLUMNS.items():
        file = folder / f"{name}.parquet"
        if file.is_file():
            frames[name] = pd.read_parquet(
                file, columns=columns, filters=[("scenario_id", "==", scenario_id)]
            )
        else:
            frames[name] = pd.DataFrame(columns=columns)
    return StepTables(**frames)


def _wide(frame: pd.DataFrame, column: str, key: str) -> pd.DataFrame:
    return frame.pivot_table(index="step", columns=key, values=column, aggfunc="first")


# --- one scenario --------------------------------------------------------------------------------


def _num(x: Any) -> float:
    try:
        value = float(x)
    except (TypeError, ValueError):
        return math.nan
    return value


def _row(sid: str, criterion: str, **values: Any) -> dict[str, Any]:
    row = {
        "scenario_id": sid,
        "criterion": criterion,
        "verdict": "unknown",
        "value": math.nan,
        "value2": math.nan,
        "baseline_value": math.nan,
        "baseline_value2": math.nan,
        "step": -1,
        "ts": pd.NaT,
        "bus": -1,
        "element": -1,
        "where": "",
        "note": "",
    }
    row.update(values)
    return row


def _bus_text(bus: int, grid: GridInfo | None) -> str:
    if grid is None:
        return f"bus {bus}"
    parts = [f"bus {bus}"]
    zone = int(grid.feeder.get(bus, -1)) if len(grid.feeder) else -1
    parts.append("busbar" if zone < 0 else f"feeder {zone + 1}")
    if bus in grid.distance_km.index:
        parts.append(f"{grid.distance_km[bus]:.2f} km")
    return f"{grid.bus_name.get(bus, f'bus {bus}')} ({', '.join(parts)})"


def _at(ts_by_step: pd.Series, step: int) -> tuple[Any, str]:
    ts = ts_by_step.get(step, pd.NaT) if len(ts_by_step) else pd.NaT
    return ts, (local_time(ts) if ts is not pd.NaT and not pd.isna(ts) else f"step {step}")


def _voltage(sid, steps, metrics, base_metrics, grid, ts_by_step) -> dict[str, Any]:
    base = {} if base_metrics is None else {"baseline_value": _num(base_metrics["vm_max_pu"])}
    if base_metrics is not None:
        base["baseline_value2"] = _num(base_metrics["vm_min_pu"])
    if steps is None or steps.empty:
        vmax, vmin = _num(metrics["vm_max_pu"]), _num(metrics["vm_min_pu"])
        ok = vmax <= EN50160_VM_MAX_PU and vmin >= EN50160_VM_MIN_PU
        return _row(
            sid, "en50160", verdict="pass" if ok else "fail", value=vmax, value2=vmin,
            where="not located: no per-step tables (outputs = \"metrics\")", **base,
        )  # fmt: skip
    lv = steps.bus[steps.bus["bus"].isin(grid.lv_buses)] if grid is not None else steps.bus
    vm = _wide(lv, "vm_pu", "bus")
    values = vm.to_numpy(dtype=float)
    hi = np.unravel_index(int(np.nanargmax(values)), values.shape)
    lo = np.unravel_index(int(np.nanargmin(values)), values.shape)
    vmax, vmin = float(values[hi]), float(values[lo])
    over, under = vmax > EN50160_VM_MAX_PU, vmin < EN50160_VM_MIN_PU
    upper_binds = over or (not under and EN50160_VM_MAX_PU - vmax <= vmin - EN50160_VM_MIN_PU)
    at = hi if upper_binds else lo
    step, bus = int(vm.index[at[0]]), int(vm.columns[at[1]])
    ts, when = _at(ts_by_step, step)
    side = "highest" if upper_binds else "lowest"
    return _row(
        sid, "en50160", verdict="fail" if (over or under) else "pass", value=vmax, value2=vmin,
        step=step, ts=ts, bus=bus, where=f"{side} at {_bus_text(bus, grid)}, {when}", **base,
    )  # fmt: skip


def _rise(sid, scenario, steps, base_steps, metrics, base_metrics, grid, ts_by_step):
    n_mpv = int(_num(scenario.get("n_mpv", math.nan))) if "n_mpv" in scenario else -1
    if n_mpv == 0:
        return _row(sid, "vde4105", verdict="pass", value=0.0, where="no MPVs in this scenario")
    if base_metrics is None:
        return _row(sid, "vde4105", where="no beta = 0 baseline", note="needs a baseline")
    if steps is None or steps.empty or base_steps is None or base_steps.empty:
        bound = _num(metrics["vm_max_pu"]) - _num(base_metrics["vm_min_pu"])
        verdict = "pass" if bound <= VDE4105_RISE_LIMIT_PU else "unknown"
        return _row(
            sid, "vde4105", verdict=verdict, value=bound,
            where="not located: no per-step tables (outputs = \"metrics\")",
            note="upper bound: highest voltage minus the lowest voltage without MPVs",
        )  # fmt: skip
    keep = grid.lv_buses if grid is not None else None
    vm = steps.bus if keep is None else steps.bus[steps.bus["bus"].isin(keep)]
    vb = base_steps.bus if keep is None else base_steps.bus[base_steps.bus["bus"].isin(keep)]
    a, b = _wide(vm, "vm_pu", "bus"), _wide(vb, "vm_pu", "bus")
    b = b.reindex(index=a.index, columns=a.columns)
    out = mpv_voltage_rise(a.to_numpy(dtype=float), b.to_numpy(dtype=float))
    if out["mpv_rise_step"] < 0:
        return _row(sid, "vde4105", where="no bus voltages to compare")
    step, bus = int(a.index[out["mpv_rise_step"]]), int(a.columns[out["mpv_rise_bus"]])
    ts, when = _at(ts_by_step, step)
    value = float(out["mpv_rise_max_pu"])
    if value <= 0.0:
        return _row(sid, "vde4105", verdict="pass", value=value, value2=0.0,
                    where="the MPVs raise no bus voltage at any step")  # fmt: skip
    return _row(
        sid, "vde4105", verdict="fail" if value > VDE4105_RISE_LIMIT_PU else "pass",
        value=value, value2=float(out["mpv_rise_count"]), step=step, ts=ts, bus=bus,
        where=f"largest at {_bus_text(bus, grid)}, {when}",
    )  # fmt: skip


def _loading(sid, kind, steps, metrics, base_metrics, grid, ts_by_step):
    peak_col = f"{kind}_loading_max_percent"
    mean_col = "ll_mean_percent" if kind == "line" else "tl_mean_percent"
    base = {}
    if base_metrics is not None:
        base = {
            "baseline_value": _num(base_metrics[peak_col]),
            "baseline_value2": _num(base_metrics[mean_col]),
        }
    peak, mean = _num(metrics[peak_col]), _num(metrics[mean_col])
    if math.isnan(peak):
        return _row(sid, kind, where=f"no {kind} in this grid", **base)
    verdict = "fail" if peak > OVERLOAD_PERCENT else "pass"
    table = None if steps is None else getattr(steps, kind)
    if table is None or table.empty:
        return _row(
            sid, kind, verdict=verdict, value=peak, value2=mean,
            where="not located: no per-step tables (outputs = \"metrics\")", **base,
        )  # fmt: skip
    wide = _wide(table, "loading_percent", kind)
    values = wide.to_numpy(dtype=float)
    at = np.unravel_index(int(np.nanargmax(values)), values.shape)
    step, element = int(wide.index[at[0]]), int(wide.columns[at[1]])
    ts, when = _at(ts_by_step, step)
    names = (grid.line_name if kind == "line" else grid.trafo_name) if grid is not None else {}
    name = names.get(element, f"{kind} {element}")
    return _row(
        sid, kind, verdict=verdict, value=float(values[at]), value2=mean, step=step, ts=ts,
        element=element, where=f"peak at {name} ({kind} {element}), {when}", **base,
    )  # fmt: skip


def _exchange(steps: StepTables) -> pd.Series:
    """Power drawn from the upstream grid per step [MW] from the tables' power balance."""
    el = steps.element
    sign = np.where(el["element_type"].isin(["pv", "mpv"]), -1.0, 1.0)
    p = (el["p_mw"].to_numpy(dtype=float) * sign).astype(float)
    balance = pd.Series(p, index=el["step"].to_numpy()).groupby(level=0).sum()
    for table in (steps.line, steps.trafo):
        if not table.empty:
            balance = balance.add(table.groupby("step")["pl_mw"].sum(), fill_value=0.0)
    return balance.sort_index()


def _reverse(sid, steps, metrics, base_metrics, ts_by_step, step_hours):
    mwh, hours = _num(metrics["reverse_flow_mwh"]), _num(metrics["reverse_flow_hours"])
    base = {}
    if base_metrics is not None:
        base = {
            "baseline_value": _num(base_metrics["reverse_flow_mwh"]),
            "baseline_value2": _num(base_metrics["reverse_flow_hours"]),
        }
    verdict = "fail" if hours > 0 else "pass"
    if hours <= 0:
        return _row(sid, "reverse_flow", verdict=verdict, value=mwh, value2=hours, **base)
    if steps is None or steps.empty or steps.element.empty:
        return _row(
            sid, "reverse_flow", verdict=verdict, value=mwh, value2=hours,
            where="not located: no per-step tables (outputs = \"metrics\")", **base,
        )  # fmt: skip
    p = _exchange(steps)
    total = float(np.sum(np.maximum(-p.to_numpy(), 0.0)) * step_hours)
    if abs(total - mwh) > _BALANCE_ABS_MWH + _BALANCE_REL * abs(mwh):
        logger.warning(
            "%s: the power balance of the tables gives %.6g MWh of reverse flow, the engine "
            "%.6g MWh; the step is not located",
            sid,
            total,
            mwh,
        )
        return _row(
            sid, "reverse_flow", verdict=verdict, value=mwh, value2=hours,
            where="not located: the tables' power balance disagrees with the engine", **base,
        )  # fmt: skip
    step = int(p.idxmin())
    ts, when = _at(ts_by_step, step)
    return _row(
        sid, "reverse_flow", verdict=verdict, value=mwh, value2=hours, step=step, ts=ts,
        where=f"largest {-p[step] * 1e3:.1f} kW, {when}", **base,
    )  # fmt: skip


def _losses(sid, steps, metrics, base_metrics, ts_by_step):
    gl = _num(metrics["gl_mwh"])
    if base_metrics is None:
        verdict, base = "unknown", {}
    else:
        gl0 = _num(base_metrics["gl_mwh"])
        verdict = "fail" if gl > gl0 * (1.0 + _LOSSES_REL) else "pass"
        base = {"baseline_value": gl0}
    if steps is None or steps.empty:
        return _row(
            sid, "losses", verdict=verdict, value=gl,
            where="not located: no per-step tables (outputs = \"metrics\")", **base,
        )  # fmt: skip
    per_step = pd.Series(dtype=float)
    for table in (steps.line, steps.trafo):
        if not table.empty:
            per_step = per_step.add(table.groupby("step")["pl_mw"].sum(), fill_value=0.0)
    if per_step.empty:
        return _row(sid, "losses", verdict=verdict, value=gl, **base)
    step = int(per_step.idxmax())
    ts, when = _at(ts_by_step, step)
    return _row(
        sid, "losses", verdict=verdict, value=gl, step=step, ts=ts,
        where=f"largest {per_step[step] * 1e3:.2f} kW, {when}", **base,
    )  # fmt: skip


def scenario_headline(
    scenario: pd.Series,
    metrics: pd.Series,
    *,
    steps: StepTables | None = None,
    base_metrics: pd.Series | None = None,
    base_steps: StepTables | None = None,
    grid: GridInfo | None = None,
    step_hours: float = 0.25,
) -> list[dict[str, Any]]:
    """The headline rows of one scenario (see the module docstring).

    Parameters
    ----------
    scenario, metrics : Series
        Its row of ``scenarios.parquet`` and of ``metrics.parquet``.
    steps : StepTables, optional
        Its per-step tables (:func:`read_steps`); None for a metrics-only study.
    base_metrics, base_steps : optional
        The same of its beta = 0 baseline; None without a baseline.
    grid : GridInfo, optional
        Its grid (names, LV buses, feeders); None: buses and elements by index only.
    step_hours : float
        Step length [h].
    """
    sid = str(scenario["scenario_id"])
    ts_by_step = pd.Series(dtype="datetime64[ns, UTC]")
    if steps is not None and not steps.bus.empty:
        ts_by_step = steps.bus.groupby("step")["ts"].first()
    return [
        _voltage(sid, steps, metrics, base_metrics, grid, ts_by_step),
        _rise(sid, scenario, steps, base_steps, metrics, base_metrics, grid, ts_by_step),
        _loading(sid, "line", steps, metrics, base_metrics, grid, ts_by_step),
        _loading(sid, "trafo", steps, metrics, base_metrics, grid, ts_by_step),
        _reverse(sid, steps, metrics, base_metrics, ts_by_step, step_hours),
        _losses(sid, steps, metrics, base_metrics, ts_by_step),
    ]


def headline(results_dir: str | os.PathLike[str], *, baseline: str = "auto") -> pd.DataFrame:
    """The headline of a results folder as a table (one row per scenario and criterion).

    Parameters
    ----------
    results_dir : path
        A folder written by :func:`mpvbench.simulate.run_study`.
    baseline : {"auto", "existing", "none"}
        "auto": run the beta = 0 baseline when the study has none
        (:func:`mpvbench.simulate.baseline.ensure_baseline`); "existing": use only what is on
        disk; "none": no baseline (the rise and the losses are "unknown").

    Returns
    -------
    DataFrame
        ``scenario_id, criterion, verdict, value, value2, baseline_value, baseline_value2, step,
        ts, bus, element, where, note`` (units in the module docstring).
    """
    from mpvbench.report._context import build_context

    ctx = build_context(Path(results_dir), baseline=baseline)
    return pd.DataFrame([r for rows in ctx.headline.values() for r in rows])
