"""Where numba keeps the compiled kernels of :mod:`mpvbench.simulate` (``cache=True``).

numba writes its cache next to the module (``__pycache__``), else into the user's cache folder,
or into ``NUMBA_CACHE_DIR`` when that is set. When none of them can be written (a read-only
installation and home, a ``NUMBA_CACHE_DIR`` that is not a usable folder), compiling a cached
function fails. :func:`ensure_cache_dir` checks this once, before the kernels are defined, and
falls back to a fresh temporary folder, announced with a warning (the kernels are then compiled
once per process).

numba keys each cache entry by the kernel's source file (modification time and size), its own
version and the CPU, so an entry from another numba version or an edited module is simply
compiled again. A damaged entry (a truncated or overwritten index or data file, e.g. from a
process killed while writing on a file system without atomic rename) makes numba's loader raise
instead. :func:`njit` defines the package's kernels with a cache that drops such an entry with a
warning and compiles the kernel again, rewriting the entry.
"""

from __future__ import annotations

import functools
import logging
import os
import tempfile
from pathlib import Path

logger = logging.getLogger(__name__)

_checked: str | None = None


def njit(**options):
    """``numba.njit(cache=True, **options)`` with a cache that rebuilds a damaged entry.

    Use it like ``numba.njit``: ``@njit(parallel=True)``. The cache folder is checked
    (:func:`ensure_cache_dir`) before the first kernel is defined.
    """
    import numba

    ensure_cache_dir()
    cache_class = _rebuilding_cache_class()

    def decorate(func):
        dispatcher = numba.njit(cache=True, **options)(func)
        dispatcher._cache = cache_class(dispatcher.py_func)  # what enable_caching() sets
        return dispatcher

    return decorate


@functools.cache
def _rebuilding_cache_class():
    from numba.core.caching import FunctionCache

    class RebuildingCache(FunctionCache):
        """numba's cache of one function; an entry it cannot read is removed, not raised on."""

        def load_overload(self, sig, target_context):
            try:
                return super().load_overload(sig, target_context)
            except Exception as exc:  # noqa: BLE001 - any unreadable entry is rebuilt
                index = Path(self._cache_file._index_path)
                logger.warning(
                    "numba cache entry %s cannot be read (%s: %s); compiling %s again",
                    index,
                    type(exc).__name__,
                    exc,
                    self._name,
                )
                for stale in index.parent.glob(f"{index.stem}.*"):
                    stale.unlink(missing_ok=True)  # the index and its data files
                return None

    return RebuildingCache


def _writable_dir(path: Path) -> bool:
    """True if ``path`` is (or can be made) a folder we can write into."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".mpvbench-probe-"):
            pass
        return True
    except OSError:
        return False


def ensure_cache_dir() -> str:
    """Return the folder numba will cache in; switch to a temporary folder when none is usable."""
    global _checked
    if _checked is not None:
        return _checked
    import numba

    configured = os.environ.get("NUMBA_CACHE_DIR") or getattr(numba.config, "CACHE_DIR", "")
    if configured:
        candidates = [Path(configured)]
    else:
        from numba.misc.appdirs import AppDirs

        candidates = [
            Path(__file__).parent / "__pycache__",
            Path(AppDirs(appname="numba", appauthor=False).user_cache_dir),
        ]
    for candidate in candidates:
        if _writable_dir(candidate):
            _checked = str(candidate)
            return _checked
    fallback = tempfile.mkdtemp(prefix="mpvbench-numba-cache-")
    logger.warning(
        "numba cannot write its cache to %s; compiled kernels are cached in %s for this process",
        " or ".join(str(c) for c in candidates),
        fallback,
    )
    numba.config.CACHE_DIR = fallback
    os.environ["NUMBA_CACHE_DIR"] = fallback  # worker processes inherit it
    _checked = fallback
    return fallback
