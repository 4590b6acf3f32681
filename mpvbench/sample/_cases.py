"""Further cases of the sample: what ordinary recordings do that is no fault of the data.

Each draws from its own random stream (``SeedSequence([seed, 4, j])``) and runs after a
system's other faults are placed, so those stay where they were:

- ``clipping`` (:func:`tag_clipping`): every system whose inverter holds its rating (within
  :data:`CLIPPED_BAND_SHARE`, dips of up to :data:`CLIPPED_MAX_BREAK_S` aside) for
  :data:`CLIPPED_MIN_S` or longer gets one answer-key entry listing the lines logged while the
  truth was at the limit (not those another fault changed); ``windows`` gives the true UTC spans.
  It is information, not a fault: the readings are true.
- ``counter_reset`` (:func:`counter_reset`): the plug reboots around midday, loses
  :data:`REBOOT_S` of samples, and its energy counter restarts from zero (Shelly Gen1's
  ``meters[0].total`` counts since boot). ``lines``: the first reading after the reboot.
- ``energy_mismatch`` (:func:`power_reads_low`): for one local day the power channel reads
  :data:`LOW_FACTOR` of the truth while the energy counter keeps counting right.
- ``inverted_sign`` (:func:`inverted_sign`): the meter counts generation as negative and
  ``systems.toml`` does not say ``invert_power``; start/end span the whole log.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mpvbench.sample._lines import Fault, LineFile
from mpvbench.sample._physics import STEP_S

if TYPE_CHECKING:
    from mpvbench.sample._context import _Ctx

#: a run of the truth at the inverter limit at least this long is listed as clipping [s]
CLIPPED_MIN_S = 1200.0
#: "at the limit": within this share of the rating (a meter's accuracy; an inverter that
#: barely clips dips below its limit with every thinning of the sky) [-]
CLIPPED_BAND_SHARE = 0.01
#: dips below the band shorter than this do not end a run [s]
CLIPPED_MAX_BREAK_S = 60.0
#: faults that change what the meter reports: their lines are not listed as clipping
POWER_FAULTS = (
    "outage_zeros", "stuck_value", "clock_jump", "spike", "negative_power", "night_production",
    "energy_mismatch", "not_commissioned", "decommissioned",
)  # fmt: skip
#: samples lost while a plug reboots [s]
REBOOT_S = 120.0
#: the power channel reads this share of the truth on an energy_mismatch day [-]
LOW_FACTOR = 0.85


def clipped_windows(ctx: _Ctx) -> list[tuple[float, float]]:
    """True UTC spans [s] in which the inverter held its rating for CLIPPED_MIN_S or more."""
    p = ctx.truth.p_ac_w
    at = p >= (1.0 - CLIPPED_BAND_SHARE) * ctx.spec.ac_power_w
    d = np.diff(np.concatenate([[0], at.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    epoch = np.asarray(ctx.epoch, dtype=float)
    runs: list[list[float]] = []
    for a, b in zip(starts, ends):
        t0, t1 = float(epoch[a]), float(epoch[b - 1] + STEP_S)
        if runs and t0 - runs[-1][1] <= CLIPPED_MAX_BREAK_S:
            runs[-1][1] = t1
        else:
            runs.append([t0, t1])
    return [(t0, t1) for t0, t1 in runs if t1 - t0 >= CLIPPED_MIN_S]


def tag_clipping(ctx: _Ctx, files: list[LineFile], *, interval_s: float = 0.0) -> None:
    """List the lines logged at the limit (a line of an aggregated log: its whole interval)."""
    windows = clipped_windows(ctx)
    if not windows:
        return
    fid = ctx.log.add(
        Fault(
            "clipping",
            ctx.spec.system_id,
            files[0].rel_path,
            f"the {ctx.spec.ac_power_w:.0f} W inverter holds its rating while the modules could "
            f"give more (truth within {CLIPPED_BAND_SHARE:.0%} of it for {CLIPPED_MIN_S / 60:g} "
            "min or longer; windows in true UTC): information, the readings are true",
            windows[0][0],
            windows[-1][1],
        )
    )
    fault = ctx.log.faults[fid]
    fault.extra["windows"] = [[w0, w1] for w0, w1 in windows]
    power_faults = {i for i, f in enumerate(ctx.log.faults) if f.kind in POWER_FAULTS}
    w = np.asarray(windows)
    epoch0 = float(ctx.epoch[0])
    near = ctx.truth.p_ac_w >= (1.0 - CLIPPED_BAND_SHARE) * ctx.spec.ac_power_w
    files_with_lines = []
    for lf in files:
        hit = False
        for line in lf.lines:
            if line.kind != "good" or set(line.tags) & power_faults:
                continue
            k = int(np.searchsorted(w[:, 0], line.t, side="right")) - 1
            step = min(max(int((line.t - epoch0) // STEP_S), 0), len(near) - 1)
            if k >= 0 and line.t + interval_s <= w[k, 1] and (interval_s or near[step]):
                line.tags = (*line.tags, fid)
                hit = True
        if hit:
            files_with_lines.append(lf.rel_path)
    if files_with_lines:
        fault.file = files_with_lines[0]


def _free_day(ctx: _Ctx, *, clear: bool | None = None) -> int:
    rng = ctx.crng
    days = [
        d for d in ctx.fault_days
        if clear is None or (ctx.weather.regimes[d] == "clear") == clear
    ]  # fmt: skip
    days = days or list(ctx.fault_days)
    if not days:
        return int(rng.integers(1, len(ctx.day_starts) - 2))
    d = int(days[int(rng.integers(len(days)))])
    ctx.fault_days.remove(d)
    return d


def counter_reset(
    ctx: _Ctx, file: str, t: np.ndarray, keep: np.ndarray, total_wh: np.ndarray
) -> tuple[int, float]:
    """The plug reboots: REBOOT_S of samples lost (``keep``), the counter ``total_wh`` (one
    value per sample, changed in place) restarts from zero. Returns (fault id, first stamp
    after the reboot)."""
    d = _free_day(ctx, clear=False)
    day0, _ = ctx.day_epoch(d)
    t0 = day0 + 60.0 * np.floor(60.0 * float(ctx.crng.uniform(10.5, 13.0)))
    t1 = t0 + REBOOT_S
    keep &= ~((t >= t0) & (t < t1))
    after = t >= t1
    first = int(np.argmax(after))
    # the counter restarts at boot: what it counts from t0 on, starting at 0
    at_boot = float(np.interp(t0, t, total_wh))
    total_wh[after] -= at_boot
    fid = ctx.log.add(
        Fault(
            "counter_reset",
            ctx.spec.system_id,
            file,
            f"the plug rebooted at start (samples lost until end): its energy counter restarts "
            f"from 0 (it stood at {at_boot:.0f} Wh); lines = the first reading after the reboot",
            t0,
            t1,
        )
    )
    return fid, float(t[first])


def power_reads_low(ctx: _Ctx, file: str, p: np.ndarray) -> tuple[int, float, float]:
    """One local day on which the reported power (``p`` at the simulation step, changed in
    place) is LOW_FACTOR of the truth; the counter stays right."""
    d = _free_day(ctx, clear=None)
    t0, t1 = ctx.day_epoch(d)
    sel = (np.asarray(ctx.epoch) >= t0) & (np.asarray(ctx.epoch) < t1)
    p[sel] = np.round(p[sel] * LOW_FACTOR, 2) + 0.0
    fid = ctx.log.add(
        Fault(
            "energy_mismatch",
            ctx.spec.system_id,
            file,
            f"for a local day the power channel reads {LOW_FACTOR:.0%} of the truth (a lost "
            "calibration) while the energy counter counts right",
            t0,
            t1,
        )
    )
    return fid, t0, t1


def inverted_sign(ctx: _Ctx, file: str) -> int:
    """The whole log of a meter that counts generation as negative, unknown to systems.toml."""
    epoch = np.asarray(ctx.epoch, dtype=float)
    return ctx.log.add(
        Fault(
            "inverted_sign",
            ctx.spec.system_id,
            file,
            "the plug measures consumption: the inverter's feed-in is negative 'apower' and "
            "counts on 'ret_aenergy'; systems.toml lacks invert_power = true",
            float(epoch[0]),
            float(epoch[-1] + STEP_S),
            has_lines=False,
        )
    )
