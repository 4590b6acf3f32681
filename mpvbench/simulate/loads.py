"""Load profiles where SimBench has none: BDEW standard load profiles, a user's table.

A study names its load profiles in ``[base.loads]`` (:class:`mpvbench.simulate.config.LoadsConfig`,
documented field by field in docs/own-feeder.md). Every profile is a power per 15-minute step on
the study's UTC steps, in pandapower's load convention (consumption positive) [MW].

BDEW standard load profiles (``source = "bdew"``)
    The VDEW/BDEW representative profiles H0 (households), G0-G6 (commerce), L0-L2 (agriculture)
    from ``demandlib`` (``demandlib.bdew.ElecSlp``), on the calendar of each step's local year:
    the profile's season (winter 1 Nov-20 Mar, summer 15 May-14 Sep, transition otherwise) and
    day type (workday, Saturday, Sunday; public holidays of the chosen German state, from the
    ``holidays`` package, count as Sundays — demandlib's rule; BDEW's extra rule that 24 and 31
    December count as Saturdays is not applied by demandlib and so not here). H0 carries BDEW's
    dynamisation (the daily factor ``F(t) = -3.92e-10 t^4 + 3.2e-7 t^3 - 7.02e-5 t^2 + 2.1e-3 t +
    1.24``, as demandlib applies it: ``h0_dyn``) unless ``dynamisation = false``.

    Local time: BDEW profiles are given in German wall-clock time. A UTC step takes the value at
    its Europe/Berlin wall-clock time, so the hour 02:00-03:00 of the spring DST change is skipped
    and that of the autumn change is used twice, as BDEW's step-by-step guide prescribes. Each
    profile is then normalised over the UTC steps of its local calendar year, so that a load's
    energy over that year is exactly its annual energy.

    Annual energy [kWh/a] of each load, by the first rule that is set (at most one may be):
    ``energy_file`` (a CSV with columns ``load`` — name or index — and ``annual_kwh``),
    ``energy_column`` (a column of ``net.load``), ``annual_kwh`` (one value for every load);
    else from the load's ``p_mw``: ``annual_kwh = p_mw * 1000 * full_load_hours``, where
    ``full_load_hours`` defaults to the profile's own utilisation time (1 kWh over the profile's
    peak power per kWh/a in the year of the first step), i.e. the profile then peaks at ``p_mw``:
    the grid's ``p_mw`` is read as the load's peak demand.

A user's table (``source = "table"``)
    Per-load profiles in a CSV or Parquet file, wide or long:

    * wide: a ``ts`` column and one column per load, headed ``<load> [W]``, ``[kW]`` or ``[MW]``
      (active power) and optionally ``<load> [var]``, ``[kvar]`` or ``[Mvar]`` (reactive power);
    * long: columns ``ts``, ``load`` and one of ``p_w``, ``p_kw``, ``p_mw``, optionally one of
      ``q_var``, ``q_kvar``, ``q_mvar``.

    ``<load>`` is a load's ``name`` in ``net.load`` or its index. ``ts`` are interval-start stamps
    with their UTC offset (``2016-06-01T00:00:00+00:00``, ``...+02:00`` or ``...Z``; naive stamps
    are refused), 15-minute means. The table is validated with pandera (:data:`PROFILE_TABLE_SCHEMA`:
    finite powers, unique stamp per load, stamps on the 15-minute grid) and must hold every step
    of the study for every load it names; loads it does not name are an error unless
    ``others = "bdew"`` (they then take the BDEW profile).

Reactive power: where a table gives q, q is used as given. Otherwise ``q = p * tan(acos(cos_phi))``
(inductive: consumption of reactive power positive) with the study's ``cos_phi``; without one
(``cos_phi = "none"``, the default), each load keeps the q/p ratio of its own ``q_mvar`` and
``p_mw`` in the grid where both are non-zero, else :data:`DEFAULT_COS_PHI`.
"""

from __future__ import annotations

import functools
import logging
import math
import re
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError
from mpvbench.simulate.mpv_profiles import W_PER_MW

if TYPE_CHECKING:  # pragma: no cover
    from pandapower.auxiliary import pandapowerNet

    from mpvbench.simulate.config import LoadsConfig

log = logging.getLogger(__name__)

__all__ = [
    "BDEW_PROFILES",
    "DEFAULT_COS_PHI",
    "LOCAL_TZ",
    "PROFILE_TABLE_SCHEMA",
    "bdew_shares",
    "bdew_power_kw_per_kwh",
    "annual_energy_kwh",
    "load_profiles",
    "read_profile_table",
    "reactive_power_mvar",
]

#: the BDEW standard load profiles demandlib provides (names as BDEW writes them)
BDEW_PROFILES = ("H0", "G0", "G1", "G2", "G3", "G4", "G5", "G6", "L0", "L1", "L2")
#: power factor of a load whose reactive power nobody gives (inductive; the value commonly
#: assumed for LV household loads, e.g. SimBench's and CIGRE's LV loads have cos phi 0.95-0.97)
DEFAULT_COS_PHI = 0.95
#: wall-clock zone of the BDEW profiles and of the German holidays
LOCAL_TZ = "Europe/Berlin"
#: length of a step [h]
STEP_H = 0.25

_KW_PER_MW = 1000.0


# --- BDEW standard load profiles ------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _demandlib_year(year: int, state: str | None) -> pd.DataFrame:
    """demandlib's normalised profiles of a year (naive local wall-clock index, 15 min)."""
    import holidays as holidays_lib
    from demandlib import bdew

    days = holidays_lib.country_holidays("DE", subdiv=state, years=year)
    # demandlib 0.2 calls warnings.simplefilter("error") while it builds the profiles, which
    # would turn every later warning of the process into an exception: keep its filters local
    with warnings.catch_warnings():
        frame = bdew.ElecSlp(year, holidays=dict(days)).get_profiles()
    return frame.astype(float)


@functools.lru_cache(maxsize=16)
def bdew_shares(year: int, state: str | None, profile: str, dynamisation: bool) -> pd.Series:
    """Share of a BDEW profile's annual energy in each UTC step of a local calendar year [-].

    Parameters
    ----------
    year : int
        Local calendar year (Europe/Berlin).
    state : str or None
        German state code of the holidays (``"BW"``, ``"BY"``, ... as the ``holidays`` package
        names them); None: the nationwide holidays only.
    profile : str
        One of :data:`BDEW_PROFILES`.
    dynamisation : bool
        Apply BDEW's dynamisation (H0 only; demandlib's ``h0_dyn``).

    Returns
    -------
    Series
        Index: the UTC interval-start stamps of the local year (15 min); values sum to 1.
    """
    frame = _demandlib_year(int(year), state)
    column = profile.lower()
    if column == "h0" and dynamisation:
        column = "h0_dyn"
    stamps = pd.date_range(
        pd.Timestamp(f"{year}-01-01", tz=LOCAL_TZ),
        pd.Timestamp(f"{year + 1}-01-01", tz=LOCAL_TZ),
        freq="15min",
        inclusive="left",
    )
    wall = stamps.tz_localize(None)  # the autumn hour twice, the spring hour not at all
    values = frame[column].reindex(wall).to_numpy(dtype=float)
    if not np.isfinite(values).all():  # pragma: no cover - demandlib covers every wall time
        raise ConfigError(f"demandlib has no {profile} value for some steps of {year}")
    return pd.Series(values / values.sum(), index=stamps.tz_convert("UTC"), name=profile)


def bdew_power_kw_per_kwh(
    profile: str, timestamps: pd.DatetimeIndex, *, state: str | None, dynamisation: bool = True
) -> np.ndarray:
    """Power of a BDEW profile on UTC steps, per unit of annual energy [kW per kWh/a].

    Each step takes its local year's share (:func:`bdew_shares`) divided by the step length, so a
    load of ``E`` kWh/a draws ``E * value`` kW and exactly ``E`` kWh over its local year.
    """
    ts = pd.DatetimeIndex(timestamps).tz_convert("UTC")
    out = np.empty(len(ts))
    years = ts.tz_convert(LOCAL_TZ).year.to_numpy()
    for year in np.unique(years):
        shares = bdew_shares(int(year), state, profile, bool(dynamisation))
        mask = years == year
        picked = shares.reindex(ts[mask]).to_numpy(dtype=float)
        if not np.isfinite(picked).all():
            bad = ts[mask][~np.isfinite(picked)][0]
            raise ConfigError(f"BDEW profiles: {bad} is not on the 15-minute grid")
        out[mask] = picked / STEP_H
    return out


def _load_keys(net: pandapowerNet, table: str = "load") -> dict[str, int]:
    """Lookup of a table's elements by name (unique names only) and by index as text."""
    df = net[table]
    keys: dict[str, int] = {str(int(i)): int(i) for i in df.index}
    if "name" in df:
        names = df["name"].dropna().astype(str)
        unique = names[~names.duplicated(keep=False)]
        for i, name in unique.items():  # a name wins over an index written the same way
            keys[name] = int(i)
    return keys


def _match(net: pandapowerNet, table: str, key: Any, where: str) -> int:
    keys = _load_keys(net, table)
    text = str(key).strip()
    if text in keys:
        return keys[text]
    try:
        as_int = float(text)
    except ValueError:
        as_int = math.nan
    if math.isfinite(as_int) and as_int == int(as_int) and str(int(as_int)) in keys:
        return keys[str(int(as_int))]
    names = net[table]["name"].astype(str) if "name" in net[table] else pd.Series(dtype=str)
    if (names == text).sum() > 1:
        raise ConfigError(
            f"{where}: {table} name {text!r} is not unique in the grid; use the index"
        )
    raise ConfigError(f"{where}: the grid has no {table} named or numbered {text!r}")


def _profile_names(net: pandapowerNet, cfg: LoadsConfig) -> list[str]:
    """The BDEW profile of every load (``profile_column`` where set, else ``bdew_profile``)."""
    names = [cfg.bdew_profile.upper()] * len(net.load)
    if cfg.profile_column:
        if cfg.profile_column not in net.load:
            raise ConfigError(
                f"loads.profile_column: net.load has no column {cfg.profile_column!r}"
            )
        for k, (i, value) in enumerate(net.load[cfg.profile_column].items()):
            if value is None or (isinstance(value, float) and math.isnan(value)) or not str(value):
                continue
            name = str(value).strip().upper()
            if name not in BDEW_PROFILES:
                raise ConfigError(
                    f"loads.profile_column: load {i} has profile {value!r}; known: "
                    + ", ".join(BDEW_PROFILES)
                )
            names[k] = name
    return names


def annual_energy_kwh(
    net: pandapowerNet, cfg: LoadsConfig, profiles: list[str], first_step: pd.Timestamp
) -> np.ndarray:
    """Annual energy of every load [kWh/a] by the study's rule (module docstring).

    Raises
    ------
    ConfigError
        A missing column, an unreadable or incomplete energy file, or a negative energy.
    """
    n = len(net.load)
    if cfg.energy_file:
        path = Path(cfg.energy_file)
        where = f"loads.energy_file {path}"
        try:
            table = pd.read_csv(path)
        except FileNotFoundError:
            raise ConfigError(f"{where}: file not found") from None
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{where}: cannot read it as CSV ({exc})") from None
        missing = [c for c in ("load", "annual_kwh") if c not in table]
        if missing:
            raise ConfigError(f"{where}: no column {', '.join(missing)} (needs load, annual_kwh)")
        energy = np.full(n, np.nan)
        pos = {int(i): k for k, i in enumerate(net.load.index)}
        for row, (key, value) in enumerate(zip(table["load"], table["annual_kwh"]), start=2):
            idx = _match(net, "load", key, f"{where}, row {row}")
            value = pd.to_numeric(pd.Series([value]), errors="coerce").iloc[0]
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(
                    f"{where}, row {row}, field annual_kwh: must be a number >= 0, got {value!r}"
                )
            energy[pos[idx]] = float(value)
        absent = np.flatnonzero(~np.isfinite(energy) & _in_service(net))
        if absent.size:
            labels = ", ".join(str(net.load.index[k]) for k in absent[:8])
            raise ConfigError(f"{where}: no annual_kwh for load {labels}")
        return np.nan_to_num(energy)
    if cfg.energy_column:
        if cfg.energy_column not in net.load:
            raise ConfigError(f"loads.energy_column: net.load has no column {cfg.energy_column!r}")
        energy = pd.to_numeric(net.load[cfg.energy_column], errors="coerce").to_numpy(float)
        bad = ~(np.isfinite(energy) & (energy >= 0)) & _in_service(net)
        if bad.any():
            i = net.load.index[np.flatnonzero(bad)[0]]
            raise ConfigError(
                f"loads.energy_column: load {i} has {cfg.energy_column} = "
                f"{net.load.at[i, cfg.energy_column]}, not an energy >= 0 [kWh/a]"
            )
        return np.nan_to_num(energy)
    if cfg.annual_kwh is not None:
        return np.full(n, float(cfg.annual_kwh))
    p_kw = net.load.p_mw.to_numpy(dtype=float) * _KW_PER_MW
    negative = (p_kw < 0) & _in_service(net)
    if negative.any():
        i = net.load.index[np.flatnonzero(negative)[0]]
        raise ConfigError(
            f"load {i} has p_mw {net.load.at[i, 'p_mw']} < 0: the p_mw rule needs a demand; "
            "give its annual energy (loads.energy_file or loads.energy_column)"
        )
    if cfg.full_load_hours is not None:
        return p_kw * float(cfg.full_load_hours)
    year = int(pd.Timestamp(first_step).tz_convert(LOCAL_TZ).year)
    hours = {
        name: 1.0 / (bdew_shares(year, cfg.state, name, cfg.dynamisation).max() / STEP_H)
        for name in set(profiles)
    }
    return p_kw * np.array([hours[name] for name in profiles])


def _in_service(net: pandapowerNet) -> np.ndarray:
    if "in_service" not in net.load:
        return np.ones(len(net.load), bool)
    return net.load["in_service"].fillna(False).astype(bool).to_numpy()


def reactive_power_mvar(net: pandapowerNet, p_mw: np.ndarray, cos_phi: float | None) -> np.ndarray:
    """Reactive power of loads from their active power [Mvar] (rule in the module docstring)."""
    if cos_phi is not None:
        ratio = np.full(len(net.load), math.tan(math.acos(float(cos_phi))))
    else:
        p0 = net.load.p_mw.to_numpy(dtype=float)
        q0 = net.load.q_mvar.to_numpy(dtype=float) if "q_mvar" in net.load else np.zeros_like(p0)
        own = np.isfinite(p0) & np.isfinite(q0) & (p0 != 0) & (q0 != 0)
        ratio = np.where(own, q0 / np.where(own, p0, 1.0), math.tan(math.acos(DEFAULT_COS_PHI)))
    return np.asarray(p_mw, dtype=float) * ratio[None, :]


# --- a user's table -------------------------------------------------------------------------------

#: unit of a wide column header -> (quantity, divisor to MW or Mvar)
_UNITS = {
    "W": ("p", W_PER_MW),
    "kW": ("p", _KW_PER_MW),
    "MW": ("p", 1.0),
    "var": ("q", W_PER_MW),
    "kvar": ("q", _KW_PER_MW),
    "Mvar": ("q", 1.0),
}
_LONG_UNITS = {
    "p_w": ("p", W_PER_MW),
    "p_kw": ("p", _KW_PER_MW),
    "p_mw": ("p", 1.0),
    "q_var": ("q", W_PER_MW),
    "q_kvar": ("q", _KW_PER_MW),
    "q_mvar": ("q", 1.0),
}
_HEADER_RE = re.compile(r"^(?P<name>.*\S)\s*\[(?P<unit>W|kW|MW|var|kvar|Mvar)\]$")
_OFFSET_RE = re.compile(r"(?:Z|[+-]\d{2}:?\d{2})$")


def _schema():
    import pandera.pandas as pa

    finite = pa.Check(lambda s: np.isfinite(s), element_wise=False, error="finite")
    return pa.DataFrameSchema(
        {
            "ts": pa.Column(
                pd.DatetimeTZDtype(unit="ns", tz="UTC"),
                checks=pa.Check(
                    lambda s: (
                        (s.dt.minute % 15 == 0) & (s.dt.second == 0) & (s.dt.microsecond == 0)
                    ),
                    error="on the 15-minute grid",
                ),
                nullable=False,
                description="interval start, UTC",
            ),
            "element": pa.Column(str, nullable=False, description="load name or index"),
            "p_mw": pa.Column(
                float, checks=finite, nullable=False, description="active power [MW]"
            ),
            "q_mvar": pa.Column(
                float,
                checks=pa.Check(lambda s: np.isfinite(s) | s.isna(), error="finite"),
                nullable=True,
                description="reactive power [Mvar], NaN where not given",
            ),
            "row": pa.Column(int, description="line of the source file (header = 1)"),
            "column": pa.Column(str, description="column of the source file"),
        },
        unique=["ts", "element"],
        report_duplicates="all",
        coerce=False,
        name="profile table",
    )


#: pandera schema of a profile table once read into long form (``ts``, ``element``, ``p_mw``,
#: ``q_mvar`` and where each value came from: ``row``, ``column``)
PROFILE_TABLE_SCHEMA = None  # built on first use (pandera imports slowly)


def _read_frame(path: Path, where: str) -> pd.DataFrame:
    if not path.is_file():
        raise ConfigError(f"{where}: file not found")
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            return pd.read_parquet(path)
        return pd.read_csv(path, dtype={"ts": str}, keep_default_na=True)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: cannot read it ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # pyarrow raises its own kinds on a damaged file
        raise ConfigError(f"{where}: cannot read it ({type(exc).__name__}: {exc})") from None


def _parse_ts(values: pd.Series, where: str) -> pd.Series:
    if isinstance(values.dtype, pd.DatetimeTZDtype):
        return values.dt.tz_convert("UTC").astype("datetime64[ns, UTC]")
    if pd.api.types.is_datetime64_dtype(values):
        raise ConfigError(
            f"{where}, column ts: naive time stamps; give them with their UTC offset (tz-aware)"
        )
    text = values.astype(str).str.strip()
    naive = ~text.str.contains(_OFFSET_RE) | values.isna()
    if naive.any():
        row = int(np.flatnonzero(naive.to_numpy())[0]) + 2
        raise ConfigError(
            f"{where}, row {row}, field ts: {values.iloc[row - 2]!r} has no UTC offset; write "
            "stamps like 2016-06-01T00:00:00+00:00 (naive stamps are refused)"
        )
    try:
        return pd.to_datetime(text, utc=True, format="ISO8601").astype("datetime64[ns, UTC]")
    except (ValueError, TypeError):
        parsed = pd.to_datetime(text, utc=True, format="ISO8601", errors="coerce")
        row = int(np.flatnonzero(parsed.isna().to_numpy())[0]) + 2
        raise ConfigError(
            f"{where}, row {row}, field ts: {text.iloc[row - 2]!r} is not an ISO 8601 time stamp"
        ) from None


def _to_long(frame: pd.DataFrame, element: str, where: str) -> pd.DataFrame:
    if "ts" not in frame:
        raise ConfigError(f"{where}: no column ts (interval-start stamps with their UTC offset)")
    ts = _parse_ts(frame["ts"], where)
    rows = np.arange(len(frame)) + 2
    parts = []
    if element in frame:  # long form
        units = [c for c in frame.columns if c in _LONG_UNITS]
        p_cols = [c for c in units if _LONG_UNITS[c][0] == "p"]
        q_cols = [c for c in units if _LONG_UNITS[c][0] == "q"]
        if len(p_cols) != 1 or len(q_cols) > 1:
            raise ConfigError(
                f"{where}: a long table needs ts, {element} and one of p_w, p_kw, p_mw "
                f"(optionally one of q_var, q_kvar, q_mvar); found columns {list(frame.columns)}"
            )
        p = pd.to_numeric(frame[p_cols[0]], errors="coerce") / _LONG_UNITS[p_cols[0]][1]
        q = (
            pd.to_numeric(frame[q_cols[0]], errors="coerce") / _LONG_UNITS[q_cols[0]][1]
            if q_cols
            else pd.Series(np.nan, index=frame.index)
        )
        parts.append(
            pd.DataFrame(
                {
                    "ts": ts.to_numpy(),
                    "element": frame[element].astype(str).str.strip().to_numpy(),
                    "p_mw": p.to_numpy(float),
                    "q_mvar": q.to_numpy(float),
                    "row": rows,
                    "column": p_cols[0],
                }
            )
        )
        return pd.concat(parts, ignore_index=True)
    series: dict[str, dict[str, tuple[str, float]]] = {}
    for col in frame.columns:
        if col == "ts":
            continue
        m = _HEADER_RE.match(str(col))
        if not m:
            raise ConfigError(
                f"{where}: column {col!r} names no unit; head each column '<{element}> [W]' "
                "(or [kW], [MW]; reactive power [var], [kvar], [Mvar])"
            )
        quantity, factor = _UNITS[m["unit"]]
        entry = series.setdefault(m["name"], {})
        if quantity in entry:
            raise ConfigError(f"{where}: two {quantity} columns for {element} {m['name']!r}")
        entry[quantity] = (str(col), factor)
    if not series:
        raise ConfigError(f"{where}: no profile columns besides ts")
    for name, entry in series.items():
        if "p" not in entry:
            raise ConfigError(f"{where}: {element} {name!r} has reactive but no active power")
        p_col, p_factor = entry["p"]
        p = pd.to_numeric(frame[p_col], errors="coerce") / p_factor
        if "q" in entry:
            q = pd.to_numeric(frame[entry["q"][0]], errors="coerce") / entry["q"][1]
        else:
            q = pd.Series(np.nan, index=frame.index)
        parts.append(
            pd.DataFrame(
                {
                    "ts": ts.to_numpy(),
                    "element": name,
                    "p_mw": p.to_numpy(float),
                    "q_mvar": q.to_numpy(float),
                    "row": rows,
                    "column": p_col,
                }
            )
        )
    return pd.concat(parts, ignore_index=True)


#: what a failed pandera check of a profile table means, in words
_CHECK_WORDS = {
    "not_nullable": "is empty or not a number",
    "finite": "is not a finite number",
    "on the 15-minute grid": "is not on the 15-minute grid (interval starts at :00, :15, :30, :45)",
    "field_uniqueness": "appears twice",
    "multiple_fields_uniqueness": "appears twice for the same element",
}


def _validate(long: pd.DataFrame, where: str) -> None:
    import pandera.pandas as pa

    global PROFILE_TABLE_SCHEMA
    if PROFILE_TABLE_SCHEMA is None:
        PROFILE_TABLE_SCHEMA = _schema()
    try:
        PROFILE_TABLE_SCHEMA.validate(long, lazy=True)
    except pa.errors.SchemaErrors as exc:
        cases = exc.failure_cases
        messages = []
        for _, case in cases.head(40).iterrows():
            if len(messages) >= 8:
                break
            idx = case.get("index")
            column = case.get("column")
            if idx is not None and not pd.isna(idx) and int(idx) in long.index:
                src = long.loc[int(idx)]
                field = src["column"] if column in ("p_mw", "element") else column
                value = case["failure_case"]
                if isinstance(value, pd.Timestamp):
                    value = value.isoformat()
                text = f"row {src['row']}, field {field}: {value!r} " + _CHECK_WORDS.get(
                    str(case["check"]), f"fails {case['check']}"
                )
                if text not in messages:
                    messages.append(text)
            else:
                messages.append(f"{column}: {case['check']}")
        more = len(cases) - len(messages)
        raise ConfigError(
            f"{where}: " + "; ".join(messages) + (f" and {more} more" if more > 0 else "")
        ) from None


def read_profile_table(
    path: str | Path,
    net: pandapowerNet,
    timestamps: pd.DatetimeIndex,
    *,
    table: str = "load",
    field: str = "loads.table",
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A user's per-element profiles on the study's steps (format in the module docstring).

    Parameters
    ----------
    path : str or Path
        CSV or Parquet file.
    net : pandapowerNet
        The grid (elements are matched by ``name``, else by index).
    timestamps : DatetimeIndex
        The study's UTC steps; each must be in the table for every element it names.
    table : {"load", "sgen"}
        The element table the profiles belong to (also the long form's key column).
    field : str
        The study field that named the file (for messages).

    Returns
    -------
    tuple of DataFrame
        Active [MW] and reactive [Mvar] power, rows = steps, columns = element indices (only those
        the table names); reactive power is NaN where the table gives none.

    Raises
    ------
    ConfigError
        ``<field> <file>, row R, field F: ...`` for unreadable, naive, duplicate, non-finite or
        missing values and for names the grid does not have.
    """
    path = Path(path)
    where = f"{field} {path}"
    frame = _read_frame(path, where)
    long = _to_long(frame, table, where)
    _validate(long, where)
    index = {}
    for key in long["element"].unique():
        index[key] = _match(net, table, key, where)
    long["idx"] = long["element"].map(index)
    dup = long.duplicated(["ts", "idx"], keep=False)
    if dup.any():
        first = long[dup].iloc[0]
        raise ConfigError(
            f"{where}, row {first['row']}: {table} {first['idx']} appears twice at {first['ts']} "
            "(under its name and its index)"
        )
    steps = pd.DatetimeIndex(timestamps).tz_convert("UTC")
    p = long.pivot(index="ts", columns="idx", values="p_mw")
    q = long.pivot(index="ts", columns="idx", values="q_mvar")
    p = p.reindex(steps)
    missing = p.isna()
    if missing.to_numpy().any():
        col = missing.any()[missing.any()].index[0]
        n_missing = int(missing[col].sum())
        first = missing.index[missing[col].to_numpy()][0]
        raise ConfigError(
            f"{where}: {table} {col} has no value at {n_missing} of the study's {len(steps)} "
            f"steps (first {first.isoformat()})"
        )
    return p, q.reindex(steps)


# --- the loads of a study ---------------------------------------------------------------------------


def load_profiles(
    net: pandapowerNet, cfg: LoadsConfig, timestamps: pd.DatetimeIndex
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Active and reactive power of every load on the study's steps (module docstring).

    Parameters
    ----------
    net : pandapowerNet
        The grid.
    cfg : LoadsConfig
        The study's ``[base.loads]`` (``source`` "bdew" or "table").
    timestamps : DatetimeIndex
        The study's UTC interval-start stamps.

    Returns
    -------
    tuple
        ``load_p_mw`` and ``load_q_mvar`` (T, n_load) in ``net.load.index`` order [MW], [Mvar],
        and ``info``: ``load_source`` per load ("bdew:H0", "table"), ``annual_kwh`` per load
        where BDEW profiles are used.
    """
    ts = pd.DatetimeIndex(timestamps)
    n_t, n = len(ts), len(net.load)
    p = np.full((n_t, n), np.nan)
    q = np.full((n_t, n), np.nan)
    sources = [""] * n
    info: dict[str, Any] = {}
    if cfg.source == "table":
        if not cfg.table:
            raise ConfigError("loads.table: source 'table' needs a table file")
        tp, tq = read_profile_table(cfg.table, net, ts, table="load", field="loads.table")
        pos = net.load.index.get_indexer(tp.columns)
        p[:, pos] = tp.to_numpy(dtype=float)
        q[:, pos] = tq.to_numpy(dtype=float)
        for k in pos:
            sources[k] = "table"
        absent = [k for k in range(n) if not sources[k] and _in_service(net)[k]]
        if absent and cfg.others != "bdew":
            labels = ", ".join(str(net.load.index[k]) for k in absent[:8])
            raise ConfigError(
                f"loads.table {cfg.table}: no profile for load {labels}"
                + (f" and {len(absent) - 8} more" if len(absent) > 8 else "")
                + " (give every load, or set loads.others = 'bdew')"
            )
    bdew = [k for k in range(n) if not sources[k]]
    if bdew:
        names = _profile_names(net, cfg)
        energy = annual_energy_kwh(net, cfg, names, ts[0])
        shapes = {
            name: bdew_power_kw_per_kwh(name, ts, state=cfg.state, dynamisation=cfg.dynamisation)
            for name in sorted({names[k] for k in bdew})
        }
        for k in bdew:
            p[:, k] = shapes[names[k]] * energy[k] / _KW_PER_MW
            sources[k] = f"bdew:{names[k]}"
        info["annual_kwh"] = {int(net.load.index[k]): float(energy[k]) for k in bdew}
    q_rule = reactive_power_mvar(net, p, cfg.cos_phi)
    q = np.where(np.isfinite(q), q, q_rule)
    info["load_source"] = {int(i): s for i, s in zip(net.load.index, sources, strict=True)}
    return np.ascontiguousarray(p), np.ascontiguousarray(q), info
