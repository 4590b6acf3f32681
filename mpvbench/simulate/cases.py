"""The paper's three case studies (Sec. VII of paper/paper.tex) as :class:`StudyConfig` objects.

All three run on ``1-LV-rural1--2-sw``, the paper's 15-bus grid (15 buses, 13 lines, one
transformer, five BES at buses 6, 9, 10, 12 and 14, each given a PV system), in 15-minute steps
(Sec. VII-A: "a resolution of Delta t = 15 min per step").

>>> from mpvbench.simulate.cases import case_study
>>> case_study(2).n_scenarios
4

Settings the paper fixes
    Case 1: PV-BES strategy 3 with Q(V), 9600 steps (100 summer days), a sweep over beta, gamma1
    (600, 800, 1000 W) and gamma2 (800, 1200, 1600, 2000 Wp) (Sec. VII-A and Fig. 4).
    Case 2: PV-BES strategy 2, 96 steps of one summer day, Q(V), cos phi(P), fixed cos phi and no
    Q control, beta = 100 % (Sec. VII-C, "despite 100 % MPV concentration levels").
    Case 3: Q(V), 96 steps of the same day, PV-BES strategies 1, 2 and 3.
    SoC limits 20-90 %, BES coefficients with sigma = 1 % of their means (the BesConfig defaults).

Choices where the paper is silent (or cannot be followed literally)
    * Case 1 starts on 1 June 2016 at local midnight (Europe/Berlin) and runs 100 days, to
      8 September; beta runs from 0 to 100 % in steps of 10 %, so the sweep has 11 x 3 x 4 = 132
      scenarios, about 1.27 million grid-steps (the issue's "about 1.3 million").
    * The "summer day" of cases 2 and 3 is 25 July 2016 (local midnight to midnight), the day of
      June-August with the highest SimBench PV energy in this grid (1.77 MWh; checked in the tests).
    * Cases 2 and 3 use gamma1 = 800 W and gamma2 = 2000 Wp, the German limits for plug-in PV since
      the Solarpaket I (2024); case 1 sweeps them.
    * The paper reports alpha = 0.53 (case 1) and 0.75 (cases 2, 3) but does not say how its MPV
      energy and "feeder capacity" were measured; with MPVs clipped at gamma1 such shares of the
      load energy are out of reach on this grid, so no ``alpha_target`` is set and the alpha each
      scenario reaches is reported in ``scenarios.parquet``.
    * The paper starts every BES at SoC 0 % (Sec. VII-B) yet keeps the SoC within 20-90 %; we start
      at the lower limit, ``soc_init = 0.20``.
    * The paper's noise levels "[10^2, 10, 10] in pu" cannot be read as relative standard
      deviations; the cases run without measurement noise (set ``base.noise`` to add it).
    * Case 1 writes metrics only (``outputs = "metrics"``): its per-step tables would hold about
      10^8 rows.

``conventions="pide"`` (the settings of the authors' job scripts, docs/conventions.md)
    Case 1: ``execution_script_cs1.ipynb`` cell 6 and ``exe_server_master_cs1_job.sh:44-69``:
    35 130 steps from SimBench day 0 (not the paper's 100 days), PV-BES-2 (not 3), SoC start 5 %,
    beta 0, 25, 50, 75, 100 %, gamma1 600/800/1000 W, gamma2 800/1200/1600/2000 Wp.
    Cases 2 and 3: ``exe_server_master_cs2_job.sh:68-87`` and ``..._cs3_job.sh:68-87``: 96 steps
    from day 180 (step 17 280, labelled 29.06.2016 01:00), SoC start 0 %, beta 100 %, gamma1
    800 W, gamma2 2000 Wp; case 2 with PV-BES-2 and the four Q modes, case 3 with Q(V) and
    PV-BES-1, -2, -3 and BES-1. The code averages 100 Monte Carlo runs; one repetition is run
    here unless ``repeats`` is raised.
"""

from __future__ import annotations

import dataclasses

from mpvbench.errors import ConfigError
from mpvbench.simulate.config import BesConfig, QControlConfig, ScenarioConfig, StudyConfig

__all__ = ["CASE_GRID", "CASE_DAY", "CASE1_START", "case_study", "CASE_NUMBERS"]

#: the paper's 15-bus grid
CASE_GRID = "1-LV-rural1--2-sw"
#: first step of cases 2 and 3: 25 July 2016, 00:00 local time (CEST)
CASE_DAY = "2016-07-25T00:00:00+02:00"
#: first step of case 1: 1 June 2016, 00:00 local time (CEST)
CASE1_START = "2016-06-01T00:00:00+02:00"
CASE_NUMBERS = (1, 2, 3)

#: case 1 sweep (paper Fig. 4): beta 0..100 % in steps of 10 %, gamma1 [W], gamma2 [Wp]
CASE1_BETA = tuple(round(0.1 * i, 1) for i in range(11))
CASE1_GAMMA1_W = (600.0, 800.0, 1000.0)
CASE1_GAMMA2_WP = (800.0, 1200.0, 1600.0, 2000.0)


def _base(*, start: str, n_steps: int, strategy: str) -> ScenarioConfig:
    return ScenarioConfig(
        scenario_id="base",
        grid=CASE_GRID,
        start=start,
        n_steps=n_steps,
        beta=1.0,
        gamma1_w=800.0,
        gamma2_wp=2000.0,
        strategy=strategy,
        qcontrol=QControlConfig(mode="qv"),
        bes=BesConfig(soc_init=0.20),
    )


#: case 1 sweep of the authors' job script (exe_server_master_cs1_job.sh:44-69)
PIDE_CASE1_BETA = (0.0, 0.25, 0.5, 0.75, 1.0)
#: case 1 length of the authors' notebook (execution_script_cs1.ipynb, --episode_limit 35130)
PIDE_CASE1_STEPS = 35_130


def _pide_case(number: int, seed: int) -> StudyConfig:
    from mpvbench.simulate.conventions import PIDE, pide_start

    base = ScenarioConfig(
        scenario_id="base",
        grid=CASE_GRID,
        start=pide_start(180),
        n_steps=96,
        beta=1.0,
        gamma1_w=800.0,
        gamma2_wp=2000.0,
        profile_source="simbench",
        strategy="PV-BES-2",
        qcontrol=QControlConfig(mode="qv"),
        bes=BesConfig(soc_init=0.0),
        conventions=PIDE,
    )
    if number == 1:
        base = dataclasses.replace(
            base,
            start=pide_start(0),
            n_steps=PIDE_CASE1_STEPS,
            bes=BesConfig(soc_init=0.05),
        )
        return StudyConfig(
            name="case1-sensitivity-pide",
            base=base,
            sweep={
                "beta": list(PIDE_CASE1_BETA),
                "gamma1_w": list(CASE1_GAMMA1_W),
                "gamma2_wp": list(CASE1_GAMMA2_WP),
            },
            seed=seed,
            outputs="metrics",
        )
    if number == 2:
        return StudyConfig(
            name="case2-qcontrol-pide",
            base=base,
            sweep={"qcontrol.mode": ["qv", "cosphi_p", "fixed_cosphi", "none"]},
            seed=seed,
        )
    return StudyConfig(
        name="case3-strategies-pide",
        base=base,
        sweep={"strategy": ["PV-BES-1", "PV-BES-2", "PV-BES-3", "BES-1"]},
        seed=seed,
    )


def case_study(
    number: int, *, n_steps: int | None = None, seed: int = 0, conventions: str = "mpvbench"
) -> StudyConfig:
    """One of the paper's case studies.

    Parameters
    ----------
    number : {1, 2, 3}
        1: sensitivity to beta, gamma1, gamma2 (PV-BES-3, Q(V), 9600 steps); 2: Q-control modes
        (PV-BES-2, 96 steps); 3: strategies PV-BES-1/2/3 (Q(V), 96 steps). See the module docstring.
    n_steps : int, optional
        Shorten (or lengthen) every scenario, e.g. for a demo; default: the paper's length.
    seed : int
        Study seed.
    conventions : {"mpvbench", "pide"}
        "pide": the settings of the authors' job scripts (module docstring).
    """
    if conventions not in ("mpvbench", "pide"):
        raise ConfigError(f"conventions must be 'mpvbench' or 'pide', got {conventions!r}")
    if conventions == "pide" and number in CASE_NUMBERS:
        study = _pide_case(number, seed)
    elif number == 1:
        study = StudyConfig(
            name="case1-sensitivity",
            base=_base(start=CASE1_START, n_steps=9600, strategy="PV-BES-3"),
            sweep={
                "beta": list(CASE1_BETA),
                "gamma1_w": list(CASE1_GAMMA1_W),
                "gamma2_wp": list(CASE1_GAMMA2_WP),
            },
            seed=seed,
            outputs="metrics",
        )
    elif number == 2:
        study = StudyConfig(
            name="case2-qcontrol",
            base=_base(start=CASE_DAY, n_steps=96, strategy="PV-BES-2"),
            sweep={"qcontrol.mode": ["qv", "cosphi_p", "fixed_cosphi", "none"]},
            seed=seed,
        )
    elif number == 3:
        study = StudyConfig(
            name="case3-strategies",
            base=_base(start=CASE_DAY, n_steps=96, strategy="PV-BES-1"),
            sweep={"strategy": ["PV-BES-1", "PV-BES-2", "PV-BES-3"]},
            seed=seed,
        )
    else:
        raise ConfigError(f"case study must be 1, 2 or 3, got {number!r}")
    if n_steps is not None:
        study = dataclasses.replace(study, base=dataclasses.replace(study.base, n_steps=n_steps))
    return study
