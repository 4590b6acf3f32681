"""Reader of Home Assistant ``history.csv`` exports (header ``entity_id,state,last_changed``).

Each row is a state change of an entity: ``state`` is the power [W] of a power sensor (a system
whose systems.toml entry says ``unit = "kW"`` is scaled by 1000), ``last_changed`` the ISO-8601 UTC
stamp (``2024-05-01T10:00:00.000Z``; a stamp without offset is read as UTC, or in ``--tz`` when
given). The entity is mapped to a system through systems.toml ``device_ids``; when the reader is
given a system (file pattern or folder convention) and the file holds a single entity that no
``device_ids`` names, that entity belongs to the given system. Rows of other entities are rejected.
States ``unavailable``, ``unknown`` and empty are rejected with reason ``state '<state>'``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from mpvbench.errors import IngestError, NoSystemError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import (
    ChunkBuilder,
    device_map,
    drop_header_repeats,
    field_of,
    iter_line_blocks,
    localize_rows,
    parse_time_strings,
    read_csv_block,
    split_header,
    to_float,
)

__all__ = ["read_homeassistant", "VARIABLE_MAP", "UNAVAILABLE_STATES"]

#: Home Assistant column -> (mpvbench column, factor); drives the reader (the factor of
#: ``state`` is that of a system with ``unit = "W"``; ``unit = "kW"`` multiplies by 1000).
VARIABLE_MAP = {
    "state": ("p_w", 1.0),
    "last_changed": ("ts", 1.0),
    "entity_id": ("device_id", 1.0),
}
_STATE = field_of(VARIABLE_MAP, "p_w")[0]
_TIME = field_of(VARIABLE_MAP, "ts")[0]
_ENTITY = field_of(VARIABLE_MAP, "device_id")[0]
#: States that mean "no value".
UNAVAILABLE_STATES = ("unavailable", "unknown", "")

_UNIT_FACTOR = {"w": 1.0, "kw": 1000.0}


def _entities(path: Path, names: list[str], header_line: int, chunk_rows: int) -> set[str]:
    seen: set[str] = set()
    for block in iter_line_blocks(path, chunk_rows=chunk_rows, skip_lines=header_line):
        table, _good, _bad, _r = read_csv_block(block, names)
        seen.update(pc.unique(table.column(_ENTITY)).to_pylist())
        if len(seen) > 1:
            break
    return seen


def read_homeassistant(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a Home Assistant ``history.csv`` export (plain or gzip).

    Yields
    ------
    Chunk
        One row per non-blank data line: a reading or a reject.
    """
    path = Path(path)
    names, header_line = split_header(path)
    names = [n.lower() for n in names]
    missing = {_ENTITY, _STATE, _TIME} - set(names)
    if missing:
        raise IngestError(f"{path}: Home Assistant history needs columns {sorted(missing)}")
    dmap = device_map(ctx.systems)
    single = None
    if ctx.system_id is not None:
        ents = _entities(path, names, header_line, ctx.chunk_rows)
        unmapped = {e for e in ents if str(e).strip().lower() not in dmap}
        if len(ents) == 1 and unmapped:
            single = next(iter(unmapped))
    elif not dmap:
        raise NoSystemError(
            f"{path}: no system for this Home Assistant export: list its entity ids in systems.toml "
            "device_ids, or put the file under raw/<system_id>/"
        )
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows, skip_lines=header_line):
        table, good, bad, reasons = read_csv_block(block, names)
        table, good, repeated = drop_header_repeats(table, good, _ENTITY)
        b = ChunkBuilder(block, good, ctx.system_id)
        b.reject_lines(bad, reasons)
        b.skip_lines(repeated)
        n = len(good)
        ent = pd.Series(table.column(_ENTITY).to_pylist(), dtype=object)
        norm = ent.str.strip().str.lower()
        sid = norm.map(dmap).to_numpy(dtype=object)
        if single is not None:
            sid = np.where(ent.to_numpy() == single, ctx.system_id, sid)
        unmapped = pd.isna(sid)
        sid = np.where(unmapped, None, sid)
        b.system_id = sid
        b.fail(
            unmapped,
            [f"no system for device '{e}' (add it to systems.toml device_ids)" for e in ent],
        )
        state = table.column(_STATE).combine_chunks()
        low = pc.utf8_lower(pc.utf8_trim_whitespace(state))
        unavailable = pc.is_in(low, value_set=pa.array(UNAVAILABLE_STATES)).to_numpy(
            zero_copy_only=False
        )
        states = state.to_pylist() if unavailable.any() else [None] * n
        b.fail(unavailable, [f"state '{s}'" for s in states])
        p_w, pbad, preasons = to_float(state, _STATE)
        b.fail(pbad & ~unavailable, preasons)
        factor = np.ones(n)
        for i, s in enumerate(sid):
            if s is not None:
                unit = str(ctx.systems.get(s, {}).get("unit", "W")).lower()
                factor[i] = _UNIT_FACTOR.get(unit, 1.0)
        aware, naive, tbad, treasons = parse_time_strings(
            table.column(_TIME).combine_chunks(), _TIME
        )
        b.fail(tbad, treasons)
        naive = naive.where(~pd.Series(b.bad))
        local_ctx = ReadContext(tz=ctx.tz or "UTC")
        ts, lbad, lreasons = localize_rows(
            aware, naive, sid, local_ctx, path, order=block.line_no[good]
        )
        b.fail(lbad, lreasons)
        yield b.build(ts=ts, p_w=p_w * factor * field_of(VARIABLE_MAP, "p_w")[1])
