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

from mpvbench.validate.checks import (
    CHECKS,
    EXCLUDING_CHECKS,
    INFO_CHECKS,
    INVALIDATING_CHECKS,
    METADATA_CHECKS,
    SystemInfo,
    Thresholds,
)
from mpvbench.validate.run import ValidationReport, check_schemas, load_config, validate_store
from mpvbench.validate.schemas import RESULT_SCHEMAS, SCHEMAS, validate_frame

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
