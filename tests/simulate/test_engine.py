"""The batched engine against pandapower's Newton-Raphson on identical injections.

Reference: for every sampled step, the batched engine's reactive powers are written into the net and
``pandapower.runpp`` (Newton-Raphson, tolerance_mva=1e-10, lightsim2grid off) solves the same step
independently. Both solutions satisfy the power balance to 1e-10 MVA, so on LV grids (Thevenin
impedances well below 1 pu) their voltages agree to ~1e-10 pu; the asserted bounds are the
acceptance bounds of the issue (1e-6 pu, 1e-4 %-points, 1e-6 MW), four orders looser than what
we observe, so a modelling difference (a missing shunt, a wrong tap or sign) fails them at once.
"""

from __future__ import annotations

import copy
import functools
import warnings

import numpy as np
import pandapower as pp
import pytest

from mpvbench.simulate import qcontrol as qc
from mpvbench.simulate.config import QControlConfig
from mpvbench.simulate.engine import ControlledInverters, Injections, solve_timeseries

GRIDS = [f"1-LV-{g}--{c}-sw" for g in ("rural1", "semiurb5", "urban6") for c in (0, 1, 2)]
# Q(V) with the default points and with a narrow dead band: SimBench LV grids sit at 1.02-1.04 pu
# (ext_grid 1.025 pu), so the narrow band makes the droop sections act in every grid.
MODES = {
    "none": QControlConfig(mode="none"),
    "qv": QControlConfig(mode="qv"),
    "qv_narrow": QControlConfig(mode="qv", v1_pu=0.95, v2_pu=0.99, v3_pu=1.01, v4_pu=1.05),
    "cosphi_p": QControlConfig(mode="cosphi_p"),
    "fixed_cosphi": QControlConfig(mode="fixed_cosphi"),
}

VM_TOL_PU = 1e-6  # issue acceptance bound (observed ~1e-10)
LOADING_TOL_PCT = 1e-4  # issue acceptance bound, %-points (observed ~1e-7)
LOSS_TOL_MW = 1e-6  # issue acceptance bound (observed ~1e-12)
PF_TOL_MVA = 1e-10  # power flow tolerance of both engines


@functools.cache
def simbench_case(code: str):
    """SimBench net and its absolute profiles (loaded once per test session)."""
    import simbench as sb

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = sb.get_simbench_net(code)
        prof = sb.get_absolute_values(net, profiles_instead_of_study_cases=True)
    # SimBench's tap in force, set here by hand: pandapower >= 3 ignores a tap without a type
    # (tests/simulate/test_taps.py checks mpvbench's own grids against witnesses that do not
    # share pandapower's defaults)
    net.trafo["tap_changer_type"] = "Ratio"
    return net, prof


def sampled_injections(code: str, n_random: int = 1, seed: int = 0) -> Injections:
    """Steps of highest load, highest PV (with PV x3 to drive Q(V)), and random ones."""
    net, prof = simbench_case(code)
    load_p = prof[("load", "p_mw")].to_numpy()
    sgen_p = prof[("sgen", "p_mw")].to_numpy()
    rng = np.random.default_rng(seed)
    steps = [int(load_p.sum(1).argmax()), int(sgen_p.sum(1).argmax())]
    steps += [int(s) for s in rng.integers(0, len(load_p), n_random)]
    factor = np.ones((len(steps), 1))
    factor[1] = 3.0
    if len(net.storage):
        sto = prof[("storage", "p_mw")].to_numpy()[steps]
    else:
        sto = np.zeros((len(steps), 0))
    return Injections(
        load_p_mw=load_p[steps],
        load_q_mvar=prof[("load", "q_mvar")].to_numpy()[steps],
        sgen_p_mw=sgen_p[steps] * factor,
        storage_p_mw=sto,
    )


def runpp_reference(net, inj: Injections, res, t: int):
    """Solve step t with pandapower, the batched q written into the net."""
    net.load["p_mw"] = inj.load_p_mw[t]
    net.load["q_mvar"] = inj.load_q_mvar[t]
    net.sgen["p_mw"] = inj.sgen_p_mw[t]
    net.sgen["q_mvar"] = res.sgen_q_mvar[t] / net.sgen.scaling.to_numpy()
    net.storage["p_mw"] = inj.storage_p_mw[t]
    net.storage["q_mvar"] = -res.storage_q_mvar[t] / net.storage.scaling.to_numpy()
    pp.runpp(
        net,
        algorithm="nr",
        tolerance_mva=PF_TOL_MVA,
        calculate_voltage_angles=True,
        init="dc",
        lightsim2grid=False,
        max_iteration=30,
    )


def q_max_of(ctrl: ControlledInverters, net):
    sg = np.flatnonzero(ctrl.sgen_mask)
    st = np.flatnonzero(ctrl.storage_mask)
    sn = np.concatenate([ctrl.sgen_sn_mva[sg], ctrl.storage_sn_mva[st]])
    buses = np.concatenate([net.sgen.bus.to_numpy()[sg], net.storage.bus.to_numpy()[st]])
    return sg, st, sn, qc.default_q_max(sn), buses


@pytest.mark.slow
@pytest.mark.parametrize("code", GRIDS)
def test_batched_matches_pandapower_all_modes(code):
    net0, _ = simbench_case(code)
    inj = sampled_injections(code)
    ctrl = ControlledInverters.from_net(net0)
    net = copy.deepcopy(net0)
    qv_active = 0
    for name, qcfg in MODES.items():
        mode = qcfg.mode
        res = solve_timeseries(net0, inj, qcontrol=qcfg, controlled=ctrl)
        assert res.engine == "batched"
        sg, st, sn, q_max, buses = q_max_of(ctrl, net0)
        for t in range(inj.n_steps):
            runpp_reference(net, inj, res, t)
            vm_ref = net.res_bus.vm_pu.to_numpy()
            assert np.max(np.abs(res.vm_pu[t] - vm_ref)) <= VM_TOL_PU, (name, t)
            np.testing.assert_allclose(
                res.va_degree[t], net.res_bus.va_degree.to_numpy(), atol=1e-5
            )  # 1e-5 degree ~ 2e-7 rad, consistent with 1e-6 pu
            assert (
                np.max(np.abs(res.line_loading_percent[t] - net.res_line.loading_percent))
                <= LOADING_TOL_PCT
            )
            assert np.max(np.abs(res.line_pl_mw[t] - net.res_line.pl_mw)) <= LOSS_TOL_MW
            assert np.max(np.abs(res.line_i_ka[t] - net.res_line.i_ka)) <= 1e-7  # 1e-4 % of ~0.1 kA
            assert (
                np.max(np.abs(res.trafo_loading_percent[t] - net.res_trafo.loading_percent))
                <= LOADING_TOL_PCT
            )
            assert np.max(np.abs(res.trafo_pl_mw[t] - net.res_trafo.pl_mw)) <= LOSS_TOL_MW
            assert np.max(np.abs(res.ext_grid_p_mw[t] - net.res_ext_grid.p_mw)) <= LOSS_TOL_MW
            assert np.max(np.abs(res.ext_grid_q_mvar[t] - net.res_ext_grid.q_mvar)) <= LOSS_TOL_MW
            # losses = net feed-in (pandapower consistency check), independent of the solver
            q_ctrl = np.concatenate([res.sgen_q_mvar[t, sg], res.storage_q_mvar[t, st]])
            p_feed = np.concatenate([inj.sgen_p_mw[t, sg], -inj.storage_p_mw[t, st]])
            assert np.all(np.abs(q_ctrl) <= qc.capability_q_mvar(p_feed, sn) + 1e-12)
            if mode == "qv":
                # self-consistency against pandapower's own voltages at the inverter buses
                f = qc.q_of_v(
                    net.res_bus.vm_pu.loc[buses].to_numpy(),
                    v1=qcfg.v1_pu,
                    v2=qcfg.v2_pu,
                    v3=qcfg.v3_pu,
                    v4=qcfg.v4_pu,
                    q_max=q_max,
                )
                f = qc.clip_to_capability(f, p_feed, sn)
                assert np.all(np.abs(q_ctrl - f) <= 1e-6 * q_max), t
                if name == "qv_narrow":
                    qv_active += int(
                        np.sum((np.abs(q_ctrl) > 1e-9) & (np.abs(q_ctrl) < q_max - 1e-9))
                    )
            if mode == "none":
                assert np.all(q_ctrl == 0.0)
            if mode in ("cosphi_p", "fixed_cosphi"):
                assert np.all(q_ctrl <= 0.0)  # underexcited
    assert qv_active > 0, "no inverter on a Q(V) droop section in the sampled steps: test is blind"


@pytest.mark.slow
def test_qv_self_consistent_every_step_of_a_stressed_day():
    code = "1-LV-rural1--2-sw"
    net, prof = simbench_case(code)
    day = slice(96 * 170, 96 * 171)  # a June day
    inj = Injections(
        load_p_mw=prof[("load", "p_mw")].to_numpy()[day],
        load_q_mvar=prof[("load", "q_mvar")].to_numpy()[day],
        sgen_p_mw=prof[("sgen", "p_mw")].to_numpy()[day] * 3.0,
        storage_p_mw=prof[("storage", "p_mw")].to_numpy()[day],
    )
    ctrl = ControlledInverters.from_net(net)
    qcfg = QControlConfig(mode="qv")
    res = solve_timeseries(net, inj, qcontrol=qcfg, controlled=ctrl)
    sg, st, sn, q_max, buses = q_max_of(ctrl, net)
    pos = net.bus.index.get_indexer(buses)
    q = np.concatenate([res.sgen_q_mvar[:, sg], res.storage_q_mvar[:, st]], axis=1)
    p_feed = np.concatenate([inj.sgen_p_mw[:, sg], -inj.storage_p_mw[:, st]], axis=1)
    f = qc.q_of_v(res.vm_pu[:, pos], v1=0.93, v2=0.97, v3=1.03, v4=1.07, q_max=q_max)
    f = qc.clip_to_capability(f, p_feed, sn)
    assert np.all(np.abs(q - f) <= 1e-6 * q_max)
    assert np.all(np.abs(q) <= qc.capability_q_mvar(p_feed, sn) + 1e-12)
    on_droop = (np.abs(q) > 1e-9) & (np.abs(q) < q_max - 1e-9)
    assert on_droop.sum() > 20  # the day exercises the droop section, not only the dead band
    assert res.vm_pu.max() > 1.03


@pytest.mark.slow
def test_qv_matches_pandapower_dercontroller():
    from pandapower.control import DERController
    from pandapower.control.controller.DERController import QModelQVCurve, QVCurve

    code = "1-LV-rural1--1-sw"
    net0, prof = simbench_case(code)
    # the tap at -2 instead of SimBench's +1 lifts the feeder by three steps (7.5 %), so that the
    # inverters leave Q(V)'s dead band on these steps
    net0 = copy.deepcopy(net0)
    net0.trafo["tap_pos"] = -2.0
    steps = [96 * 170 + 48, 96 * 171 + 50, 96 * 172 + 46]
    inj = Injections(
        load_p_mw=prof[("load", "p_mw")].to_numpy()[steps],
        load_q_mvar=prof[("load", "q_mvar")].to_numpy()[steps],
        # PV x3 to drive Q(V), but at most the rating: DERController would curtail p above sn
        sgen_p_mw=np.minimum(
            prof[("sgen", "p_mw")].to_numpy()[steps] * 3.0, 0.98 * net0.sgen.sn_mva.to_numpy()
        ),
        storage_p_mw=np.zeros((len(steps), len(net0.storage))),
    )
    # DERController clips p at >= 0 and writes q in the element's own sign convention: compare on
    # the PV sgens (storages idle and uncontrolled)
    ctrl = ControlledInverters.from_net(net0)
    ctrl.storage_mask[:] = False
    qcfg = QControlConfig(mode="qv")
    res = solve_timeseries(net0, inj, qcontrol=qcfg, controlled=ctrl)
    sg = np.flatnonzero(ctrl.sgen_mask)
    sn = net0.sgen.sn_mva.to_numpy()[sg]
    q_max_pu = qc.default_q_max(sn) / sn
    for t in range(len(steps)):
        net = copy.deepcopy(net0)
        net.load["p_mw"] = inj.load_p_mw[t]
        net.load["q_mvar"] = inj.load_q_mvar[t]
        net.sgen["p_mw"] = inj.sgen_p_mw[t]
        net.sgen["q_mvar"] = 0.0
        net.storage["p_mw"] = 0.0
        net.storage["q_mvar"] = 0.0
        for i, el in enumerate(sg):
            qm = float(q_max_pu[i])
            curve = QVCurve(
                vm_points_pu=(0.0, 0.93, 0.97, 1.03, 1.07, 2.0),
                q_points_pu=(qm, qm, 0.0, 0.0, -qm, -qm),
            )
            DERController(
                net,
                element_index=[int(net.sgen.index[el])],
                q_model=QModelQVCurve(curve),
                saturate_sn_mva=float(sn[i]),
                q_prio=False,  # reduce q first: eq. (3)
                max_q_error=1e-10,
                max_p_error=1e-10,
            )
        pp.runpp(
            net,
            run_control=True,
            max_iter=500,
            tolerance_mva=PF_TOL_MVA,
            calculate_voltage_angles=True,
            lightsim2grid=False,
        )
        assert np.max(np.abs(res.vm_pu[t] - net.res_bus.vm_pu.to_numpy())) <= VM_TOL_PU
        # DERController (PQController.is_converged) stops on np.allclose(target, q,
        # atol=max_q_error) whose default rtol=1e-5 dominates: each of its q is only exact to
        # 1e-5 |q|, and through the voltages every inverter sees the errors of all the others
        q_pp = net.res_sgen.q_mvar.to_numpy()[sg]
        q_tol = 2e-5 * np.abs(q_pp).max() + 1e-9
        assert np.all(np.abs(res.sgen_q_mvar[t, sg] - q_pp) <= q_tol)
        assert np.abs(q_pp).max() > 1e-4  # Q(V) actually acted


@pytest.mark.slow
def test_out_of_service_elements_and_isolated_buses_like_pandapower():
    code = "1-LV-semiurb5--2-sw"
    net0, _ = simbench_case(code)
    net0 = copy.deepcopy(net0)
    inj = sampled_injections(code)
    # a leaf line out of service isolates its end bus (pandapower: NaN), an sgen and a storage off
    leaf = net0.line.index[np.isin(net0.line.to_bus, net0.load.bus)][-1]
    net0.line.loc[leaf, "in_service"] = False
    net0.sgen.loc[net0.sgen.index[0], "in_service"] = False
    net0.storage.loc[net0.storage.index[-1], "in_service"] = False
    ctrl = ControlledInverters.from_net(net0)
    res = solve_timeseries(net0, inj, qcontrol=QControlConfig(mode="qv"), controlled=ctrl)
    assert res.sgen_q_mvar[:, 0].tolist() == [0.0] * inj.n_steps
    net = copy.deepcopy(net0)
    for t in range(inj.n_steps):
        runpp_reference(net, inj, res, t)
        vm_ref = net.res_bus.vm_pu.to_numpy()
        assert np.array_equal(np.isnan(res.vm_pu[t]), np.isnan(vm_ref))
        assert np.isnan(vm_ref).any()  # the isolated bus
        assert np.nanmax(np.abs(res.vm_pu[t] - vm_ref)) <= VM_TOL_PU
        assert (
            np.max(np.abs(res.line_loading_percent[t] - net.res_line.loading_percent))
            <= LOADING_TOL_PCT
        )
        assert np.max(np.abs(res.line_pl_mw[t] - net.res_line.pl_mw)) <= LOSS_TOL_MW
        assert np.max(np.abs(res.ext_grid_p_mw[t] - net.res_ext_grid.p_mw)) <= LOSS_TOL_MW
