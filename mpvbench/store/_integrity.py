"""Checksums of the store's files: recorded while they are written, verified when they are read.

The manifest records, for every committed file, its size and sha256 (``manifest["files"]``,
``{rel: {"size_bytes": n, "sha256": hex}}``). The digest is computed by :class:`HashingSink` as
the bytes go to disk (the transaction hands a sink to whoever writes a file, see
:mod:`mpvbench.store._txn`), never by reading the file back.

sha256 rather than a faster non-cryptographic hash: it is the checksum the project already uses
for raw files and releases, ``sha256sum`` can check a store file by hand, it needs no further
dependency, and it costs little beside Parquet encoding: ``benchmarks/bench_checksums.py``
measured writing 3 M readings (67.6 MB) through the sink at 0.95x the time of writing them to a
path (within the noise of a machine at load 9), and ``hashlib`` releases the GIL while it hashes,
so the ingest's writer thread hashes while the main thread parses.

Two levels of checks:

* :func:`quick_check`: the file exists, is a regular file, has the recorded size and ends in a
  readable Parquet footer. Every stage runs it on the tables it reads before it starts (it
  reads a few kilobytes per file, and remembers files it has checked by size and time).
* :func:`full_check`: the same, plus the sha256 of the whole file (``mpvbench check``).

A store written before checksums were recorded has files without an entry: they are checked
for size and footer only, and their checksums are recorded by the next write to the store.
"""

from __future__ import annotations

import hashlib
import io
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "FileDigest",
    "FileProblem",
    "HashingSink",
    "hash_file",
    "quick_check",
    "full_check",
    "REPAIRS",
]

#: Parquet files begin and end with these four bytes.
PARQUET_MAGIC = b"PAR1"
#: Bytes read per call when a file is hashed.
HASH_CHUNK_BYTES = 1 << 20

#: The command that rebuilds each table when one of its files is damaged or missing.
#: Tables written by ingest cannot be rebuilt in place: their raw files are ingested again into a
#: new store (raw files are never modified, so nothing is lost).
REPAIRS: dict[str, str] = {
    "readings": "ingest",
    "quarantine": "ingest",
    "duplicates": "ingest",
    "ingests": "ingest",
    "systems": "ingest",
    "releases": "ingest",
    "flags": "validate",
    "validations": "validate",
    "profiles": "profiles",
}


def repair_command(table: str, store: Path | str) -> str:
    """What to run when a file of ``table`` is damaged or missing."""
    how = REPAIRS.get(table, "ingest")
    if how == "validate":
        return f"run `mpvbench validate --store {store}` (it rewrites the flags)"
    if how == "profiles":
        return f"run `mpvbench profiles --store {store}` (it rebuilds the profiles)"
    return (
        "ingest the raw files again into a new store (`mpvbench ingest RAW --store NEW_STORE`, "
        "then `mpvbench validate` and `mpvbench profiles` there): the raw files are never "
        "modified, so nothing is lost"
    )


@dataclass(frozen=True)
class FileDigest:
    """Size [bytes] and sha256 (hex) of one file."""

    size_bytes: int
    sha256: str

    def to_json(self) -> dict[str, Any]:
        return {"size_bytes": self.size_bytes, "sha256": self.sha256}

    @classmethod
    def from_json(cls, entry: Any) -> FileDigest | None:
        """The digest of a manifest entry; None when the entry is not one."""
        if not isinstance(entry, dict):
            return None
        size, sha = entry.get("size_bytes"), entry.get("sha256")
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            return None
        if not isinstance(sha, str) or len(sha) != 64:
            return None
        return cls(size, sha)


@dataclass(frozen=True)
class FileProblem:
    """A committed file that is missing or damaged.

    Attributes
    ----------
    rel : str
        The file, relative to the store.
    table : str
    problem : str
        What is wrong (``missing``, ``size 10 bytes, the manifest records 20``, ...).
    kind : str
        ``missing``, ``damaged`` or ``unrecorded`` (no checksum recorded: not a damage).
    """

    rel: str
    table: str
    problem: str
    kind: str = "damaged"

    def describe(self, store: Path | str) -> str:
        """One line: the file, what is wrong, the command that repairs it."""
        return f"{store}/{self.rel}: {self.problem}; {repair_command(self.table, store)}"


class HashingSink(io.RawIOBase):
    """A file opened for writing that hashes (sha256) and counts what is written to it.

    Give it to pyarrow wrapped in a buffer, as :meth:`output_stream` does, so that Python is
    called once per megabyte; :meth:`close` it after the Parquet writer is closed, then read
    :attr:`digest`.

    Parameters
    ----------
    path : path
        The file to create (an existing file is replaced; symbolic links are not followed).
    """

    def __init__(self, path: str | os.PathLike[str]):
        super().__init__()
        self.path = Path(path)
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0)
        fd = os.open(self.path, flags | getattr(os, "O_CLOEXEC", 0), 0o644)
        self._fh = os.fdopen(fd, "wb", buffering=0)
        self._hash = hashlib.sha256()
        self._size = 0
        self._stream = None
        self._closing = False

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        view = memoryview(data)
        self._hash.update(view)
        written = 0
        while written < len(view):  # a raw file may write less than asked
            written += self._fh.write(view[written:])
        self._size += written
        return written

    def output_stream(self):
        """A buffered pyarrow output stream over this sink (for ``pq.ParquetWriter``)."""
        import pyarrow as pa

        if self._stream is None:
            self._stream = pa.output_stream(self, buffer_size=HASH_CHUNK_BYTES)
        return self._stream

    def close(self) -> None:
        if self.closed or self._closing:
            return
        self._closing = True
        try:
            if self._stream is not None and not self._stream.closed:
                self._stream.close()  # flushes its buffer into write(); closes this sink too
        finally:
            if not self._fh.closed:
                self._fh.close()
            super().close()

    @property
    def digest(self) -> FileDigest:
        """Size and sha256 of everything written (close the sink first)."""
        if not self.closed:
            raise ValueError(f"{self.path}: the sink is still open")
        return FileDigest(self._size, self._hash.hexdigest())


def hash_file(path: str | os.PathLike[str]) -> FileDigest:
    """Size and sha256 of a file, read in chunks."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while block := fh.read(HASH_CHUNK_BYTES):
            h.update(block)
            size += len(block)
    return FileDigest(size, h.hexdigest())


_QUICK_OK: dict[tuple, None] = {}
_FULL_OK: dict[tuple, None] = {}
_QUICK_MAX = 65536


def _type_ok(actual, expected) -> bool:
    import pyarrow as pa

    if pa.types.is_dictionary(actual):
        actual = actual.value_type
    if pa.types.is_large_string(actual):
        actual = pa.string()
    return actual == expected


def schema_problem(actual, expected) -> str | None:
    """Why a file's Arrow schema cannot be its table's (None when it can): a column of another
    type, a required column missing, a column the table does not have. A nullable column absent
    from an older file is fine (the store reads it as null)."""
    for f in expected:
        if f.name not in actual.names:
            if not f.nullable:
                return f"its column {f.name} is missing"
        elif not _type_ok(actual.field(f.name).type, f.type):
            return f"its column {f.name} is {actual.field(f.name).type}, the table holds {f.type}"
    extra = [n for n in actual.names if n not in expected.names]
    if extra:
        return f"it has columns the table does not: {', '.join(extra)}"
    return None


def _footer_problem(path: Path, size: int, schema=None) -> str | None:
    """Why the file does not end in a readable Parquet footer (None when it does)."""
    if size < 12:
        return f"{size} bytes, too short for a Parquet file"
    with open(path, "rb") as fh:
        head = fh.read(4)
        fh.seek(size - 8)
        tail = fh.read(8)
    if head != PARQUET_MAGIC or tail[4:] != PARQUET_MAGIC:
        return "not a complete Parquet file (its first or last bytes are wrong)"
    footer = int.from_bytes(tail[:4], "little")
    if footer <= 0 or footer > size - 12:
        return f"not a complete Parquet file (a footer of {footer} bytes in {size})"
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        meta = pq.read_metadata(path)
        actual = meta.schema.to_arrow_schema()
    except (pa.ArrowException, OSError, ValueError) as exc:
        return f"its Parquet footer cannot be read ({str(exc).splitlines()[0][:200]})"
    return schema_problem(actual, schema) if schema is not None else None


def _stat_problem(path: Path) -> tuple[os.stat_result | None, str | None]:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None, "missing"
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror or exc})"
    if not stat.S_ISREG(st.st_mode):
        return None, "not a regular file"
    return st, None


def quick_check(path: Path, recorded: FileDigest | None, schema=None) -> str | None:
    """Size and Parquet footer of one file; the problem, or None when it looks intact.

    ``schema``: the table's Arrow schema, which the footer's must fit (see
    :func:`schema_problem`).

    A file found intact is remembered by its size, modification time and inode, so a stage that
    opens the store again pays only a ``stat``.
    """
    st, problem = _stat_problem(path)
    if problem:
        return problem
    if recorded is not None and st.st_size != recorded.size_bytes:
        return f"{st.st_size} bytes, the manifest records {recorded.size_bytes}"
    key = (str(path), st.st_size, st.st_mtime_ns, st.st_ino, recorded, id(schema))
    if key in _QUICK_OK:
        return None
    try:
        problem = _footer_problem(path, st.st_size, schema)
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if problem is None:
        if len(_QUICK_OK) > _QUICK_MAX:
            _QUICK_OK.clear()
        _QUICK_OK[key] = None
    return problem


def full_check(path: Path, recorded: FileDigest | None, schema=None) -> str | None:
    """:func:`quick_check`, then the sha256 of the whole file against the recorded one."""
    problem = quick_check(path, recorded, schema)
    if problem or recorded is None:
        return problem
    try:
        st = os.stat(path)
        key = (str(path), st.st_size, st.st_mtime_ns, st.st_ino, recorded)
        if key in _FULL_OK:  # hashed already by this process, unchanged since
            return None
        got = hash_file(path)
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if got.sha256 != recorded.sha256:
        return (
            f"its sha256 {got.sha256[:12]}... differs from the recorded {recorded.sha256[:12]}..."
        )
    if len(_FULL_OK) > _QUICK_MAX:
        _FULL_OK.clear()
    _FULL_OK[key] = None
    return None
