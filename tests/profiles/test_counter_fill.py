"""Gap filling constrained by the meter's counter, and systems the profiles cannot measure.

One system, logged every minute for five days, whose power is a known multiple of pvlib's
clear-sky GHI, with a counter that is the exact integral of that power (trapezoidal rule
between minutes, like the resampling's own energy). A two-hour logger gap around noon of day 3
is *brighter* than the days around it (the index there is 0.9 against 0.5 elsewhere), so the
fill from the system's own index misses its energy; the counter across the gap says exactly
how much was produced. Tolerance: 1e-9 relative (float rounding only), since the constrained
fill puts the counter's increase into the gap by construction.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
import pytest

from mpvbench.profiles import profiles_from_frames, resample_system
from mpvbench.profiles._build import COUNTER_FILL_REASON
from mpvbench.profiles._summary import summarise, system_lines

START = pd.Timestamp("2024-05-06", tz="UTC")
SYSTEMS = pd.DataFrame(
    [
        {
            "system_id": "s", "site": "x", "latitude_deg": 49.0, "longitude_deg": 8.4,
            "tilt_deg": 30.0, "azimuth_deg": 180.0, "module_count": 2, "module_wp": 410.0,
            "ac_power_w": 800.0, "timezone": "Europe/Berlin",
        }
    ]
)  # fmt: skip
GAP = (START + pd.Timedelta("2D10h07min"), START + pd.Timedelta("2D12h09min"))


def _readings(*, reset_in_gap: bool = False) -> pd.DataFrame:
    ts = pd.date_range(START, periods=5 * 1440, freq="60s", tz="UTC")
    ghi = pvlib.location.Location(49.0, 8.4).get_clearsky(ts, model="ineichen")["ghi"]
    inside = (ts >= GAP[0]) & (ts < GAP[1])
    p = np.where(inside, 0.9, 0.5) * ghi.to_numpy()
    e = 2000.0 + np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * 60 / 3600)])
    if reset_in_gap:
        e = np.where(ts >= GAP[1], e - e[np.searchsorted(ts, GAP[0])], e)
    frame = pd.DataFrame({"system_id": "s", "ts": ts, "p_w": p, "e_wh": e, "interval_s": np.nan})
    # the logger is down: the readings strictly inside the gap are absent
    keep = ~((ts > GAP[0]) & (ts < GAP[1]))
    return frame[keep].reset_index(drop=True), float(e[ts == GAP[1]][0] - e[ts == GAP[0]][0])


def _gap_energy(prof: pd.DataFrame, readings: pd.DataFrame) -> float:
    """The profile's energy over [GAP[0], GAP[1]): its intervals, less their measured parts."""
    iv = resample_system(readings, system_id="s", resolution_s=900.0)
    starts = pd.DatetimeIndex(iv.starts_ns, tz="UTC")
    over = (starts + pd.Timedelta("15min") > GAP[0]) & (starts < GAP[1])
    return float(prof.loc[over, "e_wh"].sum() - iv.e_wh[over].sum()), over


def test_the_gap_holds_exactly_the_counters_increase():
    readings, truth_wh = _readings()
    prof = profiles_from_frames(readings, SYSTEMS)
    gap_wh, over = _gap_energy(prof, readings)
    assert truth_wh > 900.0  # two bright hours around noon: the test is not blind
    assert gap_wh == pytest.approx(truth_wh, rel=1e-9)
    assert set(prof.loc[over, "fill_reason"]) == {COUNTER_FILL_REASON}
    assert set(prof.loc[over, "source"]) <= {"interpolated", "modelled"}
    # the shape inside the gap follows the clear sky: the noon intervals hold the most
    inner = prof.loc[over, "p_w"].to_numpy()[1:-1]
    assert np.argmax(inner) in (len(inner) // 2 - 1, len(inner) // 2, len(inner) // 2 + 1)
    # without the counter the same gap is filled from the system's own (duller) index
    no_counter = readings.assign(e_wh=np.nan)
    prof2 = profiles_from_frames(no_counter, SYSTEMS)
    gap2, _ = _gap_energy(prof2, no_counter)
    assert gap2 < 0.75 * truth_wh
    assert set(prof2.loc[over, "fill_reason"]) == {"gap"}


def test_a_counter_reset_inside_the_gap_leaves_the_fill_unconstrained():
    readings, _ = _readings(reset_in_gap=True)
    prof = profiles_from_frames(readings, SYSTEMS)
    _, over = _gap_energy(prof, readings)
    assert set(prof.loc[over, "fill_reason"]) == {"gap"}
    assert (prof["e_wh"].dropna() >= 0).all()  # never negative energy


def test_a_flagged_reading_at_the_gap_does_not_bound_it():
    readings, _ = _readings()
    before = readings.loc[readings["ts"] <= GAP[0], "ts"].iloc[-1]
    flags = pd.DataFrame(
        {"system_id": ["s"], "start": [before - pd.Timedelta("40min")], "end": [before],
         "check": ["stuck"]}
    )  # fmt: skip
    prof = profiles_from_frames(readings, SYSTEMS, flags=flags)
    assert COUNTER_FILL_REASON not in set(prof["fill_reason"].dropna())


def test_an_inverted_meter_is_missing_and_the_summary_says_why():
    readings, _ = _readings()
    readings = readings.assign(p_w=-readings["p_w"], e_wh=np.nan)
    flags = pd.DataFrame(
        {"system_id": ["s"], "start": [readings.ts.iloc[0]], "end": [readings.ts.iloc[-1]],
         "check": ["inverted_sign"]}
    )  # fmt: skip
    prof = profiles_from_frames(readings, SYSTEMS, flags=flags)
    assert (prof["source"] == "missing").all()
    assert set(prof["fill_reason"]) == {"inverted_sign"}
    iv = resample_system(readings, system_id="s", resolution_s=900.0, flags=flags)
    lines = system_lines(summarise(prof, [iv], 900.0))
    warning = next(x for x in lines if "WARNING s:" in x)
    assert "no measured energy" in warning and "inverted_sign" in warning
    assert "invert_power = true" in warning
