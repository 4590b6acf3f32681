"""Readers of myStrom WiFi Switch logs: the ``/report`` JSON per line, and CSV logs of it.

``/report`` payload (myStrom REST API) plus a stamp added by the logger::

    {"ts": "2024-05-01T10:00:00Z", "power": 312.4, "Ws": 311.9, "relay": true, "temperature": 24.1}

``power`` [W] is the instantaneous power, ``Ws`` the average power of the last second [W] (despite
its name, not an energy): ``p_w`` is taken from ``power``, ``Ws`` is ignored. ``temperature``
[degC] is the plug's sensor. The stamp is ``ts``, ``timestamp`` or ``time`` (first present), either
ISO-8601 (with offset or ``Z``; naive stamps are local time of the system's zone) or unix epoch
seconds (UTC). An optional ``mac`` names the device (mapped via systems.toml ``device_ids``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from mpvbench.errors import IngestError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import (
    ChunkBuilder,
    DstPairing,
    drop_header_repeats,
    field_of,
    iter_line_blocks,
    localize_rows,
    map_devices,
    parse_time_strings,
    read_csv_block,
    read_json_block,
    split_header,
    to_float,
)
from mpvbench.ingest.readers._records import raw_json_number

__all__ = ["read_mystrom_json", "read_mystrom_csv", "VARIABLE_MAP", "TIME_FIELDS"]

#: myStrom field -> (mpvbench column, factor to our unit); drives both readers.
VARIABLE_MAP = {"power": ("p_w", 1.0), "temperature": ("temp_c", 1.0)}
#: Accepted names of the stamp, first present wins.
TIME_FIELDS = ("ts", "timestamp", "time")

_JSON_SCHEMA = pa.schema(
    [
        pa.field("ts", pa.string()),
        pa.field("timestamp", pa.string()),
        pa.field("time", pa.string()),
        pa.field("power", pa.float64()),
        pa.field("temperature", pa.float64()),
        pa.field("mac", pa.string()),
    ]
)


def _finish(
    builder: ChunkBuilder,
    ctx: ReadContext,
    path: Path,
    *,
    time_raw: pa.Array,
    time_name: str,
    power: pa.Array,
    temperature: pa.Array | None,
    devices: pd.Series | None,
    first: bool,
    pairing: DstPairing | None = None,
    json_lines: bool = False,
) -> Chunk:
    n = len(builder.rows)
    builder.pairing = pairing
    sid, sbad, sreasons = map_devices(devices, ctx, path, n=n, first=first)
    builder.system_id = sid
    builder.fail(sbad, sreasons)
    p_name, p_factor = field_of(VARIABLE_MAP, "p_w")
    p_w, pbad, preasons = to_float(power, p_name)
    p_w = p_w * p_factor
    builder.fail(pbad, preasons)
    if temperature is not None:
        t_name, t_factor = field_of(VARIABLE_MAP, "temp_c")
        temp_c, tbad, treasons = to_float(temperature, t_name, required=False)
        temp_c = temp_c * t_factor
        builder.fail(tbad, treasons)
    else:
        temp_c = None
    aware, naive, tsbad, tsreasons = parse_time_strings(time_raw, time_name)
    if json_lines and tsbad.any():  # show a rejected JSON number as written, not re-formatted
        for i in np.flatnonzero(tsbad):
            line = builder.block.data[
                builder.block.starts[builder.rows[i]] : builder.block.ends[builder.rows[i]]
            ]
            for name in TIME_FIELDS:
                raw = raw_json_number(line, name)
                if raw is not None:
                    tsreasons[i] = f"field '{name}': '{raw}' is not a time"
                    break
    builder.fail(tsbad, tsreasons)
    line_no = builder.block.line_no[builder.rows]
    naive = naive.where(~pd.Series(builder.bad))
    ts, lbad, lreasons = localize_rows(
        aware, naive, sid, ctx, path, order=line_no, what="naive myStrom stamps", pairing=pairing
    )
    builder.fail(lbad, lreasons)
    return builder.build(ts=ts, p_w=p_w, temp_c=temp_c)


def read_mystrom_json(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a myStrom ``/report`` JSON-lines log (plain or gzip).

    Yields
    ------
    Chunk
        One row per non-blank line: a reading, or a reject (invalid JSON, missing/non-numeric
        ``power``, missing/bad stamp, unknown device, DST gap or ambiguity).
    """
    path = Path(path)
    first = True  # first chunk with parsed rows (see map_devices)
    pairing = DstPairing()
    hint: dict = {}
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows):
        table, good, bad, reasons = read_json_block(
            block, _JSON_SCHEMA, flexible=TIME_FIELDS, hint=hint
        )
        builder = ChunkBuilder(block, good, ctx.system_id)
        builder.reject_lines(bad, reasons)
        time_raw = pc.coalesce(*(table.column(f).combine_chunks() for f in TIME_FIELDS))
        name = "ts"
        devices = pd.Series(table.column("mac").to_pylist(), dtype=object)
        yield _finish(
            builder,
            ctx,
            path,
            time_raw=time_raw,
            time_name=name,
            power=table.column(field_of(VARIABLE_MAP, "p_w")[0]).combine_chunks(),
            temperature=table.column(field_of(VARIABLE_MAP, "temp_c")[0]).combine_chunks(),
            devices=devices,
            first=first,
            pairing=pairing,
            json_lines=True,
        )
        first = first and len(good) == 0
    tail = pairing.final_chunk()
    if tail is not None:
        yield tail


def read_mystrom_csv(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a myStrom CSV log with header ``timestamp,power,Ws,relay,temperature`` (plain or gzip).

    The stamp column may also be called ``ts`` or ``time``; ``temperature`` and ``mac`` are
    optional; other columns are ignored.

    Yields
    ------
    Chunk
        One row per non-blank data line (header excluded): a reading or a reject.
    """
    path = Path(path)
    names, header_line = split_header(path)
    lower = [n.lower() for n in names]
    time_col = next((names[lower.index(t)] for t in TIME_FIELDS if t in lower), None)
    p_name = field_of(VARIABLE_MAP, "p_w")[0]
    t_name = field_of(VARIABLE_MAP, "temp_c")[0]
    if time_col is None or p_name not in lower:
        raise IngestError(f"{path}: myStrom CSV needs a 'timestamp' and a '{p_name}' column")
    power_col = names[lower.index(p_name)]
    temp_col = names[lower.index(t_name)] if t_name in lower else None
    mac_col = names[lower.index("mac")] if "mac" in lower else None
    used = [c for c in (time_col, power_col, temp_col, mac_col) if c is not None]
    first = True  # first chunk with parsed rows (see map_devices)
    pairing = DstPairing()
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows, skip_lines=header_line):
        table, good, bad, reasons = read_csv_block(block, names, columns=used)
        table, good, repeated = drop_header_repeats(table, good, time_col)
        builder = ChunkBuilder(block, good, ctx.system_id)
        builder.reject_lines(bad, reasons)
        builder.skip_lines(repeated)
        devices = None
        if mac_col is not None:
            devices = pd.Series(table.column(mac_col).to_pylist(), dtype=object).replace("", None)
        yield _finish(
            builder,
            ctx,
            path,
            time_raw=table.column(time_col).combine_chunks(),
            time_name=time_col,
            power=table.column(power_col).combine_chunks(),
            temperature=table.column(temp_col).combine_chunks() if temp_col else None,
            devices=devices,
            first=first,
            pairing=pairing,
        )
        first = first and len(good) == 0
    tail = pairing.final_chunk()
    if tail is not None:
        yield tail
