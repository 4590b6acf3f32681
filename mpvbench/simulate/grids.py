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

_LOCAL_TZ = "Europe/Berlin"


def is_simbench_code(name: str) -> bool:
    """True if ``name`` is one of :data:`SIMBENCH_LV_CODES`."""
    return name in SIMBENCH_LV_CODES


@functools.cache
def _simbench_net(code: str) -> pandapowerNet:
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
        return pd.date_range(
            "2015-12-31 23:00", periods=N_PROFILE_STEPS, freq=f"{STEP_MINUTES}min", tz="UTC"
        )
    local = pd.DatetimeIndex(pd.to_datetime(pd.Series(time_labels), format="%d.%m.%Y %H:%M"))
    utc = local.tz_localize(_LOCAL_TZ, ambiguous="infer").tz_convert("UTC")
    return pd.DatetimeIndex(utc, name=None)


def step_index(start: str | pd.Timestamp, *, n_steps: int) -> int:
    """Index of the SimBench profile step that starts at ``start``.

    Parameters
    ----------
    start : str or Timestamp
        First step; a naive value is read as UTC.
    n_steps : int
        Number of steps wanted from there; the window must lie inside the profile year.

    Raises
    ------
    ConfigError
        If ``start`` is not on the 15-minute grid or the window leaves the profile year.
    """
    stamps = profile_timestamps()
    first, last = stamps[0], stamps[-1]
    try:
        ts = pd.Timestamp(start)
        ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
        offset = (ts - first) / pd.Timedelta(minutes=STEP_MINUTES)
    except (ValueError, OverflowError):  # e.g. year 9999: beyond pandas' nanosecond range
        raise ConfigError(
            f"start {start!r} leaves the SimBench profile year ({first} .. {last} UTC)"
        ) from None
    if offset != np.floor(offset):
        raise ConfigError(f"start {start!r} is not on the {STEP_MINUTES}-minute grid of SimBench")
    idx = int(offset)
    if n_steps < 1:
        raise ConfigError(f"n_steps must be at least 1, got {n_steps}")
    if idx < 0 or idx + n_steps > N_PROFILE_STEPS:
        raise ConfigError(
            f"window start={ts} with n_steps={n_steps} leaves the SimBench profile year "
            f"({first} .. {last} UTC)"
        )
    return idx


def grid_profiles(net: pandapowerNet, *, start_step: int, n_steps: int) -> dict:
    """Absolute SimBench profiles of a window of steps.

    Parameters
    ----------
    net : pandapowerNet
        A net with SimBench ``net.profiles`` (a SimBench net, or one saved from it as JSON).
    start_step : int
        Index of the first step (see :func:`step_index`).
    n_steps : int
        Number of steps.

    Returns
    -------
    dict
        ``timestamps`` (DatetimeIndex, UTC, interval start), ``load_p_mw``, ``load_q_mvar``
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
    if start_step < 0 or n_steps < 1 or start_step + n_steps > n_total:
        raise ConfigError(
            f"profile window {start_step}..{start_step + n_steps} outside the {n_total} steps"
        )
    import simbench

    # simbench refuses elements without a profile (e.g. added MPVs): hand it only those with one
    sub = copy.copy(net)
    for element in ("load", "sgen", "gen", "storage"):
        if element in net and "profile" in net[element]:
            sub[element] = net[element][net[element]["profile"].notna()]
    window = slice(start_step, start_step + n_steps)
    sub["profiles"] = {k: v.iloc[window] for k, v in profiles.items()}  # only the window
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
