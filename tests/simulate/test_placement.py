"""MPV placement (beta), zone profiles, penetration alpha and the alpha target."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpvbench.simulate.grids import load_grid
from mpvbench.simulate.mpv_profiles import mpv_power_w
from mpvbench.simulate.placement import (
    add_mpvs,
    assign_zone_profiles,
    choose_mpv_buses,
    gamma2_for_alpha,
    penetration,
)
from mpvbench.simulate.zones import feeder_zones


@pytest.fixture(scope="module")
def net():
    return load_grid("1-LV-semiurb4--2-sw")


@pytest.mark.parametrize("beta", [0.0, 0.1, 0.25, 0.5, 0.75, 1.0])
def test_beta_counts(net, beta):
    load_buses = sorted(net.load.bus.unique())
    sites = choose_mpv_buses(net, beta=beta, rng=np.random.default_rng(0))
    assert len(sites) == math.floor(beta * len(load_buses) + 0.5)
    assert sites.bus.is_unique and set(sites.bus) <= set(load_buses)
    for bus, load in zip(sites.bus, sites.load, strict=True):
        assert load == net.load.index[net.load.bus == bus].min()
    if beta == 1.0:
        assert sorted(sites.bus) == load_buses


def test_placement_is_seeded(net):
    a = choose_mpv_buses(net, beta=0.5, rng=np.random.default_rng(1))
    b = choose_mpv_buses(net, beta=0.5, rng=np.random.default_rng(1))
    c = choose_mpv_buses(net, beta=0.5, rng=np.random.default_rng(2))
    assert a.equals(b) and not a.equals(c)


def test_mpv_sgens(net):
    n = load_grid("1-LV-semiurb4--2-sw")
    zones = feeder_zones(n)
    sites = choose_mpv_buses(n, beta=0.3, rng=np.random.default_rng(0))
    table = add_mpvs(n, sites, zones, gamma1_w=600.0, gamma2_wp=800.0)
    sg = n.sgen.loc[table.sgen]
    assert (sg.type == "MPV").all() and (sg.q_mvar == 0).all()
    assert sg.name.tolist() == [f"MPV {k}" for k in range(len(sites))]
    np.testing.assert_allclose(sg.sn_mva, 600e-6)
    np.testing.assert_allclose(sg.p_mw, 600e-6)  # min(gamma1, gamma2)
    assert (table.zone.to_numpy() == zones.loc[table.bus].to_numpy()).all()
    assert table.columns.tolist() == ["sgen", "bus", "load", "zone", "profile_id", "wp", "va_limit"]


@pytest.mark.parametrize("grid", ["1-LV-rural1--2-sw", "1-LV-semiurb4--2-sw"])
def test_mpv_sgens_equal_pandapower_create_sgens(grid):
    """add_mpvs reuses one sgen table per grid: it must be the table create_sgens makes.

    Scenarios with more and fewer MPVs and other gamma1/gamma2 in turn (the reused table is made
    for the first and cut to each later one); exact equality of values, dtypes, index and column
    order against pandapower's own ``create_sgens`` on a copy of the same grid.
    """
    import pandapower as pp
    import pandas as pd

    from mpvbench.simulate.grids import copy_net
    from mpvbench.simulate.mpv_profiles import w_to_mw

    base = load_grid(grid)
    zones = feeder_zones(base)
    for k, (beta, g1, g2) in enumerate(
        [(0.3, 600.0, 800.0), (1.0, 800.0, 2000.0), (0.1, 1000.0, 1200.0), (0.7, 800.0, 600.0)]
    ):
        ours, ref = copy_net(base), copy_net(base)
        sites = choose_mpv_buses(ours, beta=beta, rng=np.random.default_rng(k))
        add_mpvs(ours, sites, zones, gamma1_w=g1, gamma2_wp=g2)
        n = len(sites)
        pp.create_sgens(
            ref,
            sites.bus.to_numpy(),
            p_mw=np.full(n, w_to_mw(min(g1, g2))),
            q_mvar=np.zeros(n),
            sn_mva=np.full(n, w_to_mw(g1)),
            name=[f"MPV {i}" for i in range(n)],
            type="MPV",
        )
        pd.testing.assert_frame_equal(ours.sgen, ref.sgen, check_exact=True)
        assert list(ours.sgen.dtypes) == list(ref.sgen.dtypes)


def test_zone_profile_assignment():
    rng = np.random.default_rng(0)
    many = assign_zone_profiles([0, 1, 2], ["a", "b", "c", "d"], rng=rng)
    assert sorted(many) == [0, 1, 2] and len(set(many.values())) == 3  # distinct
    few = assign_zone_profiles([0, 1, 2, 3, 4], ["a", "b"], rng=rng)
    assert set(few.values()) <= {"a", "b"}


def test_mpv_power_clips_at_gamma1_and_zero():
    per_wp = np.array([-0.001, 0.0, 0.5, 0.9, 1.2])
    np.testing.assert_allclose(
        mpv_power_w(per_wp, gamma1_w=800.0, gamma2_wp=1000.0), [0, 0, 500, 800, 800]
    )


def test_alpha_by_hand():
    # 2 MPVs over 2 steps: (400 + 800) + (0 + 200) W = 1400 W-steps = 0.0014 MW-steps;
    # loads 0.001 + 0.002 per step -> 0.006 MW-steps; alpha = 0.0014 / 0.006
    mpv = np.array([[400e-6, 800e-6], [0.0, 200e-6]])
    load = np.array([[0.001, 0.002], [0.001, 0.002]])
    assert penetration(mpv, load) == pytest.approx(0.0014 / 0.006, rel=1e-12)


def test_gamma2_for_alpha_hits_a_reachable_target():
    per_wp = np.array([[0.2, 0.6], [0.8, 0.0]])  # W/Wp; gamma1 = 600 W
    load_e_mw = 0.003
    # by hand: at gamma2 = 1000 Wp the MPVs give 200 + 600 + 600(clipped) = 1400 W-steps,
    # alpha = 1.4e-3 / 3e-3; below 750 Wp nothing clips, alpha = 1.6 * gamma2 * 1e-6 / 3e-3
    g2, ok = gamma2_for_alpha(per_wp, gamma1_w=600.0, load_e_mw=load_e_mw, alpha_target=0.4)
    assert ok and g2 == pytest.approx(0.4 * 3e-3 / 1.6e-6, rel=1e-10)  # 750 Wp
    g2, ok = gamma2_for_alpha(per_wp, gamma1_w=600.0, load_e_mw=load_e_mw, alpha_target=1.4 / 3)
    assert ok and g2 == pytest.approx(1000.0, rel=1e-10)
    alpha = penetration(mpv_power_w(per_wp, gamma1_w=600.0, gamma2_wp=g2) * 1e-6, [[load_e_mw]])
    assert alpha == pytest.approx(1.4 / 3, rel=1e-10)


def test_gamma2_for_alpha_reports_an_unreachable_target():
    per_wp = np.array([[0.2, 0.6], [0.8, 0.0]])
    # the most the MPVs can give: 3 producing values x 600 W = 1800 W-steps -> alpha 0.6
    g2, ok = gamma2_for_alpha(per_wp, gamma1_w=600.0, load_e_mw=0.003, alpha_target=0.9)
    assert not ok and g2 == pytest.approx(600.0 / 0.2)
