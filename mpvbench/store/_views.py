"""The store's DuckDB views: defined here once, for the in-memory connection and the catalog."""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa

from mpvbench import _schema
from mpvbench._faults import checkpoint
from mpvbench.store._files import table_files

#: DuckDB views of a store and the Arrow schema of each.
VIEWS: dict[str, pa.Schema] = dict(_schema.TABLES)

_DUCK_TYPES = {
    pa.string(): "VARCHAR",
    pa.float64(): "DOUBLE",
    pa.int64(): "BIGINT",
    pa.bool_(): "BOOLEAN",
    pa.date32(): "DATE",
    _schema.UTC_TS: "TIMESTAMPTZ",
}


def sql_str(text: str) -> str:
    """A SQL string literal."""
    return "'" + text.replace("'", "''") + "'"


def quote_ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


@functools.lru_cache(maxsize=65536)
def _file_columns(path: str, size: int, mtime_ns: int) -> frozenset[str]:
    """Column names of one Parquet file; cached by path, size and modification time (committed
    files are never rewritten in place, and a changed file has a new size or time)."""
    import pyarrow.parquet as pq

    return frozenset(pq.read_schema(path).names)


def _columns_present(files: Sequence[str]) -> set[str] | None:
    """Columns found in any of the files (a column added in a later version of the store is
    null in files written before it); None when a file's schema cannot be read."""
    present: set[str] = set()
    try:
        for path in files:
            st = os.stat(path)
            present.update(_file_columns(path, st.st_size, st.st_mtime_ns))
    except (OSError, pa.ArrowException):
        return None
    return present


def view_sql(name: str, files: Sequence[str], *, listed: Sequence[str] | None = None) -> str:
    """``CREATE VIEW`` statement of one table over the given Parquet files (absolute paths).

    ``listed``: the paths as the view names them (default ``files``), e.g. relative to the
    store for the catalog file.
    """
    schema = VIEWS[name]
    if not files:
        cols = ", ".join(
            f"CAST(NULL AS {_DUCK_TYPES[f.type]}) AS {quote_ident(f.name)}" for f in schema
        )
        return f"CREATE OR REPLACE VIEW {name} AS SELECT {cols} WHERE false"
    listing = ", ".join(sql_str(f) for f in (files if listed is None else listed))
    present = _columns_present(files)
    cols = ", ".join(
        quote_ident(f.name)
        if present is None or f.name in present
        else f"CAST(NULL AS {_DUCK_TYPES[f.type]}) AS {quote_ident(f.name)}"
        for f in schema
    )
    return (
        f"CREATE OR REPLACE VIEW {name} AS SELECT {cols} FROM read_parquet([{listing}], "
        "hive_partitioning = false, union_by_name = true)"
    )


def create_views(con: Any, root: Path, manifest: dict[str, Any], *, relative: bool = False) -> None:
    """Create every view of the store on a DuckDB connection.

    ``relative``: the views name the files relative to the store folder (for the catalog file,
    which must read the files of the folder it is in, wherever that folder is moved or
    mounted); the connection's ``file_search_path`` must then be the store folder.
    """
    for name in VIEWS:
        rels = table_files(manifest, name)
        files = [str((root / rel).resolve()) for rel in rels]
        con.execute(view_sql(name, files, listed=rels if relative else None))


def write_catalog(root: Path, manifest: dict[str, Any]) -> None:
    """(Re)write ``catalog.duckdb``: persistent DuckDB views over the committed files.

    The catalog is derived from the manifest and replaced atomically; the Python API does not
    need it (it builds the same views in memory), it is there for the ``duckdb`` command line.
    Its views name the files relative to the store folder, so a copied, moved or mounted store
    reads its own files: DuckDB resolves them against its working directory (``cd store &&
    duckdb catalog.duckdb``) or its ``file_search_path`` (``duckdb -cmd "SET file_search_path =
    'store'" store/catalog.duckdb``), never against the folder the store was written in.
    """
    import duckdb

    tmp = root / "catalog.duckdb.tmp"
    for stale in (tmp, root / "catalog.duckdb.tmp.wal"):
        stale.unlink(missing_ok=True)
    con = duckdb.connect(str(tmp))
    try:
        con.execute(f"SET file_search_path = {sql_str(str(root.resolve()))}")
        create_views(con, root, manifest, relative=True)
        con.execute("CHECKPOINT")
    finally:
        con.close()
    checkpoint("catalog written")
    os.replace(tmp, root / "catalog.duckdb")
