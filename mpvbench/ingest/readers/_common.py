"""Shared machinery of the readers: gzip-aware line blocks, time zones, device ids, chunks.

Every reader splits its file into blocks of whole physical lines (:func:`iter_line_blocks`), parses a
block vectorised, and hands back a :class:`~mpvbench.ingest._types.Chunk`. Line numbers are physical,
1-based, in the decompressed file (the header is line 1); blank lines (empty, or only ``\\r``) are
skipped and not counted as rows.
"""

from __future__ import annotations

import gzip
import io
import re
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from mpvbench._schema import READER_COLUMNS
from mpvbench.errors import IngestError
from mpvbench.ingest._types import Chunk

__all__ = [
    "GZIP_MAGIC",
    "MAX_LINE_BYTES",
    "SETTLE_S",
    "overlong_reason",
    "LineBlock",
    "open_binary",
    "read_head",
    "raw_lines",
    "field_of",
    "iter_line_blocks",
    "localize",
    "resolve_tz",
    "device_map",
    "map_devices",
    "make_readings",
    "make_rejects",
    "empty_readings",
    "empty_rejects",
    "to_float",
    "parse_time_strings",
    "nonfinite_text",
    "combine_reasons",
    "split_header",
    "read_csv_block",
    "read_json_block",
    "struct_field",
    "ChunkBuilder",
    "localize_rows",
    "DstPairing",
    "epoch_to_utc",
    "EPOCH_UNITS",
]

GZIP_MAGIC = b"\x1f\x8b"
_BLOCK_MIN_BYTES = 1 << 16
_BLOCK_MAX_BYTES = 1 << 28
#: Longest line a reader parses [bytes]. A longer line is a reject (its raw text truncated to
#: :data:`RAW_PREFIX_BYTES`, its length in the reason); it is never held in memory whole.
MAX_LINE_BYTES = 1 << 20
#: Bytes of an overlong line kept as its raw text in quarantine.
RAW_PREFIX_BYTES = 200
#: A plain file modified less than this long ago may still be being written [s]: its
#: unterminated last line is held back (``Chunk.rows_held``) rather than read.
SETTLE_S = 60.0


def open_binary(path: Path) -> io.BufferedIOBase:
    """Open ``path`` for binary reading, decompressing gzip (detected by its magic bytes)."""
    path = Path(path)
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == GZIP_MAGIC:
        return gzip.open(path, "rb")  # type: ignore[return-value]
    return open(path, "rb")


def field_of(variable_map: Mapping[str, Any], column: str) -> tuple[str, float]:
    """``(vendor field, factor to the column's unit)`` of ``column`` in a reader's VARIABLE_MAP.

    A reader's ``VARIABLE_MAP`` is ``{vendor field: (mpvbench column, factor)}``: it names the
    fields the reader reads and the unit conversion it applies (``column = factor * field``).
    """
    for field, (col, factor) in variable_map.items():
        if col == column:
            return field, float(factor)
    raise KeyError(f"no field for column {column!r} in the reader's VARIABLE_MAP")


def raw_lines(path: Path, rows: set[int] | Sequence[int]) -> dict[int, str]:
    """Raw text of the given 1-based physical lines, numbered exactly as the readers number them.

    Only ``\n`` ends a line (a stray ``\r`` inside a line is part of it; a ``\r`` before the
    ``\n`` is removed), a leading UTF-8 byte-order mark is dropped, bad UTF-8 bytes become
    U+FFFD, and a line longer than :data:`MAX_LINE_BYTES` is given truncated to
    :data:`RAW_PREFIX_BYTES`. Reads the file in bounded pieces (gzip decompressed as a stream).
    Python's text-mode line iteration, by contrast, also ends lines at a lone ``\r``, which
    shifts every later line number.
    """
    wanted = set(int(r) for r in rows)
    found: dict[int, str] = {}
    if not wanted:
        return found
    last = max(wanted)
    number = 1
    line = bytearray()
    first = True
    try:
        with open_binary(path) as fh:
            while number <= last:
                piece = fh.read(1 << 20)
                if first and piece.startswith(b"\xef\xbb\xbf"):
                    piece = piece[3:]
                first = False
                if not piece:
                    if line and number in wanted:
                        found[number] = bytes(line).rstrip(b"\r").decode("utf-8", "replace")
                    break
                start = 0
                while True:
                    k = piece.find(b"\n", start)
                    part = piece[start:] if k < 0 else piece[start:k]
                    if number in wanted and len(line) <= MAX_LINE_BYTES:
                        line += part[: MAX_LINE_BYTES + 1 - len(line)]
                    if k < 0:
                        break
                    if number in wanted:
                        text = bytes(line)
                        if len(text) > MAX_LINE_BYTES:
                            text = text[:RAW_PREFIX_BYTES]
                        found[number] = text.rstrip(b"\r").decode("utf-8", "replace")
                    line = bytearray()
                    number += 1
                    start = k + 1
                    if number > last:
                        break
    except (OSError, EOFError):
        pass
    return found


def read_head(path: Path, n_bytes: int = 8192) -> bytes:
    """First ``n_bytes`` of the (decompressed) file; b"" if a gzip stream is damaged early."""
    try:
        with open_binary(path) as fh:
            return fh.read(n_bytes)
    except (OSError, EOFError):
        return b""


class LineBlock:
    """Consecutive physical lines of a file, blank lines removed.

    Attributes
    ----------
    data : bytes
        The non-blank lines, each terminated by ``\\n`` (``\\r`` removed), ready for a parser.
    line_no : numpy.ndarray
        Physical 1-based line number of each line in ``data`` (int64).
    starts, ends : numpy.ndarray
        Byte offsets of each line in ``data`` (``ends`` exclusive, without the ``\\n``); computed
        on first use.
    """

    def __init__(
        self,
        data: bytes,
        line_no: np.ndarray,
        starts: np.ndarray | None = None,
        ends: np.ndarray | None = None,
    ):
        self.data = data
        self.line_no = line_no
        self._starts = starts
        self._ends = ends
        #: Lines longer than MAX_LINE_BYTES met before this block: (line number, raw prefix,
        #: length in bytes). Not in ``data``; readers report them as rejects.
        self.overlong: list[tuple[int, str, int]] = []
        #: Unterminated last lines held back (0 or 1), see SETTLE_S.
        self.held = 0

    def _offsets(self) -> None:
        arr = np.frombuffer(self.data, dtype=np.uint8)
        nl = np.flatnonzero(arr == 10).astype(np.int64)
        starts = np.empty(len(nl), dtype=np.int64)
        if len(nl):
            starts[0] = 0
            starts[1:] = nl[:-1] + 1
        self._starts, self._ends = starts, nl

    @property
    def starts(self) -> np.ndarray:
        if self._starts is None:
            self._offsets()
        return self._starts  # type: ignore[return-value]

    @property
    def ends(self) -> np.ndarray:
        if self._ends is None:
            self._offsets()
        return self._ends  # type: ignore[return-value]

    def __len__(self) -> int:
        return len(self.line_no)

    def text(self, i: int) -> str:
        """Raw text of line ``i`` of the block (decoded as UTF-8, bad bytes replaced)."""
        return self.data[self.starts[i] : self.ends[i]].decode("utf-8", errors="replace")

    def texts(self, idx: Sequence[int] | np.ndarray) -> list[str]:
        """Raw texts of several lines of the block."""
        return [self.text(int(i)) for i in idx]

    def subset(self, idx: np.ndarray) -> LineBlock:
        """A new block with only the lines ``idx`` (positions into this block)."""
        idx = np.asarray(idx, dtype=np.int64)
        parts = [self.data[self.starts[i] : self.ends[i]] for i in idx]
        data = b"\n".join(parts) + (b"\n" if parts else b"")
        lengths = self.ends[idx] - self.starts[idx]
        starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64)
        return LineBlock(data, self.line_no[idx], starts, starts + lengths)


def _split_block(buf: bytes, first_line: int) -> LineBlock:
    """Split a buffer of complete lines (each ending with ``\\n``) into a :class:`LineBlock`."""
    arr = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(arr == 10).astype(np.int64)
    starts = np.empty(len(nl), dtype=np.int64)
    if len(nl):
        starts[0] = 0
        starts[1:] = nl[:-1] + 1
    ends = nl.copy()
    has_cr = np.zeros(len(nl), dtype=bool)
    nonempty = ends > starts
    has_cr[nonempty] = arr[ends[nonempty] - 1] == 13
    ends[has_cr] -= 1
    line_no = np.arange(first_line, first_line + len(nl), dtype=np.int64)
    keep = ends > starts
    if keep.all() and not has_cr.any():
        return LineBlock(buf, line_no, starts, ends)
    idx = np.flatnonzero(keep)
    block = LineBlock(buf, line_no, starts, ends)
    if has_cr.any():
        # Rebuild so that every line ends with a bare "\n".
        return block.subset(idx)
    if len(idx) == len(nl):
        return block
    return block.subset(idx)


def _may_grow(path: Path) -> bool:
    """True for a plain (not gzip) file modified less than SETTLE_S ago."""
    try:
        with open(path, "rb") as fh:
            if fh.read(2) == GZIP_MAGIC:
                return False
        return (time.time() - Path(path).stat().st_mtime) < SETTLE_S
    except OSError:
        return False


def overlong_reason(length: int) -> str:
    """Reject reason of a line longer than :data:`MAX_LINE_BYTES`."""
    return (
        f"line too long: {length:,} bytes (limit {MAX_LINE_BYTES:,}); raw text truncated to "
        f"its first {RAW_PREFIX_BYTES} bytes"
    )


def iter_line_blocks(
    path: Path, *, chunk_rows: int = 1_000_000, skip_lines: int = 0
) -> Iterator[LineBlock]:
    """Yield the non-blank lines of ``path`` in blocks of about ``chunk_rows`` lines.

    Parameters
    ----------
    path : pathlib.Path
        Plain or gzip-compressed text file (gzip is decompressed as a stream).
    chunk_rows : int
        Target number of lines per block (the byte size of a block is estimated from the first
        block's mean line length).
    skip_lines : int
        Physical lines to skip at the start (they are not returned and not counted as rows).

    Notes
    -----
    * A UTF-8 byte-order mark at the start of the file is removed.
    * A line longer than :data:`MAX_LINE_BYTES` is not returned: it is listed in the next
      block's ``overlong`` (line number, first :data:`RAW_PREFIX_BYTES` bytes, length) and
      read past in bounded pieces, so memory stays bounded whatever the line length.
    * A last line without a trailing newline is returned like any other when the file is
      complete: a gzip stream, or a plain file unchanged for :data:`SETTLE_S`. Otherwise the file
      may still be being written and the line is held back: the last block has ``held = 1``
      (a block with no lines is yielded for it if need be).
    """
    chunk_rows = max(1, int(chunk_rows))
    block_bytes = _BLOCK_MIN_BYTES
    estimated = False
    next_line = 1
    carry = b""
    first = True
    overlong: list[tuple[int, str, int]] = []
    skipping: list | None = None  # [line number, prefix, length] of an overlong line being read
    held = 0
    with open_binary(path) as fh:
        while True:
            try:
                new = fh.read(block_bytes if skipping is None else MAX_LINE_BYTES)
            except (OSError, EOFError) as exc:
                raise IngestError(f"{path}: cannot read past line {next_line}: {exc}") from exc
            eof = not new
            if skipping is not None:
                k = new.find(b"\n")
                if k < 0 and not eof:
                    skipping[2] += len(new)
                    continue
                skipping[2] += k if k >= 0 else 0
                overlong.append((skipping[0], skipping[1], skipping[2]))
                skipping = None
                next_line += 1
                new = new[k + 1 :] if k >= 0 else b""
                if not new and not eof:
                    continue
            buf = carry + new
            if first and buf.startswith(b"\xef\xbb\xbf"):
                buf = buf[3:]
            first = False
            if eof:
                if not buf and not overlong:
                    break
                if buf and not buf.endswith(b"\n"):
                    last = buf.rfind(b"\n") + 1
                    if buf[last:].strip(b"\r") == b"":
                        buf = buf[:last]  # a blank last line: nothing to hold back
                    elif _may_grow(path) and len(buf) - last <= MAX_LINE_BYTES:
                        buf, held = buf[:last], 1
                    else:
                        buf += b"\n"
                cut = len(buf)
            else:
                cut = buf.rfind(b"\n") + 1
                if cut == 0:
                    if len(buf) > MAX_LINE_BYTES:
                        prefix = buf[:RAW_PREFIX_BYTES].decode("utf-8", errors="replace")
                        skipping = [next_line, prefix, len(buf)]
                        carry = b""
                    else:
                        carry = buf
                        block_bytes = min(block_bytes * 2, 2 * MAX_LINE_BYTES)
                    continue
            body, carry = buf[:cut], buf[cut:]
            if not body.isascii():
                try:
                    body.decode("utf-8")
                except UnicodeDecodeError:  # parsers need valid text: bad bytes become U+FFFD
                    body = body.decode("utf-8", errors="replace").encode("utf-8")
            block = _split_block(body, next_line)
            n_phys = len(block) if len(block) == len(block.line_no) and block._starts is None else 0
            next_line += n_phys or body.count(b"\n")
            if len(block) and int((block.ends - block.starts).max()) > MAX_LINE_BYTES:
                too_long = (block.ends - block.starts) > MAX_LINE_BYTES
                for i in np.flatnonzero(too_long):
                    s0 = int(block.starts[i])
                    prefix = block.data[s0 : s0 + RAW_PREFIX_BYTES].decode(
                        "utf-8", errors="replace"
                    )
                    length = int(block.ends[i] - block.starts[i])
                    overlong.append((int(block.line_no[i]), prefix, length))
                block = block.subset(np.flatnonzero(~too_long))
            if skip_lines:
                overlong = [o for o in overlong if o[0] > skip_lines]
                if len(block):
                    keep = block.line_no > skip_lines
                    if not keep.all():
                        block = block.subset(np.flatnonzero(keep))
            if not estimated and len(block):
                mean_len = max(1.0, len(body) / max(1, body.count(b"\n")))
                block_bytes = int(
                    min(_BLOCK_MAX_BYTES, max(_BLOCK_MIN_BYTES, mean_len * chunk_rows))
                )
                estimated = True
            if len(block) or overlong or (eof and held):
                block.overlong, overlong = overlong, []
                block.held = held if eof else 0
                yield block
            if eof:
                break


# --------------------------------------------------------------------------------------------
# Values


_NONFINITE = re.compile(r"^\s*[+-]?(nan|inf|infinity)\s*$", re.IGNORECASE)


def nonfinite_text(values: pd.Series) -> np.ndarray:
    """Mask of strings that spell NaN or infinity (rejected, not read as numbers)."""
    s = values.astype("string")
    return s.str.match(_NONFINITE.pattern, case=False).fillna(False).to_numpy(dtype=bool)


def to_float(
    values: pd.Series, field: str, *, required: bool = True, decimal: str = "."
) -> tuple[np.ndarray, np.ndarray, list[str | None]]:
    """Parse text to float64 [unit of the field], vectorised.

    Returns
    -------
    value : numpy.ndarray
        float64, NaN where empty or bad.
    bad : numpy.ndarray
        bool mask of rows to reject (non-numeric, NaN/inf text, or empty when ``required``).
    reasons : list of str or None
        Reason per row (``None`` where the value is fine).
    """
    if isinstance(values, (pa.Array, pa.ChunkedArray)):
        if pa.types.is_floating(values.type) or pa.types.is_integer(values.type):
            values = pd.Series(values.to_numpy(zero_copy_only=False), dtype=np.float64)
        elif decimal == ".":
            fast = _try_cast(values, pa.float64())
            if fast is None:
                values = pd.Series(values.to_pandas(), dtype=object)
            else:
                v = np.asarray(fast.to_numpy(zero_copy_only=False), dtype=np.float64)
                if np.isfinite(v).all():
                    return v, np.zeros(len(v), dtype=bool), [None] * len(v)
                values = pd.Series(values.to_pandas(), dtype=object)
        else:
            values = pd.Series(values.to_pandas(), dtype=object)
    if values.dtype.kind in "fiu":
        value = values.to_numpy(dtype=np.float64)
        finite = np.isfinite(value)
        empty = np.isnan(value)
        bad = ~finite & ~empty if not required else ~finite
        reasons: list[str | None] = [None] * len(value)
        for i in np.flatnonzero(bad):
            v = value[i]
            reasons[i] = (
                f"field '{field}': empty or missing"
                if np.isnan(v)
                else f"field '{field}': '{v}' is not finite"
            )
        return np.where(finite, value, np.nan), bad, reasons
    s = values.astype("string").str.strip()
    if decimal != ".":
        s = s.str.replace(".", "", regex=False).str.replace(decimal, ".", regex=False)
    empty = (s.isna() | (s == "")).to_numpy(dtype=bool)
    num = pd.to_numeric(s.where(~pd.Series(empty, index=s.index)), errors="coerce")
    value = num.to_numpy(dtype=np.float64, na_value=np.nan)
    nonfinite = nonfinite_text(s)
    unparsed = np.isnan(value) & ~empty
    bad = unparsed | nonfinite
    if required:
        bad = bad | empty
    value = np.where(bad, np.nan, value)
    reasons = [None] * len(value)
    raw = values.to_numpy(dtype=object)
    for i in np.flatnonzero(bad):
        if empty[i]:
            reasons[i] = f"field '{field}': empty or missing"
        elif nonfinite[i]:
            reasons[i] = f"field '{field}': '{raw[i]}' is not a finite number"
        else:
            reasons[i] = f"field '{field}': '{raw[i]}' is not a number"
    return value, bad, reasons


#: Unix epoch stamps: the unit is told by the magnitude of the number [s]: below 1e11 seconds
#: (up to year 5138), below 1e14 milliseconds (Node-RED, JavaScript ``Date.now()``), below 1e17
#: microseconds; larger values are rejected.
EPOCH_UNITS = ((1e11, 1e9, "s"), (1e14, 1e6, "ms"), (1e17, 1e3, "us"))


def epoch_to_utc(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unix epoch numbers in s, ms or us (told by magnitude, :data:`EPOCH_UNITS`) to UTC.

    Returns
    -------
    ts : numpy.ndarray
        datetime64[ns] (UTC, naive form), NaT where bad.
    bad : numpy.ndarray
        Mask of values that are not finite or too large for any of the units.
    """
    v = np.asarray(values, dtype=np.float64)
    mag = np.abs(v)
    factor = np.zeros(len(v), dtype=np.int64)
    for limit, f, _unit in reversed(EPOCH_UNITS):
        factor[mag < limit] = int(f)
    ok = np.isfinite(v) & (factor > 0)
    vv = np.where(ok, v, 0.0)
    whole = np.floor(vv)
    # integer part exactly, fraction rounded to the nanosecond (float64 cannot hold ns epochs)
    ns = whole.astype(np.int64) * factor + np.round((vv - whole) * factor).astype(np.int64)
    out = ns.view("datetime64[ns]").copy()
    out[~ok] = np.datetime64("NaT")
    return out, ~ok


_OFFSET_RE = r"(?:[zZ]|[+-]\d\d(?::?\d\d)?)$"
_EPOCH_RE = r"^[+-]?\d+(?:\.\d*)?(?:[eE][+-]?\d+)?$"


def _try_cast(values: pa.Array, typ: pa.DataType) -> pa.Array | None:
    """``pc.cast`` or None when it fails (probing a small slice first: failing casts are slow)."""
    try:
        pc.cast(values.slice(0, 64), typ)
        return pc.cast(values, typ)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None


def _fast_times(
    values: pa.Array, field: str, fmt: str | None, index: pd.RangeIndex
) -> tuple[pd.Series, pd.Series, np.ndarray, list[str | None]] | None:
    """Vectorised parse when every non-null stamp has the same form; None if not."""
    n = len(values)
    null = values.is_null().to_numpy(zero_copy_only=False)
    reasons: list[str | None] = [None] * n
    for i in np.flatnonzero(null):
        reasons[i] = f"field '{field}': empty or missing"
    aware = pd.Series(pd.NaT, index=index, dtype="datetime64[ns, UTC]")
    naive = pd.Series(pd.NaT, index=index, dtype="datetime64[ns]")
    if fmt is None:
        ep_arr = _try_cast(values, pa.float64())
        if ep_arr is not None:
            ep = np.asarray(ep_arr.to_numpy(zero_copy_only=False), dtype=np.float64)
            vals, bad_ep = epoch_to_utc(np.where(null, 0.0, ep))
            if not (bad_ep & ~null).any():
                vals[null] = np.datetime64("NaT")
                aware = pd.Series(vals, index=index).dt.tz_localize("UTC")
                return aware, naive, null.copy(), reasons
        for typ in (pa.timestamp("ns", "UTC"), pa.timestamp("ns")):
            cast = _try_cast(values, typ)
            if cast is None:
                continue
            vals = cast.cast(pa.int64()).fill_null(np.iinfo(np.int64).min).to_numpy()
            series = pd.Series(vals.view("datetime64[ns]"), index=index)
            if typ.tz:
                return series.dt.tz_localize("UTC"), naive, null.copy(), reasons
            return aware, series, null.copy(), reasons
    return None


def parse_time_strings(
    values: pd.Series, field: str, *, fmt: str | None = None
) -> tuple[pd.Series, pd.Series, np.ndarray, list[str | None]]:
    """Parse stamps that are ISO-8601 (with or without offset), unix epoch seconds, or ``fmt``.

    Returns
    -------
    aware : pandas.Series
        datetime64[ns, UTC]; NaT where the stamp is naive or bad.
    naive : pandas.Series
        datetime64[ns] wall-clock time for naive stamps (to be localised), NaT elsewhere.
    bad : numpy.ndarray
        Mask of unparseable or empty stamps.
    reasons : list of str or None
    """
    n = len(values)
    index = pd.RangeIndex(n)
    aware = pd.Series(pd.NaT, index=index, dtype="datetime64[ns, UTC]")
    naive = pd.Series(pd.NaT, index=index, dtype="datetime64[ns]")
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if isinstance(values, pa.Array):
        if pa.types.is_string(values.type) or pa.types.is_large_string(values.type):
            fast = _fast_times(values, field, fmt, index) if n else None
            if fast is not None:
                return fast
            values = pd.Series(values.to_pandas(), dtype=object)
        else:
            values = pd.Series(values.to_numpy(zero_copy_only=False))
    if values.dtype.kind in "fiu":
        v = values.to_numpy(dtype=np.float64)
        vals, bad = epoch_to_utc(v)
        aware = pd.Series(vals, index=index).dt.tz_localize("UTC")
        reasons = [None if not b else f"field '{field}': empty or not a time" for b in bad]
        return aware, naive, bad, reasons
    s = values.astype("string").str.strip().reset_index(drop=True)
    empty = (s.isna() | (s == "")).to_numpy(dtype=bool)
    filled = s.fillna("")
    if fmt:
        has_offset = np.zeros(n, dtype=bool)
        if "%z" in fmt or "%Z" in fmt:
            parsed = pd.to_datetime(filled, format=fmt, errors="coerce", utc=True)
            aware = parsed.astype("datetime64[ns, UTC]")
        else:
            naive = pd.to_datetime(filled, format=fmt, errors="coerce").astype("datetime64[ns]")
        ok = (aware.notna() | naive.notna()).to_numpy()
    else:
        is_epoch = filled.str.match(_EPOCH_RE).fillna(False).to_numpy(dtype=bool)
        has_offset = filled.str.contains(_OFFSET_RE, regex=True).fillna(False).to_numpy(dtype=bool)
        has_offset &= ~is_epoch
        aw = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")  # UTC, naive form
        nv = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")
        if is_epoch.any():
            ep = pd.to_numeric(filled[is_epoch], errors="coerce").to_numpy(dtype=np.float64)
            aw[is_epoch] = epoch_to_utc(ep)[0]
        if has_offset.any():
            parsed = pd.to_datetime(filled[has_offset], format="ISO8601", errors="coerce", utc=True)
            aw[has_offset] = (
                pd.DatetimeIndex(parsed)
                .tz_convert("UTC")
                .tz_localize(None)
                .to_numpy("datetime64[ns]")
            )
        rest = ~has_offset & ~is_epoch & ~empty
        if rest.any():
            parsed = pd.to_datetime(filled[rest], format="ISO8601", errors="coerce")
            if getattr(parsed.dt, "tz", None) is not None:
                parsed = parsed.dt.tz_convert("UTC").dt.tz_localize(None)
            nv[rest] = parsed.to_numpy(dtype="datetime64[ns]")
        aware = pd.Series(aw, index=index).dt.tz_localize("UTC")
        naive = pd.Series(nv, index=index)
        ok = (aware.notna() | naive.notna()).to_numpy()
    bad = ~ok
    raw = values.to_numpy(dtype=object)
    reasons = [None] * n
    for i in np.flatnonzero(bad):
        if empty[i]:
            reasons[i] = f"field '{field}': empty or missing"
        else:
            reasons[i] = f"field '{field}': '{raw[i]}' is not a time"
    return aware, naive, bad, reasons


# --------------------------------------------------------------------------------------------
# Time zones


def resolve_tz(ctx: Any, system_id: str | None, *, default: str | None = None) -> str | None:
    """Zone for naive/local stamps: ``ctx.tz``, else the system's ``timezone``, else ``default``."""
    if ctx.tz:
        return str(ctx.tz)
    entry = ctx.systems.get(system_id) if system_id is not None else None
    if entry and entry.get("timezone"):
        return str(entry["timezone"])
    if ctx.options and ctx.options.get("timezone"):
        return str(ctx.options["timezone"])
    return default


class DstPairing:
    """Pairs the repeated wall times of the autumn DST change across a whole file.

    A wall time of the fall-back hour read once so far (first occurrence) is held back by the
    :class:`ChunkBuilder` as *pending* until a later chunk of the file repeats it (then it is a
    reading, in summer time, in that later chunk) or the file ends (then it is a reject: occurs
    once). Readers create one per file and yield :meth:`final_chunk` at the end.
    """

    def __init__(self) -> None:
        self.seen: dict[tuple[str, Any], int] = {}
        self.pending: np.ndarray | None = None  # mask over the rows of the last localize call
        self.reason_of: dict[int, str] = {}  # row of the last localize call -> reason if alone
        self.held: dict[tuple[str, Any], list[dict]] = {}  # key -> deferred rows
        self.released: list[dict] = []

    def begin(self) -> None:
        """Start a chunk."""
        self.pending = None
        self.reason_of = {}

    def release(self, keys: Sequence[tuple[str, Any]]) -> None:
        for k in keys:
            self.released.extend(self.held.pop(k, []))

    def final_chunk(self) -> Chunk | None:
        """The rows still pending at the end of the file, as rejects (occur once)."""
        rows = [r for rs in self.held.values() for r in rs]
        self.held = {}
        if not rows:
            return None
        rows.sort(key=lambda r: r["source_row"])
        rejects = make_rejects(
            [r["source_row"] for r in rows],
            [r["raw"] for r in rows],
            [r["reason"] for r in rows],
            [r["system_id"] for r in rows],
        )
        return Chunk(readings=empty_readings(), rejects=rejects, rows_read=len(rows))


def localize(
    naive: pd.Series,
    tz: str,
    order: np.ndarray | pd.Series | None = None,
    *,
    groups: np.ndarray | pd.Series | None = None,
    pairing: DstPairing | None = None,
) -> tuple[pd.Series, np.ndarray, list[str | None]]:
    """Turn wall-clock stamps of zone ``tz`` into UTC, applying the DST rules of mpvbench.

    Parameters
    ----------
    naive : pandas.Series
        datetime64[ns] wall-clock stamps (NaT allowed: passed through, not rejected here).
    tz : str
        IANA zone (``Europe/Berlin``) or fixed offset zone (``Etc/GMT-1`` = UTC+01:00).
    order : array-like of int, optional
        File order of the rows (e.g. their line numbers); default: the order of ``naive``.
    groups : array-like, optional
        Rows of different groups (systems, devices) are treated independently for ambiguity.
    pairing : DstPairing, optional
        State of the whole file: occurrences of ambiguous wall times in earlier chunks. With it,
        a first occurrence not yet repeated is *pending* (``pairing.pending`` marks it; its
        ``ts`` is the summer-time reading) instead of rejected, until a later chunk repeats it
        or the file ends.

    Returns
    -------
    ts : pandas.Series
        datetime64[ns, UTC], NaT for rejected rows.
    reject : numpy.ndarray
        Mask of rows whose local time does not exist or is ambiguous.
    reasons : list of str or None

    Notes
    -----
    * A local time in the spring-forward gap does not exist: rejected.
    * A local time in the fall-back hour is ambiguous. When the same wall time occurs at least
      twice (within the same group; within these rows, or with ``pairing`` within the whole
      file), the first occurrence in file order
      is read as daylight-saving (summer) time and the later ones as standard time. A wall time
      that occurs once is rejected as ambiguous.
    """
    naive = pd.Series(naive).reset_index(drop=True).astype("datetime64[ns]")
    n = len(naive)
    if pairing is not None:
        pairing.pending, pairing.reason_of = np.zeros(n, dtype=bool), {}
    try:
        loc_dst = naive.dt.tz_localize(tz, ambiguous=np.ones(n, dtype=bool), nonexistent="NaT")
    except Exception as exc:  # unknown zone name
        raise IngestError(f"unknown time zone {tz!r}: {exc}") from exc
    present = naive.notna().to_numpy()
    nonexistent = loc_dst.isna().to_numpy() & present
    loc_std = naive.dt.tz_localize(tz, ambiguous=np.zeros(n, dtype=bool), nonexistent="NaT")
    ambiguous = (loc_dst != loc_std).to_numpy() & present & ~nonexistent
    is_dst = np.ones(n, dtype=bool)
    reject = nonexistent.copy()
    reasons: list[str | None] = [None] * n
    for i in np.flatnonzero(nonexistent):
        reasons[i] = f"time {naive.iloc[i]} does not exist in {tz} (daylight-saving gap)"
    if ambiguous.any():
        idx = np.flatnonzero(ambiguous)
        frame = pd.DataFrame(
            {
                "pos": idx,
                "wall": naive.to_numpy()[idx],
                "order": (np.asarray(order)[idx] if order is not None else idx),
                "group": (np.asarray(groups, dtype=object)[idx] if groups is not None else ""),
            }
        )
        frame["group"] = frame["group"].astype(str)
        frame = frame.sort_values(["group", "wall", "order"], kind="stable")
        keys = frame[["group", "wall"]]
        rank = frame.groupby(["group", "wall"], sort=False).cumcount().to_numpy()
        count = keys.groupby(["group", "wall"], sort=False)["wall"].transform("size").to_numpy()
        pos = frame["pos"].to_numpy()
        if pairing is not None:
            key_list = list(zip(frame["group"], frame["wall"]))
            prior = np.array([pairing.seen.get(k, 0) for k in key_list], dtype=np.int64)
            for k in dict.fromkeys(key_list):
                pairing.seen[k] = pairing.seen.get(k, 0) + int(count[key_list.index(k)])
            later = (rank + prior) > 0
            pairing.release([k for k, lt, r in zip(key_list, later, rank) if lt and r == 0])
            first_alone = ~later & (count == 1)
            pending = np.zeros(n, dtype=bool)
            pending[pos[first_alone]] = True
            pairing.pending = pending
            for i, k in zip(pos[first_alone], [kk for kk, a in zip(key_list, first_alone) if a]):
                pairing.reason_of[int(i)] = (
                    f"ambiguous local time {naive.iloc[i]} in {tz} (occurs once, cannot tell DST)",
                    tuple(k),
                )
            is_dst[pos[later]] = False
            ts = naive.dt.tz_localize(tz, ambiguous=is_dst, nonexistent="NaT").dt.tz_convert("UTC")
            ts = ts.astype("datetime64[ns, UTC]")
            ts[reject] = pd.NaT
            return ts, reject, reasons
        single = pos[count == 1]
        reject[single] = True
        for i in single:
            reasons[i] = (
                f"ambiguous local time {naive.iloc[i]} in {tz} (occurs once, cannot tell DST)"
            )
        later = pos[(count > 1) & (rank > 0)]
        is_dst[later] = False
    ts = naive.dt.tz_localize(tz, ambiguous=is_dst, nonexistent="NaT").dt.tz_convert("UTC")
    ts = ts.astype("datetime64[ns, UTC]")
    ts[reject] = pd.NaT
    return ts, reject, reasons


# --------------------------------------------------------------------------------------------
# Systems and device ids


def _norm_device(device: str) -> str:
    return str(device).strip().lower()


def device_map(systems: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """``{normalised device id: system_id}`` from the ``device_ids`` lists of systems.toml."""
    out: dict[str, str] = {}
    for system_id, entry in systems.items():
        for dev in entry.get("device_ids", ()) or ():
            out.setdefault(_norm_device(dev), system_id)
    return out


def map_devices(
    devices: pd.Series | None, ctx: Any, path: Path, *, n: int | None = None, first: bool = True
) -> tuple[np.ndarray, np.ndarray, list[str | None]]:
    """System of each row: ``ctx.system_id`` if given, else the row's device id via device_ids.

    Parameters
    ----------
    devices : pandas.Series or None
        Device id per row (None/NaN where a row names none).
    n : int, optional
        Number of rows when ``devices`` is None.
    first : bool
        True for the first chunk of a file that has parsed rows: if none of them names a device
        (and the file has no system), the file as a whole has no system.

    Returns
    -------
    system_id : numpy.ndarray of object
    bad : numpy.ndarray of bool
        Rows whose system cannot be determined.
    reasons : list of str or None

    Raises
    ------
    IngestError
        When ``ctx.system_id`` is None and either systems.toml lists no device ids at all, or the
        file's first rows name no device.
    """
    if devices is not None:
        n = len(devices)
        if devices.isna().all():
            devices = None
    n = int(n or 0)
    if ctx.system_id is not None:
        # The file's system (systems.toml 'files' or raw/<system_id>/) wins over device ids.
        return np.full(n, ctx.system_id, dtype=object), np.zeros(n, dtype=bool), [None] * n
    dmap = device_map(ctx.systems)
    if not dmap or (devices is None and first and n > 0):
        raise IngestError(
            f"{path}: no system for this file: it matches no 'files' pattern in systems.toml, is not "
            "under raw/<system_id>/, and "
            + ("no system lists device_ids" if not dmap else "its rows name no device id")
        )
    if devices is None:
        devices = pd.Series([None] * n, dtype=object)
    raw = devices.to_numpy(dtype=object)
    norm = pd.Series(raw).astype("string").str.strip().str.lower()
    mapped = norm.map(dmap).to_numpy(dtype=object)
    bad = pd.isna(mapped)
    reasons: list[str | None] = [None] * n
    for i in np.flatnonzero(bad):
        if pd.isna(raw[i]) or str(raw[i]).strip() == "":
            reasons[i] = "no system: the row names no device id and the file matches no system"
        else:
            reasons[i] = f"no system for device '{raw[i]}' (add it to systems.toml device_ids)"
    mapped = np.where(bad, None, mapped)
    return mapped, bad, reasons


# --------------------------------------------------------------------------------------------
# Frames


def empty_readings() -> pd.DataFrame:
    """A readings frame with no rows and the reader columns' dtypes."""
    return make_readings(
        system_id=np.array([], dtype=object),
        ts=pd.Series([], dtype="datetime64[ns, UTC]"),
        p_w=np.array([], dtype=np.float64),
        source_row=np.array([], dtype=np.int64),
    )


def empty_rejects() -> pd.DataFrame:
    """A rejects frame with no rows."""
    return make_rejects([], [], [], [])


def make_readings(
    *,
    system_id: Any,
    ts: Any,
    p_w: Any,
    source_row: Any,
    e_wh: Any = None,
    temp_c: Any = None,
    interval_s: Any = None,
) -> pd.DataFrame:
    """Assemble a readings frame in ``READER_COLUMNS`` order with the contract's dtypes."""
    p = np.asarray(p_w, dtype=np.float64)
    n = len(p)

    def _col(v: Any) -> np.ndarray:
        if v is None:
            return np.full(n, np.nan)
        if np.isscalar(v):
            return np.full(n, float(v))
        return np.asarray(v, dtype=np.float64)

    sid = np.asarray(system_id, dtype=object)
    if sid.ndim == 0:
        sid = np.full(n, sid.item(), dtype=object)
    if isinstance(ts, pd.Series) and str(ts.dtype) == "datetime64[ns, UTC]":
        ts_col = ts.reset_index(drop=True)
    elif n:
        ts_col = pd.Series(pd.DatetimeIndex(ts).tz_convert("UTC"), dtype="datetime64[ns, UTC]")
    else:
        ts_col = pd.Series([], dtype="datetime64[ns, UTC]")
    cols = {
        "system_id": pd.Series(sid, dtype=object),
        "ts": ts_col,
        "p_w": p,
        "e_wh": _col(e_wh),
        "temp_c": _col(temp_c),
        "interval_s": _col(interval_s),
        "source_row": np.asarray(source_row, dtype=np.int64),
    }
    # Built in READER_COLUMNS order, without a reindexing copy.
    return pd.DataFrame({c: cols[c] for c in READER_COLUMNS}, copy=False)


def make_rejects(source_row: Any, raw: Any, reason: Any, system_id: Any) -> pd.DataFrame:
    """Assemble a rejects frame (``source_row`` int64, ``raw``, ``reason``, ``system_id``)."""
    return pd.DataFrame(
        {
            "source_row": np.asarray(source_row, dtype=np.int64),
            "raw": pd.Series(list(raw), dtype=object),
            "reason": pd.Series(list(reason), dtype=object),
            "system_id": pd.Series(list(system_id), dtype=object),
        }
    )


def combine_reasons(
    *pairs: tuple[np.ndarray, list[str | None]],
) -> tuple[np.ndarray, list[str | None]]:
    """Combine several (mask, reasons) pairs: the first reason of a row wins."""
    n = len(pairs[0][0])
    bad = np.zeros(n, dtype=bool)
    reasons: list[str | None] = [None] * n
    for mask, rs in pairs:
        for i in np.flatnonzero(mask & ~bad):
            reasons[i] = rs[i]
        bad |= mask
    return bad, reasons


# --------------------------------------------------------------------------------------------
# CSV blocks


def split_header(path: Path, *, delimiter: str = ",", skip_lines: int = 0) -> tuple[list[str], int]:
    """Column names of a delimited file and the physical line number of its header line.

    The header is the first non-blank line after ``skip_lines``.
    """
    import csv

    for block in iter_line_blocks(path, chunk_rows=64, skip_lines=skip_lines):
        if block.overlong and (not len(block) or block.overlong[0][0] < block.line_no[0]):
            raise IngestError(f"{path}: header line {overlong_reason(block.overlong[0][2])}")
        if not len(block):
            if block.held:
                raise IngestError(
                    f"{path}: the header line is not terminated yet (the file is still being "
                    "written?)"
                )
            continue
        text = block.text(0)
        try:
            names = next(csv.reader([text.replace("\r", "")], delimiter=delimiter))
        except (csv.Error, StopIteration) as exc:
            raise IngestError(f"{path}: unreadable header line: {exc}") from exc
        return [n.strip() for n in names], int(block.line_no[0])
    raise IngestError(f"{path}: the file is empty (no header line)")


def read_csv_block(
    block: LineBlock,
    names: Sequence[str],
    *,
    delimiter: str = ",",
    columns: Sequence[str] | None = None,
) -> tuple[pa.Table, np.ndarray, np.ndarray, list[str]]:
    """Parse a block of CSV lines (no header) with every column as text.

    Returns
    -------
    table : pyarrow.Table
        One row per well-formed line, columns ``columns`` (default all ``names``) as strings.
    good : numpy.ndarray
        Positions (into ``block``) of the lines in ``table``.
    bad : numpy.ndarray, reasons : list of str
        Positions of the lines with the wrong number of fields, and why.
    """
    if len(block) == 0:
        empty = pa.table({n: pa.array([], pa.string()) for n in (columns or names)})
        return empty, np.array([], dtype=np.int64), np.array([], dtype=np.int64), []
    if b"\r" in block.data:
        # A carriage return inside a line would end the row for the CSV parser: reject the line.
        has_cr = np.array(
            [b"\r" in block.data[block.starts[i] : block.ends[i]] for i in range(len(block))]
        )
        keep = np.flatnonzero(~has_cr)
        table, good, bad, reasons = read_csv_block(
            block.subset(keep), names, delimiter=delimiter, columns=columns
        )
        cr_pos = np.flatnonzero(has_cr)
        all_bad = np.concatenate([keep[bad], cr_pos])
        all_reasons = reasons + ["stray carriage return inside the line"] * len(cr_pos)
        order = np.argsort(all_bad, kind="stable")
        return table, keep[good], all_bad[order], [all_reasons[i] for i in order]
    odd = _odd_quotes(block)
    if odd.any():
        # An unbalanced quote would swallow the following lines into one field: reject the line.
        keep = np.flatnonzero(~odd)
        table, good, bad, reasons = read_csv_block(
            block.subset(keep), names, delimiter=delimiter, columns=columns
        )
        q_pos = np.flatnonzero(odd)
        all_bad = np.concatenate([keep[bad], q_pos])
        all_reasons = reasons + ["unbalanced quote (odd number of '\"' in the line)"] * len(q_pos)
        order = np.argsort(all_bad, kind="stable")
        return table, keep[good], all_bad[order], [all_reasons[i] for i in order]
    import pyarrow.csv as pacsv

    invalid: list[tuple[int, str]] = []

    def _handler(row: Any) -> str:
        if row.number is not None:
            invalid.append(
                (
                    int(row.number) - 1,
                    f"expected {row.expected_columns} fields, found {row.actual_columns}",
                )
            )
        return "skip"

    table = pacsv.read_csv(
        io.BytesIO(block.data),
        read_options=pacsv.ReadOptions(column_names=list(names), use_threads=False),
        parse_options=pacsv.ParseOptions(delimiter=delimiter, invalid_row_handler=_handler),
        convert_options=pacsv.ConvertOptions(
            column_types={n: pa.string() for n in (columns or names)},
            strings_can_be_null=False,
            include_columns=list(columns) if columns else None,
        ),
    )
    if not invalid:
        good = np.arange(len(block), dtype=np.int64)
        bad = np.array([], dtype=np.int64)
        reasons: list[str] = []
    else:
        bad = np.array([i for i, _ in invalid], dtype=np.int64)
        reasons = [r for _, r in invalid]
        mask = np.ones(len(block), dtype=bool)
        mask[bad] = False
        good = np.flatnonzero(mask)
    if table.num_rows != len(good):
        return _read_csv_lines(block, names, delimiter=delimiter, columns=columns)
    return table, good, bad, reasons


def _odd_quotes(block: LineBlock) -> np.ndarray:
    """Mask of the lines of a block with an odd number of ``"`` (an unbalanced quote)."""
    out = np.zeros(len(block), dtype=bool)
    if b'"' not in block.data:
        return out
    quotes = np.flatnonzero(np.frombuffer(block.data, dtype=np.uint8) == 34)
    line = np.searchsorted(block.ends, quotes)  # the line each quote is on
    counts = np.bincount(line, minlength=len(block))[: len(block)]
    return (counts % 2).astype(bool)


def _read_csv_lines(
    block: LineBlock, names: Sequence[str], *, delimiter: str, columns: Sequence[str] | None
) -> tuple[pa.Table, np.ndarray, np.ndarray, list[str]]:
    """Slow path: parse each line on its own (Python csv), when the block parser is confused."""
    import csv

    cols = list(columns or names)
    idx = [list(names).index(c) for c in cols]
    out: dict[str, list[str]] = {c: [] for c in cols}
    good: list[int] = []
    bad: list[int] = []
    reasons: list[str] = []
    for i in range(len(block)):
        try:
            rows = list(csv.reader([block.text(i)], delimiter=delimiter, strict=True))
        except csv.Error as exc:
            bad.append(i)
            reasons.append(f"malformed CSV line: {exc}")
            continue
        fields = rows[0] if rows else []
        if len(fields) != len(names):
            bad.append(i)
            reasons.append(f"expected {len(names)} fields, found {len(fields)}")
            continue
        for c, k in zip(cols, idx):
            out[c].append(fields[k])
        good.append(i)
    table = pa.table({c: pa.array(out[c], pa.string()) for c in cols})
    return table, np.asarray(good, dtype=np.int64), np.asarray(bad, dtype=np.int64), reasons


# --------------------------------------------------------------------------------------------
# Building chunks


class ChunkBuilder:
    """Collect per-row failures of one block and assemble the :class:`Chunk`.

    Rows are addressed by position ``pos`` in the block; ``rows`` are the positions that reached
    field parsing (structurally sound lines). A row's first failure reason wins.
    """

    def __init__(self, block: LineBlock, rows: np.ndarray, system_id: str | None = None):
        self.block = block
        self.default_system = system_id
        self.rows = np.asarray(rows, dtype=np.int64)
        self.bad = np.zeros(len(self.rows), dtype=bool)
        self.reasons: list[str | None] = [None] * len(self.rows)
        self.system_id = np.full(len(self.rows), None, dtype=object)
        self._extra_pos: list[int] = []
        self._extra_reason: list[str] = []
        self._extra_system: list[Any] = []
        self.rows_skipped = 0
        #: DST pairing state of the file (see DstPairing), or None.
        self.pairing: DstPairing | None = None

    def skip_lines(self, pos: Sequence[int] | np.ndarray) -> None:
        """Count lines that the reader recognises as not-data by a documented rule (skipped)."""
        self.rows_skipped += len(pos)

    def reject_lines(self, pos: Sequence[int] | np.ndarray, reasons: Sequence[str]) -> None:
        """Reject lines that never reached field parsing (wrong field count, bad JSON...)."""
        self._extra_pos.extend(int(p) for p in pos)
        self._extra_reason.extend(reasons)
        self._extra_system.extend([self.default_system] * len(reasons))

    def _defer(self, pending: np.ndarray, columns: dict[str, Any]) -> None:
        """Hand rows with a not-yet-repeated ambiguous wall time to the file's DstPairing."""
        pairing = self.pairing
        assert pairing is not None
        idx = np.flatnonzero(pending)
        cols = {}
        for key, val in columns.items():
            if val is None or np.isscalar(val):
                cols[key] = np.full(len(self.rows), np.nan if val is None else val)
            elif isinstance(val, pd.Series):
                cols[key] = val.reset_index(drop=True).to_numpy()
            else:
                cols[key] = np.asarray(val)
        frame = make_readings(
            system_id=self.system_id[idx],
            source_row=self.block.line_no[self.rows[idx]],
            **{k: (pd.Series(v[idx]) if k == "ts" else v[idx]) for k, v in cols.items()},
        )
        for j, i in enumerate(idx):
            reading = frame.iloc[j].to_dict()
            reason, key = pairing.reason_of[int(i)]
            row = {
                "reading": reading,
                "source_row": int(reading["source_row"]),
                "raw": self.block.text(int(self.rows[i])),
                "reason": reason,
                "system_id": self.system_id[i],
            }
            pairing.held.setdefault(key, []).append(row)

    def fail(self, mask: np.ndarray, reasons: Sequence[str | None]) -> None:
        """Mark rows (aligned with ``rows``) as rejected with their reasons."""
        mask = np.asarray(mask, dtype=bool)
        for i in np.flatnonzero(mask & ~self.bad):
            self.reasons[i] = reasons[i] or "unreadable row"
        self.bad |= mask

    def build(self, **columns: Any) -> Chunk:
        """Chunk with readings = good rows (``columns`` aligned with ``rows``) and all rejects."""
        from mpvbench.ingest._types import Chunk

        pairing = self.pairing
        pending = None
        if (
            pairing is not None
            and pairing.pending is not None
            and len(pairing.pending) == len(self.rows)
            and pairing.pending.any()
        ):
            pending = np.asarray(pairing.pending, dtype=bool) & ~self.bad
        ok = ~self.bad if pending is None else ~self.bad & ~pending
        if pending is not None and pending.any():
            self._defer(pending, columns)
        all_ok = bool(ok.all())
        cols = {}
        for key, val in columns.items():
            if val is None or np.isscalar(val) or all_ok:
                cols[key] = val
            elif isinstance(val, pd.Series):
                cols[key] = val.reset_index(drop=True)[ok]
            else:
                cols[key] = np.asarray(val)[ok]
        if all_ok:
            sid, rows = self.system_id, self.block.line_no[self.rows]
        else:
            sid, rows = self.system_id[ok], self.block.line_no[self.rows[ok]]
        readings = make_readings(system_id=sid, source_row=rows, **cols)
        if pairing is not None and pairing.released:
            extra = pd.DataFrame([r["reading"] for r in pairing.released])[readings.columns]
            extra["ts"] = extra["ts"].astype("datetime64[ns, UTC]")
            pairing.released = []
            readings = pd.concat([readings, extra], ignore_index=True).astype(readings.dtypes)
        bad_idx = np.flatnonzero(self.bad)
        pos = np.concatenate([self.rows[bad_idx], np.asarray(self._extra_pos, dtype=np.int64)])
        reasons = [self.reasons[i] for i in bad_idx] + self._extra_reason
        systems = list(self.system_id[bad_idx]) + self._extra_system
        rows = list(self.block.line_no[pos])
        texts = self.block.texts(pos)
        for line_no, prefix, length in self.block.overlong:
            rows.append(line_no)
            texts.append(prefix)
            reasons.append(overlong_reason(length))
            systems.append(self.default_system)
        order = np.argsort(np.asarray(rows, dtype=np.int64), kind="stable")
        rejects = make_rejects(
            np.asarray(rows, dtype=np.int64)[order],
            [texts[i] for i in order],
            [reasons[i] for i in order],
            [systems[i] for i in order],
        )
        return Chunk(
            readings=readings,
            rejects=rejects,
            rows_read=len(readings) + len(rejects) + self.rows_skipped,
            rows_skipped=self.rows_skipped,
            rows_held=self.block.held,
        )


def localize_rows(
    aware: pd.Series,
    naive: pd.Series,
    system_id: np.ndarray,
    ctx: Any,
    path: Path,
    *,
    order: np.ndarray,
    default_tz: str | None = None,
    what: str = "local time stamps",
    pairing: DstPairing | None = None,
) -> tuple[pd.Series, np.ndarray, list[str | None]]:
    """UTC stamps for rows with aware stamps (as is) or naive ones (localised per system zone).

    With ``pairing`` (one per file), ``pairing.pending`` afterwards marks the rows whose
    ambiguous wall time is not yet repeated (see :class:`DstPairing`).

    Raises
    ------
    IngestError
        When naive stamps occur and no zone is known (``--tz``, systems.toml, or a default).
    """
    ts = aware.reset_index(drop=True).astype("datetime64[ns, UTC]")
    n = len(ts)
    bad = np.zeros(n, dtype=bool)
    reasons: list[str | None] = [None] * n
    naive = naive.reset_index(drop=True)
    need = naive.notna().to_numpy()
    pending = np.zeros(n, dtype=bool)
    alone: dict[int, str] = {}
    if pairing is not None:
        pairing.pending, pairing.reason_of = pending, alone
    if not need.any():
        return ts, bad, reasons
    sids = pd.Series(system_id, dtype=object).fillna("")
    for sid in pd.unique(sids[need]):
        rows = np.flatnonzero(need & (sids == sid).to_numpy())
        tz = resolve_tz(ctx, sid or None, default=default_tz)
        if tz is None:
            raise IngestError(
                f"{path}: {what} need a time zone for system '{sid or '?'}': pass --tz or set "
                "'timezone' for the system or its site in systems.toml"
            )
        loc, rej, rs = localize(
            naive.iloc[rows],
            tz,
            order=np.asarray(order)[rows],
            groups=np.full(len(rows), sid, dtype=object),
            pairing=pairing,
        )
        if pairing is not None and pairing.pending is not None:
            pending[rows[pairing.pending]] = True
            for j, why in pairing.reason_of.items():
                alone[int(rows[j])] = why
        vals = ts.dt.tz_localize(None).to_numpy()
        vals[rows] = loc.dt.tz_localize(None).to_numpy()
        ts = pd.Series(vals).dt.tz_localize("UTC")
        bad[rows] = rej
        for j, i in enumerate(rows):
            if rs[j] is not None:
                reasons[i] = rs[j]
    if pairing is not None:
        pairing.pending, pairing.reason_of = pending, alone
    return ts, bad, reasons


# --------------------------------------------------------------------------------------------
# JSON-lines blocks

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
