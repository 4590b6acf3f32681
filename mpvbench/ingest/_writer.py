"""The part writer: a raw file's readings into the store's partition files, and the side tables.

:class:`PartWriter` writes the readings of one raw file as they come from its reader, before
de-duplication, one Parquet file per partition (system and year) and raw file, named after the
ingest's transaction so that an interrupted ingest leaves nothing behind. It runs in the main
process or in a worker process. What de-duplication then rejects is dropped by
:func:`drop_rows` (rare: only the files concerned are rewritten). :class:`SideTables` appends the
``quarantine`` and ``duplicates`` rows of the ingest to one file each.
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench import _schema
from mpvbench._faults import checkpoint
from mpvbench.errors import StoreError
from mpvbench.ingest._dedup import VALUE_COLUMNS, Fingerprint, value_hash
from mpvbench.ingest._types import Chunk
from mpvbench.store import FileDigest, HashingSink, Transaction, partition_dir

PARQUET_OPTIONS = {"compression": "lz4"}
READINGS_PARQUET_OPTIONS = {
    **PARQUET_OPTIONS,
    # dictionary pages only for the constant string columns, statistics only where queries filter
    # (system and time; ``source_file`` and ``ingest_id`` are only grouped and joined on, and the
    # statistics of a dictionary column cost a hash of every row)
    "use_dictionary": ["system_id", "source_format", "source_file", "ingest_id"],
    "write_statistics": ["system_id", "ts"],
    # stamps and line numbers step evenly: delta encoding writes faster and is 4x smaller;
    # power and energy split into byte streams compress faster and smaller (p_w of 10-s logs:
    # 30 % less encoding time, 10 % smaller; temperatures, with few distinct values, do better
    # plain); the values read back are the same
    "column_encoding": {
        "ts": "DELTA_BINARY_PACKED",
        "source_row": "DELTA_BINARY_PACKED",
        "p_w": "BYTE_STREAM_SPLIT",
        "e_wh": "BYTE_STREAM_SPLIT",
    },
}
#: The readings schema as written: constant string columns dictionary-encoded (no copies).
WRITE_SCHEMA = pa.schema(
    [
        pa.field(f.name, pa.dictionary(pa.int32(), pa.string()), nullable=f.nullable)
        if f.name in ("system_id", "source_format", "source_file", "ingest_id")
        else f
        for f in _schema.READINGS
    ]
)
#: Chunks whose Parquet encoding may wait in the writer thread at once (bounds their memory).
_WRITES_AHEAD = 2


class StoreWriteError(StoreError):
    """Writing into the store failed (a full disk, a file size limit): the store's fault, not the
    raw file's. The whole ingest stops and the store stays as it was."""

    def __init__(self, root: Path, exc: OSError):
        reason = exc.strerror or str(exc)
        super().__init__(
            f"{root}: cannot write to the store ({reason}); the ingest was stopped and the store "
            "is as it was before it"
        )


@functools.lru_cache(maxsize=8)
def _zero_indices(n: int) -> pa.Array:
    """n zeros as an int32 Arrow array (immutable, so shared by the columns of equal length)."""
    return pa.array(np.zeros(n, dtype=np.int32))


def const_column(value: str, n: int, *, dictionary: bool = False) -> pa.Array:
    """A string column holding one value n times (built without a Python list)."""
    column = pa.DictionaryArray.from_arrays(_zero_indices(n), pa.array([value]), safe=False)
    return column if dictionary else column.cast(pa.string())


def _float_column(x: np.ndarray) -> pa.Array:
    """float64 values as an Arrow column, NaN (absent) as null; an all-absent column without a
    scan of its values for nulls."""
    if len(x) and np.isnan(x[0]) and np.isnan(x).all():
        return pa.nulls(len(x), pa.float64())
    if not np.isnan(x).any():  # no absent value: the buffer as it is, without a null mask
        return pa.array(x, pa.float64())
    return pa.array(x, pa.float64(), from_pandas=True)


def _count_column(x: np.ndarray) -> pa.Array:
    """Counts held as float64 (NaN: absent) as an int64 Arrow column, NaN as null."""
    if not len(x) or (np.isnan(x[0]) and np.isnan(x).all()):
        return pa.nulls(len(x), pa.int64())
    return pa.array(x, pa.float64(), from_pandas=True).cast(pa.int64())


def _years(ts_us: np.ndarray) -> np.ndarray:
    """Calendar year (UTC) of microsecond stamps."""
    return ts_us.astype("datetime64[us]").astype("datetime64[Y]").astype(np.int64) + 1970


def _ts_int(ts: pd.Series) -> np.ndarray:
    """Microseconds since the epoch, the store's resolution."""
    values = ts.array
    if isinstance(values, pd.arrays.DatetimeArray) and values.unit == "ns":
        ns = values.asi8  # nanoseconds since the epoch (UTC for tz-aware stamps), NaT as int64 min
        if not len(ns) or ns.min() != np.iinfo(np.int64).min:  # no NaT
            return ns // 1000  # floored, as numpy's unit conversion
    return ts.to_numpy(dtype="datetime64[us]").astype(np.int64)


def _factorize_systems(system_id: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """Codes and uniques (in order of appearance) of a chunk's ``system_id`` column; a chunk of
    one system (every reader but the MPVBench release's) needs no hashing, nor does a
    categorical column (the MPVBench release's)."""
    if isinstance(system_id.dtype, pd.CategoricalDtype):
        cat_codes = system_id.cat.codes.to_numpy()
        if not (cat_codes < 0).any():
            if len(system_id.cat.categories) == 1:
                return np.zeros(len(cat_codes), dtype=np.intp), np.array(
                    [system_id.cat.categories[0]], dtype=object
                )
            codes, used = pd.factorize(cat_codes)
            return codes, np.asarray(system_id.cat.categories[used], dtype=object)
    sid = np.asarray(system_id, dtype=object)
    first = sid[0]
    if isinstance(first, str) and (sid == first).all():
        return np.zeros(len(sid), dtype=np.intp), np.array([first], dtype=object)
    return pd.factorize(sid)


def compact(
    chunk: Chunk, inverted: frozenset[str] = frozenset(), fingerprint: Fingerprint = value_hash
) -> dict:
    """A chunk as plain numpy columns, with the sign of inverted meters flipped and the value
    fingerprint of every row (cheap to hand between processes)."""
    df = chunk.readings
    out = {
        "rows_read": chunk.rows_read,
        "rows_joined": getattr(chunk, "rows_joined", 0),
        "rows_skipped": getattr(chunk, "rows_skipped", 0),
        "rows_held": getattr(chunk, "rows_held", 0),
        "rows_combined": getattr(chunk, "rows_combined", 0),
        "rejects": chunk.rejects,
        "cols": None,
        "sid_codes": None,
        "sid_uniques": None,
    }
    if len(df):
        codes, uniques = _factorize_systems(df["system_id"])
        out["sid_codes"] = codes
        out["sid_uniques"] = np.asarray(uniques, dtype=object)
        cols = {
            "ts": _ts_int(df["ts"]),
            "source_row": np.asarray(df["source_row"], dtype=np.int64),
        }
        for col in VALUE_COLUMNS:
            cols[col] = np.asarray(df[col], dtype=np.float64)
        if "n_samples" in df:  # only readers of polled devices give it
            cols["n_samples"] = np.asarray(df["n_samples"], dtype=np.float64)
        if inverted:  # systems.toml invert_power: the meter counts generation as negative
            flip = np.isin(out["sid_uniques"], list(inverted))[codes]
            if flip.any():
                cols["p_w"] = np.where(flip, 0.0 - cols["p_w"], cols["p_w"])
        cols["vh"] = fingerprint(cols)
        out["cols"] = cols
    return out


class PartWriter:
    """Writes the readings of one raw file into its partition files, before de-duplication.

    Runs in the main process or in a worker. Rows are written in file order, one Parquet file per
    partition and raw file; the main process later drops the rows that de-duplication rejects
    (rare: :func:`drop_rows` rewrites only the files concerned).

    Parameters
    ----------
    root : Path
        The store's folder.
    ingest_id : str
        The transaction's name (it names the files).
    index : int
        The raw file's position in path order (it names the files).
    fmt, source_file : str
        ``source_format`` and ``source_file`` of every row.
    inverted : frozenset of str
        Systems whose ``p_w`` is flipped (``invert_power``).
    fingerprint : callable
        The value fingerprint handed to de-duplication.
    checkpoints : bool
        Call the crash-test checkpoint after each chunk (main process only).
    """

    def __init__(
        self,
        root: Path,
        ingest_id: str,
        index: int,
        fmt: str,
        source_file: str,
        inverted: frozenset[str],
        *,
        fingerprint: Fingerprint = value_hash,
        checkpoints: bool = True,
    ):
        self.root, self.ingest_id, self.index = root, ingest_id, index
        self.fmt, self.source_file, self.inverted = fmt, source_file, inverted
        self.fingerprint = fingerprint
        self.checkpoints = checkpoints
        self.writers: dict[str, pq.ParquetWriter] = {}
        self.sinks: dict[str, HashingSink] = {}  # each file hashed as it is written
        self.digests: dict[str, FileDigest] = {}  # rel -> its size and sha256, once closed
        self.counts: dict[str, int] = {}
        self.written: list[str] = []
        # Parquet encoding runs in one writer thread (it releases the GIL), in submission order,
        # while the caller parses and de-duplicates the next chunks.
        self._thread: concurrent.futures.ThreadPoolExecutor | None = None
        self._pending: collections.deque[concurrent.futures.Future] = collections.deque()

    def _submit(self, writer: pq.ParquetWriter, table: pa.Table) -> None:
        """Write ``table`` in the writer thread; at most ``_WRITES_AHEAD`` writes wait at once
        (the error of a failed write is raised here or in :meth:`close`)."""
        if self._thread is None:
            self._thread = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="mpvbench-writer"
            )
        self._pending.append(self._thread.submit(self._write_table, writer, table))
        while len(self._pending) > _WRITES_AHEAD:
            self._pending.popleft().result()

    def _write_table(self, writer: pq.ParquetWriter, table: pa.Table) -> None:
        writer.write_table(table, row_group_size=1 << 20)
        if self.checkpoints:  # in write order: no other checkpoint runs while a file is read
            checkpoint("readings chunk written")

    def _drain(self) -> None:
        """Wait for every submitted write (raising the first error)."""
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._pending.clear()
            if self._thread is not None:
                self._thread.shutdown(wait=True)
                self._thread = None

    def add(self, chunk: Chunk) -> dict:
        """Write one reader chunk; return what the main process needs to de-duplicate it:
        the chunk's counts and rejects, and per partition piece ``sid``, ``year``, ``rel``,
        ``offset``, ``ts``, ``vh`` and ``source_row`` (see ``FileKeys.add``)."""
        try:
            return self._add(chunk)
        except OSError as exc:
            raise StoreWriteError(self.root, exc) from exc

    def _add(self, chunk: Chunk) -> dict:
        info = compact(chunk, self.inverted, self.fingerprint)
        cols = info.pop("cols")
        codes, uniques = info.pop("sid_codes"), info.pop("sid_uniques")
        info["parts"] = []
        if cols is None:
            return info
        ts = cols["ts"]
        lo, hi = _years(np.array([ts.min(), ts.max()]))
        if len(uniques) == 1 and lo == hi:
            groups = [(str(uniques[0]), int(lo), None)]
        elif len(uniques) == 1 and (np.diff(years := _years(ts)) >= 0).all():
            # one system, in time order, across a new year: slices (views, no copies)
            cuts = [0, *(np.flatnonzero(np.diff(years)) + 1).tolist(), len(ts)]
            groups = [(str(uniques[0]), int(years[a]), slice(a, b)) for a, b in zip(cuts, cuts[1:])]
        else:
            years = _years(ts)
            group = codes.astype(np.int64) * 10_000 + years
            groups = [
                (str(uniques[g // 10_000]), int(g % 10_000), np.flatnonzero(group == g))
                for g in np.unique(group)
            ]
        for sid, year, rows in groups:
            part_cols = cols if rows is None else {k: v[rows] for k, v in cols.items()}
            rel, offset = self._write(sid, year, part_cols)
            info["parts"].append(
                {
                    "sid": sid,
                    "year": year,
                    "rel": rel,
                    "offset": offset,
                    "ts": part_cols["ts"],
                    "vh": part_cols["vh"],
                    "source_row": part_cols["source_row"],
                }
            )
        return info

    def _write(self, sid: str, year: int, cols: dict) -> tuple[str, int]:
        n = len(cols["ts"])
        arrays = {
            "system_id": const_column(sid, n, dictionary=True),
            "ts": pa.array(cols["ts"], pa.int64()).view(_schema.UTC_TS),
        }
        for col in VALUE_COLUMNS:  # NaN (absent) is stored as null
            arrays[col] = _float_column(cols[col])
        arrays["n_samples"] = (
            _count_column(cols["n_samples"]) if "n_samples" in cols else pa.nulls(n, pa.int64())
        )
        arrays["source_format"] = const_column(self.fmt, n, dictionary=True)
        arrays["source_file"] = const_column(self.source_file, n, dictionary=True)
        arrays["source_row"] = pa.array(cols["source_row"], pa.int64())
        arrays["ingest_id"] = const_column(self.ingest_id, n, dictionary=True)
        table = pa.Table.from_arrays(
            [arrays[name] for name in WRITE_SCHEMA.names], schema=WRITE_SCHEMA
        )
        part = partition_dir(sid, year)
        rel = f"{part}/{self.ingest_id}-{self.index:05d}.parquet"
        writer = self.writers.get(rel)
        if writer is None:
            (self.root / part).mkdir(parents=True, exist_ok=True)
            sink = self.sinks[rel] = HashingSink(self.root / rel)
            writer = pq.ParquetWriter(
                sink.output_stream(), WRITE_SCHEMA, **READINGS_PARQUET_OPTIONS
            )
            self.writers[rel] = writer
            self.counts[rel] = 0
            self.written.append(rel)
        self._submit(writer, table)
        offset = self.counts[rel]
        self.counts[rel] += n
        return rel, offset

    def close(self) -> list[str]:
        """Finish every file; return the files written (relative to the store). Their sizes
        and sha256 are then in :attr:`digests`."""
        try:
            self._drain()
            for writer in self.writers.values():
                writer.close()
            for rel, sink in self.sinks.items():
                sink.close()
                self.digests[rel] = sink.digest
        except OSError as exc:
            raise StoreWriteError(self.root, exc) from exc
        finally:
            self.writers = {}
            for sink in self.sinks.values():
                sink.close()
            self.sinks = {}
        return self.written

    def remove(self) -> None:
        """Close and delete every file written (the raw file's results are discarded)."""
        try:
            self.close()
        except StoreWriteError:  # the files are removed whatever made their writes fail
            pass
        finally:
            for rel in self.written:
                (self.root / rel).unlink(missing_ok=True)


def drop_rows(
    root: Path,
    rel: str,
    drops: list[np.ndarray],
    *,
    verify: Callable[[pa.Table, np.ndarray], None] | None = None,
) -> FileDigest | None:
    """Rewrite one readings file without the rows at offsets ``drops`` (de-duplication's
    rejects), or delete it when no row is left; return the rewritten file's size and sha256,
    or None when it was deleted.

    ``verify(table, keep)`` is called with the file's content before it is rewritten (to compare
    the rows taken as exact duplicates, see ``FileKeys.verify_duplicates``).
    """
    path = root / rel
    table = pq.read_table(path, schema=WRITE_SCHEMA)
    keep = np.ones(table.num_rows, dtype=bool)
    keep[np.concatenate(drops)] = False
    if verify is not None:
        verify(table, keep)
    if keep.any():
        sink = HashingSink(path.with_name(path.name + ".tmp"))
        try:
            pq.write_table(
                table.filter(pa.array(keep)), sink.output_stream(), **READINGS_PARQUET_OPTIONS
            )
        finally:
            sink.close()
        os.replace(sink.path, path)
        return sink.digest
    path.unlink()
    return None


def quarantine_table(
    source_file: str, ingest_id: str, frames: list[pd.DataFrame]
) -> pa.Table | None:
    """The ``quarantine`` rows of one raw file (rejects with ``source_row``, ``raw``,
    ``reason`` and ``system_id``), or None when there are none."""
    if not frames:
        return None
    q = pd.concat(frames, ignore_index=True)
    n = len(q)
    return pa.Table.from_arrays(
        [
            const_column(source_file, n),
            pa.array(q["source_row"].to_numpy(dtype=np.int64)),
            pa.array(q["raw"].astype(str).tolist(), pa.string()),
            pa.array(q["reason"].astype(str).tolist(), pa.string()),
            pa.array(
                [None if pd.isna(s) else str(s) for s in q.get("system_id", [None] * n)],
                pa.string(),
            ),
            const_column(ingest_id, n),
        ],
        schema=_schema.QUARANTINE,
    )


def duplicates_table(
    source_file: str, ingest_id: str, frames: list[pd.DataFrame]
) -> pa.Table | None:
    """The ``duplicates`` rows of one raw file (``system_id``, ``ts`` [us], ``source_row``),
    or None when there are none."""
    if not frames:
        return None
    d = pd.concat(frames, ignore_index=True)
    n = len(d)
    return pa.Table.from_arrays(
        [
            pa.array(d["system_id"].astype(str).to_numpy(), pa.string()),
            pa.array(d["ts"].to_numpy(dtype="datetime64[us]"), _schema.UTC_TS),
            const_column(source_file, n),
            pa.array(d["source_row"].to_numpy(dtype=np.int64)),
            const_column(ingest_id, n),
        ],
        schema=_schema.DUPLICATES,
    )


class SideTables:
    """This ingest's one file of the ``quarantine`` table and one of ``duplicates``, appended
    to file by file."""

    def __init__(self, tx: Transaction):
        self.tx = tx
        self.writers: dict[str, pq.ParquetWriter] = {}

    def append(self, name: str, table: pa.Table | None) -> None:
        if table is None:
            return
        writer = self.writers.get(name)
        if writer is None:
            sink = self.tx.new_sink(name)  # closed, and its digest recorded, at commit
            writer = pq.ParquetWriter(sink.output_stream(), table.schema, **PARQUET_OPTIONS)
            self.writers[name] = writer
        writer.write_table(table)

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()
