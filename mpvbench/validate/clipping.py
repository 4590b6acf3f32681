"""Inverter clipping: a plateau at the inverter's limit while the clear-sky potential exceeds it.

Two modules of 400+ Wp on a 600 or 800 W microinverter clip on every clear hour around noon.
A clipped plateau is the truth of what the plug delivered, so the ``clipping`` flag is
information only (severity ``info``): the readings stay measured, and :func:`stuck
<mpvbench.validate.checks.stuck>` does not fire on a plateau that an inverter limit explains,
even when a whole-watt meter (Tasmota) or a hard limit records it as one repeated value.

Why not :mod:`pvanalytics.features.clipping`: its three detectors were read and tried, and none
fits smart-plug logs of small systems.

- ``levels`` takes the most populated levels of a histogram over the whole series; in a plug's
  log that is the night's zero (half the readings), so it labels nights as clipped.
- ``threshold`` builds a daily power curve per minute of the day, which needs a regular
  frequency (``pandas.infer_freq``): it raises on the jittered stamps of polled plugs and
  event-driven loggers, and a curve over months mixes seasons.
- ``geometric`` flags any low-slope stretch, so a meter frozen at 48 W is "clipped" as well:
  it cannot tell clipping from a stuck value, which is the distinction needed here.

The rule used instead, with pvlib's clear-sky chain of :mod:`mpvbench.profiles._potential`:

1. **Levels**: the inverter rating ``ac_power_w`` (where known) and the observed plateau
   level, the :data:`~mpvbench.validate.checks.CLIPPING_LEVEL_PERCENTILE` percentile of
   daylight power (spikes left out); both when they differ (metadata copied from another
   system names the wrong inverter).
2. **Potential** (:func:`rescaled_potential`): scaled up where the unclipped readings show the
   metadata understates the modules (a module rating copied from another system would hide
   every plateau).
3. **Candidates** (:func:`plateau_candidates`): daylight readings within
   :data:`~mpvbench.validate.checks.CLIPPING_TOLERANCE_SHARE` of a level (at least
   :data:`~mpvbench.validate.checks.CLIPPING_TOLERANCE_W`) while the system's *unclipped*
   clear-sky potential reaches :data:`~mpvbench.validate.checks.CLIPPING_MIN_POTENTIAL_SHARE`
   of it, and, where same-site systems logged at the time, while one of them produced. These
   are the readings a limit can explain; the stuck check spares them.
4. **Clipping** (:func:`clipping`): runs of candidates (joined across breaks of a minute:
   meter noise) that last :data:`~mpvbench.validate.checks.CLIPPING_MIN_DURATION_S` (and
   three readings: two quarter-hour means near the rating are no plateau); at an
   observed level other than the rating, the potential must also vary over the run by
   :data:`~mpvbench.validate.checks.CLIPPING_MIN_SWING_SHARE` of the level or more (flat power
   under a curved potential: the shape of a limit, which a smooth noon peak does not have);
   less any run the stuck check found frozen beyond what a limit explains.

What no rule can tell from the readings alone: a meter frozen exactly at the rating during
clear-sky hours of an overcast day, at a site without other systems and without an energy
counter. The same-site condition catches it where a neighbour logs; the counter witness
(``energy_mismatch``) where the plug has a counter.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from mpvbench.validate.checks import (
    SystemInfo,
    Thresholds,
    _epoch_s,
    _runs,
    _series,
    typical_step_s,
)

__all__ = ["clipping_levels", "rescaled_potential", "plateau_candidates", "clipping"]


def _band(level: float, th: Thresholds) -> float:
    return max(th.clipping_tolerance_share * level, th.clipping_tolerance_w)


def clipping_levels(
    readings: pd.DataFrame,
    system: SystemInfo,
    th: Thresholds,
    *,
    daylight: np.ndarray,
    exclude: np.ndarray | None = None,
) -> list[float]:
    """The power levels [W] a plateau may sit at: the rating, and the observed plateau level.

    The observed level is the :data:`~mpvbench.validate.checks.CLIPPING_LEVEL_PERCENTILE`
    percentile of the daylight power (``exclude``: spikes); it is left out when it lies within
    the tolerance band of the rating.
    """
    p = readings["p_w"].to_numpy(dtype=float)
    levels: list[float] = []
    if system.ac_power_w:
        levels.append(float(system.ac_power_w))
    use = np.asarray(daylight, dtype=bool) & np.isfinite(p) & (p > 0)
    if exclude is not None:
        use &= ~np.asarray(exclude, dtype=bool)
    if use.sum() >= 10:
        observed = float(np.percentile(p[use], th.clipping_level_percentile))
        if observed > 0 and all(abs(observed - lv) > _band(lv, th) for lv in levels):
            levels.append(observed)
    return levels


def rescaled_potential(
    readings: pd.DataFrame,
    potential_w: np.ndarray | None,
    levels: list[float],
    th: Thresholds,
    *,
    daylight: np.ndarray,
) -> tuple[np.ndarray | None, float]:
    """The potential, scaled up where the readings show that the metadata understates it.

    Over the daylight readings below every level (unclipped) whose potential is at least a
    fifth of the lowest level, the
    :data:`~mpvbench.validate.checks.CLIPPING_RESCALE_PERCENTILE` percentile of power over
    potential is the array's real scale against the metadata's; above
    :data:`~mpvbench.validate.checks.CLIPPING_RESCALE_MIN_RATIO` (clear evidence: losses keep
    a right metadata's ratio below 1, cloud enhancement lifts single readings) the potential
    is multiplied by it. Never scaled down. Returns (potential, factor).
    """
    if potential_w is None or not levels:
        return potential_w, 1.0
    p = readings["p_w"].to_numpy(dtype=float)
    pot = np.nan_to_num(np.asarray(potential_w, dtype=float))
    low = min(levels)
    use = np.asarray(daylight, bool) & (pot >= 0.2 * low) & np.isfinite(p) & (p > 0)
    use &= p < (1.0 - th.clipping_tolerance_share) * low - th.clipping_tolerance_w
    if use.sum() < 30:
        return potential_w, 1.0
    ratio = float(np.percentile(p[use] / pot[use], th.clipping_rescale_percentile))
    if ratio > th.clipping_rescale_min_ratio:
        return pot * ratio, ratio
    return potential_w, 1.0


def plateau_candidates(
    readings: pd.DataFrame,
    levels: list[float],
    potential_w: np.ndarray | None,
    th: Thresholds,
    *,
    daylight: np.ndarray,
    site_producing: np.ndarray | None = None,
    site_known: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Readings an inverter limit can explain, and the level each sits at.

    Parameters
    ----------
    levels : list of float
        :func:`clipping_levels` [W].
    potential_w : numpy.ndarray or None
        The system's unclipped clear-sky AC potential at each reading [W]; None: no candidate
        (without a potential, a limit cannot be told from a frozen meter).
    daylight : numpy.ndarray of bool
    site_producing, site_known : numpy.ndarray of bool, optional
        Per reading: a same-site system produced; a same-site system logged at all.

    Returns
    -------
    (candidate, level) : numpy.ndarray of bool, numpy.ndarray of float
        ``level`` is NaN where ``candidate`` is False.
    """
    p = readings["p_w"].to_numpy(dtype=float)
    n = len(p)
    candidate = np.zeros(n, dtype=bool)
    level_of = np.full(n, np.nan)
    if potential_w is None or not levels or n == 0:
        return candidate, level_of
    pot = np.nan_to_num(np.asarray(potential_w, dtype=float))
    ok = np.asarray(daylight, dtype=bool).copy()
    if site_producing is not None and site_known is not None:
        ok &= ~(np.asarray(site_known, dtype=bool) & ~np.asarray(site_producing, dtype=bool))
    for level in levels:
        on = ok & (np.abs(p - level) <= _band(level, th))
        on &= pot >= th.clipping_min_potential_share * level
        new = on & ~candidate
        candidate |= new
        level_of[new] = level
    return candidate, level_of


def clipping(
    readings: pd.DataFrame,
    candidate: np.ndarray,
    level_of: np.ndarray,
    potential_w: np.ndarray | None,
    th: Thresholds,
    *,
    rating_w: float | None = None,
    stuck: np.ndarray | None = None,
) -> pd.Series:
    """Plateaus at an inverter limit (information only: the readings stay measured).

    Runs of consecutive candidates (:func:`plateau_candidates`) at one level, joined across
    breaks of at most :data:`~mpvbench.validate.checks.CLIPPING_MAX_BREAK_S` (meter noise),
    are clipping when they last :data:`~mpvbench.validate.checks.CLIPPING_MIN_DURATION_S`
    (from the first stamp to one typical step after the last) and hold
    :data:`~mpvbench.validate.checks.CLIPPING_MIN_READINGS` readings. A plateau at an observed level
    other than the rating ``rating_w`` must also see the potential vary by
    :data:`~mpvbench.validate.checks.CLIPPING_MIN_SWING_SHARE` of the level (a smooth peak is
    no plateau). Readings the stuck check found frozen (``stuck``) are left out.
    """
    n = len(readings)
    out = np.zeros(n, dtype=bool)
    if potential_w is None or not np.any(candidate):
        return _series(out, readings)
    t = _epoch_s(readings["ts"])
    step = typical_step_s(t)
    step = step if np.isfinite(step) else 0.0
    pot = np.nan_to_num(np.asarray(potential_w, dtype=float))
    runs = []  # (first, end, level) of the candidate runs, a level change splits a run
    for a, b in zip(*_runs(candidate)):
        lv = level_of[a:b]
        cuts = np.flatnonzero(lv[1:] != lv[:-1]) + 1
        for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, b - a]):
            runs.append([a + int(lo), a + int(hi), float(level_of[a + int(lo)])])
    joined: list[list] = []
    for run in runs:
        if (
            joined
            and joined[-1][2] == run[2]
            and t[run[0]] - t[joined[-1][1] - 1] <= th.clipping_max_break_s + step
        ):
            joined[-1][1] = run[1]
        else:
            joined.append(run)
    for i, j, level in joined:
        duration = t[j - 1] - t[i] + step
        if duration < th.clipping_min_duration_s or j - i < th.clipping_min_readings:
            continue
        at_rating = rating_w is not None and level == float(rating_w)
        swing = float(pot[i:j].max() - pot[i:j].min())
        if at_rating or swing >= th.clipping_min_swing_share * level:
            out[i:j] = True
    if stuck is not None:
        out &= ~np.asarray(stuck, dtype=bool)
    return _series(out, readings)
