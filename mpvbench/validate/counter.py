"""The meter's own energy counter as a witness of its power readings.

Many plugs report a cumulative energy counter (``e_wh``: Shelly ``aenergy.total`` and
``meters[0].total``, Tasmota ``ENERGY.Total``) beside the power. The counter is integrated by
the metering chip at its own rate, so over any stretch of consecutive readings its increase
should equal the integral of the power. These checks return masks aligned to the readings and
never change them (:mod:`mpvbench.validate.checks`).

- :func:`counter_steps`: the pairs of consecutive readings both sides of which carry a counter
  and which lie at most :data:`~mpvbench.validate.checks.ENERGY_MAX_SPAN_FACTOR` typical steps
  apart (longer steps are gaps: the counter across them is used by the profiles, not compared
  here), with the power's energy over each (trapezoidal rule; an aggregated reading's mean over
  its period) and the counter's increase.
- :func:`counter_reset`: a counter that falls (a reset: Shelly Gen1's ``total`` restarts at
  every reboot, ``Switch.ResetCounters``, Tasmota ``EnergyReset``; or a rollover of a counter
  with a fixed number of digits). Such a step is recognised, never read as negative energy:
  its energy is taken from the power, and the check is information only.
- :func:`energy_mismatch`: per local day (the system's time zone), the power's energy against the counter's over the
  same steps; a difference of more than
  :data:`~mpvbench.validate.checks.ENERGY_MISMATCH_MAX_SHARE` of the larger (and
  :data:`~mpvbench.validate.checks.ENERGY_MISMATCH_MIN_WH`) flags the day's readings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from mpvbench.validate.checks import (
    SystemInfo,
    Thresholds,
    _epoch_s,
    _local_day,
    _series,
    typical_step_s,
)

__all__ = ["CounterSteps", "counter_steps", "counter_reset", "energy_mismatch", "energy_totals"]


@dataclass
class CounterSteps:
    """Consecutive reading pairs ``(i, i + 1)`` in time order, pair ``i`` at position ``i``.

    Attributes
    ----------
    power_wh, counter_wh : numpy.ndarray
        Energy of the power over the pair [Wh], and the counter's increase [Wh] (NaN where
        either reading has no counter).
    covered : numpy.ndarray of bool
        The pair is no gap (at most ``ENERGY_MAX_SPAN_FACTOR`` typical steps).
    reset : numpy.ndarray of bool
        The counter fell by more than ``COUNTER_RESET_MIN_DROP_WH``.
    """

    power_wh: np.ndarray
    counter_wh: np.ndarray
    covered: np.ndarray
    reset: np.ndarray

    @property
    def compared(self) -> np.ndarray:
        """Pairs whose power and counter energies are comparable (covered, counter, no reset)."""
        return self.covered & np.isfinite(self.counter_wh) & ~self.reset


def counter_steps(readings: pd.DataFrame, th: Thresholds) -> CounterSteps:
    """The pairs of consecutive readings with their power and counter energies."""
    n = len(readings)
    if n < 2:
        empty = np.zeros(0)
        return CounterSteps(empty, empty, empty.astype(bool), empty.astype(bool))
    t = _epoch_s(readings["ts"])
    p = readings["p_w"].to_numpy(dtype=float)
    e = (
        readings["e_wh"].to_numpy(dtype=float, na_value=np.nan)
        if "e_wh" in readings
        else np.full(n, np.nan)
    )
    iv = (
        readings["interval_s"].to_numpy(dtype=float, na_value=np.nan)
        if "interval_s" in readings
        else np.full(n, np.nan)
    )
    dt = np.diff(t)
    step = typical_step_s(t)
    agg = np.isfinite(iv[:-1]) & (iv[:-1] > 0)
    power_wh = (
        np.where(agg, p[:-1] * np.minimum(np.nan_to_num(iv[:-1]), dt), 0.5 * (p[:-1] + p[1:]) * dt)
        / 3600.0
    )
    de = e[1:] - e[:-1]
    covered = dt <= th.energy_max_span_factor * step if np.isfinite(step) else np.zeros(n - 1, bool)
    with np.errstate(invalid="ignore"):
        reset = de < -th.counter_reset_min_drop_wh
    return CounterSteps(power_wh, de, covered, reset)


def counter_reset(readings: pd.DataFrame, steps: CounterSteps, *, exclude=None) -> pd.Series:
    """The first reading after each fall of the counter (a reset or a rollover).

    ``exclude``: readings whose stamps are in doubt (``clock_jump``: a segment stamped an hour
    off interleaves with its neighbours in time order, so its counter seems to fall).
    """
    out = np.zeros(len(readings), dtype=bool)
    if len(steps.reset):
        out[np.flatnonzero(steps.reset) + 1] = True
    if exclude is not None:
        ex = np.asarray(exclude, dtype=bool)
        out &= ~ex
        out[1:] &= ~ex[:-1]
    return _series(out, readings)


def energy_mismatch(
    readings: pd.DataFrame,
    steps: CounterSteps,
    system: SystemInfo,
    th: Thresholds,
    *,
    exclude: np.ndarray | None = None,
) -> tuple[pd.Series, list[dict]]:
    """Local days (the system's time zone; solar days without one) on which the power's energy
    and the counter's disagree.

    Only the compared steps count (:attr:`CounterSteps.compared`), less those touching an
    ``exclude``-d reading (a meter wired the other way: ``inverted_sign``). A day is flagged
    when ``|power - counter| > max(ENERGY_MISMATCH_MAX_SHARE x max(|power|, counter),
    ENERGY_MISMATCH_MIN_WH)``; its readings that carry a counter are the mask.

    Returns
    -------
    (mask, days)
        ``days``: one dict per flagged day (``day`` as the local date, ``power_wh``,
        ``counter_wh``).
    """
    n = len(readings)
    out = np.zeros(n, dtype=bool)
    use = steps.compared.copy()
    if exclude is not None and len(use):
        ex = np.asarray(exclude, dtype=bool)
        use &= ~ex[:-1] & ~ex[1:]
    if not use.any():
        return _series(out, readings), []
    t = _epoch_s(readings["ts"])
    day = _local_day(t, system)
    d_pair = day[:-1][use]
    days, inv = np.unique(d_pair, return_inverse=True)
    pw = np.bincount(inv, weights=steps.power_wh[use], minlength=len(days))
    cw = np.bincount(inv, weights=steps.counter_wh[use], minlength=len(days))
    diff = np.abs(pw - cw)
    bad = diff > np.maximum(
        th.energy_mismatch_max_share * np.maximum(np.abs(pw), cw), th.energy_mismatch_min_wh
    )
    found = []
    has_counter = np.isfinite(
        readings["e_wh"].to_numpy(dtype=float, na_value=np.nan)
        if "e_wh" in readings
        else np.full(n, np.nan)
    )
    for k in np.flatnonzero(bad):
        out |= (day == days[k]) & has_counter
        found.append(
            {
                "day": str(pd.Timestamp(int(days[k]) * 86400, unit="s").date()),
                "power_wh": float(pw[k]),
                "counter_wh": float(cw[k]),
            }
        )
    return _series(out, readings), found


def energy_totals(
    steps: CounterSteps, *, valid: np.ndarray | None = None, exclude: np.ndarray | None = None
) -> dict:
    """Energy from power and from the counter over the compared steps [Wh].

    Returns ``power_wh`` and ``counter_wh`` over the same steps (None without a counter; the
    steps touching an ``exclude``-d reading, a meter wired the other way, are left out),
    ``power_all_wh`` over every covered step, ``valid_power_wh`` over covered steps whose
    readings are both ``valid`` (not discarded by a flag), and ``resets``.
    """
    use = steps.compared.copy()
    if exclude is not None and len(use):
        ex = np.asarray(exclude, dtype=bool)
        use &= ~ex[:-1] & ~ex[1:]
    out = {
        "power_all_wh": float(steps.power_wh[steps.covered].sum()) if len(use) else 0.0,
        "power_wh": None,
        "counter_wh": None,
        "resets": int(steps.reset.sum()) if len(use) else 0,
    }
    if len(use) and use.any():
        out["power_wh"] = float(steps.power_wh[use].sum())
        out["counter_wh"] = float(steps.counter_wh[use].sum())
    if valid is not None and len(use):
        v = np.asarray(valid, dtype=bool)
        ok = steps.covered & v[:-1] & v[1:]
        out["valid_power_wh"] = float(steps.power_wh[ok].sum())
    return out
