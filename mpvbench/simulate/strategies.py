"""Active-power strategies of PV and BES units (paper Table I).

Each strategy turns the active-power injections of a scenario into a BES dispatch; it depends on
active power only, so it runs before the power flow. Residual power is generation minus
consumption [MW]: generation is every sgen (SimBench PV, PV at BES buses, MPVs), consumption every
load; BES powers are not part of it.

``none``
    BES idle.
``PV-1`` (self-consumption)
    BES idle. PV first covers the load at its own bus and only the residual is fed in; the grid
    sees the bus's net injection, which is the same sum of load and PV in either reading, so the
    injections equal those of ``none``. The Q controllers take the PV inverter's own active power
    as their P input (VDE-AR-N 4105 defines cos phi(P) on the unit's active power), not the
    residual.
``BES-1`` (day-night control, DNC)
    Every BES charges at its power limit during the charge window (default 06-18 local time) until
    SoC_max and discharges at its limit during the discharge window (default 18-06) until SoC_min.
    Local time is the Europe/Berlin wall clock (DST included) of the UTC step stamps; a step belongs
    to a window by its start hour. Where windows overlap, charging wins.
``PV-BES-1`` (decentralised self-consumption)
    Residual at the BES's own bus (PV and MPVs at that bus minus its loads): a surplus charges, a
    deficit discharges, within the limits. Several BES at one bus share its residual.
``PV-BES-2`` (distributed self-consumption)
    Residual of the BES's feeder zone (all generation minus all load in the zone), shared among the
    zone's BES in proportion to their available power (see :func:`mpvbench.simulate.bes.run_dispatch`:
    no BES exceeds its own limits; what they cannot take is left to the grid). BES on the busbar
    (zone -1) form a group of their own with the busbar's residual.
``PV-BES-3`` (distributed SC-DNC)
    As PV-BES-2, but charging only inside the charge window and discharging only inside the
    discharge window.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import scipy.sparse as sp

from mpvbench.errors import ConfigError
from mpvbench.simulate.bes import _BIG_MW, BesParams, BesResult, in_window, run_dispatch
from mpvbench.simulate.config import BesConfig

__all__ = ["STRATEGIES", "LOCAL_TZ", "bus_residual_mw", "dispatch"]

STRATEGIES = ("none", "PV-1", "BES-1", "PV-BES-1", "PV-BES-2", "PV-BES-3")
#: Time zone of the DNC windows.
LOCAL_TZ = "Europe/Berlin"


def bus_residual_mw(
    net, *, load_p_mw: np.ndarray, sgen_p_mw: np.ndarray, buses: pd.Index | None = None
) -> pd.DataFrame:
    """Residual power of every bus [MW]: generation (sgens) minus consumption (loads).

    Out-of-service elements do not count.

    Returns
    -------
    DataFrame
        (T, n_bus), columns ``net.bus.index`` (or ``buses``).
    """
    buses = net.bus.index if buses is None else buses
    col = pd.Index(buses).get_indexer
    n_t = load_p_mw.shape[0]
    out = np.zeros((n_t, len(buses)))
    for table, p, sign in (("sgen", sgen_p_mw, 1.0), ("load", load_p_mw, -1.0)):
        el = net[table]
        if not len(el):
            continue
        idx = col(el.bus.to_numpy())
        ok = el.in_service.to_numpy(dtype=bool) & (idx >= 0)
        # element -> bus incidence (n_bus, n_element), sparse: sums element columns into bus
        # columns (a dense BLAS product costs milliseconds when BLAS threads compete for cores)
        rows = np.flatnonzero(ok)
        incidence = sp.csr_matrix(
            (np.full(rows.size, sign), (idx[ok], rows)), shape=(len(buses), len(el))
        )
        out += (incidence @ np.asarray(p, dtype=float).T).T
    return pd.DataFrame(out, columns=pd.Index(buses))


def dispatch(
    strategy: str,
    *,
    net,
    zones: pd.Series,
    load_p_mw: np.ndarray,
    sgen_p_mw: np.ndarray,
    timestamps: pd.DatetimeIndex,
    params: BesParams,
    bes: BesConfig,
    dt_h: float = 0.25,
) -> BesResult:
    """BES dispatch of a strategy of Table I.

    Parameters
    ----------
    strategy : str
        One of :data:`STRATEGIES`.
    net : pandapowerNet
        The grid (buses of loads, sgens and storages).
    zones : Series
        Feeder zone of every bus.
    load_p_mw, sgen_p_mw : array (T, n)
        Active power of loads (consumption positive) and sgens (generation positive) [MW].
    timestamps : DatetimeIndex
        UTC interval-start stamps of the steps.
    params : BesParams
        The BES units, in ``net.storage.index`` order.
    bes : BesConfig
        Charge and discharge windows (local hours).
    dt_h : float
        Step length [h].

    Returns
    -------
    BesResult
    """
    if strategy not in STRATEGIES:
        raise ConfigError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
    n_t = load_p_mw.shape[0]
    n = params.eta_cha.size
    storage_bus = net.storage.bus.to_numpy(dtype=np.int64)
    if strategy in ("none", "PV-1") or n == 0:
        return run_dispatch(params, np.zeros((n_t, 1)), np.zeros(n, np.int64), dt_h=dt_h)
    cha_win = in_window(timestamps, bes.charge_window, tz=LOCAL_TZ)
    dis_win = in_window(timestamps, bes.discharge_window, tz=LOCAL_TZ)
    if strategy == "BES-1":
        request = np.where(cha_win, _BIG_MW, np.where(dis_win, -_BIG_MW, 0.0))
        p_res = np.repeat(request[:, None], n, axis=1)
        return run_dispatch(params, p_res, np.arange(n), dt_h=dt_h)
    residual = bus_residual_mw(net, load_p_mw=load_p_mw, sgen_p_mw=sgen_p_mw)
    if strategy == "PV-BES-1":
        keys, group = np.unique(storage_bus, return_inverse=True)
        p_res = residual[keys].to_numpy()
        return run_dispatch(params, p_res, group, dt_h=dt_h)
    # distributed strategies: zone residuals
    bus_zone = zones.reindex(net.bus.index).fillna(-1).astype(np.int64)
    zone_res = residual.T.groupby(bus_zone.to_numpy()).sum().T  # (T, n_zone_ids)
    unit_zone = bus_zone.loc[storage_bus].to_numpy()
    keys, group = np.unique(unit_zone, return_inverse=True)
    p_res = zone_res[keys].to_numpy()
    if strategy == "PV-BES-2":
        return run_dispatch(params, p_res, group, dt_h=dt_h)
    return run_dispatch(params, p_res, group, allow_cha=cha_win, allow_dis=dis_win, dt_h=dt_h)
