"""Start-up cost of the CLI: what a user waits for before a command does any work.

For ``mpvbench --help``, ``mpvbench COMMAND -h`` of every command and ``mpvbench query "SELECT 1"``
(against a store made by ``mpvbench sample`` + ``mpvbench ingest`` in a temporary folder): the
wall time of a fresh process (median of --runs runs) and its peak RSS, beside two floors measured
in the same run: ``python -c pass`` (the interpreter alone) and ``python -c "import pandas"``
(the cheapest process that touches the data stack). Ratios are to those floors. Then the import
time of each command's module (``-X importtime``'s cumulative figure, median of 3 processes).
Last, ``load_grid`` of a SimBench grid in a fresh process with an empty grid cache (cold: simbench's
CSV files) and with the entry that run left (warm), pandapower and simbench imported beforehand.

Run: ``.venv/bin/python benchmarks/bench_startup.py [--runs 5]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

#: runs one command as its only child: its wall time [s] and peak RSS [KiB] (getrusage of children)
_TIMER = """
import resource, subprocess, sys, time
t0 = time.perf_counter()
done = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
wall = time.perf_counter() - t0
if done.returncode:
    sys.exit(done.stderr.decode()[-2000:])
print(wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def mpvbench_command() -> list[str]:
    script = Path(sys.executable).with_name("mpvbench")
    return [str(script)] if script.exists() else [sys.executable, "-m", "mpvbench"]


def measure(argv: list[str], runs: int, env: dict) -> tuple[float, float]:
    """Median wall time [s] and the largest peak RSS [MiB] of ``runs`` fresh processes."""
    walls, rss = [], []
    for _ in range(runs):
        done = subprocess.run(
            [sys.executable, "-c", _TIMER, *argv], capture_output=True, text=True, env=env
        )
        if done.returncode:
            raise SystemExit(f"{' '.join(argv)} failed: {done.stderr}")
        wall, kib = done.stdout.split()
        walls.append(float(wall))
        rss.append(int(kib) / 1024)
    return statistics.median(walls), max(rss)


def import_time_s(module: str, env: dict, repeats: int = 3) -> float:
    """Cumulative import time [s] of ``module`` in a fresh interpreter (median of ``repeats``)."""
    figures = []
    for _ in range(repeats):
        done = subprocess.run(
            [sys.executable, "-X", "importtime", "-c", f"import {module}"],
            capture_output=True,
            text=True,
            env=env,
            check=True,
        )
        for line in done.stderr.splitlines():
            parts = line.split("|")
            if len(parts) == 3 and parts[2].strip() == module:
                figures.append(int(parts[1]) / 1e6)
    return statistics.median(figures)


_LOAD_GRID = """
import time, warnings
warnings.filterwarnings("ignore")
import pandapower, simbench, pyarrow.parquet
from mpvbench.simulate.grids import load_grid
t0 = time.perf_counter()
load_grid({code!r})
print(time.perf_counter() - t0)
"""


def load_grid_s(code: str, env: dict) -> float:
    """Seconds of ``load_grid(code)`` in a fresh process (imports excluded)."""
    done = subprocess.run(
        [sys.executable, "-c", _LOAD_GRID.format(code=code)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return float(done.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="processes per figure (median)")
    parser.add_argument("--grid", default="1-LV-rural1--2-sw", help="SimBench code for load_grid")
    args = parser.parse_args()

    from mpvbench.cli import _COMMANDS

    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    mpv = mpvbench_command()
    load = os.getloadavg()
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, load {load[0]:.1f}")
    tmp = Path(tempfile.mkdtemp(prefix="mpvbench-bench-startup-"))
    try:
        subprocess.run(
            [*mpv, "sample", str(tmp / "raw"), "--seed", "42"],
            env=env,
            check=True,
            capture_output=True,
        )
        subprocess.run(
            [*mpv, "ingest", str(tmp / "raw"), "--store", str(tmp / "store")],
            env=env,
            check=True,
            capture_output=True,
        )
        floor, floor_rss = measure([sys.executable, "-c", "pass"], args.runs, env)
        pandas_s, pandas_rss = measure([sys.executable, "-c", "import pandas"], args.runs, env)
        rows = [
            ("python -c pass (floor)", floor, floor_rss),
            ('python -c "import pandas" (floor)', pandas_s, pandas_rss),
        ]
        cases = [("mpvbench --help", ["--help"])]
        cases += [(f"mpvbench {name} -h", [name, "-h"]) for name in sorted(_COMMANDS)]
        cases.append(
            ('mpvbench query "SELECT 1"', ["query", "SELECT 1", "--store", str(tmp / "store")])
        )
        for label, argv in cases:
            wall, rss = measure([*mpv, *argv], args.runs, env)
            rows.append((label, wall, rss))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"\nwall time, median of {args.runs} fresh processes; peak RSS of the process")
    print(f"{'command':<36} {'wall [s]':>9} {'/ pass':>7} {'/ pandas':>9} {'RSS [MiB]':>10}")
    for label, wall, rss in rows:
        print(f"{label:<36} {wall:9.3f} {wall / floor:6.1f}x {wall / pandas_s:8.2f}x {rss:10.1f}")

    print("\nimport time of each command's module (-X importtime, cumulative, median of 3)")
    modules = sorted({target.split(":")[0] for target in _COMMANDS.values()})
    for module in ["mpvbench.cli", *modules]:
        print(f"  {module:<36} {import_time_s(module, env):7.3f} s")
    grid_env = {**env, "MPVBENCH_CACHE_DIR": tempfile.mkdtemp(prefix="mpvbench-bench-cache-")}
    try:
        cold = load_grid_s(args.grid, grid_env)
        warm = statistics.median(load_grid_s(args.grid, grid_env) for _ in range(3))
    finally:
        shutil.rmtree(grid_env["MPVBENCH_CACHE_DIR"], ignore_errors=True)
    print(f"\nload_grid({args.grid!r}) in a fresh process, imports excluded:")
    print(
        f"  cold cache (simbench CSV): {cold:6.2f} s; warm cache (median of 3): {warm:6.2f} s;"
        f" {cold / warm:.1f}x"
    )
    print(
        f"\nload after the run {os.getloadavg()[0]:.1f}; targets on a quiet machine: "
        '--help <= 0.5 s, query "SELECT 1" <= 1 s'
    )


if __name__ == "__main__":
    main()
