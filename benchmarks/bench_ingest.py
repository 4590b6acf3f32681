"""Ingest benchmark, two cases, each end to end beside a naive pandas baseline run on the same data.

1. **Vendor CSV logs**: one year of 10-second readings for five systems, about 15.8 million rows
   (5 systems x 365 days x 8640 samples) as monthly myStrom CSV logs
   (``timestamp,power,Ws,relay,temperature``, ISO-8601 UTC stamps).
2. **Wide release layout**: the MPVBench ``p_watt`` layout (``time`` + one column per system,
   naive stamps at UTC+01:00) at 10-second resolution, one file (``--wide-days`` days x 8640
   lines x 5 systems cells). Baseline: ``read_csv`` + ``melt`` + ``to_parquet``.

For each case it measures in the same run:

* **mpvbench**: ``mpvbench.ingest.ingest`` into a fresh store (detection, parsing, accounting,
  de-duplication, partitioned Parquet, atomic commit, DuckDB catalog);
* **baseline**: what one would write by hand with pandas — ``read_csv`` of every file, ``concat``,
  ``to_parquet`` — with none of the checks.

Each is run in its own child process so that peak memory (ru_maxrss) is its own. Prints rows/s,
the ratio, and peak memory. Usage::

    python benchmarks/bench_ingest.py [--days 365] [--systems 5] [--wide-days 180]
                                      [--case vendor|wide|both] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

STEP_S = 10


def generate(raw: Path, *, days: int, systems: int, seed: int = 1) -> int:
    """Write monthly myStrom CSV logs; return the number of data rows."""
    rng = np.random.default_rng(seed)
    start = np.datetime64("2023-01-01T00:00:00", "s")
    n = days * 86400 // STEP_S
    t = start + np.arange(n) * np.timedelta64(STEP_S, "s")
    hours = (np.arange(n) * STEP_S % 86400) / 3600.0
    doy = np.arange(n) * STEP_S // 86400
    day_len = 12 + 4 * np.sin(2 * np.pi * (doy - 80) / 365)
    daylight = np.abs(hours - 12.5) < day_len / 2
    shape = np.where(daylight, np.cos(np.pi * (hours - 12.5) / day_len), 0.0) ** 1.3
    months = t.astype("datetime64[M]")
    total = 0
    for k in range(systems):
        sid = f"sys{k + 1}"
        folder = raw / sid
        folder.mkdir(parents=True)
        clouds = np.clip(1 - 0.6 * rng.random(n // 360 + 1).repeat(360)[:n], 0.1, 1)
        p = np.round(600 * shape * clouds + rng.normal(0, 2, n).clip(-2, 2) * (shape > 0), 1)
        p = np.maximum(p, 0.0)
        temp = np.round(15 + 10 * shape + rng.normal(0, 0.3, n), 2)
        for m in np.unique(months):
            sel = months == m
            table = pa.table(
                {
                    "timestamp": pc.strftime(
                        pa.array(t[sel], pa.timestamp("s", tz="UTC")), format="%Y-%m-%dT%H:%M:%SZ"
                    ),
                    "power": p[sel],
                    "Ws": p[sel],
                    "relay": np.ones(sel.sum(), dtype=bool),
                    "temperature": temp[sel],
                }
            )
            with open(folder / f"mystrom-{str(m)}.csv", "wb") as fh:
                fh.write(b"timestamp,power,Ws,relay,temperature\n")
                pacsv.write_csv(
                    table, fh, pacsv.WriteOptions(include_header=False, quoting_style="none")
                )
            total += int(sel.sum())
    return total


def generate_wide(raw: Path, *, days: int, systems: int, seed: int = 2) -> int:
    """Write one MPVBench wide ``p_watt_10s.csv``; return the number of cells (readings)."""
    rng = np.random.default_rng(seed)
    n = days * 86400 // STEP_S
    t = np.datetime64("2023-01-01T00:00:00", "s") + np.arange(n) * np.timedelta64(STEP_S, "s")
    hours = (np.arange(n) * STEP_S % 86400) / 3600.0
    shape = np.clip(np.cos(np.pi * (hours - 12.5) / 14.0), 0, None) ** 1.3
    cols = {"time": pc.strftime(pa.array(t, pa.timestamp("s")), format="%Y-%m-%d %H:%M:%S")}
    for k in range(systems):
        clouds = np.clip(1 - 0.6 * rng.random(n // 360 + 1).repeat(360)[:n], 0.1, 1)
        cols[f"{k + 1}a"] = np.round(np.maximum(600 * shape * clouds + rng.normal(0, 2, n), 0), 1)
    raw.mkdir(parents=True)
    pacsv.write_csv(
        pa.table(cols), raw / "p_watt_10s.csv", pacsv.WriteOptions(quoting_style="none")
    )
    return n * systems


_BASELINE_WIDE = """
import json, resource, sys, time
from pathlib import Path
import pandas as pd
t0 = time.perf_counter()
df = pd.read_csv(Path(sys.argv[1]) / "p_watt_10s.csv")
df = df.melt(id_vars="time", var_name="system_id", value_name="p_w")
df["time"] = pd.to_datetime(df["time"]).dt.tz_localize("Etc/GMT-1").dt.tz_convert("UTC")
Path(sys.argv[2]).mkdir(parents=True, exist_ok=True)
df.to_parquet(Path(sys.argv[2]) / "readings.parquet")
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "rows": len(df),
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""

_READER_WIDE = """
import json, resource, sys, time
from pathlib import Path
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers.mpvbench_release import read_mpvbench
t0 = time.perf_counter()
n = read = 0
for chunk in read_mpvbench(Path(sys.argv[1]) / "p_watt_10s.csv", ReadContext()):
    n += len(chunk.readings)
    read += chunk.rows_read
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "rows": n, "read": read,
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""

_MPVBENCH = """
import json, resource, sys, time
from mpvbench.ingest.pipeline import ingest
t0 = time.perf_counter()
report = ingest(sys.argv[1], store=sys.argv[2], progress=False, workers=2)
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "rows": report.rows_accepted, "read": report.rows_read,
                  "quarantined": report.rows_quarantined, "failed": len(report.failed),
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "children_maxrss_kb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""

_BASELINE = """
import json, resource, sys, time
from pathlib import Path
import pandas as pd
t0 = time.perf_counter()
frames = []
for path in sorted(Path(sys.argv[1]).rglob("*.csv")):
    df = pd.read_csv(path)
    df["system_id"] = path.parent.name
    frames.append(df)
df = pd.concat(frames, ignore_index=True)
df["timestamp"] = pd.to_datetime(df["timestamp"], utc=True)
Path(sys.argv[2]).mkdir(parents=True, exist_ok=True)
df.to_parquet(Path(sys.argv[2]) / "readings.parquet")
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "rows": len(df),
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def run_child(code: str, *args: str) -> dict:
    """Run ``code`` in a fresh Python process (its own peak memory); its last JSON line.

    Lines that are not JSON objects (a DuckDB progress bar on long queries) are skipped.
    """
    out = subprocess.run(
        [sys.executable, "-c", code, *args], check=True, capture_output=True, text=True
    )
    lines = [x for x in out.stdout.splitlines() if x.startswith("{")]
    return json.loads(lines[-1])


def _report(title: str, rows: int, mine: dict, base: dict, reader: dict | None = None) -> None:
    assert mine["rows"] == rows and mine["read"] == rows and not mine["failed"], mine
    rate_m = mine["rows"] / mine["seconds"]
    rate_b = base["rows"] / base["seconds"]
    print(f"\n{title}: {rows:,} readings")
    print(f"{'':28s}{'seconds':>10s}{'rows/s':>14s}{'peak RSS MB':>14s}")
    print(
        f"{'mpvbench ingest':28s}{mine['seconds']:10.2f}{rate_m:14,.0f}"
        f"{mine['maxrss_kb'] / 1024:14,.0f}   (largest worker process: "
        f"{mine['children_maxrss_kb'] / 1024:,.0f} MB)"
    )
    if reader is not None:
        rate_r = reader["rows"] / reader["seconds"]
        print(
            f"{'  of which the reader alone':28s}{reader['seconds']:10.2f}{rate_r:14,.0f}"
            f"{reader['maxrss_kb'] / 1024:14,.0f}   ({rate_r / rate_b:.2f}x the baseline)"
        )
    print(
        f"{'baseline pandas (naive)':28s}{base['seconds']:10.2f}{rate_b:14,.0f}"
        f"{base['maxrss_kb'] / 1024:14,.0f}"
    )
    print(
        f"speed-up over the baseline: {rate_m / rate_b:.2f}x   "
        f"(targets: >= 1.5e6 rows/s, >= 3x, peak < 1024 MB)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=365)
    parser.add_argument("--systems", type=int, default=5)
    parser.add_argument("--wide-days", type=int, default=180)
    parser.add_argument("--case", choices=("vendor", "wide", "both"), default="both")
    parser.add_argument("--keep", type=Path, help="keep the generated data in this folder")
    args = parser.parse_args()
    work = Path(args.keep or tempfile.mkdtemp(prefix="mpvbench-bench-"))
    try:
        if args.case in ("vendor", "both"):
            raw = work / "raw"
            if raw.exists():
                shutil.rmtree(raw)
            t0 = time.perf_counter()
            rows = generate(raw, days=args.days, systems=args.systems)
            size_mb = sum(p.stat().st_size for p in raw.rglob("*")) / 1e6
            print(
                f"generated {rows:,} rows in {sum(1 for _ in raw.rglob('*.csv'))} files "
                f"({size_mb:,.0f} MB) in {time.perf_counter() - t0:.1f} s"
            )
            base = run_child(_BASELINE, str(raw), str(work / "baseline"))
            mine = run_child(_MPVBENCH, str(raw), str(work / "store"))
            _report("case 1, vendor CSV logs (myStrom)", rows, mine, base)
        if args.case in ("wide", "both"):
            raw = work / "raw-wide"
            if raw.exists():
                shutil.rmtree(raw)
            t0 = time.perf_counter()
            rows = generate_wide(raw, days=args.wide_days, systems=args.systems)
            size_mb = sum(p.stat().st_size for p in raw.rglob("*")) / 1e6
            print(
                f"\ngenerated {rows:,} cells in one wide file ({size_mb:,.0f} MB) "
                f"in {time.perf_counter() - t0:.1f} s"
            )
            base = run_child(_BASELINE_WIDE, str(raw), str(work / "baseline-wide"))
            mine = run_child(_MPVBENCH, str(raw), str(work / "store-wide"))
            reader = run_child(_READER_WIDE, str(raw))
            assert reader["rows"] == reader["read"] == rows, reader
            _report(
                "case 2, wide release layout at 10 s (p_watt_10s.csv)", rows, mine, base, reader
            )
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
