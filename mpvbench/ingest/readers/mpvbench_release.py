"""Reader of the MPVBench release's wide CSV files ``p_watt*.csv`` and ``t_celsius*.csv``.

Layout: column ``time`` (naive stamp, interval start of the mean), then one column per system
(``1a``, ``1b``, ``2a``, ``2b``, ``1c``). ``p_watt`` holds active power [W], ``t_celsius`` the plug
temperature [degC]. Rows may come in any order.

Accounting (one row = one cell = one line x one system column):

* ``p_watt*.csv``: ``rows_read`` = data lines x systems. A cell becomes a reading, or a reject
  (empty or non-numeric value, bad or non-existent/ambiguous time, malformed line); the raw text of
  a reject is the whole line. The temperature of the sibling ``t_celsius<same suffix>.csv`` is
  joined onto each reading with the same system, wall-clock time and occurrence (the n-th line with
  that time in one file pairs with the n-th in the other).
* ``t_celsius*.csv``: ``rows_read`` = data lines x systems; no readings are returned (temperature
  lives on the power readings). A cell joined onto an accepted power cell is accepted; a cell that
  is bad, or matches no accepted power cell, is a reject. So for both files
  ``accepted = rows_read - len(rejects)``.

A ``p_watt`` file without a sibling, in a zone of fixed offset, is streamed in blocks of
``ctx.chunk_rows`` lines; otherwise both files are loaded whole (the release's files are a few
MB). Chunks of at most ``ctx.chunk_rows`` cells are yielded: first the rejects in file order, then
the readings system by system (one system per chunk, lines in file order). A block whose stamps
are all naive ISO-8601 and whose cells are all finite numbers is converted by the CSV parser
straight to datetime64/float64 (:func:`_typed_block`); any other block is read cell by cell.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np
import pandas as pd
import pyarrow as pa

from mpvbench.errors import IngestError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.readers._common import (
    LineBlock,
    empty_readings,
    empty_rejects,
    iter_line_blocks,
    localize,
    make_readings,
    make_rejects,
    overlong_reason,
    parse_time_strings,
    read_csv_block,
    split_header,
    to_float,
)

__all__ = ["read_mpvbench", "DEFAULT_TZ", "VARIABLE_MAP"]

#: Default zone of the release's naive stamps: fixed UTC+01:00 (no DST), see docs/formats.md.
DEFAULT_TZ = "Etc/GMT-1"

#: File name prefix -> our column.
VARIABLE_MAP = {"p_watt": "p_w", "t_celsius": "temp_c"}

_NAME_RE = re.compile(r"^(p_watt|t_celsius)(.*?)\.csv(\.gz)?$", re.IGNORECASE)
_STEP_RE = re.compile(r"_(\d+)\s*(min|s|sec)\b", re.IGNORECASE)


@dataclass
class _Lines:
    """A wide file parsed line by line (cells are expanded per chunk, not held whole).

    Memory is a few arrays per line plus one float matrix (lines x systems); raw texts are kept
    only for lines with a rejected cell.
    """

    systems: list[str]
    line_no: np.ndarray  # per line, int64
    wall: np.ndarray  # per line, datetime64[ns] naive (NaT if bad)
    ts_ns: np.ndarray  # per line, int64 ns UTC (meaningless where line_bad)
    line_bad: np.ndarray  # per line bool (bad time, malformed, DST)
    values: np.ndarray  # lines x systems float64
    vbad: np.ndarray  # lines x systems bool
    line_reason: dict[int, str]  # line index -> reason
    cell_reason: dict[int, str]  # cell index -> reason (value failures)
    raw: dict[int, str]  # line index -> raw text, for lines with a rejected cell

    @functools.cached_property
    def occurrence(self) -> np.ndarray:
        """Per line: n-th line with this wall time (0-based), for the join of the two files."""
        return _occurrence(self.wall)

    @property
    def cell_bad(self) -> np.ndarray:
        """lines x systems mask of rejected cells."""
        return self.line_bad[:, None] | self.vbad

    def reason(self, cell: int) -> str:
        line = cell // max(1, len(self.systems))
        if self.line_bad[line]:
            return self.line_reason.get(line, "bad line")
        return self.cell_reason.get(cell, "bad value")

    def keys(self) -> pd.MultiIndex | pd.Index:
        """Per-line join key (wall time, occurrence)."""
        if not self.occurrence.any():
            return pd.Index(self.wall)
        return pd.MultiIndex.from_arrays([self.wall, self.occurrence])


def _split_name(path: Path) -> tuple[str, str, bool]:
    m = _NAME_RE.match(path.name)
    if not m:
        raise IngestError(f"{path}: not an MPVBench file (expected p_watt*.csv or t_celsius*.csv)")
    return m.group(1).lower(), m.group(2), bool(m.group(3))


def _sibling(path: Path) -> Path | None:
    kind, suffix, _gz = _split_name(path)
    other = "t_celsius" if kind == "p_watt" else "p_watt"
    for name in (f"{other}{suffix}.csv", f"{other}{suffix}.csv.gz"):
        cand = path.with_name(name)
        if cand.is_file():
            return cand
    return None


@dataclass
class _Block:
    """The lines of one block of a wide file (indexes in the dicts count from the block's start)."""

    wall: np.ndarray
    tbad: np.ndarray
    values: np.ndarray
    vbad: np.ndarray
    line_no: np.ndarray
    line_reason: dict[int, str]
    cell_reason: dict[int, str]
    raw: dict[int, str]


def _header(path: Path) -> tuple[list[str], list[str], int]:
    names, header_line = split_header(path)
    if not names or names[0].lower() != "time" or len(names) < 2:
        raise IngestError(f"{path}: header must be 'time' followed by one column per system")
    return names, names[1:], header_line


def _blocks(
    path: Path, tz: str, names: list[str], header_line: int, block_lines: int = 1_000_000
) -> Iterator[_Block]:
    """Parse a wide file block by block (a malformed overlong line is a line of its own)."""
    n_sys = len(names) - 1
    systems = names[1:]
    for block in iter_line_blocks(path, chunk_rows=block_lines, skip_lines=header_line):
        n = len(block)
        line_reason: dict[int, str] = {}
        cell_reason: dict[int, str] = {}
        raw: dict[int, str] = {}
        typed = _typed_block(block, names)
        if typed is not None:
            good, badpos, breasons, t_wall, t_vals = typed
            if len(good) == n:
                wall, vals = t_wall, t_vals
            else:
                wall = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")
                vals = np.full((n, n_sys), np.nan, order="F")
                wall[good], vals[good] = t_wall, t_vals
            tbad = np.ones(n, dtype=bool)
            tbad[good] = False
            vbad = np.zeros((n, n_sys), dtype=bool)
        else:
            table, good, badpos, breasons = read_csv_block(block, names)
            wall = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")
            tbad = np.ones(n, dtype=bool)
            vals = np.full((n, n_sys), np.nan, order="F")
            vbad = np.zeros((n, n_sys), dtype=bool)
        for p, r in zip(badpos, breasons):
            line_reason[int(p)] = f"malformed line: {r}"
        if typed is None and len(good):
            aware, naive, bad, reasons = parse_time_strings(table.column(0), "time")
            has_aware = aware.notna().to_numpy()
            naive_v = naive.to_numpy(dtype="datetime64[ns]").copy()
            if has_aware.any():  # stamps with an offset: keep the instant, as wall time in tz
                naive_v[has_aware] = (
                    aware[has_aware].dt.tz_convert(tz).dt.tz_localize(None).to_numpy()
                )
            wall[good] = naive_v
            tbad[good] = bad
            for j in np.flatnonzero(bad):
                line_reason[int(good[j])] = reasons[j] or "bad time"
            for k, sid in enumerate(systems):
                v, vb, rs = to_float(table.column(k + 1), sid)
                vals[good, k] = v
                vbad[good, k] = vb
                for j in np.flatnonzero(vb):
                    cell_reason[int(good[j]) * n_sys + k] = rs[j] or "bad value"
        rejected = tbad if typed is not None else tbad | vbad.any(axis=1)
        for i in np.flatnonzero(rejected):
            raw[int(i)] = block.text(int(i))
        line_no = block.line_no
        if block.overlong:  # one malformed line each, after the block's lines
            m = len(block.overlong)
            wall = np.concatenate([wall, np.full(m, np.datetime64("NaT"), "datetime64[ns]")])
            tbad = np.concatenate([tbad, np.ones(m, dtype=bool)])
            vals = np.vstack([vals, np.full((m, n_sys), np.nan)])
            vbad = np.vstack([vbad, np.zeros((m, n_sys), dtype=bool)])
            extra = np.array([o[0] for o in block.overlong], dtype=np.int64)
            line_no = np.concatenate([line_no, extra])
            for j, (_line_no, prefix, length) in enumerate(block.overlong):
                line_reason[n + j] = overlong_reason(length)
                raw[n + j] = prefix
        yield _Block(wall, tbad, vals, vbad, line_no, line_reason, cell_reason, raw)


def _typed_block(
    block: LineBlock, names: list[str]
) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray, np.ndarray] | None:
    """Fast parse of a block whose stamps are all naive ISO-8601 and whose cells are all finite
    numbers: the CSV parser converts them straight to datetime64 and float64.

    Returns ``(good, bad, reasons, wall, values)`` as :func:`read_csv_block` + the per-cell
    path would (``good`` lines; ``bad`` lines with the wrong number of fields, and why; the wall
    times and the ``len(good) x systems`` values [W] of the good lines, column-major), or None
    when any cell of the block needs the per-cell path (an empty, non-numeric or non-finite
    value, a stamp with an offset or not ISO-8601, an epoch stamp, a quote or a stray carriage
    return): that path then reads the whole block, with a reason per rejected cell.
    """
    n = len(block)
    if not n or len(set(names)) != len(names) or b"\r" in block.data or b'"' in block.data:
        return None
    first = block.text(0).split(",", 1)[0]
    try:  # all-digit stamps are epoch seconds on the per-cell path
        float(first)
        return None
    except ValueError:
        pass
    import pyarrow.csv as pacsv

    invalid: list[tuple[int, str]] = []
    unplaced: list[int] = []  # a bad row the parser cannot place: the per-cell path reads it

    def _handler(row: Any) -> str:
        if row.number is None:
            unplaced.append(1)
        else:
            found = f"expected {row.expected_columns} fields, found {row.actual_columns}"
            invalid.append((int(row.number) - 1, found))
        return "skip"

    types = {name: pa.float64() for name in names[1:]}
    types[names[0]] = pa.timestamp("ns")
    try:
        table = pacsv.read_csv(
            pa.py_buffer(block.data),
            read_options=pacsv.ReadOptions(column_names=list(names), use_threads=False),
            parse_options=pacsv.ParseOptions(invalid_row_handler=_handler),
            convert_options=pacsv.ConvertOptions(
                column_types=types,
                null_values=[],
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None
    if unplaced:
        return None
    invalid.sort()
    bad = np.array([i for i, _ in invalid], dtype=np.int64)
    if len(bad):
        mask = np.ones(n, dtype=bool)
        mask[bad] = False
        good = np.flatnonzero(mask)
    else:
        good = np.arange(n, dtype=np.int64)
    if table.num_rows != len(good):
        return None
    values = np.empty((len(good), len(names) - 1), order="F")
    for k, name in enumerate(names[1:]):
        values[:, k] = table.column(name).to_numpy()
    if not np.isfinite(values).all():
        return None
    wall = table.column(0).cast(pa.int64()).to_numpy().view("datetime64[ns]")
    return good, bad, [r for _, r in invalid], wall, values


def _lines(path: Path, tz: str, systems: list[str], blocks: list[_Block]) -> _Lines:
    """The lines of several blocks (in file order) as one :class:`_Lines`, in UTC."""
    n_sys = len(systems)
    line_reason: dict[int, str] = {}
    cell_reason: dict[int, str] = {}
    raw: dict[int, str] = {}
    offset = 0
    for b in blocks:
        line_reason.update((offset + i, r) for i, r in b.line_reason.items())
        cell_reason.update((offset * n_sys + c, r) for c, r in b.cell_reason.items())
        raw.update((offset + i, r) for i, r in b.raw.items())
        offset += len(b.line_no)
    if len(blocks) == 1:
        (b,) = blocks
        wall, tbad, vals, vbad, line_no = b.wall, b.tbad, b.values, b.vbad, b.line_no
    elif blocks:
        wall = np.concatenate([b.wall for b in blocks])
        tbad = np.concatenate([b.tbad for b in blocks])
        vals = np.vstack([b.values for b in blocks])
        vbad = np.vstack([b.vbad for b in blocks])
        line_no = np.concatenate([b.line_no for b in blocks])
    else:
        wall = np.array([], dtype="datetime64[ns]")
        tbad = np.array([], dtype=bool)
        vals = np.empty((0, n_sys))
        vbad = np.empty((0, n_sys), dtype=bool)
        line_no = np.array([], dtype=np.int64)
    ts_ns, lbad, lreasons = _to_utc(wall, tbad, tz, line_no)
    for i, why in lreasons.items():
        if not tbad[i]:
            line_reason[i] = why
            if i not in raw:
                raw[i] = _raw_text(path, int(line_no[i]))
    return _Lines(
        systems=systems,
        line_no=line_no,
        wall=wall,
        ts_ns=ts_ns,
        line_bad=tbad | lbad,
        values=vals,
        vbad=vbad,
        line_reason=line_reason,
        cell_reason=cell_reason,
        raw=raw,
    )


def _parse(path: Path, tz: str) -> _Lines:
    """A whole wide file (the DST rules and the join of the sibling file see every line)."""
    names, systems, header_line = _header(path)
    blocks = list(_blocks(path, tz, names, header_line))
    return _lines(path, tz, systems, blocks)


def _raw_text(path: Path, line_no: int) -> str:
    from mpvbench.ingest.readers._common import raw_lines

    return raw_lines(path, {line_no}).get(line_no, "")


def _occurrence(wall: np.ndarray) -> np.ndarray:
    """n-th line with the same wall time (0 for the first), in file order."""
    if len(wall) == 0:
        return np.array([], dtype=np.int64)
    as_int = wall.view(np.int64)
    order = np.argsort(as_int, kind="stable")
    sorted_w = as_int[order]
    if (np.diff(sorted_w) != 0).all():
        return np.zeros(len(wall), dtype=np.int64)
    return pd.Series(wall).groupby(wall, dropna=False).cumcount().to_numpy()


@functools.lru_cache(maxsize=16)
def _fixed_offset_s(tz: str) -> float | None:
    """UTC offset of a zone without DST or other changes since 1970 [s], else None."""
    try:
        zone = ZoneInfo(tz)
    except (ZoneInfoNotFoundError, ValueError):
        return None
    from datetime import datetime, timedelta

    offsets = {
        zone.utcoffset(datetime(1970, 1, 1) + timedelta(days=d)) for d in range(0, 27_000, 13)
    }
    if len(offsets) != 1:
        return None
    (off,) = offsets
    return off.total_seconds() if off is not None else None


def _to_utc(
    wall: np.ndarray, tbad: np.ndarray, tz: str, line_no: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
    """UTC ns of the wall times of the whole file (the DST rules see every line at once)."""
    offset = _fixed_offset_s(tz)
    if offset is not None:  # fixed offset (the release's UTC+01:00): a subtraction
        ts = wall.view(np.int64) - np.int64(round(offset * 1e9))
        return ts, np.zeros(len(wall), dtype=bool), {}
    wall_s = pd.Series(wall).where(~pd.Series(tbad))
    ts, lbad, lreasons = localize(wall_s, tz, order=line_no)
    reasons = {int(i): lreasons[i] or "bad local time" for i in np.flatnonzero(lbad)}
    ts_ns = ts.dt.tz_localize(None).to_numpy(dtype="datetime64[ns]").view(np.int64)
    return ts_ns, lbad, reasons


#: Good stamps from which the interval of a file without one in its name is estimated.
_INTERVAL_SAMPLE = 100_000


def _step_from_name(path: Path) -> float | None:
    """The averaging interval written in the file name (``p_watt_10s.csv``) [s], else None."""
    _kind, suffix, _gz = _split_name(path)
    m = _STEP_RE.search(suffix)
    if m:
        return float(int(m.group(1)) * (60 if m.group(2).lower() == "min" else 1))
    return None


def _interval_s(path: Path, lines: _Lines) -> float:
    step = _step_from_name(path)
    if step is not None:
        return step
    stamps = np.unique(lines.ts_ns[~lines.line_bad][:_INTERVAL_SAMPLE])
    if len(stamps) < 2:
        return float("nan")
    return float(np.median(np.diff(stamps)) / 1e9)


def _cells_of(lines: _Lines, sl: slice) -> tuple[np.ndarray, np.ndarray]:
    """(cell indices, bad mask) of the lines ``sl``, in file order."""
    n_sys = len(lines.systems)
    cells = np.arange(sl.start * n_sys, sl.stop * n_sys, dtype=np.int64)
    return cells, lines.cell_bad[sl].ravel()


def _rejects(
    lines: _Lines, cells: np.ndarray, reasons: dict[int, str] | None = None
) -> pd.DataFrame:
    n_sys = len(lines.systems)
    line = cells // n_sys
    names = np.array(lines.systems, dtype=object)
    return make_rejects(
        lines.line_no[line],
        [lines.raw.get(int(i), "") for i in line],
        [(reasons or {}).get(int(c)) or lines.reason(int(c)) for c in cells],
        names[cells % n_sys],
    )


def _power_chunks(
    lines: _Lines, interval: float, temp: np.ndarray | None, chunk_rows: int
) -> Iterator[Chunk]:
    """The chunks of the lines of a ``p_watt`` file, of at most ``chunk_rows`` cells each.

    One system per chunk, so that the pipeline writes each chunk to one partition without
    splitting it. The rejects come first, in file order (line by line, system by system).
    """
    max_cells = max(1, int(chunk_rows))
    bad = lines.cell_bad
    if bad.any():
        cells = np.flatnonzero(bad.ravel())
        for start in range(0, len(cells), max_cells):
            part = cells[start : start + max_cells]
            yield Chunk(
                readings=empty_readings(), rejects=_rejects(lines, part), rows_read=len(part)
            )
    ts_all = lines.ts_ns.view("datetime64[ns]")
    all_good = not bad.any()
    n_lines = len(lines.line_no)
    for k, sid in enumerate(lines.systems):
        ok_lines = None if all_good else np.flatnonzero(~bad[:, k])
        n_ok = n_lines if ok_lines is None else len(ok_lines)
        for start in range(0, n_ok, max_cells):
            if ok_lines is None:  # every cell good: slices of the line arrays, no copies
                line: slice | np.ndarray = slice(start, min(n_ok, start + max_cells))
                n = line.stop - line.start
            else:
                line = ok_lines[start : start + max_cells]
                n = len(line)
            readings = make_readings(
                system_id=pd.Categorical.from_codes(np.zeros(n, dtype=np.int8), [sid]),
                ts=pd.DatetimeIndex(ts_all[line], copy=False).tz_localize("UTC"),
                p_w=lines.values[line, k],
                temp_c=temp[line, k] if temp is not None else None,
                interval_s=interval,
                source_row=lines.line_no[line],
            )
            yield Chunk(readings=readings, rejects=empty_rejects(), rows_read=n)


def _stream_power(path: Path, tz: str, chunk_rows: int) -> Iterator[Chunk]:
    """A ``p_watt`` file without a ``t_celsius`` sibling, in a zone of fixed offset: read and
    yielded block by block (no line needs another's), in bounded memory.

    The chunks hold what :func:`_parse` + :func:`_power_chunks` would give, block by block; the
    interval comes from the name or from the first 100,000 good stamps, as for a whole file.
    """
    names, systems, header_line = _header(path)
    interval = _step_from_name(path)
    pending: list[_Block] = []
    good = 0
    block_lines = max(1, int(chunk_rows))  # a chunk holds one system's cells of a block
    for block in _blocks(path, tz, names, header_line, block_lines):
        pending.append(block)
        good += int((~block.tbad).sum())
        if interval is None and good < _INTERVAL_SAMPLE:
            continue
        lines = _lines(path, tz, systems, pending)
        pending = []
        if interval is None:
            interval = _interval_s(path, lines)
        yield from _power_chunks(lines, interval, None, chunk_rows)
    if pending:
        lines = _lines(path, tz, systems, pending)
        if interval is None:
            interval = _interval_s(path, lines)
        yield from _power_chunks(lines, interval, None, chunk_rows)


def read_mpvbench(path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """Read an MPVBench ``p_watt*.csv`` (readings) or ``t_celsius*.csv`` (accounting only).

    Parameters
    ----------
    path : pathlib.Path
        The wide CSV (plain or gzip).
    ctx : ReadContext
        ``ctx.tz`` overrides the default zone :data:`DEFAULT_TZ` (fixed UTC+01:00) of the stamps.

    Yields
    ------
    Chunk
        See the module docstring for what a row is and how it is counted.
    """
    path = Path(path)
    kind, _suffix, _gz = _split_name(path)
    tz = ctx.tz or DEFAULT_TZ
    sibling = _sibling(path)
    if kind == "p_watt" and sibling is None and _fixed_offset_s(tz) is not None:
        yield from _stream_power(path, tz, ctx.chunk_rows)
        return
    lines = _parse(path, tz)
    other = _parse(sibling, tz) if sibling is not None else None
    n_sys = len(lines.systems)
    n_lines = len(lines.line_no)
    per_chunk = max(1, int(ctx.chunk_rows) // max(1, n_sys))
    if kind == "p_watt":
        interval = _interval_s(path, lines)
        temp = None
        if other is not None:
            idx = other.keys().get_indexer(lines.keys())
            cols = [other.systems.index(s) if s in other.systems else -1 for s in lines.systems]
            t_ok = ~other.cell_bad
            temp = np.full((n_lines, n_sys), np.nan)
            have = idx >= 0
            for k, c in enumerate(cols):
                if c < 0:
                    continue
                v = np.where(t_ok[idx[have], c], other.values[idx[have], c], np.nan)
                temp[have, k] = v
        yield from _power_chunks(lines, interval, temp, ctx.chunk_rows)
        return
    # t_celsius: accounting only.
    extra: dict[int, str] = {}
    bad_all = lines.cell_bad.copy()
    if n_lines:
        if other is None:
            matched = np.zeros((n_lines, n_sys), dtype=bool)
        else:
            idx = other.keys().get_indexer(lines.keys())
            matched = np.zeros((n_lines, n_sys), dtype=bool)
            p_ok = ~other.cell_bad
            have = idx >= 0
            for k, s_name in enumerate(lines.systems):
                if s_name in other.systems:
                    c = other.systems.index(s_name)
                    matched[have, k] = p_ok[idx[have], c]
        dup = pd.Index(lines.keys()).duplicated(keep="first") if n_lines else np.zeros(0, bool)
        src = sibling.name if sibling is not None else "p_watt file (absent)"
        for li, k in zip(*np.nonzero(~bad_all & (~matched | dup[:, None]))):
            cell = int(li) * n_sys + int(k)
            bad_all[li, k] = True
            if not matched[li, k]:
                extra[cell] = (
                    f"field '{lines.systems[k]}': no accepted power reading at "
                    f"{lines.wall[li]} in {src} to join this temperature onto"
                )
            else:
                extra[cell] = f"field '{lines.systems[k]}': duplicate temperature cell"
            if int(li) not in lines.raw:
                lines.raw[int(li)] = _raw_text(path, int(lines.line_no[li]))
    for start in range(0, n_lines, per_chunk):
        sl = slice(start, min(n_lines, start + per_chunk))
        cells = np.arange(sl.start * n_sys, sl.stop * n_sys, dtype=np.int64)
        bad = bad_all[sl].ravel()
        rejects = _rejects(lines, cells[bad], extra)
        yield Chunk(
            readings=empty_readings(),
            rejects=rejects,
            rows_read=len(cells),
            rows_joined=len(cells) - len(rejects),
        )
