"""Q(V) converges on every valid curve: a sweep of widths and slopes on three SimBench grids.

Each curve is one that :class:`QControlConfig` accepts, from the default (0.93/0.97/1.03/1.07 pu)
to a droop only 1 mV wide, a curve without dead band, and curves whose droop sits exactly at the
grid's voltage (ext_grid 1.025 pu), with ``q_max`` from the rating and at the largest value
validation allows (``q_max_pu = 1``). Every step of both engines is checked against the curve:

- at the engine's own voltages, ``|q - f(|V|)| <= 1e-6 q_max`` (both engines stop at
  ``|q - f| < 1e-9 s`` or tighter, ``q_max >= 0.31 s``: the bound has three orders of margin);
- at the voltages of an independent ``pandapower.runpp`` (Newton-Raphson, tolerance 1e-10 MVA) of
  the step with the engine's q written in: voltages within 1e-6 pu (the acceptance bound; we see
  ~1e-10) and q within ``1e-6 q_max + slope * 1e-9 pu`` of the curve there (the voltage difference
  between two solutions to 1e-10 MVA is ~1e-10 pu, times the curve's slope);
- the batched and the runpp engine agree within 1e-6 pu.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mpvbench.errors import PowerFlowNotConverged
from mpvbench.simulate import qcontrol as qc
from mpvbench.simulate.config import QControlConfig
from mpvbench.simulate.engine import ControlledInverters, Injections, solve_timeseries
from tests.simulate.test_engine import q_max_of, runpp_reference, simbench_case

GRIDS = ["1-LV-rural1--2-sw", "1-LV-semiurb5--2-sw", "1-LV-urban6--2-sw"]
CURVES = {
    "default": (0.93, 0.97, 1.03, 1.07),
    "narrow_droop": (0.93, 0.97, 1.03, 1.05),  # the curve of the issue
    "steep": (0.93, 0.97, 1.03, 1.035),
    "at_grid_voltage": (0.93, 0.97, 1.025, 1.026),
    "no_dead_band": (0.999, 1.0, 1.0, 1.001),
    "shallow": (0.5, 1.0, 1.0, 1.5),
}
Q_MAX = {"rating": None, "full": 1.0}
VM_TOL_PU = 1e-6


def stressed_steps(code: str) -> tuple[object, Injections]:
    """Four steps: June noon with PV x1 and x3, a winter evening peak, a random step."""
    net, prof = simbench_case(code)
    noon = 96 * 170 + 48
    load_p = prof[("load", "p_mw")].to_numpy()
    steps = [noon, noon, int(load_p.sum(1).argmax()), 96 * 100 + 30]
    factor = np.array([1.0, 3.0, 1.0, 2.0])[:, None]
    sto = (
        prof[("storage", "p_mw")].to_numpy()[steps]
        if len(net.storage)
        else np.zeros((len(steps), 0))
    )
    inj = Injections(
        load_p_mw=load_p[steps],
        load_q_mvar=prof[("load", "q_mvar")].to_numpy()[steps],
        sgen_p_mw=prof[("sgen", "p_mw")].to_numpy()[steps] * factor,
        storage_p_mw=sto,
    )
    return net, inj


def curve_q(vm, qcfg, q_max, p_feed, sn):
    f = qc.q_of_v(vm, v1=qcfg.v1_pu, v2=qcfg.v2_pu, v3=qcfg.v3_pu, v4=qcfg.v4_pu, q_max=q_max)
    return qc.clip_to_capability(f, p_feed, sn)


def steepest(qcfg, q_max):
    return float(np.max(q_max)) / min(qcfg.v2_pu - qcfg.v1_pu, qcfg.v4_pu - qcfg.v3_pu)


@pytest.mark.slow
@pytest.mark.parametrize("code", GRIDS)
def test_batched_engine_converges_on_every_curve(code):
    net0, inj = stressed_steps(code)
    ctrl = ControlledInverters.from_net(net0)
    sg, st, sn, _, buses = q_max_of(ctrl, net0)
    pos = net0.bus.index.get_indexer(buses)
    net = copy.deepcopy(net0)
    on_droop = 0
    for (cname, pts), (qname, qmax_pu) in ((c, q) for c in CURVES.items() for q in Q_MAX.items()):
        qcfg = QControlConfig(
            mode="qv", v1_pu=pts[0], v2_pu=pts[1], v3_pu=pts[2], v4_pu=pts[3], q_max_pu=qmax_pu
        )
        q_max = qc.default_q_max(sn) if qmax_pu is None else qmax_pu * sn
        res = solve_timeseries(net0, inj, qcontrol=qcfg, controlled=ctrl)
        q = np.concatenate([res.sgen_q_mvar[:, sg], res.storage_q_mvar[:, st]], axis=1)
        p_feed = np.concatenate([inj.sgen_p_mw[:, sg], -inj.storage_p_mw[:, st]], axis=1)
        f = curve_q(res.vm_pu[:, pos], qcfg, q_max, p_feed, sn)
        assert np.all(np.abs(q - f) <= 1e-6 * q_max), (cname, qname)
        slope_tol = steepest(qcfg, q_max) * 1e-9
        for t in range(inj.n_steps):
            runpp_reference(net, inj, res, t)
            vm_ref = net.res_bus.vm_pu.to_numpy()
            assert np.max(np.abs(res.vm_pu[t] - vm_ref)) <= VM_TOL_PU, (cname, qname, t)
            f_ref = curve_q(vm_ref[pos], qcfg, q_max, p_feed[t], sn)
            assert np.all(np.abs(q[t] - f_ref) <= 1e-6 * q_max + slope_tol), (cname, qname, t)
        on_droop += int(np.sum((np.abs(q) > 1e-9) & (np.abs(q) < q_max - 1e-9)))
    assert on_droop > 10, "no inverter on a droop section: the sweep does not test convergence"


@pytest.mark.slow
@pytest.mark.parametrize("code", GRIDS)
def test_runpp_engine_converges_and_agrees_on_the_hard_curves(code):
    net0, inj = stressed_steps(code)
    sub = Injections(
        *(getattr(inj, f)[1:3] for f in ("load_p_mw", "load_q_mvar", "sgen_p_mw", "storage_p_mw"))
    )
    ctrl = ControlledInverters.from_net(net0)
    sg, st, sn, _, buses = q_max_of(ctrl, net0)
    pos = net0.bus.index.get_indexer(buses)
    for cname in ("narrow_droop", "steep", "at_grid_voltage"):
        pts = CURVES[cname]
        qcfg = QControlConfig(mode="qv", v1_pu=pts[0], v2_pu=pts[1], v3_pu=pts[2], v4_pu=pts[3])
        fast = solve_timeseries(net0, sub, qcontrol=qcfg, controlled=ctrl)
        ref = solve_timeseries(net0, sub, qcontrol=qcfg, controlled=ctrl, engine="runpp")
        assert np.nanmax(np.abs(fast.vm_pu - ref.vm_pu)) <= VM_TOL_PU, cname
        q_max = qc.default_q_max(sn)
        q = np.concatenate([ref.sgen_q_mvar[:, sg], ref.storage_q_mvar[:, st]], axis=1)
        p_feed = np.concatenate([sub.sgen_p_mw[:, sg], -sub.storage_p_mw[:, st]], axis=1)
        f = curve_q(ref.vm_pu[:, pos], qcfg, q_max, p_feed, sn)
        assert np.all(np.abs(q - f) <= 1e-6 * q_max), cname


def test_a_step_without_solution_names_inverters_and_voltages():
    net, inj = stressed_steps("1-LV-rural1--2-sw")
    load = inj.load_p_mw.copy()
    load[1, :] = 5.0  # 5 MW at every house of a 160 kVA grid: the power flow has no solution
    bad = Injections(load, inj.load_q_mvar, inj.sgen_p_mw, inj.storage_p_mw)
    ctrl = ControlledInverters.from_net(net)
    with pytest.raises(PowerFlowNotConverged, match=r"step 1") as info:
        solve_timeseries(net, bad, qcontrol=QControlConfig(mode="qv"), controlled=ctrl)
    message = str(info.value)
    assert "inverters furthest from their Q(V) curve" in message
    assert "at bus" in message and "pu" in message


def _gauss_seidel_reference(a, k, vm, q_max, cap, v, sweeps=20_000):
    """Plain nonlinear Gauss-Seidel on ``q_c = f_c(a_c + sum_j k_cj q_j / vm_j)`` (numpy)."""
    v1, v2, v3, v4 = v
    q = np.zeros(len(a))
    for _ in range(sweeps):
        old = q.copy()
        for c in range(len(a)):
            b = a[c] + k[c] @ (q / vm) - k[c, c] * q[c] / vm[c]
            kc, qm, lim = k[c, c] / vm[c], q_max[c], min(q_max[c], cap[c])
            if b < v2:
                q[c] = min(qm * (v2 - b) / ((v2 - v1) + kc * qm), lim)
            elif b > v3:
                q[c] = max(-qm * (b - v3) / ((v4 - v3) + kc * qm), -lim)
            else:
                q[c] = 0.0
        if np.max(np.abs(q - old)) < 1e-16:
            break
    return q


@pytest.mark.parametrize("curve", list(CURVES))
def test_qv_model_solve_matches_plain_gauss_seidel(curve):
    """The inner Q(V) solve (direct solves on the sections Gauss-Seidel finds) gives the unique
    solution of the model, the one plain Gauss-Seidel reaches, on coupled random instances.

    Instances: 12 inverters on one feeder, sensitivity ``K_ij = x * min(i, j)`` (the shared
    impedance of a radial line, symmetric positive definite) from weak to strong coupling,
    voltages around the curve, some inverters at their capability limit. Every q satisfies its
    own curve given the others (the model's defining equation) within 1e-12 pu, and agrees with
    the reference within 1e-10 pu (both stop at changes below 1e-13 to 1e-16 pu; the reference's
    linear convergence leaves it within ~1e-12 of the solution).
    """
    from mpvbench.simulate._batched import solve_qv_model

    v = CURVES[curve]
    rng = np.random.default_rng(7)
    n = 12
    idx = np.arange(1, n + 1)
    for x in (1e-4, 1e-3, 1e-2, 5e-2):
        k = x * np.minimum.outer(idx, idx).astype(float)
        vm = rng.uniform(0.97, 1.08, n)
        a = rng.uniform(v[0] - 0.02, v[3] + 0.02, n)
        q_max = rng.uniform(0.002, 0.01, n)
        cap = np.where(rng.random(n) < 0.3, 0.5 * q_max, 10.0)
        q = np.zeros(n)
        sweeps = solve_qv_model(a, k, vm, q, q_max, cap, *v, 1e-13, 10_000)
        assert sweeps < 10_000
        for c in range(n):
            b = a[c] + k[c] @ (q / vm)  # the voltage inverter c sees, its own q included
            target = qc.q_of_v(b, v1=v[0], v2=v[1], v3=v[2], v4=v[3], q_max=q_max[c])
            assert abs(q[c] - np.clip(target, -cap[c], cap[c])) < 1e-12
        ref = _gauss_seidel_reference(a, k, vm, q_max, cap, v)
        np.testing.assert_allclose(q, ref, atol=1e-10, rtol=0)
