"""SimBench grids: loading, codes, profile time stamps and absolute profiles."""

from __future__ import annotations

import numpy as np
import pandapower as pp
import pandas as pd
import pytest

from mpvbench.errors import ConfigError
from mpvbench.simulate.grids import (
    N_PROFILE_STEPS,
    SIMBENCH_LV_CODES,
    grid_profiles,
    load_grid,
    parse_start,
    profile_timestamps,
    step_index,
    study_steps,
)

RURAL1 = "1-LV-rural1--2-sw"


def test_codes_cover_every_lv_grid_and_configuration():
    assert len(SIMBENCH_LV_CODES) == 18
    assert "1-LV-urban6--0-sw" in SIMBENCH_LV_CODES
    assert "1-LV-semiurb5--2-sw" in SIMBENCH_LV_CODES


@pytest.mark.slow
@pytest.mark.parametrize(
    "code", [c for c in SIMBENCH_LV_CODES if c.endswith("--2-sw")] + ["1-LV-rural1--1-sw"]
)
def test_every_grid_loads_with_profiles(code):
    net = load_grid(code)
    assert len(net.bus) > 10 and len(net.trafo) == 1
    assert len(net.profiles["load"]) == N_PROFILE_STEPS
    prof = grid_profiles(net, start_step=0, n_steps=4)
    assert prof["load_p_mw"].shape == (4, len(net.load))
    assert np.isfinite(prof["load_p_mw"]).all()


def test_load_grid_returns_independent_copies():
    a = load_grid(RURAL1)
    a.load.loc[:, "p_mw"] = 99.0
    b = load_grid(RURAL1)
    assert not (b.load.p_mw == 99.0).any()


def test_unknown_code_lists_valid_codes():
    with pytest.raises(ConfigError, match="1-LV-rural1--0-sw"):
        load_grid("1-LV-rural9--0-sw")


def test_missing_json_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_grid(tmp_path / "nope.json")


def test_json_file_round_trip(tmp_path):
    net = pp.create_empty_network()
    b0 = pp.create_bus(net, 0.4)
    b1 = pp.create_bus(net, 0.4)
    pp.create_ext_grid(net, b0)
    pp.create_line(net, b0, b1, 0.1, "NAYY 4x50 SE")
    pp.create_load(net, b1, p_mw=0.01)
    path = tmp_path / "tiny.json"
    pp.to_json(net, str(path))
    back = load_grid(str(path))
    assert len(back.bus) == 2 and back.load.p_mw.iloc[0] == pytest.approx(0.01)
    # no SimBench profiles: a clear error
    with pytest.raises(ConfigError, match="profiles"):
        grid_profiles(back, start_step=0, n_steps=1)


def test_profile_timestamps_follow_berlin_dst():
    net = load_grid(RURAL1)
    labels = net.profiles["load"]["time"]
    ts = profile_timestamps(labels)
    assert len(ts) == N_PROFILE_STEPS
    assert (np.diff(ts.asi8) == 15 * 60 * 10**9).all()  # gap-free UTC grid
    assert ts[0] == pd.Timestamp("2015-12-31 23:00", tz="UTC")  # 00:00 CET
    assert ts.equals(profile_timestamps())
    lab = labels.tolist()
    # spring forward: the label after 01:45 CET is 03:00 CEST = 01:00 UTC
    i = lab.index("27.03.2016 03:00")
    assert ts[i] == pd.Timestamp("2016-03-27 01:00", tz="UTC")
    # fall back: 02:00 appears twice, first CEST (00:00 UTC) then CET (01:00 UTC)
    j = [k for k, x in enumerate(lab) if x == "30.10.2016 02:00"]
    assert len(j) == 2
    assert ts[j[0]] == pd.Timestamp("2016-10-30 00:00", tz="UTC")
    assert ts[j[1]] == pd.Timestamp("2016-10-30 01:00", tz="UTC")


def test_step_index():
    # 2016-06-01 00:00 UTC: 152 days after 2016-01-01 plus the 4 steps of 2015-12-31 23:xx
    assert step_index("2016-06-01T00:00Z", n_steps=96) == 152 * 96 + 4
    assert (
        step_index(pd.Timestamp("2016-06-01 02:00", tz="Europe/Berlin"), n_steps=1) == 152 * 96 + 4
    )
    # a naive start is Europe/Berlin wall-clock time: local midnight is 22:00 UTC the day before
    assert step_index("2016-06-01", n_steps=96) == 152 * 96 - 4
    with pytest.raises(ConfigError, match="grid"):
        step_index("2016-06-01 00:05", n_steps=1)
    with pytest.raises(ConfigError, match="profile year"):
        step_index("2016-12-31 22:00Z", n_steps=96)


def test_naive_start_that_the_clock_skips_or_repeats_is_refused():
    with pytest.raises(ConfigError, match="does not exist in Europe/Berlin"):
        parse_start("2024-03-31 02:30")
    with pytest.raises(ConfigError, match=r"occurs twice.*\+02:00.*\+01:00"):
        parse_start("2024-10-27 02:30")
    assert parse_start("2024-10-27T02:30+01:00") == pd.Timestamp("2024-10-27 01:30", tz="UTC")


def test_study_steps_on_other_dates_follow_the_calendar_rule():
    """Same weekday near the same date of 2016, same wall-clock time; DST days stay whole."""
    cases = {
        # start (local), n_steps, first source day of 2016
        "2024-06-11": (96, "2016-06-14"),  # Tuesday -> Tuesday 14 June (11 June 2016: Saturday)
        "2024-10-27": (100, "2016-10-30"),  # 25-hour Sunday -> 25-hour Sunday
        "2024-03-31": (92, "2016-04-03"),  # 23-hour Sunday -> the nearest Sunday, 3 April
        "2025-01-01": (96, "2016-01-06"),  # Wednesday; 30 Dec 2015 is outside: one week later
    }
    year = profile_timestamps()
    for start, (n, day) in cases.items():
        stamps, steps = study_steps(start, n_steps=n)
        local = stamps.tz_convert("Europe/Berlin")
        source = year[steps].tz_convert("Europe/Berlin")
        assert local[0] == pd.Timestamp(start, tz="Europe/Berlin") and len(stamps) == n
        assert str(source[0].date()) == day
        assert (source.dayofweek == local.dayofweek).all()
        assert (source.hour == local.hour).all() and (source.minute == local.minute).all()
        assert len(set(steps.tolist())) == n  # the repeated hour takes both of 2016's
    # 2024-03-31 00:00-01:45 is winter time, 3 April 2016 summer time all day: same wall clock
    stamps, steps = study_steps("2024-03-31", n_steps=92)
    assert stamps[-1] == pd.Timestamp("2024-03-31 21:45", tz="UTC")
    # inside SimBench's year: the steps themselves
    stamps, steps = study_steps("2016-07-25T00:00+02:00", n_steps=96)
    assert (year[steps] == stamps).all()


def test_grid_profiles_match_hand_scaled_profiles():
    net = load_grid(RURAL1)
    start = step_index("2016-07-01 10:00Z", n_steps=8)
    prof = grid_profiles(net, start_step=start, n_steps=8)
    assert prof["timestamps"][0] == pd.Timestamp("2016-07-01 10:00", tz="UTC")
    window = slice(start, start + 8)
    for pos, (_, load) in enumerate(net.load.iterrows()):
        rel_p = net.profiles["load"][f"{load.profile}_pload"].iloc[window].to_numpy()
        rel_q = net.profiles["load"][f"{load.profile}_qload"].iloc[window].to_numpy()
        # exact products of the same doubles
        np.testing.assert_allclose(prof["load_p_mw"][:, pos], rel_p * load.p_mw, rtol=1e-15)
        np.testing.assert_allclose(prof["load_q_mvar"][:, pos], rel_q * load.q_mvar, rtol=1e-15)
    for pos, (_, sgen) in enumerate(net.sgen.iterrows()):
        rel = net.profiles["renewables"][sgen.profile].iloc[window].to_numpy()
        np.testing.assert_allclose(prof["sgen_p_mw"][:, pos], rel * sgen.p_mw, rtol=1e-15)
    assert prof["storage_p_mw"].shape == (8, len(net.storage))


def test_grid_profiles_keep_static_value_of_elements_without_profile():
    net = load_grid(RURAL1)
    new = pp.create_sgen(net, 3, p_mw=0.0012, type="MPV")
    prof = grid_profiles(net, start_step=0, n_steps=3)
    col = net.sgen.index.get_loc(new)
    assert (prof["sgen_p_mw"][:, col] == 0.0012).all()
    with pytest.raises(ConfigError, match="outside"):
        grid_profiles(net, start_step=N_PROFILE_STEPS - 1, n_steps=2)


def test_grid_profiles_on_mapped_steps_of_a_grid_without_storage():
    """A ``--0-sw`` grid has a storage profile table without rows; profiles on the calendar
    rule's steps (2024 dates) are the same products as on the 2016 window they map to."""
    net = load_grid("1-LV-rural1--0-sw")
    assert len(net.profiles["storage"]) == 0
    stamps, steps = study_steps("2024-07-17T10:00+02:00", n_steps=8)
    mapped = grid_profiles(net, steps=steps)
    window = grid_profiles(net, start_step=int(steps[0]), n_steps=8)
    assert (np.diff(steps) == 1).all()
    np.testing.assert_array_equal(mapped["load_p_mw"], window["load_p_mw"])
    np.testing.assert_array_equal(mapped["sgen_p_mw"], window["sgen_p_mw"])
    assert mapped["storage_p_mw"].shape == (8, 0)
