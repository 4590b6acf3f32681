"""Gap filling of one system's resampled intervals.

An interval is ``measured`` when readings cover all of it. Every other interval (a gap: no
readings, readings too far apart, or flagged readings) is filled, in this order:

1. **Night**: where the clear-sky potential is zero the sun is down: 0 W (``modelled``).
2. **Short gaps** (a run of at most ``SHORT_GAP_S``): ``interpolated`` — the clear-sky index
   ``k = p_w / potential`` interpolated linearly between the measured intervals on either side
   and multiplied by the potential (where a neighbour has too little potential for a stable
   index, the power itself is interpolated).
3. **Same-site systems**: for each interval, ``potential x k_sibling x c``, with ``k_sibling`` the
   clear-sky index of a system at the same site measured in that interval, and ``c`` a
   calibration of this system against that one (per hour of the day, ratio of energies over the
   intervals both measured within ``CALIBRATION_DAYS`` of the gap — ``CALIBRATION_WIDE_DAYS``
   inside a long outage — shrunk towards the all-day ratio); among several siblings the one that reproduced this system best over the calibration
   window is used first (``modelled``). Whole days and weeks are filled this way. Twilight
   intervals of such a day, where the sibling's index is unstable, take the day's mean index.
4. **Neighbours** (systems at another site within ``NEIGHBOUR_MAX_KM``, measured at the time):
   for runs without a sibling of at most ``MAX_SELF_FILL_S``, the same fill as step 3 from the
   neighbour that reproduced this system best over the calibration window, provided its
   calibrated index reproduced the window's daily energies better than step 5 reproduces
   them, each window day predicted from the others (:func:`_self_day_error`): cloud fields
   differ between sites, and a system shaded in winter follows a distant one only on overcast
   days. The run's intervals the neighbour cannot fill (twilight) go to step 5 (``modelled``).
5. **The system's own measurements around the gap**: ``potential x K(hour)``, with ``K`` the
   ratio of measured to potential energy per hour of the day over the measured intervals
   within ``SELF_WINDOW_DAYS`` of the gap, days weighted by ``exp(-distance / SELF_DECAY_DAYS)``
   and scaled to the weighted median day (:func:`_self_ratio`) (``modelled``) — for runs without a sibling of at most
   ``MAX_SELF_FILL_S`` (3 days, night included); longer runs stay ``missing`` (rdtools'
   convention: a gap longer than the maximum is not filled at all, rather than partly).

Intervals in periods flagged ``not_commissioned`` or ``decommissioned`` are not filled (the system
did not exist): ``missing``, at any length. A partly covered interval keeps its measured energy
and is completed by the fill for its uncovered share (its source is the fill's); if no fill is
possible and readings cover at least half of it, its own mean power completes it
(``interpolated``). Fills are clipped to ``[0, ceiling]``, the ceiling being the inverter rating
``ac_power_w`` or the highest measured interval mean where that is higher (hand-written
metadata is sometimes copied from another system).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = [
    "SHORT_GAP_S",
    "MAX_SELF_FILL_S",
    "CALIBRATION_DAYS",
    "SELF_WINDOW_DAYS",
    "K_POTENTIAL_MIN",
    "NEIGHBOUR_MAX_KM",
    "Sibling",
    "FillResult",
    "fill_gaps",
    "constrain_to_counter",
]

#: longest run of intervals filled by interpolation [s]
SHORT_GAP_S = 3600.0
#: longest run without a same-site system filled from the system's own measurements [s]
MAX_SELF_FILL_S = 3 * 86400.0
#: farthest system at another site whose clear-sky index may fill a gap [km]
NEIGHBOUR_MAX_KM = 50.0
#: half-width of the window over which a system is calibrated against a sibling [days]
CALIBRATION_DAYS = 14
#: the same when the system measured nothing within CALIBRATION_DAYS (a long outage) [days]
CALIBRATION_WIDE_DAYS = 90
#: half-width of the window of own measurements used for a fill without sibling [days]
SELF_WINDOW_DAYS = 7
#: a clear-sky index needs at least this share of the inverter rating as potential [-]
K_POTENTIAL_MIN = 0.03
#: prior weight (in intervals) of the all-day ratio in a per-hour ratio [-]
SHRINK_INTERVALS = 8.0
#: calibration days whose ratio is more than this factor from the median day's are left out [-]
DAY_RATIO_FACTOR = 3.0
#: calibration days with less output than this share of their reference are left out [-]
MIN_DAY_RATIO = 0.05
#: e-folding distance of the weight of a day in a fill from own measurements [days]; chosen on
#: ``benchmarks/bench_gapfill.py`` (0.7 gave a lower daily error than 0.4, 1.5, 3 or no decay)
SELF_DECAY_DAYS = 0.7
#: clear-sky indices are limited to this (cloud enhancement) [-]
K_MAX = 1.6
#: share of an interval that its own readings must cover to complete it from its own mean [-]
OWN_MEAN_MIN_COVERAGE = 0.5
#: a counter that rose across a gap by more than this times the clear-sky energy there ... [-]
COUNTER_MAX_POTENTIAL_FACTOR = 2.0
#: ... plus this does not count the system's generation: the gap is filled without it [Wh]
COUNTER_SLACK_WH = 2.0
#: intervals at or above this share of a system's rating are left out of a calibration
#: against another system: the inverter limit, not the sky, set their power [-]
CALIBRATION_MAX_RATING_SHARE = 0.97

MEASURED, INTERPOLATED, MODELLED, MISSING = "measured", "interpolated", "modelled", "missing"


@dataclass
class Sibling:
    """Another system (same site, or a neighbour), on the same intervals.

    Attributes
    ----------
    system_id : str
    p_w : array
        Its mean power in intervals it fully measured [W], NaN elsewhere.
    potential_w : array
        Its clear-sky potential [W].
    ac_power_w : float
        Its inverter rating [W].
    """

    system_id: str
    p_w: np.ndarray
    potential_w: np.ndarray
    ac_power_w: float

    def k(self) -> np.ndarray:
        """Clear-sky index where it is stable, NaN elsewhere [-]."""
        ok = self.potential_w >= K_POTENTIAL_MIN * self.ac_power_w
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(ok, self.p_w / self.potential_w, np.nan)
        return np.clip(k, 0.0, K_MAX)


@dataclass
class FillResult:
    """Filled intervals of one system.

    Attributes
    ----------
    p_w, e_wh : arrays
        Mean power [W] and energy [Wh] of each interval, NaN where missing.
    source : array of str
        measured | interpolated | modelled | missing.
    sibling : array of str
        The system (same site or neighbour) whose index filled the interval ("" otherwise).
    fill_p_w : array, optional
        The fill's power for the uncovered share of each interval [W] (NaN where none).
    counter : array of bool, optional
        The interval's fill was scaled to the energy counter (:func:`constrain_to_counter`).
    """

    p_w: np.ndarray
    e_wh: np.ndarray
    source: np.ndarray
    sibling: np.ndarray
    fill_p_w: np.ndarray | None = None
    counter: np.ndarray | None = None


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges of the True runs of a boolean array."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _hour_ratio(
    num: np.ndarray,
    den: np.ndarray,
    hour: np.ndarray,
    day: np.ndarray,
    use: np.ndarray,
    weight: np.ndarray | None = None,
    outlier_factor: float | None = DAY_RATIO_FACTOR,
) -> np.ndarray | None:
    """Ratio of sums per hour of the day, shrunk towards the all-day ratio; None without data.

    Days with next to no output for their potential (ratio below ``MIN_DAY_RATIO``: an unflagged
    outage, or snow) and, with ``outlier_factor`` (calibration against a sibling, whose ratio
    should be steady), days whose ratio is further than that factor from the median day's are
    left out first, so that the calibration describes the system while it works.
    """
    if not use.any():
        return None
    d_num = pd.Series(num[use]).groupby(day[use]).sum()
    d_den = pd.Series(den[use]).groupby(day[use]).sum()
    ok = d_den > 0
    if not ok.any():
        return None
    d_ratio = d_num[ok] / d_den[ok]
    d_ratio = d_ratio[d_ratio >= MIN_DAY_RATIO]
    if d_ratio.empty:
        return None
    keep_days = d_ratio.index
    if outlier_factor is not None:
        med = float(d_ratio.median())
        keep = (d_ratio >= med / outlier_factor) & (d_ratio <= med * outlier_factor)
        keep_days = d_ratio.index[keep]
    use = use & np.isin(day, np.asarray(keep_days))
    if den[use].sum() <= 0:
        return None
    if weight is not None:
        num, den = num * weight, den * weight
    overall = num[use].sum() / den[use].sum()
    num_h = np.bincount(hour[use], weights=num[use], minlength=24)
    den_h = np.bincount(hour[use], weights=den[use], minlength=24)
    w = SHRINK_INTERVALS * den[use].mean()
    return (num_h + w * overall) / (den_h + w)


def _self_day_error(
    p_full: np.ndarray, pot: np.ndarray, stable: np.ndarray, day: np.ndarray
) -> float:
    """Daily-energy error of step 5 over a window, each day predicted from the other days.

    The prediction of a day's ratio of measured to potential energy is the weighted median of
    the other days' ratios, weights ``exp(-distance / SELF_DECAY_DAYS)`` as in step 5; the
    error is sum |predicted - measured| / sum measured energy over the days (inf with fewer
    than two days), the same measure as a neighbour's ``day_error``.
    """
    use = np.isfinite(p_full) & stable
    if not use.any():
        return float("inf")
    d = day[use] - day[use].min()
    num = np.bincount(d, weights=p_full[use])
    den = np.bincount(d, weights=pot[use])
    days = np.flatnonzero(den > 0)
    if len(days) < 2:
        return float("inf")
    ratio = num[days] / den[days]
    basis = ratio >= MIN_DAY_RATIO  # as step 5: days with next to no output do not predict
    err = 0.0
    for i, dd in enumerate(days):
        others = basis.copy()
        others[i] = False
        if not others.any():
            return float("inf")
        r, w = ratio[others], np.exp(-np.abs(days[others] - dd) / SELF_DECAY_DAYS)
        order = np.argsort(r, kind="stable")
        cum = np.cumsum(w[order])
        pred = r[order][min(np.searchsorted(cum, 0.5 * cum[-1]), len(order) - 1)]
        err += abs(pred - ratio[i]) * den[dd]
    return float(err / max(num[days].sum(), 1e-9))


def _self_ratio(
    num: np.ndarray,
    den: np.ndarray,
    hour: np.ndarray,
    day: np.ndarray,
    use: np.ndarray,
    weight: np.ndarray,
) -> np.ndarray | None:
    """Per-hour ratio for a fill from the system's own measurements (step 5).

    The shape over the day is the weighted per-hour ratio of sums (:func:`_hour_ratio`); its
    level is the weighted median of the daily ratios rather than their mean: daily yields are
    skewed (a few bright days among many dull ones), and the median day is the better guess for
    a day nobody saw — on the real release it lowers both the daily error and the energy bias.
    """
    shape = _hour_ratio(num, den, hour, day, use, weight, None)
    if shape is None:
        return None
    d_num = pd.Series(num[use]).groupby(day[use]).sum()
    d_den = pd.Series(den[use]).groupby(day[use]).sum()
    d_w = pd.Series(weight[use]).groupby(day[use]).mean()
    ok = (d_den > 0) & (d_num >= MIN_DAY_RATIO * d_den)
    if not ok.any():
        return None
    ratio = (d_num[ok] / d_den[ok]).to_numpy()
    w = d_w[ok].to_numpy()
    order = np.argsort(ratio, kind="stable")
    cum = np.cumsum(w[order])
    median = float(ratio[order][min(np.searchsorted(cum, 0.5 * cum[-1]), len(order) - 1)])
    overall = float((num[use] * weight[use]).sum() / (den[use] * weight[use]).sum())
    return shape * (median / overall) if overall > 0 else None


def fill_gaps(
    e_meas_wh: np.ndarray,
    covered_s: np.ndarray,
    potential_w: np.ndarray | None,
    *,
    resolution_s: float,
    starts: pd.DatetimeIndex,
    ac_power_w: float,
    excluded: np.ndarray | None = None,
    siblings: list[Sibling] | None = None,
    neighbours: list[Sibling] | None = None,
    fill: bool = True,
    potential_unclipped_w: np.ndarray | None = None,
) -> FillResult:
    """Fill the gaps of one system (module docstring).

    Parameters
    ----------
    e_meas_wh, covered_s : arrays
        Measured energy [Wh] and covered time [s] of each interval (:func:`resample_spans`).
    potential_w : array or None
        Clear-sky potential [W]; None: no modelled fills (only interpolation of short gaps).
    resolution_s : float
        Interval length [s].
    starts : DatetimeIndex
        Interval starts (tz-aware), for the per-hour and per-day ratios.
    ac_power_w : float
        Inverter rating [W].
    excluded : array of bool, optional
        Intervals never filled (not commissioned, decommissioned).
    siblings : list of Sibling, optional
        Systems at the same site on the same intervals.
    neighbours : list of Sibling, optional
        Systems at other sites within ``NEIGHBOUR_MAX_KM`` on the same intervals.
    fill : bool
        False: no filling at all (every interval not fully measured is missing).
    potential_unclipped_w : array, optional
        The clear-sky potential without the inverter limit [W]: the clear-sky index that
        passes between systems is taken against it (a clipped potential would compress the
        index of a system that clips, and the fill of one that does not); default
        ``potential_w``. Siblings' ``potential_w`` are unclipped likewise.
    """
    n = len(e_meas_wh)
    starts = pd.DatetimeIndex(starts).tz_convert("UTC")
    hour = np.asarray(starts.hour, dtype=np.int64)
    day = starts.asi8 // (86400 * 10**9)
    res_h = resolution_s / 3600.0
    cov = np.clip(covered_s / resolution_s, 0.0, 1.0)
    excluded = np.zeros(n, bool) if excluded is None else np.asarray(excluded, bool)
    # readings of excluded periods are invalid: nothing there is measured
    full = (covered_s >= resolution_s - 1e-6) & ~excluded
    with np.errstate(invalid="ignore", divide="ignore"):
        p_cov = np.where((covered_s > 0) & ~excluded, e_meas_wh / (covered_s / 3600.0), np.nan)
    p_full = np.where(full, p_cov, np.nan)
    source = np.full(n, MISSING, dtype=object)
    source[full] = MEASURED
    sib_used = np.full(n, "", dtype=object)
    fp = np.full(n, np.nan)  # fill power for the uncovered share [W]
    need = ~full & ~excluded
    if fill and need.any():
        pot = np.zeros(n) if potential_w is None else np.asarray(potential_w, dtype=float)
        pot_u = pot if potential_unclipped_w is None else np.asarray(potential_unclipped_w, float)
        have_pot = potential_w is not None
        stable = pot >= K_POTENTIAL_MIN * ac_power_w
        # calibrations against other systems leave out what the inverter limit shaped
        cal_ok = stable & ~(np.nan_to_num(p_full) >= CALIBRATION_MAX_RATING_SHARE * ac_power_w)
        with np.errstate(invalid="ignore", divide="ignore"):
            k_self = np.clip(np.where(stable, p_full / pot, np.nan), 0.0, K_MAX)
        # 1. nights
        if have_pot:
            night = need & (pot <= 0.0)
            fp[night] = 0.0
            source[night] = MODELLED
        # 2. short gaps
        max_short = int(SHORT_GAP_S // resolution_s)
        per_day = int(86400 // resolution_s)
        long_need = np.zeros(n, bool)
        for a, b in _runs(need):
            if b - a > max_short:
                long_need[a:b] = True
                continue
            gi = np.arange(a, b)[np.isnan(fp[a:b])]
            if len(gi) == 0:
                continue
            before, after = a - 1, b
            kb = k_self[before] if before >= 0 else np.nan
            ka = k_self[after] if after < n else np.nan
            pb = p_full[before] if before >= 0 else np.nan
            pa = p_full[after] if after < n else np.nan
            x = (gi - before) / (after - before)
            if have_pot and np.isfinite(kb) and np.isfinite(ka):
                fp[gi] = (kb + (ka - kb) * x) * pot[gi]
            elif have_pot and (np.isfinite(kb) or np.isfinite(ka)) and stable[gi].all():
                fp[gi] = (kb if np.isfinite(kb) else ka) * pot[gi]
            elif np.isfinite(pb) and np.isfinite(pa):
                fp[gi] = pb + (pa - pb) * x
            elif np.isfinite(pb) or np.isfinite(pa):
                fp[gi] = pb if np.isfinite(pb) else pa
            else:
                long_need[gi] = True
                continue
            source[gi] = INTERPOLATED
        if have_pot:
            todo = long_need & np.isnan(fp)
            # 3. same-site systems
            if siblings and todo.any():
                _fill_from_siblings(
                    todo, fp, source, sib_used, p_full, pot_u, cal_ok, hour, day, siblings,
                    per_day,
                )  # fmt: skip
                # twilight intervals of a day filled from a sibling (whose index is unstable
                # there) take that day's mean index of the sibling fill
                _fill_twilight(long_need & np.isnan(fp), fp, source, sib_used, pot_u, day)
            # 4. neighbours, 5. the system's own measurements
            todo = long_need & np.isnan(fp)
            nb_ks = [s.k() for s in neighbours] if neighbours else []
            max_self = int(MAX_SELF_FILL_S // resolution_s)
            # a run without sibling is bounded by measured (or sibling-filled) daylight
            # intervals; nights neither bound nor break it, but count in its length
            lit = np.flatnonzero(pot > 0.0)
            for ra, rb in _runs(todo[lit]):
                idx = lit[ra:rb]
                a, b = int(idx[0]), int(idx[-1]) + 1
                if b - a > max_self:
                    continue
                if neighbours:
                    _fill_from_neighbours(
                        idx, fp, source, sib_used, p_full, pot, stable, hour, day,
                        neighbours, nb_ks, per_day, pot_u, cal_ok,
                    )  # fmt: skip
                    idx = idx[np.isnan(fp[idx])]
                    if len(idx) == 0:
                        continue
                lo, hi = (
                    max(0, a - SELF_WINDOW_DAYS * per_day),
                    min(n, b + SELF_WINDOW_DAYS * per_day),
                )
                win = np.arange(lo, hi)
                use = np.isfinite(k_self[win]) & stable[win]
                # nearer days weigh more: weather spells last a few days
                dist_d = np.maximum(a - win, win - (b - 1)).clip(min=0) / per_day
                weight = np.exp(-dist_d / SELF_DECAY_DAYS)
                ratio = _self_ratio(
                    np.nan_to_num(p_full[win]), pot[win], hour[win], day[win], use, weight
                )
                if ratio is None:
                    continue
                fp[idx] = ratio[hour[idx]] * pot[idx]
                source[idx] = MODELLED
    # the ceiling: the rating, or the highest measured mean where the metadata understates it
    ceiling = max(ac_power_w, float(np.nanmax(p_full, initial=0.0)))
    fp = np.clip(fp, 0.0, ceiling)
    if fill:  # partly covered intervals without a fill: complete them from their own mean
        own = need & np.isnan(fp) & (cov >= OWN_MEAN_MIN_COVERAGE) & np.isfinite(p_cov)
        fp[own] = p_cov[own]
        source[own] = INTERPOLATED
    e = np.where(full, e_meas_wh, np.nan)
    filled = ~full & np.isfinite(fp)
    e[filled] = e_meas_wh[filled] + fp[filled] * (1.0 - cov[filled]) * res_h
    source[~full & ~filled] = MISSING
    p = e / res_h
    return FillResult(
        p_w=p,
        e_wh=e,
        source=source.astype(str),
        sibling=sib_used.astype(str),
        fill_p_w=np.where(filled, fp, np.nan),
        counter=np.zeros(n, dtype=bool),
    )


def constrain_to_counter(
    result: FillResult,
    e_meas_wh: np.ndarray,
    covered_s: np.ndarray,
    potential_w: np.ndarray | None,
    *,
    starts_ns: np.ndarray,
    resolution_s: float,
    gaps: tuple[np.ndarray, np.ndarray, np.ndarray],
    excluded: np.ndarray | None = None,
) -> None:
    """Scale the fill of every gap that the energy counter spans to the counter's increase.

    A gap between two valid readings that both carry the counter holds exactly the counter's
    increase ``de`` (:func:`mpvbench.profiles._resample.counter_pairs`). The uncovered time of
    the intervals inside ``[t0, t1)`` gets ``de`` shaped by the fill's power there (which follows
    the clear-sky potential and the index of the system or a sibling), or by the clear-sky
    potential where the fill has no energy (without a potential: evenly). A gap at night (no
    shape) stays as it is, and so does one whose counter rose by more than
    :data:`COUNTER_MAX_POTENTIAL_FACTOR` times the clear-sky energy (plus
    :data:`COUNTER_SLACK_WH`): that counter does not count this generation. An interval that had
    no fill (``missing``) becomes ``modelled``. ``result`` is changed in place; its ``counter``
    marks the intervals so filled.

    Parameters
    ----------
    result : FillResult
        :func:`fill_gaps` of the same intervals.
    e_meas_wh, covered_s : arrays
        Measured energy [Wh] and covered time [s] per interval.
    potential_w : array or None
        Clear-sky potential [W].
    starts_ns : array of int64
        Interval starts [ns since the epoch].
    resolution_s : float
    gaps : (t0_ns, t1_ns, de_wh)
        Counter spans across gaps whose readings are valid, with a plausible increase.
    excluded : array of bool, optional
        Intervals never filled.
    """
    t0s, t1s, des = gaps
    n = len(starts_ns)
    if n == 0 or len(t0s) == 0:
        return
    res_ns = int(round(resolution_s * 1e9))
    first = int(starts_ns[0])
    res_h = resolution_s / 3600.0
    fill_p = result.fill_p_w if result.fill_p_w is not None else np.full(n, np.nan)
    pot = np.zeros(n) if potential_w is None else np.nan_to_num(np.asarray(potential_w, float))
    uncovered = np.clip(resolution_s - np.asarray(covered_s, dtype=float), 0.0, resolution_s)
    excluded = np.zeros(n, bool) if excluded is None else np.asarray(excluded, bool)
    for t0, t1, de in zip(t0s.tolist(), t1s.tolist(), des.tolist()):
        j0 = max(0, (t0 - first) // res_ns)
        j1 = min(n, -(-(t1 - first) // res_ns))
        if j1 <= j0:
            continue
        j = np.arange(j0, j1)
        lo = np.maximum(starts_ns[j], t0)
        hi = np.minimum(starts_ns[j] + res_ns, t1)
        overlap = np.clip((hi - lo) / 1e9, 0.0, None)
        overlap = np.minimum(overlap, uncovered[j])
        keep = overlap > 0
        j, overlap = j[keep], overlap[keep]
        if len(j) == 0 or excluded[j].any():
            continue
        if potential_w is not None:
            # more than the clear sky could give is no generation counter (an import counter
            # of a meter wired the other way, a counter that restarted and regrew)
            pot_wh = float((pot[j] * overlap).sum()) / 3600.0
            if de > COUNTER_MAX_POTENTIAL_FACTOR * pot_wh + COUNTER_SLACK_WH:
                continue
            shapes = (np.nan_to_num(fill_p[j]), pot[j])
        else:
            shapes = (np.nan_to_num(fill_p[j]), np.ones(len(j)))
        for shape in shapes:
            w = np.clip(shape, 0.0, None) * overlap
            if w.sum() > 0:
                break
        if w.sum() <= 0:
            continue  # a gap at night: nothing to shape, nothing to scale
        e_gap = de * w / w.sum()
        rest = np.clip(uncovered[j] - overlap, 0.0, None)  # uncovered time outside this gap
        e_rest = np.where(np.isfinite(fill_p[j]), fill_p[j], 0.0) * rest / 3600.0
        result.e_wh[j] = np.asarray(e_meas_wh, dtype=float)[j] + e_gap + e_rest
        result.p_w[j] = result.e_wh[j] / res_h
        was_missing = result.source[j] == MISSING
        result.source[j[was_missing]] = MODELLED
        result.counter[j] = True


def _fill_twilight(
    todo: np.ndarray,
    fp: np.ndarray,
    source: np.ndarray,
    sib_used: np.ndarray,
    pot: np.ndarray,
    day: np.ndarray,
) -> None:
    """Step 3b, in place: ``potential x`` the day's mean index of its sibling-filled intervals."""
    filled = sib_used != ""
    if not (todo.any() and filled.any()):
        return
    num = pd.Series(fp[filled]).groupby(day[filled]).sum()
    den = pd.Series(pot[filled]).groupby(day[filled]).sum()
    who = pd.Series(sib_used[filled]).groupby(day[filled]).first()
    k_day = (num / den.where(den > 0)).dropna()
    idx = np.flatnonzero(todo & (pot > 0.0) & np.isin(day, k_day.index.to_numpy()))
    if len(idx) == 0:
        return
    fp[idx] = k_day.reindex(day[idx]).to_numpy() * pot[idx]
    source[idx] = MODELLED
    sib_used[idx] = who.reindex(day[idx]).to_numpy()


def _rank_siblings(win, siblings, ks, p_full, pot, stable, hour, day) -> list[tuple]:
    """Siblings calibrated over the window ``win``, best first.

    ``pot``: the unclipped potential; ``stable``: intervals to calibrate on (a stable index,
    the system below its limit); a sibling's intervals at its own limit are left out too.
    Returns (error, id, sibling, k, ratio, day_error): ``error`` over the window's intervals,
    ``day_error`` over its daily energies (both sum |predicted - measured| / sum measured).
    """
    ranked = []
    for s, k in zip(siblings, ks):
        est = k[win] * pot[win]
        free = ~(np.nan_to_num(s.p_w[win]) >= CALIBRATION_MAX_RATING_SHARE * s.ac_power_w)
        use = np.isfinite(est) & np.isfinite(p_full[win]) & stable[win] & free
        ratio = _hour_ratio(
            np.nan_to_num(p_full[win]), np.nan_to_num(est), hour[win], day[win], use
        )
        if ratio is None:
            continue
        pred = ratio[hour[win][use]] * est[use]
        meas = p_full[win][use]
        err = np.abs(pred - meas).sum() / max(np.abs(meas).sum(), 1e-9)
        d = day[win][use]
        d_pred = np.bincount(d - d.min(), weights=pred)
        d_meas = np.bincount(d - d.min(), weights=meas)
        day_err = np.abs(d_pred - d_meas).sum() / max(d_meas.sum(), 1e-9)
        ranked.append((err, s.system_id, s, k, ratio, day_err))
    ranked.sort(key=lambda r: (r[0], r[1]))
    return ranked


def _ranked_around(
    a, b, others, ks, p_full, pot, stable, hour, day, per_day
) -> tuple[list[tuple], np.ndarray]:
    """:func:`_rank_siblings` over ``CALIBRATION_DAYS`` around the run ``[a, b)``, or over
    ``CALIBRATION_WIDE_DAYS`` where nothing could be calibrated in the narrow window; with the
    window used."""
    n = len(p_full)
    ranked, win = [], np.arange(0)
    for half_days in (CALIBRATION_DAYS, CALIBRATION_WIDE_DAYS):
        win = np.arange(max(0, a - half_days * per_day), min(n, b + half_days * per_day))
        ranked = _rank_siblings(win, others, ks, p_full, pot, stable, hour, day)
        if ranked:
            break
    return ranked, win


def _fill_from_ranked(idx, ranked, fp, source, sib_used, pot, hour) -> None:
    """Fill the still empty intervals of ``idx`` in place, from each ranked system in turn:
    ``ratio(hour) x k x potential`` where its index ``k`` is stable."""
    for _err, sid, _s, k, ratio, _day_err in ranked:
        free = idx[np.isnan(fp[idx])]
        if len(free) == 0:
            break
        kk = k[free]
        ok = np.isfinite(kk)
        take = free[ok]
        fp[take] = ratio[hour[take]] * kk[ok] * pot[take]
        source[take] = MODELLED
        sib_used[take] = sid


def _fill_from_siblings(
    todo: np.ndarray,
    fp: np.ndarray,
    source: np.ndarray,
    sib_used: np.ndarray,
    p_full: np.ndarray,
    pot: np.ndarray,
    stable: np.ndarray,
    hour: np.ndarray,
    day: np.ndarray,
    siblings: list[Sibling],
    per_day: int,
) -> None:
    """Step 3 of the module docstring, in place, one run of ``todo`` at a time."""
    ks = [s.k() for s in siblings]
    for a, b in _runs(todo):
        ranked, _ = _ranked_around(a, b, siblings, ks, p_full, pot, stable, hour, day, per_day)
        _fill_from_ranked(np.arange(a, b), ranked, fp, source, sib_used, pot, hour)


def _fill_from_neighbours(
    idx: np.ndarray,
    fp: np.ndarray,
    source: np.ndarray,
    sib_used: np.ndarray,
    p_full: np.ndarray,
    pot: np.ndarray,
    stable: np.ndarray,
    hour: np.ndarray,
    day: np.ndarray,
    neighbours: list[Sibling],
    ks: list[np.ndarray],
    per_day: int,
    pot_u: np.ndarray | None = None,
    cal_ok: np.ndarray | None = None,
) -> None:
    """Step 4 of the module docstring, in place, for the daylight intervals ``idx`` of one run.

    Neighbours are tried best-calibrated first; one fills only if its calibrated index
    reproduced the window's daily energies better than the system's own measurements do
    (:func:`_self_day_error`, the same error measure).
    """
    a, b = int(idx[0]), int(idx[-1]) + 1
    pot_u = pot if pot_u is None else pot_u
    cal_ok = stable if cal_ok is None else cal_ok
    ranked, win = _ranked_around(a, b, neighbours, ks, p_full, pot_u, cal_ok, hour, day, per_day)
    if not ranked:
        return
    # over the same window as the neighbours' errors
    own_err = _self_day_error(p_full[win], pot[win], stable[win], day[win])
    better = [r for r in ranked if r[5] < own_err]
    _fill_from_ranked(idx, better, fp, source, sib_used, pot_u, hour)
