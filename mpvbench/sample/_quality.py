"""Data-quality faults of the sample: what ``mpvbench validate`` must find, with its answer key.

Each injector changes values or stamps of readings that are written anyway, never the number
of lines, and draws from its own random stream (``SeedSequence([seed, 3, j])``), so the other
faults of the sample stay where they were. The answer key lists each fault with ``start`` and
``end`` in true UTC and the 1-based lines of the readings it touched; the metadata faults
(``orientation_mismatch``, ``rating_mismatch``) name ``systems.toml`` and the values written.

Fault kinds (the check names of :mod:`mpvbench.validate.checks`): ``not_commissioned``,
``decommissioned``, ``spike``, ``negative_power``, ``night_production``, ``sensor_offline``,
``irregular_stamps``, ``duplicate_stamps``, ``dst_gap``, ``orientation_mismatch``,
``rating_mismatch``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mpvbench.sample._lines import Fault, LineFile
from mpvbench.sample._physics import STEP_S

if TYPE_CHECKING:
    from mpvbench.sample._context import _Ctx

#: power the meter reports in a spike [x inverter rating]
SPIKE_FACTOR = 1.9
#: implausible negative power (a meter counting a load) [W]
NEGATIVE_P_W = -35.0
#: production logged at night (a clock error) [W]
NIGHT_P_W = (60.0, 120.0)
#: the metadata of this system is copied from that one (tilt and azimuth)
ORIENTATION_COPIED = ("pf-tasmota", "pf-shelly1")
#: this system's systems.toml states this module rating [W] (the truth is twice that)
RATING_WRONG = ("ka-mystrom", 200.0)


def _local_day_time(ctx: _Ctx, d: int, hour: float) -> float:
    day0, _ = ctx.day_epoch(d)
    return day0 + 3600.0 * hour


def commissioned(ctx: _Ctx, file: str) -> None:
    """Zero production from the start until the first production on local day 1."""
    p = ctx.truth.p_ac_w
    day1, _ = ctx.day_epoch(1)
    first = int(np.flatnonzero((np.asarray(ctx.epoch) >= day1) & (p > 5.0))[0])
    t1 = float(np.asarray(ctx.epoch)[first])
    p[:first] = 0.0
    if 1 in ctx.fault_days:
        ctx.fault_days.remove(1)  # no other fault on the commissioning day
    ctx.log.add(
        Fault(
            "not_commissioned",
            ctx.spec.system_id,
            file,
            "system not yet commissioned: the plug logs 0 W until its first production on day 1",
            float(np.asarray(ctx.epoch)[0]),
            t1,
            has_lines=False,
        )
    )


def decommissioned(ctx: _Ctx, file: str) -> None:
    """Zero production from local noon of the second-to-last day to the end."""
    p = ctx.truth.p_ac_w
    n_days = len(ctx.day_starts) - 1
    t0 = _local_day_time(ctx, n_days - 2, 12.0)
    last = int(np.flatnonzero((np.asarray(ctx.epoch) < t0) & (p > 5.0))[-1])
    p[last + 1 :] = 0.0
    for d in (n_days - 2,):
        if d in ctx.fault_days:
            ctx.fault_days.remove(d)
    ctx.log.add(
        Fault(
            "decommissioned",
            ctx.spec.system_id,
            file,
            "system taken down at local noon: the plug logs 0 W from then to the end",
            float(np.asarray(ctx.epoch)[last] + STEP_S),
            float(np.asarray(ctx.epoch)[-1] + STEP_S),
            has_lines=False,
        )
    )


def _free_day(ctx: _Ctx, rng: np.random.Generator, *, avoid_clear: bool = True) -> int:
    days = [d for d in ctx.fault_days if not avoid_clear or ctx.weather.regimes[d] != "clear"]
    days = days or list(ctx.fault_days)
    if not days:  # a short sample: share a day with another fault
        return int(rng.integers(1, len(ctx.day_starts) - 2))
    d = int(days[int(rng.integers(len(days)))])
    ctx.fault_days.remove(d)
    return d


def spikes(ctx: _Ctx, file: str, rng: np.random.Generator, k: int = 3) -> list[tuple]:
    """``k`` one-sample spikes at SPIKE_FACTOR x the rating on one day; returns windows."""
    step = ctx.spec.sampling_s // STEP_S
    p = ctx.truth.p_ac_w
    windows = []
    d = _free_day(ctx, rng)
    lo, hi = int(ctx.day_starts[d]), int(ctx.day_starts[d + 1])
    day = np.arange(lo, hi)
    bright = day[(p[day] > 50.0) & (day % step == 0)]
    # spikes at least 10 samples apart, so that each has ordinary neighbours
    picks = np.sort(rng.choice(bright[::10], size=k, replace=False))
    for i in picks.tolist():
        p[i : i + step] = SPIKE_FACTOR * ctx.spec.ac_power_w
        t0 = float(np.asarray(ctx.epoch)[i])
        windows.append((t0, t0 + ctx.spec.sampling_s))
    fid = ctx.log.add(
        Fault(
            "spike",
            ctx.spec.system_id,
            file,
            f"single readings at {SPIKE_FACTOR:g} x the {ctx.spec.ac_power_w:.0f} W rating "
            "(a meter glitch); start/end span the first, each window one sample",
            windows[0][0],
            windows[0][1],
        )
    )
    return [(fid, w) for w in windows]


def negative(ctx: _Ctx, file: str, rng: np.random.Generator) -> tuple:
    """Twenty minutes of -35 W at night (the plug counted a load)."""
    d = _free_day(ctx, rng, avoid_clear=False)
    t0 = _local_day_time(ctx, d, 1.0 + float(rng.integers(0, 60)) / 60.0)
    t1 = t0 + 1200.0
    mask = (np.asarray(ctx.epoch) >= t0) & (np.asarray(ctx.epoch) < t1)
    ctx.truth.p_ac_w[mask] = NEGATIVE_P_W
    fid = ctx.log.add(
        Fault(
            "negative_power",
            ctx.spec.system_id,
            file,
            f"{NEGATIVE_P_W:g} W for 20 min at night: the plug counted a load",
            t0,
            t1,
        )
    )
    return fid, t0, t1


def night(ctx: _Ctx, file: str, rng: np.random.Generator) -> tuple:
    """An hour of 60-120 W around 22:00 local (a meter with a wrong clock)."""
    d = _free_day(ctx, rng, avoid_clear=False)
    t0 = _local_day_time(ctx, d, 21.5 + float(rng.uniform(0.0, 0.5)))
    t0 = float(np.floor(t0 / 60.0) * 60.0)
    t1 = t0 + 3600.0
    mask = (np.asarray(ctx.epoch) >= t0) & (np.asarray(ctx.epoch) < t1)
    ctx.truth.p_ac_w[mask] = rng.uniform(*NIGHT_P_W, int(mask.sum()))
    fid = ctx.log.add(
        Fault(
            "night_production",
            ctx.spec.system_id,
            file,
            "an hour of 60-120 W at night: the readings of another time were logged here",
            t0,
            t1,
        )
    )
    return fid, t0, t1


def sensor_offline(ctx: _Ctx, file: str, rng: np.random.Generator, temp: np.ndarray) -> tuple:
    """Three hours of exactly 0.0 degC (``temp`` at the simulation step, changed in place)."""
    d = _free_day(ctx, rng, avoid_clear=False)
    t0 = float(np.floor(_local_day_time(ctx, d, float(rng.uniform(6.0, 15.0))) / 60.0) * 60.0)
    t1 = t0 + 3 * 3600.0
    temp[(np.asarray(ctx.epoch) >= t0) & (np.asarray(ctx.epoch) < t1)] = 0.0
    fid = ctx.log.add(
        Fault(
            "sensor_offline",
            ctx.spec.system_id,
            file,
            "temperature sensor offline: the plug reports exactly 0.0 degC for 3 h",
            t0,
            t1,
        )
    )
    return fid, t0, t1


def irregular(ctx: _Ctx, file: str, rng: np.random.Generator, t: np.ndarray) -> tuple:
    """Two hours of stamps 15-45 s off the 60 s schedule (``t`` changed in place)."""
    d = _free_day(ctx, rng)
    t0 = float(np.floor(_local_day_time(ctx, d, float(rng.uniform(8.0, 14.0))) / 60.0) * 60.0)
    t1 = t0 + 7200.0
    sel = (t >= t0) & (t < t1)
    t[sel] += rng.uniform(15.0, 45.0, int(sel.sum()))
    fid = ctx.log.add(
        Fault(
            "irregular_stamps",
            ctx.spec.system_id,
            file,
            "the logger lost its schedule: stamps 15-45 s off the 60 s grid for 2 h",
            t0,
            t1 + 45.0,
        )
    )
    return fid, t0, t1 + 45.0


def duplicate_stamps(
    ctx: _Ctx, file: str, rng: np.random.Generator, t: np.ndarray, k: int = 5
) -> tuple:
    """``k`` readings stamped 1 s after the one before (a resent poll); ``t`` changed in place."""
    d = _free_day(ctx, rng, avoid_clear=False)
    lo, hi = np.searchsorted(t, ctx.day_epoch(d))
    picks = np.sort(rng.choice(np.arange(lo + 1, hi - 2, 3), size=k, replace=False))
    t[picks] = t[picks - 1] + 1.0
    fid = ctx.log.add(
        Fault(
            "duplicate_stamps",
            ctx.spec.system_id,
            file,
            f"{k} readings stamped 1 s after the reading before them (the poll was resent)",
            float(t[picks[0]]),
            float(t[picks[-1]] + 1.0),
        )
    )
    return fid, t[picks].copy()


def dst_gap(ctx: _Ctx, file: str, t: np.ndarray, keep: np.ndarray) -> tuple | None:
    """The logger lost the hour after each DST change; lines = the readings around the gap."""
    out = []
    for t_dst in ctx.dst_utc:
        sel = (t >= t_dst) & (t < t_dst + 3600.0)
        if not sel.any():
            continue
        keep &= ~sel
        fid = ctx.log.add(
            Fault(
                "dst_gap",
                ctx.spec.system_id,
                file,
                "the logger restarted at the DST change and lost an hour; lines = the last "
                "reading before the gap and the first after it",
                t_dst,
                t_dst + 3600.0,
            )
        )
        out.append((fid, t_dst))
    return out


def tag_gap(lf: LineFile, fid: int, t_gap: float) -> None:
    """Tag the last good line before ``t_gap`` and the first at or after it."""
    ts = np.array([x.t if x.kind == "good" else np.nan for x in lf.lines])
    before = np.flatnonzero(ts < t_gap)
    after = np.flatnonzero(ts >= t_gap)
    if len(before) and len(after):
        lf.tag(int(before[-1]), fid)
        lf.tag(int(after[0]), fid)


def tag_stamps(lf: LineFile, fid: int, stamps: np.ndarray) -> None:
    wanted = set(np.round(stamps, 3).tolist())
    for i, x in enumerate(lf.lines):
        if x.kind == "good" and round(x.t, 3) in wanted:
            lf.tag(i, fid)


def metadata_faults(log, systems_toml: dict) -> None:
    """Copy one system's orientation to another, and understate one module rating."""
    target, source = ORIENTATION_COPIED
    entry, src = systems_toml["systems"][target], systems_toml["systems"][source]
    true = (entry["tilt_deg"], entry["azimuth_deg"])
    entry["tilt_deg"], entry["azimuth_deg"] = src["tilt_deg"], src["azimuth_deg"]
    log.add(
        Fault(
            "orientation_mismatch",
            target,
            "systems.toml",
            f"tilt_deg and azimuth_deg copied from [systems.{source}] ({src['tilt_deg']:g}, "
            f"{src['azimuth_deg']:g}); the physics used {true[0]:g}, {true[1]:g}",
            has_lines=False,
        )
    )
    sid, wp = RATING_WRONG
    true_wp = systems_toml["systems"][sid]["module_wp"]
    systems_toml["systems"][sid]["module_wp"] = float(wp)
    log.add(
        Fault(
            "rating_mismatch",
            sid,
            "systems.toml",
            f"module_wp = {wp:g} W in systems.toml; the modules are {true_wp:g} W",
            has_lines=False,
        )
    )
