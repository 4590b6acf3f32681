"""Validation of the real MPVBench 2024-08 release (read in place from ../shared).

Pinned here are the findings that the data leave no doubt about; each was checked by hand in
the release's CSV files (the zeros of ``p_watt.csv``, the 0.0 of ``t_celsius.csv``, the
identical Markdown sheets).
"""

from __future__ import annotations

import pandas as pd
import pytest

import mpvbench
from mpvbench.ingest import ingest
from mpvbench.validate import validate_store

pytestmark = pytest.mark.shared


@pytest.fixture(scope="module")
def release(mpvbench_release, tmp_path_factory):
    store = mpvbench.open_store(tmp_path_factory.mktemp("release") / "store")
    ingest(mpvbench_release, store=store, progress=False)
    report = validate_store(store)
    return store, report, store.table("flags")


def _periods(flags, sid, check):
    f = flags[(flags.system_id == sid) & (flags["check"] == check)].sort_values("start")
    return list(zip(f.start.dt.strftime("%Y-%m-%d"), f["end"].dt.strftime("%Y-%m-%d")))


def _days(flags, sid, check) -> set[str]:
    f = flags[(flags.system_id == sid) & (flags["check"] == check)]
    return set(f.start.dt.strftime("%Y-%m-%d"))


def test_schemas_ok_and_flags_written(release):
    _, report, flags = release
    assert report.ok and report.written
    assert len(flags) > 0


def test_commissioning_dates(release):
    """The plugs logged 0 W (and 0.0 degC) before each system was installed."""
    _, _, flags = release
    first = {
        sid: flags[(flags.system_id == sid) & (flags["check"] == "not_commissioned")]["end"]
        for sid in ("1a", "1b", "1c", "2a", "2b")
    }
    assert first["1a"].empty  # produced from the first day of the release
    assert first["1b"].iloc[0].strftime("%Y-%m-%d") == "2023-10-11"
    assert first["1c"].iloc[0].strftime("%Y-%m-%d") == "2023-12-01"
    assert first["2a"].iloc[0].strftime("%Y-%m-%d") == "2023-09-01"
    assert first["2b"].iloc[0].strftime("%Y-%m-%d") == "2023-10-14"
    assert not flags["check"].eq("decommissioned").any()


def test_long_outages_with_the_sensor_offline(release):
    """1b is off from 2024-01-24 to 2024-03-08 and from 2024-04-29 to 2024-05-10; 2a from
    2023-10-20 to 2023-11-24. The plug's temperature reads 0.0 degC through each."""
    _, _, flags = release
    out_1b = _days(flags, "1b", "outage")
    for day in pd.date_range("2024-01-24", "2024-03-08").strftime("%Y-%m-%d"):
        assert day in out_1b, day
    for day in pd.date_range("2024-04-29", "2024-05-10").strftime("%Y-%m-%d"):
        assert day in out_1b, day
    out_2a = _days(flags, "2a", "outage")
    for day in pd.date_range("2023-10-20", "2023-11-24").strftime("%Y-%m-%d"):
        assert day in out_2a, day
    assert ("2024-01-31", "2024-03-08") in _periods(flags, "1b", "sensor_offline")
    assert ("2024-04-30", "2024-05-10") in _periods(flags, "1b", "sensor_offline")
    assert ("2023-10-20", "2023-11-24") in _periods(flags, "2a", "sensor_offline")


def test_days_without_data_for_every_system(release):
    """2024-05-10 and 2024-07-07 are zero for all five systems (a gap logged as zeros)."""
    _, _, flags = release
    for sid in ("1a", "1b", "1c", "2a", "2b"):
        assert {"2024-05-10", "2024-07-07"} <= _days(flags, sid, "outage"), sid


def test_metadata_findings(release):
    """Every system sheet says tilt 35 deg, azimuth 122 deg (SE); 2a's production peaks in the
    afternoon (it faces west), and 1b's peak exceeds the 600 W inverter the sheet names."""
    _, report, flags = release
    assert "2a" in set(flags.loc[flags["check"] == "orientation_mismatch", "system_id"])
    est = report.systems["2a"]["notes"]["orientation"]
    assert 240 <= est["azimuth_deg"] <= 315
    assert set(flags.loc[flags["check"] == "rating_mismatch", "system_id"]) == {"1b"}
    assert report.systems["1b"]["notes"]["observed_peak_w"] > 630


def test_no_clipped_reading_is_stuck(release):
    """Clipping is information, never a fault: no reading of the release lies in both a
    ``clipping`` and a ``stuck`` period, and clipping discards nothing in the profiles."""
    store, report, flags = release
    readings = store.readings(columns=["system_id", "ts"])
    for sid, group in readings.groupby("system_id"):
        ts = group["ts"]
        masks = {}
        for check in ("clipping", "stuck"):
            f = flags[(flags.system_id == sid) & (flags["check"] == check)]
            m = pd.Series(False, index=ts.index)
            for row in f.itertuples():
                m |= (ts >= row.start) & (ts <= row.end)
            masks[check] = m
        assert not (masks["clipping"] & masks["stuck"]).any(), sid
    assert set(flags.loc[flags["check"] == "clipping", "severity"]) <= {"info"}
    from mpvbench.profiles import INVALIDATING_CHECKS

    assert "clipping" not in INVALIDATING_CHECKS
