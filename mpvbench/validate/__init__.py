"""Validation: pandera schemas of every table and quality checks returning masks.

>>> from mpvbench.validate import validate_store
>>> report = validate_store("mpvbench-store")          # doctest: +SKIP
>>> report.ok                                           # doctest: +SKIP

The checks (:mod:`mpvbench.validate.checks`, :mod:`mpvbench.validate.clipping`,
:mod:`mpvbench.validate.counter`) return boolean masks aligned to the readings and never modify
them; :func:`validate_store` merges each mask into flagged periods and writes them to the
store's ``flags`` table, one row per period (``check`` is one of :data:`CHECKS`; severity
``info`` for :data:`INFO_CHECKS`, whose readings stay as measured).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "CHECKS",
    "EXCLUDING_CHECKS",
    "INFO_CHECKS",
    "INVALIDATING_CHECKS",
    "METADATA_CHECKS",
    "SCHEMAS",
    "RESULT_SCHEMAS",
    "SystemInfo",
    "Thresholds",
    "ValidationReport",
    "check_schemas",
    "load_config",
    "validate_frame",
    "validate_store",
]

#: public name -> module that defines it, imported on first access (with pandera, pvlib)
_LAZY = {
    "CHECKS": "mpvbench.validate.checks",
    "EXCLUDING_CHECKS": "mpvbench.validate.checks",
    "INFO_CHECKS": "mpvbench.validate.checks",
    "INVALIDATING_CHECKS": "mpvbench.validate.checks",
    "METADATA_CHECKS": "mpvbench.validate.checks",
    "SystemInfo": "mpvbench.validate.checks",
    "Thresholds": "mpvbench.validate.checks",
    "ValidationReport": "mpvbench.validate.run",
    "check_schemas": "mpvbench.validate.run",
    "load_config": "mpvbench.validate.run",
    "validate_store": "mpvbench.validate.run",
    "RESULT_SCHEMAS": "mpvbench.validate.schemas",
    "SCHEMAS": "mpvbench.validate.schemas",
    "validate_frame": "mpvbench.validate.schemas",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mpvbench.validate' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
