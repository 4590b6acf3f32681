"""Checksums of store files: what computing sha256 while a file is written costs.

Writes one readings-like table (``--rows`` rows of the store's readings columns, lz4 Parquet as
the store writes them) twice in the same run, each in a fresh file:

* **baseline**: ``pq.ParquetWriter(path)``, as before checksums were kept;
* **mpvbench**: ``pq.ParquetWriter(HashingSink(path).output_stream())``, the sink that hashes
  the bytes on their way to disk (what every store transaction writes through);

and then ``hash_file`` (what ``mpvbench check`` costs per file, from the page cache). Prints
seconds, MB/s, the ratio and the peak memory of the process. Usage::

    python benchmarks/bench_checksums.py [--rows 5000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench import _schema
from mpvbench.store import HashingSink
from mpvbench.store._integrity import hash_file


def table(rows: int) -> pa.Table:
    rng = np.random.default_rng(0)
    t0 = 1_700_000_000_000_000
    return pa.table(
        {
            "system_id": pa.array(["1a"] * rows).dictionary_encode(),
            "ts": pa.array(t0 + np.arange(rows, dtype=np.int64) * 10_000_000).cast(_schema.UTC_TS),
            "p_w": np.round(rng.uniform(0, 800, rows), 2),
            "e_wh": np.cumsum(rng.uniform(0, 2, rows)),
            "temp_c": np.round(rng.uniform(5, 40, rows), 1),
            "interval_s": pa.nulls(rows, pa.float64()),
            "source_format": pa.array(["mystrom-csv"] * rows).dictionary_encode(),
            "source_file": pa.array(["raw/x.csv"] * rows).dictionary_encode(),
            "source_row": np.arange(1, rows + 1, dtype=np.int64),
            "ingest_id": pa.array(["20240101T000000Z-1-abcdef"] * rows).dictionary_encode(),
        }
    )


def write(data: pa.Table, path: Path, hashed: bool) -> float:
    start = time.perf_counter()
    if hashed:
        sink = HashingSink(path)
        with pq.ParquetWriter(sink.output_stream(), data.schema, compression="lz4") as w:
            w.write_table(data, row_group_size=1 << 20)
        sink.close()
    else:
        with pq.ParquetWriter(path, data.schema, compression="lz4") as w:
            w.write_table(data, row_group_size=1 << 20)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=5_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    data = table(args.rows)
    with tempfile.TemporaryDirectory() as tmp:
        base, hashed, check = [], [], []
        for i in range(args.repeat):  # interleaved, so that a busy machine hurts both alike
            base.append(write(data, Path(tmp) / f"plain-{i}.parquet", hashed=False))
            hashed.append(write(data, Path(tmp) / f"hashed-{i}.parquet", hashed=True))
            start = time.perf_counter()
            hash_file(Path(tmp) / f"hashed-{i}.parquet")
            check.append(time.perf_counter() - start)
        mb = (Path(tmp) / "hashed-0.parquet").stat().st_size / 1e6
    b, h, c = min(base), min(hashed), min(check)
    print(f"{args.rows:,} readings, {mb:.1f} MB of Parquet (best of {args.repeat})")
    print(f"baseline  write to a path:               {b:6.3f} s  {mb / b:7.0f} MB/s")
    print(f"mpvbench  write through the hashing sink: {h:6.3f} s  {mb / h:7.0f} MB/s")
    print(f"ratio (mpvbench / baseline): {h / b:.3f}  (sha256 adds {100 * (h - b) / b:+.1f} %)")
    print(f"check     sha256 of the file (cached):   {c:6.3f} s  {mb / c:7.0f} MB/s")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MB")


if __name__ == "__main__":
    main()
