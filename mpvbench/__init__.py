"""mpvbench: smart-plug measurements of balcony PV into trustworthy profiles and grid studies.

>>> import mpvbench
>>> store = mpvbench.open_store("mpvbench-store")      # doctest: +SKIP
>>> store.systems()                                     # doctest: +SKIP
"""

from __future__ import annotations

__version__ = "0.1.0"

from mpvbench.errors import (  # noqa: E402
    ConfigError,
    DownloadError,
    IngestError,
    MpvbenchError,
    PowerFlowNotConverged,
    SchemaError,
    StoreError,
    StoreLockedError,
)


def open_store(path=None, *, allow_paths=()):
    """Open a store; see :func:`mpvbench.store.open_store` and :class:`mpvbench.store.Store`.

    Parameters
    ----------
    path : str or Path, optional
        The store folder (default: ``$MPVBENCH_STORE``, else ``./mpvbench-store``).
    allow_paths : sequence of paths, optional
        Files or folders outside the store that queries may read.
    """
    from mpvbench.store import open_store as _open_store

    return _open_store(path, allow_paths=allow_paths)


def __getattr__(name: str):
    # ``mpvbench.simulate`` pulls in pandapower; import it only on first use.
    if name in {"simulate", "ingest", "store", "sample", "releases"}:
        import importlib

        return importlib.import_module(f"mpvbench.{name}")
    raise AttributeError(f"module 'mpvbench' has no attribute {name!r}")


__all__ = [
    "__version__",
    "open_store",
    "MpvbenchError",
    "IngestError",
    "SchemaError",
    "ConfigError",
    "DownloadError",
    "StoreError",
    "StoreLockedError",
    "PowerFlowNotConverged",
]
