"""JSON-lines blocks: vectorised parse with an explicit schema, bad lines located by bisection."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from mpvbench.ingest.readers._lines import LineBlock

_JSON_MIN_BISECT = 64


def _json_try(data: bytes, schema: pa.Schema, n_lines: int) -> pa.Table | None:
    import pyarrow.json as pajson

    try:
        table = pajson.read_json(
            io.BytesIO(data),
            read_options=pajson.ReadOptions(use_threads=False, block_size=1 << 22),
            parse_options=pajson.ParseOptions(
                explicit_schema=schema, unexpected_field_behavior="ignore"
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
        return None
    if table.num_rows != n_lines:
        return None
    return table


def _check_json(value: Any, typ: pa.DataType, name: str) -> str | None:
    """Why ``value`` does not fit ``typ`` (naming the nested field), or None."""
    if value is None:
        return None
    shown = repr(value)[:60]
    if pa.types.is_floating(typ) or pa.types.is_integer(typ):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"field '{name}': {shown} is not a number"
        return None
    if pa.types.is_boolean(typ):
        return None if isinstance(value, bool) else f"field '{name}': {shown} is not true/false"
    if pa.types.is_string(typ):
        return None if isinstance(value, str) else f"field '{name}': {shown} is not text"
    if pa.types.is_struct(typ):
        if not isinstance(value, dict):
            return f"field '{name}': {shown} is not an object"
        for child in typ:
            why = _check_json(value.get(child.name), child.type, f"{name}.{child.name}")
            if why:
                return why
        return None
    if pa.types.is_list(typ):
        if not isinstance(value, list):
            return f"field '{name}': {shown} is not a list"
        for k, item in enumerate(value):
            why = _check_json(item, typ.value_type, f"{name}[{k}]")
            if why:
                return why
        return None
    return None


def _json_line(text: bytes, schema: pa.Schema) -> tuple[dict | None, str | None]:
    import json

    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:
        return None, f"invalid JSON: {str(exc)[:80]}"
    if not isinstance(obj, dict):
        return None, "invalid JSON: not an object"
    for f in schema:
        val = obj.get(f.name)
        if (
            pa.types.is_string(f.type)
            and isinstance(val, (int, float))
            and not isinstance(val, bool)
        ):
            obj[f.name] = repr(float(val))
        why = _check_json(obj.get(f.name), f.type, f.name)
        if why:
            return None, why
    try:
        pa.Table.from_pylist([obj], schema=schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError, OverflowError) as exc:
        return None, f"unreadable values: {str(exc)[:80]}"
    return obj, None


def read_json_block(
    block: LineBlock,
    schema: pa.Schema,
    *,
    flexible: Sequence[str] = (),
    hint: dict[str, Any] | None = None,
) -> tuple[pa.Table, np.ndarray, np.ndarray, list[str]]:
    """Parse a block of JSON-lines with an explicit schema (unknown fields ignored).

    Fast path: pyarrow's JSON reader on the whole block. When it fails, the block is bisected and
    only small failing pieces are parsed line by line, to locate and reject the bad lines.

    Top-level string fields named in ``flexible`` may also hold JSON numbers (epoch stamps); those
    are returned as their decimal text. ``hint`` (a dict kept by the caller across blocks of one
    file) remembers which of the two typings worked last, so it is tried first.

    Returns
    -------
    table : pyarrow.Table
        The parsed lines, in block order, with ``schema``.
    good : numpy.ndarray
        Positions (into ``block``) of the rows of ``table``.
    bad : numpy.ndarray, reasons : list of str
        Positions of unparseable lines and why.
    """
    alt = None
    if flexible:
        alt = pa.schema(
            [pa.field(f.name, pa.float64()) if f.name in flexible else f for f in schema]
        )
    state = hint if hint is not None else {}
    tables: list[pa.Table] = []
    good: list[np.ndarray] = []
    bad: list[int] = []
    reasons: list[str] = []

    def _solve(lo: int, hi: int) -> None:
        if hi <= lo:
            return
        data = block.data[block.starts[lo] : block.ends[hi - 1] + 1]
        table = None
        order = [schema, alt] if alt is not None else [schema]
        if alt is not None and state.get("alt"):
            order.reverse()
        for sch in order:
            table = _json_try(data, sch, hi - lo)
            if table is not None:
                state["alt"] = sch is alt
                if sch is alt:
                    table = table.cast(schema)
                break
        if table is not None:
            tables.append(table)
            good.append(np.arange(lo, hi, dtype=np.int64))
            return
        if hi - lo > _JSON_MIN_BISECT:
            mid = (lo + hi) // 2
            _solve(lo, mid)
            _solve(mid, hi)
            return
        objs: list[dict] = []
        pos: list[int] = []
        for i in range(lo, hi):
            obj, why = _json_line(block.data[block.starts[i] : block.ends[i]], schema)
            if obj is None:
                bad.append(i)
                reasons.append(why or "invalid JSON")
            else:
                objs.append(obj)
                pos.append(i)
        if objs:
            tables.append(pa.Table.from_pylist(objs, schema=schema))
            good.append(np.asarray(pos, dtype=np.int64))

    _solve(0, len(block))
    table = pa.concat_tables(tables) if tables else schema.empty_table()
    good_idx = np.concatenate(good) if good else np.array([], dtype=np.int64)
    return table, good_idx, np.asarray(bad, dtype=np.int64), reasons


def struct_field(table: pa.Table, *path: str | int) -> pa.Array:
    """A nested column of a parsed JSON table (``"meters", 0, "power"``), null where absent."""
    arr: Any = table.column(path[0]).combine_chunks() if table.num_rows else None
    if arr is None:
        return pa.array([], type=pa.float64())
    for key in path[1:]:
        if isinstance(key, int):
            arr = (
                pc.list_element(
                    pc.if_else(pc.greater(pc.list_value_length(arr), key), arr, None), key
                )
                if len(arr)
                else arr
            )
        else:
            arr = pc.struct_field(arr, key)
    return arr
