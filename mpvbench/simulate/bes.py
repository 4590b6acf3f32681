"""Battery energy storage (BES) model with uncertainty: paper eq. BES-1 ... BES-9.

Energy balance
--------------
The paper writes eq. (BES-1) as ``E_t = E_{t-1} - (eta_cha * p_cha_t + p_dis_t / eta_dis) * dt -
eta_self * E_max`` with ``p_cha <= 0`` (charging, paper sign) and ``p_dis >= 0``. Here both powers
are kept as non-negative magnitudes (``p_cha_mw``, ``p_dis_mw`` >= 0) and each step is::

    s_t   = min(eta_self * E_max, E_{t-1} - E_min)                 # self-discharge [MWh]
    E_t   = E_{t-1} - s_t + eta_cha * p_cha_t * dt - p_dis_t / eta_dis * dt

so charging with p_cha (drawn from the grid) stores eta_cha * p_cha * dt and delivering p_dis to
the grid takes p_dis / eta_dis * dt out of the cells, as BES-1 intends. Self-discharge is the
paper's eta_self * E_max per step but stops at the SoC floor (E_min = soc_min * E_max): the paper
requires ``soc_min <= SoC_t`` (BES-9) at every step, and an idle battery at its floor would
otherwise fall below it; we read this as the battery management keeping the cells at the floor.
The loss of every step is returned (``e_self_mwh``), so that
``E_T - E_0 = sum(eta_cha p_cha dt) - sum(p_dis / eta_dis dt) - sum(e_self)`` closes exactly.

Limits (BES-3, -4, -6, -9) hold exactly within each step: a request is cut to the power limit and
to the power that brings the SoC exactly to its bound, never beyond; a step either charges or
discharges (or idles), never both.

Parameters of the units
-----------------------
Every in-service storage of the grid is a BES unit: SimBench has ``PV_Storage`` units in
configurations 1 and 2 (e.g. 4 and 5 on ``1-LV-rural1``) and none in configuration 0, where the
BES strategies therefore have nothing to dispatch.

* eta_cha, eta_dis, eta_self ~ N(mean, (sigma_rel * mean)^2) per unit (BES-2, sigma = 1 % of the
  mean by default), drawn in that order from the BES random stream; efficiencies are capped at 1
  and self-discharge at >= 0 (a 1 % sigma makes a cap a > 5-sigma event).
* Power limits from the SimBench storage: charge ``|min_p_mw|`` (SimBench stores the storage's
  rating there, with ``p_mw = min_p_mw = -sn_mva``), falling back to ``|p_mw|`` then ``sn_mva``;
  discharge ``max_p_mw`` when positive (SimBench writes 0 there, not a usable limit), else the
  charge limit.
* E_max = ``max_e_mwh * capacity_scale``; SoC limits soc_min..soc_max (20-90 % by default).
* Initial SoC: ``soc_init`` clipped into [soc_min, soc_max] (the paper starts at 0 % yet demands
  SoC >= 20 %: with the default 0.20 the batteries start empty as far as they may be), or drawn
  uniformly in [soc_min, soc_max] per unit when ``soc_init`` is None.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from mpvbench.simulate._numba_cache import njit
from mpvbench.simulate.config import BesConfig

__all__ = [
    "BesParams",
    "BesResult",
    "bes_power_limits",
    "draw_bes_params",
    "run_dispatch",
    "in_window",
    "add_pv_at_bes_buses",
]

_BIG_MW = 1e30  # a request "as much as possible" (DNC); finite so that 0 * request stays 0


@dataclass
class BesParams:
    """Parameters of every BES unit (arrays of shape (n_storage,))."""

    eta_cha: np.ndarray  # charge efficiency [-]
    eta_dis: np.ndarray  # discharge efficiency [-]
    eta_self: np.ndarray  # self-discharge per step, share of E_max [-]
    e_max_mwh: np.ndarray  # capacity [MWh]
    p_cha_max_mw: np.ndarray  # charge power limit [MW]
    p_dis_max_mw: np.ndarray  # discharge power limit [MW]
    soc_min: float
    soc_max: float
    soc_init: np.ndarray  # SoC before the first step [-]

    def to_frame(self, index: pd.Index | None = None) -> pd.DataFrame:
        """One row per unit (index = storage index)."""
        n = self.eta_cha.size
        return pd.DataFrame(
            {
                "eta_cha": self.eta_cha,
                "eta_dis": self.eta_dis,
                "eta_self": self.eta_self,
                "e_max_mwh": self.e_max_mwh,
                "p_cha_max_mw": self.p_cha_max_mw,
                "p_dis_max_mw": self.p_dis_max_mw,
                "soc_min": np.full(n, self.soc_min),
                "soc_max": np.full(n, self.soc_max),
                "soc_init": self.soc_init,
            },
            index=index,
        )


@dataclass
class BesResult:
    """BES trajectories of a scenario, arrays (T, n_storage) in ``net.storage.index`` order.

    ``soc`` and ``e_mwh`` are the state at the *end* of each step; ``params`` has one row per unit
    with the drawn ``eta_cha``, ``eta_dis``, ``eta_self``, ``e_max_mwh``, power limits, SoC limits
    and ``soc_init``.
    """

    soc: np.ndarray  # [-]
    p_cha_mw: np.ndarray  # charging power drawn from the grid [MW], >= 0
    p_dis_mw: np.ndarray  # discharging power delivered to the grid [MW], >= 0
    e_mwh: np.ndarray  # stored energy [MWh]
    e_self_mwh: np.ndarray  # self-discharge of each step [MWh], >= 0
    params: pd.DataFrame

    @property
    def storage_p_mw(self) -> np.ndarray:
        """Storage power in pandapower convention [MW]: positive = charging."""
        return self.p_cha_mw - self.p_dis_mw


def bes_power_limits(storage: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Charge and discharge power limits [MW] of storages (rule in the module docstring)."""

    def col(name: str) -> np.ndarray:
        if name not in storage:
            return np.full(len(storage), np.nan)
        return pd.to_numeric(storage[name], errors="coerce").to_numpy(dtype=float)

    cha = np.abs(col("min_p_mw"))
    for alt in (np.abs(col("p_mw")), col("sn_mva")):
        bad = ~(np.isfinite(cha) & (cha > 0))
        cha[bad] = alt[bad]
    cha = np.where(np.isfinite(cha) & (cha > 0), cha, 0.0)
    dis = col("max_p_mw")
    dis = np.where(np.isfinite(dis) & (dis > 0), dis, cha)
    return cha, dis


def draw_bes_params(storage: pd.DataFrame, cfg: BesConfig, rng: np.random.Generator) -> BesParams:
    """Draw the uncertain parameters of every storage (BES-2) and collect its limits.

    Parameters
    ----------
    storage : DataFrame
        ``net.storage``.
    cfg : BesConfig
        Means, sigma, SoC limits, initial SoC, capacity scale.
    rng : Generator
        The BES random stream: always draws eta_cha, eta_dis, eta_self (n each) and n uniforms
        for the initial SoC, in this order, whatever the options.
    """
    n = len(storage)

    def normal(mean: float) -> np.ndarray:
        return rng.normal(mean, abs(cfg.sigma_rel * mean), size=n)

    eta_cha = np.clip(normal(cfg.eta_cha_mean), 1e-6, 1.0)
    eta_dis = np.clip(normal(cfg.eta_dis_mean), 1e-6, 1.0)
    eta_self = np.clip(normal(cfg.eta_self_mean), 0.0, None)
    u = rng.uniform(cfg.soc_min, cfg.soc_max, size=n)
    if cfg.soc_init is None:
        soc_init = u
    else:
        soc_init = np.full(n, float(np.clip(cfg.soc_init, cfg.soc_min, cfg.soc_max)))
    e_max = pd.to_numeric(storage["max_e_mwh"], errors="coerce").to_numpy(dtype=float)
    e_max = np.where(np.isfinite(e_max), e_max, 0.0) * cfg.capacity_scale
    cha, dis = bes_power_limits(storage)
    return BesParams(
        eta_cha, eta_dis, eta_self, e_max, cha, dis, cfg.soc_min, cfg.soc_max, soc_init
    )


@njit()
def _dispatch_kernel(
    p_res, group, n_groups, allow_cha, allow_dis, p_cha_max, p_dis_max, e_lo, e_hi, eta_cha,
    eta_dis, e_self, e0, dt_h,
):  # fmt: skip
    n_t = p_res.shape[0]
    n = group.size
    p_cha = np.zeros((n_t, n))
    p_dis = np.zeros((n_t, n))
    e = np.zeros((n_t, n))
    loss = np.zeros((n_t, n))
    e_prev = e0.copy()
    e_mid = np.empty(n)
    cha_cap = np.empty(n)
    dis_cap = np.empty(n)
    cha_tot = np.empty(n_groups)
    dis_tot = np.empty(n_groups)
    for t in range(n_t):
        cha_tot[:] = 0.0
        dis_tot[:] = 0.0
        for i in range(n):
            s = min(e_self[i], max(e_prev[i] - e_lo[i], 0.0))
            loss[t, i] = s
            e_mid[i] = e_prev[i] - s
            c = (e_hi[i] - e_mid[i]) / (eta_cha[i] * dt_h)
            cha_cap[i] = max(0.0, min(p_cha_max[i], c))
            d = (e_mid[i] - e_lo[i]) * eta_dis[i] / dt_h
            dis_cap[i] = max(0.0, min(p_dis_max[i], d))
            cha_tot[group[i]] += cha_cap[i]
            dis_tot[group[i]] += dis_cap[i]
        for i in range(n):
            g = group[i]
            r = p_res[t, g]
            if r > 0.0 and allow_cha[t] and cha_tot[g] > 0.0:
                share = min(1.0, r / cha_tot[g])
                p_cha[t, i] = cha_cap[i] if share >= 1.0 else share * cha_cap[i]
            elif r < 0.0 and allow_dis[t] and dis_tot[g] > 0.0:
                share = min(1.0, -r / dis_tot[g])
                p_dis[t, i] = dis_cap[i] if share >= 1.0 else share * dis_cap[i]
            en = e_mid[i] + eta_cha[i] * p_cha[t, i] * dt_h - p_dis[t, i] / eta_dis[i] * dt_h
            en = min(max(en, e_lo[i]), e_hi[i])
            e[t, i] = en
            e_prev[i] = en
    return p_cha, p_dis, e, loss


def run_dispatch(
    params: BesParams,
    p_res_mw: np.ndarray,
    group: np.ndarray,
    *,
    allow_cha: np.ndarray | None = None,
    allow_dis: np.ndarray | None = None,
    dt_h: float = 0.25,
) -> BesResult:
    """Dispatch BES units step by step to absorb surpluses and cover deficits of their groups.

    Every unit belongs to a group (its bus, its zone, or itself); at each step the group's
    residual power ``r`` [MW] (generation minus consumption) is shared among the group's units:
    ``r > 0`` charges them, ``r < 0`` discharges them, each in proportion to its available power
    (its headroom: the smaller of its power limit and the power that brings its SoC to the bound
    within the step). So no unit exceeds its own limits and together they take ``min(|r|, sum of
    headrooms)``; the rest is left to the grid.

    Parameters
    ----------
    params : BesParams
        The units.
    p_res_mw : array (T, n_groups)
        Residual power of each group [MW]: generation minus consumption.
    group : array (n_storage,) of int
        Group of each unit, 0 .. n_groups-1.
    allow_cha, allow_dis : array (T,) of bool, optional
        Steps in which charging / discharging is allowed (default: all).
    dt_h : float
        Step length [h].
    """
    p_res_mw = np.ascontiguousarray(p_res_mw, dtype=np.float64)
    n_t = p_res_mw.shape[0]
    n = params.eta_cha.size
    group = np.ascontiguousarray(group, dtype=np.int64)
    allow_cha = np.ones(n_t, bool) if allow_cha is None else np.asarray(allow_cha, bool)
    allow_dis = np.ones(n_t, bool) if allow_dis is None else np.asarray(allow_dis, bool)
    e_lo = params.soc_min * params.e_max_mwh
    e_hi = params.soc_max * params.e_max_mwh
    e0 = params.soc_init * params.e_max_mwh
    e_self = params.eta_self * params.e_max_mwh
    if n == 0:
        empty = np.zeros((n_t, 0))
        return BesResult(empty, empty, empty, empty, empty, params.to_frame())
    p_cha, p_dis, e, loss = _dispatch_kernel(
        p_res_mw, group, int(p_res_mw.shape[1]), allow_cha, allow_dis,
        params.p_cha_max_mw.astype(float), params.p_dis_max_mw.astype(float), e_lo, e_hi,
        params.eta_cha, params.eta_dis, e_self, e0, float(dt_h),
    )  # fmt: skip
    with np.errstate(invalid="ignore", divide="ignore"):
        soc = np.where(params.e_max_mwh > 0, e / params.e_max_mwh, 0.0)
    return BesResult(soc, p_cha, p_dis, e, loss, params.to_frame())


def in_window(timestamps: pd.DatetimeIndex, window: tuple[int, int], *, tz: str) -> np.ndarray:
    """Steps whose local start hour lies in ``[start, end)`` (wrapping past midnight).

    Parameters
    ----------
    timestamps : DatetimeIndex
        UTC interval-start stamps.
    window : tuple of int
        Local hours ``(start, end)``; ``start > end`` wraps past midnight, ``start == end`` is the
        whole day.
    tz : str
        Time zone of the local hours (wall clock, DST included).
    """
    start, end = int(window[0]), int(window[1])
    hour = pd.DatetimeIndex(timestamps).tz_convert(tz).hour.to_numpy()
    if start == end:
        return np.ones(hour.size, bool)
    if start < end:
        return (hour >= start) & (hour < end)
    return (hour >= start) | (hour < end)


def add_pv_at_bes_buses(net) -> list[int]:
    """Give every in-service storage's bus a PV system (sgen ``type="PV"``), in place.

    Rule (the paper adds a PV plant at every BES bus but gives no size): the PV is rated like its
    storage, ``p_mw = sn_mva =`` the storage's charge power limit (SimBench's ``PV_Storage`` units
    hold 2 h of that power); its profile is the PV profile named in the storage's SimBench profile
    (``Storage_PV8_L1-A`` -> ``PV8``) when the net has it, else the most common profile of the
    net's PV sgens (ties: the first by name).

    A storage whose PV sgen (``name="PV at BES <storage name>"``) already exists is skipped.

    Returns
    -------
    list of int
        Indices of the new sgens.
    """
    import pandapower as pp

    profiles = net.get("profiles") if "profiles" in net else None
    ren = profiles.get("renewables") if profiles else None
    available = set(ren.columns) if ren is not None else set()
    pv = net.sgen[net.sgen.get("type", pd.Series(dtype=object)).astype(str) == "PV"]
    common = None
    if "profile" in pv and pv["profile"].notna().any():
        counts = pv["profile"].dropna().astype(str).value_counts()
        common = sorted(counts[counts == counts.max()].index)[0]
    storages = net.storage[net.storage.in_service.astype(bool)]
    cha, _ = bes_power_limits(storages)
    existing = set(net.sgen["name"].astype(str)) if "name" in net.sgen else set()
    new = []
    for (idx, row), p_mw in zip(storages.iterrows(), cha, strict=True):
        name = f"PV at BES {row.get('name', idx)}"
        if name in existing:  # a grid saved from a scenario already has it
            continue
        profile = common
        parts = str(row.get("profile", "")).split("_")
        if len(parts) >= 2 and parts[0] == "Storage" and parts[1] in available:
            profile = parts[1]
        kwargs = {"profile": profile} if profile is not None else {}
        sgen = pp.create_sgen(
            net,
            int(row["bus"]),
            p_mw=float(p_mw),
            q_mvar=0.0,
            sn_mva=float(p_mw),
            name=name,
            type="PV",
            **kwargs,
        )
        new.append(int(sgen))
    return new
