"""Monte Carlo spread of a study's metrics: one row per sweep point and metric.

A study with ``repeats = N`` runs every sweep point N times with independent seeded placements,
BES parameters and noise (as the paper's code averages 100 runs per point). The summary gives, per
point and per numeric column of ``metrics.parquet``, the number of finite values, their mean and
standard deviation (``ddof=1``; NaN for a single value), minimum, maximum and the 5th, 50th and
95th percentiles (linear interpolation between the sorted values, numpy's default; with fewer
than 20 repeats the 5th and 95th lie between the two most extreme values).

The summary is derived from ``scenarios.parquet`` and ``metrics.parquet`` alone, so it is the
same however the study ran (workers, Dask, resumed); ``run_study`` writes it as
``summary.parquet`` beside them.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from mpvbench.simulate.config import StudyConfig

#: metrics columns that are not metrics (identifiers, run facts)
_NOT_METRICS = frozenset({"scenario_id", "n_steps", "iterations_max", "engine"})

#: the summary's statistics, in column order
STATISTICS = ("mean", "std", "min", "p5", "p50", "p95", "max")


def point_index(config: StudyConfig) -> pd.DataFrame:
    """Which sweep point and repetition each scenario of ``config`` is.

    Returns
    -------
    DataFrame
        ``scenario_id, point, repeat`` (``point`` and ``repeat`` from 0, in the order of
        :meth:`~mpvbench.simulate.config.StudyConfig.scenarios`: repetitions innermost).
    """
    ids = [s.scenario_id for s in config.scenarios()]
    n = np.arange(len(ids))
    return pd.DataFrame(
        {"scenario_id": ids, "point": n // config.repeats, "repeat": n % config.repeats}
    )


def point_summary(
    config: StudyConfig, scenarios: pd.DataFrame, metrics: pd.DataFrame
) -> pd.DataFrame:
    """The spread of every metric over the repetitions of each sweep point.

    Parameters
    ----------
    config : StudyConfig
        The study as run (its sweep and ``repeats``).
    scenarios, metrics : DataFrame
        ``scenarios.parquet`` and ``metrics.parquet`` of its results.

    Returns
    -------
    DataFrame
        One row per sweep point and metric: ``point``, the swept parameters (as in
        ``scenarios.parquet``), ``metric``, ``n`` (finite values), then :data:`STATISTICS` in
        the metric's own unit (module docstring). Points of which no scenario finished are left
        out.
    """
    index = point_index(config)
    swept = [k for k in config.sweep if k in scenarios.columns]
    keys = scenarios[["scenario_id", *swept]]
    table = index.merge(keys, on="scenario_id").merge(metrics, on="scenario_id")
    names = [
        c
        for c in metrics.columns
        if c not in _NOT_METRICS and pd.api.types.is_numeric_dtype(metrics[c])
    ]
    point_keys = table.groupby("point", sort=True)[swept].first() if swept else None
    rows = []
    for point, part in table.groupby("point", sort=True):
        values = part[names].to_numpy(dtype=float)
        finite = np.isfinite(values)
        n = finite.sum(axis=0)
        masked = np.where(finite, values, np.nan)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a metric without values here
            stats = {
                "mean": np.nanmean(masked, axis=0),
                "std": np.nanstd(masked, axis=0, ddof=1),
                "min": np.nanmin(masked, axis=0),
                "p5": np.nanpercentile(masked, 5, axis=0),
                "p50": np.nanpercentile(masked, 50, axis=0),
                "p95": np.nanpercentile(masked, 95, axis=0),
                "max": np.nanmax(masked, axis=0),
            }
        stats["std"] = np.where(n > 1, stats["std"], np.nan)
        frame = pd.DataFrame({"metric": names, "n": n.astype(np.int64), **stats})
        frame.insert(0, "point", int(point))
        for k in reversed(swept):
            frame.insert(1, k, point_keys.at[point, k])
        rows.append(frame)
    if not rows:
        return pd.DataFrame(columns=["point", *swept, "metric", "n", *STATISTICS])
    return pd.concat(rows, ignore_index=True)
