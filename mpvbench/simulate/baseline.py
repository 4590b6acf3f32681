"""The beta = 0 baseline of a study: every scenario again without its MPVs.

VDE-AR-N 4105 (5.3.2) limits the voltage rise the generators cause, measured against the voltage
*without* them; :func:`mpvbench.simulate.metrics.mpv_voltage_rise` takes the two power flows.
The witness without MPVs of a scenario is the same scenario at ``beta = 0``: same grid, steps,
seed (hence the same loads, PV, batteries, noise and battery coefficients), strategy and Q control;
only the MPVs are gone.

>>> from mpvbench.simulate.baseline import ensure_baseline
>>> base = ensure_baseline("results/demo")          # doctest: +SKIP
>>> base.pairs                                      # doctest: +SKIP
{'s0001': 's0001', 's0002': 's0002', 's0003': 's0003'}

Rules
-----
* Without MPVs, the parameters that only shape the MPVs (:data:`MPV_ONLY_KEYS`: ``beta``,
  ``gamma1_w``, ``gamma2_wp``, ``alpha_target``, ``profile_source``, ``noise.mpv_sigma``) change
  nothing, so scenarios that differ only by them share one baseline. Each random component draws
  from its own seeded stream (:data:`mpvbench.simulate.scenario.STREAMS`), so the MPVs' draws
  leave the loads, PV and batteries alone.
* A scenario of the study that has no MPV (``n_mpv == 0``) is the baseline of every scenario
  with the same other parameters and seed; the study's own scenarios are used where they exist.
* Otherwise the baseline study is run once, into ``RESULTS_DIR/baseline-beta0/``
  (:data:`BASELINE_DIR`), through :func:`mpvbench.simulate.run_study`: a second call finds it
  finished and computes nothing. It is the study with ``beta = 0``, no ``alpha_target``, MPV
  profiles from nowhere (``profile_source = "auto"`` without a store: there is no MPV to feed),
  the MPV-only keys dropped from the sweep when the study shares its random numbers
  (``common_random_numbers``; scenario seeds then depend only on the repetition) and kept with
  one value repeated otherwise (so that every scenario keeps its index, hence its seed).
* A results folder computed under other grid physics than the current one (``run.json``'s
  ``grid_model``, e.g. before transformer taps were in force) gets no baseline: it would not
  be comparable (:class:`BaselineUnavailable` says why).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from mpvbench.errors import MpvbenchError
from mpvbench.simulate.config import ScenarioConfig, StudyConfig

__all__ = [
    "BASELINE_DIR",
    "MPV_ONLY_KEYS",
    "Baseline",
    "BaselineUnavailable",
    "baseline_study",
    "baseline_pairs",
    "ensure_baseline",
]

logger = logging.getLogger(__name__)

#: sub-folder of a results folder that holds its beta = 0 baseline
BASELINE_DIR = "baseline-beta0"
#: scenario parameters that only shape the MPVs: without MPVs they change nothing
MPV_ONLY_KEYS = (
    "beta",
    "gamma1_w",
    "gamma2_wp",
    "alpha_target",
    "profile_source",
    "noise.mpv_sigma",
)


class BaselineUnavailable(MpvbenchError):
    """The baseline cannot be computed for these results (the message says why)."""


@dataclass
class Baseline:
    """The beta = 0 witness of every scenario of a study.

    Attributes
    ----------
    pairs : dict of str to str
        Scenario id -> id of its baseline scenario in ``results_of[scenario id]``; a scenario
        without MPVs is its own baseline. Scenarios without a baseline are left out.
    results_of : dict of str to StudyResult
        Scenario id -> the results its baseline lives in: the study itself or the baseline study.
    own : set of str
        Scenario ids whose baseline is a scenario of the study itself.
    computed : StudyResult or None
        The baseline study run beside the results (``RESULTS_DIR/baseline-beta0``), or None when
        the study's own scenarios were enough.
    n_computed : int
        Baseline scenarios computed by the call that returned this object (0 when found on disk).
    """

    pairs: dict[str, str]
    results_of: dict[str, Any] = field(default_factory=dict)
    own: set[str] = field(default_factory=set)
    computed: Any = None
    n_computed: int = 0


@functools.cache
def _parameters() -> frozenset[str]:
    """The columns of scenarios.parquet that are parameters of a scenario (and its seed)."""
    return frozenset(ScenarioConfig(scenario_id="x").flat()) - {"scenario_id"}


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy scalars and arrays (lists read back from Parquet)
        value = value.tolist()
    if isinstance(value, float) and value != value:  # NaN: a value absent in some rows
        return None
    if isinstance(value, (list, tuple)):
        return tuple(_plain(v) for v in value)
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value) if value == float(value) and abs(value) < 2**53 else value
    return value


def _key(row: pd.Series) -> tuple:
    """What a scenario without MPVs is fixed by: every parameter but the MPV-only ones."""
    keep = _parameters() - set(MPV_ONLY_KEYS)
    return tuple(sorted((c, repr(_plain(v))) for c, v in row.items() if c in keep))


def baseline_study(config: StudyConfig) -> StudyConfig:
    """The study of the baselines: ``config`` with ``beta = 0`` (rules in the module docstring).

    Parameters
    ----------
    config : StudyConfig
        The study as run (``study.toml`` of its results folder).

    Returns
    -------
    StudyConfig
        Named ``<name>-beta0``, same seed, repeats, random-number sharing and outputs.
    """
    base = dataclasses.replace(config.base, beta=0.0, alpha_target=None, profile_source="auto")
    sweep: dict[str, list[Any]] = {}
    for key, values in config.sweep.items():
        if key not in MPV_ONLY_KEYS:
            sweep[key] = list(values)
        elif not config.common_random_numbers:
            # keep the sweep's shape: scenario i keeps index i, hence the seed of scenario i
            sweep[key] = [getattr(base, key) if "." not in key else _nested(base, key)] * len(
                values
            )
    return dataclasses.replace(config, name=f"{config.name}-beta0", base=base, sweep=sweep)


def _nested(base: Any, key: str) -> Any:
    obj = base
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def baseline_pairs(scenarios: pd.DataFrame, candidates: pd.DataFrame) -> dict[str, str]:
    """Scenario id -> id of the candidate without MPVs that is its baseline.

    Parameters
    ----------
    scenarios : DataFrame
        ``scenarios.parquet`` of the study.
    candidates : DataFrame
        ``scenarios.parquet`` of possible baselines (the study's own, or the baseline study's);
        only rows without MPVs (``n_mpv == 0``, or ``beta == 0`` in results that do not record
        ``n_mpv``) are taken.

    Returns
    -------
    dict
        Only the scenarios that have a baseline among the candidates.
    """
    if "n_mpv" in candidates:
        without = candidates[candidates["n_mpv"].fillna(-1).astype(int) == 0]
    else:
        without = candidates[candidates["beta"].astype(float) == 0.0]
    by_key: dict[tuple, str] = {}
    for _, row in without.iterrows():
        by_key.setdefault(_key(row), str(row["scenario_id"]))
    pairs = {}
    for _, row in scenarios.iterrows():
        match = by_key.get(_key(row))
        if match is not None:
            pairs[str(row["scenario_id"])] = match
    return pairs


def ensure_baseline(
    results: Any,
    *,
    out: str | os.PathLike[str] | None = None,
    compute: bool = True,
    progress: Any = False,
    workers: int = 1,
) -> Baseline:
    """The beta = 0 baseline of a results folder; run it when the study has none.

    Parameters
    ----------
    results : StudyResult or path
        A results folder written by :func:`mpvbench.simulate.run_study`.
    out : path, optional
        Where the baseline study is (or goes) [default: ``RESULTS_DIR/baseline-beta0``].
    compute : bool
        False: use only what exists (the study's own scenarios without MPVs, a baseline study
        already on disk); scenarios without a baseline are left out of ``pairs``.
    progress, workers
        Passed to :func:`mpvbench.simulate.run_study`.

    Returns
    -------
    Baseline

    Raises
    ------
    BaselineUnavailable
        The results were computed under other grid physics (``run.json``), or the baseline study
        cannot run here (e.g. its grid file is not found); the message says which.
    """
    from mpvbench.simulate.study import GRID_MODEL, StudyResult, open_results, run_study

    if not isinstance(results, StudyResult):
        results = open_results(results)
    if results.path is None:
        raise BaselineUnavailable("a baseline needs a results folder (run the study with out=...)")
    scenarios = results.scenarios
    own = baseline_pairs(scenarios, scenarios)
    baseline = Baseline(pairs=dict(own), results_of=dict.fromkeys(own, results), own=set(own))
    missing = [s for s in scenarios["scenario_id"].astype(str) if s not in own]
    if not missing:
        return baseline
    folder = Path(out) if out is not None else results.path / BASELINE_DIR
    held = results.identity.get("grid_model") if results.identity else None
    if held != GRID_MODEL:
        raise BaselineUnavailable(
            f"{results.path} was computed under other grid physics "
            f"({held or 'before transformer taps were in force'}; now: {GRID_MODEL}): a baseline "
            "computed today would not be comparable; run the study again"
        )
    study = baseline_study(results.config)
    finished = (folder / "metrics.parquet").is_file()
    if not compute and not finished:
        return baseline
    if not finished:
        logger.info(
            "computing the beta = 0 baseline of %d scenarios into %s", study.n_scenarios, folder
        )
    try:
        try:
            computed = run_study(study, out=folder, progress=progress, workers=workers)
        except MpvbenchError as exc:
            if "holds the results of a different study" not in str(exc) and (
                "holds an unfinished run of a different study" not in str(exc)
            ):
                raise
            logger.warning("%s holds another baseline (%s); computing it again", folder, exc)
            computed = run_study(
                study, out=folder, progress=progress, workers=workers, overwrite=True
            )
    except MpvbenchError as exc:
        raise BaselineUnavailable(f"the beta = 0 baseline could not be computed: {exc}") from None
    found = baseline_pairs(scenarios, computed.scenarios)
    for sid in missing:
        if sid in found:
            baseline.pairs[sid] = found[sid]
            baseline.results_of[sid] = computed
    baseline.computed = computed
    baseline.n_computed = computed.n_computed
    return baseline
