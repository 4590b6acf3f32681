"""Figures and an HTML report of a study's results folder (``mpvbench report RESULTS_DIR``).

>>> from mpvbench.report import build_report, headline
>>> build_report("results/case2-qcontrol")          # doctest: +SKIP
>>> headline("results/case2-qcontrol")              # doctest: +SKIP

The first screen of the page is :func:`headline`: per scenario and criterion (EN 50160, the
MPVs' voltage rise against VDE-AR-N 4105's 3 %, line and transformer loading, reverse flow,
losses) pass or fail against the scenario's beta = 0 baseline, and where and when it binds.
"""

from __future__ import annotations

from mpvbench.report.compare import build_comparison
from mpvbench.report.headline import CRITERIA, headline
from mpvbench.report.html import REPORT_FILE, build_report

__all__ = ["build_report", "build_comparison", "headline", "CRITERIA", "REPORT_FILE"]
