"""Readers of Shelly smart-plug logs: Gen1 ``/status`` and Gen2 ``Switch.GetStatus`` JSON lines.

Gen1 (one ``/status`` payload per line)::

    {"mac": "A8032AB12345", "unixtime": 1714557600, "temperature": 41.2,
     "meters": [{"power": 312.4, "is_valid": true, "timestamp": 1714564800, "total": 12345}]}

``meters[0].power`` [W] -> ``p_w``; ``meters[0].total`` [watt-minutes] -> ``e_wh = total / 60``;
``temperature`` (or ``tmp.tC``) [degC] -> ``temp_c``; ``is_valid: false`` -> reject.
Time rule: the top-level ``unixtime`` is a true UTC epoch and wins when present and plausible
(at or after 2000-01-01; a device without time sync reports 0). Otherwise
``meters[0].timestamp`` is used: Shelly Gen1 writes it as the epoch of the *local wall clock*, so
it is read as a naive local time and localised with the system's zone (DST rules of
:func:`mpvbench.ingest.readers._common.localize`).

Gen2 (``Switch.GetStatus`` result, bare or in an RPC envelope ``{"id", "src", "result"}``)::

    {"id": 0, "apower": 312.4, "aenergy": {"total": 12345.6, "minute_ts": 1714557600},
     "temperature": {"tC": 41.2}, "ts": 1714557612.3}

``apower`` [W] -> ``p_w``; ``aenergy.total`` [Wh] -> ``e_wh``; ``temperature.tC`` -> ``temp_c``.
Time: top-level ``ts`` (collector stamp, UTC epoch or ISO-8601) else ``aenergy.minute_ts`` (UTC
epoch). Device id: Gen1 ``mac``, Gen2 envelope ``src``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import (
    ChunkBuilder,
    DstPairing,
    epoch_to_utc,
    field_of,
    iter_line_blocks,
    localize_rows,
    map_devices,
    read_json_block,
    struct_field,
    to_float,
)
from mpvbench.ingest.readers._polled import DeviceStamps, combine_samples, line_keys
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

__all__ = [
    "read_shelly_gen1",
    "read_shelly_gen2",
    "GEN1_VARIABLE_MAP",
    "GEN2_COMPONENTS",
    "GEN2_VARIABLE_MAP",
]

#: Gen1 field -> (mpvbench column, factor to our unit); drives the Gen1 reader.
GEN1_VARIABLE_MAP = {
    "meters[0].power": ("p_w", 1.0),
    "meters[0].total": ("e_wh", 1.0 / 60.0),  # watt-minutes -> Wh
    "temperature": ("temp_c", 1.0),
}

#: Earliest plausible ``unixtime`` (2000-01-01T00:00:00Z) [s].
MIN_PLAUSIBLE_UNIXTIME = 946_684_800
#: The device interval of a Gen1 ``unixtime`` (whole seconds) [s].
UNIXTIME_INTERVAL_S = 1.0
#: The device interval of a Gen1 ``meters[0].timestamp`` (the minute of the last counter value)
#: [s].
METER_TIMESTAMP_INTERVAL_S = 60.0

_METER = pa.struct(
    [
        ("power", pa.float64()),
        ("is_valid", pa.bool_()),
        ("timestamp", pa.float64()),
        ("total", pa.float64()),
    ]
)
_GEN1_SCHEMA = pa.schema(
    [
        ("mac", pa.string()),
        ("unixtime", pa.float64()),
        ("temperature", pa.float64()),
        ("tmp", pa.struct([("tC", pa.float64())])),
        ("meters", pa.list_(_METER)),
    ]
)
_STATUS = [
    ("apower", pa.float64()),
    ("aenergy", pa.struct([("total", pa.float64()), ("minute_ts", pa.float64())])),
    ("temperature", pa.struct([("tC", pa.float64())])),
]
_GEN2_SCHEMA = pa.schema(
    [("src", pa.string()), ("ts", pa.string()), ("result", pa.struct(_STATUS)), *_STATUS]
)


def _series(arr: pa.Array) -> pd.Series:
    return pd.Series(arr.to_pylist(), dtype=object)


def read_shelly_gen1(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a Shelly Gen1 ``/status`` JSON-lines log (plain or gzip).

    Yields
    ------
    Chunk
        One row per non-blank line: a reading or a reject. Statuses polled faster than the
        device's stamp (two per ``unixtime`` second) are combined into one reading of that
        second (:func:`~mpvbench.ingest.readers._polled.combine_samples`).
    """
    path = Path(path)
    yield from combine_samples(_gen1_chunks(path, ctx), path)


def _gen1_chunks(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    first = True  # first chunk with parsed rows (see map_devices)
    pairing = DstPairing()
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows):
        table, good, bad, reasons = read_json_block(block, _GEN1_SCHEMA)
        b = ChunkBuilder(block, good, ctx.system_id)
        b.pairing = pairing
        b.reject_lines(bad, reasons)
        n = len(good)
        if n == 0:
            yield b.build(ts=pd.Series([], dtype="datetime64[ns, UTC]"), p_w=np.array([]))
            continue
        mac = _series(table.column("mac").combine_chunks())
        sid, sbad, sreasons = map_devices(mac, ctx, path, n=n, first=first)
        b.system_id = sid
        first = False
        b.fail(sbad, sreasons)
        meters = table.column("meters").combine_chunks() if n else None
        has_meter = (
            pc.fill_null(pc.greater(pc.list_value_length(meters), 0), False).to_numpy(
                zero_copy_only=False
            )
            if n
            else np.zeros(0, bool)
        )
        b.fail(~has_meter, ["field 'meters': missing or empty"] * n)
        p_name, p_factor = field_of(GEN1_VARIABLE_MAP, "p_w")
        e_name, e_factor = field_of(GEN1_VARIABLE_MAP, "e_wh")
        t_name, t_factor = field_of(GEN1_VARIABLE_MAP, "temp_c")
        power = (
            struct_field(table, "meters", 0, p_name.split(".")[-1])
            if n
            else pa.array([], pa.float64())
        )
        p_w, pbad, preasons = to_float(power, p_name)
        b.fail(pbad, preasons)
        valid = struct_field(table, "meters", 0, "is_valid") if n else pa.array([], pa.bool_())
        invalid = pc.fill_null(pc.equal(valid, False), False).to_numpy(zero_copy_only=False)
        b.fail(invalid, ["field 'meters[0].is_valid': false"] * n)
        total = (
            struct_field(table, "meters", 0, e_name.split(".")[-1])
            if n
            else pa.array([], pa.float64())
        )
        e_raw, ebad, ereasons = to_float(total, e_name, required=False)
        b.fail(ebad, ereasons)
        temp = (
            pc.coalesce(
                table.column(t_name).combine_chunks(),
                pc.struct_field(table.column("tmp").combine_chunks(), "tC"),
            )
            if n
            else pa.array([], pa.float64())
        )
        temp_c, tbad, treasons = to_float(temp, t_name, required=False)
        b.fail(tbad, treasons)
        unixtime = (
            table.column("unixtime").to_numpy() if n else np.array([], dtype=np.float64)
        ).astype(np.float64)
        local_epoch = (
            struct_field(table, "meters", 0, "timestamp").to_numpy(zero_copy_only=False)
            if n
            else np.array([], dtype=np.float64)
        ).astype(np.float64)
        use_utc = np.isfinite(unixtime) & (unixtime >= MIN_PLAUSIBLE_UNIXTIME)
        use_local = ~use_utc & np.isfinite(local_epoch) & (local_epoch >= MIN_PLAUSIBLE_UNIXTIME)
        b.fail(
            ~use_utc & ~use_local,
            ["fields 'unixtime' and 'meters[0].timestamp': missing or implausible"] * n,
        )
        aware = pd.Series(pd.NaT, index=pd.RangeIndex(n), dtype="datetime64[ns, UTC]")
        aware[use_utc] = pd.to_datetime(unixtime[use_utc], unit="s", utc=True)
        naive = pd.Series(pd.NaT, index=pd.RangeIndex(n), dtype="datetime64[ns]")
        naive[use_local & ~b.bad] = pd.to_datetime(local_epoch[use_local & ~b.bad], unit="s")
        ts, lbad, lreasons = localize_rows(
            aware,
            naive,
            sid,
            ctx,
            path,
            order=block.line_no[good],
            what="Shelly Gen1 local-time epochs (meters[0].timestamp)",
            pairing=pairing,
        )
        b.fail(lbad, lreasons)
        # both stamps are the device's own and coarser than a fast poll: whole seconds
        # (unixtime), the minute of the last counter value (meters[0].timestamp)
        interval = np.where(
            use_utc & (unixtime == np.floor(unixtime)),
            UNIXTIME_INTERVAL_S,
            np.where(use_local, METER_TIMESTAMP_INTERVAL_S, np.nan),
        )
        device = DeviceStamps(
            interval,
            np.full(n, np.nan),
            line_keys([block.data[block.starts[i] : block.ends[i]] for i in good]),
        )
        yield b.build(
            ts=ts,
            p_w=p_w * p_factor,
            e_wh=e_raw * e_factor,
            temp_c=temp_c * t_factor,
            device=device,
        )


# --------------------------------------------------------------------------------------------
# Gen2/Gen3/Gen4

#: Power, energy and returned-energy fields of each Gen2+ metering component, per documented
#: status object (Shelly API docs, Components: Switch, PM1, EM1 + EM1Data, EM + EMData):
#: ``(power key, (status component, energy key), (status component, returned-energy key))``.
#: Energy values are [Wh]. ``{n}`` is the component id, ``{p}`` a phase of a three-phase meter.
GEN2_COMPONENTS = {
    "switch": ("apower", ("switch:{n}", "aenergy.total"), ("switch:{n}", "ret_aenergy.total")),
    "pm1": ("apower", ("pm1:{n}", "aenergy.total"), ("pm1:{n}", "ret_aenergy.total")),
    "em1": (
        "act_power",
        ("em1data:{n}", "total_act_energy"),
        ("em1data:{n}", "total_act_ret_energy"),
    ),
    "em": ("total_act_power", ("emdata:{n}", "total_act"), ("emdata:{n}", "total_act_ret")),
    "em-phase": (
        "{p}_act_power",
        ("emdata:{n}", "{p}_total_act_energy"),
        ("emdata:{n}", "{p}_total_act_ret_energy"),
    ),
}
#: The Gen2+ reader's one mapping of vendor fields to columns (see GEN2_COMPONENTS).
GEN2_VARIABLE_MAP = GEN2_COMPONENTS
_KINDS = ("switch", "pm1", "em1", "em")
_PHASES = ("a", "b", "c")
#: The device interval of ``aenergy.minute_ts``: the device's last complete minute [s].
MINUTE_TS_INTERVAL_S = 60.0
#: Methods of notification frames that carry status; other methods (``NotifyEvent``, requests)
#: are skipped rows.
STATUS_METHODS = ("NotifyStatus", "NotifyFullStatus")


def _get(obj: Any, dotted: str) -> Any:
    for key in dotted.split("."):
        if not isinstance(obj, dict):
            return None
        obj = obj.get(key)
    return obj


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for k, v in update.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _bare_kind(status: dict) -> str | None:
    """Component type of a bare status object, by its documented power key."""
    if "apower" in status or "aenergy" in status:
        return "switch"
    if "act_power" in status:
        return "em1"
    if "total_act_power" in status:
        return "em"
    return None


class _Gen2State:
    """Last known status per device and component (NotifyStatus frames are overlays)."""

    def __init__(self) -> None:
        self.known: dict[tuple[str | None, str], dict] = {}

    def apply(self, device: str | None, comps: dict, *, overlay: bool) -> dict:
        """Merge this line's components into the known status; return the device's full view."""
        for name, status in comps.items():
            if not isinstance(status, dict):
                continue
            key = (device, name)
            if overlay and key in self.known:
                self.known[key] = _merge(self.known[key], status)
            else:
                self.known[key] = status
        return {name: st for (dev, name), st in self.known.items() if dev == device}


def _channel_parts(view: dict, channels: tuple | None) -> list[tuple[str, str, str, str]] | str:
    """``[(component, power key, energy component, energy key, ...)]`` for the channels read."""
    parts = []
    wanted = channels if channels is not None else (0,)
    for ch in wanted:
        if isinstance(ch, str) and ch.lower() in _PHASES:
            ph = ch.lower()
            pk, (ec, ek), (rc, rk) = GEN2_COMPONENTS["em-phase"]
            parts.append(
                (
                    "em:0",
                    pk.format(p=ph),
                    ec.format(n=0),
                    ek.format(p=ph),
                    rc.format(n=0),
                    rk.format(p=ph),
                )
            )
            continue
        found = None
        for kind in _KINDS:
            name = f"{kind}:{ch}"
            if name in view:
                pk, (ec, ek), (rc, rk) = GEN2_COMPONENTS[kind]
                found = (name, pk, ec.format(n=ch), ek, rc.format(n=ch), rk)
                break
        if found is None:
            return f"channel {ch!r}: no switch:{ch}, pm1:{ch}, em1:{ch} or em:{ch} status"
        parts.append(found)
    return parts


def _gen2_components(
    obj: dict, topic: str | None
) -> tuple[str, Any, Any, dict, Any] | str | object:
    """Classify one parsed line: ``(kind, device, ts, components, ts_field)``, a reason, or SKIP.

    kind is "overlay" (NotifyStatus) or "full" (everything else).
    """
    device = obj.get("src") if isinstance(obj.get("src"), str) else None
    if topic is not None and device is None:
        device = _topic_device(topic)
    method = obj.get("method")
    if isinstance(method, str):
        if method not in STATUS_METHODS:
            return SKIP  # NotifyEvent, requests: no power
        params = obj.get("params")
        if not isinstance(params, dict):
            return "field 'params': missing or not an object"
        comps = {k: v for k, v in params.items() if k != "ts"}
        kind = "overlay" if method == "NotifyStatus" else "full"
        return kind, device, params.get("ts"), comps, "params.ts"
    if "error" in obj and "result" not in obj:
        err = obj.get("error")
        code = err.get("code") if isinstance(err, dict) else None
        msg = err.get("message") if isinstance(err, dict) else err
        return f"RPC error response (code {code}: {str(msg)[:60]})"
    status = obj.get("result") if isinstance(obj.get("result"), dict) else obj
    if topic is not None and "/status/" in topic:
        name = topic.rsplit("/status/", 1)[1]
        return "full", device, obj.get("ts"), {name: status}, "ts"
    if any(":" in k for k in status):  # Shelly.GetStatus: one status per component
        comps = {k: v for k, v in status.items() if ":" in k}
        ts = obj.get("ts") if "ts" in obj else _get(status, "sys.unixtime")
        return "full", device, ts, comps, "ts" if "ts" in obj else "sys.unixtime"
    kind = _bare_kind(status)
    if kind is None:
        return SKIP if "result" in obj else "no Shelly power status (apower, act_power)"
    cid = status.get("id", 0)
    return "full", device, obj.get("ts"), {f"{kind}:{cid}": status}, "ts"


def _topic_device(topic: str) -> str | None:
    for marker in ("/events/rpc", "/status/", "/online", "/rpc", "/debug/"):
        if marker in topic:
            return topic.split(marker, 1)[0].split("/")[-1] or None
    return topic.split("/")[0] or None


#: MQTT topic suffixes of a Gen2+ device that carry no status (skipped rows).
SKIPPED_TOPIC_MARKERS = ("/online", "/debug/", "/command", "/rpc")


def _minute_energy_wh(view: dict, parts: list, invert: bool) -> float:
    """The energy of the device's last complete minute [Wh]: ``by_minute[0]`` [mWh] of the
    counters read (summed over the channels), NaN where a status lacks it."""
    total = 0.0
    for _, _, ec, ek, rc, rk in parts:
        comp, key = (rc, rk) if invert else (ec, ek)
        if not key.endswith(".total"):
            return math.nan  # meters (em1data, emdata) keep no per-minute energy here
        by_minute = _get(view.get(comp), key[: -len(".total")] + ".by_minute")
        if not isinstance(by_minute, list) or not by_minute:
            return math.nan
        try:
            total += as_number(by_minute[0])
        except ValueError:
            return math.nan
    return total / 1000.0


def _parse_gen2_line(
    line: bytes, state: _Gen2State, resolve: DeviceResolver
) -> Record | str | object:
    raw_line = line
    topic = None
    if line[:1] != b"{":
        head, _, payload = line.partition(b" ")
        topic = head.decode("utf-8", errors="replace")
        payload = payload.strip()
        if topic.endswith("/events/rpc") or "/status/" in topic:
            if payload[:1] != b"{":
                return f"topic '{topic[:60]}': payload is not a JSON object"
            line = payload
        elif any(m in topic for m in SKIPPED_TOPIC_MARKERS):
            return SKIP
        else:
            return f"not a Shelly status or notification line (starts with '{topic[:40]}')"
    obj, why = loads(line)
    if obj is None:
        return why or "invalid JSON"
    if not isinstance(obj, dict):
        return "invalid JSON: not an object"
    got = _gen2_components(obj, topic)
    if not isinstance(got, tuple):
        return got
    kind, device, ts, comps, ts_field = got
    sid, reason = resolve(device)
    if sid is None:
        return Record(system_id=None, p_w=math.nan, reason=reason)
    entry = resolve.entry(sid)
    view = state.apply(device, comps, overlay=kind == "overlay")
    parts = _channel_parts(view, channels_of(entry))
    if isinstance(parts, str):
        # A frame that carries none of the system's metering components (sys, wifi, input...).
        return SKIP if not any(k.split(":")[0] in _KINDS for k in comps) else parts
    here = {p[0] for p in parts} | {p[2] for p in parts}
    if kind == "overlay" and not here & set(comps):
        return SKIP  # a notification about other components: no power for this system
    invert = bool(entry.get("invert_power"))
    p_w = 0.0
    e_wh = 0.0
    try:
        for comp, pk, ec, ek, rc, rk in parts:
            p = as_number(_get(view.get(comp), pk))
            if math.isnan(p):
                if kind == "overlay":
                    return SKIP  # energy-only update, and no power known yet from this file
                return Record(sid, math.nan, reason=f"field '{comp}.{pk}': empty or missing")
            p_w += p
            e_wh += as_number(_get(view.get(rc if invert else ec), rk if invert else ek))
    except ValueError as exc:
        return Record(
            sid, math.nan, reason=f"field '{comp}': {str(exc.args[0])[:40]!r} is not a number"
        )
    comp0 = parts[0][0]
    temp = _get(view.get(comp0), "temperature.tC")
    if temp is None and comp0.startswith("em"):
        temp = _get(view.get("switch:0"), "temperature.tC")
    try:
        temp_c = as_number(temp)
    except ValueError:
        return Record(sid, math.nan, reason="field 'temperature.tC': not a number")
    minute_ts = _get(view.get(comp0), "aenergy.minute_ts")
    rec = Record(sid, p_w, e_wh=e_wh, temp_c=temp_c, ts_field=ts_field)
    if ts is None and minute_ts is not None and kind != "overlay":
        # the device's own stamp: the first second of its last complete minute, which every
        # poll within the next minute repeats (docs/formats.md, "Polled devices")
        ts, rec.ts_field = minute_ts, "aenergy.minute_ts"
        rec.device_interval_s = MINUTE_TS_INTERVAL_S
        # in the sign of ``apower``: a meter mounted the wrong way round shows generation as
        # negative power and counts it in ``ret_aenergy`` (systems.toml invert_power), so its
        # minute's energy is negated here and flipped with the power later
        energy_wh = _minute_energy_wh(view, parts, invert)
        rec.device_energy_wh = -energy_wh if invert else energy_wh
        rec.line_key = hash(raw_line)
    if ts is None:
        rec.reason = "fields 'ts' and 'aenergy.minute_ts': missing"
    elif isinstance(ts, str):
        rec.ts_text = ts
    else:
        try:
            rec.ts_num = as_number(ts)
        except ValueError:
            rec.reason = f"field '{rec.ts_field}': {str(ts)[:40]!r} is not a time"
        else:
            if epoch_to_utc(np.array([rec.ts_num]))[1][0]:
                rec.raw_ts = raw_json_number(line, rec.ts_field.rsplit(".", 1)[-1])
    return rec


def read_shelly_gen2(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read a Shelly Gen2/Gen3/Gen4 log: status objects, RPC responses, notifications (plain or gzip).

    One line is one of (see docs/formats.md, ``shelly-gen2``): a component status
    (``Switch.GetStatus`` ...), bare or in an RPC response envelope; a ``Shelly.GetStatus``
    result (one status per component); a ``NotifyStatus``/``NotifyFullStatus`` frame (websocket
    or MQTT ``<id>/events/rpc``); each optionally prefixed by its MQTT topic (``mosquitto_sub -v``).

    Yields
    ------
    Chunk
        One row per non-blank line: a reading, a reject, or a skipped row (events, frames
        without power for the system's channel, MQTT ``online``/``rpc`` topics). Statuses
        stamped by ``aenergy.minute_ts`` that repeat one device minute are combined into one
        reading of that minute (:func:`~mpvbench.ingest.readers._polled.combine_samples`).
    """
    path = Path(path)
    yield from combine_samples(_gen2_chunks(path, ctx), path)


def _gen2_chunks(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    state = _Gen2State()
    resolve = DeviceResolver(ctx, path)
    pairing = DstPairing()
    for block in iter_line_blocks(path, chunk_rows=ctx.chunk_rows):
        results = []
        for i in range(len(block)):
            line = block.data[block.starts[i] : block.ends[i]].strip()
            results.append(_parse_gen2_line(line, state, resolve))
        resolve.end_block()
        yield records_chunk(block, results, ctx, path, what="naive Shelly stamps", pairing=pairing)
    tail = pairing.final_chunk()
    if tail is not None:
        yield tail
