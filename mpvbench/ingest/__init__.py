"""Ingest: raw smart-plug logs and MPVBench releases into the store.

>>> from mpvbench.ingest import ingest
>>> report = ingest("raw/", store="mpvbench-store")    # doctest: +SKIP
>>> report.rows_accepted, report.rows_quarantined       # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

__all__ = ["ingest", "IngestReport", "FileReport"]


def __getattr__(name: str) -> Any:
    # the pipeline pulls in pyarrow and duckdb; import it on first use
    if name in __all__:
        from mpvbench.ingest import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'mpvbench.ingest' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
