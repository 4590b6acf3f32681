"""Reader of Tasmota energy telemetry: ``tele/<topic>/SENSOR`` MQTT messages, one per line.

A line is ``<topic> <json>`` (``mosquitto_sub -v`` style) or the bare JSON::

    tele/plug-1/SENSOR {"Time": "2024-05-01T12:00:00", "ENERGY": {"TotalStartTime": "...",
        "Total": 12.345, "Yesterday": 1.2, "Today": 0.8, "Power": 312, "Voltage": 231, "Current": 1.35}}

``ENERGY.Power`` [W] -> ``p_w``; ``ENERGY.Total`` [kWh] -> ``e_wh = 1000 * Total``. ``Time`` is the
device's local time (ISO-8601, usually without offset) -> localised with the system's zone. The
device id is the topic between ``tele/`` and ``/SENSOR`` (``plug-1`` above).

Skipped rows (counted in ``Chunk.rows_skipped``, not quarantined): lines whose topic is a Tasmota
status or command topic that never carries energy readings: last level ``STATE``, ``LWT``,
``INFO1``/``INFO2``/``INFO3``, ``RESULT``, ``UPTIME``, ``POWER``/``POWER<n>``, ``LOGGING``, or
any topic under the ``cmnd/`` prefix (see :data:`SKIPPED_TOPICS`). Other lines that are not a
SENSOR message are rejects ("not a SENSOR message").
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import (
    ChunkBuilder,
    LineBlock,
    iter_line_blocks,
    localize_rows,
    map_devices,
    parse_time_strings,
    read_json_block,
    to_float,
)

__all__ = ["read_tasmota", "VARIABLE_MAP", "SKIPPED_TOPICS"]

#: Last topic levels of Tasmota messages that never carry readings (skipped rows).
SKIPPED_TOPICS = frozenset(
    {"STATE", "LWT", "INFO1", "INFO2", "INFO3", "RESULT", "UPTIME", "LOGGING"}
)
_POWER_TOPIC = re.compile(r"^POWER\d*$")


def is_skipped_topic(topic: str) -> bool:
    """True for a status/command topic that never carries readings (see the module docstring)."""
    levels = [p for p in topic.split("/") if p]
    if not levels:
        return False
    if "cmnd" in (lv.lower() for lv in levels[:-1]):
        return True
    last = levels[-1].upper()
    return last in SKIPPED_TOPICS or bool(_POWER_TOPIC.match(last))


#: Tasmota field -> (mpvbench column, factor to our unit).
VARIABLE_MAP = {"ENERGY.Power": ("p_w", 1.0), "ENERGY.Total": ("e_wh", 1000.0)}  # kWh -> Wh

_SCHEMA = pa.schema(
    [
        ("Time", pa.string()),
        ("ENERGY", pa.struct([("Power", pa.float64()), ("Total", pa.float64())])),
    ]
)


def _device_of(topic: str) -> str | None:
    parts = [p for p in topic.split("/") if p]
    if parts and parts[-1].upper() == "SENSOR":
        parts = parts[:-1]
    parts = [p for p in parts if p.lower() != "tele"]
    return "/".join(parts) or None


def _split_topics(
    block: LineBlock,
) -> tuple[list[int], list[str | None], list[int], list[str], list[int]]:
    """Positions of JSON payload lines with their topic's device, non-SENSOR lines, skipped lines."""
    skipped: list[int] = []
    json_pos: list[int] = []
    devices: list[str | None] = []
    other_pos: list[int] = []
    other_reason: list[str] = []
    data = block.data
    for i in range(len(block)):
        s, e = int(block.starts[i]), int(block.ends[i])
        line = data[s:e].lstrip()
        if line[:1] == b"{":
            json_pos.append(i)
            devices.append(None)
            continue
        topic, _, payload = line.partition(b" ")
        t = topic.decode("utf-8", errors="replace")
        if t.rstrip("/").upper().endswith("/SENSOR") and payload.strip()[:1] == b"{":
            json_pos.append(i)
            devices.append(_device_of(t))
        elif is_skipped_topic(t):
            skipped.append(i)
        else:
            other_pos.append(i)
            other_reason.append(f"not a SENSOR message (topic '{t[:60]}')")
    return json_pos, devices, other_pos, other_reason, skipped


def _payload_block(block: LineBlock, pos: list[int]) -> LineBlock:
    """The JSON payloads of the lines ``pos`` (topic prefix removed)."""
    parts = []
    for i in pos:
        line = block.data[block.starts[i] : block.ends[i]]
        brace = line.find(b"{")
        parts.append(line[brace:])
    lengths = np.array([len(p) for p in parts], dtype=np.int64)
    starts = (
        np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64) if parts else lengths
    )
    data = b"\n".join(parts) + (b"\n" if parts else b"")
    return LineBlock(data, block.line_no[np.asarray(pos, dtype=np.int64)], starts, starts + lengths)


def read_tasmota(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a Tasmota ``tele/<topic>/SENSOR`` log (plain or gzip).

    Yields
    ------
    Chunk
        One row per non-blank line: a reading or a reject (including non-SENSOR messages).
    """
    path = Path(path)
    first = True  # first chunk with parsed rows (see map_devices)
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows):
        json_pos, devices, other_pos, other_reason, skipped = _split_topics(block)
        payload = _payload_block(block, json_pos)
        table, good, bad, reasons = read_json_block(payload, _SCHEMA)
        json_pos_arr = np.asarray(json_pos, dtype=np.int64)
        b = ChunkBuilder(block, json_pos_arr[good], ctx.system_id)
        b.reject_lines(other_pos, other_reason)
        b.skip_lines(skipped)
        b.reject_lines(json_pos_arr[bad], reasons)
        n = len(good)
        if n == 0:
            yield b.build(ts=pd.Series([], dtype="datetime64[ns, UTC]"), p_w=np.array([]))
            continue
        dev = pd.Series([devices[i] for i in good], dtype=object)
        sid, sbad, sreasons = map_devices(dev, ctx, path, n=n, first=first)
        b.system_id = sid
        first = False
        b.fail(sbad, sreasons)
        energy = table.column("ENERGY").combine_chunks()
        p_w, pbad, preasons = to_float(pc.struct_field(energy, "Power"), "ENERGY.Power")
        b.fail(pbad, preasons)
        total, ebad, ereasons = to_float(
            pc.struct_field(energy, "Total"), "ENERGY.Total", required=False
        )
        b.fail(ebad, ereasons)
        aware, naive, tbad, treasons = parse_time_strings(
            table.column("Time").combine_chunks(), "Time"
        )
        b.fail(tbad, treasons)
        naive = naive.where(~pd.Series(b.bad))
        ts, lbad, lreasons = localize_rows(
            aware, naive, sid, ctx, path, order=block.line_no[b.rows], what="Tasmota local 'Time'"
        )
        b.fail(lbad, lreasons)
        yield b.build(ts=ts, p_w=p_w, e_wh=total * 1000.0)
