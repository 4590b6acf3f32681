"""Where numba keeps the compiled kernels of :mod:`mpvbench.simulate` (``cache=True``).

numba writes its cache next to the module (``__pycache__``), else into the user's cache folder,
or into ``NUMBA_CACHE_DIR`` when that is set. When none of them can be written (a read-only
installation and home, a ``NUMBA_CACHE_DIR`` that is not a usable folder), compiling a cached
function fails. :func:`ensure_cache_dir` checks this once, before the kernels are defined, and
falls back to a fresh temporary folder, announced with a warning (the kernels are then compiled
once per process).
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

logger = logging.getLogger(__name__)

_checked: str | None = None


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
