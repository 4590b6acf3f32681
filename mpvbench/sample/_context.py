"""What a system writer of the sample works with: the system's context and the helpers that
drop samples, inject outages, corrupt and duplicate lines and list them in the answer key."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from mpvbench.sample import _formats as F
from mpvbench.sample._fleet import Site, SystemSpec
from mpvbench.sample._lines import Fault, FaultLog, Line, LineFile
from mpvbench.sample._physics import INVERTER_START_W, STEP_S, SiteWeather, SystemTruth


def _epoch_s(times: pd.DatetimeIndex) -> np.ndarray:
    return (times - pd.Timestamp("1970-01-01", tz="UTC")) // pd.Timedelta("1s")


def _iso(t: float) -> str:
    return pd.Timestamp(t, unit="s", tz="UTC").strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass
class _Ctx:
    """Everything a system writer needs."""

    spec: SystemSpec
    site: Site
    weather: SiteWeather
    truth: SystemTruth
    epoch: np.ndarray  # UTC epoch [s] of the simulation steps
    rng: np.random.Generator
    log: FaultLog
    fault_days: list[int]  # local day numbers free for multi-hour faults, in random order
    day_starts: np.ndarray  # index of the first step of each local day (+ end)
    dst_utc: list[float]  # UTC epochs of DST changes in the period
    device_ids: list[str] = field(default_factory=list)
    qrng: np.random.Generator | None = None  # stream of the data-quality faults (_quality)
    crng: np.random.Generator | None = None  # stream of the further cases (_cases)

    def take_day(self, *, prefer: tuple[str, ...] = ()) -> int:
        for d in self.fault_days:
            if not prefer or self.weather.regimes[d] in prefer:
                self.fault_days.remove(d)
                return d
        if self.fault_days:
            return self.fault_days.pop(0)
        # a short sample whose free days are used up: share a day with another fault (drawn
        # from the system's own stream, so the same seed still gives the same bytes)
        return int(self.rng.integers(1, len(self.day_starts) - 2))

    def day_epoch(self, d: int) -> tuple[float, float]:
        lo, hi = int(self.day_starts[d]), int(self.day_starts[d + 1])
        return float(self.epoch[lo]), float(self.epoch[hi - 1] + STEP_S)

    def window(self, d: int, hour_lo: float, hour_hi: float, dur_s: float) -> tuple[float, float]:
        """A window of ``dur_s`` starting at a whole minute between the local hours given."""
        day0, _ = self.day_epoch(d)
        start_h = self.rng.uniform(hour_lo, hour_hi)
        t0 = day0 + 60.0 * np.floor(start_h * 60.0)
        return t0, t0 + dur_s

    def e_cum_wh(self) -> np.ndarray:
        """Cumulative generated energy before each step [Wh] (length n + 1)."""
        inc = np.clip(self.truth.p_ac_w, 0.0, None) * STEP_S / 3600.0
        return np.concatenate([[0.0], np.cumsum(inc)])

    def measured(self, decimals: int) -> np.ndarray:
        """Power as the meter reports it: 0.3 % + 0.2 W noise while the inverter runs [W]."""
        p = self.truth.p_ac_w
        on = p > INVERTER_START_W / 2
        noisy = p * (1.0 + 0.003 * self.rng.standard_normal(len(p)))
        noisy = noisy + 0.2 * self.rng.standard_normal(len(p))
        return np.round(np.where(on, np.clip(noisy, 0.0, None), p), decimals) + 0.0

    def sample_index(self, offset_steps: int = 0) -> np.ndarray:
        step = self.spec.sampling_s // STEP_S
        return np.arange(offset_steps % step, len(self.epoch), step)


def _drop(ctx: _Ctx, file: str, t: np.ndarray, keep: np.ndarray, t0: float, t1: float, why: str):
    fid = ctx.log.add(
        Fault("dropped_samples", ctx.spec.system_id, file, why, t0, t1, has_lines=False)
    )
    keep &= ~((t >= t0) & (t < t1))
    return fid


def _standard_drops(ctx: _Ctx, file: str, t: np.ndarray, keep: np.ndarray) -> None:
    """One short gap (minutes) and one long gap (hours) in daylight."""
    d = ctx.take_day()
    t0, t1 = ctx.window(d, 8.0, 15.0, 60.0 * int(ctx.rng.integers(4, 25)))
    _drop(ctx, file, t, keep, t0, t1, "no samples logged (Wi-Fi dropout of minutes)")
    d = ctx.take_day()
    t0, t1 = ctx.window(d, 9.0, 12.0, 3600.0 * float(ctx.rng.uniform(1.5, 4.0)))
    _drop(ctx, file, t, keep, t0, t1, "no samples logged (logger down for hours)")


def _outage(ctx: _Ctx, file: str, t0: float, t1: float) -> int:
    """The inverter is off for [t0, t1): the meter keeps logging exact zeros."""
    mask = (ctx.epoch >= t0) & (ctx.epoch < t1)
    ctx.truth.p_ac_w[mask] = 0.0
    return ctx.log.add(
        Fault(
            "outage_zeros",
            ctx.spec.system_id,
            file,
            "inverter off for a whole local day; the meter logs 0 W and counters stand still",
            t0,
            t1,
        )
    )


def _dst_faults(ctx: _Ctx, lf: LineFile, what: str) -> None:
    """List each DST change inside the period for a file with local wall-clock stamps."""
    for t_dst in ctx.dst_utc:
        fid = ctx.log.add(
            Fault(
                "dst_change",
                ctx.spec.system_id,
                lf.rel_path,
                f"{what} is local wall-clock time ({ctx.site.timezone}); it skips or repeats an "
                "hour here; lines = the last reading before and the first after the change",
                t_dst,
                t_dst,
            )
        )
        ts = np.array([x.t if x.kind == "good" else np.nan for x in lf.lines])
        before = np.where(ts < t_dst)[0]
        after = np.where(ts >= t_dst)[0]
        if len(before) and len(after):
            lf.tag(int(before[-1]), fid)
            lf.tag(int(after[0]), fid)


def _corrupt(ctx: _Ctx, lf: LineFile, renderer: F.Renderer, variants: list[tuple[str, dict]]):
    """Replace good lines by corrupt variants: (detail, field overrides or special key)."""
    picks = lf.candidates(ctx.rng, len(variants))
    for i, (detail, override) in zip(picks, variants):
        rec = lf.lines[i].rec
        if "__truncate__" in override:
            full = lf.lines[i].text
            text = full[: int(len(full) * override["__truncate__"])]
        elif "__garbage__" in override:
            text = F.GARBAGE[int(ctx.rng.integers(len(F.GARBAGE)))]
        else:
            text = renderer.line(rec, **override)
        fid = ctx.log.add(Fault("corrupt_line", ctx.spec.system_id, lf.rel_path, detail))
        lf.replace(i, text, fid)


def _duplicates(ctx: _Ctx, lf: LineFile, k: int) -> None:
    picks = lf.candidates(ctx.rng, k)
    fid = ctx.log.add(
        Fault(
            "duplicate_line",
            ctx.spec.system_id,
            lf.rel_path,
            "exact copy of the line before it (logger resent a message)",
        )
    )
    lf.duplicate(picks, fid)


def _lines(renderer: F.Renderer, t: np.ndarray) -> list[Line]:
    return [Line(text, tt, rec=i) for i, (text, tt) in enumerate(zip(renderer.all(), t.tolist()))]


def _minute_energy(ctx: _Ctx, idx: np.ndarray, e_cum: np.ndarray, scale: float):
    """Energy of the three complete minutes before each sample, newest first [Wh * scale]."""
    per_min = 60 // STEP_S
    m = (idx // per_min) * per_min
    out = []
    for k in range(3):
        hi = np.clip(m - per_min * k, 0, None)
        lo = np.clip(m - per_min * (k + 1), 0, None)
        out.append((e_cum[hi] - e_cum[lo]) * scale)
    return m, out
