"""Gap filling on the real MPVBench release (read in place from ../shared).

Six fully measured days of system 1b (two blocks of three, in spring and summer 2024, when all
four Pforzheim systems logged) are hidden and filled from the same-site systems. The bound,
15 % on the energy of the hidden days together, is the issue's aim for same-site fills;
``benchmarks/bench_gapfill.py`` measures the full picture (24 days, without same-site systems,
against baselines).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

import mpvbench
from mpvbench.ingest import ingest
from mpvbench.profiles import fill_systems, resample_system

pytestmark = pytest.mark.shared

HIDDEN = ["2024-04-18", "2024-04-19", "2024-04-20", "2024-07-02", "2024-07-03", "2024-07-04"]
TOLERANCE = 0.15


@pytest.fixture(scope="module")
def release_store(mpvbench_release, tmp_path_factory):
    store = mpvbench.open_store(tmp_path_factory.mktemp("release") / "store")
    ingest(mpvbench_release, store=store, progress=False)
    return store


def test_hidden_days_are_filled_from_the_same_site(release_store):
    systems = release_store.systems()
    pf = systems.loc[systems["site"] == "pforzheim", "system_id"].tolist()
    assert sorted(pf) == ["1a", "1b", "2a", "2b"]
    intervals = {}
    for sid in pf:
        r = release_store.readings(system_ids=[sid], columns=["ts", "p_w", "e_wh", "interval_s"])
        intervals[sid] = resample_system(r, system_id=sid, resolution_s=900.0)
    target = intervals["1b"]
    local_day = pd.DatetimeIndex(target.starts_ns, tz="UTC").tz_convert("Etc/GMT-1")
    mask = np.isin(local_day.strftime("%Y-%m-%d"), HIDDEN)
    assert mask.sum() == 6 * 96 and (target.covered_s[mask] >= 900.0 - 1e-6).all()
    truth = target.e_wh[mask].sum()
    assert truth > 6 * 500.0  # the hidden days produced
    hidden = dataclasses.replace(
        target,
        e_wh=np.where(mask, 0.0, target.e_wh),
        covered_s=np.where(mask, 0.0, target.covered_s),
    )
    prof = fill_systems(
        [hidden, *(intervals[s] for s in pf if s != "1b")], systems, resolution_s=900.0
    )
    prof = prof[prof["system_id"] == "1b"].reset_index(drop=True)
    assert set(prof.loc[mask, "source"]) == {"modelled"}
    assert prof.loc[mask, "e_wh"].sum() == pytest.approx(truth, rel=TOLERANCE)
    # without the same-site systems, 3-day gaps are still filled (from the system's own days)
    alone = fill_systems([hidden], systems, resolution_s=900.0)
    assert alone.loc[mask, "source"].eq("modelled").all()


def test_study_on_the_release_own_dates_takes_each_step_at_its_real_stamp(release_store):
    """A study in June 2024 (the release's own year): every MPV's power at every step is the
    store's 15-minute profile at that real stamp, scaled by the MPV's modules and clipped at its
    inverter (recomputed here from ``store.profiles()`` and ``store.systems()``, not through the
    simulation's mapping); SimBench's loads come from the 2016 day with the same weekday."""
    from mpvbench.profiles import build_profiles
    from mpvbench.simulate import run_study
    from mpvbench.simulate.config import ScenarioConfig, StudyConfig
    from mpvbench.simulate.grids import LOCAL_TZ
    from mpvbench.simulate.scenario import build_scenario

    build_profiles(release_store)
    cfg = ScenarioConfig(
        scenario_id="june", start="2024-06-11", n_steps=96, beta=1.0, gamma1_w=800.0,
        gamma2_wp=2000.0, profile_source="store", strategy="none", seed=5,
    )  # fmt: skip
    sc = build_scenario(cfg, store=release_store)
    first = pd.Timestamp("2024-06-11 00:00", tz=LOCAL_TZ).tz_convert("UTC")
    assert sc.timestamps[0] == first and len(sc.timestamps) == 96
    assert sc.info["profile_source"] == "store" and sc.info["calendar"] == "mapped"
    profiles = release_store.profiles(start=first, end=first + pd.Timedelta("1D"))
    profiles["ts"] = pd.to_datetime(profiles["ts"], utc=True)
    usable = profiles[(profiles["source"] != "missing") & profiles["p_w"].notna()]
    dc = release_store.systems().set_index("system_id")["dc_power_w"]
    checked = 0
    for _, mpv in sc.mpv.iterrows():
        own = usable[usable["system_id"] == mpv["profile_id"]].set_index("ts")["p_w"]
        expected_w = np.clip(own / dc[mpv["profile_id"]] * cfg.gamma2_wp, 0.0, cfg.gamma1_w)
        col = sc.net.sgen.index.get_loc(mpv["sgen"])
        got_w = pd.Series(sc.injections.sgen_p_mw[:, col] * 1e6, index=sc.timestamps)
        at = expected_w.index.intersection(sc.timestamps)
        assert len(at) >= 90  # the release measured this June day almost completely
        np.testing.assert_allclose(got_w[at].to_numpy(), expected_w[at].to_numpy(), atol=1e-6)
        checked += len(at)
    assert checked > 0 and got_w.max() > 100.0  # a sunny day: the comparison is not all zeros
    sim_local = sc.info["simbench_timestamps"].tz_convert(LOCAL_TZ)
    assert (sim_local.dayofweek == 1).all() and str(sim_local[0].date()) == "2016-06-14"
    # the same through a study: it runs on the 2024 dates and records both stamps per step
    result = run_study(StudyConfig(name="june", base=cfg), store=release_store, progress=False)
    steps = result.table("steps")
    assert steps["ts"].iloc[0] == first
    assert (steps["simbench_ts"].dt.tz_convert(LOCAL_TZ).dt.date.astype(str) == "2016-06-14").all()
