"""Benchmark of the simulation engine against the pandapower time-series workflow.

Scenario: 1-LV-rural1--2-sw, beta = 100 % (one MPV per load), strategy PV-BES-2, Q(V) after
VDE-AR-N 4105 on the PV and BES inverters. Built once with ``build_scenario`` and solved

1. by mpvbench (``solve_timeseries``, batched engine) for 96 and 960 steps;
2. as a researcher would with pandapower: ``run_timeseries`` with ``ConstControl`` feeding the same
   per-step powers from a ``DFData`` source and ``DERController`` Q(V) with the same curve and the
   capability limit of eq. (3) (``saturate_sn_mva`` = rating, ``q_prio=False``) on the controlled
   inverters — the baselines are slow, so they run on the first 96 steps only and are reported per
   step;
3. plain ``run_timeseries`` with ``ConstControl`` and no Q control (second baseline), compared
   with mpvbench without Q control.

Then the study machinery around the engine, measured in the same run:

4. a sweep of 16 scenarios x 960 steps through ``run_study`` (build, dispatch, power flow,
   metrics, writing: everything a study does per scenario), reported per scenario-step beside the
   two baselines' per-step cost, with the split of a scenario's time over its phases;
5. with ``--case1``: the paper's case 1 (132 scenarios x 9600 steps, metrics only) on two
   workers, wall time;
6. one full year (35 136 steps) on 1-LV-semiurb5--2-sw with all outputs, in a child process
   whose peak RSS is reported (target < 1.5 GB).

Finally one full year (35 136 steps) of a Q(V) scenario on 1-LV-semiurb5--2-sw, timed end to end.

Run: ``.venv/bin/python benchmarks/bench_simulate.py`` (``--quick`` runs the baselines on 24 steps
and skips the year). Trap avoided: an OutputWriter that logs only res_bus/res_line makes
run_timeseries take a fast path that never updates ``net.res_bus``, so DERController would read
stale voltages; we log ``res_sgen.q_mvar`` and ``res_storage.q_mvar`` too and check the
baseline's q against the curve before trusting its timing.
"""

from __future__ import annotations

import argparse
import copy
import platform
import resource
import time
import tracemalloc
import warnings

import numpy as np
import pandas as pd

warnings.filterwarnings("ignore")


def build(grid: str, n_steps: int, start: str):
    from mpvbench.simulate.config import QControlConfig, ScenarioConfig
    from mpvbench.simulate.scenario import build_scenario

    cfg = ScenarioConfig(
        scenario_id=f"bench-{grid}-{n_steps}",
        grid=grid,
        start=start,
        n_steps=n_steps,
        beta=1.0,
        strategy="PV-BES-2",
        qcontrol=QControlConfig(mode="qv"),
        seed=0,
    )
    return build_scenario(cfg)


def solve(sc, qcfg=None, *, cold: bool = False):
    import mpvbench.simulate._batched as bt
    from mpvbench.simulate.engine import solve_timeseries

    if cold:
        bt._STRUCTURE_CACHE.clear()
    return solve_timeseries(
        sc.net,
        sc.injections,
        qcontrol=qcfg or sc.config.qcontrol,
        controlled=sc.controlled,
        scenario_id=sc.config.scenario_id,
    )


def time_mpvbench(sc, n_repeat: int = 5):
    """(cold seconds, warm seconds, result): cold = model built from the net, warm = model cached."""
    t0 = time.perf_counter()
    res = solve(sc, cold=True)
    cold = time.perf_counter() - t0
    warm = np.inf
    for _ in range(n_repeat):
        t0 = time.perf_counter()
        solve(sc)
        warm = min(warm, time.perf_counter() - t0)
    return cold, warm, res


def _storage_der_class():
    from pandapower.control import DERController

    class StorageDERController(DERController):
        """DERController for pandapower storages.

        pandapower storages use the load convention (p > 0 charging, q > 0 absorbing) while
        DERController assumes a generator and clips p < 0 to 0; this subclass keeps p as the
        ConstControl wrote it and applies the (generator-convention) curve with the sign flipped,
        clipped to eq. (3).
        """

        def _determine_target_powers(self, net):
            vm_pu = net.res_bus.loc[self.bus, "vm_pu"].to_numpy(float)
            p_load = net.storage.loc[self.element_index, "p_mw"].to_numpy(float)
            sn = np.asarray(self.sn_mva, dtype=float)
            q_gen_pu = np.asarray(self.q_model.step(vm_pu=vm_pu, p_pu=-p_load / sn), dtype=float)
            cap_pu = np.sqrt(np.maximum(sn**2 - p_load**2, 0.0)) / sn
            q_load = -np.clip(q_gen_pu, -cap_pu, cap_pu) * sn
            q_now = np.asarray(self.q_mvar, dtype=float)
            self.target_p_mw = p_load
            self.target_q_mvar = q_now + (q_load - q_now) / self.damping_coef

    return StorageDERController


def baseline(sc, n_steps: int, *, with_q: bool, max_q_error: float | None = None):
    """pandapower run_timeseries on the first n_steps; returns (seconds, vm, sgen q, storage q).

    ``max_q_error=None`` keeps DERController's default convergence limits (1e-6 Mvar, as a
    researcher would run it); a smaller value tightens them for the accuracy comparison.
    """
    import pandapower as pp
    from pandapower.control import ConstControl, DERController
    from pandapower.control.controller.DERController import QModelQVCurve, QVCurve
    from pandapower.timeseries import DFData, OutputWriter, run_timeseries

    from mpvbench.simulate import qcontrol as qc

    net = copy.deepcopy(sc.net)
    net.controller = net.controller.iloc[0:0]
    inj = sc.injections
    cols = {}
    for table, name, arr in (
        ("load", "p_mw", inj.load_p_mw),
        ("load", "q_mvar", inj.load_q_mvar),
        ("sgen", "p_mw", inj.sgen_p_mw),
        ("storage", "p_mw", inj.storage_p_mw),
    ):
        for j in range(arr.shape[1]):
            cols[f"{table}_{name}_{j}"] = arr[:n_steps, j]
    ds = DFData(pd.DataFrame(cols))
    ctrl_sg = np.flatnonzero(sc.controlled.sgen_mask) if with_q else np.zeros(0, int)
    free_sg = np.setdiff1d(np.arange(len(net.sgen)), ctrl_sg)
    for table, name, idx in (
        ("load", "p_mw", np.arange(len(net.load))),
        ("load", "q_mvar", np.arange(len(net.load))),
        ("sgen", "p_mw", free_sg),
        ("storage", "p_mw", np.arange(len(net.storage))),
    ):
        if len(idx):
            ConstControl(
                net,
                element=table,
                variable=name,
                element_index=net[table].index[idx],
                data_source=ds,
                profile_name=[f"{table}_{name}_{j}" for j in idx],
            )
    qcfg = sc.config.qcontrol
    if with_q:
        net.sgen["q_mvar"] = 0.0
        net.storage["q_mvar"] = 0.0

        def curve(qm):
            return QModelQVCurve(
                QVCurve(
                    vm_points_pu=(0.0, qcfg.v1_pu, qcfg.v2_pu, qcfg.v3_pu, qcfg.v4_pu, 2.0),
                    q_points_pu=(qm, qm, 0.0, 0.0, -qm, -qm),
                )
            )

        tol = (
            {} if max_q_error is None else {"max_q_error": max_q_error, "max_p_error": max_q_error}
        )
        # one controller per VDE-AR-N 4105 capability class (q_max / sn = 0.3122 or 0.4359)
        sn = sc.controlled.sgen_sn_mva
        qm_pu = qc.default_q_max(sn) / sn
        for qm in np.unique(np.round(qm_pu[ctrl_sg], 12)):
            idx = ctrl_sg[np.isclose(qm_pu[ctrl_sg], qm)]
            DERController(
                net,
                element_index=net.sgen.index[idx],
                q_model=curve(float(qm)),
                saturate_sn_mva=sn[idx],
                q_prio=False,
                data_source=ds,
                p_profile=[f"sgen_p_mw_{j}" for j in idx],
                **tol,
            )
        st = np.flatnonzero(sc.controlled.storage_mask)
        if len(st):
            sn_st = sc.controlled.storage_sn_mva
            qm_st = qc.default_q_max(sn_st) / sn_st
            storage_der = _storage_der_class()
            for qm in np.unique(np.round(qm_st[st], 12)):
                idx = st[np.isclose(qm_st[st], qm)]
                storage_der(
                    net,
                    element="storage",
                    element_index=net.storage.index[idx],
                    q_model=curve(float(qm)),
                    **tol,
                )
    ow = OutputWriter(
        net,
        time_steps=range(n_steps),
        output_path=None,
        log_variables=[("res_bus", "vm_pu"), ("res_sgen", "q_mvar"), ("res_storage", "q_mvar")],
    )
    pp.runpp(net, lightsim2grid=False)  # warm pandapower's own numba code outside the timing
    t0 = time.perf_counter()
    run_timeseries(
        net,
        time_steps=range(n_steps),
        verbose=False,
        calculate_voltage_angles=True,
        lightsim2grid=False,
        numba=True,
    )
    seconds = time.perf_counter() - t0
    vm = ow.output["res_bus.vm_pu"].to_numpy()
    q_sg = ow.output["res_sgen.q_mvar"].to_numpy()
    q_st = -ow.output["res_storage.q_mvar"].to_numpy()  # to generator convention
    return seconds, vm, q_sg, q_st


def curve_error(sc, vm, q_sg, q_st):
    """Largest |q - f(v)| / q_max of the baseline's logged q against the curve at its voltages."""
    from mpvbench.simulate import qcontrol as qc

    qcfg = sc.config.qcontrol
    ctrl = sc.controlled
    n = vm.shape[0]
    sg = np.flatnonzero(ctrl.sgen_mask)
    st = np.flatnonzero(ctrl.storage_mask)
    sn = np.concatenate([ctrl.sgen_sn_mva[sg], ctrl.storage_sn_mva[st]])
    buses = np.concatenate([sc.net.sgen.bus.to_numpy()[sg], sc.net.storage.bus.to_numpy()[st]])
    pos = sc.net.bus.index.get_indexer(buses)
    p = np.concatenate(
        [sc.injections.sgen_p_mw[:n, sg], -sc.injections.storage_p_mw[:n, st]], axis=1
    )
    q_max = qc.default_q_max(sn)
    f = qc.q_of_v(
        vm[:, pos], v1=qcfg.v1_pu, v2=qcfg.v2_pu, v3=qcfg.v3_pu, v4=qcfg.v4_pu, q_max=q_max
    )
    f = qc.clip_to_capability(f, p, sn)
    q = np.concatenate([q_sg[:, sg], q_st[:, st]], axis=1)
    return float(np.max(np.abs(q - f) / q_max)), float(np.abs(q).max())


PHASES = ("build", "dispatch", "power_flow", "metrics", "writing")


def sweep_section(der_s_per_step: float, cc_s_per_step: float) -> None:
    """16 x 960 through run_study, per scenario-step against the baselines' per-step cost."""
    import tempfile

    from mpvbench.simulate.config import QControlConfig, ScenarioConfig, StudyConfig
    from mpvbench.simulate.study import run_study

    base = ScenarioConfig(
        scenario_id="base",
        grid="1-LV-rural1--2-sw",
        start="2016-06-01",
        n_steps=960,
        strategy="PV-BES-2",
        qcontrol=QControlConfig(mode="qv"),
    )
    study = StudyConfig(
        name="bench-sweep",
        base=base,
        sweep={"beta": [0.25, 0.5, 0.75, 1.0], "gamma1_w": [600.0, 800.0, 1000.0, 1200.0]},
        outputs="metrics",
    )
    for outputs in ("metrics", "all"):
        seconds = []
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_study(
                study,
                out=f"{tmp}/res",
                outputs=outputs,
                progress=lambda o, acc=seconds: acc.append(o.seconds),
            )
            wall = time.perf_counter() - t0
        n = study.n_scenarios * base.n_steps
        per = wall / n
        split = {k: np.mean([s.get(k, 0.0) for s in seconds]) for k in PHASES}
        print(
            f"\n== sweep {study.n_scenarios} scenarios x {base.n_steps} steps, outputs={outputs!r}, "
            f"1 worker: {wall:.2f} s = {per * 1e3:.4f} ms per scenario-step"
        )
        print(
            f"ratio per scenario-step: DERController run_timeseries {der_s_per_step / per:,.0f}x, "
            f"ConstControl run_timeseries {cc_s_per_step / per:,.0f}x "
            "(baselines: power flow loop only, measured above in this run)"
        )
        total = sum(split.values())
        print(
            "split of a scenario's time [ms]: "
            + ", ".join(f"{k} {split[k] * 1e3:.1f}" for k in PHASES)
            + f" (sum {total * 1e3:.1f}; rest of the {wall / study.n_scenarios * 1e3:.1f} ms "
            "per scenario: folder set-up, manifest, final merge)"
        )


def case1_section() -> None:
    import tempfile

    from mpvbench.simulate.cases import case_study
    from mpvbench.simulate.study import run_study

    study = case_study(1)
    done = []  # (seconds since the start, phase seconds) per finished scenario
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_study(
            study,
            out=f"{tmp}/case1",
            workers=2,
            progress=lambda o: done.append((time.perf_counter() - t0, o.seconds)),
        )
        wall = time.perf_counter() - t0
    print(
        f"\n== case 1 ({study.n_scenarios} scenarios x {study.base.n_steps} steps, metrics, "
        f"2 workers): {wall:.1f} s wall (target < 60 s)"
    )
    split = {k: np.median([s.get(k, 0.0) for _, s in done]) for k in PHASES}
    print(
        f"start-up (study set-up, grid read, workers started) until the first scenario was done: "
        f"{done[0][0]:.1f} s; last scenario done at {done[-1][0]:.1f} s"
    )
    print(
        "median split of a scenario's time in a worker [ms]: "
        + ", ".join(f"{k} {split[k] * 1e3:.1f}" for k in PHASES)
        + f" (sum {sum(split.values()) * 1e3:.1f})"
    )


_YEAR_CHILD = """
import resource, sys, time, warnings
warnings.filterwarnings("ignore")
from mpvbench.simulate.config import QControlConfig, ScenarioConfig, StudyConfig
from mpvbench.simulate.study import run_study
base = ScenarioConfig(scenario_id="base", grid="1-LV-semiurb5--2-sw", start="2015-12-31 23:00",
                      n_steps=35136, strategy="PV-BES-2", qcontrol=QControlConfig(mode="qv"))
t0 = time.perf_counter()
run_study(StudyConfig(name="year", base=base, outputs="all"), out=sys.argv[1], progress=False)
print(time.perf_counter() - t0)
"""


def year_rss_section() -> None:
    import os
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        done = subprocess.run(
            [sys.executable, "-c", _YEAR_CHILD, f"{tmp}/year"],
            capture_output=True,
            text=True,
            check=True,
        )
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(tmp) for f in fs)
    print(
        f"\n== full year 1-LV-semiurb5--2-sw, 35136 steps, outputs='all', one study in a child "
        f"process: {float(done.stdout.strip().splitlines()[-1]):.1f} s, peak RSS "
        f"{rss / 1024:.0f} MiB (target < 1536 MiB; children's maximum, before {before / 1024:.0f} "
        f"MiB), results folder {size / 2**20:.0f} MiB"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="baselines on 24 steps, no full year")
    ap.add_argument("--baseline-steps", type=int, default=96)
    ap.add_argument(
        "--case1", action="store_true", help="also time the paper's case 1 (minutes on 2 cores)"
    )
    args = ap.parse_args()
    n_base = 24 if args.quick else args.baseline_steps

    import numba
    import pandapower

    from mpvbench.simulate import engine

    try:
        import lightsim2grid  # noqa: F401

        ls2g = "installed (not used: lightsim2grid=False everywhere)"
    except ImportError:
        ls2g = "not installed (lightsim2grid=False everywhere)"
    print("== backend")
    print(
        f"python {platform.python_version()}, pandapower {pandapower.__version__}, numba {numba.__version__} "
        f"({numba.get_num_threads()} threads), lightsim2grid {ls2g}"
    )
    print(f"mpvbench engine 'batched' (numba kernel); pandapower runpp {engine.BACKEND}")

    grid = "1-LV-rural1--2-sw"
    t0 = time.perf_counter()
    sc960 = build(grid, 960, "2016-06-01")
    sc96 = build(grid, 96, "2016-06-01")
    print(
        f"\n== scenario {grid}, beta=1, PV-BES-2, Q(V): built in {time.perf_counter() - t0:.1f} s"
    )
    print(
        f"{len(sc96.net.bus)} buses, {len(sc96.net.sgen)} sgens ({int(sc96.controlled.sgen_mask.sum())} "
        f"Q-controlled PV), {len(sc96.net.storage)} BES"
    )

    t0 = time.perf_counter()
    solve(sc96, cold=True)  # JIT compile (or load numba's on-disk cache)
    print(f"first call (numba compile or cache load): {time.perf_counter() - t0:.2f} s")

    rows = {}
    for sc in (sc96, sc960):
        n = sc.injections.n_steps
        cold, warm, res = time_mpvbench(sc)
        rows[n] = (cold, warm, res)
        print(
            f"mpvbench {n:4d} steps: cold {cold * 1e3:8.1f} ms = {cold / n * 1e3:.4f} ms/step; "
            f"warm (model cached) {warm * 1e3:8.1f} ms = {warm / n * 1e3:.4f} ms/step; "
            f"iterations mean {res.iterations.mean():.2f} max {res.iterations.max()}"
        )

    print(f"\n== pandapower baselines on the first {n_base} steps (slow; figures per step)")
    sec_der, vm_der, q_sg, q_st = baseline(sc96, n_base, with_q=True)
    err, qabs = curve_error(sc96, vm_der, q_sg, q_st)
    print(
        f"run_timeseries + ConstControl + DERController Q(V): {sec_der:.2f} s = "
        f"{sec_der / n_base * 1e3:.2f} ms/step; baseline q vs curve at its own voltages: "
        f"max |q - f(v)| = {err:.2e} q_max (max |q| = {qabs * 1e3:.2f} kvar)"
    )
    if qabs < 1e-6 or err > 1e-3:
        print(
            "WARNING: the DERController baseline does not follow the curve; its timing is not valid"
        )
    res96 = rows[96][2]
    dvm = np.nanmax(np.abs(res96.vm_pu[:n_base] - vm_der))
    print(
        f"max |dvm| mpvbench vs DERController run (its default max_q_error 1e-6 Mvar): {dvm:.2e} pu"
    )
    sec_t, vm_t, q_sg_t, q_st_t = baseline(sc96, n_base, with_q=True, max_q_error=1e-9)
    err_t, _ = curve_error(sc96, vm_t, q_sg_t, q_st_t)
    dvm_t = np.nanmax(np.abs(res96.vm_pu[:n_base] - vm_t))
    print(
        f"same with DERController max_q_error=1e-9 Mvar: {sec_t / n_base * 1e3:.2f} ms/step, "
        f"max |q - f(v)| = {err_t:.2e} q_max, max |dvm| vs mpvbench {dvm_t:.2e} pu"
    )

    sec_cc, vm_cc, _, _ = baseline(sc96, n_base, with_q=False)
    from mpvbench.simulate.config import QControlConfig

    res_none = solve(sc96, QControlConfig(mode="none"))
    dvm_cc = np.nanmax(np.abs(res_none.vm_pu[:n_base] - vm_cc))
    print(
        f"run_timeseries + ConstControl, no Q control:       {sec_cc:.2f} s = "
        f"{sec_cc / n_base * 1e3:.2f} ms/step; max |dvm| vs mpvbench (no Q): {dvm_cc:.2e} pu"
    )

    print("\n== ratios (baseline ms/step / mpvbench ms/step)")
    for n, (cold, warm, _) in rows.items():
        for label, sec in (("DERController", sec_der), ("ConstControl", sec_cc)):
            base_ms = sec / n_base * 1e3
            print(
                f"{label:14s} vs mpvbench {n:4d} steps: cold {base_ms / (cold / n * 1e3):8.0f}x, "
                f"warm {base_ms / (warm / n * 1e3):8.0f}x"
            )

    sweep_section(sec_der / n_base, sec_cc / n_base)
    if args.case1:
        case1_section()
    if not args.quick:
        year_rss_section()

    tracemalloc.start()
    solve(sc960, cold=True)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"\npeak traced Python/numpy memory of one 960-step solve: {peak / 2**20:.1f} MiB")

    if not args.quick:
        grid_y = "1-LV-semiurb5--2-sw"
        t0 = time.perf_counter()
        sc_y = build(grid_y, 35136, "2015-12-31 23:00")
        t_build = time.perf_counter() - t0
        tracemalloc.start()
        t0 = time.perf_counter()
        res_y = solve(sc_y, cold=True)
        t_first = time.perf_counter() - t0
        _, peak_y = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        t0 = time.perf_counter()
        solve(sc_y, cold=True)
        t_second = time.perf_counter() - t0
        print(f"\n== full year {grid_y}, 35136 steps, Q(V), PV-BES-2, beta=1")
        print(f"scenario build (profiles, BES dispatch): {t_build:.1f} s")
        print(
            f"power flow incl. model build: first call {t_first:.2f} s (includes compiling the "
            f"threaded kernel unless cached), second call {t_second:.2f} s "
            f"(target <= 5 s); iterations mean {res_y.iterations.mean():.2f} max "
            f"{res_y.iterations.max()}; vm {np.nanmin(res_y.vm_pu):.4f}-{np.nanmax(res_y.vm_pu):.4f} pu"
        )
        print(f"peak traced Python/numpy memory of the year solve: {peak_y / 2**20:.1f} MiB")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"process peak RSS (ru_maxrss): {rss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
