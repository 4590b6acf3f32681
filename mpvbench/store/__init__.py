"""The store: Parquet files queried through DuckDB.

>>> import mpvbench
>>> store = mpvbench.open_store("mpvbench-store")          # doctest: +SKIP
>>> store.readings(system_ids=["1a"], start="2024-06-01")   # doctest: +SKIP
>>> store.sql("SELECT system_id, count(*) FROM readings GROUP BY 1")   # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import duckdb
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench import _schema
from mpvbench.errors import StoreError
from mpvbench.store._files import read_manifest

__all__ = ["Store", "open_store", "default_store_path", "VIEWS"]

#: DuckDB views of a store and the Arrow schema of each.
VIEWS: dict[str, pa.Schema] = {
    "readings": _schema.READINGS,
    "systems": _schema.SYSTEMS,
    "quarantine": _schema.QUARANTINE,
    "duplicates": _schema.DUPLICATES,
    "ingests": _schema.INGESTS,
}

_DUCK_TYPES = {
    pa.string(): "VARCHAR",
    pa.float64(): "DOUBLE",
    pa.int64(): "BIGINT",
    pa.bool_(): "BOOLEAN",
    _schema.UTC_TS: "TIMESTAMPTZ",
}


def default_store_path() -> Path:
    """``$MPVBENCH_STORE`` if set, else ``./mpvbench-store``."""
    return Path(os.environ.get("MPVBENCH_STORE") or "mpvbench-store")


def _sql_str(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def view_sql(name: str, files: Sequence[str]) -> str:
    """``CREATE VIEW`` statement of one table over the given Parquet files (absolute paths)."""
    schema = VIEWS[name]
    if not files:
        cols = ", ".join(f"CAST(NULL AS {_DUCK_TYPES[f.type]}) AS {f.name}" for f in schema)
        return f"CREATE OR REPLACE VIEW {name} AS SELECT {cols} WHERE false"
    listing = ", ".join(_sql_str(f) for f in files)
    cols = ", ".join(f.name for f in schema)
    return (
        f"CREATE OR REPLACE VIEW {name} AS SELECT {cols} FROM read_parquet([{listing}], "
        "hive_partitioning = false, union_by_name = true)"
    )


class Store:
    """A folder of Parquet files with a manifest, queried through DuckDB views.

    Parameters
    ----------
    path : str or Path
        The store folder. It need not exist for reading (an empty store then has empty tables);
        :meth:`ingest` creates it.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self._con: duckdb.DuckDBPyConnection | None = None
        self._generation: int | None = None

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r})"

    # -- state -------------------------------------------------------------------------------
    @property
    def manifest(self) -> dict[str, Any]:
        """The committed manifest (read afresh)."""
        if self.path.exists() and not self.path.is_dir():
            raise StoreError(f"{self.path} is not a folder")
        return read_manifest(self.path)

    def files(self, table: str) -> list[Path]:
        """Absolute paths of the committed Parquet files of one table."""
        manifest = self.manifest
        entries = [manifest["systems"]] if table == "systems" else manifest[table]
        return [(self.path / rel).resolve() for rel in entries if rel]

    def connection(self) -> duckdb.DuckDBPyConnection:
        """An in-memory DuckDB connection with the store's views, refreshed after each commit."""
        manifest = self.manifest
        if self._con is None:
            self._con = duckdb.connect()
            self._con.execute("SET TimeZone = 'UTC'")
        if self._generation != manifest["generation"]:
            for name in VIEWS:
                entries = [manifest["systems"]] if name == "systems" else manifest[name]
                files = [str((self.path / rel).resolve()) for rel in entries if rel]
                self._con.execute(view_sql(name, files))
            self._generation = manifest["generation"]
        return self._con

    def close(self) -> None:
        if self._con is not None:
            self._con.close()
            self._con = None
            self._generation = None

    # -- queries -----------------------------------------------------------------------------
    def sql(self, query: str, params: Sequence[Any] | None = None) -> pd.DataFrame:
        """Run SQL over the views ``readings``, ``systems``, ``quarantine``, ``duplicates``,
        ``ingests`` and return a pandas DataFrame."""
        try:
            rel = self.connection().execute(query, params or [])
            if rel.description is None:
                return pd.DataFrame()
            return rel.df()
        except duckdb.Error as exc:
            raise StoreError(f"query failed: {exc}".splitlines()[0]) from exc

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
        where, params = [], []
        if isinstance(system_ids, str):
            system_ids = [system_ids]
        if system_ids is not None:
            where.append(f"system_id IN ({', '.join('?' for _ in system_ids)})")
            params.extend(system_ids)
        for bound, op in ((start, ">="), (end, "<")):
            if bound is not None:
                ts = pd.Timestamp(bound)
                ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
                where.append(f"ts {op} ?")
                params.append(ts.to_pydatetime())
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
        if isinstance(system_ids, str):
            system_ids = [system_ids]
        where, params = [], []
        if system_ids is not None:
            where.append(f"system_id IN ({', '.join('?' for _ in system_ids)})")
            params.extend(system_ids)
        for bound, op in ((start, ">="), (end, "<")):
            if bound is not None:
                ts = pd.Timestamp(bound)
                ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
                where.append(f"ts {op} ?")
                params.append(ts.to_pydatetime())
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

    # -- writing -----------------------------------------------------------------------------
    def ingest(self, raw_path: str | os.PathLike[str], **options: Any):
        """Ingest a file or folder of raw files; see :func:`mpvbench.ingest.ingest`."""
        from mpvbench.ingest.pipeline import ingest

        return ingest(raw_path, store=self, **options)

    def leftovers(self) -> list[str]:
        """Files of an interrupted write that no manifest lists (removed by the next ingest).

        They are invisible to every query; their presence after a crash is expected.
        """
        from mpvbench.store._files import MANIFEST as _M
        from mpvbench.store._files import TABLE_DIRS, committed_files

        listed = committed_files(self.manifest)
        found = []
        for table in TABLE_DIRS:
            base = self.path / table
            if base.exists():
                for path in sorted(base.rglob("*")):
                    rel = path.relative_to(self.path).as_posix()
                    if path.is_file() and rel not in listed:
                        found.append(rel)
        if (self.path / f"{_M}.tmp").exists():
            found.append(f"{_M}.tmp")
        return found

    def check(self) -> list[str]:
        """Consistency checks of the committed state; returns a list of problems (empty = good).

        Checks that the manifest can be read, every listed file exists with its table's schema,
        readings are unique per system and time, and
        each ingested file's accounting holds: rows read = accepted + quarantined + duplicates,
        with those numbers matching the rows actually stored.
        """
        from mpvbench.store._files import committed_files

        problems: list[str] = []
        try:
            manifest = self.manifest
        except StoreError as exc:
            return [str(exc)]
        listed = committed_files(manifest)
        for rel in sorted(listed):
            path = self.path / rel
            if not path.is_file():
                problems.append(f"missing file {rel}")
                continue
            try:
                pq.read_schema(path)
            except Exception as exc:  # noqa: BLE001 - report any unreadable file
                problems.append(f"unreadable file {rel}: {exc}")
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
                   i.rows_duplicate, i.rows_joined, coalesce(r.n, 0) AS stored_r, coalesce(q.n, 0) AS stored_q,
                   coalesce(d.n, 0) AS stored_d
            FROM ingests i
            LEFT JOIN r ON r.ingest_id = i.ingest_id AND r.source_file = i.path
            LEFT JOIN q ON q.ingest_id = i.ingest_id AND q.source_file = i.path
            LEFT JOIN d ON d.ingest_id = i.ingest_id AND d.source_file = i.path
            WHERE i.status = 'ok'
            """
        )
        for row in acc.itertuples():
            if row.rows_read != row.rows_accepted + row.rows_quarantined + row.rows_duplicate:
                problems.append(f"{row.path}: rows read != accepted + quarantined + duplicates")
            if (row.stored_r, row.stored_q, row.stored_d) != (
                row.rows_accepted - row.rows_joined,
                row.rows_quarantined,
                row.rows_duplicate,
            ):
                problems.append(
                    f"{row.path}: stored rows ({row.stored_r}, {row.stored_q}, {row.stored_d}) "
                    f"differ from the manifest ({row.rows_accepted - row.rows_joined}, "
                    f"{row.rows_quarantined}, "
                    f"{row.rows_duplicate})"
                )
        orphan_rows = self.sql(
            "SELECT count(*) AS n FROM readings WHERE ingest_id NOT IN (SELECT ingest_id FROM ingests)"
        )
        if int(orphan_rows.n.iloc[0]):
            problems.append("readings from an ingest that the ingests table does not list")
        return problems


def open_store(path: str | os.PathLike[str] | None = None) -> Store:
    """Open the store at ``path`` (default: ``$MPVBENCH_STORE``, else ``./mpvbench-store``)."""
    return Store(default_store_path() if path is None else path)
