"""Grid-impact simulation of balcony PV (MPV) on low-voltage grids (paper Sec. IV-VII).

>>> import mpvbench.simulate as sim
>>> study = sim.load_study("examples/study.toml")           # doctest: +SKIP
>>> result = sim.run_study(study, out="results/demo")       # doctest: +SKIP
>>> result.metrics                                          # doctest: +SKIP
>>> hc = sim.hosting_capacity("1-LV-rural2--2-sw", placements=10)   # doctest: +SKIP
>>> hc.summary()                                            # doctest: +SKIP

Every name is imported on first use, so that ``import mpvbench.simulate`` (and the CLI's ``-h``)
loads neither numba nor pandapower.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "run_study",
    "open_results",
    "load_study",
    "case_study",
    "StudyConfig",
    "ScenarioConfig",
    "QControlConfig",
    "BesConfig",
    "NoiseConfig",
    "LoadsConfig",
    "PvConfig",
    "BatteriesConfig",
    "load_grid",
    "check_study_grid",
    "StudyResult",
    "build_scenario",
    "solve_timeseries",
    "Injections",
    "ControlledInverters",
    "PowerFlowResult",
    "scenario_metrics",
    "ensure_baseline",
    "baseline_study",
    "hosting_capacity",
    "HostingCapacityResult",
    "PowerFlowNotConverged",
]

#: public name -> module that defines it (imported on first access)
_LAZY = {
    "PowerFlowNotConverged": "mpvbench.errors",
    "load_study": "mpvbench.simulate.config",
    "StudyConfig": "mpvbench.simulate.config",
    "ScenarioConfig": "mpvbench.simulate.config",
    "QControlConfig": "mpvbench.simulate.config",
    "BesConfig": "mpvbench.simulate.config",
    "NoiseConfig": "mpvbench.simulate.config",
    "LoadsConfig": "mpvbench.simulate.config",
    "PvConfig": "mpvbench.simulate.config",
    "BatteriesConfig": "mpvbench.simulate.config",
    "run_study": "mpvbench.simulate.study",
    "open_results": "mpvbench.simulate.study",
    "StudyResult": "mpvbench.simulate.study",
    "case_study": "mpvbench.simulate.cases",
    "build_scenario": "mpvbench.simulate.scenario",
    "solve_timeseries": "mpvbench.simulate.engine",
    "Injections": "mpvbench.simulate.engine",
    "ControlledInverters": "mpvbench.simulate.engine",
    "PowerFlowResult": "mpvbench.simulate.engine",
    "scenario_metrics": "mpvbench.simulate.metrics",
    "ensure_baseline": "mpvbench.simulate.baseline",
    "baseline_study": "mpvbench.simulate.baseline",
    "hosting_capacity": "mpvbench.simulate.hosting",
    "HostingCapacityResult": "mpvbench.simulate.hosting",
    "load_grid": "mpvbench.simulate.grids",
    "check_study_grid": "mpvbench.simulate.topology",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mpvbench.simulate' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
