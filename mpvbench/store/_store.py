"""The store's implementation; :mod:`mpvbench.store` exports it (imported on first use)."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import duckdb
import pandas as pd

from mpvbench import _schema
from mpvbench.errors import StoreError
from mpvbench.store import default_store_path
from mpvbench.store._files import (
    JOURNAL_DIR,
    MANIFEST,
    TABLE_DIRS,
    committed_files,
    read_manifest,
    recorded_digests,
    table_files,
)
from mpvbench.store._integrity import (
    FileDigest,
    FileProblem,
    full_check,
    quick_check,
    repair_command,
)
from mpvbench.store._txn import Transaction
from mpvbench.store._views import VIEWS, create_views, sql_str

#: what this module defines (the package :mod:`mpvbench.store` exports it with the others)
__all__ = ["Store", "open_store", "check_read_only", "READ_ONLY_STATEMENTS", "INGEST_TABLES"]

#: Statement types that ``Store.sql`` runs: queries only. Everything else (``COPY``, ``ATTACH``,
#: ``CREATE``, ``INSERT``, ``EXPORT``, ``SET``, ``INSTALL``/``LOAD``, ``PRAGMA``, ``CALL``) is refused.
READ_ONLY_STATEMENTS = frozenset({"SELECT", "EXPLAIN"})
#: The tables an ingest writes (and reads back: the de-duplication index, the ingested files).
INGEST_TABLES = ("readings", "quarantine", "duplicates", "ingests", "systems", "releases")


def check_read_only(query: str) -> None:
    """Raise :class:`StoreError` unless every statement of ``query`` only reads."""
    try:
        statements = duckdb.extract_statements(query)
    except duckdb.Error as exc:
        raise StoreError(f"query failed: {exc}".splitlines()[0]) from exc
    for statement in statements:
        kind = statement.type.name
        if kind not in READ_ONLY_STATEMENTS:
            raise StoreError(
                f"{kind} statements are not allowed: queries over the store are read-only "
                "(SELECT, WITH, FROM, DESCRIBE, SUMMARIZE, EXPLAIN); to save a result, use "
                "`mpvbench query ... --format csv > file.csv` or pandas"
            )


def _filters(
    system_ids: Sequence[str] | str | None, start: Any, end: Any
) -> tuple[list[str], list[Any]]:
    """``WHERE`` terms and parameters for a system list and a half-open ``[start, end)``
    (naive bounds are UTC)."""
    where: list[str] = []
    params: list[Any] = []
    if isinstance(system_ids, str):
        system_ids = [system_ids]
    if system_ids is not None:
        if not system_ids:
            where.append("false")
        else:
            where.append(f"system_id IN ({', '.join('?' for _ in system_ids)})")
            params.extend(system_ids)
    for bound, op in ((start, ">="), (end, "<")):
        if bound is not None:
            ts = pd.Timestamp(bound)
            ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
            where.append(f"ts {op} ?")
            params.append(ts.to_pydatetime())
    return where, params


class Store:
    """A folder of Parquet files with a manifest, queried through DuckDB views.

    Parameters
    ----------
    path : str or Path
        The store folder. It need not exist for reading (an empty store then has empty tables);
        the first write (an ingest) creates it.
    allow_paths : sequence of path, optional
        Files or folders outside the store that :meth:`sql` may read as well (for example a
        CSV of your own to join with the readings). By default queries read only the store.

    Notes
    -----
    Queries are read-only: :meth:`sql` runs only ``SELECT``-like statements, on a DuckDB
    connection that cannot reach files outside the store (``enable_external_access = false``
    with the store folder and ``allow_paths`` as the only allowed places, configuration locked).
    Writes go through :meth:`transaction`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        allow_paths: Sequence[str | os.PathLike[str]] = (),
    ):
        self.path = Path(path)
        self.allow_paths = [Path(p) for p in allow_paths]
        self._con: duckdb.DuckDBPyConnection | None = None
        self._generation: int | None = None
        self._tmpdir: str | None = None

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r})"

    # -- state -------------------------------------------------------------------------------
    @property
    def manifest(self) -> dict[str, Any]:
        """The committed manifest (read afresh)."""
        if self.path.exists() and not self.path.is_dir():
            raise StoreError(f"{self.path} is not a folder")
        return read_manifest(self.path)

    @property
    def exists(self) -> bool:
        """True when the folder holds a committed store."""
        return (self.path / MANIFEST).is_file()

    def files(self, table: str) -> list[Path]:
        """Absolute paths of the committed Parquet files of one table."""
        if table not in VIEWS:
            raise StoreError(f"unknown table {table!r}; known: {', '.join(VIEWS)}")
        return [(self.path / rel).resolve() for rel in table_files(self.manifest, table)]

    def transaction(
        self,
        *,
        lock_timeout: float = 600.0,
        purpose: str = "write",
        on_wait: Callable[[str], None] | None = None,
    ) -> Transaction:
        """A write transaction (holds the store's lock); see :mod:`mpvbench.store._txn`.

        >>> with store.transaction(purpose="validate") as tx:   # doctest: +SKIP
        ...     tx.replace("flags", table)
        ...     tx.commit()

        Parameters
        ----------
        lock_timeout : float
            Seconds to wait for another writer [s].
        purpose : str
            What the transaction does, shown to a process that waits for the lock.
        on_wait : callable, optional
            Called with a message when the lock is busy and the transaction starts waiting.
        """
        self.close()
        return Transaction(self, lock_timeout=lock_timeout, purpose=purpose, on_wait=on_wait)

    def connection(self) -> duckdb.DuckDBPyConnection:
        """A read-only in-memory DuckDB connection with the store's views.

        A new connection is made after each commit (the files it may read are fixed when it is
        made). It reads only the store folder and ``allow_paths``.
        """
        manifest = self.manifest
        if self._con is not None and self._generation == manifest["generation"]:
            return self._con
        self.close()
        self._tmpdir = tempfile.mkdtemp(prefix="mpvbench-duckdb-")
        con = duckdb.connect()
        try:
            con.execute("SET TimeZone = 'UTC'")
            try:  # stdout carries --json output; in Jupyter DuckDB refuses the setting itself
                con.execute("SET enable_progress_bar = false")
            except duckdb.Error:
                pass
            con.execute(f"SET temp_directory = {sql_str(self._tmpdir)}")
            allowed = [str(self.path.resolve()) + os.sep]
            allowed += [str(p.resolve()) + (os.sep if p.is_dir() else "") for p in self.allow_paths]
            dirs = [a for a in allowed if a.endswith(os.sep)]
            files = [a for a in allowed if not a.endswith(os.sep)]
            con.execute(f"SET allowed_directories = [{', '.join(map(sql_str, dirs))}]")
            if files:
                con.execute(f"SET allowed_paths = [{', '.join(map(sql_str, files))}]")
            con.execute("SET enable_external_access = false")
            con.execute("SET autoinstall_known_extensions = false")
            con.execute("SET autoload_known_extensions = false")
            create_views(con, self.path, manifest)
            con.execute("SET lock_configuration = true")
        except BaseException:
            con.close()
            raise
        self._con = con
        self._generation = manifest["generation"]
        return con

    def close(self) -> None:
        if self._con is not None:
            self._con.close()
            self._con = None
            self._generation = None
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order varies
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    # -- queries -----------------------------------------------------------------------------
    def sql(self, query: str, params: Sequence[Any] | None = None) -> pd.DataFrame:
        """Run a read-only SQL query over the store's views and return a pandas DataFrame.

        Views: ``readings``, ``systems``, ``quarantine``, ``duplicates``, ``ingests``,
        ``flags``, ``profiles`` (see the README for their columns). Only ``SELECT``-like
        statements run; files outside the store cannot be read (see ``allow_paths``).
        """
        check_read_only(query)
        try:
            rel = self.connection().execute(query, params or [])
            if rel.description is None:
                return pd.DataFrame()
            return rel.df()
        except duckdb.Error as exc:
            raise StoreError(f"query failed: {exc}".splitlines()[0]) from exc

    def table(self, name: str) -> pd.DataFrame:
        """A whole table as a DataFrame."""
        if name not in VIEWS:
            raise StoreError(f"unknown table {name!r}; known: {', '.join(VIEWS)}")
        return self.sql(f"SELECT * FROM {name}")

    def readings(
        self,
        system_ids: Sequence[str] | str | None = None,
        start: Any = None,
        end: Any = None,
        columns: Sequence[str] | None = None,
    ) -> pd.DataFrame:
        """Normalised raw readings, sorted by system and time.

        Parameters
        ----------
        system_ids : str or sequence of str, optional
            Only these systems.
        start, end : datetime-like, optional
            Half-open interval ``[start, end)``; naive values are taken as UTC.
        columns : sequence of str, optional
            Columns to return (default: all of ``mpvbench._schema.READINGS``).
        """
        cols = list(columns) if columns else [f.name for f in _schema.READINGS]
        unknown = set(cols) - set(_schema.READINGS.names)
        if unknown:
            raise StoreError(f"unknown readings columns: {', '.join(sorted(unknown))}")
        where, params = _filters(system_ids, start, end)
        query = f"SELECT {', '.join(cols)} FROM readings"
        if where:
            query += " WHERE " + " AND ".join(where)
        if "system_id" in cols and "ts" in cols:
            query += " ORDER BY system_id, ts"
        return self.sql(query, params)

    def profiles(
        self,
        system_ids: Sequence[str] | str | None = None,
        start: Any = None,
        end: Any = None,
        wide: bool = False,
    ) -> pd.DataFrame:
        """The resampled, gap-filled profiles (``mpvbench profiles`` builds them).

        Parameters
        ----------
        system_ids : str or sequence of str, optional
            Only these systems.
        start, end : datetime-like, optional
            Half-open interval ``[start, end)`` of interval starts; naive values are UTC.
        wide : bool
            False: long table (``mpvbench._schema.PROFILES``: system_id, ts, p_w [W], e_wh [Wh],
            source, coverage, fill_reason, profile_id), sorted by system and time. True: mean
            power ``p_w`` [W] with one column per system and a tz-aware UTC ``DatetimeIndex``
            of interval starts (NaN where missing).
        """
        where, params = _filters(system_ids, start, end)
        cols = ", ".join(_schema.PROFILES.names)
        query = f"SELECT {cols} FROM profiles"
        if where:
            query += " WHERE " + " AND ".join(where)
        df = self.sql(query + " ORDER BY system_id, ts", params)
        if df.empty:
            df = pd.DataFrame({f.name: pd.Series(dtype=object) for f in _schema.PROFILES})
            df["ts"] = pd.Series(dtype="datetime64[us, UTC]")
        if not wide:
            return df
        table = df.pivot(index="ts", columns="system_id", values="p_w")
        table.index = pd.DatetimeIndex(table.index).tz_convert("UTC")
        table.columns.name = None
        return table.astype(float)

    def systems(self) -> pd.DataFrame:
        """One row per system (metadata), sorted by ``system_id``."""
        return self.sql("SELECT * FROM systems ORDER BY system_id")

    def quarantine(self) -> pd.DataFrame:
        """Rejected rows with their raw text and reason."""
        return self.sql("SELECT * FROM quarantine ORDER BY source_file, source_row")

    def ingests(self) -> pd.DataFrame:
        """One row per raw file and ingest."""
        return self.sql("SELECT * FROM ingests ORDER BY started_at, path")

    def flags(self) -> pd.DataFrame:
        """Flagged periods of the last validation, sorted by system, check and start."""
        return self.sql('SELECT * FROM flags ORDER BY system_id, "check", start')

    # -- integrity ---------------------------------------------------------------------------
    def digests(self) -> dict[str, FileDigest]:
        """Size and sha256 the manifest records per committed file (relative path -> digest);
        files of a store written before checksums were kept have none until its next write."""
        return recorded_digests(self.manifest)

    def verify(
        self, tables: Sequence[str] | None = None, *, full: bool = False, schemas: bool = True
    ) -> list[FileProblem]:
        """Missing or damaged committed files of ``tables`` (default: all).

        Parameters
        ----------
        tables : sequence of str, optional
            Only the files of these tables.
        full : bool
            False: size and Parquet footer (a few kilobytes per file, what every stage checks
            on open). True: also the sha256 of every file against the manifest's, and files
            without a recorded checksum are listed (kind ``unrecorded``).
        schemas : bool
            Also compare each file's column names and types (from its footer) with its
            table's (a column rewritten as strings is damage).

        Returns
        -------
        list of FileProblem
            Empty when every file is intact.
        """
        manifest = self.manifest
        recorded = recorded_digests(manifest)
        problems: list[FileProblem] = []
        check = full_check if full else quick_check
        for table in tables if tables is not None else TABLE_DIRS:
            if table not in TABLE_DIRS:
                raise StoreError(f"unknown table {table!r}; known: {', '.join(TABLE_DIRS)}")
            for rel in dict.fromkeys(table_files(manifest, table)):
                digest = recorded.get(rel)
                schema = _schema.TABLES[table] if schemas else None
                problem = check(self.path / rel, digest, schema)
                if problem == "missing":
                    problems.append(FileProblem(rel, table, "missing", "missing"))
                elif problem:
                    problems.append(FileProblem(rel, table, f"damaged: {problem}"))
                elif full and digest is None:
                    problems.append(
                        FileProblem(
                            rel,
                            table,
                            "no checksum recorded (written before mpvbench kept checksums; "
                            "the next write to the store records it)",
                            "unrecorded",
                        )
                    )
        return problems

    def require_intact(
        self,
        tables: Sequence[str],
        *,
        command: str = "this command",
        schemas: bool = True,
        full: Sequence[str] = (),
    ) -> None:
        """Raise :class:`StoreError` naming the first missing or damaged file of ``tables``.

        The cheap check every stage runs on the tables it reads when it opens the store: size
        and Parquet footer of each file (see :meth:`verify`); the tables in ``full`` (small
        ones a stage reads whole, such as ``profiles``) are checked against their sha256 too.
        """
        problems = self.verify([t for t in tables if t not in full], schemas=schemas)
        if full:
            problems += [
                p for p in self.verify(full, full=True, schemas=schemas) if p.kind != "unrecorded"
            ]
        if not problems:
            return
        first = problems[0]
        more = f" ({len(problems) - 1} more)" if len(problems) > 1 else ""
        raise StoreError(
            f"{self.path}/{first.rel}: {first.problem}{more}; {command} needs the "
            f"{first.table} table; {repair_command(first.table, self.path)}; "
            f"`mpvbench check --store {self.path}` lists every damaged file"
        )

    def leftovers(self) -> list[str]:
        """Files in the store's folders that the manifest does not list.

        Files of an interrupted transaction (its journal is in ``.txn/``) are removed by the
        next write; any other unlisted file is not the store's and is never removed. Both are
        invisible to every query.
        """
        listed = committed_files(self.manifest)
        found = []
        for table in TABLE_DIRS:
            base = self.path / table
            if base.exists():
                for path in sorted(base.rglob("*")):
                    rel = path.relative_to(self.path).as_posix()
                    if path.is_file() and rel not in listed:
                        found.append(rel)
        for name in (f"{MANIFEST}.tmp", "catalog.duckdb.tmp"):
            if (self.path / name).exists():
                found.append(name)
        journal = self.path / JOURNAL_DIR
        if journal.is_dir():
            found.extend(f"{JOURNAL_DIR}/{p.name}" for p in sorted(journal.iterdir()))
        return found

    def check(self) -> list[str]:
        """Consistency checks of the committed state; returns a list of problems (empty = good).

        Checks that the manifest can be read, every listed file is intact (its size and sha256
        are those the manifest records, its Parquet footer reads), readings are unique per
        system and time, and each ingested file's accounting holds:
        rows read = accepted + quarantined + duplicates + skipped, with those numbers matching
        the rows actually stored.
        """
        problems: list[str] = []
        try:
            _ = self.manifest
        except StoreError as exc:
            return [str(exc)]
        for problem in self.verify(full=True):
            if problem.kind == "missing":
                problems.append(f"missing file {problem.rel}")
            elif problem.kind == "damaged":
                problems.append(f"unreadable file {problem.rel}: {problem.problem}")
        if problems:
            return problems
        dup = self.sql(
            "SELECT system_id, ts, count(*) AS n FROM readings GROUP BY 1, 2 HAVING n > 1 LIMIT 5"
        )
        for row in dup.itertuples():
            problems.append(f"duplicate reading {row.system_id} {row.ts} ({row.n} rows)")
        acc = self.sql(
            """
            WITH r AS (SELECT ingest_id, source_file, count(*) AS n FROM readings GROUP BY 1, 2),
                 q AS (SELECT ingest_id, source_file, count(*) AS n FROM quarantine GROUP BY 1, 2),
                 d AS (SELECT ingest_id, source_file, count(*) AS n FROM duplicates GROUP BY 1, 2)
            SELECT i.path, i.ingest_id, i.rows_read, i.rows_accepted, i.rows_quarantined,
                   i.rows_duplicate, i.rows_joined, coalesce(i.rows_skipped, 0) AS rows_skipped,
                   coalesce(i.rows_combined, 0) AS rows_combined,
                   coalesce(r.n, 0) AS stored_r, coalesce(q.n, 0) AS stored_q,
                   coalesce(d.n, 0) AS stored_d
            FROM ingests i
            LEFT JOIN r ON r.ingest_id = i.ingest_id AND r.source_file = i.path
            LEFT JOIN q ON q.ingest_id = i.ingest_id AND q.source_file = i.path
            LEFT JOIN d ON d.ingest_id = i.ingest_id AND d.source_file = i.path
            WHERE i.status IN ('ok', 'partial')
            """
        )
        for row in acc.itertuples():
            if row.rows_read != (
                row.rows_accepted + row.rows_quarantined + row.rows_duplicate + row.rows_skipped
            ):
                problems.append(
                    f"{row.path}: rows read != accepted + quarantined + duplicates + skipped"
                )
            own = row.rows_accepted - row.rows_joined - row.rows_combined  # readings of its own
            if (row.stored_r, row.stored_q, row.stored_d) != (
                own,
                row.rows_quarantined,
                row.rows_duplicate,
            ):
                problems.append(
                    f"{row.path}: stored rows ({row.stored_r}, {row.stored_q}, {row.stored_d}) "
                    f"differ from the manifest ({own}, {row.rows_quarantined}, "
                    f"{row.rows_duplicate})"
                )
        orphan_rows = self.sql(
            "SELECT count(*) AS n FROM readings WHERE ingest_id NOT IN (SELECT ingest_id FROM ingests)"
        )
        if int(orphan_rows.n.iloc[0]):
            problems.append("readings from an ingest that the ingests table does not list")
        return problems


def open_store(
    path: str | os.PathLike[str] | None = None,
    *,
    allow_paths: Sequence[str | os.PathLike[str]] = (),
) -> Store:
    """Open the store at ``path`` (default: ``$MPVBENCH_STORE``, else ``./mpvbench-store``).

    Parameters
    ----------
    path : path, optional
        The store folder.
    allow_paths : sequence of path, optional
        Files or folders outside the store that queries may read (see :class:`Store`).
    """
    return Store(default_store_path() if path is None else path, allow_paths=allow_paths)
