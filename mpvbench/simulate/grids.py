"""Low-voltage grids: the SimBench LV grids (loaded offline) and pandapower JSON files.

SimBench time stamps
--------------------
SimBench labels its 2016 profiles (35 136 steps of 15 minutes) with *local wall-clock* time of
Germany (Europe/Berlin) at the start of each interval: the labels jump from ``27.03.2016 01:45`` to
``03:00`` and repeat ``02:00``–``02:45`` on 30 October, so 366 days x 96 = 35 136 values still fit.
:func:`profile_timestamps` localises these labels to Europe/Berlin (the repeated hour in order:
first CEST, then CET) and converts them to UTC, which gives a gap-free 15-minute UTC grid from
2015-12-31 23:00 UTC to 2016-12-31 22:45 UTC. Every step of a simulation is identified by its UTC
interval-start stamp on this grid.

(The PV profile shapes themselves peak near 11:00 label time in both June and December, i.e. they
do not follow the DST shift of the labels; we keep the values as SimBench gives them.)

Transformer taps
----------------
Every grid runs with its transformer taps in force. SimBench sets the tap of each MV/LV
transformer (``tap_pos`` +1 on ``1-LV-rural1``, -1 on ``rural2``, ``rural3`` and ``urban6``, 0 on
``semiurb4`` and ``semiurb5``; 2.5 % per step on the HV side). Since pandapower 3.0 a tap is
applied only where ``tap_changer_type`` is set, and simbench's converter leaves that column empty
(simbench issue #69), so a plain ``simbench.get_simbench_net`` + ``pandapower.runpp`` runs every
transformer at its neutral tap: on ``1-LV-rural1`` the mean LV voltage of the base case is
1.0560 pu instead of the 1.0314 pu that pandapower 2.14 (which applies ``tap_pos``) gives.
:func:`apply_tap_changer_types` fills the missing types by the rule pandapower itself applies to
nets saved before 3.0 (``pandapower.convert_format.convert_trafo_pst_logic``: ``"Ratio"`` for a
tap with a voltage step, ``"Symmetrical"`` for a 90-degree step, ``"Ideal"`` for an angle-only
step), for every SimBench grid and every JSON grid that lacks the field; a type the grid sets
itself is kept. :func:`set_tap_pos` overrides the tap position (a study's ``trafo_tap_pos``).
"""

from __future__ import annotations

import copy
import functools
import logging
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # pragma: no cover
    from pandapower.auxiliary import pandapowerNet

__all__ = [
    "SIMBENCH_LV_GRIDS",
    "SIMBENCH_LV_CODES",
    "STEP_MINUTES",
    "N_PROFILE_STEPS",
    "load_grid",
    "apply_tap_changer_types",
    "set_tap_pos",
    "copy_net",
    "check_grid_file",
    "SAFE_JSON_MODULES",
    "canonical_columns",
    "is_simbench_code",
    "profile_timestamps",
    "step_index",
    "LOCAL_TZ",
    "parse_start",
    "study_steps",
    "study_stamps",
    "in_simbench_year",
    "grid_profiles",
]

#: The SimBench low-voltage grids the package supports.
SIMBENCH_LV_GRIDS = (
    "1-LV-rural1",
    "1-LV-rural2",
    "1-LV-rural3",
    "1-LV-semiurb4",
    "1-LV-semiurb5",
    "1-LV-urban6",
)
#: Every supported SimBench code: each grid in configuration 0 (base), 1 (2024) and 2 (2034),
#: with switches (``-sw``).
SIMBENCH_LV_CODES = tuple(f"{g}--{c}-sw" for g in SIMBENCH_LV_GRIDS for c in (0, 1, 2))

#: Length of a SimBench profile step [min].
STEP_MINUTES = 15
#: Number of steps of a SimBench profile (the year 2016, 366 days).
N_PROFILE_STEPS = 35_136

#: first and last year a study may start in
STUDY_YEARS = (1900, 2200)
#: the zone of SimBench's profile labels and of naive study start times (:func:`parse_start`)
LOCAL_TZ = "Europe/Berlin"


def is_simbench_code(name: str) -> bool:
    """True if ``name`` is one of :data:`SIMBENCH_LV_CODES`."""
    return name in SIMBENCH_LV_CODES


@functools.cache
def _simbench_net(code: str) -> pandapowerNet:
    """The SimBench grid ``code`` with taps in force: from the on-disk cache once per machine
    (:mod:`mpvbench.simulate._grid_cache`), then kept in memory for the process."""
    from mpvbench.simulate._grid_cache import cached_net

    return cached_net({"simbench": code}, lambda: read_simbench_net(code))


def read_simbench_net(code: str) -> pandapowerNet:
    """``simbench.get_simbench_net(code)`` with taps in force and canonical column order
    (what :func:`load_grid` returns for ``code``, read afresh without any cache)."""
    import simbench

    net = simbench.get_simbench_net(code)
    apply_tap_changer_types(net)
    return canonical_columns(net)


#: transformer tables whose taps :func:`apply_tap_changer_types` completes
_TRAFO_TABLES = ("trafo", "trafo3w")


def _missing_type(values: pd.Series) -> np.ndarray:
    text = values.astype(object).where(values.notna(), "")
    return (text.astype(str).str.strip().isin(("", "None", "nan"))).to_numpy()


def apply_tap_changer_types(net: pandapowerNet) -> list[tuple[str, int, str]]:
    """Set ``tap_changer_type`` where a transformer has a tap but no type (in place).

    pandapower >= 3 ignores a tap whose ``tap_changer_type`` is empty; SimBench nets and grids
    written by older tools leave it empty. The missing types are filled by pandapower's own rule
    for nets from before 3.0 (``convert_trafo_pst_logic``), applied to a copy of the table; rows
    that already name a type are left as they are, and taps without a step stay without a type.

    Parameters
    ----------
    net : pandapowerNet
        The grid; its ``trafo`` and ``trafo3w`` tables are changed in place.

    Returns
    -------
    list of (str, int, str)
        ``(table, index, type)`` of every transformer tap that was given a type.
    """
    from pandapower.convert_format import convert_trafo_pst_logic

    done: list[tuple[str, int, str]] = []
    for table in _TRAFO_TABLES:
        df = net.get(table) if hasattr(net, "get") else None
        if not isinstance(df, pd.DataFrame) or df.empty:
            continue
        for t in ("", "2"):
            step_cols = [c for c in (f"tap{t}_step_percent", f"tap{t}_step_degree") if c in df]
            if not step_cols:
                continue
            col = f"tap{t}_changer_type"
            if col not in df:
                df[col] = pd.Series(None, index=df.index, dtype=object)
            missing = _missing_type(df[col])
            if not missing.any():
                continue
            probe = df.copy()
            for c in (f"tap{t}_step_percent", f"tap{t}_step_degree"):
                if c not in probe:
                    probe[c] = np.nan
            holder = {table: probe}
            convert_trafo_pst_logic(holder)
            derived = holder[table][col]
            fill = missing & derived.notna().to_numpy() & ~_missing_type(derived)
            if not fill.any():
                continue
            df[col] = df[col].astype(object)
            df.loc[fill, col] = derived[fill].to_numpy()
            done += [(table, int(i), str(v)) for i, v in df.loc[fill, col].items()]
        net[table] = df
    return done


def set_tap_pos(net: pandapowerNet, tap_pos: int) -> None:
    """Set the tap position of every in-service two-winding transformer (in place).

    Parameters
    ----------
    net : pandapowerNet
        The grid (taps typed by :func:`apply_tap_changer_types`).
    tap_pos : int
        The tap position [steps from ``tap_neutral``'s scale, as in ``net.trafo.tap_pos``].

    Raises
    ------
    ConfigError
        If the grid has no transformer with a tap changer, or ``tap_pos`` lies outside a
        transformer's ``tap_min`` .. ``tap_max``.
    """
    trafo = net.trafo
    has_tap = trafo["tap_step_percent"].notna() & (trafo["tap_step_percent"] != 0)
    if "tap_changer_type" in trafo:
        has_tap &= ~pd.Series(_missing_type(trafo["tap_changer_type"]), index=trafo.index)
    has_tap &= trafo["in_service"].astype(bool)
    if not has_tap.any():
        raise ConfigError(
            "trafo_tap_pos: the grid has no in-service transformer with a tap changer "
            "(net.trafo.tap_step_percent)"
        )
    for idx in trafo.index[has_tap]:
        lo, hi = trafo.at[idx, "tap_min"], trafo.at[idx, "tap_max"]
        if (pd.notna(lo) and tap_pos < lo) or (pd.notna(hi) and tap_pos > hi):
            name = trafo.at[idx, "name"] if "name" in trafo else idx
            raise ConfigError(
                f"trafo_tap_pos: {tap_pos} is outside the tap range {lo:g} .. {hi:g} of "
                f"transformer {name!r}"
            )
    trafo.loc[has_tap, "tap_pos"] = float(tap_pos)


def canonical_columns(net: pandapowerNet) -> pandapowerNet:
    """Put the columns of every table in one order, whatever the process (in place; returns net).

    simbench builds some tables from Python sets, so their column order follows the string hash
    seed of the process, and with it the text of ``pandapower.to_json``. pandapower's own columns
    come first in the order of an empty pandapower net, then any further columns sorted by name.
    """
    import pandapower as pp

    empty = pp.create_empty_network()
    for key in list(net.keys()):
        df = net[key]
        if not isinstance(df, pd.DataFrame) or (isinstance(key, str) and key.startswith("_")):
            continue
        std = list(empty[key].columns) if isinstance(empty.get(key), pd.DataFrame) else []
        first = [c for c in std if c in df.columns]
        rest = sorted((c for c in df.columns if c not in set(first)), key=str)
        order = first + rest
        if order != list(df.columns):
            net[key] = df[order]
    return net


def load_grid(name_or_path: str | Path) -> pandapowerNet:
    """Load a SimBench LV grid by its code, or a pandapower net from a JSON file.

    SimBench nets are read once per process (offline, from the data shipped with ``simbench``)
    and every call returns an independent copy of every table (:func:`copy_net`), so callers may
    modify the tables freely; only the profile year (``net.profiles``) is shared between copies
    and must be treated as read-only. Transformer taps are in force in both cases: a tap without
    ``tap_changer_type`` gets the type pandapower's own rule gives it
    (:func:`apply_tap_changer_types`; see "Transformer taps" above).

    Parameters
    ----------
    name_or_path : str or Path
        A code of :data:`SIMBENCH_LV_CODES` (e.g. ``"1-LV-rural1--2-sw"``) or the path of a
        pandapower JSON file (``pandapower.to_json``).

    Returns
    -------
    pandapowerNet
        The grid, with ``net.profiles`` for SimBench nets.

    Raises
    ------
    ConfigError
        If the name is neither a supported SimBench code nor an existing JSON file.
    """
    name = str(name_or_path)
    if is_simbench_code(name):
        return copy_net(_simbench_net(name))
    path = Path(name)
    if path.suffix.lower() == ".json" or path.exists():
        text = check_grid_file(path)
        import pandapower
        from pandapower.auxiliary import pandapowerNet

        try:
            net = pandapower.from_json_string(text)
        except Exception as exc:  # pandapower raises many kinds on a bad file
            raise ConfigError(
                f"cannot read pandapower JSON grid {path}: {type(exc).__name__}: {exc}"
            ) from None
        if not isinstance(net, pandapowerNet):
            raise ConfigError(f"{path} is not a pandapower grid (pandapower.to_json writes one)")
        typed = apply_tap_changer_types(net)
        if typed:
            log.info(
                "%s: tap_changer_type set for %s (taps with no type are ignored by pandapower >= 3)",
                path,
                ", ".join(f"{t}[{i}]={v}" for t, i, v in typed),
            )
        return net
    raise ConfigError(
        f"unknown grid {name!r}: give a pandapower JSON file or one of the SimBench codes "
        + ", ".join(SIMBENCH_LV_CODES)
    )


#: modules a pandapower JSON grid may name: pandapower reads every ``"_module"`` of a file with
#: ``importlib.import_module``, so a shared grid file could otherwise run any installed module
SAFE_JSON_MODULES = ("pandapower", "pandas", "numpy", "networkx", "shapely", "geopandas")
_MODULE_RE = re.compile(r'_module\\*"\s*:\s*\\*"([^"\\]*)')


def check_grid_file(path: str | Path) -> str:
    """The text of a pandapower JSON grid file, refused unless it is safe to load.

    The file must be a JSON object written by ``pandapower.to_json`` (``"_class":
    "pandapowerNet"``), and every module it names (also inside the nested JSON strings of its
    tables) must be one of :data:`SAFE_JSON_MODULES` or below them.

    Raises
    ------
    ConfigError
        The file is missing, unreadable, not UTF-8 JSON, not a pandapower grid, or names another
        module (the message names it).
    """
    import json

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"grid file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 JSON file") from None
    except OSError as exc:
        raise ConfigError(f"cannot read grid file {path}: {exc.strerror}") from None
    try:
        head = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(head, dict) or head.get("_class") != "pandapowerNet":
        raise ConfigError(
            f"{path} is not a pandapower grid: expected the JSON object that pandapower.to_json "
            'writes ("_class": "pandapowerNet")'
        )
    for module in sorted(set(_MODULE_RE.findall(text))):
        top = module.split(".")[0]
        if top not in SAFE_JSON_MODULES:
            raise ConfigError(
                f"{path}: refused, the grid names the Python module {module!r}, which loading it "
                f"would import; grid files may only name {', '.join(SAFE_JSON_MODULES)}"
            )
    return text


def copy_net(net: pandapowerNet) -> pandapowerNet:
    """A copy of ``net`` whose tables can be changed freely; ``net.profiles`` frames are shared.

    ``copy.deepcopy`` of a SimBench net spends most of its time on the profile year (35 136 rows
    per profile table, never changed by a simulation); this copies every other table and value and
    shares the profile frames (the ``profiles`` dict itself is new, so replacing an entry does not
    touch the source).
    """
    new = copy.copy(net)
    for key, value in net.items():
        if key == "profiles" and isinstance(value, dict):
            new[key] = dict(value)
        elif isinstance(value, pd.DataFrame):
            new[key] = value.copy()
        elif isinstance(value, (dict, list, set)):
            new[key] = copy.deepcopy(value)
    return new


@functools.cache
def _regular_profile_timestamps() -> pd.DatetimeIndex:
    return pd.date_range(
        "2015-12-31 23:00", periods=N_PROFILE_STEPS, freq=f"{STEP_MINUTES}min", tz="UTC"
    )


def profile_timestamps(time_labels: pd.Series | None = None) -> pd.DatetimeIndex:
    """UTC interval-start stamps of the SimBench profile steps.

    Parameters
    ----------
    time_labels : Series of str, optional
        SimBench ``time`` column (``"%d.%m.%Y %H:%M"``, local wall-clock time). Without it the
        regular 35 136-step grid starting 2015-12-31 23:00 UTC is returned (what the labels of every
        SimBench LV grid convert to).

    Returns
    -------
    DatetimeIndex
        tz-aware UTC stamps, 15 minutes apart.
    """
    if time_labels is None:
        return _regular_profile_timestamps()
    local = pd.DatetimeIndex(pd.to_datetime(pd.Series(time_labels), format="%d.%m.%Y %H:%M"))
    utc = local.tz_localize(LOCAL_TZ, ambiguous="infer").tz_convert("UTC")
    return pd.DatetimeIndex(utc, name=None)


def parse_start(start: str | pd.Timestamp) -> pd.Timestamp:
    """The first step of a study as a UTC stamp.

    A ``start`` with a zone or offset (``"2024-06-11T00:00+02:00"``, ``"...Z"``) is taken as given.
    A naive one (``"2024-06-11"``, ``"2016-07-25 06:00"``) is local wall-clock time of
    :data:`LOCAL_TZ` (Europe/Berlin: SimBench's profile labels, the BES charging windows and the
    report's time axes use that zone); a naive time that the clock skips (the spring DST hour) or
    repeats (the autumn hour) is refused, with the offsets to write instead.

    Raises
    ------
    ConfigError
        ``start`` is not a time stamp, is ambiguous or does not exist in :data:`LOCAL_TZ`, or lies
        beyond pandas' range of years.
    """
    try:
        ts = pd.Timestamp(start)
        if ts is pd.NaT:
            raise ValueError
    except (ValueError, TypeError, OverflowError):
        raise ConfigError(
            f"start {start!r} is not a date or time stamp (e.g. '2024-06-11' or "
            "'2024-06-11T00:00+02:00')"
        ) from None
    if ts.tzinfo is not None:
        return ts.tz_convert("UTC")
    try:
        return ts.tz_localize(LOCAL_TZ, ambiguous="raise", nonexistent="raise").tz_convert("UTC")
    except Exception as exc:  # pytz/zoneinfo raise AmbiguousTimeError / NonExistentTimeError
        if "Ambiguous" in type(exc).__name__ or "ambiguous" in str(exc).lower():
            summer = ts.tz_localize(LOCAL_TZ, ambiguous=True).isoformat()
            winter = ts.tz_localize(LOCAL_TZ, ambiguous=False).isoformat()
            raise ConfigError(
                f"start {start!r} occurs twice in {LOCAL_TZ} (the autumn clock change): write "
                f"{summer!r} or {winter!r}"
            ) from None
        raise ConfigError(
            f"start {start!r} does not exist in {LOCAL_TZ} (the spring clock change skips it): "
            "give a time with its offset"
        ) from None


def study_stamps(start: str | pd.Timestamp, *, n_steps: int) -> pd.DatetimeIndex:
    """The UTC interval starts of a study's ``n_steps`` steps from ``start`` (checked, cheap).

    Raises
    ------
    ConfigError
        ``start`` is invalid (:func:`parse_start`) or off the 15-minute grid, ``n_steps`` outside
        1 .. :data:`N_PROFILE_STEPS`, or the window beyond pandas' range of years.
    """
    ts = parse_start(start)
    if not STUDY_YEARS[0] <= ts.year <= STUDY_YEARS[1]:
        raise ConfigError(
            f"start {start!r} lies outside the years {STUDY_YEARS[0]}-{STUDY_YEARS[1]} a study "
            "can run in (SimBench's profile year is 2016)"
        )
    if n_steps < 1 or n_steps > N_PROFILE_STEPS:
        raise ConfigError(f"n_steps must be in 1..{N_PROFILE_STEPS}, got {n_steps}")
    if ts != ts.floor(f"{STEP_MINUTES}min"):
        raise ConfigError(f"start {start!r} is not on the {STEP_MINUTES}-minute grid")
    try:
        return pd.date_range(ts, periods=n_steps, freq=f"{STEP_MINUTES}min")
    except (ValueError, OverflowError):
        raise ConfigError(f"start {start!r} with n_steps={n_steps} leaves pandas' range") from None


def in_simbench_year(stamps: pd.DatetimeIndex) -> bool:
    """True if the steps lie on SimBench's own 2016 steps (the profile year), else False."""
    year = profile_timestamps()
    return bool(len(stamps)) and stamps[0] >= year[0] and stamps[-1] <= year[-1]


def study_steps(start: str | pd.Timestamp, *, n_steps: int) -> tuple[pd.DatetimeIndex, np.ndarray]:
    """The UTC stamps of a study's steps and the SimBench profile step each one takes.

    Inside SimBench's profile year (2016) a step takes its own SimBench step. Any other window (a
    store's real 2024 dates, a user's June) is mapped onto the year by the calendar rule below:
    MPV power from a store then comes at the real stamps, while SimBench's loads, PV and storage
    profiles come from the 2016 step chosen here.

    Calendar rule (documented in docs/conventions.md): each step's local date and wall-clock time
    in :data:`LOCAL_TZ` are taken; the source day is the 2016 date with the same month and day,
    moved to the nearest day with the same weekday (at most 3 days; staying inside 2016), so that
    weekday and weekend routines and the season are kept; the source step is the SimBench step
    labelled with that day and the same wall-clock time. Where that label does not exist (source
    day 27 March 2016, 02:00-02:59, skipped by the clock) the label one hour later is taken; where
    it exists twice (30 October 2016, 02:00-02:59) the first (summer time) is taken for a step in
    summer time and the second for one in winter time. Public holidays are not moved.

    Parameters
    ----------
    start : str or Timestamp
        First step (see :func:`parse_start`); it must lie on the 15-minute grid.
    n_steps : int
        Number of steps (1 .. :data:`N_PROFILE_STEPS`).

    Returns
    -------
    stamps : DatetimeIndex
        UTC interval starts of the steps, 15 minutes apart.
    steps : ndarray of int
        Index of the SimBench profile step of each step.

    Raises
    ------
    ConfigError
        ``start`` is not a valid time on the 15-minute grid, or ``n_steps`` is out of range.
    """
    stamps = study_stamps(start, n_steps=n_steps)
    return stamps, _source_steps(stamps[0], n_steps)


@functools.lru_cache(maxsize=32)
def _source_steps(first_utc: pd.Timestamp, n_steps: int) -> np.ndarray:
    """The SimBench step of each of ``n_steps`` steps from ``first_utc`` (read-only, cached: the
    scenarios of a study share their window)."""
    stamps = pd.date_range(first_utc, periods=n_steps, freq=f"{STEP_MINUTES}min")
    year = profile_timestamps()
    if in_simbench_year(stamps):
        first = int((stamps[0] - year[0]) / pd.Timedelta(minutes=STEP_MINUTES))
        steps = np.arange(first, first + n_steps, dtype=np.int64)
    else:
        steps = _calendar_source_steps(stamps)
    steps.flags.writeable = False
    return steps


@functools.cache
def _simbench_label_tables() -> tuple[np.ndarray, np.ndarray]:
    """(366, 96) tables: the first and the last SimBench step labelled with day d of 2016 and
    quarter-hour q of the local wall clock; -1 where the clock skips the label."""
    local = profile_timestamps().tz_convert(LOCAL_TZ)
    day = np.asarray(local.dayofyear - 1)
    quarter = np.asarray((local.hour * 60 + local.minute) // STEP_MINUTES)
    key = day * 96 + quarter
    n = len(key)
    keys, first_at = np.unique(key, return_index=True)  # first occurrence of every label
    keys_rev, last_rev = np.unique(key[::-1], return_index=True)
    first = np.full(366 * 96, -1, dtype=np.int64)
    last = np.full(366 * 96, -1, dtype=np.int64)
    first[keys] = first_at
    last[keys_rev] = n - 1 - last_rev
    first, last = first.reshape(366, 96), last.reshape(366, 96)
    first.flags.writeable = last.flags.writeable = False
    return first, last


def _calendar_source_steps(stamps: pd.DatetimeIndex) -> np.ndarray:
    import datetime as dt

    local = stamps.tz_convert(LOCAL_TZ)
    first, last = _simbench_label_tables()
    year_first = dt.date(2016, 1, 1).toordinal()
    days = pd.DatetimeIndex(local.normalize().tz_localize(None))
    unique = days.unique()
    src_of = {}
    for d in unique:
        same = dt.date(2016, d.month, d.day)  # 2016 is a leap year: 29 February exists
        shift = (d.weekday() - same.weekday() + 3) % 7 - 3  # -3 .. +3 days, same weekday
        src = same.toordinal() + shift - year_first
        src_of[d] = src + 7 if src < 0 else (src - 7 if src > 365 else src)
    src_day = np.asarray(days.map(src_of), dtype=np.int64)
    quarter = np.asarray((local.hour * 60 + local.minute) // STEP_MINUTES, dtype=np.int64)
    # summer time: the local offset above Europe/Berlin's standard +01:00
    offset = local.tz_localize(None) - stamps.tz_convert("UTC").tz_localize(None)
    summer = np.asarray(offset > pd.Timedelta(hours=1))
    out = np.where(summer, first[src_day, quarter], last[src_day, quarter])
    skipped = out < 0  # the clock skips this label on the source day: one hour later
    if skipped.any():
        later = quarter[skipped] + 60 // STEP_MINUTES
        out[skipped] = first[src_day[skipped], later]
    return out


def step_index(start: str | pd.Timestamp, *, n_steps: int) -> int:
    """Index of the SimBench profile step that starts at ``start`` (inside the profile year).

    Parameters
    ----------
    start : str or Timestamp
        First step (:func:`parse_start`: a naive value is Europe/Berlin wall-clock time).
    n_steps : int
        Number of steps wanted from there; the window must lie inside the profile year (see
        :func:`study_steps` for windows on other dates).

    Raises
    ------
    ConfigError
        If ``start`` is not on the 15-minute grid or the window leaves the profile year.
    """
    stamps, steps = study_steps(start, n_steps=n_steps)
    if not in_simbench_year(stamps):
        year = profile_timestamps()
        raise ConfigError(
            f"window start={stamps[0]} with n_steps={n_steps} leaves the SimBench profile year "
            f"({year[0]} .. {year[-1]} UTC)"
        )
    return int(steps[0])


def grid_profiles(
    net: pandapowerNet,
    *,
    start_step: int | None = None,
    n_steps: int | None = None,
    steps: np.ndarray | None = None,
) -> dict:
    """Absolute SimBench profiles of a window of steps, or of the steps given.

    Parameters
    ----------
    net : pandapowerNet
        A net with SimBench ``net.profiles`` (a SimBench net, or one saved from it as JSON).
    start_step : int
        Index of the first step (see :func:`step_index`).
    n_steps : int
        Number of steps.
    steps : array of int, optional
        Instead of ``start_step`` and ``n_steps``: the profile step of every simulated step (e.g.
        from :func:`study_steps`), in any order, repeats allowed.

    Returns
    -------
    dict
        ``timestamps`` (DatetimeIndex, UTC, interval start of the SimBench steps), ``load_p_mw``, ``load_q_mvar``
        (T, n_load), ``sgen_p_mw`` (T, n_sgen) and ``storage_p_mw`` (T, n_storage) [MW/MVAr] as
        float arrays with columns in ``net.<table>.index`` order (``simbench.get_absolute_values``,
        profile times the element's ``p_mw``/``q_mvar``; ``scaling`` is not applied). Elements
        without a profile keep their static value.

    Raises
    ------
    ConfigError
        If the net has no SimBench profiles or the window leaves them.
    """
    profiles = getattr(net, "profiles", None) if "profiles" in net else None
    if not profiles or "load" not in profiles or len(profiles["load"]) == 0:
        raise ConfigError(
            "the grid has no SimBench profiles (net.profiles): use a SimBench code or a JSON file "
            "saved from a SimBench net"
        )
    n_total = len(profiles["load"])
    if steps is None:
        if start_step is None or n_steps is None:
            raise ConfigError("grid_profiles needs start_step and n_steps, or steps")
        if start_step < 0 or n_steps < 1 or start_step + n_steps > n_total:
            raise ConfigError(
                f"profile window {start_step}..{start_step + n_steps} outside the {n_total} steps"
            )
        window: slice | np.ndarray = slice(start_step, start_step + n_steps)
    else:
        window = np.asarray(steps, dtype=np.int64)
        n_steps = len(window)
        if n_steps < 1 or window.min() < 0 or window.max() >= n_total:
            raise ConfigError(f"profile steps outside the {n_total} steps of the grid's profiles")
    import simbench

    # simbench refuses elements without a profile (e.g. added MPVs): hand it only those with one
    sub = copy.copy(net)
    for element in ("load", "sgen", "gen", "storage"):
        if element in net and "profile" in net[element]:
            sub[element] = net[element][net[element]["profile"].notna()]
    # only the window, renumbered: steps may repeat (a 25-hour day mapped onto a 24-hour one)
    # (a table without rows, e.g. the storage profiles of a grid without storage, stays empty)
    sub["profiles"] = {
        k: v.iloc[window].reset_index(drop=True) if len(v) else v for k, v in profiles.items()
    }
    absolute = simbench.get_absolute_values(sub, profiles_instead_of_study_cases=True)

    def table(element: str, column: str) -> np.ndarray:
        n = len(net[element])
        frame = absolute.get((element, column))
        out = np.tile(net[element][column].to_numpy(dtype=float), (n_steps, 1))
        if frame is not None and frame.shape[1]:
            frame = frame.reindex(columns=net[element].index)
            values = frame.to_numpy(dtype=float)
            have = ~np.isnan(values)
            out[have] = values[have]
        return np.ascontiguousarray(out.reshape(n_steps, n))

    labels = profiles["load"]["time"] if "time" in profiles["load"] else None
    if labels is None or (
        n_total == N_PROFILE_STEPS
        and labels.iloc[0] == "01.01.2016 00:00"
        and labels.iloc[-1] == "31.12.2016 23:45"
    ):
        stamps = profile_timestamps()  # what the standard SimBench labels convert to (tested)
    else:
        stamps = profile_timestamps(labels)
    return {
        "timestamps": stamps[window],
        "load_p_mw": table("load", "p_mw"),
        "load_q_mvar": table("load", "q_mvar"),
        "sgen_p_mw": table("sgen", "p_mw"),
        "storage_p_mw": table("storage", "p_mw"),
    }
