"""The checks return boolean masks aligned to the readings and never change them."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mpvbench.errors import ConfigError
from mpvbench.validate import checks as C


def _day(n_days: int = 3, step_s: int = 60) -> pd.DataFrame:
    ts = pd.date_range("2024-06-01", periods=n_days * 86400 // step_s, freq=f"{step_s}s", tz="UTC")
    hour = ts.hour + ts.minute / 60
    p = np.clip(500 * np.sin(np.pi * (hour - 4) / 16), 0, None)
    frame = pd.DataFrame(
        {
            "ts": ts,
            "p_w": p,
            "temp_c": 20 + p / 50,
            "interval_s": np.nan,
            "source_file": pd.Categorical(["a.csv"] * len(ts)),
            "source_row": np.arange(2, len(ts) + 2),
        }
    )
    frame.index = frame.index + 1000  # not a default index: masks must follow it
    return frame


SYSTEM = C.SystemInfo(
    "x", site="s", latitude_deg=49.0, longitude_deg=8.4, timezone="Europe/Berlin",
    tilt_deg=30, azimuth_deg=180, ac_power_w=600, dc_power_w=800,
)  # fmt: skip


def test_masks_aligned_and_input_unchanged():
    r = _day()
    r.loc[1500:1519, "p_w"] = 123.45  # 20 minutes frozen: not stuck (30 min needed)
    r.loc[1600:1700, "p_w"] = 321.0  # 101 minutes frozen: stuck
    r.loc[1800, "p_w"] = 1500.0  # a spike
    r.loc[2000:2010, "temp_c"] = 0.0
    before = r.copy()
    th = C.Thresholds()
    sun = C.sun_data(C._midpoints(r), SYSTEM)
    masks = {
        "stuck": C.stuck(r, th),
        "spike": C.spike(r, SYSTEM, th),
        "negative_power": C.negative_power(r, th),
        "night_production": C.night_production(r, sun, th),
        "sensor_offline": C.sensor_offline(r, th),
        "outage": C.outage(r, sun, th),
        "dst_gap": C.dst_gap(r, SYSTEM, th),
        "clock_jump": C.clock_jump(r, sun, th),
        **dict(zip(("irregular_stamps", "duplicate_stamps"), C.stamp_checks(r, th)[:2])),
        **dict(zip(("not_commissioned", "decommissioned"), C.commissioning(r, th))),
    }
    pd.testing.assert_frame_equal(r, before)
    for name, mask in masks.items():
        assert mask.dtype == bool and mask.index.equals(r.index), name
    assert set(r.index[masks["stuck"]]) == set(range(1600, 1701))
    assert list(r.index[masks["spike"]]) == [1800]
    assert set(r.index[masks["sensor_offline"]]) == set(range(2000, 2011))
    for name in ("negative_power", "night_production", "outage", "dst_gap", "clock_jump"):
        assert not masks[name].any(), name


def test_thresholds_from_config():
    th = C.Thresholds.from_mapping({"stuck_min_duration_s": 600, "sensor_zero_min_run": 5})
    assert th.stuck_min_duration_s == 600.0 and th.sensor_zero_min_run == 5
    with pytest.raises(ConfigError, match="unknown validate threshold 'stuck'"):
        C.Thresholds.from_mapping({"stuck": 1})
    with pytest.raises(ConfigError, match="must be a number"):
        C.Thresholds.from_mapping({"stuck_min_duration_s": "1h"})
    # a lower threshold flags the shorter frozen run too
    r = _day()
    r.loc[1500:1519, "p_w"] = 123.45
    assert not C.stuck(r, C.Thresholds()).any()
    assert C.stuck(r, th).sum() == 20
