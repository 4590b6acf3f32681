"""CSV blocks: header, vectorised parse of a block, bad lines located and rejected."""

from __future__ import annotations

import io
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from mpvbench.errors import IngestError
from mpvbench.ingest.readers._lines import LineBlock, iter_line_blocks, overlong_reason


def split_header(path: Path, *, delimiter: str = ",", skip_lines: int = 0) -> tuple[list[str], int]:
    """Column names of a delimited file and the physical line number of its header line.

    The header is the first non-blank line after ``skip_lines``, after a ``#TYPE ...`` line
    that Windows PowerShell 5.1's ``Export-Csv`` writes before it (not a row).
    """
    import csv

    for block in iter_line_blocks(path, chunk_rows=64, skip_lines=skip_lines):
        if len(block) and block.text(0).startswith("#TYPE "):  # only before the header
            if len(block) == 1:
                continue
            block = block.subset(np.arange(1, len(block)))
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


def _rejecting(
    block: LineBlock,
    reject: np.ndarray,
    reason: str,
    names: Sequence[str],
    delimiter: str,
    columns: Sequence[str] | None,
) -> tuple[pa.Table, np.ndarray, np.ndarray, list[str]]:
    """:func:`read_csv_block` of the lines not in ``reject``; those are bad, with ``reason``."""
    keep = np.flatnonzero(~reject)
    table, good, bad, reasons = read_csv_block(
        block.subset(keep), names, delimiter=delimiter, columns=columns
    )
    rejected = np.flatnonzero(reject)
    all_bad = np.concatenate([keep[bad], rejected])
    all_reasons = reasons + [reason] * len(rejected)
    order = np.argsort(all_bad, kind="stable")
    return table, keep[good], all_bad[order], [all_reasons[i] for i in order]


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
        return _rejecting(
            block, has_cr, "stray carriage return inside the line", names, delimiter, columns
        )
    odd = _odd_quotes(block)
    if odd.any():
        # An unbalanced quote would swallow the following lines into one field: reject the line.
        reason = "unbalanced quote (odd number of '\"' in the line)"
        return _rejecting(block, odd, reason, names, delimiter, columns)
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


#: A channel or phase appended to a column name by Shelly EM downloads: ``(1)``, ``(A)``.
_CHANNEL_SUFFIX = re.compile(r"\s*\((?:\d+|[abc])\)$", re.IGNORECASE)


def base_column(name: str) -> str:
    """A column name without the channel a Shelly EM download appends (``Active energy Wh (1)``
    -> ``Active energy Wh``)."""
    return _CHANNEL_SUFFIX.sub("", name.strip())


def drop_header_repeats(
    table: pa.Table, good: np.ndarray, column: str
) -> tuple[pa.Table, np.ndarray, np.ndarray]:
    """Take out the lines that repeat the header (files concatenated, ``cat a.csv b.csv``):
    those whose ``column`` holds the column's own name. Returns the table and positions of the
    other lines, and the positions of the repeated headers (skipped rows, not data)."""
    import pyarrow.compute as pc

    if not table.num_rows:
        return table, good, np.array([], dtype=np.int64)
    values = table.column(column)
    repeated = pc.fill_null(pc.equal(values, column), False).to_numpy(zero_copy_only=False)
    if not repeated.any():
        return table, good, np.array([], dtype=np.int64)
    return table.filter(pa.array(~repeated)), good[~repeated], good[repeated]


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
