"""The store: Parquet files queried through DuckDB.

>>> import mpvbench
>>> store = mpvbench.open_store("mpvbench-store")          # doctest: +SKIP
>>> store.readings(system_ids=["1a"], start="2024-06-01")   # doctest: +SKIP
>>> store.sql("SELECT system_id, count(*) FROM readings GROUP BY 1")   # doctest: +SKIP

The package's names are imported on first use: ``mpvbench.store.cli`` (and so every command's
``-h``) loads neither DuckDB nor pandas nor pyarrow.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

__all__ = [
    "Store",
    "Transaction",
    "FileDigest",
    "FileProblem",
    "HashingSink",
    "INGEST_TABLES",
    "open_store",
    "default_store_path",
    "partition_dir",
    "VIEWS",
    "view_sql",
    "sql_str",
    "READ_ONLY_STATEMENTS",
]

#: public name -> module that defines it (imported on first access)
_LAZY = {
    "Store": "mpvbench.store._store",
    "open_store": "mpvbench.store._store",
    "check_read_only": "mpvbench.store._store",
    "READ_ONLY_STATEMENTS": "mpvbench.store._store",
    "INGEST_TABLES": "mpvbench.store._store",
    "FileDigest": "mpvbench.store._integrity",
    "FileProblem": "mpvbench.store._integrity",
    "HashingSink": "mpvbench.store._integrity",
    "Transaction": "mpvbench.store._txn",
    "partition_dir": "mpvbench.store._files",
    "VIEWS": "mpvbench.store._views",
    "view_sql": "mpvbench.store._views",
    "sql_str": "mpvbench.store._views",
}


def default_store_path() -> Path:
    """``$MPVBENCH_STORE`` if set, else ``./mpvbench-store``."""
    return Path(os.environ.get("MPVBENCH_STORE") or "mpvbench-store")


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mpvbench.store' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
