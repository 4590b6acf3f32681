"""Per-scenario metrics of a grid-impact simulation.

The paper's four metrics (Sec. VII, "Performance Metrics") and the further indicators of issue 3,
computed from a scenario's injections and power-flow results. Each group is a function of plain
arrays (so that it can be checked by hand on tiny inputs); :func:`scenario_metrics` collects them
for one :class:`~mpvbench.simulate.scenario.Scenario` and its
:class:`~mpvbench.simulate.engine.PowerFlowResult` into one row of ``metrics.parquet``.

Shapes: ``(T, n)`` arrays, one row per time step. ``step_hours`` is the step length [h] (0.25 for
15-minute steps); an energy is a sum of powers times ``step_hours``.

Columns of a metrics row
------------------------
Paper metrics:

``vm_mean_pu``  VM: mean over steps of the mean bus voltage magnitude over the in-service LV buses
                (``vn_kv`` < 1 kV: the MV slack bus and the transformer's HV side are left out) [pu].
``gl_mw``       GL: line plus transformer losses summed over buses and steps [MW] (the paper's
                "aggregated over time in MW"); ``gl_mwh`` is the same as energy, ``gl_mw * step_hours``.
``tl_mean_percent`` TL: mean over steps of the mean transformer loading [%].
``ll_mean_percent`` LL: mean over steps of the mean line loading, eq. (BES-10) [%].

The paper's four figures as the study's ``conventions`` define them
(:func:`mpvbench.simulate.conventions.paper_metrics`; docs/conventions.md):

``paper_vm_pu``, ``paper_gl_mwh``, ``paper_tl_percent``, ``paper_ll_percent``: under "mpvbench" the
same values as ``vm_mean_pu``, ``gl_mwh``, ``tl_mean_percent``, ``ll_mean_percent``; under "pide"
VM is the maximum over steps of the mean LV-bus voltage, TL the first transformer's mean loading,
LL each line's maximum loading averaged over the lines, GL the same energy (the code's own figure
is the sum of MW, ``gl_mw``). ``alpha_pide``, ``pv_penetration_pide``: the MPV and PV
penetrations as the code computes them (NaN under "mpvbench").

Further indicators:

``vm_min_pu``, ``vm_max_pu``: extreme bus voltages over the LV buses and all steps [pu]; the EN 50160
and VDE-AR-N 4105 counts below are over the LV buses too.
``en50160_under_count``, ``en50160_over_count``: bus-steps with vm below 0.90 or above 1.10 pu
(EN 50160 band, :data:`EN50160_VM_MIN_PU`, :data:`EN50160_VM_MAX_PU`).
``vde4105_rise_max_pu``, ``vde4105_rise_count``: the VDE-AR-N 4105 3 % voltage-rise criterion,
evaluated cheaply as the rise of each bus voltage over the slack (external grid) voltage of the same
step (not against a second power flow without DER); the count is of bus-steps with a rise above
:data:`VDE4105_RISE_LIMIT_PU`. The rise over the slack is a lower bound of the rise caused by DER
wherever the loads alone would pull the voltage below the slack's.
``ll_peak_mean_percent``, ``tl_peak_mean_percent``: mean over steps of the most loaded line
(transformer) of the step [%] — the other reading of the paper's "average LL per time step".
``line_loading_max_percent``, ``trafo_loading_max_percent``: peak loadings [%].
``line_overload_count``, ``trafo_overload_count``: element-steps loaded above 100 %;
``line_overload_hours``, ``trafo_overload_hours``: hours in which at least one element is overloaded.
``reverse_flow_mwh``, ``reverse_flow_hours``: energy fed back into the upstream grid and the hours it
happens, at the external grid connection (``ext_grid_p_mw < 0``; on SimBench LV grids the
transformer is the only element at the slack bus, so this is the transformer's HV-side flow).
``q_pv_mvarh``, ``q_bes_mvarh``: DER reactive energy, sum of ``|q| * step_hours`` over the
Q-controlled PV and BES inverters [MVArh] (MPVs feed active power only).
``load_mwh``, ``pv_mwh``, ``mpv_mwh``, ``generation_mwh`` (= pv + mpv), ``export_mwh``,
``import_mwh`` and
``self_consumption``, ``self_sufficiency``: the low-voltage grid treated as one prosumer, from the
active-power injections (grid losses excluded). Per step the net demand is
``d_t = sum(load) + sum(storage charging) - sum(generation)``; ``export = sum(max(-d_t, 0)) dt``,
``import = sum(max(d_t, 0)) dt``. Following Luthander et al. (Applied Energy 142, 2015), self-
consumption is the share of the generation used inside the grid (by loads or stored),
``SC = 1 - export / generation``, and self-sufficiency the share of the consumption covered from
inside the grid (generation or storage), ``SS = 1 - import / load``. NaN when the denominator is 0.
``bes_charged_mwh``, ``bes_discharged_mwh``: BES throughput at the inverter [MWh];
``bes_cycles``: equivalent full cycles, ``(charged + discharged) / (2 * sum(E_max))``.
``alpha``: the scenario's MPV penetration as the paper defines it (from the scenario);
``n_steps``, ``iterations_max``, ``engine``: bookkeeping of the run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "EN50160_VM_MIN_PU",
    "EN50160_VM_MAX_PU",
    "VDE4105_RISE_LIMIT_PU",
    "OVERLOAD_PERCENT",
    "voltage_metrics",
    "mpv_voltage_rise",
    "loading_metrics",
    "exchange_metrics",
    "reactive_metrics",
    "energy_metrics",
    "bes_metrics",
    "scenario_metrics",
]

#: EN 50160 supply-voltage band for LV (+-10 % of nominal) [pu]
EN50160_VM_MIN_PU = 0.90
EN50160_VM_MAX_PU = 1.10
#: VDE-AR-N 4105 (2018), 5.3.2: voltage rise caused by all generators of an LV grid <= 3 % [pu]
VDE4105_RISE_LIMIT_PU = 0.03
#: loading above which a line or transformer counts as overloaded [%]
OVERLOAD_PERCENT = 100.0


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0 else float("nan")


#: buses below this nominal voltage are the low-voltage grid the voltage metrics cover [kV]
LV_MAX_KV = 1.0


def voltage_metrics(
    vm_pu: np.ndarray,
    slack_vm_pu: np.ndarray,
    *,
    vm_min_pu: float = EN50160_VM_MIN_PU,
    vm_max_pu: float = EN50160_VM_MAX_PU,
    rise_limit_pu: float = VDE4105_RISE_LIMIT_PU,
) -> dict[str, Any]:
    """VM and the voltage indicators.

    Parameters
    ----------
    vm_pu : ndarray, shape (T, n_bus)
        Bus voltage magnitudes [pu]; NaN for out-of-service buses (ignored).
    slack_vm_pu : ndarray, shape (T,)
        Voltage magnitude of the slack (external grid) bus at each step [pu].
    vm_min_pu, vm_max_pu : float
        Band limits [pu] (EN 50160).
    rise_limit_pu : float
        Allowed voltage rise over the slack voltage [pu] (VDE-AR-N 4105: 0.03).
    """
    vm = np.asarray(vm_pu, dtype=float)
    rise = vm - np.asarray(slack_vm_pu, dtype=float)[:, None]
    with np.errstate(invalid="ignore"):
        return {
            "vm_mean_pu": float(np.mean(np.nanmean(vm, axis=1))),
            "vm_min_pu": float(np.nanmin(vm)),
            "vm_max_pu": float(np.nanmax(vm)),
            "en50160_under_count": int(np.sum(vm < vm_min_pu)),
            "en50160_over_count": int(np.sum(vm > vm_max_pu)),
            "vde4105_rise_max_pu": float(np.nanmax(rise)),
            "vde4105_rise_count": int(np.sum(rise > rise_limit_pu)),
        }


def mpv_voltage_rise(
    vm_pu: np.ndarray,
    vm_base_pu: np.ndarray,
    *,
    rise_limit_pu: float = VDE4105_RISE_LIMIT_PU,
) -> dict[str, Any]:
    """The voltage rise the MPVs cause, against VDE-AR-N 4105's 3 % (5.3.2).

    VDE-AR-N 4105 limits the rise of the voltage at the least favourable connection point caused by
    the generators, compared with the voltage *without* them. The witness without MPVs is the same
    scenario at ``beta = 0`` (same seed, steps, loads, PV and batteries; the MPVs removed), solved
    separately; the rise is the difference of the two power flows at each bus and step.

    Parameters
    ----------
    vm_pu : ndarray, shape (T, n_bus)
        Bus voltages of the scenario [pu] (NaN: bus out of service or not evaluated, e.g. MV).
    vm_base_pu : ndarray, shape (T, n_bus)
        Bus voltages of the same steps without MPVs [pu].
    rise_limit_pu : float
        Allowed rise [pu] (0.03).

    Returns
    -------
    dict
        ``mpv_rise_max_pu`` (largest rise [pu]), ``mpv_rise_count`` (bus-steps above the limit),
        ``mpv_rise_step`` and ``mpv_rise_bus`` (row and column of the largest rise; -1 when all
        are NaN).
    """
    rise = np.asarray(vm_pu, dtype=float) - np.asarray(vm_base_pu, dtype=float)
    if rise.size == 0 or np.all(np.isnan(rise)):
        return {"mpv_rise_max_pu": float("nan"), "mpv_rise_count": 0, "mpv_rise_step": -1,
                "mpv_rise_bus": -1}  # fmt: skip
    flat = int(np.nanargmax(rise))
    step, bus = np.unravel_index(flat, rise.shape)
    with np.errstate(invalid="ignore"):
        count = int(np.sum(rise > rise_limit_pu))
    return {
        "mpv_rise_max_pu": float(rise[step, bus]),
        "mpv_rise_count": count,
        "mpv_rise_step": int(step),
        "mpv_rise_bus": int(bus),
    }


def loading_metrics(
    line_loading_percent: np.ndarray,
    line_pl_mw: np.ndarray,
    trafo_loading_percent: np.ndarray,
    trafo_pl_mw: np.ndarray,
    *,
    step_hours: float,
    overload_percent: float = OVERLOAD_PERCENT,
) -> dict[str, Any]:
    """GL, TL, LL and the overload indicators.

    Parameters
    ----------
    line_loading_percent, line_pl_mw : ndarray, shape (T, n_line)
        Line loading [%] (eq. BES-10) and active power losses [MW].
    trafo_loading_percent, trafo_pl_mw : ndarray, shape (T, n_trafo)
        Transformer loading [%] and losses [MW].
    step_hours : float
        Step length [h].
    """
    out: dict[str, Any] = {}
    gl_mw = float(np.nansum(line_pl_mw) + np.nansum(trafo_pl_mw))
    out["gl_mw"] = gl_mw
    out["gl_mwh"] = gl_mw * step_hours
    for name, loading in (("line", line_loading_percent), ("trafo", trafo_loading_percent)):
        loading = np.asarray(loading, dtype=float)
        key = "ll" if name == "line" else "tl"
        if loading.size == 0:
            out[f"{key}_mean_percent"] = float("nan")
            out[f"{key}_peak_mean_percent"] = float("nan")
            out[f"{name}_loading_max_percent"] = float("nan")
            out[f"{name}_overload_count"] = 0
            out[f"{name}_overload_hours"] = 0.0
            continue
        over = loading > overload_percent
        out[f"{key}_mean_percent"] = float(np.mean(np.nanmean(loading, axis=1)))
        out[f"{key}_peak_mean_percent"] = float(np.mean(np.nanmax(loading, axis=1)))
        out[f"{name}_loading_max_percent"] = float(np.nanmax(loading))
        out[f"{name}_overload_count"] = int(over.sum())
        out[f"{name}_overload_hours"] = float(over.any(axis=1).sum() * step_hours)
    return out


def exchange_metrics(ext_grid_p_mw: np.ndarray, *, step_hours: float) -> dict[str, Any]:
    """Reverse power flow into the upstream grid.

    Parameters
    ----------
    ext_grid_p_mw : ndarray, shape (T, n_ext_grid)
        Active power of the external grid(s), pandapower convention: positive = supplied to the
        grid under study, negative = fed back upstream [MW].
    """
    p = np.asarray(ext_grid_p_mw, dtype=float).reshape(len(ext_grid_p_mw), -1).sum(axis=1)
    reverse = p < 0
    return {
        "reverse_flow_mwh": float(np.sum(-p[reverse]) * step_hours),
        "reverse_flow_hours": float(reverse.sum() * step_hours),
    }


def reactive_metrics(
    sgen_q_mvar: np.ndarray,
    storage_q_mvar: np.ndarray,
    *,
    sgen_mask: np.ndarray,
    storage_mask: np.ndarray,
    step_hours: float,
) -> dict[str, Any]:
    """DER reactive energy ``sum(|q|) * step_hours`` of the Q-controlled inverters [MVArh]."""
    sgen_q = np.asarray(sgen_q_mvar, dtype=float)[:, np.asarray(sgen_mask, dtype=bool)]
    storage_q = np.asarray(storage_q_mvar, dtype=float)[:, np.asarray(storage_mask, dtype=bool)]
    return {
        "q_pv_mvarh": float(np.abs(sgen_q).sum() * step_hours),
        "q_bes_mvarh": float(np.abs(storage_q).sum() * step_hours),
    }


def energy_metrics(
    load_p_mw: np.ndarray,
    sgen_p_mw: np.ndarray,
    storage_p_mw: np.ndarray,
    *,
    mpv_mask: np.ndarray,
    step_hours: float,
) -> dict[str, Any]:
    """Energy balance of the grid as one prosumer: self-consumption and self-sufficiency.

    Parameters
    ----------
    load_p_mw : ndarray, shape (T, n_load)
        Load active power, consumption positive [MW].
    sgen_p_mw : ndarray, shape (T, n_sgen)
        Generator active power, generation positive [MW].
    storage_p_mw : ndarray, shape (T, n_storage)
        Storage active power, charging positive (pandapower convention) [MW].
    mpv_mask : ndarray, shape (n_sgen,)
        True for the MPV generators (the rest counts as PV).
    """
    load = np.asarray(load_p_mw, dtype=float)
    sgen = np.asarray(sgen_p_mw, dtype=float)
    storage = np.asarray(storage_p_mw, dtype=float)
    mpv_mask = np.asarray(mpv_mask, dtype=bool)
    t = load.shape[0]
    load_t = load.reshape(t, -1).sum(axis=1)
    gen_t = sgen.reshape(t, -1).sum(axis=1)
    storage_t = storage.reshape(t, -1).sum(axis=1)
    demand_t = load_t + storage_t - gen_t
    load_mwh = float(load_t.sum() * step_hours)
    generation_mwh = float(gen_t.sum() * step_hours)
    export_mwh = float(np.maximum(-demand_t, 0.0).sum() * step_hours)
    import_mwh = float(np.maximum(demand_t, 0.0).sum() * step_hours)
    return {
        "load_mwh": load_mwh,
        "pv_mwh": float(sgen[:, ~mpv_mask].sum() * step_hours),
        "mpv_mwh": float(sgen[:, mpv_mask].sum() * step_hours),
        "generation_mwh": generation_mwh,
        "export_mwh": export_mwh,
        "import_mwh": import_mwh,
        "self_consumption": 1.0 - _ratio(export_mwh, generation_mwh),
        "self_sufficiency": 1.0 - _ratio(import_mwh, load_mwh),
    }


def bes_metrics(
    p_cha_mw: np.ndarray,
    p_dis_mw: np.ndarray,
    e_max_mwh: np.ndarray,
    *,
    step_hours: float,
) -> dict[str, Any]:
    """BES throughput and equivalent full cycles.

    Parameters
    ----------
    p_cha_mw, p_dis_mw : ndarray, shape (T, n_storage)
        Charging and discharging power, both >= 0 [MW].
    e_max_mwh : ndarray, shape (n_storage,)
        Energy capacity of each unit [MWh].
    """
    charged = float(np.sum(p_cha_mw) * step_hours)
    discharged = float(np.sum(p_dis_mw) * step_hours)
    e_max = float(np.sum(e_max_mwh))
    return {
        "bes_charged_mwh": charged,
        "bes_discharged_mwh": discharged,
        "bes_cycles": _ratio(charged + discharged, 2.0 * e_max) if e_max > 0 else 0.0,
    }


def _e_max_mwh(bes: Any, n_storage: int) -> np.ndarray:
    """Energy capacity per storage unit from a BesResult, wherever it keeps it."""
    for owner in (bes, getattr(bes, "params", None)):
        if owner is None:
            continue
        if hasattr(owner, "columns"):  # a DataFrame of per-unit parameters
            value = owner["e_max_mwh"] if "e_max_mwh" in owner.columns else None
        elif isinstance(owner, dict):
            value = owner.get("e_max_mwh")
        else:
            value = getattr(owner, "e_max_mwh", None)
        if value is not None:
            return np.asarray(value, dtype=float).reshape(-1)
    return np.zeros(n_storage)


def scenario_metrics(scenario: Any, result: Any) -> dict[str, Any]:
    """One row of ``metrics.parquet``: all metrics of one scenario (see the module docstring).

    Parameters
    ----------
    scenario : mpvbench.simulate.scenario.Scenario
        The built scenario (net, injections, controlled inverters, BES result, alpha).
    result : mpvbench.simulate.engine.PowerFlowResult
        Its power-flow results.
    """
    cfg = scenario.config
    step_hours = cfg.step_minutes / 60.0
    net = scenario.net
    inj = scenario.injections
    ctrl = scenario.controlled
    bus_pos = {bus: i for i, bus in enumerate(net.bus.index)}
    slack_bus = net.ext_grid.bus.iloc[0]
    slack_vm = np.asarray(result.vm_pu)[:, bus_pos[slack_bus]]
    sgen_type = net.sgen["type"].astype(str).str.upper() if len(net.sgen) else None
    mpv_mask = (sgen_type == "MPV").to_numpy() if sgen_type is not None else np.zeros(0, dtype=bool)
    bes = scenario.bes
    n_storage = len(net.storage)
    row: dict[str, Any] = {"scenario_id": cfg.scenario_id}
    lv = net.bus.vn_kv.to_numpy(dtype=float) < LV_MAX_KV  # the grid's LV buses only
    row.update(voltage_metrics(np.asarray(result.vm_pu)[:, lv], slack_vm))
    row.update(
        loading_metrics(
            result.line_loading_percent,
            result.line_pl_mw,
            result.trafo_loading_percent,
            result.trafo_pl_mw,
            step_hours=step_hours,
        )
    )
    row.update(exchange_metrics(result.ext_grid_p_mw, step_hours=step_hours))
    sgen_mask, storage_mask = ctrl.sgen_mask, ctrl.storage_mask
    if getattr(cfg, "conventions", "mpvbench") == "pide":  # q is set per step, not by the engine
        sgen_mask = ~mpv_mask & net.sgen.in_service.to_numpy(bool)
        storage_mask = net.storage.in_service.to_numpy(bool)
    row.update(
        reactive_metrics(
            result.sgen_q_mvar,
            result.storage_q_mvar,
            sgen_mask=sgen_mask,
            storage_mask=storage_mask,
            step_hours=step_hours,
        )
    )
    row.update(
        energy_metrics(
            inj.load_p_mw,
            inj.sgen_p_mw,
            inj.storage_p_mw,
            mpv_mask=mpv_mask,
            step_hours=step_hours,
        )
    )
    if bes is not None and n_storage:
        row.update(
            bes_metrics(
                bes.p_cha_mw, bes.p_dis_mw, _e_max_mwh(bes, n_storage), step_hours=step_hours
            )
        )
    else:
        row.update(bes_metrics(np.zeros((1, 0)), np.zeros((1, 0)), np.zeros(0), step_hours=1.0))
    from mpvbench.simulate.conventions import paper_metrics

    conventions = getattr(cfg, "conventions", "mpvbench")
    lv_mask = (net.bus.vn_kv.to_numpy(dtype=float) < 1.0) & net.bus.in_service.to_numpy(bool)
    row.update(
        paper_metrics(
            conventions,
            vm_pu=result.vm_pu,
            lv_bus_mask=lv_mask,
            line_loading_percent=result.line_loading_percent,
            line_pl_mw=result.line_pl_mw,
            trafo_loading_percent=result.trafo_loading_percent,
            trafo_pl_mw=result.trafo_pl_mw,
            step_hours=step_hours,
        )
    )
    info = getattr(scenario, "info", None) or {}
    row["alpha_pide"] = float(info.get("alpha_pide", float("nan")))
    row["pv_penetration_pide"] = float(info.get("pv_penetration_pide", float("nan")))
    row["alpha"] = float(scenario.alpha)
    row["n_steps"] = int(np.asarray(result.vm_pu).shape[0])
    row["iterations_max"] = int(np.max(result.iterations)) if len(result.iterations) else 0
    row["engine"] = str(result.engine)
    return row
