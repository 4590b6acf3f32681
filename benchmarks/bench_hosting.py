"""Benchmark of the hosting-capacity search against a scan of every value, with its answer checked.

Search: gamma1 (the microinverter limit) on a SimBench grid at beta = 100 % with gamma2 =
10 000 Wp, from 0 to --max W in steps of 10 W, all four criteria, the defaults of
:func:`mpvbench.simulate.hosting.default_scenario` otherwise (clear summer day, 96 steps,
batteries idle, Q(V)).

1. mpvbench: ``hosting_capacity(param="gamma1")`` for one placement (bisection, one scenario
   build, each value solved once and shared by the criteria);
2. baseline, as a user would do it with a study sweep: for every value of the ladder,
   ``build_scenario`` of the ScenarioConfig with that gamma1 and the placement's seed, the batched
   power flow, and the four criteria computed here from the per-step results (the rise against
   the scenario at beta = 0); the first violated value of each criterion is read off the scan.

The scan is exact on the ladder, so it also checks the search's answer on a real grid (and its
monotonicity assumption: the scan reports any criterion that is violated and then compliant
again). Printed: both wall times, the ratio, peak RSS of the process.

Run: ``.venv/bin/python benchmarks/bench_hosting.py [--grid 1-LV-rural2--2-sw] [--max 4000]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import resource
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")


def scan(base, seed: int, values: np.ndarray) -> tuple[dict, dict]:
    """First violated ladder index per criterion by evaluating every value (None: never), and
    the indices where a criterion is compliant again after a violation."""
    from mpvbench.simulate.engine import solve_timeseries
    from mpvbench.simulate.scenario import build_scenario

    def solve(cfg):
        sc = build_scenario(cfg)
        return sc, solve_timeseries(
            sc.net, sc.injections, qcontrol=cfg.qcontrol, controlled=sc.controlled
        )

    cfg0 = dataclasses.replace(base, seed=seed, beta=0.0)
    sc0, res0 = solve(cfg0)
    lv = sc0.net.bus.vn_kv.to_numpy() < 1.0
    vm0 = res0.vm_pu[:, lv]
    first: dict = dict.fromkeys(("en50160", "vde4105", "line", "trafo"))
    again: dict = {k: [] for k in first}
    for i, g1 in enumerate(values):
        if g1 == 0:
            res = res0
        else:
            _, res = solve(dataclasses.replace(base, seed=seed, gamma1_w=float(g1)))
        vm = res.vm_pu[:, lv]
        bad = {
            "en50160": bool(np.nanmax(vm) > 1.10 or np.nanmin(vm) < 0.90),
            "vde4105": bool(np.nanmax(vm - vm0) > 0.03),
            "line": bool(res.line_loading_percent.max() > 100.0),
            "trafo": bool(res.trafo_loading_percent.max() > 100.0),
        }
        for crit, violated in bad.items():
            if violated and first[crit] is None:
                first[crit] = i
            elif not violated and first[crit] is not None:
                again[crit].append(i)
    return first, again


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--grid", default="1-LV-rural2--2-sw")
    parser.add_argument("--max", type=float, default=4000.0, help="top of the gamma1 ladder [W]")
    args = parser.parse_args()

    from mpvbench.simulate.grids import load_grid
    from mpvbench.simulate.hosting import default_scenario, hosting_capacity

    print(f"Python {platform.python_version()}, {platform.machine()}, grid {args.grid}")
    t0 = time.perf_counter()
    load_grid(args.grid)
    print(f"grid load (SimBench CSV, once per process): {time.perf_counter() - t0:.1f} s")
    base = dataclasses.replace(default_scenario(args.grid), gamma2_wp=10_000.0)
    # warm-up: grid template, numba kernels
    hosting_capacity(scenario=base, param="gamma1", placements=1, max_value=200.0)

    t0 = time.perf_counter()
    result = hosting_capacity(scenario=base, param="gamma1", placements=1, max_value=args.max)
    t_search = time.perf_counter() - t0
    placement = result.placements[0]
    runs = placement.evaluations

    t0 = time.perf_counter()
    first, again = scan(base, placement.seed, result.values)
    t_scan = time.perf_counter() - t0
    n = len(result.values)

    print(f"ladder: 0 .. {args.max:g} W in steps of 10 W ({n} values), one placement")
    print(f"mpvbench search: {t_search:.2f} s, {runs} power-flow runs of 96 steps")
    print(f"baseline scan:   {t_scan:.2f} s, {n} builds and power-flow runs")
    print(f"ratio: {t_scan / t_search:.1f}x faster")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS of the process: {peak:.0f} MiB")
    ok = True
    for crit, cap in placement.criteria.items():
        if first[crit] == 0:
            same, shown = cap.status == "violated_without_mpvs", "violated at 0"
        else:
            want = None if first[crit] is None else first[crit] - 1
            same = want == (cap.index if cap.status == "limited" else None)
            shown = "none" if want is None else f"{result.values[want]:g} W"
        ok &= same
        print(
            f"  {crit:8s} search {cap.status:22s} {cap.capacity!s:>8} W | scan {shown:>8} "
            f"{'ok' if same else 'DIFFERENT'}"
            + (f"; compliant again at {len(again[crit])} values" if again[crit] else "")
        )
    print("answers agree" if ok else "ANSWERS DIFFER")


if __name__ == "__main__":
    main()
