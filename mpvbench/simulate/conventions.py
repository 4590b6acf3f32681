"""The authors' conventions (``conventions = "pide"``): the paper's study as its published code runs it.

The paper's own environment is the KIT-IAI/PIDE code (MIT licence). Where the paper is silent
or says something else, ``conventions = "pide"`` in a study's ``[base]`` follows that code; the
default ``"mpvbench"`` keeps mpvbench's physically motivated choices. Every rule here cites the
file and line of the code it follows (commit 88661aa of KIT-IAI/PIDE); docs/conventions.md sets
each beside the paper's text and the mpvbench default, and lists which of them are defects of the
published code (reproduced here only, never in the default conventions).

A "pide" scenario is built step by step, in the order in which pandapower's time series loop
calls the code's controllers (``helper/helper_powergrid_control_rbc_pp.py`` creates the load
``ConstControl``\\s, then one ``PVController`` per PV and MPV at level 0, then one
``StorageController`` per battery at level 1; every ``time_step`` runs before any
``control_step``):

1. loads take their (noisy) profile value;
2. PV inverters compute P and Q from the *previous* step's voltage at their bus plus
   N(0, 0.001) pu measurement noise (``helper/pv_controller.py:544-549``); MPVs feed their
   profile clipped at gamma1 and no Q (``pv_controller.py:673-675, 778-799``);
3. batteries, in index order, update their SoC with the previous step's power, run their strategy
   on the powers written so far in this step, clip to their limits and run Q(V);
4. batteries outside the 24-86 % SoC band are written to the grid as 0 (defect D1);
5. one AC power flow (mpvbench's batched engine, exact to 1e-10 MVA) gives this step's voltages.

Randomness is seeded per scenario like every other mpvbench draw (streams of
:func:`mpvbench.simulate.scenario.scenario_rngs`, plus :data:`VM_NOISE_SPAWN_KEY` for the voltage
measurement noise); the code's global ``np.random`` sequence is not reproduced draw for draw.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.simulate.grids import N_PROFILE_STEPS, grid_profiles, profile_timestamps

__all__ = [
    "CONVENTIONS",
    "PIDE",
    "MPVBENCH",
    "STEPS_PER_DAY",
    "PIDE_CASE_DAY",
    "pide_start",
    "pide_zones",
    "pide_add_pv_at_bes",
    "pide_choose_mpv_loads",
    "half_normal_noise",
    "inverter_class",
    "pv_setpoints",
    "storage_q_of_v",
    "dispatch_request",
    "BatteryState",
    "batteries_step",
    "pide_alpha",
    "paper_metrics",
    "build_pide_scenario",
]

logger = logging.getLogger(__name__)

PIDE = "pide"
MPVBENCH = "mpvbench"
CONVENTIONS = (MPVBENCH, PIDE)

#: steps of a SimBench day; the code starts an episode at step ``day * 96``
#: (``helper/base_powergrid_core.py:1342-1345``)
STEPS_PER_DAY = 96
#: ``--episode_start_day 180`` of the case-study 2 and 3 job scripts
#: (``exe_server_master_cs2_job.sh:69``, ``exe_server_master_cs3_job.sh:69``)
PIDE_CASE_DAY = 180
#: MPV profile: SimBench sgen profiles times 0.60 (``__main__.py:187-192``) scaled so that each
#: column peaks at 0.95 gamma2 over the year (``base_powergrid_core.py:960-968``)
MPV_SOLAR_CELL_EFFICIENCY = 0.95
#: noise divisors of each column's standard deviation over the year, half-normal, added only
#: where the value is not 0 (``base_powergrid_core.py:1254-1273``; called with 100 for loads,
#: ``:1076-1080``, 10 for PV, ``:1042-1044``, and 10 for MPVs, ``:970-972``)
NOISE_DIVISOR = {"load": 100.0, "pv": 10.0, "mpv": 10.0}
#: voltage measurement noise of the Q(V) controllers [pu] (``pv_controller.py:528-549``,
#: ``storage_controller.py:336-359``, default ``voltage_error_std_dev=0.001``)
VM_NOISE_SIGMA_PU = 0.001
#: SeedSequence spawn key of the voltage measurement noise stream
VM_NOISE_SPAWN_KEY = 2001
#: Q(V) points of the yaml's standard mode ``vde.standard_mode: "deadband"``
#: (``yaml/hpc/user_config_grid_manage_der.yaml:110-117``): v_1, v_2, v_4, v_5 [pu]; v_3 is unused
#: by ``_calculate_q_out`` (``pv_controller.py:957-979``)
QV_POINTS_PU = (0.93, 0.97, 1.03, 1.07)
#: battery SoC thresholds [%]: charge while below 86, discharge while above 24
#: (``storage_controller.py:271-272``), SoC clamped to [0.01, 99.99] (``:273-274, 885-888``)
SOC_CHARGE_LIMIT_PERCENT = 86.0
SOC_DISCHARGE_LIMIT_PERCENT = 24.0
SOC_CLAMP_PERCENT = (0.01, 99.99)
#: efficiency 0.95 and self-discharge 0.13 %/day, each times (1 + N(0, 0.001)) redrawn every step
#: (``storage_controller.py:296-334, 765``; ``error_std_dev: 0.001`` of the yaml's mcs_settings)
EFFICIENCY = 0.95
SELF_DISCHARGE_PER_DAY = 0.13
PARAM_ERROR_SIGMA = 0.001
#: PV-BES-3 discharges only in these hours of the episode (``storage_controller.py:1312-1314``)
DNC_DISCHARGE_HOURS = ((0, 8), (18, 24))
#: BES-1 charges in these hours of the episode (``storage_controller.py:1358-1360``)
DNC_CHARGE_HOURS = (6, 18)


def pide_start(day: int = PIDE_CASE_DAY) -> str:
    """UTC start of the code's episode ``day`` (step ``day * 96`` of the SimBench year).

    SimBench's labels skip 02:00-02:45 on 27 March, so step ``180 * 96`` is labelled
    ``29.06.2016 01:00`` local time, not midnight.
    """
    return profile_timestamps()[day * STEPS_PER_DAY].isoformat()


# --- grid -------------------------------------------------------------------------------------


def pide_zones(net) -> pd.Series:
    """Control zones as the code draws them (``base_powergrid_core.py:1275-1332``).

    From the transformer's LV bus, the path to the bus farthest away (Dijkstra, line length) is a
    zone; its buses leave the graph and the next farthest path is the next zone, until only
    buses at distance 0 (the busbar, and the MV side through the transformer) remain: zone -1.
    Zones are numbered 0, 1, ... in the order they are drawn.
    """
    import networkx as nx
    import pandapower.topology as top

    graph = top.create_nxgraph(net, respect_switches=True)
    source = int(net.trafo.lv_bus.iloc[0])
    zones = pd.Series(-1, index=net.bus.index.copy(), name="zone", dtype=np.int64)
    k = 0
    while True:
        dist = pd.Series(nx.single_source_dijkstra_path_length(graph, source, weight="weight"))
        if (dist.to_numpy() == 0).all():
            break
        target = dist[dist == dist.max()].index[0]
        path = next(iter(nx.all_simple_paths(graph, source, target)))[1:]
        zones.loc[path] = k
        graph.remove_nodes_from(path)
        k += 1
    return zones


def pide_add_pv_at_bes(net) -> list[int]:
    """PV at every battery's bus, copied from the SimBench sgen of the same position.

    Battery ``i`` gets a copy of sgen ``i`` (its ``p_mw``, ``sn_mva`` and profile), whatever its
    size or bus (``base_powergrid_core.py:415-463``, ``sgen_buses[i]``).
    """
    import pandapower as pp

    new = []
    n_sgen = len(net.sgen)
    for i, (_, row) in enumerate(net.storage.iterrows()):
        src = net.sgen.iloc[i]
        new.append(
            int(
                pp.create_sgen(
                    net,
                    int(row["bus"]),
                    p_mw=float(src.p_mw),
                    q_mvar=0.0,
                    sn_mva=float(src.sn_mva),
                    name=f"{i + 1}: PV{int(src.bus)}-BES{int(row['bus'])} SGen {i + n_sgen}",
                    type="PV",
                    profile=src.get("profile"),
                )
            )
        )
    return new


def pide_choose_mpv_loads(net, *, beta: float, rng: np.random.Generator) -> pd.DataFrame:
    """Load elements given an MPV: ``int(beta * n_loads)`` of them, drawn without replacement.

    One MPV per load *element* (heat pumps and EVs count; several MPVs can share a bus), the count
    rounded down (``base_powergrid_core.py:299-303, 325-344``). The code stops adding MPVs at the
    first load whose bus has no PV (its ``sgen_at_bus.iloc[0]`` raises inside a ``try`` that only
    prints, ``:405-413``); so does this rule, with a warning.

    Returns
    -------
    DataFrame
        ``bus`` and ``load`` of each MPV in the order drawn.
    """
    n = int(beta * len(net.load))
    remaining = list(net.load.index)
    pv_buses = set(net.sgen.loc[net.sgen["type"].astype(str) != "MPV", "bus"].astype(int))
    rows = []
    for _ in range(n):
        load = remaining.pop(int(rng.integers(len(remaining))))
        bus = int(net.load.at[load, "bus"])
        if bus not in pv_buses:
            logger.warning(
                "pide conventions: load %s at bus %s has no PV; the code stops adding MPVs here "
                "(%d of %d placed)",
                load,
                bus,
                len(rows),
                n,
            )
            break
        rows.append((bus, int(load)))
    return pd.DataFrame(rows, columns=["bus", "load"], dtype=np.int64)


def half_normal_noise(
    window: np.ndarray, std_year: np.ndarray, divisor: float, rng: np.random.Generator
) -> np.ndarray:
    """``window + std_year / divisor * |N(0, 1)|`` where ``window != 0`` (``base_powergrid_core.py:1268-1272``).

    Parameters
    ----------
    window : array (T, n)
        Profile values of the simulated steps [MW or Mvar].
    std_year : array (n,)
        Standard deviation of each column over the whole SimBench year (what the code takes, as
        it adds the noise before it cuts the window).
    divisor : float
        100 for loads, 10 for PV and MPV.
    """
    window = np.asarray(window, dtype=float)
    noise = np.asarray(std_year, dtype=float) / divisor * np.abs(rng.standard_normal(window.shape))
    return np.where(window != 0, window + noise, window)


# --- inverters --------------------------------------------------------------------------------


def inverter_class(sn_mva: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capability of each inverter by its rating (``pv_controller.py:248-322``).

    Returns
    -------
    tuple of arrays
        ``min_cos_phi`` (1.0 up to 1 kVA, 0.95 up to 4.6 kVA, 0.90 above), the low-power share
        below which |q| is capped at 10 % of p (0, 0.2, 0.1) and ``q_max`` per unit of the rating,
        ``tan(phi) * cos(phi) = sin(phi)`` (``:472-495``).
    """
    sn = np.asarray(sn_mva, dtype=float)
    cos = np.where(sn <= 0.001, 1.0, np.where(sn <= 0.0046, 0.95, 0.90))
    limit = np.where(sn <= 0.001, 0.0, np.where(sn <= 0.0046, 0.2, 0.1))
    q_max = np.round(np.tan(np.arccos(cos)) * cos, 4)
    return cos, limit, q_max


def _q_of_v(vm: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """``_calculate_q_out`` (``pv_controller.py:957-979``): +q_max at low voltage."""
    v1, v2, v4, v5 = QV_POINTS_PU
    vm = np.asarray(vm, dtype=float)
    low = q_max + (0.0 - q_max) / (v2 - v1) * (vm - v1)
    high = (-q_max - 0.0) / (v5 - v4) * (vm - v4)
    return np.select(
        [vm <= v1, vm <= v2, vm <= v4, vm <= v5], [q_max, low, np.zeros_like(vm), high], -q_max
    )


def _qv_setpoint(p_avail_pu, vm_meas, q_max, limit):
    """Q(V) with Q priority and the low-power cap (``pv_controller.py:823-882``), per unit."""
    q = np.clip(_q_of_v(vm_meas, q_max), -q_max, q_max)
    p = np.minimum(p_avail_pu, np.sqrt(np.maximum(1.0 - q**2, 0.0)))
    low = np.abs(p_avail_pu) <= limit
    q_low = np.copysign(np.minimum(np.abs(q), np.abs(p * 0.10)), q)
    q = np.where(low, q_low, q)
    return np.minimum(p_avail_pu, np.sqrt(np.maximum(1.0 - q**2, 0.0))), q


def pv_setpoints(
    p_avail_mw: np.ndarray, sn_mva: np.ndarray, mode: str, vm_meas_pu: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """P and Q of PV inverters for one step, as ``PVController`` sets them (generator convention).

    Parameters
    ----------
    p_avail_mw : array (n,)
        Available PV power [MW].
    sn_mva : array (n,)
        Ratings [MVA].
    mode : {"qv", "cosphi_p", "fixed_cosphi", "none"}
        Q(V) (``voltage_reactive_power_ctrl``), cos phi(P) (``power_factor_active_power_ctrl``),
        fixed cos phi (``constant_power_factor_active_power_ctrl``), none (``datasource``).
    vm_meas_pu : array (n,)
        Measured voltage (previous step plus noise) [pu]; used by Q(V) only.

    Notes
    -----
    cos phi(P) and fixed cos phi set ``p = P cos(phi)`` and ``q = -P sin(phi)`` (underexcited):
    the apparent power stays the available P and the active power drops
    (``pv_controller.py:884-955, 981-990``); fixed cos phi uses the class's minimum cos phi at
    every P (``:930-955``). Q(V) takes Q first and cuts P to ``sqrt(S^2 - Q^2)``. Afterwards
    ``p <= S`` and ``q >= -q_max S`` (``limit_pv_power_output``, ``:778-787``).
    """
    sn = np.asarray(sn_mva, dtype=float)
    p_pu = np.asarray(p_avail_mw, dtype=float) / sn
    cos_min, limit, q_max = inverter_class(sn)
    if mode == "none":
        p, q = p_pu, np.zeros_like(p_pu)
    elif mode == "qv":
        p, q = _qv_setpoint(p_pu, vm_meas_pu, q_max, limit)
    elif mode in ("cosphi_p", "fixed_cosphi"):
        s = np.minimum(p_pu, 1.0)
        if mode == "cosphi_p":
            calc = 1.0 - (s - 0.5) / 0.5 * (1.0 - cos_min)
            cos = np.where(s <= 0.5, 1.0, np.maximum(cos_min, calc))
        else:
            cos = cos_min
        p = s * cos
        q = -np.sqrt(np.maximum(s**2 - p**2, 0.0))
    else:
        raise ValueError(f"unknown Q control mode {mode!r}")
    p = np.minimum(p, 1.0)
    q = np.maximum(q, -q_max)
    return p * sn, q * sn


def storage_q_of_v(
    p_request_mw: np.ndarray, sn_mva: np.ndarray, vm_meas_pu: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """P (charging positive) and the ``q_mvar`` a battery writes under Q(V).

    ``storage_controller.py:1003-1068``: the same curve and caps as the PV, on the battery's
    power request (charging positive). The value is written to ``net.storage.q_mvar``, which
    pandapower counts as *consumption*: the battery absorbs reactive power at low voltage and
    injects it at high voltage, the opposite of the curve's intent (defect D4).

    Returns
    -------
    tuple of arrays
        ``p_mw`` (charging positive) and ``q_mvar`` as written to the storage table [MW, Mvar].
    """
    sn = np.asarray(sn_mva, dtype=float)
    p_pu = np.asarray(p_request_mw, dtype=float) / sn
    _, limit, q_max = inverter_class(sn)
    p, q = _qv_setpoint(p_pu, vm_meas_pu, q_max, limit)
    return p * sn, q * sn


# --- batteries --------------------------------------------------------------------------------


def dispatch_request(
    strategy: str,
    *,
    soc_percent: float,
    max_p_mw: float,
    min_p_mw: float,
    bus_pv_mw: float,
    bus_load_mw: float,
    zone_pv_mw: float,
    zone_load_mw: float,
    zone_storage_mw: float,
    grid_pv_mw: float,
    grid_load_mw: float,
    step: int,
) -> float:
    """A battery's power request before its limits (charging positive), as coded.

    * PV-BES-1 (``rbc_pvbes_decentralized_sc_ctrl``, ``storage_controller.py:1178-1227``): with a
      surplus at its bus it charges ``min(max_p, PV at the bus)`` (the whole PV power, not the
      surplus); with a deficit it discharges ``max(min_p, -load at the bus)`` (the whole load).
    * PV-BES-2 (``rbc_pvbes_distributed_sc_ctrl``, ``:1229-1280``): every battery of a zone takes
      the whole zone residual, ``min(residual, max_p)`` or ``max(residual, min_p)``; batteries of
      one zone do not share it.
    * PV-BES-3 (``rbc_pvbes_distributed_sc_dnc_ctrl``, ``:1282-1336``): as PV-BES-2 with the
      batteries' own powers *added* to the residual (charging counted as surplus), charging at
      any hour, discharging only in hours [0, 8) and [18, 24) of the episode, the hour taken
      from the step before (``time_minute = (time - 1) * 15``).
    * BES-1 (``rbc_bes_dnc_ctrl``, ``:1338-1386``): charges ``min(max_p, all PV of the grid)`` in
      hours [6, 18) of the episode and discharges ``max(min_p, -all load)`` otherwise.
    """
    charge_ok = soc_percent < SOC_CHARGE_LIMIT_PERCENT
    discharge_ok = soc_percent > SOC_DISCHARGE_LIMIT_PERCENT
    hour = ((step - 1) * 15 // 60) % 24
    if strategy == "PV-BES-1":
        residual = bus_pv_mw - bus_load_mw
        if charge_ok and residual > 0:
            return min(max_p_mw, bus_pv_mw)
        if discharge_ok and residual < 0:
            return max(min_p_mw, -bus_load_mw)
        return 0.0
    if strategy in ("PV-BES-2", "PV-BES-3"):
        residual = zone_pv_mw - zone_load_mw
        flag = True
        if strategy == "PV-BES-3":
            residual += zone_storage_mw
            flag = any(lo <= hour < hi for lo, hi in DNC_DISCHARGE_HOURS)
        if charge_ok and residual > 0:
            return max_p_mw if residual > max_p_mw else residual
        if discharge_ok and residual <= 0 and flag:
            return min_p_mw if residual < min_p_mw else residual
        return 0.0
    if strategy == "BES-1":
        lo, hi = DNC_CHARGE_HOURS
        if lo <= hour < hi:
            return min(max_p_mw, grid_pv_mw) if charge_ok else 0.0
        return max(min_p_mw, -grid_load_mw) if discharge_ok else 0.0
    return 0.0  # "none", "PV-1": the battery follows its (idle) data source


def _limit_request(p_mw: float, soc_percent: float, max_p_mw: float, min_p_mw: float) -> float:
    """``adjust_storage_power_output`` (``storage_controller.py:903-920``)."""
    if soc_percent < SOC_CHARGE_LIMIT_PERCENT and p_mw > 0:
        return min(p_mw, max_p_mw)
    if soc_percent > SOC_DISCHARGE_LIMIT_PERCENT and p_mw <= 0:
        return max(p_mw, min_p_mw)
    return 0.0


@dataclass
class BatteryState:
    """What the code's battery controllers carry from step to step (arrays of n_storage)."""

    soc_percent: np.ndarray  # SoC [%]
    p_self_mw: np.ndarray  # each controller's own power, the one its SoC integrates [MW]
    net_p_mw: np.ndarray  # what ``net.storage.p_mw`` holds, read by PV-BES-3 [MW]


def batteries_step(
    strategy: str,
    state: BatteryState,
    *,
    step: int,
    dt_h: float,
    e_max_mwh: np.ndarray,
    p_max_mw: np.ndarray,
    p_min_mw: np.ndarray,
    sn_mva: np.ndarray,
    bus: np.ndarray,
    zone: np.ndarray,
    sgen_p_mw: np.ndarray,
    sgen_bus: np.ndarray,
    sgen_zone: np.ndarray,
    load_p_mw: np.ndarray,
    load_bus: np.ndarray,
    load_zone: np.ndarray,
    vm_meas_pu: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One step of every battery, in index order, as ``StorageController.time_step`` runs it.

    Battery ``i``: from the second step on, a fresh efficiency and self-discharge
    (1 + N(0, 0.001) each, drawn from ``rng`` in that order), the SoC moved by its own previous
    power ``p * eta * dt`` (defect D2) and clamped, then self-discharge in %-points of a MWh
    quantity (D3) (``storage_controller.py:761-779, 875-901``); its strategy's request
    (:func:`dispatch_request`) is written to ``net_p_mw`` at once, so battery ``i + 1`` of
    PV-BES-3 sees it (``:1226, 1279, 1335``), while batteries after ``i`` still hold what the grid
    saw at the previous step; the request is clipped by the SoC thresholds and power limits and
    goes through Q(V) (:func:`storage_q_of_v`). Finally ``write_to_net`` (``:694-721``): a
    battery outside 24-86 % is written as 0 MW, 0 Mvar (D1), and ``net_p_mw`` becomes what the
    grid sees.

    Returns
    -------
    tuple of arrays
        Power the grid sees (charging positive) [MW], reactive injection the grid sees
        (generator convention) [Mvar], SoC after the step [%], and the power the SoC integrates [MW].
    """
    n = len(state.soc_percent)
    soc = state.soc_percent
    q_written = np.zeros(n)
    for i in range(n):
        if step > 0:
            eff = EFFICIENCY * (1.0 + rng.normal(0.0, PARAM_ERROR_SIGMA))
            sd = SELF_DISCHARGE_PER_DAY * (1.0 + rng.normal(0.0, PARAM_ERROR_SIGMA))
            if e_max_mwh[i] > 0:
                soc[i] += state.p_self_mw[i] * eff * dt_h / e_max_mwh[i] * 100.0
            soc[i] = min(max(soc[i], SOC_CLAMP_PERCENT[0]), SOC_CLAMP_PERCENT[1])
            soc[i] -= sd / 24.0 * dt_h * e_max_mwh[i] * 100.0
        z = zone[i]
        request = dispatch_request(
            strategy,
            soc_percent=soc[i],
            max_p_mw=p_max_mw[i],
            min_p_mw=p_min_mw[i],
            bus_pv_mw=float(sgen_p_mw[sgen_bus == bus[i]].sum()),
            bus_load_mw=float(load_p_mw[load_bus == bus[i]].sum()),
            zone_pv_mw=float(sgen_p_mw[sgen_zone == z].sum()),
            zone_load_mw=float(load_p_mw[load_zone == z].sum()),
            zone_storage_mw=float(state.net_p_mw[zone == z].sum()),
            grid_pv_mw=float(sgen_p_mw.sum()),
            grid_load_mw=float(load_p_mw.sum()),
            step=step,
        )
        state.net_p_mw[i] = request
        limited = _limit_request(request, soc[i], p_max_mw[i], p_min_mw[i])
        p_i, q_i = storage_q_of_v(np.array([limited]), sn_mva[i : i + 1], vm_meas_pu[i : i + 1])
        state.p_self_mw[i] = float(p_i[0])
        q_written[i] = float(q_i[0])
    seen = (soc >= SOC_DISCHARGE_LIMIT_PERCENT) & (soc <= SOC_CHARGE_LIMIT_PERCENT)
    p_seen = np.where(seen, state.p_self_mw, 0.0)
    q_seen = np.where(seen, -q_written, 0.0)
    state.net_p_mw[:] = p_seen
    return p_seen, q_seen, soc.copy(), state.p_self_mw.copy()


# --- metrics ----------------------------------------------------------------------------------


def pide_alpha(columns_mw: np.ndarray, load_mw: np.ndarray) -> float:
    """MPV penetration as the code computes it (``base_powergrid_core.py:1334-1389``).

    Sum of *every* column of its MPV table (one per sgen: PV, PV at BES buses and MPVs, each
    scaled to a 0.95 gamma2 peak, unclipped, with noise) over the load energy, both over the
    window without its last step (``iloc[start_step:end_step]`` with ``end_step`` the last step).
    """
    cols = np.asarray(columns_mw, dtype=float)[:-1]
    load = np.asarray(load_mw, dtype=float)[:-1]
    total = float(load.sum())
    return float(cols.sum()) / total if total != 0 else 0.0


def paper_metrics(
    conventions: str,
    *,
    vm_pu: np.ndarray,
    lv_bus_mask: np.ndarray,
    line_loading_percent: np.ndarray,
    line_pl_mw: np.ndarray,
    trafo_loading_percent: np.ndarray,
    trafo_pl_mw: np.ndarray,
    step_hours: float,
) -> dict[str, float]:
    """The paper's four figures VM, GL, TL, LL under a set of conventions.

    ``"pide"`` (the columns the code's case-study figure plots, ``helper/notebook_utils.py:299-304``):

    * VM ``vm_lv_mean_max``: the mean over the LV buses at each step, its maximum over the steps
      (``helper_powergrid_evaluator.py:848-853, 1617-1621, 916-918``);
    * GL ``grid_loss_p_mw``: line plus transformer losses summed over elements and steps
      (``:1055-1057, 1124``) - a sum of MW; ``paper_gl_mwh`` is that sum times the step length;
    * TL ``transformer_loading_avg``: the first transformer's mean loading over the steps
      (``:962-964, 1664``);
    * LL ``lines_loading_mean_max``: each line's maximum over the steps, averaged over the lines
      (``:981-983, 1662``).

    ``"mpvbench"``: means over steps of the mean over the LV buses / all lines / transformers, and
    the losses as energy (``vm_mean_pu``, ``gl_mwh``, ``tl_mean_percent``, ``ll_mean_percent``).
    """
    vm = np.asarray(vm_pu, dtype=float)
    gl_mwh = float(np.nansum(line_pl_mw) + np.nansum(trafo_pl_mw)) * step_hours
    line = np.asarray(line_loading_percent, dtype=float)
    trafo = np.asarray(trafo_loading_percent, dtype=float)
    with np.errstate(invalid="ignore"):
        if conventions == PIDE:
            lv = vm[:, np.asarray(lv_bus_mask, dtype=bool)]
            return {
                "paper_vm_pu": float(np.nanmax(np.nanmean(lv, axis=1))),
                "paper_gl_mwh": gl_mwh,
                "paper_tl_percent": float(np.nanmean(trafo[:, 0])) if trafo.size else math.nan,
                "paper_ll_percent": float(np.nanmean(np.nanmax(line, axis=0)))
                if line.size
                else math.nan,
            }
        lv = vm[:, np.asarray(lv_bus_mask, dtype=bool)]
        return {
            "paper_vm_pu": float(np.mean(np.nanmean(lv, axis=1))),
            "paper_gl_mwh": gl_mwh,
            "paper_tl_percent": float(np.mean(np.nanmean(trafo, axis=1)))
            if trafo.size
            else math.nan,
            "paper_ll_percent": float(np.mean(np.nanmean(line, axis=1))) if line.size else math.nan,
        }


# --- the scenario -----------------------------------------------------------------------------


def _year_profiles(net) -> dict:
    return grid_profiles(net, start_step=0, n_steps=N_PROFILE_STEPS)


def build_pide_scenario(config, *, store: Any = None):
    """Build a scenario under the "pide" conventions (see the module docstring).

    Returns a :class:`mpvbench.simulate.scenario.Scenario` whose injections hold the final P and Q
    of every element (no inverter is left to the engine's own Q control), so that the study's
    power flow of all steps reproduces the step-by-step run. ``info`` carries ``alpha_pide``,
    ``conventions`` and ``zones`` ("pide").
    """
    from mpvbench.errors import ConfigError
    from mpvbench.simulate import _batched  # noqa: F401  (imported with the engine)
    from mpvbench.simulate.bes import BesParams, BesResult
    from mpvbench.simulate.config import QControlConfig
    from mpvbench.simulate.engine import ControlledInverters, Injections, solve_timeseries
    from mpvbench.simulate.grids import load_grid, set_tap_pos, step_index
    from mpvbench.simulate.mpv_profiles import w_to_mw
    from mpvbench.simulate.placement import MPV_COLUMNS, MPV_TYPE
    from mpvbench.simulate.scenario import Scenario, scenario_rngs

    if store is not None and config.profile_source == "store":
        raise ConfigError(
            "conventions='pide' uses the code's SimBench MPV profile (mpv_benchmark 'simbench'); "
            "set profile_source to 'simbench' or 'auto'"
        )
    from mpvbench.simulate.feeder import check_study_configs

    check_study_configs([config])  # SimBench grids and options only
    rngs = scenario_rngs(config.seed)
    vm_rng = np.random.default_rng(
        np.random.SeedSequence(config.seed, spawn_key=(VM_NOISE_SPAWN_KEY,))
    )
    dt_h = config.step_minutes / 60.0
    net = load_grid(config.grid)
    if config.trafo_tap_pos is not None:
        set_tap_pos(net, config.trafo_tap_pos)
    pv_at_bes = pide_add_pv_at_bes(net) if config.pv_at_bes_buses else []
    n_pv = len(net.sgen)  # pv_range_index: every sgen before the MPVs
    sites = pide_choose_mpv_loads(net, beta=config.beta, rng=rngs["placement"])
    import pandapower as pp

    if len(sites):
        profile_of_bus = (
            net.sgen.iloc[:n_pv].drop_duplicates("bus").set_index("bus")["profile"].to_dict()
        )
        pp.create_sgens(
            net,
            sites["bus"].to_numpy(),
            p_mw=np.full(len(sites), w_to_mw(config.gamma1_w) * 0.99),
            q_mvar=np.zeros(len(sites)),
            sn_mva=np.full(len(sites), w_to_mw(config.gamma1_w)),
            name=[f"Load{b} SGenMPV {k}" for k, b in enumerate(sites["bus"])],
            type=MPV_TYPE,
            profile=[profile_of_bus.get(int(b)) for b in sites["bus"]],
        )
    zones = pide_zones(net)
    try:
        start = step_index(config.start, n_steps=config.n_steps)
    except ConfigError as exc:
        raise ConfigError(
            f"conventions='pide' runs in SimBench's year 2016 (the authors' code indexes SimBench "
            f"steps; a study on other dates needs conventions='mpvbench'): {exc}"
        ) from None
    window = slice(start, start + config.n_steps)
    year = _year_profiles(net)
    timestamps = year["timestamps"][window]

    # loads, PV: noise with the year's standard deviation (base_powergrid_core.py:1036-1111)
    def noisy(key: str, divisor: float, rng, cols=slice(None)):
        full = year[key][:, cols]
        return half_normal_noise(full[window], full.std(axis=0), divisor, rng)

    load_p = noisy("load_p_mw", NOISE_DIVISOR["load"], rngs["noise_load"])
    load_q = noisy("load_q_mvar", NOISE_DIVISOR["load"], rngs["noise_load"])
    pv_avail = noisy("sgen_p_mw", NOISE_DIVISOR["pv"], rngs["noise_pv"], slice(0, n_pv))
    # MPV table: every sgen column scaled to a 0.95 gamma2 peak, noise (base_powergrid_core.py:959-972)
    sg_year = year["sgen_p_mw"]
    peak = sg_year.max(axis=0)
    target_mw = w_to_mw(config.gamma2_wp) * MPV_SOLAR_CELL_EFFICIENCY
    with np.errstate(invalid="ignore", divide="ignore"):
        scaled = np.where(peak > 0, sg_year / peak * target_mw, 0.0)
    mpv_table = half_normal_noise(
        scaled[window], scaled.std(axis=0), NOISE_DIVISOR["mpv"], rngs["noise_mpv"]
    )
    alpha_pide = pide_alpha(mpv_table, load_p)
    # the code's PV penetration (core:1353-1371): every sgen column of its PV table (the MPV
    # sgens too, at their static 0.99 gamma1 times the profile of the PV at their bus)
    pv_table = np.concatenate([pv_avail, sg_year[window][:, n_pv:]], axis=1)
    pv_penetration_pide = pide_alpha(pv_table, load_p)
    # every MPV reads the column of the last PV controller's loop variable (pv_idx, the last PV
    # sgen; helper_powergrid_control_rbc_pp.py:351, 386-401)
    mpv_p = np.minimum(mpv_table[:, n_pv - 1], w_to_mw(config.gamma1_w))
    n_mpv = len(sites)

    # step by step
    t_n = config.n_steps
    n_sg, n_st, n_bus = len(net.sgen), len(net.storage), len(net.bus)
    sg_sn = net.sgen.sn_mva.to_numpy(float)
    st_sn = net.storage.sn_mva.to_numpy(float)
    st_max = st_sn.copy()
    st_min = net.storage.min_p_mw.to_numpy(float)
    e_max = net.storage.max_e_mwh.to_numpy(float) * config.bes.capacity_scale
    bus_pos = pd.Index(net.bus.index)
    sg_bus = bus_pos.get_indexer(net.sgen.bus)
    st_bus = bus_pos.get_indexer(net.storage.bus)
    ld_bus = bus_pos.get_indexer(net.load.bus)
    zone_of = zones.to_numpy()
    sg_zone, st_zone, ld_zone = zone_of[sg_bus], zone_of[st_bus], zone_of[ld_bus]
    mode = config.qcontrol.mode
    strategy = config.strategy
    state = BatteryState(
        soc_percent=np.full(
            n_st, 0.0 if config.bes.soc_init is None else 100.0 * config.bes.soc_init
        ),
        p_self_mw=net.storage.p_mw.to_numpy(float).copy(),  # the controller's own p (at init)
        net_p_mw=net.storage.p_mw.to_numpy(float).copy(),  # what net.storage.p_mw holds
    )
    sgen_p = np.zeros((t_n, n_sg))
    sgen_q = np.zeros((t_n, n_sg))
    sto_p = np.zeros((t_n, n_st))
    sto_q_inj = np.zeros((t_n, n_st))
    soc_out = np.zeros((t_n, n_st))
    p_int = np.zeros((t_n, n_st))
    vm = np.full((t_n, n_bus), np.nan)
    ctrl = ControlledInverters(
        np.zeros(n_sg, bool), np.zeros(n_st, bool), sg_sn, np.where(st_sn > 0, st_sn, 1.0)
    )
    none_q = QControlConfig(mode="none")
    vm_prev = None
    for t in range(t_n):
        # (2) PV and MPV controllers, on the previous step's voltage plus noise
        if (
            vm_prev is None
        ):  # the controllers' first runpp: the grid's static values (pv_controller.py:198)
            first = Injections(
                net.load.p_mw.to_numpy(float)[None, :], net.load.q_mvar.to_numpy(float)[None, :],
                net.sgen.p_mw.to_numpy(float)[None, :], net.storage.p_mw.to_numpy(float)[None, :],
                np.zeros((1, n_sg)), np.zeros((1, n_st)),
            )  # fmt: skip
            vm_prev = solve_timeseries(net, first, qcontrol=none_q, controlled=ctrl).vm_pu[0]
        meas_pv = vm_prev[sg_bus[:n_pv]] + vm_rng.normal(0.0, VM_NOISE_SIGMA_PU, n_pv)
        p_pv, q_pv = pv_setpoints(pv_avail[t], sg_sn[:n_pv], mode, meas_pv)
        sgen_p[t, :n_pv], sgen_q[t, :n_pv] = p_pv, q_pv
        sgen_p[t, n_pv:] = mpv_p[t]
        # (3) batteries in index order, (4) what the grid sees
        state_vm = vm_prev[st_bus] + vm_rng.normal(0.0, VM_NOISE_SIGMA_PU, n_st)
        seen_p, seen_q, soc_out[t], p_int[t] = batteries_step(
            strategy,
            state,
            step=t,
            dt_h=dt_h,
            e_max_mwh=e_max,
            p_max_mw=st_max,
            p_min_mw=st_min,
            sn_mva=st_sn,
            bus=st_bus,
            zone=st_zone,
            sgen_p_mw=np.zeros(n_sg) if t == 0 else sgen_p[t],  # storage_controller.py:761-762
            sgen_bus=sg_bus,
            sgen_zone=sg_zone,
            load_p_mw=load_p[t],
            load_bus=ld_bus,
            load_zone=ld_zone,
            vm_meas_pu=state_vm,
            rng=rngs["bes"],
        )
        sto_p[t], sto_q_inj[t] = seen_p, seen_q
        # (5) the power flow of this step
        one = Injections(
            load_p[t : t + 1], load_q[t : t + 1], sgen_p[t : t + 1], sto_p[t : t + 1],
            sgen_q[t : t + 1], sto_q_inj[t : t + 1],
        )  # fmt: skip
        vm_prev = solve_timeseries(net, one, qcontrol=none_q, controlled=ctrl).vm_pu[0]
        vm[t] = vm_prev

    injections = Injections(
        load_p_mw=np.ascontiguousarray(load_p),
        load_q_mvar=np.ascontiguousarray(load_q),
        sgen_p_mw=sgen_p,
        storage_p_mw=sto_p,
        sgen_q_mvar=sgen_q,
        storage_q_mvar=sto_q_inj,
    )
    params = BesParams(
        eta_cha=np.full(n_st, EFFICIENCY),
        eta_dis=np.full(n_st, 1.0 / EFFICIENCY),
        eta_self=np.full(n_st, SELF_DISCHARGE_PER_DAY / 24.0 * dt_h),
        e_max_mwh=e_max,
        p_cha_max_mw=st_max,
        p_dis_max_mw=-st_min,
        soc_min=SOC_DISCHARGE_LIMIT_PERCENT / 100.0,
        soc_max=SOC_CHARGE_LIMIT_PERCENT / 100.0,
        soc_init=np.full(n_st, soc_out[0].mean() / 100.0 if n_st else 0.0),
    )
    soc_frac = soc_out / 100.0
    bes = BesResult(
        soc=soc_frac,
        p_cha_mw=np.maximum(p_int, 0.0),
        p_dis_mw=np.maximum(-p_int, 0.0),
        e_mwh=soc_frac * e_max,
        e_self_mwh=np.zeros_like(soc_frac),
        params=params.to_frame(net.storage.index),
    )
    mpv = pd.DataFrame(
        {
            "sgen": net.sgen.index[n_pv:].to_numpy(dtype=np.int64),
            "bus": sites["bus"].to_numpy(dtype=np.int64),
            "load": sites["load"].to_numpy(dtype=np.int64),
            "zone": zone_of[bus_pos.get_indexer(sites["bus"])].astype(np.int64),
            "profile_id": f"sgen{n_pv - 1}",
            "wp": float(config.gamma2_wp),
            "va_limit": float(config.gamma1_w),
        },
        columns=MPV_COLUMNS,
    )
    e_load = float(load_p.sum())
    alpha = float(sgen_p[:, n_pv:].sum()) / e_load if e_load > 0 else math.nan
    info = {
        "conventions": PIDE,
        "profile_source": "simbench",
        "zone_profiles": {},
        "mpv_fallback_steps": 0,
        "gamma2_wp": float(config.gamma2_wp),
        "alpha_target_reached": None,
        "pv_at_bes_sgens": pv_at_bes,
        "alpha_pide": alpha_pide,
        "pv_penetration_pide": pv_penetration_pide,
        "n_pv_controlled": n_pv,
        "n_mpv": n_mpv,
    }
    return Scenario(
        config=config,
        net=net,
        timestamps=pd.DatetimeIndex(timestamps),
        zones=zones,
        injections=injections,
        controlled=ctrl,
        bes=bes,
        mpv=mpv,
        alpha=alpha,
        info=info,
    )
