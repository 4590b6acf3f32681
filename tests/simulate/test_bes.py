"""BES model: parameter draws, limits, energy balance, windows, PV at BES buses."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpvbench.simulate.bes import (
    BesParams,
    add_pv_at_bes_buses,
    bes_power_limits,
    draw_bes_params,
    in_window,
    run_dispatch,
)
from mpvbench.simulate.config import BesConfig
from mpvbench.simulate.grids import load_grid

DT_H = 0.25


def _params(n=1, *, e_max=1.0, p_max=0.4, eta_cha=0.9, eta_dis=0.8, eta_self=0.0, soc_init=0.2):
    full = lambda x: np.full(n, float(x))  # noqa: E731
    return BesParams(
        eta_cha=full(eta_cha),
        eta_dis=full(eta_dis),
        eta_self=full(eta_self),
        e_max_mwh=full(e_max),
        p_cha_max_mw=full(p_max),
        p_dis_max_mw=full(p_max),
        soc_min=0.2,
        soc_max=0.9,
        soc_init=full(soc_init),
    )


def test_hand_checked_charge_to_the_upper_bound():
    # E0 = 0.2 MWh; each full step stores 0.9 * 0.4 * 0.25 = 0.09 MWh; bound 0.9 MWh:
    # 7 full steps reach 0.83, the 8th may store only 0.07 -> p = 0.07 / (0.9 * 0.25)
    res = run_dispatch(_params(), np.full((10, 1), 5.0), np.zeros(1, np.int64), dt_h=DT_H)
    p = res.p_cha_mw[:, 0]
    np.testing.assert_allclose(p[:7], 0.4, rtol=0, atol=1e-15)
    assert p[7] == pytest.approx(0.07 / (0.9 * 0.25), rel=1e-12)
    assert (p[8:] == 0).all()
    assert res.e_mwh[7, 0] == pytest.approx(0.9, rel=1e-15)
    assert res.soc.max() <= 0.9 + 1e-12
    assert (res.p_dis_mw == 0).all()
    np.testing.assert_array_equal(res.storage_p_mw, res.p_cha_mw)


def test_hand_checked_discharge_to_the_lower_bound():
    # from 0.5 MWh: delivering 0.4 MW for 0.25 h takes 0.4 * 0.25 / 0.8 = 0.125 MWh from the cells;
    # after 2 steps 0.25 MWh is left, the third may take 0.05 -> p = 0.05 * 0.8 / 0.25 = 0.16 MW
    res = run_dispatch(_params(soc_init=0.5), np.full((4, 1), -5.0), np.zeros(1, np.int64))
    np.testing.assert_allclose(res.p_dis_mw[:, 0], [0.4, 0.4, 0.16, 0.0], rtol=1e-12, atol=1e-15)
    assert res.soc[-1, 0] == pytest.approx(0.2, rel=1e-12)
    np.testing.assert_allclose(res.storage_p_mw, -res.p_dis_mw)


def test_request_below_headroom_is_followed_exactly():
    res = run_dispatch(_params(), np.array([[0.1], [-0.05], [0.0]]), np.zeros(1, np.int64))
    np.testing.assert_allclose(res.p_cha_mw[:, 0], [0.1, 0.0, 0.0])
    np.testing.assert_allclose(res.p_dis_mw[:, 0], [0.0, 0.05, 0.0])


def test_self_discharge_per_step_and_floor():
    p = _params(2, eta_self=0.001)
    p.soc_init = np.array([0.5, 0.2])
    res = run_dispatch(p, np.zeros((5, 1)), np.zeros(2, np.int64))
    # unit 0 loses eta_self * E_max = 1e-3 MWh per step (BES-1); unit 1 sits at its floor
    np.testing.assert_allclose(res.e_self_mwh[:, 0], 1e-3, rtol=1e-12)
    np.testing.assert_allclose(res.e_mwh[:, 0], 0.5 - 1e-3 * np.arange(1, 6), rtol=1e-12)
    assert (res.e_self_mwh[:, 1] == 0).all() and (res.soc[:, 1] == 0.2).all()


def _random_case(seed, n=4, n_t=960):
    rng = np.random.default_rng(seed)
    frame = pd.DataFrame(
        {
            "min_p_mw": -rng.uniform(0.005, 0.05, n),
            "p_mw": 0.0,
            "max_p_mw": 0.0,
            "sn_mva": 0.05,
            "max_e_mwh": rng.uniform(0.01, 0.1, n),
        }
    )
    params = draw_bes_params(frame, BesConfig(soc_init=None, eta_self_mean=1e-4), rng)
    p_res = rng.normal(0.0, 0.05, (n_t, 2))
    group = np.arange(n) % 2
    return params, run_dispatch(params, p_res, group), p_res, group


def _assert_bes_invariants(params, res, *, balance_atol_mwh: float = 1e-15) -> None:
    """SoC limits (BES-9), no simultaneous charge and discharge (BES-6), power limits (BES-3,
    BES-4), and the energy balance of BES-1 with the drawn efficiencies."""
    # SoC within limits (float rounding of E / E_max only)
    assert res.soc.min() >= 0.2 - 1e-12 and res.soc.max() <= 0.9 + 1e-12
    assert not ((res.p_cha_mw > 0) & (res.p_dis_mw > 0)).any()
    assert (res.p_cha_mw >= 0).all() and (res.p_dis_mw >= 0).all()
    assert (res.p_cha_mw <= params.p_cha_max_mw * (1 + 1e-12)).all()
    assert (res.p_dis_mw <= params.p_dis_max_mw * (1 + 1e-12)).all()
    # energy balance, closed to rounding (1e-12 relative)
    e0 = params.soc_init * params.e_max_mwh
    balance = (
        e0
        + (params.eta_cha * res.p_cha_mw).sum(0) * DT_H
        - (res.p_dis_mw / params.eta_dis).sum(0) * DT_H
        - res.e_self_mwh.sum(0)
    )
    np.testing.assert_allclose(res.e_mwh[-1], balance, rtol=1e-12, atol=balance_atol_mwh)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_invariants_on_random_residuals(seed):
    params, res, p_res, group = _random_case(seed)
    _assert_bes_invariants(params, res)
    # self-discharge equals eta_self * E_max except where the floor stops it
    above = res.e_mwh[:-1] > params.soc_min * params.e_max_mwh + params.eta_self * params.e_max_mwh
    np.testing.assert_allclose(
        res.e_self_mwh[1:][above],
        np.broadcast_to(params.eta_self * params.e_max_mwh, above.shape)[above],
    )
    # a group never takes more than its residual, and its units follow the residual's sign
    for g in (0, 1):
        units = group == g
        taken = res.p_cha_mw[:, units].sum(1) - res.p_dis_mw[:, units].sum(1)
        assert (np.abs(taken) <= np.abs(p_res[:, g]) * (1 + 1e-12)).all()
        assert (taken * p_res[:, g] >= 0).all()


def test_sharing_is_proportional_to_headroom():
    p = _params(2, p_max=0.4)
    p.p_cha_max_mw = np.array([0.1, 0.3])
    res = run_dispatch(p, np.array([[0.2]]), np.zeros(2, np.int64))
    # headrooms 0.1 and 0.3 -> shares 0.05 and 0.15 of the 0.2 MW surplus
    np.testing.assert_allclose(res.p_cha_mw[0], [0.05, 0.15], rtol=1e-12)


def test_parameter_draws_follow_the_configured_normals():
    n = 20_000
    frame = pd.DataFrame({"min_p_mw": -np.ones(n), "max_e_mwh": np.ones(n)})
    cfg = BesConfig(eta_cha_mean=0.95, eta_dis_mean=0.9, eta_self_mean=1e-4, sigma_rel=0.01)
    p = draw_bes_params(frame, cfg, np.random.default_rng(3))
    for x, mean in ((p.eta_cha, 0.95), (p.eta_dis, 0.9), (p.eta_self, 1e-4)):
        sigma = 0.01 * mean
        # sample mean within 5 standard errors, sample std within 5 % (n = 20 000: se ~ 0.5 %)
        assert abs(x.mean() - mean) < 5 * sigma / np.sqrt(n)
        assert x.std() == pytest.approx(sigma, rel=0.05)
    same = draw_bes_params(frame, cfg, np.random.default_rng(3))
    np.testing.assert_array_equal(p.eta_cha, same.eta_cha)
    exact = draw_bes_params(frame.iloc[:3], BesConfig(sigma_rel=0.0), np.random.default_rng(0))
    assert (exact.eta_cha == 0.95).all() and (exact.soc_init == 0.2).all()


def test_soc_init_is_clipped_into_limits_or_drawn():
    frame = pd.DataFrame({"min_p_mw": [-1.0] * 50, "max_e_mwh": [1.0] * 50})
    p0 = draw_bes_params(frame, BesConfig(soc_init=0.0), np.random.default_rng(0))
    assert (p0.soc_init == 0.2).all()  # the paper's 0 % clipped to SoC_min
    pn = draw_bes_params(frame, BesConfig(soc_init=None), np.random.default_rng(0))
    assert pn.soc_init.min() >= 0.2 and pn.soc_init.max() <= 0.9 and pn.soc_init.std() > 0.1


def test_power_limits_from_simbench_storage():
    net = load_grid("1-LV-rural1--2-sw")
    cha, dis = bes_power_limits(net.storage)
    np.testing.assert_allclose(cha, -net.storage.min_p_mw.to_numpy())
    np.testing.assert_allclose(dis, cha)  # SimBench's max_p_mw is 0
    frame = pd.DataFrame(
        {"min_p_mw": [np.nan], "p_mw": [np.nan], "sn_mva": [0.02], "max_p_mw": [0.01]}
    )
    cha, dis = bes_power_limits(frame)
    assert cha[0] == 0.02 and dis[0] == 0.01


def test_in_window_uses_berlin_wall_clock():
    ts = pd.DatetimeIndex(["2016-06-01 03:45", "2016-06-01 04:00", "2016-06-01 15:45",
                           "2016-06-01 16:00", "2016-01-10 05:00"], tz="UTC")  # fmt: skip
    # CEST = UTC+2 in June, CET = UTC+1 in January
    np.testing.assert_array_equal(
        in_window(ts, (6, 18), tz="Europe/Berlin"), [False, True, True, False, True]
    )
    np.testing.assert_array_equal(
        in_window(ts, (18, 6), tz="Europe/Berlin"), [True, False, False, True, False]
    )
    assert in_window(ts, (0, 0), tz="Europe/Berlin").all()


def test_pv_added_at_every_bes_bus():
    net = load_grid("1-LV-rural1--2-sw")
    n_sgen = len(net.sgen)
    new = add_pv_at_bes_buses(net)
    assert len(new) == len(net.storage) == 5
    added = net.sgen.loc[new]
    # the paper's five PV plants at buses 6, 9, 10, 12, 14
    assert sorted(added.bus) == [6, 9, 10, 12, 14]
    assert (added.type == "PV").all() and len(net.sgen) == n_sgen + 5
    np.testing.assert_allclose(added.p_mw.to_numpy(), -net.storage.min_p_mw.to_numpy())
    # profile from the storage's SimBench profile name, e.g. Storage_PV8_L1-A -> PV8
    expected = [name.split("_")[1] for name in net.storage.profile]
    assert added.profile.tolist() == expected


def test_pv_at_bes_buses_is_not_added_twice():
    net = load_grid("1-LV-rural1--2-sw")
    assert len(add_pv_at_bes_buses(net)) == 5
    assert add_pv_at_bes_buses(net) == []


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),
    n_t=st.integers(1, 60),
    scale=st.floats(1e-4, 1.0),
)
def test_invariants_hold_for_any_residuals(seed, n, n_t, scale):
    rng = np.random.default_rng(seed)
    frame = pd.DataFrame(
        {"min_p_mw": -rng.uniform(1e-3, 0.1, n), "max_e_mwh": rng.uniform(1e-3, 0.2, n)}
    )
    params = draw_bes_params(frame, BesConfig(soc_init=None, sigma_rel=0.05), rng)
    groups = rng.integers(0, 2, n)
    _, group = np.unique(groups, return_inverse=True)
    p_res = rng.normal(0, scale, (n_t, group.max() + 1))
    res = run_dispatch(params, p_res, group)
    # a year is 35 136 steps of rounding (~2e-18 MWh each on a 0.02 MWh battery): 1e-12 MWh
    _assert_bes_invariants(params, res, balance_atol_mwh=1e-12)


def test_full_year_dispatch_keeps_the_invariants():
    # the time a year takes is measured in benchmarks/, not asserted here
    n, n_t = 20, 35_136
    frame = pd.DataFrame({"min_p_mw": -np.full(n, 0.01), "max_e_mwh": np.full(n, 0.02)})
    params = draw_bes_params(frame, BesConfig(), np.random.default_rng(0))
    p_res = np.random.default_rng(1).normal(0, 0.02, (n_t, 4))
    group = np.arange(n) % 4
    res = run_dispatch(params, p_res, group)
    # a year is 35 136 steps of rounding (~2e-18 MWh each on a 0.02 MWh battery): 1e-12 MWh
    _assert_bes_invariants(params, res, balance_atol_mwh=1e-12)
