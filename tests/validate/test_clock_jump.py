"""``clock_jump`` fires on stamps that jump while the data continue, never on a logger gap that
simply resumes (on the hour or not).

A 60-s logger over three clear days, power of a south-facing array from pvlib's clear sky (so
the true shape is known), with the plug's energy counter where a case needs it (the exact
integral of the power, as a metering chip keeps it). Each case builds what the raw file holds,
in file order: a gap drops the samples of an hour; a skipped hour adds 3600 s to the stamps of
the samples that follow (their values are the samples that really followed); a repeated hour
subtracts it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
import pytest

from mpvbench.validate import checks as C

SYSTEM = C.SystemInfo(
    "x", latitude_deg=49.0, longitude_deg=8.4, timezone="Europe/Berlin",
    tilt_deg=30.0, azimuth_deg=180.0, ac_power_w=800.0, dc_power_w=820.0,
)  # fmt: skip
DAY = pd.Timestamp("2024-04-10", tz="UTC")


def _truth() -> tuple[pd.DatetimeIndex, np.ndarray, np.ndarray]:
    ts = pd.date_range(DAY - pd.Timedelta("1D"), periods=3 * 1440, freq="60s", tz="UTC")
    loc = pvlib.location.Location(49.0, 8.4)
    cs = loc.get_clearsky(ts, model="ineichen")
    p = np.clip(0.7 * cs["ghi"].to_numpy(), 0.0, 800.0)
    e = np.concatenate([[1000.0], 1000.0 + np.cumsum(p[1:] * 60.0 / 3600.0)])
    return ts, p, e


def _frame(t: np.ndarray, p: np.ndarray, e: np.ndarray | None) -> pd.DataFrame:
    ts = pd.to_datetime(t, unit="ns", utc=True)
    frame = pd.DataFrame(
        {
            "ts": ts,
            "p_w": p,
            "e_wh": np.nan if e is None else e,
            "interval_s": np.nan,
            "source_file": pd.Categorical(["log.jsonl"] * len(t)),
            "source_row": np.arange(1, len(t) + 1),
        }
    )
    # the checks read the readings sorted by time; the file order stays in source_row
    return frame.sort_values("ts", kind="stable").reset_index(drop=True)


def _jump(frame: pd.DataFrame) -> np.ndarray:
    sun = C.sun_data(C._midpoints(frame), SYSTEM)
    return C.clock_jump(frame, sun, C.Thresholds()).to_numpy()


def _at(ts: pd.DatetimeIndex, hours: float) -> int:
    return int(np.searchsorted(ts, DAY + pd.Timedelta(hours=hours)))


@pytest.mark.parametrize("counter", [False, True], ids=["no counter", "counter"])
@pytest.mark.parametrize(
    "gap_h", [(9.0, 10.0), (9.0, 11.0), (9.0, 10.383)], ids=["1 h", "2 h", "not on the hour"]
)
def test_a_logger_gap_that_resumes_is_no_clock_jump(gap_h, counter):
    ts, p, e = _truth()
    a, b = _at(ts, gap_h[0]), _at(ts, gap_h[1])
    keep = np.ones(len(ts), bool)
    keep[a:b] = False
    t = ts.asi8[keep]
    if gap_h[1] - gap_h[0] in (1.0, 2.0):  # resumes exactly on the hour: a step + whole hours
        assert (t[a] - t[a - 1]) / 1e9 == 60.0 + 3600.0 * (gap_h[1] - gap_h[0])
    frame = _frame(t, p[keep], e[keep] if counter else None)
    assert not _jump(frame).any()


def test_a_skipped_hour_is_found_by_the_counter_even_where_the_power_is_flat():
    """The clock jumps +1 h at 10:00 and runs on for four hours; the inverter clips at 400 W
    throughout (no shape to correlate); the counter advanced one minute's energy across the
    jump, not an hour's."""
    ts, p, e = _truth()
    p = np.minimum(p, 400.0)
    e = np.concatenate([[1000.0], 1000.0 + np.cumsum(p[1:] * 60.0 / 3600.0)])
    a, b = _at(ts, 10.0), _at(ts, 14.0)
    t = ts.asi8.copy()
    t[a:b] += 3600 * 10**9
    keep = np.ones(len(ts), bool)
    keep[b : b + 90] = False  # offline until the clock is synchronised again
    frame = _frame(t[keep], p[keep], e[keep])
    flagged = frame.loc[_jump(frame), "source_row"].to_numpy() - 1
    jumped = np.arange(a, b)
    assert set(jumped) <= set(flagged)
    assert len(set(flagged) - set(jumped)) <= 2
    # without the counter the flat segment carries no evidence: not flagged
    assert not _jump(_frame(t[keep], p[keep], None)).any()


def test_a_shifted_day_profile_is_found_without_a_counter():
    """Stamps +1 h from 07:00 to 15:00 on a clear day: the power fits the clear-sky shape shifted
    back by an hour far better than as stamped."""
    ts, p, _ = _truth()
    a, b = _at(ts, 5.0), _at(ts, 13.0)
    t = ts.asi8.copy()
    t[a:b] += 3600 * 10**9
    keep = np.ones(len(ts), bool)
    keep[b : b + 90] = False  # offline 90 min, then synchronised: a 30-min stamp gap
    frame = _frame(t[keep], p[keep], None)
    flagged = frame.loc[_jump(frame), "source_row"].to_numpy() - 1
    assert len(set(range(a, b)) & set(flagged)) >= 0.9 * (b - a)
    assert len(set(flagged) - set(range(a, b))) <= 2


def test_a_repeated_hour_is_found():
    """The clock steps back an hour at 11:00: the hour after it is stamped like the hour before
    (the logger polls at sub-second offsets, so no stamp repeats exactly)."""
    ts, p, e = _truth()
    a = _at(ts, 11.0)
    t = ts.asi8 + np.random.default_rng(3).integers(0, 900, len(ts)) * 10**6
    t[a:] -= 3600 * 10**9
    frame = _frame(t, p, e)
    flagged = frame.loc[_jump(frame), "source_row"].to_numpy() - 1
    assert set(range(a, a + 59)) <= set(flagged) <= set(range(a, a + 61))
