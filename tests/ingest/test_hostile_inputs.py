"""Hostile raw files and systems.toml: bounded memory, one clear outcome, never a traceback."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
import textwrap

import pytest

#: Address-space cap of the reading subprocess [MiB]. The readers stream a file in bounded
#: pieces (peak RSS about 180 MB here, mostly the imported libraries); reading the 200 MB line
#: or the 1 GiB inflated line whole would need several times the line, far past the cap.
AS_CAP_MB = 600

_CHILD = textwrap.dedent(
    """
    import json, resource, sys
    from pathlib import Path
    cap = int(sys.argv[3]) << 20
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    from mpvbench.ingest._types import ReadContext
    from mpvbench.ingest.readers import READERS
    out = {"rows_read": 0, "readings": 0, "rejects": []}
    for c in READERS[sys.argv[2]](Path(sys.argv[1]), ReadContext(system_id="s", tz="UTC")):
        out["rows_read"] += c.rows_read
        out["readings"] += len(c.readings)
        out["rejects"] += [[int(r), raw[:20], why] for r, raw, why in
                           zip(c.rejects.source_row, c.rejects.raw, c.rejects.reason)]
    print(json.dumps(out))
    """
)


def _read_capped(path, fmt):
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path), fmt, str(AS_CAP_MB)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


FIRST = {"mystrom-json": b'{"ts": 1714557600, "power": 1}\n', "tasmota": b""}
LAST = {
    "mystrom-json": b'\n{"ts": 1714557660, "power": 2}\n',
    "tasmota": b'\ntele/p/SENSOR {"Time": "2024-05-01T12:00:00", "ENERGY": {"Power": 2}}\n',
}


@pytest.mark.parametrize("fmt", ["mystrom-json", "tasmota"])
def test_gzip_bomb_single_line_is_quarantined_with_bounded_memory(tmp_path, fmt):
    """A few MB of gzip inflating to one 1 GiB line: the line is one reject, the rest is read."""
    member = gzip.compress(b"a" * (64 << 20), compresslevel=9)  # 64 MiB -> ~65 KB
    p = tmp_path / "bomb.log.gz"
    with open(p, "wb") as fh:
        fh.write(gzip.compress(FIRST[fmt]))
        for _ in range(16):
            fh.write(member)  # concatenated gzip members inflate to one 1 GiB line
        fh.write(gzip.compress(LAST[fmt]))
    assert p.stat().st_size < 2_000_000
    out = _read_capped(p, fmt)
    first = 1 if FIRST[fmt] else 0
    assert out["readings"] == first + 1 and out["rows_read"] == first + 2
    ((row, raw, why),) = out["rejects"]
    assert row == first + 1 and raw == "a" * 20
    assert why.startswith("line too long: 1,073,741,824 bytes (limit 1,048,576)")


def test_200_mb_line_is_quarantined_with_bounded_memory(tmp_path):
    p = tmp_path / "long.jsonl"
    with open(p, "wb") as fh:
        fh.write(FIRST["mystrom-json"])
        fh.write(b'{"power": "' + b"9" * (200 << 20) + b'"}')
        fh.write(LAST["mystrom-json"])
    out = _read_capped(p, "mystrom-json")
    assert out["readings"] == 2 and out["rows_read"] == 3
    ((row, raw, why),) = out["rejects"]
    assert row == 2 and raw == '{"power": "999999999'
    assert why.startswith("line too long: 209,715,213 bytes")
