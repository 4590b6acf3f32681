"""Profiles of every system of a store: flags, resampling per system in chunks, filling, writing."""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench import __version__, _schema
from mpvbench.errors import ConfigError, StoreError
from mpvbench.profiles._fill import (
    MEASURED,
    NEIGHBOUR_MAX_KM,
    Sibling,
    constrain_to_counter,
    fill_gaps,
)
from mpvbench.profiles._potential import PotentialSystem, potentials_ac_w
from mpvbench.profiles._resample import (
    COUNTER_MAX_W,
    SPACING_DAYS,
    counter_energy,
    counter_pairs,
    max_span_s,
    resample_spans,
    spread_spans,
)
from mpvbench.profiles._summary import summarise, system_lines, warnings_of
from mpvbench.validate.checks import EXCLUDING_CHECKS, INVALIDATING_CHECKS

__all__ = [
    "INVALIDATING_CHECKS",
    "EXCLUDING_CHECKS",
    "CHUNK_DAYS",
    "SystemIntervals",
    "ProfileBuild",
    "parse_resolution",
    "resample_system",
    "fill_systems",
    "profiles_from_frames",
    "build_profiles",
]

log = logging.getLogger(__name__)

#: checks whose readings' counters may not bound a gap fill, beside the invalidating ones
COUNTER_UNTRUSTED_CHECKS = ("clock_jump",)
#: the ``fill_reason`` of a gap whose fill is scaled to the meter's counter across it
COUNTER_FILL_REASON = "gap+counter"
#: columns of the summary table printed above the per-system lines
TABLE_COLUMNS = (
    "system_id", "intervals", "measured", "interpolated", "modelled", "missing",
    "flagged_readings", "e_kwh",
)  # fmt: skip
#: days of readings held in memory at once per system
CHUNK_DAYS = 31
#: a counter increment above this multiple of the inverter rating is not plausible [-]
COUNTER_RATING_FACTOR = 1.5
GAP = "gap"
_NS = 1_000_000_000
#: no system_id: one system is read at a time, and strings cost most in the conversion
_READ_COLUMNS = ["ts", "p_w", "e_wh", "interval_s"]

FillMethod = Literal["pvlib", "none"]


def parse_resolution(resolution: str | float | pd.Timedelta) -> float:
    """Interval length [s] of a resolution such as ``"15min"``; it must divide a day."""
    try:
        seconds = (
            float(resolution)
            if isinstance(resolution, (int, float))
            else pd.Timedelta(resolution).total_seconds()
        )
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"resolution: not a duration: {resolution!r} (e.g. 15min)") from exc
    if not (60 <= seconds <= 86400) or 86400 % seconds:
        raise ConfigError(
            f"resolution: must be between 1min and 1D and divide a day, got {resolution!r}"
        )
    return seconds


@dataclass
class SystemIntervals:
    """Resampled intervals of one system, before filling.

    Attributes
    ----------
    system_id : str
    starts_ns : array of int64
        Interval starts [ns since the epoch, UTC].
    e_wh, covered_s : arrays
        Measured energy [Wh] and covered time [s] of each interval.
    reason : array of str
        The highest-priority invalidating check flagged in the interval, else ``"gap"``.
    excluded : array of bool
        Inside a period of :data:`EXCLUDING_CHECKS` (not commissioned, decommissioned, a meter
        counting generation as negative).
    flagged_readings : int
        Readings whose ``p_w`` a flag invalidated.
    counter_e_wh, counter_covered_s : arrays, optional
        The meter's counter energy [Wh] per interval and the time its spans cover [s]
        (:func:`mpvbench.profiles._resample.counter_energy`, gaps included); None without a
        counter.
    counter_gaps : (t0_ns, t1_ns, de_wh), optional
        Counter spans across gaps whose readings are valid, with a plausible increase: the
        gap fill is scaled to them.
    readings : int
        Readings of the system.
    """

    system_id: str
    starts_ns: np.ndarray
    e_wh: np.ndarray
    covered_s: np.ndarray
    reason: np.ndarray
    excluded: np.ndarray
    flagged_readings: int = 0
    counter_e_wh: np.ndarray | None = None
    counter_covered_s: np.ndarray | None = None
    counter_gaps: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    readings: int = 0


def _flag_periods(flags: pd.DataFrame | None, system_id: str) -> pd.DataFrame:
    if flags is None or flags.empty:
        return pd.DataFrame(columns=["start_ns", "end_ns", "check"])
    f = flags[(flags["system_id"] == system_id) & flags["check"].isin(INVALIDATING_CHECKS)]
    return pd.DataFrame(
        {
            "start_ns": pd.DatetimeIndex(f["start"]).as_unit("ns").asi8,
            "end_ns": pd.DatetimeIndex(f["end"]).as_unit("ns").asi8,
            "check": f["check"].to_numpy(dtype=str),
        }
    )


def _untrusted_periods(flags: pd.DataFrame | None, system_id: str) -> pd.DataFrame:
    """Periods whose readings' counters may not bound a gap: invalidating flags and clock jumps
    (a reading stamped an hour off puts its counter at the wrong time)."""
    if flags is None or flags.empty:
        return pd.DataFrame(columns=["start_ns", "end_ns", "check"])
    f = flags[
        (flags["system_id"] == system_id)
        & flags["check"].isin((*INVALIDATING_CHECKS, *COUNTER_UNTRUSTED_CHECKS))
    ]
    return pd.DataFrame(
        {
            "start_ns": pd.DatetimeIndex(f["start"]).as_unit("ns").asi8,
            "end_ns": pd.DatetimeIndex(f["end"]).as_unit("ns").asi8,
            "check": f["check"].to_numpy(dtype=str),
        }
    )


def _trusted_gaps(
    t0: np.ndarray,
    t1: np.ndarray,
    de: np.ndarray,
    untrusted: pd.DataFrame,
    counter_max_w: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The counter spans across gaps that may bound a fill: both readings trusted, the
    increase not negative (a reset or rollover) and at most ``counter_max_w`` on average."""
    if len(t0) == 0:
        return t0, t1, de
    bad = _invalid_mask_at(t0, untrusted) | _invalid_mask_at(t1, untrusted)
    dt_h = (t1 - t0) / _NS / 3600.0
    ok = ~bad & (de >= 0.0) & (de <= counter_max_w * dt_h)
    return t0[ok], t1[ok], de[ok]


def _invalid_mask_at(ts_ns: np.ndarray, periods: pd.DataFrame) -> np.ndarray:
    """:func:`_invalid_mask` for stamps that need not be sorted."""
    order = np.argsort(ts_ns, kind="stable")
    out = np.empty(len(ts_ns), dtype=bool)
    out[order] = _invalid_mask(np.asarray(ts_ns)[order], periods)
    return out


def _invalid_mask(ts_ns: np.ndarray, periods: pd.DataFrame) -> np.ndarray:
    """Readings inside any period ``[start, end]`` (both inclusive)."""
    mark = np.zeros(len(ts_ns) + 1, dtype=np.int64)
    if len(periods):
        lo = np.searchsorted(ts_ns, periods["start_ns"].to_numpy(), side="left")
        hi = np.searchsorted(ts_ns, periods["end_ns"].to_numpy(), side="right")
        np.add.at(mark, lo, 1)
        np.add.at(mark, hi, -1)
    return np.cumsum(mark[:-1]) > 0


def _interval_reasons(
    starts_ns: np.ndarray, resolution_s: float, periods: pd.DataFrame
) -> tuple[np.ndarray, np.ndarray]:
    """Reason of each interval (highest-priority flag overlapping it, else "gap") and exclusion."""
    n = len(starts_ns)
    rank = np.full(n, len(INVALIDATING_CHECKS), dtype=np.int64)
    excluded = np.zeros(n, dtype=bool)
    res_ns = int(resolution_s * _NS)
    if n and len(periods):
        first = int(starts_ns[0])
        for check, grp in periods.groupby("check"):
            r = INVALIDATING_CHECKS.index(str(check))
            lo = np.clip((grp["start_ns"].to_numpy() - first) // res_ns, 0, n)
            hi = np.clip((grp["end_ns"].to_numpy() - first) // res_ns + 1, 0, n)
            mark = np.zeros(n + 1, dtype=np.int64)
            np.add.at(mark, lo, 1)
            np.add.at(mark, hi, -1)
            inside = np.cumsum(mark[:-1]) > 0
            rank[inside] = np.minimum(rank[inside], r)
            if check in EXCLUDING_CHECKS:
                excluded |= inside
    names = np.array([*INVALIDATING_CHECKS, GAP], dtype=object)
    return names[rank].astype(str), excluded


def _grid(first_ns: int, last_end_ns: int, resolution_s: float) -> np.ndarray:
    res_ns = int(resolution_s * _NS)
    start = (first_ns // res_ns) * res_ns
    stop = -(-last_end_ns // res_ns) * res_ns
    return np.arange(start, max(stop, start + res_ns), res_ns, dtype=np.int64)


def _counter_max_w(system: dict[str, Any]) -> float:
    try:
        ac = float(system.get("ac_power_w"))
    except (TypeError, ValueError):
        ac = float("nan")
    return COUNTER_RATING_FACTOR * ac if np.isfinite(ac) and ac > 0 else COUNTER_MAX_W


def _arrays(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    ts = pd.DatetimeIndex(df["ts"])
    if ts.tz is None:
        raise StoreError("readings time stamps must be tz-aware UTC, got naive ones")
    ts_ns = ts.tz_convert("UTC").as_unit("ns").asi8
    p = df["p_w"].to_numpy(dtype=float, na_value=np.nan)
    e = (
        df["e_wh"].to_numpy(dtype=float, na_value=np.nan)
        if "e_wh" in df
        else np.full(len(df), np.nan)
    )
    iv = (
        df["interval_s"].to_numpy(dtype=float, na_value=np.nan)
        if "interval_s" in df
        else np.full(len(df), np.nan)
    )
    return ts_ns, p, e, iv


def resample_system(
    readings: pd.DataFrame,
    *,
    system_id: str,
    resolution_s: float,
    flags: pd.DataFrame | None = None,
    counter_max_w: float = COUNTER_MAX_W,
) -> SystemIntervals:
    """Resample one system's readings (all in memory) to intervals; see :mod:`._resample`.

    Parameters
    ----------
    readings : DataFrame
        ``ts`` (tz-aware UTC), ``p_w`` [W], optional ``e_wh`` [Wh] and ``interval_s`` [s] of
        one system, sorted by ``ts`` and unique.
    system_id : str
    resolution_s : float
        Interval length [s].
    flags : DataFrame, optional
        The ``flags`` table (any systems); flagged readings of :data:`INVALIDATING_CHECKS` are
        gaps.
    counter_max_w : float
        Largest plausible counter increment as mean power [W].
    """
    ts_ns, p, e, iv = _arrays(readings)
    if len(ts_ns) == 0:
        raise ConfigError(f"system {system_id}: no readings")
    if np.any(np.diff(ts_ns) <= 0):
        raise StoreError(f"system {system_id}: readings must be sorted by ts and unique")
    periods = _flag_periods(flags, system_id)
    invalid = _invalid_mask(ts_ns, periods)
    last_iv = iv[-1] if np.isfinite(iv[-1]) else 0.0
    starts = _grid(int(ts_ns[0]), int(ts_ns[-1] + last_iv * _NS), resolution_s)
    bounds = np.append(starts, starts[-1] + int(resolution_s * _NS))
    span = max_span_s(ts_ns, resolution_s, iv)
    e_wh, covered = resample_spans(
        ts_ns,
        p,
        bounds_ns=bounds,
        e_wh=e,
        interval_s=iv,
        valid=~invalid,
        span_max_s=span,
        counter_max_w=counter_max_w,
    )
    reason, excluded = _interval_reasons(starts, resolution_s, periods)
    counter_e = counter_cov = gaps = None
    if np.isfinite(e).any():
        counter_e, counter_cov = counter_energy(ts_ns, e, bounds, at_most_s=span)
        g0, g1, gde = counter_pairs(ts_ns, e, longer_than_s=span)
        ge, gc = _spread_gaps(bounds, g0, g1, gde)
        counter_e, counter_cov = counter_e + ge, counter_cov + gc
        gaps = _trusted_gaps(g0, g1, gde, _untrusted_periods(flags, system_id), counter_max_w)
    return SystemIntervals(
        system_id, starts, e_wh, covered, reason, excluded, int(invalid.sum()),
        counter_e, counter_cov, gaps, len(ts_ns),
    )  # fmt: skip


def _spread_gaps(
    bounds_ns: np.ndarray, t0: np.ndarray, t1: np.ndarray, de: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The counter's energy and covered time per interval of its spans across gaps."""
    keep = de >= 0.0
    origin = int(bounds_ns[0])
    return spread_spans(
        (bounds_ns - origin) / _NS, (t0[keep] - origin) / _NS, (t1[keep] - origin) / _NS, de[keep]
    )


@dataclass
class _Prepared:
    intervals: SystemIntervals
    potential_w: np.ndarray | None
    ac_power_w: float
    site: str | None
    notes: list[str]
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    potential_unclipped_w: np.ndarray | None = None


def _distance_km(a: _Prepared, b: _Prepared) -> float:
    """Great-circle distance between two systems [km] (inf without coordinates)."""
    if None in (a.latitude_deg, a.longitude_deg, b.latitude_deg, b.longitude_deg):
        return float("inf")
    lat1, lon1, lat2, lon2 = np.radians(
        [a.latitude_deg, a.longitude_deg, b.latitude_deg, b.longitude_deg]
    )
    h = (
        np.sin((lat2 - lat1) / 2) ** 2
        + np.cos(lat1) * np.cos(lat2) * np.sin((lon2 - lon1) / 2) ** 2
    )
    return float(2 * 6371.0 * np.arcsin(np.sqrt(h)))


def _on_intervals(other: _Prepared, starts_ns: np.ndarray, res_s: float) -> Sibling:
    """Another system's measured power and potential on this system's intervals."""
    oiv = other.intervals
    full = oiv.covered_s >= res_s - 1e-6
    p_other = pd.Series(np.where(full, oiv.e_wh / (res_s / 3600.0), np.nan), index=oiv.starts_ns)
    unclipped = (
        other.potential_unclipped_w
        if other.potential_unclipped_w is not None
        else other.potential_w
    )
    pot_other = pd.Series(unclipped, index=oiv.starts_ns)
    return Sibling(
        oiv.system_id,
        p_other.reindex(starts_ns).to_numpy(),
        pot_other.reindex(starts_ns).fillna(0.0).to_numpy(),
        other.ac_power_w,
    )


def _system_rows(systems: pd.DataFrame) -> dict[str, dict[str, Any]]:
    if systems is None or systems.empty:
        return {}
    return {str(r["system_id"]): r for r in systems.to_dict("records")}


def fill_systems(
    intervals: Sequence[SystemIntervals],
    systems: pd.DataFrame,
    *,
    resolution_s: float,
    fill: FillMethod = "pvlib",
    notes: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> pd.DataFrame:
    """Fill the resampled intervals of several systems; a long DataFrame of profiles.

    Parameters
    ----------
    intervals : sequence of SystemIntervals
    systems : DataFrame
        The ``systems`` table (coordinates, orientation, ratings, ``site``).
    resolution_s : float
    fill : {"pvlib", "none"}
    notes : list, optional
        Receives one line per default or fallback used.

    Returns
    -------
    DataFrame
        ``system_id``, ``ts``, ``p_w``, ``e_wh``, ``source``, ``coverage``, ``fill_reason``.
    """
    notes = notes if notes is not None else []
    rows = _system_rows(systems)
    prepared: dict[str, _Prepared] = {}
    cache: dict[tuple, np.ndarray] = {}
    for iv in intervals:
        row = rows.get(iv.system_id, {})
        ps = PotentialSystem.from_row(row) if fill == "pvlib" else None
        sys_notes: list[str] = []
        pot = pot_u = None
        if fill == "pvlib":
            if ps is None:
                sys_notes.append("no coordinates: no clear-sky potential, only short gaps filled")
            else:
                sys_notes.extend(ps.notes)
                key = (
                    ps.latitude_deg, ps.longitude_deg, ps.tilt_deg, ps.azimuth_deg,
                    ps.pdc0_w, ps.ac_power_w, int(iv.starts_ns[0]), len(iv.starts_ns),
                )  # fmt: skip
                if key not in cache:
                    cache[key] = potentials_ac_w(
                        ps, pd.DatetimeIndex(iv.starts_ns, tz="UTC"), resolution_s
                    )
                pot, pot_u = cache[key]
        ac = ps.ac_power_w if ps is not None else _counter_max_w(row) / COUNTER_RATING_FACTOR
        site = row.get("site")
        site = None if site is None or (isinstance(site, float) and np.isnan(site)) else str(site)
        prepared[iv.system_id] = _Prepared(
            iv,
            pot,
            float(ac),
            site,
            sys_notes,
            ps.latitude_deg if ps is not None else None,
            ps.longitude_deg if ps is not None else None,
            pot_u,
        )
        for note in sys_notes:
            notes.append(f"{iv.system_id}: {note}")
            log.warning("profiles %s: %s", iv.system_id, note)

    frames = []
    res_s = resolution_s
    for sid in sorted(prepared):
        prep = prepared[sid]
        iv = prep.intervals
        if progress is not None:
            progress(sid)
        siblings, neighbours = [], []
        if fill == "pvlib" and prep.potential_w is not None:
            for other_id in sorted(prepared):
                other = prepared[other_id]
                if other_id == sid or other.potential_w is None:
                    continue
                if prep.site is not None and other.site == prep.site:
                    siblings.append(_on_intervals(other, iv.starts_ns, res_s))
                elif _distance_km(prep, other) <= NEIGHBOUR_MAX_KM:
                    neighbours.append(_on_intervals(other, iv.starts_ns, res_s))
        starts = pd.DatetimeIndex(iv.starts_ns, tz="UTC")
        result = fill_gaps(
            iv.e_wh,
            iv.covered_s,
            prep.potential_w,
            resolution_s=res_s,
            starts=starts,
            ac_power_w=prep.ac_power_w,
            excluded=iv.excluded,
            siblings=siblings,
            neighbours=neighbours,
            fill=fill == "pvlib",
            potential_unclipped_w=prep.potential_unclipped_w,
        )
        if fill == "pvlib" and iv.counter_gaps is not None:
            constrain_to_counter(
                result,
                iv.e_wh,
                iv.covered_s,
                prep.potential_w,
                starts_ns=iv.starts_ns,
                resolution_s=res_s,
                gaps=iv.counter_gaps,
                excluded=iv.excluded,
            )
        reason = np.where(result.source == MEASURED, None, iv.reason).astype(object)
        if result.counter is not None:
            reason[result.counter & (reason == GAP)] = COUNTER_FILL_REASON
        frames.append(
            pd.DataFrame(
                {
                    "system_id": sid,
                    "ts": starts,
                    "p_w": result.p_w,
                    "e_wh": result.e_wh,
                    "source": result.source,
                    "coverage": np.where(
                        result.source == MEASURED, 1.0, np.clip(iv.covered_s / res_s, 0.0, 1.0)
                    ),
                    "fill_reason": reason,
                }
            )
        )
    if not frames:
        return _empty_profiles()
    return pd.concat(frames, ignore_index=True)


def _empty_profiles() -> pd.DataFrame:
    cols = [f.name for f in _schema.PROFILES if f.name != "profile_id"]
    return pd.DataFrame({c: pd.Series(dtype=object) for c in cols})


def profiles_from_frames(
    readings: pd.DataFrame,
    systems: pd.DataFrame,
    *,
    flags: pd.DataFrame | None = None,
    resolution: str | float = "15min",
    fill: FillMethod = "pvlib",
    notes: list[str] | None = None,
) -> pd.DataFrame:
    """Profiles of readings held in memory (the store-free core of :func:`build_profiles`).

    Parameters
    ----------
    readings : DataFrame
        ``system_id``, ``ts`` (tz-aware UTC), ``p_w`` [W], optional ``e_wh``, ``interval_s``.
    systems : DataFrame
        The ``systems`` table.
    flags : DataFrame, optional
        The ``flags`` table.
    resolution : str or float
        ``"15min"`` or seconds.
    fill : {"pvlib", "none"}

    Returns
    -------
    DataFrame
        Long profiles (columns of ``mpvbench._schema.PROFILES`` without ``profile_id``).
    """
    res_s = parse_resolution(resolution)
    rows = _system_rows(systems)
    intervals = []
    for sid, grp in readings.groupby("system_id", sort=True):
        grp = grp.sort_values("ts", kind="stable")
        intervals.append(
            resample_system(
                grp,
                system_id=str(sid),
                resolution_s=res_s,
                flags=flags,
                counter_max_w=_counter_max_w(rows.get(str(sid), {})),
            )
        )
    return fill_systems(intervals, systems, resolution_s=res_s, fill=fill, notes=notes)


# -- the store --------------------------------------------------------------------------------


@dataclass
class ProfileBuild:
    """What :func:`build_profiles` did.

    Attributes
    ----------
    profile_id : str
        Identifier of the build (a hash of the store's inputs and the options).
    resolution_s : float
    fill : str
    summary : DataFrame
        One row per system: intervals per source, flagged readings, energy [kWh], the shares
        measured, filled and missing, and the counter's energy beside the profile's
        (:func:`mpvbench.profiles._summary.summarise`).
    notes : list of str
        Defaults and fallbacks used (also logged).
    flags_used : int
        Flag periods that invalidated readings.
    written : bool
        False when the store already held this build (nothing to do).
    """

    profile_id: str
    resolution_s: float
    fill: str
    summary: pd.DataFrame
    notes: list[str] = field(default_factory=list)
    flags_used: int = 0
    written: bool = False

    def __str__(self) -> str:
        lines = []
        if not self.summary.empty:
            cols = [c for c in TABLE_COLUMNS if c in self.summary]
            lines.append(self.summary[cols].to_string(index=False))
        lines.extend(f"note: {n}" for n in self.notes)
        if not self.summary.empty and "readings" in self.summary:
            lines.append("per system:")
            lines.extend(system_lines(self.summary))
        state = "written" if self.written else "unchanged (the store already holds this build)"
        lines.append(
            f"profiles {self.profile_id}: {len(self.summary)} systems, "
            f"{self.resolution_s / 60:g}-min, fill {self.fill}, {state}"
        )
        return "\n".join(lines)


def _store_flags(store, notes: list[str]) -> pd.DataFrame | None:
    try:
        flags = store.sql('SELECT system_id, "start", "end", "check" FROM flags')
    except StoreError:
        flags = None
    if flags is None or flags.empty:
        notes.append(
            "the flags table is empty (run `mpvbench validate` first): profiles are built from "
            "the readings alone, so outages logged as zeros count as measured"
        )
        return None
    return flags


def _files_digest(store, table: str) -> list[str]:
    try:
        return sorted(p.relative_to(store.path.resolve()).as_posix() for p in store.files(table))
    except (KeyError, StoreError, ValueError):
        return []


def _profile_id(store, resolution_s: float, fill: str, system_ids) -> str:
    code = hashlib.sha256()
    for module in sorted(Path(__file__).parent.glob("_*.py")):
        code.update(module.read_bytes())  # a change of the method is a new build
    payload = {
        "version": __version__,
        "code": code.hexdigest(),
        "resolution_s": resolution_s,
        "fill": fill,
        "system_ids": sorted(system_ids) if system_ids is not None else None,
        "readings": _files_digest(store, "readings"),
        "systems": _files_digest(store, "systems"),
        "flags": _files_digest(store, "flags"),
    }
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()
    return f"profiles-{digest[:16]}"


def _resample_from_store(
    store,
    system_id: str,
    *,
    resolution_s: float,
    flags: pd.DataFrame | None,
    counter_max_w: float,
    chunk_days: int,
    extent: pd.Series,
) -> SystemIntervals:
    """:func:`resample_system` reading one chunk of ``chunk_days`` at a time.

    ``extent``: the system's first and last ``ts``, largest and last ``interval_s``.
    """
    first_ns = pd.Timestamp(extent["first"]).as_unit("ns").value
    last_ns = pd.Timestamp(extent["last"]).as_unit("ns").value
    iv_last = float(extent["iv_last"]) if pd.notna(extent["iv_last"]) else 0.0
    iv_max = float(extent["iv_max"]) if pd.notna(extent["iv_max"]) else 0.0
    head = store.readings(
        system_ids=[system_id],
        start=pd.Timestamp(first_ns, tz="UTC"),
        end=pd.Timestamp(first_ns + SPACING_DAYS * 86400 * _NS, tz="UTC"),
        columns=["ts", "interval_s"],
    )
    head = head.sort_values("ts", kind="stable")
    span = max_span_s(
        pd.DatetimeIndex(head["ts"]).as_unit("ns").asi8,
        resolution_s,
        head["interval_s"].to_numpy(dtype=float, na_value=np.nan),
    )
    del head
    starts = _grid(first_ns, last_ns + int(iv_last * _NS), resolution_s)
    periods = _flag_periods(flags, system_id)
    reason, excluded = _interval_reasons(starts, resolution_s, periods)
    res_ns = int(resolution_s * _NS)
    per_chunk = max(1, int(chunk_days * 86400 // resolution_s))
    pad_ns = int((max(span, iv_max) + 1.0) * _NS)  # spans reaching into the chunk
    e_parts, c_parts, ce_parts, cc_parts = [], [], [], []
    flagged = 0
    n_readings = 0
    has_counter = bool(extent.get("n_counter", 0))
    for k in range(0, len(starts), per_chunk):
        c_starts = starts[k : k + per_chunk]
        bounds = np.append(c_starts, c_starts[-1] + res_ns)
        lo = pd.Timestamp(int(bounds[0]) - pad_ns, tz="UTC")
        hi = pd.Timestamp(int(bounds[-1]) + pad_ns, tz="UTC")
        df = store.readings(system_ids=[system_id], start=lo, end=hi, columns=_READ_COLUMNS)
        ts_ns, p, e, iv = _arrays(df)
        if len(ts_ns) > 1 and np.any(np.diff(ts_ns) < 0):
            order = np.argsort(ts_ns, kind="stable")
            ts_ns, p, e, iv = ts_ns[order], p[order], e[order], iv[order]
        invalid = _invalid_mask(ts_ns, periods)
        inside = (ts_ns >= bounds[0]) & (ts_ns < bounds[-1])
        flagged += int((invalid & inside).sum())
        e_c, c_c = resample_spans(
            ts_ns,
            p,
            bounds_ns=bounds,
            e_wh=e,
            interval_s=iv,
            valid=~invalid,
            span_max_s=span,
            counter_max_w=counter_max_w,
        )
        e_parts.append(e_c)
        c_parts.append(c_c)
        n_readings += int(inside.sum())
        if has_counter:
            ce, cc = counter_energy(ts_ns, e, bounds, at_most_s=span)
            ce_parts.append(ce)
            cc_parts.append(cc)
        del df, ts_ns, p, e, iv
    counter_e = counter_cov = gaps = None
    if has_counter:
        g0, g1, gde = _counter_gaps_from_store(store, system_id, span)
        bounds = np.append(starts, starts[-1] + res_ns)
        ge, gc = _spread_gaps(bounds, g0, g1, gde)
        counter_e = np.concatenate(ce_parts) + ge
        counter_cov = np.concatenate(cc_parts) + gc
        gaps = _trusted_gaps(g0, g1, gde, _untrusted_periods(flags, system_id), counter_max_w)
    return SystemIntervals(
        system_id, starts, np.concatenate(e_parts), np.concatenate(c_parts), reason, excluded,
        flagged, counter_e, counter_cov, gaps, n_readings,
    )  # fmt: skip


def _counter_gaps_from_store(
    store, system_id: str, span_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`mpvbench.profiles._resample.counter_pairs` across gaps (longer than ``span_s``),
    found by the store's SQL engine over all of one system's readings at once."""
    df = store.sql(
        """
        SELECT epoch_us(t0) AS t0, epoch_us(t1) AS t1, e1 - e0 AS de FROM (
            SELECT lag(ts) OVER w AS t0, ts AS t1, lag(e_wh) OVER w AS e0, e_wh AS e1
            FROM readings WHERE system_id = ? WINDOW w AS (ORDER BY ts)
        )
        WHERE e0 IS NOT NULL AND e1 IS NOT NULL AND epoch_us(t1) - epoch_us(t0) > ?
        ORDER BY t0
        """,
        [system_id, int(span_s * 1e6)],
    )
    return (
        df["t0"].to_numpy(dtype=np.int64) * 1000,
        df["t1"].to_numpy(dtype=np.int64) * 1000,
        df["de"].to_numpy(dtype=float),
    )


def build_profiles(
    store,
    *,
    resolution: str | float = "15min",
    fill: FillMethod = "pvlib",
    system_ids: Sequence[str] | None = None,
    chunk_days: int = CHUNK_DAYS,
    lock_timeout: float = 600.0,
    progress: bool = False,
    ignore_validation: bool = False,
) -> ProfileBuild:
    """Build the profiles of a store and write them to its ``profiles`` table.

    Readings are read one system and ``chunk_days`` at a time; flagged readings (the ``flags``
    table, :data:`INVALIDATING_CHECKS`) are gaps. The table is replaced in one transaction of
    the store; a build whose result is the table already stored, row for row, writes nothing
    (idempotent; a stored table that was damaged or altered is rebuilt).

    A store whose last validation failed its schema, or whose readings changed after they were
    last validated, is refused (its flags would not describe its readings): run
    ``mpvbench validate`` first. A store never validated is built from the readings alone, as
    the notes say.

    Parameters
    ----------
    store : Store
        ``mpvbench.open_store(...)``.
    resolution : str or float
        Interval length, ``"15min"`` or seconds.
    fill : {"pvlib", "none"}
        ``"none"``: resample only; intervals not fully measured are ``missing``.
    system_ids : sequence of str, optional
        Only these systems (the others' profiles are dropped from the table).
    chunk_days : int
        Days of readings per chunk.
    lock_timeout : float
        Seconds to wait for the store's write lock.
    progress : bool
        Show a progress bar over systems.
    ignore_validation : bool
        Build even when the last validation failed or is older than the readings (announced
        in the notes).

    Raises
    ------
    ConfigError
        Bad options, or a store without readings.
    StoreError
        A damaged input file, or the validation state above.
    """
    if fill not in ("pvlib", "none"):
        raise ConfigError(f"fill: must be 'pvlib' or 'none', got {fill!r}")
    if isinstance(chunk_days, bool) or not isinstance(chunk_days, int) or chunk_days < 1:
        raise ConfigError(f"chunk_days: must be an integer >= 1, got {chunk_days!r}")
    res_s = parse_resolution(resolution)
    store.require_intact(INPUT_TABLES, command="profiles")  # size and footer of each file
    systems = store.systems()
    present = store.sql("SELECT DISTINCT system_id FROM readings ORDER BY 1")["system_id"]
    present = [str(s) for s in present]
    if system_ids is not None:
        system_ids = [system_ids] if isinstance(system_ids, str) else list(system_ids)
        unknown = sorted(set(system_ids) - set(present))
        if unknown:
            raise ConfigError(f"no readings for system(s): {', '.join(unknown)}")
        present = [s for s in present if s in system_ids]
    if not present:
        raise ConfigError(f"the store {store.path} has no readings: run `mpvbench ingest` first")
    notes: list[str] = []
    problem = validation_problem(store, present)
    if problem is not None:
        if not ignore_validation:
            raise StoreError(
                f"{store.path}: {problem}; run `mpvbench validate --store {store.path}` first "
                "(or build anyway with --ignore-validation)"
            )
        notes.append(f"{problem}: built anyway (--ignore-validation)")
        log.warning("%s: %s: profiles built anyway", store.path, problem)
    flags = _store_flags(store, notes)
    profile_id = _profile_id(store, res_s, fill, system_ids)
    rows = _system_rows(systems)
    from tqdm.auto import tqdm

    extents = store.sql(
        "SELECT system_id, min(ts) AS first, max(ts) AS last, max(interval_s) AS iv_max, "
        "max_by(interval_s, ts) AS iv_last, count(e_wh) AS n_counter FROM readings "
        "GROUP BY system_id"
    ).set_index("system_id")
    intervals = []
    with tqdm(total=2 * len(present), desc="profiles", unit="step", disable=not progress) as bar:
        for sid in present:
            bar.set_postfix_str(f"resample {sid}")
            intervals.append(
                _resample_from_store(
                    store,
                    sid,
                    resolution_s=res_s,
                    flags=flags,
                    counter_max_w=_counter_max_w(rows.get(sid, {})),
                    chunk_days=chunk_days,
                    extent=extents.loc[sid],
                )
            )
            bar.update(1)

        def _tick(sid: str) -> None:
            bar.set_postfix_str(f"fill {sid}")
            bar.update(1)

        profiles = fill_systems(
            intervals, systems, resolution_s=res_s, fill=fill, notes=notes, progress=_tick
        )
    n_flags = 0 if flags is None else int(flags["check"].isin(INVALIDATING_CHECKS).sum())
    summary = summarise(profiles, intervals, res_s)
    for row in summary.to_dict("records"):
        for w in warnings_of(row):
            log.warning("profiles %s: %s", row["system_id"], w)
    build = ProfileBuild(profile_id, res_s, fill, summary, notes, n_flags)
    profiles["profile_id"] = profile_id
    table = pa.Table.from_pandas(profiles, schema=_schema.PROFILES, preserve_index=False)
    if _stored_profiles_equal(store, table):
        return build
    with store.transaction(lock_timeout=lock_timeout) as tx:
        tx.replace("profiles", table)
        tx.commit()
    build.written = True
    return build


#: Tables a profile build reads (checked for size and footer when it starts).
INPUT_TABLES = ("readings", "systems", "flags", "ingests", "validations")


def _stored_profiles_equal(store, table: pa.Table) -> bool:
    """Whether the store's profiles table holds exactly ``table`` (same schema, same rows).

    Decided from the content, not from the build's id: a stored file that was damaged,
    rewritten or altered (a column rewritten as strings) does not pass as unchanged.
    """
    files = store.files("profiles")
    if not files or any(p.kind != "unrecorded" for p in store.verify(["profiles"], full=True)):
        return False
    try:
        parts = []
        for path in files:
            part = pq.read_table(path)
            if part.schema.remove_metadata() != _schema.PROFILES:
                return False
            parts.append(part.replace_schema_metadata(None))
        stored = pa.concat_tables(parts) if len(parts) > 1 else parts[0]
    except (pa.ArrowException, OSError, ValueError):
        return False
    return stored.num_rows == table.num_rows and stored.equals(table.replace_schema_metadata(None))


def validation_problem(store, system_ids: Sequence[str]) -> str | None:
    """Why the store's flags may not describe its readings, or None.

    The last validation (the newest ``validation_id`` of the ``validations`` table) must have
    passed the schema of every table but ``profiles`` (which a build replaces), and each of
    ``system_ids`` must have been validated after the last ingest that added readings of it.
    None as well for a store never validated (the build then says that it has no flags).
    """
    try:
        runs = store.sql(
            "SELECT validation_id, max(started_at) AS started_at FROM validations "
            "GROUP BY 1 ORDER BY 2 DESC LIMIT 1"
        )
    except StoreError:
        return None
    if runs.empty:
        return None
    last = str(runs["validation_id"].iloc[0])
    failed = store.sql(
        'SELECT "check", detail FROM validations WHERE validation_id = ? '
        "AND \"check\" LIKE 'schema:%' AND \"check\" <> 'schema:profiles' AND n_flagged > 0 "
        "ORDER BY 1",
        [last],
    )
    if len(failed):
        tables = ", ".join(c.removeprefix("schema:") for c in failed["check"])
        detail = str(failed["detail"].iloc[0] or "")[:300]
        return f"the last validation ({last}) failed the schema of {tables} ({detail})"
    stale = store.sql(
        """
        WITH r AS (SELECT DISTINCT system_id, ingest_id FROM readings),
             i AS (SELECT r.system_id, max(g.started_at) AS ingested
                   FROM r JOIN ingests g USING (ingest_id) GROUP BY 1),
             v AS (SELECT system_id, max(started_at) AS validated FROM validations
                   WHERE system_id IS NOT NULL GROUP BY 1)
        SELECT i.system_id, i.ingested, v.validated FROM i LEFT JOIN v USING (system_id)
        WHERE v.validated IS NULL OR v.validated < i.ingested
        ORDER BY 1
        """
    )
    stale = stale[stale["system_id"].isin(list(system_ids))]
    never = stale[stale["validated"].isna()]
    if len(never):
        ids = ", ".join(str(s) for s in never["system_id"][:5])
        more = f" and {len(never) - 5} more" if len(never) > 5 else ""
        return f"the readings of {ids}{more} were never validated (the store's other systems were)"
    if len(stale):
        ids = ", ".join(str(s) for s in stale["system_id"][:5])
        more = f" and {len(stale) - 5} more" if len(stale) > 5 else ""
        return (
            f"the readings of {ids}{more} changed after the last validation (ingested "
            f"{pd.Timestamp(stale['ingested'].max()):%Y-%m-%d %H:%M:%S} UTC)"
        )
    return None
