"""MPV generation profiles: per-Wp profiles from a store or from SimBench, scaled by gamma1/gamma2.

Per-Wp profiles
---------------
A *per-Wp profile* is AC power per watt-peak of module power [W/Wp] on the simulated steps. An MPV
with module power gamma2 [Wp] and microinverter limit gamma1 [VA] then feeds
``p_w = clip(per_wp * gamma2, 0, gamma1)`` (:func:`mpv_power_w`); negative measured values (the
standby draw of a microinverter at night) are clipped to 0 because an MPV is modelled as a
generator of active power only.

From a store (:func:`store_per_wp_profiles`)
    ``store.profiles()``: the 15-minute profiles that ``mpvbench profiles`` builds
    (:mod:`mpvbench.profiles`: energy-conserving resampling, flagged readings as gaps, pvlib gap
    filling); rows with ``source == "missing"`` or a null ``p_w`` are unusable. The simulation
    never resamples readings itself: a store with readings but no profiles has no usable MPV
    data (run ``mpvbench profiles``). Each value keeps its ``source`` (measured, interpolated,
    modelled), so that a study can say how many of its MPV values were measured.
    Each system's power is divided by its ``dc_power_w`` (``store.systems()``); systems without a
    positive ``dc_power_w`` are skipped.

    Mapping onto the simulated steps: in a study on the store's own dates (a ``start`` outside
    SimBench's 2016, :func:`mpvbench.simulate.grids.study_steps`) a step takes the store's value
    at exactly its UTC stamp. In a study in SimBench's year a step takes the store's value at the
    same UTC month, day, hour and minute (the sun's position over Germany is then about the same);
    when the store spans several years, the earliest year with a usable value wins. Steps with no
    usable value (outside the measured period, 29 February, gaps) are NaN here and are filled from
    the zone's SimBench fallback profile by :func:`fill_missing`, which counts them.

From SimBench (:func:`simbench_per_wp_profiles`)
    The ``PV*`` columns of ``net.profiles["renewables"]``. SimBench scales them by the sgen's
    ``p_mw``, its installed PV power, so a profile value already is power per installed power:
    we read it as W/Wp unchanged (SimBench PV profiles peak at about 0.6).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError

__all__ = [
    "W_PER_MW",
    "w_to_mw",
    "mpv_power_w",
    "simbench_per_wp_profiles",
    "store_per_wp_profiles",
    "fill_missing",
]

#: The one W -> MW conversion factor of the simulation package.
W_PER_MW = 1e6


def w_to_mw(p_w: Any) -> Any:
    """Convert power from [W] to [MW] (the only place the simulation package does so)."""
    return np.asarray(p_w, dtype=float) / W_PER_MW if not np.isscalar(p_w) else p_w / W_PER_MW


def mpv_power_w(per_wp: np.ndarray, *, gamma1_w: float, gamma2_wp: float) -> np.ndarray:
    """AC power of an MPV [W]: ``clip(per_wp * gamma2_wp, 0, gamma1_w)``.

    Parameters
    ----------
    per_wp : array
        Per-Wp profile [W/Wp].
    gamma1_w : float
        Microinverter apparent-power limit gamma1 [VA]; MPVs feed no reactive power, so it caps
        the active power [W].
    gamma2_wp : float
        Module power gamma2 [Wp].
    """
    return np.clip(np.asarray(per_wp, dtype=float) * gamma2_wp, 0.0, gamma1_w)


def simbench_per_wp_profiles(
    net,
    *,
    start_step: int | None = None,
    n_steps: int | None = None,
    steps: np.ndarray | None = None,
) -> pd.DataFrame:
    """SimBench PV profiles of a window (or of the SimBench steps ``steps``) as per-Wp profiles [W/Wp].

    Returns
    -------
    DataFrame
        One column per ``PV*`` profile of ``net.profiles["renewables"]`` (sorted by name), one row
        per step of the window (RangeIndex).

    Raises
    ------
    ConfigError
        If the net has no SimBench PV profiles.
    """
    profiles = net.get("profiles") if "profiles" in net else None
    ren = profiles.get("renewables") if profiles else None
    cols = sorted(c for c in (ren.columns if ren is not None else []) if str(c).startswith("PV"))
    if not cols:
        raise ConfigError(
            "the grid has no SimBench PV profiles (net.profiles['renewables'] PV*) to fall back "
            "on for MPVs: give a store with MPV data (profile_source='store')"
        )
    if steps is None:
        window = ren[cols].iloc[start_step : start_step + n_steps].to_numpy(dtype=float)
    else:
        window = ren[cols].to_numpy(dtype=float)[np.asarray(steps, dtype=np.int64)]
    return pd.DataFrame(window, columns=cols)


def _step_keys(ts: pd.DatetimeIndex) -> np.ndarray:
    """Integer key month-day-hour-minute of UTC stamps (MMDDhhmm)."""
    ts = pd.DatetimeIndex(ts).tz_convert("UTC")
    return ((ts.month * 100 + ts.day) * 100 + ts.hour) * 100 + ts.minute


def _exact_keys(ts: pd.DatetimeIndex) -> np.ndarray:
    """Integer key of UTC stamps: nanoseconds since the epoch."""
    return pd.DatetimeIndex(ts).tz_convert("UTC").as_unit("ns").asi8


def _as_utc(ts: pd.Series) -> pd.Series:
    ts = pd.to_datetime(ts)
    if ts.dt.tz is None:
        raise ConfigError("store time stamps must be tz-aware UTC, got naive ones")
    return ts.dt.tz_convert("UTC")


def _profiles_from_store(store) -> pd.DataFrame:
    """Long frame system_id, ts (UTC, 15-min start), p_w, source of the usable store profiles."""
    cols = ["system_id", "ts", "p_w", "source"]
    long = store.profiles() if hasattr(store, "profiles") else None
    if long is None or len(long) == 0:
        return pd.DataFrame(columns=cols)
    long = long.copy()
    if "source" not in long:
        long["source"] = "measured"
    ok = long["p_w"].notna() & (long["source"].astype(str) != "missing")
    long = long.loc[ok, cols]
    long["ts"] = _as_utc(long["ts"]).dt.floor("15min")
    long["source"] = long["source"].astype(str)
    return long.groupby(["system_id", "ts"], as_index=False).agg(
        p_w=("p_w", "mean"), source=("source", "first")
    )


def store_per_wp_profiles(
    store, timestamps: pd.DatetimeIndex, *, exact: bool = False
) -> pd.DataFrame:
    """Per-Wp profiles [W/Wp] of every usable store system on the simulated steps.

    Parameters
    ----------
    store
        An object with ``systems()`` and ``profiles()`` (``mpvbench.open_store``).
    timestamps : DatetimeIndex
        UTC interval-start stamps of the simulated steps.
    exact : bool
        True: a step takes the store's value at exactly its stamp (a study on the store's own
        dates). False: at the same UTC month, day and time of day, earliest year first (a study in
        SimBench's year 2016).

    Returns
    -------
    DataFrame
        One column per system (sorted by ``system_id``) with at least one usable value on the
        steps, one row per step (RangeIndex); NaN where the store has no usable value. Empty (no
        columns) when the store has no usable data. ``attrs["sources"]`` is a frame of the same
        shape with each value's profile ``source`` ("" where NaN).
    """
    systems = store.systems()
    wp = pd.to_numeric(systems.set_index("system_id")["dc_power_w"], errors="coerce")
    wp = wp[(wp > 0) & np.isfinite(wp)]
    long = _profiles_from_store(store)
    long = long[long["system_id"].isin(wp.index)]
    key_of = _exact_keys if exact else _step_keys
    keys = key_of(pd.DatetimeIndex(timestamps))
    out, sources = {}, {}
    for system_id, grp in long.groupby("system_id", sort=True):
        grp = grp.sort_values("ts", kind="stable")
        k = key_of(pd.DatetimeIndex(grp["ts"]))
        first = ~pd.Index(k).duplicated(keep="first")  # earliest year wins
        values = pd.Series(grp["p_w"].to_numpy(dtype=float)[first], index=k[first])
        values = values.reindex(keys).to_numpy() / float(wp[system_id])
        if np.isfinite(values).any():
            out[str(system_id)] = values
            src = pd.Series(grp["source"].to_numpy(dtype=object)[first], index=k[first])
            sources[str(system_id)] = src.reindex(keys).fillna("").to_numpy(dtype=object)
    pool = pd.DataFrame(out, index=pd.RangeIndex(len(keys)))
    pool.attrs["sources"] = pd.DataFrame(sources, index=pool.index)
    return pool


def fill_missing(per_wp: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, int]:
    """Fill NaN steps of a per-Wp profile from a fallback profile.

    Returns
    -------
    tuple
        The filled profile [W/Wp] and the number of filled steps.
    """
    per_wp = np.asarray(per_wp, dtype=float)
    missing = ~np.isfinite(per_wp)
    return np.where(missing, fallback, per_wp), int(missing.sum())
