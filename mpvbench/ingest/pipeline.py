"""The ingest pipeline: raw files in, one consistent store out.

``ingest(raw_path, store=...)`` walks a file or folder, detects each file's format, maps it to its
system, reads it in chunks, de-duplicates the readings and commits everything in one atomic step.

Rules (also in the README):

* **Idempotent.** A file whose content (sha256) was already ingested successfully is skipped and
  reported as such, whatever its path. A second run over the same folder adds nothing.
* **De-duplication.** A reading is keyed by ``(system_id, ts)``. The first reading of a key wins,
  in this order: readings already in the store, then files in the order of their path relative
  to the ingested folder, then rows in file order. A later row with the same key and the same
  values (``p_w``, ``e_wh``, ``temp_c``, ``interval_s``) is an *exact duplicate*: counted and
  recorded in the ``duplicates`` table. A later row with the same key and different values is
  quarantined with the reason "conflicting reading".
* **Accounting.** For every file: rows read = accepted + quarantined + exact duplicates +
  skipped (rows a reader recognises as not-data, e.g. Tasmota ``STATE`` messages).
* **Every file has a fate.** Each file under the ingested path ends as ``ingested``,
  ``already_ingested``, ``failed`` or ``skipped``, with its reason (:data:`SKIP_RULES`).
* **Atomic.** Everything is written through one store transaction
  (:meth:`mpvbench.store.Store.transaction`): new files under the transaction's name, published
  by one manifest rename. A killed ingest leaves the store as before; running it again completes
  it. The store's lock keeps two writers from interleaving.
* **Nothing lost.** Raw files are only read. Rejected rows keep their raw text and reason. A file
  that cannot be read at all is reported by name and reason; the others are still ingested.
"""

from __future__ import annotations

import collections
import concurrent.futures
import concurrent.futures.process
import errno
import functools
import hashlib
import logging
import os
import stat
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench import _schema
from mpvbench._faults import checkpoint, worker_checkpoint
from mpvbench.errors import IngestError, MpvbenchError, StoreError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest.detect import explain_format, resolve_format
from mpvbench.ingest.readers._lines import raw_lines
from mpvbench.store import (
    INGEST_TABLES,
    HashingSink,
    Store,
    Transaction,
    open_store,
    partition_dir,
)

__all__ = ["ingest", "IngestReport", "FileReport"]

log = logging.getLogger(__name__)

#: Extensions of files that are not data by rule: reported as skipped, never as failed, when no
#: reader recognises them. Any other file that no reader recognises looks like data: it fails.
NOT_DATA_EXTENSIONS = frozenset(
    {
        ".md", ".rst", ".pdf", ".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp", ".bmp",
        ".html", ".htm", ".css", ".js", ".py", ".ipynb", ".sh", ".bat", ".ps1", ".yml", ".yaml",
        ".doc", ".docx", ".odt", ".xls", ".xlsx", ".ods", ".ppt", ".pptx", ".bib", ".tex",
        ".exe", ".dll", ".so", ".pyc", ".ds_store", ".ini", ".cfg",
    }
)  # fmt: skip
#: The documented rules by which a file is skipped rather than read (README, docs/formats.md).
SKIP_RULES = {
    "hidden": "names starting with '.' (files and folders)",
    "not regular": "FIFOs, devices, sockets, broken links and link loops are never opened",
    "folder link": "symbolic links to folders are not followed",
    "documentation": "README*, LICENSE*, answer_key.json",
    "extension": "unrecognised files with a documentation, image, code or office extension",
}


def _display(path) -> str:
    """A path as text that can be stored and printed (non-UTF-8 bytes shown as \\xNN)."""
    text = path.as_posix() if isinstance(path, Path) else str(path)
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        raw = os.fsencode(text)
        return raw.decode("utf-8", "backslashreplace")


def _not_regular(path: Path) -> str | None:
    """Why ``path`` is not a regular file to read, or None when it is one."""
    try:
        mode = path.stat().st_mode  # follows links
    except FileNotFoundError:
        return "broken symbolic link" if path.is_symlink() else "vanished while listing"
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "symbolic link loop"
        return f"cannot stat: {exc.strerror or exc}"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISFIFO(mode):
        kind = "a FIFO (named pipe)"
    elif stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        kind = "a device"
    elif stat.S_ISSOCK(mode):
        kind = "a socket"
    elif stat.S_ISDIR(mode):
        kind = "a folder"
    else:
        kind = "not a regular file"
    return f"{kind}{' (through a symbolic link)' if path.is_symlink() else ''}, not read"


def _not_data_reason(path: Path) -> str | None:
    """The documented rule by which an unrecognised file is not data, or None."""
    name = path.name.lower()
    suffix = Path(name[:-3] if name.endswith(".gz") else name).suffix
    if suffix in NOT_DATA_EXTENSIONS:
        return f"not a data file ({suffix} files are not read)"
    return None


def _worker_init(parent_pid: int) -> None:
    """In a worker process: exit as soon as the ingest's main process is gone."""
    import threading

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, name="mpvbench-parent-watch", daemon=True).start()


#: Files never treated as data, whatever their content.
IGNORED_NAMES = {"answer_key.json", "readme.md", "license", "license.md", "license.txt"}
#: Value columns compared to tell an exact duplicate from a conflicting reading.
VALUE_COLUMNS = ["p_w", "e_wh", "temp_c", "interval_s"]
METADATA_FORMATS = {"mpvbench-metadata", "systems-toml"}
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
_WRITE_SCHEMA = pa.schema(
    [
        pa.field(f.name, pa.dictionary(pa.int32(), pa.string()), nullable=f.nullable)
        if f.name in ("system_id", "source_format", "source_file", "ingest_id")
        else f
        for f in _schema.READINGS
    ]
)


@dataclass
class FileReport:
    """What happened to one raw file."""

    path: str
    format: str | None
    status: str  # ingested | already_ingested | failed | skipped
    rows_read: int = 0
    rows_accepted: int = 0
    rows_quarantined: int = 0
    rows_duplicate: int = 0
    rows_joined: int = 0  # accepted by joining onto another file's readings (included in accepted)
    rows_skipped: int = 0  # not-data rows by the reader's documented rule
    rows_held: int = 0  # an unterminated last line held back (not part of rows_read)
    message: str | None = None
    system_ids: list[str] = field(default_factory=list)


@dataclass
class IngestReport:
    """Summary of one ingest."""

    ingest_id: str
    store: str
    raw_path: str
    committed: bool
    files: list[FileReport]
    systems: int
    seconds: float

    def count(self, status: str) -> int:
        return sum(f.status == status for f in self.files)

    @property
    def failed(self) -> list[FileReport]:
        return [f for f in self.files if f.status == "failed"]

    @property
    def ok(self) -> bool:
        """True when no file failed and something is in the store for this path."""
        return not self.failed and not self.nothing_read

    @property
    def nothing_read(self) -> bool:
        """True when no file was ingested now or before: the path held no data at all."""
        return not any(f.status in ("ingested", "already_ingested") for f in self.files)

    @property
    def rows_read(self) -> int:
        return sum(f.rows_read for f in self.files)

    @property
    def rows_accepted(self) -> int:
        return sum(f.rows_accepted for f in self.files)

    @property
    def rows_quarantined(self) -> int:
        return sum(f.rows_quarantined for f in self.files)

    @property
    def rows_duplicate(self) -> int:
        return sum(f.rows_duplicate for f in self.files)

    @property
    def rows_skipped(self) -> int:
        return sum(f.rows_skipped for f in self.files)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["summary"] = {
            "files_ingested": self.count("ingested"),
            "files_already_ingested": self.count("already_ingested"),
            "files_failed": self.count("failed"),
            "files_skipped": self.count("skipped"),
            "rows_read": self.rows_read,
            "rows_accepted": self.rows_accepted,
            "rows_quarantined": self.rows_quarantined,
            "rows_duplicate": self.rows_duplicate,
            "rows_skipped": self.rows_skipped,
            "systems": self.systems,
            "nothing_read": self.nothing_read,
        }
        return out


# -- helpers -----------------------------------------------------------------------------------
def _sha256(path: Path) -> tuple[str, int]:
    digest = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while block := fh.read(1 << 20):
            digest.update(block)
            size += len(block)
    return digest.hexdigest(), size


@functools.lru_cache(maxsize=8)
def _zero_indices(n: int) -> pa.Array:
    """n zeros as an int32 Arrow array (immutable, so shared by the columns of equal length)."""
    return pa.array(np.zeros(n, dtype=np.int32))


def _const(value: str, n: int, *, dictionary: bool = False) -> pa.Array:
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


_MIX = np.array(
    [0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0xD6E8FEB86659FD93],
    dtype=np.uint64,
)


def _value_hash(cols) -> np.ndarray:
    """A 64-bit fingerprint of each row's values (NaN = absent compares equal to NaN).

    splitmix64 finalisers over the IEEE-754 bits of each value column, combined column by
    column; equal values give equal fingerprints, and a collision of unequal rows is as likely as
    that of two random 64-bit numbers. Computed in slices of :data:`_HASH_SLICE` rows, so that
    the intermediate arrays stay in the processor's cache.
    """
    n = len(cols["p_w"])
    columns = []
    for k, col in enumerate(VALUE_COLUMNS):
        x = np.asarray(cols[col], dtype=np.float64)
        const = _constant(x)
        if const is not None:  # a column of one value (often all absent): hash it once
            columns.append((True, _mix_column(np.array([const]), k)))
        else:
            columns.append((False, x))
    out = np.zeros(n, dtype=np.uint64)
    for a in range(0, n, _HASH_SLICE):
        part = out[a : a + _HASH_SLICE]
        for k, (mixed, x) in enumerate(columns):
            h = x if mixed else _mix_column(x[a : a + _HASH_SLICE], k)
            # part = (part ^ h) * _MIX[3] + (k + 1), in place
            np.bitwise_xor(part, h, out=part)
            np.multiply(part, _MIX[3], out=part)
            np.add(part, np.uint64(k + 1), out=part)
    return out


#: Rows per slice of the value fingerprint: a few arrays of this many 8-byte values stay in the
#: processor's cache, and a chunk takes few enough numpy calls that a reader thread running
#: beside it rarely makes it wait for the interpreter lock.
_HASH_SLICE = 1 << 17


def _constant(x: np.ndarray) -> float | None:
    """The one value of a column holding only that value (NaN for all absent), else None."""
    if not len(x):
        return None
    first = x[0]
    if np.isnan(first):
        return float("nan") if np.isnan(x).all() else None
    if x[-1] != first or (x[:: max(1, len(x) // 64)] != first).any():  # a cheap look first
        return None
    return float(first) if (x == first).all() else None


def _mix_column(x: np.ndarray, k: int) -> np.ndarray:
    """The splitmix64 finaliser of column ``k``'s IEEE-754 bits (one NaN; -0.0 as 0.0)."""
    with np.errstate(over="ignore", invalid="ignore"):
        x = x + 0.0  # a copy, -0.0 as 0.0
        nan = np.isnan(x)
        if nan.any():
            x[nan] = np.nan  # one NaN bit pattern
        x = x.view(np.uint64)
        tmp = np.empty_like(x)
        np.bitwise_xor(x, _MIX[k], out=x)
        for shift, mul in ((30, _MIX[1]), (27, _MIX[2])):
            np.bitwise_xor(x, np.right_shift(x, np.uint64(shift), out=tmp), out=x)
            np.multiply(x, mul, out=x)
        np.bitwise_xor(x, np.right_shift(x, np.uint64(31), out=tmp), out=x)
    return x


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


def _prefetch(chunks: Iterator[Chunk], depth: int = 2) -> Iterator[Chunk]:
    """Run a reader one or two chunks ahead in a thread, so that parsing (which releases the GIL
    in pyarrow and pandas) overlaps with de-duplication and writing. Exceptions of the reader
    are raised in the caller, at the position where they occurred."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def work() -> None:
        try:
            for chunk in chunks:
                while not stop.is_set():
                    try:
                        q.put(chunk, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put(exc)

    thread = threading.Thread(target=work, name="mpvbench-reader", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join(timeout=5)


#: Partition key indexes kept in memory between files (each costs 16 bytes a reading).
_CACHED_PARTITIONS = 2
#: Chunks whose Parquet encoding may wait in the writer thread at once (bounds their memory).
_WRITES_AHEAD = 2
#: Files larger than this are streamed in the main process rather than sent to a worker whole.
_WORKER_MAX_BYTES = 512 * 2**20


def _run_reader(state) -> Iterator[Chunk]:
    from mpvbench.ingest.readers import READERS

    return READERS[state.fmt](state.path, state.ctx)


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


def _compact(chunk: Chunk, inverted: frozenset[str] = frozenset()) -> dict:
    """A chunk as plain numpy columns, with the sign of inverted meters flipped and the value
    fingerprint of every row (cheap to hand between processes)."""
    df = chunk.readings
    out = {
        "rows_read": chunk.rows_read,
        "rows_joined": getattr(chunk, "rows_joined", 0),
        "rows_skipped": getattr(chunk, "rows_skipped", 0),
        "rows_held": getattr(chunk, "rows_held", 0),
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
        if inverted:  # systems.toml invert_power: the meter counts generation as negative
            flip = np.isin(out["sid_uniques"], list(inverted))[codes]
            if flip.any():
                cols["p_w"] = np.where(flip, 0.0 - cols["p_w"], cols["p_w"])
        cols["vh"] = _value_hash(cols)
        out["cols"] = cols
    return out


class _PartWriter:
    """Writes the readings of one raw file into its partition files, before de-duplication.

    Runs in the main process or in a worker. Rows are written in file order, one Parquet file per
    partition and raw file; the main process later drops the rows that de-duplication rejects
    (rare: :meth:`_Ingest.finish_file` rewrites only the files concerned).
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
        checkpoints: bool = True,
    ):
        self.root, self.ingest_id, self.index = root, ingest_id, index
        self.fmt, self.source_file, self.inverted = fmt, source_file, inverted
        self.checkpoints = checkpoints
        self.writers: dict[str, pq.ParquetWriter] = {}
        self.sinks: dict[str, HashingSink] = {}  # each file hashed as it is written
        self.digests: dict = {}  # rel -> FileDigest, once closed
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
        """Write one reader chunk; return what the main process needs to de-duplicate it."""
        try:
            return self._add(chunk)
        except OSError as exc:
            raise StoreWriteError(self.root, exc) from exc

    def _add(self, chunk: Chunk) -> dict:
        info = _compact(chunk, self.inverted)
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
            "system_id": _const(sid, n, dictionary=True),
            "ts": pa.array(cols["ts"], pa.int64()).view(_schema.UTC_TS),
        }
        for col in VALUE_COLUMNS:  # NaN (absent) is stored as null
            arrays[col] = _float_column(cols[col])
        arrays["source_format"] = _const(self.fmt, n, dictionary=True)
        arrays["source_file"] = _const(self.source_file, n, dictionary=True)
        arrays["source_row"] = pa.array(cols["source_row"], pa.int64())
        arrays["ingest_id"] = _const(self.ingest_id, n, dictionary=True)
        table = pa.Table.from_arrays(
            [arrays[name] for name in _WRITE_SCHEMA.names], schema=_WRITE_SCHEMA
        )
        part = partition_dir(sid, year)
        rel = f"{part}/{self.ingest_id}-{self.index:05d}.parquet"
        writer = self.writers.get(rel)
        if writer is None:
            (self.root / part).mkdir(parents=True, exist_ok=True)
            sink = self.sinks[rel] = HashingSink(self.root / rel)
            writer = pq.ParquetWriter(
                sink.output_stream(), _WRITE_SCHEMA, **READINGS_PARQUET_OPTIONS
            )
            self.writers[rel] = writer
            self.counts[rel] = 0
            self.written.append(rel)
        self._submit(writer, table)
        offset = self.counts[rel]
        self.counts[rel] += n
        return rel, offset

    def close(self) -> list[str]:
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
        try:
            self.close()
        except StoreWriteError:  # the files are removed whatever made their writes fail
            pass
        finally:
            for rel in self.written:
                (self.root / rel).unlink(missing_ok=True)


class StoreWriteError(StoreError):
    """Writing into the store failed (a full disk, a file size limit): the store's fault, not the
    raw file's. The whole ingest stops and the store stays as it was."""

    def __init__(self, root: Path, exc: OSError):
        reason = exc.strerror or str(exc)
        super().__init__(
            f"{root}: cannot write to the store ({reason}); the ingest was stopped and the store "
            "is as it was before it"
        )


def _warm_up() -> None:
    """Import the readers in a fresh worker process."""
    import mpvbench.ingest.readers  # noqa: F401


def _read_in_worker(fmt: str, path: Path, ctx: ReadContext, writer: _PartWriter):
    """Read and write a whole file in a worker process.

    Returns ("ok", [chunk infos], {written file: its digest}), ("failed", message, []) or
    ("store-error", message, []).
    """
    from mpvbench.ingest.readers import READERS

    worker_checkpoint(path.name)
    try:
        infos = [writer.add(c) for c in READERS[fmt](path, ctx)]
        writer.close()
        return "ok", infos, dict(writer.digests)
    except StoreError as exc:
        writer.remove()
        return "store-error", str(exc), []
    except MpvbenchError as exc:
        message = str(exc)
    except (OSError, EOFError, UnicodeError, ValueError, KeyError, TypeError) as exc:
        message = f"{type(exc).__name__}: {exc}"
    writer.remove()
    return "failed", message, []


class _KeyIndex:
    """The (ts, value-hash) keys of one readings partition, as sorted runs.

    Readings of one file usually cover one time span, so each run is sorted and runs rarely
    overlap: a look-up only searches the runs whose span overlaps the chunk.
    """

    def __init__(self) -> None:
        self.runs: list[tuple[int, np.ndarray, np.ndarray]] = []  # (owner, ts, hash)

    def add(self, owner: int, ts: np.ndarray, vh: np.ndarray) -> None:
        if len(ts) and (ts[1:] >= ts[:-1]).all():  # already in time order (the common case)
            self.runs.append((owner, ts, vh))
        elif len(ts):
            order = np.argsort(ts, kind="stable")
            self.runs.append((owner, ts[order], vh[order]))

    def drop(self, owner: int) -> None:
        self.runs = [run for run in self.runs if run[0] != owner]

    def lookup(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each ts: whether the key exists, and the stored value hash where it does."""
        found = np.zeros(len(ts), dtype=bool)
        stored = np.zeros(len(ts), dtype=np.uint64)
        if not len(ts) or not self.runs:
            return found, stored
        lo, hi = ts.min(), ts.max()
        for _, run_ts, run_vh in self.runs:
            if run_ts[0] > hi or run_ts[-1] < lo:
                continue
            pos = np.searchsorted(run_ts, ts)
            pos_c = np.minimum(pos, len(run_ts) - 1)
            hit = (run_ts[pos_c] == ts) & ~found
            stored[hit] = run_vh[pos_c[hit]]
            found |= hit
        return found, stored


@dataclass
class _FileState:
    index: int
    path: Path
    rel: str
    fmt: str
    written: list[str] = field(default_factory=list)
    digests: dict = field(default_factory=dict)  # written file -> FileDigest
    part_writer: _PartWriter | None = None
    drops: dict[str, list[np.ndarray]] = field(default_factory=dict)
    rejects: list[pd.DataFrame] = field(default_factory=list)
    duplicates: list[pd.DataFrame] = field(default_factory=list)
    # (row, system) -> reason, raw text filled in later (a wide line holds several systems)
    conflict_rows: dict[tuple[int, str], str] = field(default_factory=dict)
    # readings files -> (system, file offsets, stamps, source rows) of rows taken as exact
    # duplicates by their value fingerprint: their values are compared before they are dropped
    dup_checks: dict[str, list] = field(default_factory=dict)
    report: FileReport | None = None
    systems: set[str] = field(default_factory=set)
    sha: str = ""
    size: int = 0
    raw_path: Path | None = None
    ctx: ReadContext | None = None


class _Ingest:
    def __init__(
        self,
        tx: Transaction,
        raw_path: Path,
        *,
        fmt,
        tz,
        systems_file,
        chunk_rows,
        progress,
        workers=1,
        parallel_min_bytes=64 * 2**20,
    ):
        self.workers = workers
        self.parallel_min_bytes = parallel_min_bytes
        self.tx = tx
        self.store = tx.store
        self.root_store = tx.root
        self.raw_path = raw_path
        self.root = raw_path if raw_path.is_dir() else raw_path.parent
        self.forced_format = fmt
        self.tz = tz
        self.chunk_rows = chunk_rows
        self.progress = progress
        self.ingest_id = tx.id
        self.started_at = pd.Timestamp.now(tz="UTC")
        self.indexes: dict[str, _KeyIndex] = {}
        self.manifest = tx.manifest
        self.new_readings: list[str] = []  # readings files this ingest has finished
        self.ingest_rows: list[dict[str, Any]] = []
        self.writers: dict[str, pq.ParquetWriter] = {}  # quarantine, duplicates
        self.systems_config = None
        self.inverted: set[str] = set()  # systems whose meter counts generation as negative
        self.systems_file = systems_file
        self.metadata_files: list[Path] = []

    # -- discovery ---------------------------------------------------------------------------
    def candidates(self) -> tuple[list[Path], list[FileReport]]:
        """Regular files to read, and the reports of everything else under the raw path.

        Hidden files and folders, symbolic links to folders, FIFOs, devices, sockets, broken
        links and link loops are never opened (reading a FIFO or ``/dev/zero`` would never end):
        each is reported as skipped with its reason.
        """
        if not self.raw_path.exists():
            raise IngestError(f"{self.raw_path}: no such file or folder")
        if not self.raw_path.is_dir():
            kind = _not_regular(self.raw_path)
            if kind:
                raise IngestError(f"{self.raw_path}: {kind}; only regular files are read")
            return [self.raw_path], []
        found: list[Path] = []
        others: list[FileReport] = []

        def rel(path: Path) -> str:
            return _display(path.relative_to(self.root))

        def on_error(exc: OSError) -> None:
            where = Path(exc.filename) if exc.filename else self.raw_path
            others.append(
                FileReport(rel(where), None, "skipped", message=f"cannot list: {exc.strerror}")
            )

        for dirpath, dirnames, filenames in os.walk(self.raw_path, onerror=on_error):
            here = Path(dirpath)
            keep = []
            for d in sorted(dirnames):
                if d.startswith("."):
                    others.append(
                        FileReport(rel(here / d), None, "skipped", message="hidden folder")
                    )
                elif (here / d).is_symlink():
                    others.append(
                        FileReport(
                            rel(here / d),
                            None,
                            "skipped",
                            message="symbolic link to a folder (not followed)",
                        )
                    )
                else:
                    keep.append(d)
            dirnames[:] = keep
            for name in filenames:
                path = here / name
                if name.startswith("."):
                    others.append(FileReport(rel(path), None, "skipped", message="hidden file"))
                    continue
                kind = _not_regular(path)
                if kind:
                    others.append(FileReport(rel(path), None, "skipped", message=kind))
                else:
                    found.append(path)
        found.sort(key=lambda p: p.relative_to(self.root).as_posix())
        return found, others

    def load_systems_config(self):
        path = self.systems_file
        if path is None and (self.root / "systems.toml").is_file():
            path = self.root / "systems.toml"
        if path is not None:
            from mpvbench.ingest.systems_toml import load_systems_toml

            self.systems_config = load_systems_toml(Path(path))
            self.inverted = {
                sid
                for sid, entry in self.systems_config.systems.items()
                if entry.get("invert_power")
            }

    # -- per file ----------------------------------------------------------------------------
    def resolve_system(self, rel: str, fmt: str) -> str | None:
        cfg = self.systems_config
        if cfg is not None:
            sid = cfg.match_file(rel)
            if sid is not None:
                return sid
        if fmt == "mpvbench":
            return None
        parts = Path(rel).parts
        if len(parts) > 1:
            return parts[0]  # folder convention raw/<system_id>/...
        return None

    def index_for(self, part: str) -> _KeyIndex:
        """The keys of one partition: committed files and the files this ingest has finished.

        At most :data:`_CACHED_PARTITIONS` indexes are kept in memory (files come sorted by
        path, so usually by system); an evicted one is rebuilt from its files when needed again.
        """
        index = self.indexes.pop(part, None)
        if index is None:
            index = _KeyIndex()
            files = self.manifest["readings"] + self.new_readings
            for rel in (r for r in files if r.startswith(part + "/")):
                table = pq.read_table(self.root_store / rel, columns=["ts", *VALUE_COLUMNS])
                cols = {c: table[c].to_numpy() for c in VALUE_COLUMNS}
                ts = table["ts"].cast(pa.int64()).to_numpy()
                index.add(-1, ts, _value_hash(cols))
        self.indexes[part] = index  # most recently used last
        return index

    def evict_indexes(self) -> None:
        """Between files: keep only the most recently used partition indexes."""
        while len(self.indexes) > _CACHED_PARTITIONS:
            del self.indexes[next(iter(self.indexes))]

    def process_chunk(self, state: _FileState, info: dict) -> None:
        """De-duplicate one written chunk (see :meth:`_PartWriter.add`)."""
        report = state.report
        report.rows_read += info["rows_read"]
        report.rows_accepted += info["rows_joined"]
        report.rows_joined += info["rows_joined"]
        report.rows_skipped += info.get("rows_skipped", 0)
        report.rows_held += info.get("rows_held", 0)
        if len(info["rejects"]):
            state.rejects.append(info["rejects"])
            report.rows_quarantined += len(info["rejects"])
        for part in info["parts"]:
            self._add_partition_rows(state, part)

    def _add_partition_rows(self, state: _FileState, info: dict) -> None:
        report = state.report
        sid = info["sid"]
        index = self.index_for(partition_dir(sid, info["year"]))
        ts, vh = info["ts"], info["vh"]
        cols = info
        # first within the chunk, in row order
        if len(ts) < 2 or (ts[1:] > ts[:-1]).all():  # strictly increasing: the common case
            order = None
            first = np.ones(len(ts), dtype=bool)
            ts_s, vh_s = ts, vh
        else:
            order = np.argsort(ts, kind="stable")
            ts_s, vh_s = ts[order], vh[order]
            first = np.ones(len(ts_s), dtype=bool)
            first[1:] = ts_s[1:] != ts_s[:-1]
        found, stored = index.lookup(ts_s)
        if order is None and not found.any():  # nothing to de-duplicate
            accept_rows = None
        else:
            if order is None:
                order = np.arange(len(ts))
            group_start = np.maximum.accumulate(np.where(first, np.arange(len(ts_s)), 0))
            dup_in = ~first & (vh_s == vh_s[group_start])
            conflict_in = ~first & ~dup_in
            dup_idx = found & (stored == vh_s) & first
            conflict_idx = found & (stored != vh_s) & first
            accept = first & ~found
            rows = cols["source_row"][order]
            duplicate = dup_in | dup_idx
            conflict = conflict_in | conflict_idx
            if duplicate.any():
                state.duplicates.append(
                    pd.DataFrame(
                        {
                            "system_id": sid,
                            "ts": ts_s[duplicate],
                            "source_row": rows[duplicate],
                        }
                    )
                )
                report.rows_duplicate += int(duplicate.sum())
                state.dup_checks.setdefault(info["rel"], []).append(
                    (sid, info["offset"] + order[duplicate], ts_s[duplicate], rows[duplicate])
                )
            if conflict.any():
                first_row = rows[group_start]
                for i in np.flatnonzero(conflict):
                    when = pd.Timestamp(int(ts_s[i]), unit="us", tz="UTC").isoformat()
                    if conflict_in[i]:
                        reason = (
                            f"conflicting reading: row {first_row[i]} has other values for "
                            f"system {sid!r} at {when}"
                        )
                    else:
                        reason = (
                            f"conflicting reading: the store already holds other values for "
                            f"system {sid!r} at {when}"
                        )
                    state.conflict_rows[(int(rows[i]), sid)] = reason
                report.rows_quarantined += int(conflict.sum())
            accept_rows = np.sort(order[accept])  # back to file order
            drop = np.ones(len(ts), dtype=bool)
            drop[accept_rows] = False
            state.drops.setdefault(info["rel"], []).append(info["offset"] + np.flatnonzero(drop))
            if not len(accept_rows):
                return
        if accept_rows is not None:
            ts, vh = ts[accept_rows], vh[accept_rows]
        index.add(state.index, ts, vh)
        report.rows_accepted += len(ts)
        state.systems.add(sid)

    def discard(self, state: _FileState) -> None:
        """Forget a file's partial results (its part files, its keys in the indexes)."""
        if state.part_writer is not None:
            state.part_writer.remove()
            state.part_writer = None
        prefix = f"{self.ingest_id}-{state.index:05d}"
        for path in (self.root_store / "readings").rglob(f"{prefix}*"):
            path.unlink(missing_ok=True)  # also files a dead worker left behind
        state.written = []
        for index in self.indexes.values():
            index.drop(state.index)

    def finish_file(self, state: _FileState) -> None:
        if state.part_writer is not None:
            state.written = state.part_writer.close()
            state.digests = dict(state.part_writer.digests)
        for rel, drops in state.drops.items():  # rows that de-duplication rejected
            path = self.root_store / rel
            table = pq.read_table(path, schema=_WRITE_SCHEMA)
            keep = np.ones(table.num_rows, dtype=bool)
            keep[np.concatenate(drops)] = False
            if rel in state.dup_checks:
                self._verify_duplicates(state, rel, table, keep)
            if keep.any():
                sink = HashingSink(path.with_name(path.name + ".tmp"))
                try:
                    pq.write_table(
                        table.filter(pa.array(keep)),
                        sink.output_stream(),
                        **READINGS_PARQUET_OPTIONS,
                    )
                finally:
                    sink.close()
                os.replace(sink.path, path)
                state.digests[rel] = sink.digest
            else:
                path.unlink()
                state.written.remove(rel)
        for rel in state.written:
            self.tx.add_file("readings", rel, digest=state.digests.get(rel))
        self.new_readings.extend(state.written)
        self.evict_indexes()
        frames = list(state.rejects)
        if state.conflict_rows:
            raw = raw_lines(state.path, {row for row, _ in state.conflict_rows})
            frames.append(
                pd.DataFrame(
                    {
                        "source_row": [row for row, _ in state.conflict_rows],
                        "raw": [raw.get(row, "") for row, _ in state.conflict_rows],
                        "reason": list(state.conflict_rows.values()),
                        "system_id": [sid for _, sid in state.conflict_rows],
                    }
                )
            )
        if frames:
            q = pd.concat(frames, ignore_index=True)
            n = len(q)
            table = pa.Table.from_arrays(
                [
                    _const(state.path.as_posix(), n),
                    pa.array(q["source_row"].to_numpy(dtype=np.int64)),
                    pa.array(q["raw"].astype(str).tolist(), pa.string()),
                    pa.array(q["reason"].astype(str).tolist(), pa.string()),
                    pa.array(
                        [None if pd.isna(s) else str(s) for s in q.get("system_id", [None] * n)],
                        pa.string(),
                    ),
                    _const(self.ingest_id, n),
                ],
                schema=_schema.QUARANTINE,
            )
            self._append("quarantine", table)
        if state.duplicates:
            d = pd.concat(state.duplicates, ignore_index=True)
            n = len(d)
            table = pa.Table.from_arrays(
                [
                    pa.array(d["system_id"].astype(str).to_numpy(), pa.string()),
                    pa.array(d["ts"].to_numpy(dtype="datetime64[us]"), _schema.UTC_TS),
                    _const(state.path.as_posix(), n),
                    pa.array(d["source_row"].to_numpy(dtype=np.int64)),
                    _const(self.ingest_id, n),
                ],
                schema=_schema.DUPLICATES,
            )
            self._append("duplicates", table)
        checkpoint("file finished")

    def _verify_duplicates(self, state: _FileState, rel: str, table: pa.Table, keep) -> None:
        """Compare the values of rows taken as exact duplicates with those of the readings they
        repeat; a row whose values differ (two values with the same 64-bit fingerprint) becomes a
        conflicting reading."""
        import pyarrow.compute as pc

        checks = state.dup_checks.pop(rel)
        offsets = np.concatenate([c[1] for c in checks])
        stamps = np.concatenate([c[2] for c in checks])
        rows = np.concatenate([c[3] for c in checks])
        sid = checks[0][0]
        mine = {c: table[c].to_numpy(zero_copy_only=False)[offsets] for c in VALUE_COLUMNS}
        wanted = pa.array(np.unique(stamps), pa.int64())
        part = str(Path(rel).parent.as_posix())
        sources = [
            self.root_store / r
            for r in self.manifest["readings"] + self.new_readings
            if r.startswith(part + "/")
        ]
        winners: dict[int, tuple] = {}
        frames = [table.filter(pa.array(keep))] if keep.any() else []
        frames += [pq.read_table(f, columns=["ts", *VALUE_COLUMNS]) for f in sources]
        for frame in frames:
            ts = frame["ts"].cast(pa.int64())
            sel = frame.filter(pc.is_in(ts, value_set=wanted))
            if not sel.num_rows:
                continue
            sel_ts = sel["ts"].cast(pa.int64()).to_numpy()
            vals = [sel[c].to_numpy(zero_copy_only=False).astype(np.float64) for c in VALUE_COLUMNS]
            for i, t in enumerate(sel_ts):
                winners.setdefault(int(t), tuple(v[i] for v in vals))
        bad = []
        for i, t in enumerate(stamps):
            theirs = winners.get(int(t))
            if theirs is None:
                continue
            for col, other in zip(VALUE_COLUMNS, theirs):
                a = float(mine[col][i]) if mine[col][i] is not None else np.nan
                if not (a == other or (np.isnan(a) and np.isnan(other))):
                    bad.append(i)
                    break
        if not bad:
            return
        bad_rows = {int(rows[i]) for i in bad}
        for i in bad:
            when = pd.Timestamp(int(stamps[i]), unit="us", tz="UTC").isoformat()
            state.conflict_rows[(int(rows[i]), sid)] = (
                f"conflicting reading: other values for system {sid!r} at {when} are already "
                "accepted"
            )
        state.duplicates = [
            d[~d["source_row"].isin(bad_rows) | (d["system_id"] != sid)] for d in state.duplicates
        ]
        state.report.rows_duplicate -= len(bad_rows)
        state.report.rows_quarantined += len(bad_rows)

    def _append(self, name: str, table: pa.Table) -> None:
        """Append rows to this ingest's one file of the quarantine or duplicates table."""
        writer = self.writers.get(name)
        if writer is None:
            sink = self.tx.new_sink(name)  # closed, and its digest recorded, at commit
            writer = pq.ParquetWriter(sink.output_stream(), table.schema, **PARQUET_OPTIONS)
            self.writers[name] = writer
        writer.write_table(table)

    def part_writer(self, state: _FileState, *, checkpoints: bool = True) -> _PartWriter:
        return _PartWriter(
            self.root_store,
            self.ingest_id,
            state.index,
            state.fmt,
            state.path.as_posix(),
            frozenset(self.inverted),
            checkpoints=checkpoints,
        )

    def _local_chunks(self, state: _FileState) -> Iterator[dict]:
        state.part_writer = self.part_writer(state)
        for chunk in _prefetch(_run_reader(state)):
            yield state.part_writer.add(chunk)

    def context(self, state: _FileState) -> ReadContext:
        sid = self.resolve_system(state.rel, state.fmt)
        cfg = self.systems_config
        systems = dict(cfg.systems) if cfg is not None else {}
        return ReadContext(
            system_id=sid,
            tz=self.tz,
            options=systems.get(sid, {}) if sid else {},
            chunk_rows=self.chunk_rows,
            systems=systems,
        )

    # -- the whole run -------------------------------------------------------------------------
    def _previous(self) -> tuple[dict[str, str], set[tuple[str, str, str]]]:
        """Content already ingested (sha256 -> path), and files already recorded as skipped."""
        done: dict[str, str] = {}
        recorded: set[tuple[str, str, str]] = set()
        for rel in self.manifest["ingests"]:
            table = pq.read_table(self.root_store / rel, columns=["sha256", "path", "status"])
            for sha, path, status in zip(*(table[c].to_pylist() for c in table.column_names)):
                if status == "ok":
                    done.setdefault(sha, path)
                elif status == "skipped":
                    recorded.add((sha, path, status))
        return done, recorded

    def _start_pool(self):
        import multiprocessing

        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        for _ in range(self.workers):  # start the workers while the files are hashed
            pool.submit(_warm_up)
        return pool

    def run(self) -> IngestReport:
        t0 = time.perf_counter()

        files, reports = self.candidates()
        self.load_systems_config()
        done, self.recorded = self._previous()
        total = 0
        for path in files:
            try:
                total += path.stat().st_size
            except OSError:
                pass
        bar = None
        if self.progress is True or (self.progress is None and sys.stderr.isatty()):
            from tqdm import tqdm

            bar = tqdm(total=total, unit="B", unit_scale=True, desc="ingest", leave=False)
        self.progress = bar
        seen_this_run: dict[str, str] = {}
        pool = None
        if self.workers > 1 and len(files) > 1 and total >= self.parallel_min_bytes:
            pool = self._start_pool()
        planned: list[FileReport | _FileState] = []
        for i, path in enumerate(files):
            rel = _display(path.relative_to(self.root))
            planned.append(self._plan(i, path, rel, done, seen_this_run))
        jobs = [p for p in planned if isinstance(p, _FileState)]
        for job in jobs:
            job.ctx = self.context(job)
        if pool is not None and len(jobs) < 2:
            pool.shutdown(wait=False, cancel_futures=True)
            pool = None
        futures: dict[int, Any] = {}
        position = {id(job): k for k, job in enumerate(jobs)}
        try:
            ahead = 0
            for item in planned:
                if isinstance(item, FileReport):
                    reports.append(item)
                    continue
                k = position[id(item)]
                result = None
                if pool is not None:
                    try:
                        while ahead < len(jobs) and ahead < k + self.workers + 1:
                            job = jobs[ahead]
                            if job.size <= _WORKER_MAX_BYTES:
                                futures[ahead] = pool.submit(
                                    _read_in_worker,
                                    job.fmt,
                                    job.path,
                                    job.ctx,
                                    self.part_writer(job, checkpoints=False),
                                )
                            ahead += 1
                        future = futures.pop(k, None)
                        if future is not None:
                            result = future.result()
                    except concurrent.futures.process.BrokenProcessPool:
                        log.warning(
                            "a worker process died while reading %s; reading the remaining "
                            "files in this process",
                            item.rel,
                        )
                        pool.shutdown(wait=False, cancel_futures=True)
                        pool, futures, result = None, {}, None
                        for job in jobs[k:]:  # partial files of the dead workers
                            self.discard(job)
                if result is None:  # no pool, too large to send whole, or the pool died
                    reports.append(self._read(item, self._local_chunks(item)))
                else:
                    reports.append(self._read(item, result))
                if bar is not None:
                    bar.update(item.size)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
            if bar is not None:
                bar.close()
            try:
                for writer in self.writers.values():
                    writer.close()
            except OSError as exc:
                raise StoreWriteError(self.root_store, exc) from exc
        try:
            self.write_systems(reports)
            committed = self.commit()
        except OSError as exc:
            raise StoreWriteError(self.root_store, exc) from exc
        n_systems = len(self.store.systems()) if self.store.exists else 0
        return IngestReport(
            ingest_id=self.ingest_id,
            store=str(self.root_store),
            raw_path=str(self.raw_path),
            committed=committed,
            files=reports,
            systems=n_systems,
            seconds=time.perf_counter() - t0,
        )

    def _skip(self, path: Path, rel: str, sha: str, size: int, message: str) -> FileReport:
        """A file skipped as not-data: recorded in ``ingests`` once, reported every time."""
        report = FileReport(rel, None, "skipped", message=message)
        key = (sha, _display(path.resolve()), "skipped")
        if key not in self.recorded:
            self.recorded.add(key)
            self._ingest_row(path, sha, size, None, report)
        return report

    def _plan(self, i, path, rel, done, seen_this_run) -> FileReport | _FileState:
        """Classify one file: a final report (skipped, already ingested, metadata, failed) or a
        file to read."""
        try:
            sha, size = _sha256(path)
        except OSError as exc:
            return FileReport(rel, None, "failed", message=f"cannot read: {exc.strerror or exc}")
        if path.name.lower() in IGNORED_NAMES:
            return self._skip(path, rel, sha, size, "not a data file (documentation or answer key)")
        fmt, detect_error = explain_format(path)
        note = None
        if fmt == "systems-toml" or path.name == "systems.toml":
            fmt = "systems-toml"
        elif self.forced_format and fmt not in METADATA_FORMATS:
            fmt = self.forced_format
        elif self.systems_config is not None:
            fmt, _, note = resolve_format(path, rel, self.systems_config, fmt)
        if fmt in METADATA_FORMATS:
            if fmt == "mpvbench-metadata":
                self.metadata_files.append(path)
            if sha in done:
                return FileReport(
                    rel, fmt, "already_ingested", message=f"already ingested as {done[sha]}"
                )
            report = FileReport(rel, fmt, "ingested", message="metadata")
            self._ingest_row(path, sha, size, fmt, report)
            return report
        if fmt is None:
            reason = _not_data_reason(path)
            if reason is not None:
                return self._skip(path, rel, sha, size, reason)
            msg = "not a supported format" + (f": {detect_error}" if detect_error else "")
            msg += "; see docs/formats.md, or map its columns in systems.toml (generic-csv)"
            report = FileReport(rel, None, "failed", message=msg)
            self._ingest_row(path, sha, size, None, report)
            return report
        if sha in done:
            return FileReport(
                rel, fmt, "already_ingested", message=f"already ingested as {done[sha]}"
            )
        if sha in seen_this_run:
            return FileReport(
                rel, fmt, "already_ingested", message=f"same content as {seen_this_run[sha]}"
            )
        seen_this_run[sha] = rel
        state = _FileState(index=i, path=path.resolve(), rel=rel, fmt=fmt)
        state.report = FileReport(rel, fmt, "ingested", message=note)
        state.sha, state.size, state.raw_path = sha, size, path
        return state

    def _read(self, state: _FileState, result) -> FileReport:
        """Feed a file's chunks (an iterator, or a worker's finished list) through the store."""
        rel, fmt, path = state.rel, state.fmt, state.raw_path
        message = None
        try:
            if isinstance(result, tuple):  # from a worker process (see _read_in_worker)
                status, payload, written = result
                state.written = list(written)
                state.digests = dict(written) if isinstance(written, dict) else {}
                if status == "store-error":
                    raise StoreError(payload)
                if status == "failed":
                    raise IngestError(payload)
                result = payload
            for chunk in result:
                self.process_chunk(state, chunk)
                if self.progress is not None:
                    self.progress.set_postfix_str(rel[-40:], refresh=False)
        except StoreError:
            self.discard(state)
            raise
        except MpvbenchError as exc:
            message = str(exc)
        except (OSError, EOFError, UnicodeError, ValueError, KeyError, TypeError) as exc:
            message = f"{type(exc).__name__}: {exc}"
        except RecursionError:
            message = "nested too deeply to be read"
        if message is not None:
            self.discard(state)
            report = FileReport(rel, fmt, "failed", message=message)
            self._ingest_row(path, state.sha, state.size, fmt, report)
            return report
        try:
            self.finish_file(state)
        except OSError as exc:
            raise StoreWriteError(self.root_store, exc) from exc
        state.report.system_ids = sorted(state.systems)
        if state.report.rows_held:
            held = (
                "its last line is unterminated (the file is still being written): held back, "
                "and the file is read again by the next ingest"
            )
            state.report.message = (
                f"{state.report.message}; {held}" if state.report.message else held
            )
        self._ingest_row(path, state.sha, state.size, fmt, state.report)
        return state.report

    def _ingest_row(self, path: Path, sha: str, size: int, fmt: str | None, report: FileReport):
        status = {"failed": "failed", "skipped": "skipped"}.get(report.status, "ok")
        if status == "ok" and report.rows_held:
            status = "partial"  # not done under its sha256: read again next time
        self.ingest_rows.append(
            {
                "ingest_id": self.ingest_id,
                "path": _display(path.resolve()),
                "sha256": sha,
                "size_bytes": size,
                "format": fmt,
                "rows_read": report.rows_read,
                "rows_accepted": report.rows_accepted,
                "rows_quarantined": report.rows_quarantined,
                "rows_duplicate": report.rows_duplicate,
                "rows_joined": report.rows_joined,
                "rows_skipped": report.rows_skipped,
                "status": status,
                "message": report.message,
                "started_at": self.started_at,
            }
        )

    def write_systems(self, reports: list[FileReport]) -> None:
        """Stage a new systems table when metadata or systems changed."""
        from mpvbench.ingest.metadata import build_systems_table, parse_mpvbench_metadata

        old = self.store.systems() if self.manifest["systems"] else None
        meta = None
        system_files = [p for p in self.metadata_files if not p.name.startswith("00_")]
        if system_files:  # site files (00_*) alone describe no system
            try:
                meta = parse_mpvbench_metadata(self.metadata_files)
            except MpvbenchError as exc:
                for report in reports:
                    if report.format == "mpvbench-metadata" and report.status == "ingested":
                        report.status, report.message = "failed", str(exc)
                for row in self.ingest_rows:
                    if row["format"] == "mpvbench-metadata" and row["status"] == "ok":
                        row["status"], row["message"] = "failed", str(exc)
        new = build_systems_table(meta, self.systems_config)
        seen = {sid for r in reports for sid in r.system_ids}
        frames = [f for f in (old, new) if f is not None and len(f)]
        merged = (
            pd.concat(frames, ignore_index=True)
            if frames
            else pd.DataFrame(columns=_schema.SYSTEMS.names)
        )
        merged = merged.drop_duplicates("system_id", keep="last")
        missing = sorted(seen - set(merged["system_id"]))
        if missing:
            merged = pd.concat([merged, pd.DataFrame({"system_id": missing})], ignore_index=True)
        merged = merged.reindex(columns=_schema.SYSTEMS.names).sort_values("system_id")
        merged = merged.reset_index(drop=True)
        table = pa.Table.from_pandas(merged, schema=_schema.SYSTEMS, preserve_index=False)
        if old is not None:
            old_table = pa.Table.from_pandas(
                old.reindex(columns=_schema.SYSTEMS.names),
                schema=_schema.SYSTEMS,
                preserve_index=False,
            )
            if old_table.equals(table):
                return
        if not len(table):
            return
        self.tx.replace("systems", table)

    def commit(self) -> bool:
        """Stage the ingests table and commit the transaction; False when nothing changed."""
        if self.ingest_rows:
            from mpvbench.releases import provenance

            ok = [(r["path"], r["sha256"]) for r in self.ingest_rows if r["status"] == "ok"]
            formats = {r["path"]: r["format"] for r in self.ingest_rows if r["status"] == "ok"}
            release_ids, releases = provenance(
                ok, ingest_id=self.ingest_id, recorded_at=self.started_at, formats=formats
            )
            for r in self.ingest_rows:
                r["release_id"] = release_ids.get(r["path"])
            frame = pd.DataFrame(self.ingest_rows)
            table = pa.Table.from_pandas(frame, schema=_schema.INGESTS, preserve_index=False)
            self.tx.append("ingests", table)
            if releases.num_rows:
                self.tx.append("releases", releases)
        if not self.tx.has_changes:
            self.tx.abort()
            return False
        self.tx.set("last_ingest", self.ingest_id)
        return self.tx.commit()


def ingest(
    raw_path: str | os.PathLike[str],
    *,
    store: Store | str | os.PathLike[str] | None = None,
    format: str | None = None,  # noqa: A002 - mirrors --format
    tz: str | None = None,
    systems_file: str | os.PathLike[str] | None = None,
    lock_timeout: float = 600.0,
    chunk_rows: int = 500_000,
    progress: bool | None = None,
    workers: int | None = None,
    parallel_min_bytes: int = 64 * 2**20,
    on_wait: Callable[[str], None] | None = None,
) -> IngestReport:
    """Read every supported file under ``raw_path`` into the store, atomically.

    Parameters
    ----------
    raw_path : path
        A raw file or a folder (walked recursively; hidden files are skipped).
    store : Store or path, optional
        Target store (default: :func:`mpvbench.store.default_store_path`). Created if missing.
    format : str, optional
        Force one reader for every data file (see ``mpvbench.ingest.readers.READERS``).
    tz : str, optional
        Time zone (IANA name or fixed offset such as ``Etc/GMT-1``) of naive local stamps;
        overrides each system's metadata and the readers' documented defaults.
    systems_file : path, optional
        A ``systems.toml``; default: ``systems.toml`` at the top of ``raw_path``.
    lock_timeout : float
        Seconds to wait for another ingest holding the store's lock [s].
    chunk_rows : int
        Rows per chunk handed from the readers (bounds memory).
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal).
    workers : int, optional
        Processes that parse files in parallel (default 1: none; the command line uses up to 2).
        Results do not depend on it: files are still de-duplicated and committed in path order.
        Worker processes are started with ``spawn``: a script that calls ``ingest`` with
        ``workers > 1`` must guard its entry point with ``if __name__ == "__main__":``.
    parallel_min_bytes : int
        Use worker processes only when the files to read add up to at least this many bytes
        (starting workers costs about a second).
    on_wait : callable, optional
        Called with a message (who holds the lock) when another writer holds the store.

    Returns
    -------
    IngestReport
    """
    from mpvbench.ingest.readers import READERS

    if format is not None and format not in READERS:
        raise IngestError(f"unknown format {format!r}; known: {', '.join(sorted(READERS))}")
    if tz is not None:
        try:
            from zoneinfo import ZoneInfo

            ZoneInfo(tz)
        except Exception as exc:  # noqa: BLE001 - any failure means an unusable zone
            raise IngestError(
                f"unknown time zone {tz!r} (use an IANA name such as "
                "'Europe/Berlin' or a fixed offset such as 'Etc/GMT-1')"
            ) from exc
    store = store if isinstance(store, Store) else open_store(store)
    if lock_timeout < 0:
        raise IngestError(f"lock_timeout must be >= 0 s, got {lock_timeout:g}")
    try:
        with store.transaction(lock_timeout=lock_timeout, purpose="ingest", on_wait=on_wait) as tx:
            store.require_intact(INGEST_TABLES, command="ingest")  # size and footer of each
            job = _Ingest(
                tx,
                Path(raw_path),
                fmt=format,
                tz=tz,
                systems_file=systems_file,
                chunk_rows=chunk_rows,
                progress=progress,
                workers=max(1, int(workers or 1)),
                parallel_min_bytes=parallel_min_bytes,
            )
            return job.run()
    except OSError as exc:  # the store's own files: a full disk, a size limit, permissions
        raise StoreWriteError(store.path, exc) from exc
