"""Reader of Tasmota energy telemetry: ``tele/<topic>/SENSOR`` MQTT messages, one per line.

A line is ``<topic> <json>`` (``mosquitto_sub -v`` style), the bare JSON, or a line of a Tasmota
console / web-log capture (``HH:MM:SS.mmm MQT: <topic> = <json>``)::

    tele/plug-1/SENSOR {"Time": "2024-05-01T12:00:00", "ENERGY": {"TotalStartTime": "...",
        "Total": 12.345, "Yesterday": 1.2, "Today": 0.8, "Power": 312, "Voltage": 231, "Current": 1.35}}
    12:00:00.123 MQT: tele/plug-1/SENSOR = {"Time": "2024-05-01T12:00:00", "ENERGY": {...}}

``ENERGY.Power`` [W] -> ``p_w``; ``ENERGY.Total`` [kWh] -> ``e_wh = 1000 * Total`` (with
``invert_power``, ``ENERGY.ExportActive`` [kWh] when the meter reports it). Multi-channel devices
report arrays (``"Power": [a, b]``): the system's ``channel`` (0-based position) or ``channels``
(summed) choose; a ``Status 10`` reply (``{"StatusSNS": {...}}``) is read like a SENSOR message.
``Time`` is the device's local time (ISO-8601, usually without offset) -> localised with the
system's zone. The device id is the topic between ``tele/`` and ``/SENSOR`` (``plug-1`` above).

Skipped rows (counted in ``Chunk.rows_skipped``, not quarantined): lines whose topic is a Tasmota
status or command topic that never carries energy readings: last level ``STATE``, ``LWT``,
``INFO1``/``INFO2``/``INFO3``, ``RESULT``, ``UPTIME``, ``POWER``/``POWER<n>``, ``LOGGING``, or
any topic under the ``cmnd/`` prefix (see :data:`SKIPPED_TOPICS`). Other lines that are not a
SENSOR message are rejects ("not a SENSOR message"). Also skipped: a SENSOR message without an
``ENERGY`` object (other sensors of the device), and console lines that are not an ``MQT:``/``RSL:``
SENSOR or STATUS message (commands, Wi-Fi, HTTP log lines).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mpvbench.errors import ConfigError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import DstPairing, field_of, iter_line_blocks
from mpvbench.ingest.readers._records import (
    SKIP,
    DeviceResolver,
    Record,
    as_number,
    channels_of,
    loads,
    raw_json_number,
    records_chunk,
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


#: Tasmota field -> (mpvbench column, factor to our unit); drives the reader. The returned
#: energy counter is read into ``e_wh`` instead of ``ENERGY.Total`` when the system's
#: ``invert_power`` is set.
VARIABLE_MAP = {
    "ENERGY.Power": ("p_w", 1.0),
    "ENERGY.Total": ("e_wh", 1000.0),  # kWh -> Wh
    "ENERGY.ExportActive": ("e_wh_returned", 1000.0),  # kWh -> Wh
}


def _device_of(topic: str) -> str | None:
    """Device id of a topic: its levels without the prefix (tele/stat) and the message name."""
    parts = [p for p in topic.split("/") if p]
    if parts and parts[-1].upper() in _DATA_LEVELS:
        parts = parts[:-1]
    parts = [p for p in parts if p.lower() not in ("tele", "stat")]
    return "/".join(parts) or None


_CONSOLE = re.compile(
    rb"^(?:\d{4}-\d\d-\d\d[ T])?\d\d:\d\d:\d\d(?:\.\d+)?\s+([A-Z]{3}):\s*(.*)$", re.DOTALL
)
_DATA_LEVELS = ("SENSOR", "STATUS8", "STATUS10")
_PHASE_INDEX = {"a": 0, "b": 1, "c": 2}


def _is_data_topic(topic: str) -> bool:
    levels = [p for p in topic.split("/") if p]
    return bool(levels) and levels[-1].upper() in _DATA_LEVELS


def _split_line(line: bytes) -> tuple[str | None, bytes] | object | str:
    """``(topic or None, json payload)``, SKIP, or a reject reason."""
    if line[:1] == b"{":
        return None, line
    m = _CONSOLE.match(line)
    if m:  # console / web-log capture: "12:00:00.123 MQT: tele/p/SENSOR = {...}"
        tag, rest = m.group(1), m.group(2)
        topic, sep, payload = rest.partition(b" = ")
        t = topic.decode("utf-8", errors="replace").strip()
        if tag in (b"MQT", b"RSL") and sep and _is_data_topic(t):
            return t, payload.strip()
        return SKIP
    head, _, payload = line.partition(b" ")
    t = head.decode("utf-8", errors="replace")
    payload = payload.strip()
    if _is_data_topic(t) and payload[:1] == b"{":
        return t, payload
    if is_skipped_topic(t):
        return SKIP
    return f"not a SENSOR message (topic '{t[:60]}')"


def _pick(values: Any, channels: tuple | None, field: str, sid: str | None) -> float:
    """One value, or the sum of the system's channels of an array value."""
    if not isinstance(values, list):
        if channels is not None and any(_index(c) != 0 for c in channels):
            raise ValueError(f"field '{field}': one value, but channels {list(channels)} are set")
        return as_number(values)
    if channels is None:
        if len(values) == 1:
            return as_number(values[0])
        raise ConfigError(
            f"systems.toml [systems.{sid or '?'}]: the device reports {len(values)} channels "
            f"(field '{field}' = {values!r}); set 'channel' or 'channels' for this system"
        )
    total = 0.0
    for ch in channels:
        k = _index(ch)
        if k >= len(values):
            raise ValueError(f"field '{field}': no channel {ch!r} in {values!r}")
        total += as_number(values[k])
    return total


def _index(ch: Any) -> int:
    return _PHASE_INDEX[ch.lower()] if isinstance(ch, str) else int(ch)


def _parse_tasmota_line(line: bytes, resolve: DeviceResolver) -> Record | str | object:
    split = _split_line(line)
    if not isinstance(split, tuple):
        return split
    topic, payload = split
    obj, why = loads(payload)
    if obj is None:
        return why or "invalid JSON"
    if not isinstance(obj, dict):
        return "invalid JSON: not an object"
    if isinstance(obj.get("StatusSNS"), dict):
        obj = obj["StatusSNS"]
    energy = obj.get("ENERGY")
    if energy is None:
        return SKIP  # a SENSOR message of other sensors (no energy meter data)
    sid, reason = resolve(_device_of(topic) if topic else None)
    if sid is None:
        return Record(None, math.nan, reason=reason)
    if not isinstance(energy, dict):
        return Record(sid, math.nan, reason="field 'ENERGY': not an object")
    entry = resolve.entry(sid)
    channels = channels_of(entry)
    rec = Record(sid, math.nan, ts_field="Time")
    p_field, p_factor = field_of(VARIABLE_MAP, "p_w")
    power = energy.get(p_field.split(".", 1)[1])
    try:
        rec.p_w = _pick(power, channels, p_field, sid) * p_factor
    except ValueError as exc:
        rec.reason = _value_reason(exc, p_field, power)
        return rec
    if math.isnan(rec.p_w):
        rec.reason = f"field '{p_field}': empty or missing"
        return rec
    e_field, e_factor = field_of(VARIABLE_MAP, "e_wh")
    r_field, r_factor = field_of(VARIABLE_MAP, "e_wh_returned")
    if entry.get("invert_power") and r_field.split(".", 1)[1] in energy:
        e_field, e_factor = r_field, r_factor
    total = energy.get(e_field.split(".", 1)[1])
    try:
        if isinstance(total, list) or channels is None or not isinstance(power, list):
            rec.e_wh = _pick(total, channels, e_field, sid) * e_factor
        elif len(channels) == len(power):  # one counter for all channels, all read
            rec.e_wh = as_number(total) * e_factor
    except ValueError as exc:
        rec.reason = _value_reason(exc, e_field, total)
        return rec
    stamp = obj.get("Time")
    if isinstance(stamp, str):
        rec.ts_text = stamp
    elif stamp is not None:
        try:
            rec.ts_num = as_number(stamp)
        except ValueError:
            rec.reason = f"field 'Time': {str(stamp)[:40]!r} is not a time"
        else:
            rec.raw_ts = raw_json_number(payload, "Time")
    return rec


def _value_reason(exc: ValueError, field: str, value: Any) -> str:
    msg = str(exc.args[0]) if exc.args else ""
    if msg.startswith("field "):
        return msg
    return f"field '{field}': '{value}' is not a number"


def read_tasmota(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a Tasmota SENSOR log: MQTT capture, bare JSON lines or console capture (plain or gzip).

    Yields
    ------
    Chunk
        One row per non-blank line: a reading, a reject, or a skipped row (see the module
        docstring for the skip rules).

    Raises
    ------
    ConfigError
        When a multi-channel device's arrays meet a system without ``channel``/``channels``.
    """
    path = Path(path)
    resolve = DeviceResolver(ctx, path)
    pairing = DstPairing()
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows):
        results = [
            _parse_tasmota_line(block.data[block.starts[i] : block.ends[i]].strip(), resolve)
            for i in range(len(block))
        ]
        resolve.end_block()
        yield records_chunk(block, results, ctx, path, what="Tasmota local 'Time'", pairing=pairing)
    tail = pairing.final_chunk()
    if tail is not None:
        yield tail
