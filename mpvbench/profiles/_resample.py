"""Energy-conserving resampling of irregular readings to fixed intervals.

Readings become *spans* of time with a known energy; an interval's measured energy is the energy
of the spans inside it, and its coverage the share of it that spans cover.

- An **aggregated** reading (``interval_s`` not null, e.g. the MPVBench release's 15-minute means)
  covers ``[ts, ts + interval_s)`` at its mean power ``p_w`` (cut at the next reading's ``ts``
  if the two would overlap).
- Two consecutive **instantaneous** samples ``i``, ``i + 1`` at most ``max_span_s`` apart cover
  ``[ts_i, ts_i+1)``. Its energy is the meter's own counter increment ``e_wh[i+1] - e_wh[i]``
  where both carry one and the increment is plausible (not negative, a counter reset, and at
  most ``max_counter_w`` times the span); else the trapezoidal rule ``(p_i + p_i+1) / 2 * dt``
  (the time-weighted mean of the linear interpolation between the samples).
- A span is dropped when either end is an invalid reading (flagged, or ``p_w`` not finite), and
  samples further apart than ``max_span_s`` leave the time between them uncovered (a gap).

A span's energy is spread uniformly over its time, so an interval boundary inside a span splits
its energy by the share of its time on each side: the total energy of the spans is conserved
exactly, whatever the resolution.

The meter's counter is also followed on its own (:func:`counter_pairs`): every pair of
consecutive readings that both carry a counter is a *counter span* with the counter's increase,
whether the pair is a covered span or a gap. A counter that falls (a reset or a rollover) gives
no span: its increase is unknown, and it is never read as negative energy. Counter spans across
gaps constrain the gap filling (:func:`mpvbench.profiles._fill.constrain_to_counter`); all of
them give the counter's energy per interval, against which the profiles are checked.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MAX_SPAN_FACTOR",
    "MIN_MAX_SPAN_S",
    "SPACING_DAYS",
    "COUNTER_MAX_W",
    "max_span_s",
    "resample_spans",
    "counter_pairs",
    "counter_energy",
    "spread_spans",
]

#: samples further apart than this multiple of the system's median spacing are a gap [-]
MAX_SPAN_FACTOR = 3.0
#: the gap threshold is never below this [s] (a 10-s logger may miss a few samples)
MIN_MAX_SPAN_S = 60.0
#: days at the start of a series whose sample spacing sets the gap threshold [days]
SPACING_DAYS = 7
#: default ceiling of a plausible counter increment, as mean power over the span [W]
COUNTER_MAX_W = 5000.0

_NS = 1_000_000_000


def max_span_s(
    ts_ns: np.ndarray, resolution_s: float, interval_s: np.ndarray | None = None
) -> float:
    """Largest distance of two instantaneous samples that still counts as covered [s].

    ``MAX_SPAN_FACTOR`` times the median spacing of the instantaneous samples within the first
    ``SPACING_DAYS`` of the series (so that reading a long series in chunks needs it only
    once), at least ``MIN_MAX_SPAN_S`` and at most the resolution.

    Parameters
    ----------
    ts_ns : array of int64
        Sorted sample times [ns since the epoch].
    resolution_s : float
        Profile resolution [s].
    interval_s : array, optional
        Averaging period of each reading [s]; readings with one are left out of the median.
    """
    ts_ns = np.asarray(ts_ns, dtype=np.int64)
    if interval_s is not None:
        inst = ~(np.isfinite(interval_s) & (np.asarray(interval_s) > 0))
        ts_ns = ts_ns[inst]
    if len(ts_ns):
        ts_ns = ts_ns[ts_ns < ts_ns[0] + SPACING_DAYS * 86400 * _NS]
    if len(ts_ns) < 2:
        return float(resolution_s)
    spacing = float(np.median(np.diff(ts_ns))) / _NS
    return float(min(max(MAX_SPAN_FACTOR * spacing, MIN_MAX_SPAN_S), resolution_s))


def _spans(
    t: np.ndarray,
    p_w: np.ndarray,
    e_wh: np.ndarray,
    interval_s: np.ndarray,
    valid: np.ndarray,
    span_max_s: float,
    counter_max_w: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start [s], end [s] and energy [Wh] of every covered span, sorted and disjoint."""
    n = len(t)
    if n == 0:
        empty = np.zeros(0)
        return empty, empty, empty
    agg = np.isfinite(interval_s) & (interval_s > 0)
    nxt_t = np.append(t[1:], np.inf)
    dt = nxt_t - t
    # aggregated readings: their own averaging period, cut at the next reading
    agg_end = np.minimum(t + np.where(agg, interval_s, 0.0), nxt_t)
    agg_ok = agg & valid & (agg_end > t)
    agg_e = p_w * (agg_end - t) / 3600.0
    # instantaneous pairs (i, i + 1)
    nxt_valid = np.append(valid[1:], False)
    nxt_agg = np.append(agg[1:], False)
    nxt_p = np.append(p_w[1:], np.nan)
    pair_ok = ~agg & valid & nxt_valid & (dt <= span_max_s)
    de = np.append(e_wh[1:], np.nan) - e_wh
    with np.errstate(invalid="ignore"):
        counter_ok = np.isfinite(de) & (de >= 0.0) & (de <= counter_max_w * dt / 3600.0)
    trap = np.where(nxt_agg, p_w, 0.5 * (p_w + nxt_p)) * dt / 3600.0
    pair_e = np.where(counter_ok, de, trap)
    ok = agg_ok | pair_ok
    start = t[ok]
    end = np.where(agg, agg_end, nxt_t)[ok]
    energy = np.where(agg, agg_e, pair_e)[ok]
    return start, end, energy


def resample_spans(
    ts_ns: np.ndarray,
    p_w: np.ndarray,
    *,
    bounds_ns: np.ndarray,
    e_wh: np.ndarray | None = None,
    interval_s: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    span_max_s: float,
    counter_max_w: float = COUNTER_MAX_W,
) -> tuple[np.ndarray, np.ndarray]:
    """Measured energy and covered time of consecutive intervals.

    Parameters
    ----------
    ts_ns : array of int64
        Reading times, sorted and unique [ns since the epoch, UTC].
    p_w : array
        Power of each reading [W] (mean power for aggregated readings).
    bounds_ns : array of int64
        Interval boundaries, increasing [ns]; ``len(bounds_ns) - 1`` intervals.
    e_wh : array, optional
        Cumulative energy counter [Wh], NaN where absent.
    interval_s : array, optional
        Averaging period [s], NaN for instantaneous samples.
    valid : array of bool, optional
        False for readings that must not be used (flagged); default all finite ``p_w``.
    span_max_s : float
        Largest covered distance between two instantaneous samples [s] (:func:`max_span_s`).
    counter_max_w : float
        Largest plausible mean power of a counter increment [W].

    Returns
    -------
    e_wh, covered_s : arrays
        Energy of the covered part of each interval [Wh] and its covered time [s].
    """
    ts_ns = np.asarray(ts_ns, dtype=np.int64)
    bounds_ns = np.asarray(bounds_ns, dtype=np.int64)
    n = len(ts_ns)
    origin = int(bounds_ns[0]) if len(bounds_ns) else 0
    t = (ts_ns - origin) / _NS
    b = (bounds_ns - origin) / _NS
    p = np.asarray(p_w, dtype=float)
    e = np.full(n, np.nan) if e_wh is None else np.asarray(e_wh, dtype=float)
    iv = np.full(n, np.nan) if interval_s is None else np.asarray(interval_s, dtype=float)
    ok = np.isfinite(p) if valid is None else (np.asarray(valid, dtype=bool) & np.isfinite(p))
    start, end, energy = _spans(t, p, e, iv, ok, float(span_max_s), float(counter_max_w))
    return spread_spans(b, start, end, energy)


def spread_spans(
    bounds: np.ndarray, start: np.ndarray, end: np.ndarray, energy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Energy and covered time per interval of disjoint spans, each spread uniformly over itself.

    ``bounds``, ``start``, ``end`` in one unit of time (the covered time comes in that unit),
    ``energy`` [Wh]; spans sorted by ``start``.
    """
    if len(start) == 0:
        zeros = np.zeros(max(len(bounds) - 1, 0))
        return zeros, zeros.copy()
    # cumulative energy and covered time are piecewise linear in time: exact at any boundary
    x = np.empty(2 * len(start))
    x[0::2], x[1::2] = start, end
    cum_e = np.empty_like(x)
    cum_e[0::2] = np.concatenate([[0.0], np.cumsum(energy)[:-1]])
    cum_e[1::2] = np.cumsum(energy)
    dur = end - start
    cum_t = np.empty_like(x)
    cum_t[0::2] = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
    cum_t[1::2] = np.cumsum(dur)
    e_at = np.interp(bounds, x, cum_e)
    t_at = np.interp(bounds, x, cum_t)
    return np.diff(e_at), np.clip(np.diff(t_at), 0.0, None)


def counter_pairs(
    ts_ns: np.ndarray,
    e_wh: np.ndarray,
    *,
    longer_than_s: float | None = None,
    at_most_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Consecutive readings that both carry a counter: start [ns], end [ns], increase [Wh].

    Parameters
    ----------
    ts_ns : array of int64
        Reading times, sorted and unique [ns since the epoch].
    e_wh : array
        Cumulative counter [Wh], NaN where absent (a pair needs it on both readings).
    longer_than_s, at_most_s : float, optional
        Keep the pairs further apart than ``longer_than_s`` (gaps), or at most ``at_most_s``
        apart (covered spans) [s].

    Returns
    -------
    (t0_ns, t1_ns, de_wh)
        The increase is negative where the counter fell (a reset or a rollover).
    """
    ts_ns = np.asarray(ts_ns, dtype=np.int64)
    e = np.asarray(e_wh, dtype=float)
    if len(ts_ns) < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy(), np.zeros(0)
    dt = np.diff(ts_ns) / _NS
    ok = np.isfinite(e[:-1]) & np.isfinite(e[1:])
    if longer_than_s is not None:
        ok &= dt > longer_than_s
    if at_most_s is not None:
        ok &= dt <= at_most_s
    i = np.flatnonzero(ok)
    return ts_ns[i], ts_ns[i + 1], e[i + 1] - e[i]


def counter_energy(
    ts_ns: np.ndarray, e_wh: np.ndarray, bounds_ns: np.ndarray, *, at_most_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The counter's energy [Wh] and the time it covers [s] per interval, from the counter spans
    at most ``at_most_s`` long (a fallen counter gives none)."""
    bounds_ns = np.asarray(bounds_ns, dtype=np.int64)
    t0, t1, de = counter_pairs(ts_ns, e_wh, at_most_s=at_most_s)
    keep = de >= 0.0
    origin = int(bounds_ns[0]) if len(bounds_ns) else 0
    return spread_spans(
        (bounds_ns - origin) / _NS, (t0[keep] - origin) / _NS, (t1[keep] - origin) / _NS, de[keep]
    )
