"""Profiles of the synthetic sample: known answers from its generator.

The sample (``mpvbench sample``) injects whole-day outages logged as zeros in two systems
(``3b``: 15-minute means; ``ka-shelly2``: 1-minute samples with an energy counter) and a stuck
value in ``ka-mystrom``. The flags of a correct validation for them are taken from the answer
key, so that these tests check the profiles alone.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pytest

from mpvbench.profiles import build_profiles
from tests.profiles.conftest import true_daily_energy_wh

#: the outage days are filled from same-site systems' clear-sky index: the issue's bound
OUTAGE_DAY_TOLERANCE = 0.15
#: a day without any gap is measured: energy exact up to the sample's meter noise (0.3 %
#: + 0.2 W per reading, averaging out over a day) and the 10-s physics step inside a reading
MEASURED_DAY_TOLERANCE = 0.01


@pytest.fixture(scope="module")
def built(sample_store):
    build = build_profiles(sample_store)
    return build, sample_store.profiles()


def _local_daily(prof: pd.DataFrame, system_id: str) -> pd.Series:
    sub = prof[prof["system_id"] == system_id]
    days = sub["ts"].dt.tz_convert("Europe/Berlin").dt.strftime("%Y-%m-%d")
    return sub["e_wh"].groupby(days.to_numpy()).sum(min_count=1)


def _outages(answer_key):
    return [f for f in answer_key["faults"] if f["kind"] == "outage_zeros"]


def test_outage_days_are_filled_within_15_percent_of_the_true_energy(built, answer_key):
    build, prof = built
    assert build.written and build.flags_used >= 2
    outages = _outages(answer_key)
    assert {f["system_id"] for f in outages} == {"3b", "ka-shelly2"}
    for fault in outages:
        sid = fault["system_id"]
        start, end = pd.Timestamp(fault["start"]), pd.Timestamp(fault["end"])
        day = start.tz_convert("Europe/Berlin").strftime("%Y-%m-%d")
        truth = true_daily_energy_wh(sid)[day]
        assert answer_key["systems"][sid]["daily_e_wh"][day] == pytest.approx(0.0, abs=1.0)
        assert truth > 500.0  # the test is not blind: a real production day was lost
        filled = _local_daily(prof, sid)[day]
        assert filled == pytest.approx(truth, rel=OUTAGE_DAY_TOLERANCE), (sid, day)
        inside = prof[(prof["system_id"] == sid) & (prof["ts"] >= start) & (prof["ts"] < end)]
        day_part = inside[inside["p_w"] > 0]
        assert set(day_part["source"]) == {"modelled"}
        assert set(inside["fill_reason"]) == {"outage"}


def test_days_without_gaps_keep_their_measured_energy(built, answer_key):
    _, prof = built
    for sid in ("3a", "pf-mystrom", "ka-mystrom"):
        daily = _local_daily(prof, sid)
        key = pd.Series(answer_key["systems"][sid]["daily_e_wh"])
        faults = [f for f in answer_key["faults"] if f["system_id"] == sid and "start" in f]
        hit = {
            pd.Timestamp(t).tz_convert("Europe/Berlin").strftime("%Y-%m-%d")
            for f in faults
            for t in (f["start"], f["end"])
        }
        clean = [d for d in key.index if d not in hit and d in daily.index and key[d] > 100]
        assert len(clean) >= 5
        for d in clean:
            assert daily[d] == pytest.approx(key[d], rel=MEASURED_DAY_TOLERANCE), (sid, d)


def test_stuck_readings_are_gaps(built, answer_key):
    _, prof = built
    stuck = next(f for f in answer_key["faults"] if f["kind"] == "stuck_value")
    start, end = pd.Timestamp(stuck["start"]), pd.Timestamp(stuck["end"])
    sub = prof[(prof["system_id"] == stuck["system_id"]) & (prof["ts"] >= start.ceil("15min"))]
    sub = sub[sub["ts"] + pd.Timedelta("15min") <= end.floor("15min")]
    assert len(sub) >= 8
    assert set(sub["source"]) == {"modelled"}
    assert set(sub["fill_reason"]) == {"stuck"}
    # the frozen value does not survive into the profile
    frozen = float(stuck["detail"].split("frozen at ")[1].split(" W")[0])
    assert not np.isclose(sub["p_w"], frozen, atol=0.5).all()


def test_every_value_says_where_it_came_from(built):
    _, prof = built
    assert set(prof["source"]) <= {"measured", "interpolated", "modelled", "missing"}
    measured = prof["source"] == "measured"
    assert prof.loc[measured, "fill_reason"].isna().all()
    assert prof.loc[~measured, "fill_reason"].notna().all()
    assert (prof.loc[measured, "coverage"] == 1.0).all()
    assert prof["coverage"].between(0.0, 1.0).all()
    assert prof.loc[prof["source"] != "missing", "p_w"].notna().all()
    # nights are zero
    night = prof[(prof["ts"].dt.tz_convert("Europe/Berlin").dt.hour.isin([0, 1, 2, 3]))]
    assert (night.loc[night["source"] == "modelled", "p_w"] == 0.0).all()
    # one row per system and interval, intervals on the 15-minute grid
    assert not prof.duplicated(["system_id", "ts"]).any()
    assert (prof["ts"].dt.minute % 15 == 0).all() and (prof["ts"].dt.second == 0).all()
    np.testing.assert_allclose(prof["e_wh"], prof["p_w"] * 0.25, equal_nan=True)


def _readings_digest(store) -> str:
    digest = hashlib.sha256()
    for path in sorted(store.files("readings")):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def test_building_is_idempotent_and_leaves_readings_alone(fresh_store):
    before = _readings_digest(fresh_store)
    n_before = int(fresh_store.sql("SELECT count(*) AS n FROM readings")["n"].iloc[0])
    first = build_profiles(fresh_store)
    assert first.written
    assert any("flags table is empty" in n for n in first.notes)
    generation = fresh_store.manifest["generation"]
    second = build_profiles(fresh_store)
    assert not second.written and second.profile_id == first.profile_id
    assert fresh_store.manifest["generation"] == generation
    assert _readings_digest(fresh_store) == before
    assert int(fresh_store.sql("SELECT count(*) AS n FROM readings")["n"].iloc[0]) == n_before
    # another resolution is another build; it replaces the table
    hourly = build_profiles(fresh_store, resolution="1h")
    assert hourly.written and hourly.profile_id != first.profile_id
    ids = fresh_store.sql("SELECT DISTINCT profile_id FROM profiles")["profile_id"]
    assert list(ids) == [hourly.profile_id]
    assert (fresh_store.profiles()["ts"].dt.minute == 0).all()


def test_chunking_does_not_change_the_result(fresh_store):
    build_profiles(fresh_store, chunk_days=31)
    whole = fresh_store.profiles()
    build_profiles(fresh_store, chunk_days=1, resolution=900.0)
    chunked = fresh_store.profiles()
    pd.testing.assert_frame_equal(
        whole.drop(columns="profile_id"), chunked.drop(columns="profile_id"), rtol=1e-9
    )


def test_fill_none_resamples_only(fresh_store):
    build = build_profiles(fresh_store, fill="none")
    prof = fresh_store.profiles()
    assert set(prof["source"]) == {"measured", "missing"}
    assert build.summary["modelled"].sum() == 0
    assert prof.loc[prof["source"] == "missing", "p_w"].isna().all()


def test_store_profiles_filters_and_wide(built, sample_store):
    _, prof = built
    sub = sample_store.profiles(system_ids="3a", start="2024-03-28", end="2024-03-29")
    assert set(sub["system_id"]) == {"3a"} and len(sub) == 96
    assert str(sub["ts"].dt.tz) == "UTC"
    wide = sample_store.profiles(start="2024-03-28", end="2024-03-29", wide=True)
    assert isinstance(wide.index, pd.DatetimeIndex) and str(wide.index.tz) == "UTC"
    assert len(wide) == 96 and "3a" in wide.columns
    np.testing.assert_allclose(wide["3a"].to_numpy(), sub["p_w"].to_numpy())


def test_store_and_memory_paths_agree(fresh_store):
    """``build_profiles`` (chunked reads, the counter's gaps found by SQL) and
    ``profiles_from_frames`` (all readings in memory, the gaps found by numpy) give the same
    profiles, the counter-bounded gaps included."""
    from mpvbench.profiles import profiles_from_frames

    build_profiles(fresh_store, chunk_days=3)
    stored = fresh_store.profiles().drop(columns="profile_id")
    readings = fresh_store.readings(columns=["system_id", "ts", "p_w", "e_wh", "interval_s"])
    memory = profiles_from_frames(readings, fresh_store.systems())
    assert (stored["fill_reason"] == "gap+counter").sum() > 10  # the test is not blind
    memory = memory.sort_values(["system_id", "ts"]).reset_index(drop=True)
    stored = stored.sort_values(["system_id", "ts"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(stored, memory[stored.columns], check_dtype=False, rtol=1e-9)
