"""Figures and an HTML report of a study's results folder (``mpvbench report RESULTS_DIR``).

>>> from mpvbench.report import build_report
>>> build_report("results/case2-qcontrol")          # doctest: +SKIP
"""

from __future__ import annotations

from mpvbench.report.compare import build_comparison
from mpvbench.report.html import REPORT_FILE, build_report

__all__ = ["build_report", "build_comparison", "REPORT_FILE"]
