"""MPV placement (concentration beta), zone profile assignment and penetration alpha.

Rules (paper Sec. V-B and VII-B):

* **beta** is the share of load buses given one MPV: ``round(beta * N)`` of the N buses with an
  in-service load (half rounded up) are chosen at random without replacement (seeded). The MPV
  belongs to the bus's first load (lowest index; in SimBench the household load comes before the
  heat pump and EV loads of configurations 1 and 2) and sits at that load's bus.
* Each MPV is a pandapower sgen with ``type="MPV"``, ``name="MPV <k>"``, ``sn_mva = gamma1`` and
  ``q_mvar = 0`` (MPVs feed active power only and are not Q-controlled).
* **One profile per control zone**: all MPVs of a zone share one per-Wp profile (they are
  geographically correlated); profiles are assigned to zones at random (seeded), without
  replacement while there are at least as many profiles as zones, else with replacement.
* **alpha** = energy of all MPVs over the simulated period / energy of all loads over the same
  period (the paper's E_MPV / E_feeder), from the noise-free profiles.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pandas as pd

from mpvbench.simulate.mpv_profiles import w_to_mw

__all__ = [
    "MPV_TYPE",
    "MPV_COLUMNS",
    "choose_mpv_buses",
    "add_mpvs",
    "assign_zone_profiles",
    "penetration",
    "gamma2_for_alpha",
]

#: ``net.sgen.type`` of an MPV.
MPV_TYPE = "MPV"
#: Columns of the MPV table of a scenario.
MPV_COLUMNS = ["sgen", "bus", "load", "zone", "profile_id", "wp", "va_limit"]


def choose_mpv_buses(net, *, beta: float, rng: np.random.Generator) -> pd.DataFrame:
    """Choose the load buses that get an MPV.

    Parameters
    ----------
    net : pandapowerNet
        The grid.
    beta : float
        Concentration: share of load buses given one MPV [0-1].
    rng : Generator
        Random stream of the placement.

    Returns
    -------
    DataFrame
        ``bus`` and ``load`` (the bus's first in-service load) of each chosen bus, sorted by bus.
    """
    loads = net.load[net.load.in_service.astype(bool)]
    first = loads.reset_index().groupby("bus", sort=True)["index"].min()
    n_buses = len(first)
    n_mpv = min(n_buses, int(math.floor(beta * n_buses + 0.5)))
    chosen = np.sort(rng.choice(n_buses, size=n_mpv, replace=False)) if n_mpv else []
    picked = first.iloc[chosen]
    return pd.DataFrame(
        {"bus": picked.index.to_numpy(dtype=np.int64), "load": picked.to_numpy(dtype=np.int64)}
    )


def add_mpvs(
    net, sites: pd.DataFrame, zones: pd.Series, *, gamma1_w: float, gamma2_wp: float
) -> pd.DataFrame:
    """Add one MPV sgen per site to ``net`` (in place).

    Parameters
    ----------
    net : pandapowerNet
        The grid; MPV sgens are appended to ``net.sgen``.
    sites : DataFrame
        ``bus`` and ``load`` per MPV (:func:`choose_mpv_buses`).
    zones : Series
        Feeder zone of every bus (:func:`mpvbench.simulate.zones.feeder_zones`).
    gamma1_w : float
        Microinverter apparent-power limit [VA].
    gamma2_wp : float
        Module power [Wp].

    Returns
    -------
    DataFrame
        The MPV table (:data:`MPV_COLUMNS`; ``profile_id`` still empty).
    """
    n = len(sites)
    buses = sites["bus"].to_numpy(dtype=np.int64)
    sgens = _append_mpv_sgens(net, buses, gamma1_w=gamma1_w, gamma2_wp=gamma2_wp) if n else []
    rows = [
        (int(sgen), int(bus), int(load), int(zones.loc[bus]), "", gamma2_wp, gamma1_w)
        for sgen, bus, load in zip(sgens, buses, sites["load"], strict=True)
    ]
    table = pd.DataFrame(rows, columns=MPV_COLUMNS)
    return table.astype(
        {"sgen": "int64", "bus": "int64", "load": "int64", "zone": "int64", "profile_id": object}
    ).astype({"wp": float, "va_limit": float})


#: sgen tables with MPVs appended: [(table before, table with the most MPVs made so far)]
_MPV_TABLES: list[tuple[pd.DataFrame, pd.DataFrame]] = []
_MPV_TABLES_SIZE = 8


def _create_mpv_sgens(net, buses: np.ndarray, *, gamma1_w: float, gamma2_wp: float) -> np.ndarray:
    import pandapower as pp

    n = len(buses)
    return pp.create_sgens(
        net,
        buses,
        p_mw=np.full(n, w_to_mw(min(gamma1_w, gamma2_wp))),
        q_mvar=np.zeros(n),
        sn_mva=np.full(n, w_to_mw(gamma1_w)),
        name=[f"MPV {k}" for k in range(n)],
        type=MPV_TYPE,
    )


def _same_table(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    return (
        list(a.columns) == list(b.columns)
        and a.index.equals(b.index)
        and a.dtypes.equals(b.dtypes)
        and a.equals(b)
    )


def _append_mpv_sgens(net, buses: np.ndarray, *, gamma1_w: float, gamma2_wp: float) -> np.ndarray:
    """``pandapower.create_sgens`` of the MPVs at ``buses``; returns their sgen indices.

    What ``create_sgens`` makes of a table depends on the table before and on the MPVs' buses,
    powers and ratings only through the ``bus``, ``p_mw`` and ``sn_mva`` values of the new rows
    (``name`` is ``"MPV <k>"``, the index counts on from the table's): the table with MPVs is made
    once per table before (on a copy), and every scenario that starts from an equal table takes
    its first rows and writes its buses, powers and ratings in (``create_sgens`` costs
    milliseconds of pandas work per call).
    """
    n = len(buses)
    before = net.sgen
    hit = next((h for h in _MPV_TABLES if _same_table(h[0], before)), None)
    if hit is None or len(hit[1]) - len(before) < n:
        _MPV_TABLES[:] = [h for h in _MPV_TABLES if h is not hit]
        # as many rows as there are load buses (the most MPVs a scenario places), once
        n_make = max(n, int(net.load.bus.nunique()))
        scratch = copy.copy(net)
        scratch["sgen"] = before.copy()
        _create_mpv_sgens(scratch, np.resize(buses, n_make), gamma1_w=gamma1_w, gamma2_wp=gamma2_wp)
        if len(_MPV_TABLES) >= _MPV_TABLES_SIZE:
            _MPV_TABLES.pop(0)
        hit = (before.copy(), scratch["sgen"])
        _MPV_TABLES.append(hit)
    m = len(before)
    after = hit[1].iloc[: m + n].copy()
    for col, value in (
        ("bus", buses),
        ("p_mw", np.full(n, w_to_mw(min(gamma1_w, gamma2_wp)))),
        ("sn_mva", np.full(n, w_to_mw(gamma1_w))),
    ):
        values = after[col].to_numpy().copy()
        values[m:] = np.asarray(value).astype(values.dtype)
        after[col] = values
    net["sgen"] = after
    return after.index.to_numpy()[m:]


def assign_zone_profiles(
    zone_ids: list[int], profile_ids: list[str], *, rng: np.random.Generator
) -> dict[int, str]:
    """Give every zone one profile at random.

    Without replacement when there are at least as many profiles as zones (every zone gets a
    different one), else with replacement.
    """
    zone_ids = sorted(int(z) for z in zone_ids)
    if not zone_ids:
        return {}
    if not profile_ids:
        raise ValueError("no profiles to assign")
    replace = len(profile_ids) < len(zone_ids)
    pick = rng.choice(len(profile_ids), size=len(zone_ids), replace=replace)
    return {z: profile_ids[int(i)] for z, i in zip(zone_ids, pick, strict=True)}


def penetration(mpv_p_mw: np.ndarray, load_p_mw: np.ndarray) -> float:
    """MPV penetration alpha = E_MPV / E_load over the same steps [-].

    Parameters
    ----------
    mpv_p_mw : array (T, n_mpv)
        MPV active power [MW].
    load_p_mw : array (T, n_load)
        Load active power [MW], consumption positive.
    """
    e_load = float(np.sum(load_p_mw))
    e_mpv = float(np.sum(mpv_p_mw))
    return e_mpv / e_load if e_load > 0 else float("nan")


def gamma2_for_alpha(
    per_wp: np.ndarray, *, gamma1_w: float, load_e_mw: float, alpha_target: float
) -> tuple[float, bool]:
    """Module power gamma2 [Wp] at which the MPVs reach a target penetration.

    All MPVs share one gamma2 (scaled uniformly); the clip at gamma1 stays, so alpha grows with
    gamma2 only up to the value reached when every MPV feeds gamma1 whenever it produces anything.

    Parameters
    ----------
    per_wp : array (T, n_mpv)
        Per-Wp profile of every MPV [W/Wp].
    gamma1_w : float
        Microinverter limit [VA].
    load_e_mw : float
        Sum over steps and loads of load power [MW] (the same step weight as the MPV sum).
    alpha_target : float
        Target penetration [-].

    Returns
    -------
    tuple
        gamma2 [Wp] and whether the target is reached (to 1e-9 relative); when it is not, gamma2
        is the smallest value that reaches the largest possible alpha.
    """
    x = np.clip(np.asarray(per_wp, dtype=float).ravel(), 0.0, None)
    x = x[x > 0]
    if alpha_target <= 0:
        return 0.0, True
    if x.size == 0 or load_e_mw <= 0:
        return 0.0, False

    def alpha(g2: float) -> float:
        return float(w_to_mw(np.minimum(x * g2, gamma1_w).sum())) / load_e_mw

    g_hi = gamma1_w / x.min()  # every MPV clipped whenever it produces
    if alpha(g_hi) < alpha_target * (1 - 1e-9):
        return g_hi, False
    lo, hi = 0.0, g_hi
    for _ in range(200):  # alpha(g2) is continuous and non-decreasing: bisection
        mid = 0.5 * (lo + hi)
        if alpha(mid) < alpha_target:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return hi, True
