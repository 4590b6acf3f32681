"""Transactions: the one way anything writes to a store.

>>> with store.transaction(purpose="validate") as tx:    # doctest: +SKIP
...     tx.replace("flags", table)
...     tx.commit()

A transaction

1. takes the store's write lock (:mod:`mpvbench.store._lock`);
2. finishes the clean-up of any earlier transaction that was interrupted (see below);
3. writes its journal ``.txn/<txid>.json`` and flushes it, before it writes any data file;
4. writes new files only under names that start with its id ``<txid>``, each through a
   :class:`~mpvbench.store._integrity.HashingSink` that computes the file's sha256 as it is
   written (:meth:`Transaction.new_sink`, :meth:`Transaction.append`; a file written elsewhere,
   by an ingest worker, is registered with its digest through :meth:`Transaction.add_file`);
5. on :meth:`Transaction.commit`: flushes every new file and folder, notes in the journal the
   committed files it will drop (a ``replace``), replaces ``manifest.json`` in one rename (the
   manifest lists every committed file with its size and sha256), rewrites the catalog, deletes
   the dropped files and finally its journal.

A crash before the manifest's rename leaves the store as before, one after it the store as after.
Either way the journal survives, and the next transaction deletes exactly the files it can prove
the interrupted one wrote (its id prefix, not in the manifest) or dropped (listed in its journal,
not in the manifest). A file that no journal accounts for is never deleted, whoever put it there.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench import _schema
from mpvbench._faults import checkpoint
from mpvbench.errors import StoreError
from mpvbench.store._files import (
    FILES_KEY,
    JOURNAL_DIR,
    MANIFEST,
    TABLE_DIRS,
    committed_files,
    fsync_path,
    read_manifest,
    recorded_digests,
    table_files,
    write_json_atomic,
    write_manifest,
)
from mpvbench.store._integrity import FileDigest, HashingSink, hash_file, quick_check
from mpvbench.store._lock import StoreLock
from mpvbench.store._views import write_catalog

if TYPE_CHECKING:
    from mpvbench.store import Store

log = logging.getLogger(__name__)

PARQUET_OPTIONS = {"compression": "lz4"}
#: How the catalog's views name the files (recorded in the manifest; a store whose catalog was
#: written with absolute paths gets a new one at its next write)
CATALOG_PATHS = "relative"


def new_txid() -> str:
    """A transaction id: UTC time, process id and random bits (sortable by time)."""
    return f"{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}-{os.getpid()}-{secrets.token_hex(3)}"


def _journals(root: Path) -> list[Path]:
    folder = root / JOURNAL_DIR
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix == ".json" and p.is_file())


def _staged_by(root: Path, txid: str) -> list[Path]:
    """Files under the table folders whose names carry ``txid`` as their prefix."""
    found = []
    for table in TABLE_DIRS:
        base = root / table
        if base.is_dir():
            found.extend(p for p in base.rglob(f"{txid}*") if p.is_file() and not p.is_symlink())
    return found


def recover(root: Path, manifest: dict[str, Any]) -> list[str]:
    """Finish the clean-up of interrupted transactions; return the files removed.

    Call only while holding the store's lock.
    """
    keep = committed_files(manifest)
    removed: list[str] = []
    journals = _journals(root)
    for journal in journals:
        txid = journal.stem
        try:
            info = json.loads(journal.read_text(encoding="utf-8"))
        except (OSError, ValueError, UnicodeError):
            info = {}
        candidates = {p.relative_to(root).as_posix() for p in _staged_by(root, txid)}
        candidates.update(r for r in info.get("drop", []) if isinstance(r, str))
        for rel in sorted(candidates - keep):
            path = root / rel
            if ".." in Path(rel).parts or not path.is_file():
                continue
            path.unlink()
            removed.append(rel)
            checkpoint("orphan removed")
        _remove_empty_dirs(root)
        journal.unlink()
    for stale in (f"{MANIFEST}.tmp", "catalog.duckdb.tmp", "catalog.duckdb.tmp.wal"):
        path = root / stale
        if path.is_file():
            path.unlink()
            removed.append(stale)
    catalog = root / "catalog.duckdb"
    if manifest["generation"] and (
        journals
        or not catalog.exists()
        or catalog.stat().st_mtime < (root / MANIFEST).stat().st_mtime
        or manifest.get("catalog_paths") != CATALOG_PATHS  # written with absolute paths
    ):
        write_catalog(root, manifest)  # a crash after the last commit left it stale
    return removed


def _remove_empty_dirs(root: Path) -> None:
    for table in TABLE_DIRS:
        base = root / table
        if not base.is_dir():
            continue
        for folder in sorted((p for p in base.rglob("*") if p.is_dir()), reverse=True):
            if not any(folder.iterdir()):
                folder.rmdir()


class Transaction:
    """A set of changes to a store that becomes visible at once, or not at all.

    Use :meth:`mpvbench.store.Store.transaction` to make one.

    Attributes
    ----------
    id : str
        The transaction's id; every file it writes starts with it.
    manifest : dict
        The committed manifest when the transaction began.
    """

    def __init__(
        self,
        store: Store,
        *,
        lock_timeout: float = 600.0,
        purpose: str = "write",
        on_wait: Callable[[str], None] | None = None,
    ):
        self.store = store
        self.root = store.path
        self.id = new_txid()
        self.purpose = purpose
        self._lock = StoreLock(self.root, timeout=lock_timeout, purpose=purpose, on_wait=on_wait)
        self._new: dict[str, list[str]] = {t: [] for t in TABLE_DIRS}
        self._sinks: dict[str, HashingSink] = {}
        self._digests: dict[str, FileDigest] = {}
        #: new files whose checksum had to be computed at commit by reading them (registered
        #: without a digest); the project's own writers never need it
        self.hashed_at_commit: list[str] = []
        self._replace: set[str] = set()
        self._meta: dict[str, Any] = {}
        self._counter = 0
        self._active = False
        self.committed = False
        self.manifest: dict[str, Any] = {}

    # -- life cycle -----------------------------------------------------------------------------
    def __enter__(self) -> Transaction:
        root = self.root
        if root.exists() and not root.is_dir():
            raise StoreError(f"{root} exists and is not a folder")
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{root}: cannot create the store folder ({exc.strerror})") from exc
        self._lock.acquire()
        try:
            self.manifest = read_manifest(root)
            recover(root, self.manifest)
            (root / JOURNAL_DIR).mkdir(exist_ok=True)
            self._write_journal()
            fsync_path(root / JOURNAL_DIR)
            checkpoint("journal written")
        except OSError as exc:
            self._lock.release()
            raise StoreError(
                f"{root}: cannot write to the store ({exc.strerror or exc}); nothing was changed"
            ) from exc
        except BaseException:
            self._lock.release()
            raise
        self._active = True
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if not self.committed:
                self.abort()
        finally:
            self._active = False
            self._lock.release()

    def _write_journal(self, drop: list[str] | None = None) -> None:
        info = {"txid": self.id, "pid": os.getpid(), "purpose": self.purpose, "drop": drop or []}
        write_json_atomic(self.root / JOURNAL_DIR / f"{self.id}.json", info)

    def _check_active(self) -> None:
        if not self._active or self.committed:
            raise StoreError("the transaction is not open (use `with store.transaction() as tx`)")

    @staticmethod
    def _check_table(table: str) -> None:
        if table not in _schema.TABLES:
            raise StoreError(f"unknown table {table!r}; known: {', '.join(_schema.TABLES)}")

    # -- staging --------------------------------------------------------------------------------
    def new_name(self, table: str, folder: str | None = None, *, suffix: str = ".parquet") -> str:
        """A fresh relative path for a new file of ``table`` (not registered yet)."""
        self._check_table(table)
        self._counter += 1
        base = folder or table
        if not (base == table or base.startswith(table + "/")):
            raise StoreError(f"{base!r} is not inside the {table!r} folder")
        return f"{base}/{self.id}-{self._counter:05d}{suffix}"

    def new_file(self, table: str, folder: str | None = None) -> Path:
        """A fresh path for a file of ``table`` that the caller writes; registered at once.

        The file must exist at :meth:`commit` and have the table's columns. Its checksum is
        computed at commit by reading it: prefer :meth:`new_sink`, which computes it while the
        file is written.
        """
        self._check_active()
        rel = self.new_name(table, folder)
        (self.root / rel).parent.mkdir(parents=True, exist_ok=True)
        self._new[table].append(rel)
        return self.root / rel

    def new_sink(self, table: str, folder: str | None = None) -> HashingSink:
        """A new file of ``table``, open for writing, that hashes what is written; registered.

        >>> sink = tx.new_sink("quarantine")                       # doctest: +SKIP
        >>> with pq.ParquetWriter(sink.output_stream(), schema) as writer:   # doctest: +SKIP
        ...     writer.write_table(table)
        >>> sink.close()                                           # doctest: +SKIP

        The size and sha256 the manifest records are those of the bytes written; a sink still
        open at :meth:`commit` is closed there.
        """
        path = self.new_file(table, folder)
        rel = path.relative_to(self.root).as_posix()
        sink = HashingSink(path)
        self._sinks[rel] = sink
        return sink

    def add_file(self, table: str, rel: str, *, digest: FileDigest | None = None) -> None:
        """Register a file of ``table`` written under this transaction's id (e.g. by a worker).

        Parameters
        ----------
        digest : FileDigest, optional
            Its size and sha256, computed while it was written (a :class:`HashingSink`'s
            ``digest``); without one the file is hashed at commit.
        """
        self._check_active()
        self._check_table(table)
        path = Path(rel)
        if not (path.parts and path.parts[0] == table and path.name.startswith(self.id)):
            raise StoreError(f"{rel}: not a file of this transaction in the {table!r} folder")
        rel = path.as_posix()
        self._new[table].append(rel)
        if digest is not None:
            self._digests[rel] = digest

    def discard_file(self, table: str, rel: str) -> None:
        """Remove a file this transaction wrote and forget it."""
        self._check_active()
        if rel in self._new[table]:
            self._new[table].remove(rel)
        sink = self._sinks.pop(rel, None)
        if sink is not None:
            sink.close()
        self._digests.pop(rel, None)
        if Path(rel).name.startswith(self.id):
            (self.root / rel).unlink(missing_ok=True)

    def append(self, table: str, data: pa.Table) -> str | None:
        """Add the rows of ``data`` (with exactly the table's columns) as a new file."""
        self._check_active()
        self._check_table(table)
        schema = _schema.TABLES[table]
        if data.schema.names != schema.names:
            raise StoreError(
                f"table {table!r} has the columns {', '.join(schema.names)}, "
                f"got {', '.join(data.schema.names)}"
            )
        try:
            data = data.cast(schema)
        except (pa.ArrowInvalid, pa.ArrowTypeError, ValueError) as exc:
            raise StoreError(f"table {table!r}: {exc}") from exc
        if table == "systems" and self._new["systems"]:
            raise StoreError("the systems table takes one file per transaction (use replace)")
        sink = self.new_sink(table)
        try:
            pq.write_table(data, sink.output_stream(), **PARQUET_OPTIONS)
        finally:
            sink.close()
        checkpoint(f"{table} written")
        return sink.path.relative_to(self.root).as_posix()

    def replace(self, table: str, data: pa.Table | None) -> str | None:
        """At commit, the table holds exactly ``data`` (``None``: no rows)."""
        self._check_active()
        self._check_table(table)
        for rel in list(self._new[table]):
            self.discard_file(table, rel)
        self._replace.add(table)
        if data is None or (data.num_rows == 0 and table != "systems"):
            return None
        return self.append(table, data)

    def set(self, key: str, value: Any) -> None:
        """Record a JSON value in the manifest (e.g. ``last_ingest``)."""
        if key in TABLE_DIRS or key in ("format_version", "generation", FILES_KEY, "catalog_paths"):
            raise StoreError(f"{key!r} is reserved in the manifest")
        self._meta[key] = value

    @property
    def has_changes(self) -> bool:
        return bool(any(self._new.values()) or self._replace or self._meta)

    # -- ending ---------------------------------------------------------------------------------
    def commit(self) -> bool:
        """Publish every change at once; ``False`` (and nothing written) when there are none."""
        self._check_active()
        if not any(self._new.values()) and not self._replace:
            self.abort()
            self.committed = True
            return False
        root = self.root
        manifest = dict(self.manifest)
        digests = self._new_digests()
        for table in TABLE_DIRS:
            new = self._new[table]
            if table == "systems":
                if new:
                    manifest["systems"] = new[-1]
                elif table in self._replace:
                    manifest["systems"] = None
            elif table in self._replace:
                manifest[table] = list(new)
            else:
                manifest[table] = table_files(manifest, table) + new
        folders = set()
        for rels in self._new.values():
            for rel in rels:
                fsync_path(root / rel)
                folders.add((root / rel).parent)
        for folder in folders:
            fsync_path(folder)
        checkpoint("files flushed")
        drop = sorted(committed_files(self.manifest) - committed_files(manifest))
        if drop:
            self._write_journal(drop)
            checkpoint("journal updated")
        manifest.update(self._meta)
        manifest[FILES_KEY] = self._recorded(manifest, digests)
        manifest["catalog_paths"] = CATALOG_PATHS
        manifest["generation"] = int(self.manifest["generation"]) + 1
        try:
            write_manifest(root, manifest)
        except OSError:
            try:  # the rename may have happened before a later step (a folder flush) failed
                renamed = read_manifest(root)["generation"] == manifest["generation"]
            except StoreError:
                renamed = False
            if not renamed:
                raise
        self.committed = True
        self.manifest = manifest
        try:
            write_catalog(root, manifest)
        except Exception as exc:  # noqa: BLE001 - derived data: rebuilt by the next write
            (root / "catalog.duckdb").unlink(missing_ok=True)
            log.warning(
                "%s: catalog.duckdb not written (%s); the next write rebuilds it", root, exc
            )
        try:
            self._finish(drop)
        except OSError as exc:  # committed; the next transaction finishes the clean-up
            log.warning("%s: clean-up after the commit interrupted (%s)", root, exc)
        return True

    def _new_digests(self) -> dict[str, FileDigest]:
        """Size and sha256 of every new file: from its sink, from :meth:`add_file`, or (for a
        file written to a bare :meth:`new_file` path) read now."""
        out: dict[str, FileDigest] = {}
        for rels in self._new.values():
            for rel in rels:
                path = self.root / rel
                sink = self._sinks.get(rel)
                if sink is not None:
                    sink.close()
                    digest = sink.digest
                elif rel in self._digests:
                    digest = self._digests[rel]
                else:
                    digest = None
                try:
                    size = os.stat(path).st_size
                except FileNotFoundError:
                    raise StoreError(
                        f"{rel}: registered with the transaction but not written"
                    ) from None
                if digest is None:
                    log.debug("%s: no checksum given when it was written; hashing it now", rel)
                    digest = hash_file(path)
                    self.hashed_at_commit.append(rel)
                elif size != digest.size_bytes:
                    raise StoreError(
                        f"{rel}: {size} bytes on disk but {digest.size_bytes} were written; the "
                        "file changed after it was written"
                    )
                out[rel] = digest
        return out

    def _recorded(
        self, manifest: dict[str, Any], new: dict[str, FileDigest]
    ) -> dict[str, dict[str, Any]]:
        """The manifest's ``files`` entry: every committed file with its size and sha256.

        Files of a store written before checksums were recorded get theirs now, once, unless
        they fail the quick check (a damaged file's checksum is never recorded as if it were
        good; ``mpvbench check`` names it).
        """
        old = recorded_digests(self.manifest)
        out: dict[str, dict[str, Any]] = {}
        migrated = 0
        for rel in sorted(committed_files(manifest)):
            digest = new.get(rel) or old.get(rel)
            if digest is None:
                path = self.root / rel
                if quick_check(path, None) is not None:
                    log.warning("%s: damaged; its checksum is not recorded", rel)
                    continue
                digest = hash_file(path)
                migrated += 1
            out[rel] = digest.to_json()
        if migrated:
            log.info(
                "%s: recorded the checksums of %d files written before checksums were kept",
                self.root,
                migrated,
            )
        return out

    def _finish(self, drop: list[str]) -> None:
        root = self.root
        for rel in drop:
            (root / rel).unlink(missing_ok=True)
            checkpoint("dropped file removed")
        _remove_empty_dirs(root)
        (root / JOURNAL_DIR / f"{self.id}.json").unlink(missing_ok=True)
        checkpoint("journal removed")

    def abort(self) -> None:
        """Forget every change and remove the files this transaction wrote."""
        for sink in self._sinks.values():
            sink.close()
        self._sinks.clear()
        self._digests.clear()
        for path in _staged_by(self.root, self.id):
            path.unlink(missing_ok=True)
        for rels in self._new.values():
            rels.clear()
        self._replace.clear()
        _remove_empty_dirs(self.root)
        (self.root / JOURNAL_DIR / f"{self.id}.json").unlink(missing_ok=True)
