"""Line-by-line readers: a parser turns each line into a record, a reject or a skipped row.

Used by the formats whose lines vary in shape (MQTT captures with topics, RPC envelopes, partial
notifications, multi-channel arrays), where a fixed columnar schema does not fit. A line parser
returns a :class:`Record` (a reading), a reason string (a reject), or :data:`SKIP` (a row that is
not-data by the reader's documented rule). :func:`records_chunk` turns a block's results into a
:class:`~mpvbench.ingest._types.Chunk`: stamps are parsed vectorised, naive stamps localised with
the system's zone, devices mapped to systems.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError, NoSystemError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import (
    ChunkBuilder,
    DstPairing,
    LineBlock,
    device_map,
    epoch_to_utc,
    localize_rows,
    parse_time_strings,
)
from mpvbench.ingest.readers._polled import DeviceStamps

__all__ = [
    "SKIP",
    "Record",
    "DeviceResolver",
    "channels_of",
    "records_chunk",
    "loads",
    "raw_json_number",
    "as_number",
]

#: Result of a line parser for a row that is not-data by the reader's documented rule.
SKIP = object()


@dataclass
class Record:
    """One reading parsed from a line.

    Attributes
    ----------
    system_id : str or None
    p_w : float
        Power [W] (NaN if absent: the row is rejected with ``p_reason``).
    e_wh, temp_c : float
        Energy counter [Wh], temperature [degC]; NaN where absent.
    ts_num : float
        Numeric stamp (unix epoch in s, ms or us, see :func:`epoch_to_utc`), NaN if none.
    ts_text : str or None
        Text stamp (ISO-8601 with offset = UTC instant, naive = local time of the system's zone).
    ts_field : str
        Name of the stamp field, for reasons.
    reason : str or None
        Why the row is rejected although it parsed (first failure wins), e.g. a missing power.
    raw_ts : str or None
        The numeric stamp as written in the file (for a reason, when it is rejected).
    device_interval_s : float
        The device interval the stamp names [s] when it is the device's own coarse stamp
        (Shelly ``aenergy.minute_ts``: 60), NaN for a stamp of the row's own time.
    device_energy_wh : float
        The device's own energy of that interval [Wh], NaN where absent.
    line_key : int
        Hash of the raw line (a line written twice is a duplicate, not a second sample).
    """

    system_id: str | None
    p_w: float
    ts_num: float = math.nan
    ts_text: str | None = None
    ts_field: str = "ts"
    e_wh: float = math.nan
    temp_c: float = math.nan
    reason: str | None = None
    raw_ts: str | None = None
    device_interval_s: float = math.nan
    device_energy_wh: float = math.nan
    line_key: int = 0


def loads(text: bytes) -> tuple[Any, str | None]:
    """``json.loads`` that returns ``(None, reason)`` instead of raising (deep nesting too)."""
    try:
        return json.loads(text), None
    except RecursionError:
        return None, "invalid JSON: nested too deeply"
    except ValueError as exc:
        return None, f"invalid JSON: {str(exc)[:80]}"


_NUMBER_AFTER = r'"{key}"\s*:\s*(-?[0-9][0-9.eE+-]*)'


def raw_json_number(line: bytes, key: str) -> str | None:
    """The first number written after ``"key":`` in a JSON line, exactly as written."""
    m = re.search(_NUMBER_AFTER.format(key=re.escape(key)).encode(), line)
    return m.group(1).decode("ascii", errors="replace") if m else None


def as_number(value: Any) -> float:
    """A JSON number as float; NaN for null/absent; ValueError for anything else (text, bool)."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(value)
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(value)
    return out


def channels_of(entry: Mapping[str, Any] | None) -> tuple[Any, ...] | None:
    """The channel(s) a system reads from a multi-channel device (None: the device default).

    ``channel = 1`` (one channel) or ``channels = [0, 1]`` (summed); phases of a three-phase
    meter are ``"a"``, ``"b"``, ``"c"``. See docs/formats.md, "Multi-channel devices".
    """
    if not entry:
        return None
    if entry.get("channels") is not None:
        return tuple(entry["channels"])
    if entry.get("channel") is not None:
        return (entry["channel"],)
    return None


class DeviceResolver:
    """System of a row: the file's system, else the row's device id via systems.toml device_ids.

    Same rules as :func:`mpvbench.ingest.readers._common.map_devices`, one row at a time.
    """

    def __init__(self, ctx: ReadContext, path: Path):
        self.ctx = ctx
        self.path = path
        self.dmap = device_map(ctx.systems)
        self.first = True  # no block with records finished yet
        self.seen = 0  # records of the current block
        self.named = False  # a record of the file named a device

    def __call__(self, device: str | None) -> tuple[str | None, str | None]:
        """``(system_id, None)`` or ``(None, reason)``.

        Raises
        ------
        NoSystemError
            When the file has no system and systems.toml lists no device ids at all.
        """
        self.seen += 1
        if self.ctx.system_id is not None:
            return self.ctx.system_id, None
        if not self.dmap:
            self._fail("no system lists device_ids")
        if device is not None:
            self.named = True
        if device is None or str(device).strip() == "":
            return None, "no system: the row names no device id and the file matches no system"
        sid = self.dmap.get(str(device).strip().lower())
        if sid is None:
            return None, f"no system for device '{device}' (add it to systems.toml device_ids)"
        return sid, None

    def _fail(self, why: str) -> None:
        raise NoSystemError(
            f"{self.path}: no system for this file: it matches no 'files' pattern in "
            f"systems.toml, is not under raw/<system_id>/, and {why}"
        )

    def end_block(self) -> None:
        """After a block: the first block with records must name a device if the file has no
        system (else the file as a whole has none: IngestError)."""
        if self.first and self.seen:
            self.first = False
            if self.ctx.system_id is None and not self.named:
                self._fail("its rows name no device id")
        self.seen = 0

    def entry(self, system_id: str | None) -> Mapping[str, Any]:
        """The system's systems.toml entry (empty if none)."""
        if system_id is None:
            return {}
        entry = self.ctx.systems.get(system_id)
        if entry is None and system_id == self.ctx.system_id:
            entry = self.ctx.options
        return entry or {}


def config_error(ctx: ReadContext, system_id: str | None, message: str) -> ConfigError:
    """A ConfigError naming the system's systems.toml table."""
    return ConfigError(f"systems.toml [systems.{system_id or '?'}]: {message}")


def records_chunk(
    block: LineBlock,
    results: Sequence[Record | str | object],
    ctx: ReadContext,
    path: Path,
    *,
    what: str = "local time stamps",
    pairing: DstPairing | None = None,
) -> Chunk:
    """Assemble the chunk of a block from one parser result per line of the block."""
    pos = [i for i, r in enumerate(results) if isinstance(r, Record)]
    recs: list[Record] = [results[i] for i in pos]  # type: ignore[misc]
    b = ChunkBuilder(block, np.asarray(pos, dtype=np.int64), ctx.system_id)
    b.pairing = pairing
    b.reject_lines(
        [i for i, r in enumerate(results) if isinstance(r, str)],
        [r for r in results if isinstance(r, str)],
    )
    b.skip_lines([i for i, r in enumerate(results) if r is SKIP])
    n = len(recs)
    sid = np.array([r.system_id for r in recs], dtype=object)
    b.system_id = sid
    b.fail(np.array([r.reason is not None for r in recs], dtype=bool), [r.reason for r in recs])
    p_w = np.array([r.p_w for r in recs], dtype=np.float64)
    e_wh = np.array([r.e_wh for r in recs], dtype=np.float64)
    temp_c = np.array([r.temp_c for r in recs], dtype=np.float64)
    ts_num = np.array([r.ts_num for r in recs], dtype=np.float64)
    has_num = np.isfinite(ts_num)
    aw = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")
    nv = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")
    if has_num.any():
        vals, bad = epoch_to_utc(ts_num[has_num])
        aw[has_num] = vals
        idx = np.flatnonzero(has_num)[bad]
        reasons: list[str | None] = [None] * n
        for i in idx:
            shown = recs[i].raw_ts if recs[i].raw_ts is not None else repr(ts_num[i])
            reasons[i] = f"field '{recs[i].ts_field}': '{shown}' is not a time (epoch out of range)"
        mask = np.zeros(n, dtype=bool)
        mask[idx] = True
        b.fail(mask, reasons)
    has_text = np.array([r.ts_text is not None for r in recs], dtype=bool) & ~has_num
    if has_text.any():
        idx = np.flatnonzero(has_text)
        a2, n2, tbad, treasons = parse_time_strings(
            pd.Series([recs[i].ts_text for i in idx], dtype=object), "ts"
        )
        aw[idx] = a2.dt.tz_localize(None).to_numpy(dtype="datetime64[ns]")
        nv[idx] = n2.to_numpy(dtype="datetime64[ns]")
        mask = np.zeros(n, dtype=bool)
        mask[idx[tbad]] = True
        reasons = [None] * n
        for j in np.flatnonzero(tbad):
            i = idx[j]
            reasons[i] = f"field '{recs[i].ts_field}': '{recs[i].ts_text}' is not a time"
        b.fail(mask, reasons)
    aware = pd.Series(aw).dt.tz_localize("UTC")
    naive = pd.Series(nv)
    none = ~has_num & ~has_text
    b.fail(none, [f"field '{r.ts_field}': empty or missing" for r in recs])
    naive = naive.where(~pd.Series(b.bad))
    ts, lbad, lreasons = localize_rows(
        aware,
        naive,
        sid,
        ctx,
        path,
        order=block.line_no[pos] if n else np.array([]),
        what=what,
        pairing=pairing,
    )
    b.fail(lbad, lreasons)
    device = None
    dev_iv = np.array([r.device_interval_s for r in recs], dtype=np.float64)
    if np.isfinite(dev_iv).any():
        device = DeviceStamps(
            dev_iv,
            np.array([r.device_energy_wh for r in recs], dtype=np.float64),
            np.array([r.line_key for r in recs], dtype=np.int64),
        )
    return b.build(ts=ts, p_w=p_w, e_wh=e_wh, temp_c=temp_c, device=device)
