"""Reader of any delimited file, with the column mapping of the system's systems.toml entry.

.. code-block:: toml

    [systems.garage.csv]
    ts = "Zeitstempel"          # stamp column (required)
    p_w = "Leistung"            # power [W] column; or p_kw = "..." for [kW]
    e_kwh = "Zaehler"           # optional energy counter: e_wh = "..." [Wh] or e_kwh = "..." [kWh]
    temp_c = "Temperatur"       # optional [degC]
    ts_format = "%d.%m.%Y %H:%M" # optional strftime format; default ISO-8601 or unix epoch seconds
    tz = "Europe/Berlin"        # optional zone of naive stamps (else --tz, else the system's zone)
    delimiter = ";"             # default ","
    decimal = ","               # default "."; with "," a "." is taken as thousands separator
    skip_rows = 2               # physical lines before the header (not counted as rows)

Energy per interval instead of power (exports of energy meters)::

    e_interval_wh = "Energie"   # energy [Wh] of each interval (or e_interval_kwh [kWh])
    e_interval_ret_wh = "Rueck" # optional returned energy [Wh] of each interval, subtracted
    interval_s = 900            # the interval [s]; default: the most frequent spacing of the
                                # first stamps of the file
    ts_marks = "end"            # the stamp marks the interval end ("start" is the default)

The power of such a row is the mean over its interval, ``p_w = 3600 * e / interval_s`` (net of
the returned energy, so import is positive as for a plug's meter), and ``interval_s`` is set.
``interval_s`` and ``ts_marks`` apply to power columns too (mean power per interval).

This format is never auto-detected: the pipeline uses it when the system's entry says
``format = "generic-csv"``. Values that are empty (required columns) or not numbers are rejects
naming the column.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pandas as pd

from mpvbench.errors import ConfigError, NoSystemError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import (
    ChunkBuilder,
    DstPairing,
    drop_header_repeats,
    iter_line_blocks,
    localize_rows,
    parse_time_strings,
    read_csv_block,
    resolve_tz,
    split_header,
    to_float,
)
from mpvbench.ingest.readers._csv import base_column

__all__ = ["read_generic_csv", "read_shelly_em_csv", "MAPPING_KEYS", "SHELLY_EM_CSV"]

#: Keys of the ``[systems.<id>.csv]`` table, with their meaning (unit factor for value columns).
MAPPING_KEYS = {
    "ts": "stamp column",
    "p_w": 1.0,
    "p_kw": 1000.0,
    "e_wh": 1.0,
    "e_kwh": 1000.0,
    "temp_c": 1.0,
    "ts_format": "strftime format",
    "tz": "zone of naive stamps",
    "delimiter": "field separator",
    "decimal": "decimal mark",
    "skip_rows": "lines before the header",
    "e_interval_wh": 1.0,
    "e_interval_kwh": 1000.0,
    "e_interval_ret_wh": 1.0,
    "e_interval_ret_kwh": 1000.0,
    "interval_s": "interval [s]",
    "ts_marks": "start or end",
}
#: The column mapping of Shelly EM / 3EM ``em_data.csv`` downloads (Gen1 API
#: ``/emeter/<i>/em_data.csv``): energy per interval, stamps in UTC marking the interval start.
SHELLY_EM_CSV = {
    "ts": "Date/time UTC",
    "e_interval_wh": "Active energy Wh",
    "e_interval_ret_wh": "Returned energy Wh",
    "tz": "UTC",
}
#: Interval assumed when a file has fewer than two stamps to measure it from [s].
DEFAULT_INTERVAL_S = 600.0


def read_generic_csv(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a delimited file with the column mapping ``ctx.options["csv"]`` (plain or gzip).

    Yields
    ------
    Chunk
        One row per non-blank data line: a reading or a reject.

    Raises
    ------
    ConfigError
        When the mapping is missing or names columns the file does not have.
    IngestError
        When the file belongs to no system.
    """
    mapping = dict((ctx.options or {}).get("csv") or {})
    yield from _read_csv(Path(path), ctx, mapping, "generic CSV")


def read_shelly_em_csv(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a Shelly EM / 3EM ``em_data.csv`` download: energy per interval -> mean power.

    Header ``Date/time UTC,Active energy Wh,Returned energy Wh,Min V,Max V``, the energy columns
    named with their channel or phase as the device's download names them
    (``Active energy Wh (1)``, ``Returned energy Wh (2)``, ``(A)``); the mapping is
    :data:`SHELLY_EM_CSV` (keys of the system's ``[systems.<id>.csv]`` table override it, e.g.
    ``ts_marks`` or ``interval_s``).
    """
    path = Path(path)
    mapping = dict(SHELLY_EM_CSV)
    if ctx.system_id is not None:  # (without a system, _read_csv says so)
        names, _ = split_header(path)
        by_base = {}
        for name in names:
            by_base.setdefault(base_column(name), name)
        for key, col in SHELLY_EM_CSV.items():
            if key != "tz" and col in by_base:
                mapping[key] = by_base[col]
        if SHELLY_EM_CSV["e_interval_ret_wh"] not in by_base:
            del mapping["e_interval_ret_wh"]  # a download without returned energy
    mapping.update(dict((ctx.options or {}).get("csv") or {}))
    yield from _read_csv(path, ctx, mapping, "Shelly em_data.csv")


def _interval_of(stamps: pd.Series) -> float:
    """Most frequent positive spacing of the stamps [s] (:data:`DEFAULT_INTERVAL_S` if none)."""
    diffs = stamps.dropna().sort_values().diff().dt.total_seconds()
    diffs = diffs[diffs > 0]
    if diffs.empty:
        return DEFAULT_INTERVAL_S
    return float(diffs.round(3).mode().iloc[0])


def _read_csv(path: Path, ctx: ReadContext, mapping: dict, what: str) -> Iterator[Chunk]:
    if ctx.system_id is None:
        raise NoSystemError(
            f"{path}: a {what} needs a system: match it with a 'files' pattern in systems.toml, "
            "or put it under raw/<system_id>/"
        )
    where = f"systems.toml [systems.{ctx.system_id}.csv]"
    power_keys = ("p_w", "p_kw", "e_interval_wh", "e_interval_kwh")
    if "ts" not in mapping or not (set(power_keys) & set(mapping)):
        raise ConfigError(
            f"{where}: a generic CSV needs 'ts' and 'p_w' (or 'p_kw', 'e_interval_wh', "
            "'e_interval_kwh') column names"
        )
    marks = str(mapping.get("ts_marks", "start"))
    if marks not in ("start", "end"):
        raise ConfigError(f"{where}: ts_marks = {marks!r} must be 'start' or 'end'")
    delimiter = str(mapping.get("delimiter", ","))
    decimal = str(mapping.get("decimal", "."))
    skip = int(mapping.get("skip_rows", 0))
    names, header_line = split_header(path, delimiter=delimiter, skip_lines=skip)
    power_key = next(k for k in power_keys if k in mapping)
    per_interval = power_key.startswith("e_interval")
    ret_key = next((k for k in ("e_interval_ret_wh", "e_interval_ret_kwh") if k in mapping), None)
    energy_key = next((k for k in ("e_wh", "e_kwh") if k in mapping), None)
    wanted = {"ts": mapping["ts"], power_key: mapping[power_key]}
    for key in (energy_key, ret_key, "temp_c"):
        if key is not None and key in mapping:
            wanted[key] = mapping[key]
    for key, col in wanted.items():
        if col not in names:
            raise ConfigError(
                f"{where}: {key} = {col!r} is not a column of {path.name} "
                f"(columns: {', '.join(names)})"
            )
    interval = mapping.get("interval_s")
    if interval is not None and not (isinstance(interval, (int, float)) and interval > 0):
        raise ConfigError(
            f"{where}: interval_s = {interval!r} must be a positive number of seconds"
        )
    interval = float(interval) if interval is not None else None
    tz = ctx.tz or mapping.get("tz") or resolve_tz(ctx, ctx.system_id)
    local_ctx = ReadContext(tz=tz)
    pairing = DstPairing()
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows, skip_lines=header_line):
        table, good, bad, reasons = read_csv_block(
            block, names, delimiter=delimiter, columns=list(dict.fromkeys(wanted.values()))
        )
        table, good, repeated = drop_header_repeats(table, good, wanted["ts"])
        b = ChunkBuilder(block, good, ctx.system_id)
        b.skip_lines(repeated)
        b.pairing = pairing
        b.reject_lines(bad, reasons)
        n = len(good)
        b.system_id = pd.Series([ctx.system_id] * n, dtype=object).to_numpy()
        values = {}
        for key in (power_key, energy_key, ret_key, "temp_c"):
            if key is None or key not in wanted:
                continue
            col = wanted[key]
            v, vbad, vreasons = to_float(
                table.column(col).combine_chunks(), col, required=key == power_key, decimal=decimal
            )
            b.fail(vbad, vreasons)
            values[key] = v * float(MAPPING_KEYS[key])
        aware, naive, tbad, treasons = parse_time_strings(
            table.column(wanted["ts"]).combine_chunks(), wanted["ts"], fmt=mapping.get("ts_format")
        )
        b.fail(tbad, treasons)
        naive = naive.where(~pd.Series(b.bad))
        ts, lbad, lreasons = localize_rows(
            aware,
            naive,
            b.system_id,
            local_ctx,
            path,
            order=block.line_no[good],
            what="naive CSV stamps",
            pairing=pairing,
        )
        b.fail(lbad, lreasons)
        if interval is None and (per_interval or marks == "end"):
            interval = _interval_of(ts[~b.bad]) if n else None
        p_w = values[power_key]
        if per_interval:
            net = p_w - (values[ret_key] if ret_key else 0.0)
            p_w = net * 3600.0 / float(interval or DEFAULT_INTERVAL_S)
        if marks == "end" and n:
            ts = ts - pd.Timedelta(seconds=float(interval or DEFAULT_INTERVAL_S))
        e_wh = values.get(energy_key) if energy_key else None
        yield b.build(
            ts=ts,
            p_w=p_w,
            e_wh=e_wh,
            temp_c=values.get("temp_c"),
            interval_s=interval if interval is not None else None,
        )
    tail = pairing.final_chunk()
    if tail is not None:
        yield tail
