"""Validation benchmark: five systems x one year of 10-second readings (about 15.8 M rows).

The readings are generated as benchmarks/bench_ingest.py does (monthly myStrom CSV logs,
with a ``systems.toml`` that places the systems at two sites) and ingested into a fresh store
(not timed). Then, in the same run and each in its own child process (so that peak memory,
ru_maxrss, is its own):

* **mpvbench**: ``mpvbench.validate.validate_store`` — pandera schemas of every table, every
  quality check per system (solar position, clear sky, outages, stuck values, stamps, clock,
  orientation fit...), flags and validations written through a store transaction;
* **baseline**: what one would write by hand with pandas — the whole readings table in one
  DataFrame, then a rolling-window stuck check, negative and spike masks per system with
  ``groupby``; no schema, no sun, no store writes.

Prints seconds, rows/s, the ratio and peak memory. Usage::

    python benchmarks/bench_validate.py [--days 365] [--systems 5] [--keep DIR]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ingest import generate, run_child  # noqa: E402

SITES = {"a": (48.89, 8.69), "b": (49.01, 8.40)}

_MPVBENCH = """
import json, resource, sys, time
from mpvbench.validate import validate_store
t0 = time.perf_counter()
report = validate_store(sys.argv[1])
dt = time.perf_counter() - t0
rows = sum(e["n_readings"] for e in report.systems.values())
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"seconds": dt, "rows": rows, "ok": report.ok, "flags": len(report.flags),
                  "cpu_s": ru.ru_utime + ru.ru_stime, "maxrss_kb": ru.ru_maxrss}))
"""

_BASELINE = """
import json, resource, sys, time
import mpvbench
t0 = time.perf_counter()
store = mpvbench.open_store(sys.argv[1])
df = store.readings(columns=["system_id", "ts", "p_w", "temp_c"])
g = df.groupby("system_id")["p_w"]
stuck = g.transform(lambda s: s.diff().eq(0).rolling(180).sum().eq(180)) & (df.p_w > 5)
negative = df.p_w < -5
spike = df.p_w > 1.1 * 600
zero_temp = df.temp_c == 0.0
n = int((stuck | negative | spike | zero_temp).sum())
dt = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"seconds": dt, "rows": len(df), "flagged": n,
                  "cpu_s": ru.ru_utime + ru.ru_stime, "maxrss_kb": ru.ru_maxrss}))
"""

_INGEST = """
import sys
from mpvbench.ingest.pipeline import ingest
ingest(sys.argv[1], store=sys.argv[2], progress=False, workers=2)
"""


def _systems_toml(raw: Path, systems: int) -> None:
    lines = []
    for name, (lat, lon) in SITES.items():
        lines += [f"[sites.{name}]", f"latitude_deg = {lat}", f"longitude_deg = {lon}",
                  'timezone = "Europe/Berlin"', ""]  # fmt: skip
    for k in range(systems):
        sid = f"sys{k + 1}"
        lines += [f"[systems.{sid}]", f'site = "{"ab"[k % 2]}"', f'files = ["{sid}/*"]',
                  "tilt_deg = 30.0", "azimuth_deg = 180.0", "module_count = 2",
                  "module_wp = 400.0", "ac_power_w = 600.0", ""]  # fmt: skip
    (raw / "systems.toml").write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=365)
    parser.add_argument("--systems", type=int, default=5)
    parser.add_argument("--keep", type=Path, help="keep the generated store in this folder")
    args = parser.parse_args()
    work = Path(args.keep or tempfile.mkdtemp(prefix="mpvbench-bench-"))
    raw, store = work / "raw", work / "store"
    try:
        if not store.exists():
            t0 = time.perf_counter()
            rows = generate(raw, days=args.days, systems=args.systems)
            _systems_toml(raw, args.systems)
            subprocess.run([sys.executable, "-c", _INGEST, str(raw), str(store)], check=True)
            shutil.rmtree(raw)
            print(f"generated and ingested {rows:,} rows in {time.perf_counter() - t0:.1f} s")
        base = run_child(_BASELINE, str(store))
        mine = run_child(_MPVBENCH, str(store))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    assert mine["ok"] and mine["rows"] == base["rows"], (mine, base)
    rate_m = mine["rows"] / mine["seconds"]
    rate_b = base["rows"] / base["seconds"]
    print(f"{'':28s}{'seconds':>10s}{'CPU s':>8s}{'rows/s':>14s}{'peak RSS MB':>14s}")
    print(
        f"{'mpvbench validate':28s}{mine['seconds']:10.2f}{mine['cpu_s']:8.1f}{rate_m:14,.0f}"
        f"{mine['maxrss_kb'] / 1024:14,.0f}   ({mine['flags']} flagged periods)"
    )
    print(
        f"{'baseline pandas (naive)':28s}{base['seconds']:10.2f}{base['cpu_s']:8.1f}"
        f"{rate_b:14,.0f}{base['maxrss_kb'] / 1024:14,.0f}"
    )
    print(
        "(CPU s: user + system time of the process; wall time above it is time spent waiting for a core)"
    )
    print(
        f"mpvbench / baseline speed: {rate_m / rate_b:.2f}x   "
        f"(targets: 15.8 M rows in < 60 s, peak < 1024 MB)"
    )


if __name__ == "__main__":
    main()
