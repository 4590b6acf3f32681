"""Profiles benchmark: five systems x one year of 10-second readings (about 15.8 M rows).

Generates the ingest benchmark's data (``bench_ingest.generate``: monthly myStrom CSV logs,
10-s samples) with a ``systems.toml`` that places the systems at one site with coordinates,
orientation and ratings (so that the pvlib potential and the same-site fill run), ingests it
(not timed here: ``bench_ingest.py`` measures that), then measures in the same run, each in its
own child process so that peak memory (ru_maxrss) is its own:

* **mpvbench**: ``build_profiles(store)`` — per system in 31-day chunks: energy-conserving
  resampling with coverage, the pvlib clear-sky potential, gap filling, and the atomic write of
  the ``profiles`` table;
* **baseline**: what one would write by hand with pandas — ``store.readings()`` of every system
  into one DataFrame and ``groupby("system_id").resample("15min").mean()`` — with no coverage,
  no gap filling and no write.

Prints seconds, rows/s, the ratio and peak memory. Usage::

    python benchmarks/bench_profiles.py [--days 365] [--systems 5] [--keep DIR]

With ``--keep DIR`` the data stays there, and a second run reuses its store.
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

SYSTEMS_TOML = """[sites.bench]
latitude_deg = 48.89
longitude_deg = 8.70
timezone = "Europe/Berlin"
"""

SYSTEM_TOML = """
[systems.{sid}]
site = "bench"
files = ["{sid}/*.csv"]
tilt_deg = 35.0
azimuth_deg = {azimuth}
module_count = 2
module_wp = 410.0
ac_power_w = 800.0
"""

_INGEST = """
import sys
from mpvbench.ingest.pipeline import ingest
if __name__ == "__main__":
    ingest(sys.argv[1], store=sys.argv[2], progress=False, workers=2)
"""

_MPVBENCH = """
import json, resource, sys, time
import mpvbench
from mpvbench.profiles import build_profiles
store = mpvbench.open_store(sys.argv[1])
t0 = time.perf_counter()
build = build_profiles(store)
dt = time.perf_counter() - t0
rows = int(store.sql("SELECT count(*) AS n FROM readings")["n"].iloc[0])
print(json.dumps({"seconds": dt, "rows": rows, "intervals": int(build.summary["intervals"].sum()),
                  "summary": build.summary.to_dict("records"),
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""

_BASELINE = """
import json, resource, sys, time
import mpvbench
store = mpvbench.open_store(sys.argv[1])
t0 = time.perf_counter()
df = store.readings(columns=["system_id", "ts", "p_w"])
out = df.set_index("ts").groupby("system_id")["p_w"].resample("15min").mean()
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "rows": len(df), "intervals": len(out),
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=365)
    parser.add_argument("--systems", type=int, default=5)
    parser.add_argument("--keep", type=Path, help="keep the generated data in this folder")
    args = parser.parse_args()
    work = Path(args.keep or tempfile.mkdtemp(prefix="mpvbench-bench-profiles-"))
    raw, store = work / "raw", work / "store"
    reuse = args.keep is not None and (store / "manifest.json").is_file()
    try:
        if reuse:
            rows = args.systems * args.days * 86400 // 10
            print(f"reusing the store in {store}")
        else:
            for folder in (raw, store):
                if folder.exists():
                    shutil.rmtree(folder)
            t0 = time.perf_counter()
            rows = generate(raw, days=args.days, systems=args.systems)
            toml = SYSTEMS_TOML + "".join(
                SYSTEM_TOML.format(sid=f"sys{k + 1}", azimuth=150.0 + 15.0 * k)
                for k in range(args.systems)
            )
            (raw / "systems.toml").write_text(toml)
            t1 = time.perf_counter()
            subprocess.run([sys.executable, "-c", _INGEST, str(raw), str(store)], check=True)
            t2 = time.perf_counter()
            print(
                f"generated {rows:,} rows in {t1 - t0:.1f} s, ingested in {t2 - t1:.1f} s "
                f"(not part of the figures below)"
            )
        base = run_child(_BASELINE, str(store))
        mine = run_child(_MPVBENCH, str(store))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    assert mine["rows"] == rows, mine
    rate_m = mine["rows"] / mine["seconds"]
    rate_b = base["rows"] / base["seconds"]
    print(f"{'':34s}{'seconds':>10s}{'rows/s':>14s}{'peak RSS MB':>14s}{'intervals':>12s}")
    print(
        f"{'mpvbench profiles (pvlib fill)':34s}{mine['seconds']:10.2f}{rate_m:14,.0f}"
        f"{mine['maxrss_kb'] / 1024:14,.0f}{mine['intervals']:12,d}"
    )
    print(
        f"{'baseline pandas resample (naive)':34s}{base['seconds']:10.2f}{rate_b:14,.0f}"
        f"{base['maxrss_kb'] / 1024:14,.0f}{base['intervals']:12,d}"
    )
    print(
        f"mpvbench / baseline time: {mine['seconds'] / base['seconds']:.2f}x   "
        f"peak memory: {mine['maxrss_kb'] / max(base['maxrss_kb'], 1):.2f}x   "
        "(targets: < 60 s, peak < 1024 MB)"
    )
    for row in mine["summary"]:
        print(
            f"  {row['system_id']}: {row['measured']:,} measured, {row['interpolated']:,} "
            f"interpolated, {row['modelled']:,} modelled, {row['missing']:,} missing, "
            f"{row['e_kwh']:,.0f} kWh"
        )


if __name__ == "__main__":
    main()
