"""The authors' conventions (``conventions = "pide"``), each pinned by a known answer or a hand check.

References are independent of the code under test: hand-computed values of the characteristic
curves, SimBench's own profile table (``net.profiles``) for the MPV profile, the pandapower grid
tables for the copied PV systems, and arrays written out by hand for the metrics. The numbered
file:line citations are those of KIT-IAI/PIDE (docs/conventions.md).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from mpvbench.simulate import conventions as cv
from mpvbench.simulate.cases import PIDE_CASE1_BETA, PIDE_CASE1_STEPS, case_study
from mpvbench.simulate.grids import load_grid, profile_timestamps
from mpvbench.simulate.study import run_scenario

GRID = "1-LV-rural1--2-sw"
#: sin(arccos(0.9)) rounded to 4 digits as the code does (pv_controller.py:495)
Q_MAX_090 = 0.4359


# --- metrics ----------------------------------------------------------------------------------


def test_paper_metrics_pide_known_answer():
    """VM = max_t mean over LV buses; GL = sum * dt; TL = mean of trafo 0; LL = mean_l max_t."""
    vm = np.array([[1.00, 1.02, 1.04], [1.00, 0.98, 1.00], [1.00, 1.05, 1.03]])
    lv = np.array([False, True, True])  # bus 0 is the MV bus, left out
    line = np.array([[10.0, 40.0], [30.0, 20.0], [20.0, 10.0]])
    trafo = np.array([[50.0], [20.0], [35.0]])
    pl_line = np.full((3, 2), 0.001)
    pl_trafo = np.full((3, 1), 0.002)
    got = cv.paper_metrics(
        "pide",
        vm_pu=vm,
        lv_bus_mask=lv,
        line_loading_percent=line,
        line_pl_mw=pl_line,
        trafo_loading_percent=trafo,
        trafo_pl_mw=pl_trafo,
        step_hours=0.25,
    )
    assert got["paper_vm_pu"] == pytest.approx(max(1.03, 0.99, 1.04))
    assert got["paper_gl_mwh"] == pytest.approx((6 * 0.001 + 3 * 0.002) * 0.25)
    assert got["paper_tl_percent"] == pytest.approx(35.0)
    assert got["paper_ll_percent"] == pytest.approx((30.0 + 40.0) / 2)
    mine = cv.paper_metrics(
        "mpvbench",
        vm_pu=vm,
        lv_bus_mask=lv,
        line_loading_percent=line,
        line_pl_mw=pl_line,
        trafo_loading_percent=trafo,
        trafo_pl_mw=pl_trafo,
        step_hours=0.25,
    )
    assert mine["paper_vm_pu"] == pytest.approx(vm[:, lv].mean())  # over the LV buses
    assert mine["paper_ll_percent"] == pytest.approx(line.mean())
    assert mine["paper_tl_percent"] == pytest.approx(trafo.mean())


def test_pide_alpha_drops_the_last_step():
    """iloc[start:end] with end = the last step (base_powergrid_core.py:1349-1383)."""
    cols = np.array([[1.0, 2.0], [3.0, 4.0], [100.0, 100.0]])
    load = np.array([[5.0], [5.0], [1.0]])
    assert cv.pide_alpha(cols, load) == pytest.approx(10.0 / 10.0)


# --- windows ----------------------------------------------------------------------------------


def test_day_180_is_step_17280_labelled_one_oclock():
    net = load_grid(GRID)
    labels = net.profiles["load"]["time"]
    assert labels.iloc[180 * 96] == "29.06.2016 01:00"  # 27 March lacks 02:00-02:45
    assert pd.Timestamp(cv.pide_start(180)) == profile_timestamps()[17280]
    assert pd.Timestamp(cv.pide_start(180)) == pd.Timestamp("2016-06-28T23:00:00Z")


def test_case_windows_and_settings():
    c2 = case_study(2, conventions="pide")
    c3 = case_study(3, conventions="pide")
    for study in (c2, c3):
        b = study.base
        assert (b.conventions, b.n_steps, b.start) == ("pide", 96, cv.pide_start(180))
        assert (b.beta, b.gamma1_w, b.gamma2_wp, b.bes.soc_init) == (1.0, 800.0, 2000.0, 0.0)
    assert c2.sweep == {"qcontrol.mode": ("qv", "cosphi_p", "fixed_cosphi", "none")}
    assert c2.base.strategy == "PV-BES-2"
    assert c3.sweep == {"strategy": ("PV-BES-1", "PV-BES-2", "PV-BES-3", "BES-1")}
    c1 = case_study(1, conventions="pide")
    assert (c1.base.n_steps, c1.base.start) == (PIDE_CASE1_STEPS, cv.pide_start(0))
    assert (c1.base.strategy, c1.base.bes.soc_init) == ("PV-BES-2", 0.05)
    assert c1.sweep["beta"] == PIDE_CASE1_BETA and c1.n_scenarios == 5 * 3 * 4
    assert case_study(2).base.conventions == "mpvbench"


# --- grid and MPVs ----------------------------------------------------------------------------


def test_pv_at_bes_copies_sgens_zero_to_four():
    net = load_grid(GRID)
    before = net.sgen.copy()
    new = cv.pide_add_pv_at_bes(net)
    assert len(new) == len(net.storage) == 5
    for i, idx in enumerate(new):
        assert net.sgen.at[idx, "bus"] == net.storage.bus.iloc[i]
        assert net.sgen.at[idx, "p_mw"] == before.p_mw.iloc[i]
        assert net.sgen.at[idx, "sn_mva"] == before.sn_mva.iloc[i]
        assert net.sgen.at[idx, "profile"] == before.profile.iloc[i]


def test_one_mpv_per_load_element():
    net = load_grid(GRID)
    cv.pide_add_pv_at_bes(net)
    rng = np.random.default_rng(1)
    sites = cv.pide_choose_mpv_loads(net, beta=1.0, rng=rng)
    assert len(net.load) == 28 and len(sites) == 28
    assert sorted(sites["load"]) == sorted(net.load.index)  # heat pumps and EVs included
    assert (sites["bus"].to_numpy() == net.load.bus.loc[sites["load"]].to_numpy()).all()
    half = cv.pide_choose_mpv_loads(net, beta=0.5, rng=np.random.default_rng(1))
    assert len(half) == 14 and half["load"].is_unique
    assert len(cv.pide_choose_mpv_loads(net, beta=0.99, rng=rng)) == int(0.99 * 28)  # floor


def test_mpv_placement_stops_at_a_load_without_pv(caplog):
    """The code's try/except ends the loop at the first load bus without a PV (:405-413)."""
    net = load_grid(GRID)
    net.sgen = net.sgen.iloc[0:0]  # no PV anywhere
    with caplog.at_level("WARNING"):
        sites = cv.pide_choose_mpv_loads(net, beta=1.0, rng=np.random.default_rng(0))
    assert len(sites) == 0 and "stops adding MPVs" in caplog.text


def test_zones_of_the_15_bus_grid():
    zones = cv.pide_zones(load_grid(GRID))
    groups = {z: sorted(b) for z, b in zones.groupby(zones).groups.items()}
    assert groups == {-1: [0, 4], 0: [5, 6, 7, 12, 14], 1: [1], 2: [3, 8, 10, 11], 3: [2, 9, 13]}


def test_half_normal_noise():
    """Zeros stay zero; elsewhere the noise is >= 0 with mean sigma sqrt(2/pi).

    4e5 draws: the standard error of the mean of |N| is 0.6/sqrt(4e5) ~ 1e-3, so 1 % relative
    tolerance is about 7 standard errors.
    """
    window = np.ones((400_000, 1))
    window[::2] = 0.0
    out = cv.half_normal_noise(window, np.array([5.0]), 10.0, np.random.default_rng(3))
    assert (out[::2] == 0).all()
    noise = out[1::2] - 1.0
    assert (noise >= 0).all()
    assert noise.mean() == pytest.approx(0.5 * math.sqrt(2 / math.pi), rel=0.01)


# --- inverters --------------------------------------------------------------------------------


def test_inverter_classes():
    cos, limit, q_max = cv.inverter_class(np.array([0.0008, 0.004, 0.05]))
    assert cos.tolist() == [1.0, 0.95, 0.90]
    assert limit.tolist() == [0.0, 0.2, 0.1]
    assert q_max.tolist() == [0.0, 0.3122, Q_MAX_090]


@pytest.mark.parametrize(
    ("mode", "p_pu", "vm", "p_want", "q_want"),
    [
        ("qv", 0.5, 1.05, 0.5, -Q_MAX_090 / 2),  # half way down the 1.03-1.07 droop
        ("qv", 1.0, 1.08, math.sqrt(1 - Q_MAX_090**2), -Q_MAX_090),  # Q first, P cut
        ("qv", 0.05, 1.08, 0.05, -0.1 * 0.05),  # low power: |q| <= 10 % of p
        ("qv", 0.5, 1.00, 0.5, 0.0),  # dead band 0.97-1.03
        ("qv", 0.5, 0.95, 0.5, Q_MAX_090 / 2),
        ("cosphi_p", 1.0, 1.0, 0.9, -Q_MAX_090),  # cos phi 0.9 at full power, P = S cos phi
        ("cosphi_p", 0.75, 1.0, 0.75 * 0.95, -0.75 * math.sqrt(1 - 0.95**2)),
        ("cosphi_p", 0.4, 1.0, 0.4, 0.0),
        ("fixed_cosphi", 0.3, 1.0, 0.27, -0.3 * math.sqrt(1 - 0.81)),  # at every P
        ("none", 0.7, 1.2, 0.7, 0.0),
    ],
)
def test_pv_setpoints_known_answers(mode, p_pu, vm, p_want, q_want):
    sn = np.array([0.05])
    p, q = cv.pv_setpoints(np.array([p_pu * 0.05]), sn, mode, np.array([vm]))
    assert p[0] / 0.05 == pytest.approx(p_want, abs=1e-4)
    assert q[0] / 0.05 == pytest.approx(q_want, abs=1e-4)


def test_battery_q_of_v_sign_is_the_curve_written_as_consumption():
    """Defect D4: +q_max at low voltage written to net.storage.q_mvar (absorption)."""
    p, q = cv.storage_q_of_v(np.array([0.05]), np.array([0.05]), np.array([0.92]))
    assert q[0] == pytest.approx(Q_MAX_090 * 0.05)
    assert p[0] == pytest.approx(0.05 * math.sqrt(1 - Q_MAX_090**2))


# --- strategies -------------------------------------------------------------------------------


def _req(strategy, **kw):
    base = dict(
        soc_percent=50.0,
        max_p_mw=0.05,
        min_p_mw=-0.05,
        bus_pv_mw=0.0,
        bus_load_mw=0.0,
        zone_pv_mw=0.0,
        zone_load_mw=0.0,
        zone_storage_mw=0.0,
        grid_pv_mw=0.0,
        grid_load_mw=0.0,
        step=48,
    )
    base.update(kw)
    return cv.dispatch_request(strategy, **base)


def test_strategies_as_coded():
    # PV-BES-1 charges the whole PV at its bus, discharges the whole load, not the residual
    assert _req("PV-BES-1", bus_pv_mw=0.03, bus_load_mw=0.01) == pytest.approx(0.03)
    assert _req("PV-BES-1", bus_pv_mw=0.01, bus_load_mw=0.02) == pytest.approx(-0.02)
    # PV-BES-2: the zone residual, capped
    assert _req("PV-BES-2", zone_pv_mw=0.03, zone_load_mw=0.01) == pytest.approx(0.02)
    assert _req("PV-BES-2", zone_pv_mw=0.2, zone_load_mw=0.0) == pytest.approx(0.05)
    assert _req("PV-BES-2", zone_pv_mw=0.0, zone_load_mw=0.01) == pytest.approx(-0.01)
    assert _req("PV-BES-2", soc_percent=86.0, zone_pv_mw=0.03) == 0.0
    assert _req("PV-BES-2", soc_percent=24.0, zone_load_mw=0.01) == 0.0
    # PV-BES-3: batteries' own power added to the residual; discharge only at night, with the
    # hour of the step before: step 32 -> hour 7 (night), step 33 -> hour 8 (day)
    assert _req("PV-BES-3", zone_pv_mw=0.01, zone_load_mw=0.02, zone_storage_mw=0.03) == (
        pytest.approx(0.02)
    )
    assert _req("PV-BES-3", zone_load_mw=0.01, step=32) == pytest.approx(-0.01)
    assert _req("PV-BES-3", zone_load_mw=0.01, step=33) == 0.0
    assert _req("PV-BES-3", zone_pv_mw=0.01, step=12) == pytest.approx(0.01)  # charges any hour
    # BES-1: charge hours 6-18 with all PV of the grid, else discharge all load
    assert _req("BES-1", grid_pv_mw=0.02, step=48) == pytest.approx(0.02)
    assert _req("BES-1", grid_load_mw=0.1, step=80) == pytest.approx(-0.05)


# --- a built scenario ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pide_run():
    """Case 2 (Q(V), PV-BES-2) under pide, 01:00-17:00 of day 180."""
    study = case_study(2, conventions="pide")
    cfg = dataclasses.replace(study.scenarios()[0], n_steps=64)
    from mpvbench.simulate.engine import solve_timeseries
    from mpvbench.simulate.scenario import build_scenario

    scenario = build_scenario(cfg)
    result = solve_timeseries(
        scenario.net,
        scenario.injections,
        qcontrol=cfg.qcontrol,
        controlled=scenario.controlled,
    )
    return cfg, scenario, result


def test_mpvs_share_one_profile_scaled_and_clipped(pide_run):
    cfg, sc, _ = pide_run
    net = sc.net
    mpv_cols = net.sgen.index.get_indexer(sc.mpv["sgen"])
    assert len(mpv_cols) == 28
    p = sc.injections.sgen_p_mw[:, mpv_cols]
    assert (p == p[:, :1]).all()  # one shared column
    gamma1 = cfg.gamma1_w / 1e6
    assert p.max() <= gamma1 + 1e-15 and np.isclose(p.max(), gamma1)
    # reference: SimBench's PV8 profile (sgen 4, copied to the last PV-at-BES sgen), scaled to
    # a 0.95 gamma2 peak over the year; the noise only adds
    prof = net.profiles["renewables"]["PV8"].to_numpy(float)
    ref = prof / prof.max() * 0.95 * cfg.gamma2_wp / 1e6
    start = 180 * 96
    ref = np.minimum(ref[start : start + cfg.n_steps], gamma1)
    assert (p[:, 0] >= ref - 1e-12).all()
    assert np.abs(p[:, 0] - ref).max() < 0.2 * gamma1


def test_alpha_as_coded_and_physical(pide_run):
    _, sc, _ = pide_run
    # the code's alpha counts 13 PV columns besides the 28 MPVs, all unclipped: far above the
    # physical MPV-only share (case 2 over the full day: 0.76 against 0.34, docs/paper-comparison.md)
    assert sc.info["alpha_pide"] > 2 * sc.alpha > 0


def test_q_of_v_on_previous_step_voltage(pide_run):
    """q_t = Q(V_{t-1} + e_t), e_t ~ N(0, 0.001) drawn in the documented order."""
    cfg, sc, res = pide_run
    n_pv = sc.info["n_pv_controlled"]
    n_st = len(sc.net.storage)
    rng = np.random.default_rng(
        np.random.SeedSequence(cfg.seed, spawn_key=(cv.VM_NOISE_SPAWN_KEY,))
    )
    bus_pos = pd.Index(sc.net.bus.index).get_indexer(sc.net.sgen.bus.iloc[:n_pv])
    sn = sc.net.sgen.sn_mva.to_numpy(float)[:n_pv]
    _, _, q_max = cv.inverter_class(sn)
    checked = 0
    for t in range(sc.injections.n_steps):
        noise = rng.normal(0.0, cv.VM_NOISE_SIGMA_PU, n_pv)
        rng.normal(0.0, cv.VM_NOISE_SIGMA_PU, n_st)  # the batteries' draws of this step
        if t == 0:
            continue
        vm_meas = res.vm_pu[t - 1, bus_pos] + noise
        p = sc.injections.sgen_p_mw[t, :n_pv]
        full = p / sn > 0.1  # above the low-power cap q follows the curve alone
        want = np.clip(cv._q_of_v(vm_meas, q_max), -q_max, q_max) * sn
        got = sc.injections.sgen_q_mvar[t, :n_pv]
        assert got[full] == pytest.approx(want[full], abs=1e-12)
        checked += int(full.sum())
    assert checked > 100  # the test is not blind: many PV-steps above 10 % of their rating


def test_battery_charging_unseen_below_24_percent(pide_run):
    """Defect D1: SoC integrates charging that the grid sees as 0 while SoC < 24 %."""
    _, sc, _ = pide_run
    soc = sc.bes.soc
    p_int = sc.bes.p_cha_mw
    seen = sc.injections.storage_p_mw
    assert (soc[0] == 0).all()  # SoC starts at 0 %
    hidden = (soc < 0.24) & (p_int > 0)
    assert hidden.any()
    assert (seen[hidden] == 0).all()
    assert soc.max() > 0.86  # and SoC leaves the 24-86 % band


def test_battery_q_always_q_of_v():
    """Case 2 with PV Q control 'none': PV q = 0, batteries still on Q(V).

    With SimBench's tap (+1) in force the day stays inside the Q(V) dead band; the tap at -2
    lifts the no-load LV voltage to 1.025 / 0.95 = 1.079 pu, so the batteries must absorb.
    """
    study = case_study(2, conventions="pide")
    cfg = dataclasses.replace(study.scenarios()[3], n_steps=64, trafo_tap_pos=-2)
    assert cfg.qcontrol.mode == "none"
    out = run_scenario(cfg, outputs="metrics")
    assert out.metrics["q_pv_mvarh"] == 0.0
    assert out.metrics["q_bes_mvarh"] > 0.0


def test_default_conventions_paper_columns_are_the_means():
    from mpvbench.simulate.config import ScenarioConfig

    cfg = ScenarioConfig(scenario_id="m", start="2016-07-25T08:00:00+02:00", n_steps=8)
    m = run_scenario(cfg, outputs="metrics").metrics
    assert m["paper_vm_pu"] == m["vm_mean_pu"] and m["paper_ll_percent"] == m["ll_mean_percent"]
    assert m["paper_tl_percent"] == m["tl_mean_percent"] and m["paper_gl_mwh"] == m["gl_mwh"]
    assert math.isnan(m["alpha_pide"])


def _step(strategy, state, **kw):
    args = dict(
        step=48,  # hour 11 of the episode: no PV-BES-3 discharge
        dt_h=0.25,
        e_max_mwh=np.array([0.1, 0.1]),
        p_max_mw=np.array([0.05, 0.05]),
        p_min_mw=np.array([-0.05, -0.05]),
        sn_mva=np.array([0.05, 0.05]),
        bus=np.array([1, 2]),
        zone=np.array([0, 0]),
        sgen_p_mw=np.array([0.02]),
        sgen_bus=np.array([1]),
        sgen_zone=np.array([0]),
        load_p_mw=np.array([0.0]),
        load_bus=np.array([1]),
        load_zone=np.array([0]),
        vm_meas_pu=np.array([1.0, 1.0]),  # dead band: no Q, P as requested
        rng=np.random.default_rng(0),
    )
    args.update(kw)
    return cv.batteries_step(strategy, state, **args)


def test_battery_order_within_a_step():
    """PV-BES-3: battery 1 sees battery 0's request of this step, battery 0 sees battery 1's
    power of the step before (storage_controller.py:1282-1336 run in table order)."""
    state = cv.BatteryState(
        soc_percent=np.array([50.0, 50.0]),
        p_self_mw=np.array([0.0, 0.0]),
        net_p_mw=np.array([0.0, 0.01]),
    )
    seen_p, seen_q, soc, p_int = _step("PV-BES-3", state)
    # battery 0: 0.02 PV + (0 + 0.01) storage = 0.03; battery 1: 0.02 + (0.03 + 0.01) -> cap 0.05
    assert seen_p == pytest.approx([0.03, 0.05])
    assert (seen_q == 0).all() and (p_int == seen_p).all()
    assert (state.net_p_mw == seen_p).all()  # the grid's values, read at the next step
    # PV-BES-2 ignores the batteries: both take the whole zone surplus (no sharing)
    state2 = cv.BatteryState(np.array([50.0, 50.0]), np.zeros(2), np.array([0.0, 0.01]))
    assert _step("PV-BES-2", state2)[0] == pytest.approx([0.02, 0.02])


def test_battery_step_soc_update_and_hidden_charging():
    """SoC moves by the previous power p * eta * dt (eta ~ 0.95); below 24 % the grid sees 0."""
    state = cv.BatteryState(np.array([10.0, 50.0]), np.array([0.04, 0.0]), np.zeros(2))
    seen_p, _, soc, p_int = _step("PV-BES-2", state)
    # 0.04 MW x 0.95 x 0.25 h / 0.1 MWh = 9.5 %-points, minus 0.13 / 24 x 0.25 x 0.1 x 100
    self_discharge = 0.13 / 24 * 0.25 * 0.1 * 100
    # eta = 0.95 (1 + N(0, 0.001)): 9.5 %-points +- 0.0095 per sigma; 0.05 is > 5 sigma
    assert soc[0] == pytest.approx(10.0 + 9.5 - self_discharge, abs=0.05)
    assert p_int[0] == pytest.approx(0.02) and seen_p[0] == 0.0  # charging, unseen (D1)
    assert seen_p[1] == pytest.approx(0.02)
