"""Figures and an HTML report of a study's results folder (``mpvbench report RESULTS_DIR``).

>>> from mpvbench.report import build_report, headline
>>> build_report("results/case2-qcontrol")          # doctest: +SKIP
>>> headline("results/case2-qcontrol")              # doctest: +SKIP

The first screen of the page is :func:`headline`: per scenario and criterion (EN 50160, the
MPVs' voltage rise against VDE-AR-N 4105's 3 %, line and transformer loading, reverse flow,
losses) pass or fail against the scenario's beta = 0 baseline, and where and when it binds.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["build_report", "build_comparison", "headline", "CRITERIA", "REPORT_FILE"]

#: public name -> module that defines it, imported on first access (with pandas, matplotlib)
_LAZY = {
    "build_comparison": "mpvbench.report.compare",
    "CRITERIA": "mpvbench.report._headline",
    "headline": "mpvbench.report._headline",
    "REPORT_FILE": "mpvbench.report.html",
    "build_report": "mpvbench.report.html",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mpvbench.report' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
