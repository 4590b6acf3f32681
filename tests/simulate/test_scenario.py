"""Scenario assembly: shapes, conventions, alpha, one profile per zone, seeds, store profiles."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pandapower as pp
import pandas as pd
import pytest

from mpvbench.errors import ConfigError
from mpvbench.simulate.config import BesConfig, NoiseConfig, ScenarioConfig
from mpvbench.simulate.scenario import build_scenario, scenario_rngs

BASE = ScenarioConfig(scenario_id="t", grid="1-LV-rural1--2-sw", n_steps=96, seed=3)


@pytest.fixture(scope="module")
def sc():
    return build_scenario(BASE)


def _arrays(s):
    inj = s.injections
    return [inj.load_p_mw, inj.load_q_mvar, inj.sgen_p_mw, inj.storage_p_mw, s.bes.soc, s.bes.e_mwh]


def test_shapes_and_conventions(sc):
    net, inj = sc.net, sc.injections
    t = BASE.n_steps
    assert len(sc.timestamps) == t and sc.timestamps[0] == pd.Timestamp(
        "2016-06-01", tz="Europe/Berlin"
    )
    assert inj.load_p_mw.shape == (t, len(net.load)) and inj.sgen_p_mw.shape == (t, len(net.sgen))
    assert inj.storage_p_mw.shape == (t, len(net.storage)) and sc.bes.soc.shape == (t, 5)
    # pandapower storage convention: positive = charging
    np.testing.assert_array_equal(inj.storage_p_mw, sc.bes.p_cha_mw - sc.bes.p_dis_mw)
    # 13 load buses, beta = 1 -> 13 MPVs; 8 SimBench PV + 5 PV at BES buses
    assert len(sc.mpv) == 13 and (net.sgen.type == "MPV").sum() == 13
    assert (net.sgen.type == "PV").sum() == 13
    assert list(sc.zones.index) == list(net.bus.index)


def test_controlled_inverters(sc):
    ctrl, net = sc.controlled, sc.net
    np.testing.assert_array_equal(ctrl.sgen_mask, (net.sgen.type != "MPV").to_numpy())
    assert ctrl.storage_mask.all()
    np.testing.assert_allclose(ctrl.sgen_sn_mva, net.sgen.sn_mva.to_numpy())
    np.testing.assert_allclose(ctrl.storage_sn_mva, net.storage.sn_mva.to_numpy())


def test_mpv_power_one_profile_per_zone_and_alpha(sc):
    inj, mpv = sc.injections, sc.mpv
    cols = sc.net.sgen.index.get_indexer(mpv.sgen)
    p = inj.sgen_p_mw[:, cols]
    assert p.min() >= 0 and p.max() <= 800e-6 * (1 + 1e-15)
    for _zone, rows in mpv.groupby("zone"):
        pos = [list(mpv.index).index(i) for i in rows.index]
        assert rows.profile_id.nunique() == 1
        for k in pos[1:]:
            np.testing.assert_array_equal(p[:, k], p[:, pos[0]])
        # SimBench fallback: the zone's per-Wp profile x 800 Wp, clipped at 800 W
        prof = rows.profile_id.iloc[0]
        # default start 2016-06-01, local midnight = 22:00 UTC on 31 May: step 152 * 96 - 4
        rel = sc.net.profiles["renewables"][prof].iloc[14588 : 14588 + 96].to_numpy()
        np.testing.assert_allclose(p[:, pos[0]], np.clip(rel * 800.0, 0, 800.0) / 1e6, rtol=1e-15)
    assert sc.info["profile_source"] == "simbench"
    # alpha = E_MPV / E_load, hand-recomputed (no noise by default)
    assert sc.alpha == pytest.approx(p.sum() / inj.load_p_mw.sum(), rel=1e-12)


def test_same_seed_same_arrays_different_seed_differs():
    a, b = build_scenario(BASE), build_scenario(BASE)
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.mpv.equals(b.mpv) and a.bes.params.equals(b.bes.params)
    c = build_scenario(dataclasses.replace(BASE, seed=4, beta=0.5))
    d = build_scenario(dataclasses.replace(BASE, seed=5, beta=0.5))
    assert not c.bes.params.equals(d.bes.params)
    assert not (
        c.mpv.bus.tolist() == d.mpv.bus.tolist() and c.mpv.profile_id.equals(d.mpv.profile_id)
    )


def test_streams_are_independent():
    # noise in the load stream leaves the placement and BES draws unchanged
    noisy = build_scenario(dataclasses.replace(BASE, noise=NoiseConfig(load_sigma=0.05)))
    clean = build_scenario(BASE)
    assert noisy.mpv.equals(clean.mpv) and noisy.bes.params.equals(clean.bes.params)
    on = clean.injections.load_p_mw > 0  # heat-pump loads idle at 0
    ratio = noisy.injections.load_p_mw[on] / clean.injections.load_p_mw[on]
    assert not np.allclose(ratio, 1.0) and ratio.min() >= 1 - 0.15 and ratio.max() <= 1 + 0.15
    # the same factor scales load q (power factor kept)
    np.testing.assert_allclose(
        noisy.injections.load_q_mvar[on], clean.injections.load_q_mvar[on] * ratio, rtol=1e-12
    )
    r1, r2 = scenario_rngs(1), scenario_rngs(1)
    assert r1["bes"].random() == r2["bes"].random() != r1["placement"].random()


def test_alpha_target():
    s = build_scenario(dataclasses.replace(BASE, alpha_target=0.2, gamma1_w=2000.0))
    assert s.info["alpha_target_reached"] is True
    assert s.alpha == pytest.approx(0.2, rel=1e-9)
    assert (s.mpv.wp == s.info["gamma2_wp"]).all() and s.info["gamma2_wp"] > 800
    u = build_scenario(dataclasses.replace(BASE, alpha_target=50.0))
    assert u.info["alpha_target_reached"] is False and u.alpha < 50.0


def test_strategy_none_idles_and_pv_at_bes_buses_optional():
    s = build_scenario(dataclasses.replace(BASE, strategy="none", pv_at_bes_buses=False))
    assert (s.injections.storage_p_mw == 0).all()
    assert (s.net.sgen.type == "PV").sum() == 8
    np.testing.assert_allclose(s.bes.soc, 0.2)


def test_bes_invariants_in_a_built_scenario():
    s = build_scenario(
        dataclasses.replace(BASE, n_steps=960, strategy="PV-BES-3", bes=BesConfig(soc_init=None))
    )
    b = s.bes
    assert b.soc.min() >= 0.2 - 1e-12 and b.soc.max() <= 0.9 + 1e-12
    assert not ((b.p_cha_mw > 0) & (b.p_dis_mw > 0)).any()
    assert b.p_cha_mw.max() > 0 and b.p_dis_mw.max() > 0


def test_built_net_solves_in_pandapower(sc):
    net = copy.deepcopy(sc.net)
    t = 50  # 12:30 UTC, PV feeding
    net.load["p_mw"] = sc.injections.load_p_mw[t]
    net.load["q_mvar"] = sc.injections.load_q_mvar[t]
    net.sgen["p_mw"] = sc.injections.sgen_p_mw[t]
    net.storage["p_mw"] = sc.injections.storage_p_mw[t]
    pp.runpp(net)
    assert net.converged and 0.9 < net.res_bus.vm_pu.min() <= net.res_bus.vm_pu.max() < 1.1


class _Store:
    def __init__(self, start):
        ts = pd.date_range(start, periods=96 * 2, freq="15min", tz="UTC")
        hours = ts.hour + ts.minute / 60
        p = np.clip(np.sin((hours - 5) / 14 * np.pi), 0, None) * 500.0
        self._readings = pd.concat(
            [
                pd.DataFrame({"system_id": sid, "ts": ts, "p_w": p * f, "interval_s": 900.0})
                for sid, f in (("s1", 1.0), ("s2", 0.7))
            ]
        )

    def systems(self):
        return pd.DataFrame({"system_id": ["s1", "s2"], "dc_power_w": [820.0, 800.0]})

    def profiles(self, system_ids=None, start=None, end=None, wide=False):
        return self._readings.assign(source="measured")


def test_store_profiles_with_simbench_fallback_counted():
    # the store covers 1-2 June 2023; the 96 steps from 2016-06-01 12:00 UTC need 1-2 June
    # and are all covered
    cfg = dataclasses.replace(BASE, start="2016-06-01 12:00Z", profile_source="store")
    s = build_scenario(cfg, store=_Store("2023-06-01 00:00"))
    assert s.info["profile_source"] == "store"
    assert set(s.mpv.profile_id) <= {"s1", "s2"}
    assert s.info["mpv_fallback_steps"] == 0
    assert s.info["mpv_values"] == {
        "measured": 96 * len(s.mpv),
        "interpolated": 0,
        "modelled": 0,
        "simbench": 0,
    }
    late = build_scenario(
        dataclasses.replace(cfg, start="2016-06-02 12:00Z"), store=_Store("2023-06-01")
    )
    # 48 steps (12:00-23:45 on 2 June) from the store, the 48 of 3 June from SimBench, per zone
    n_zones = late.mpv.zone.nunique()
    assert late.info["mpv_fallback_steps"] == 48 * n_zones
    assert late.info["mpv_values"]["simbench"] == 48 * len(late.mpv)
    assert late.info["mpv_values"]["measured"] == 48 * len(late.mpv)


def test_profile_source_errors():
    with pytest.raises(ConfigError, match="needs a store"):
        build_scenario(dataclasses.replace(BASE, profile_source="store"))
    with pytest.raises(ConfigError, match="no usable MPV data"):
        build_scenario(
            dataclasses.replace(BASE, profile_source="store"), store=_Store("2023-01-01")
        )
    auto = build_scenario(BASE, store=_Store("2023-01-01"))  # auto falls back to SimBench
    assert auto.info["profile_source"] == "simbench"
    assert "no usable MPV data" in auto.info["profile_note"]  # recorded, and logged
    assert auto.info["mpv_values"]["simbench"] == BASE.n_steps * len(auto.mpv)
    with pytest.raises(ConfigError, match="step_minutes"):
        build_scenario(dataclasses.replace(BASE, step_minutes=5))


def test_saved_scenario_grid_is_refused_as_input(sc, tmp_path):
    path = tmp_path / "grid.json"
    pp.to_json(sc.net, str(path))
    with pytest.raises(ConfigError, match="already has MPV"):
        build_scenario(dataclasses.replace(BASE, grid=str(path)))
