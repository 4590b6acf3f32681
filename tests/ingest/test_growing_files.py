"""Property: a file read while it is being written never yields a value the complete file lacks.

Loggers append to their files while an ingest may run; a line cut mid-write (``24.1`` written so
far as ``2``, a stamp ``T10:15`` as ``T10:1``) must be held back, never read as a value. The test
appends a complete log piece by piece at random cut points (any byte, including inside numbers
and stamps) and reads each prefix as it stands on disk (freshly modified: it may still grow).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpvbench.errors import MpvbenchError
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers import READERS

SYSTEMS = {"s": {"device_ids": ["plug-1", "shellyplus1pm-a1"], "timezone": "Europe/Berlin"}}

LOGS = {
    "mystrom-json": "".join(
        f'{{"ts": "2024-05-01T10:{m:02d}:15Z", "power": {24.1 + m}, "temperature": {20 + m / 10}}}\n'
        for m in range(12)
    ),
    "mystrom-csv": "timestamp,power,Ws,relay,temperature\n"
    + "".join(f"2024-05-01T10:{m:02d}:15Z,{124.1 + m},1,true,{21.5 + m}\n" for m in range(12)),
    "tasmota": "".join(
        f'tele/plug-1/SENSOR {{"Time": "2024-05-01T12:{m:02d}:15", "ENERGY": '
        f'{{"Total": {12.345 + m / 1000:.3f}, "Power": {312 + 11 * m}}}}}\n'
        + (f'tele/plug-1/STATE {{"Time": "2024-05-01T12:{m:02d}:16"}}\n' if m % 3 == 0 else "")
        for m in range(12)
    ),
    "shelly-gen2": "".join(
        f'{{"src": "shellyplus1pm-a1", "method": "NotifyStatus", "params": {{"ts": '
        f'{1714557615 + 60 * m}.25, "switch:0": {{"id": 0, "apower": {41.5 + m}, "aenergy": '
        f'{{"total": {1000.5 + m}}}}}}}}}\n'
        for m in range(12)
    ),
    "shelly-gen1": "".join(
        f'{{"mac": "plug-1", "unixtime": {1714557615 + 60 * m}, "meters": [{{"power": '
        f'{3.5 + m}, "is_valid": true, "total": {600 + 60 * m}}}]}}\n'
        for m in range(12)
    ),
}


def _values(fmt, path):
    """The set of readings (system, ts, p_w, e_wh, temp_c) a reader yields for a file."""
    ctx = ReadContext(system_id="s", systems=SYSTEMS, chunk_rows=3)
    try:
        chunks = list(READERS[fmt](path, ctx))
    except MpvbenchError:
        return set(), None  # a whole-file problem (the CSV header is not complete yet)
    out = set()
    for c in chunks:
        for rec in c.readings[["system_id", "ts", "p_w", "e_wh", "temp_c"]].itertuples(index=False):
            out.add(tuple(None if isinstance(v, float) and math.isnan(v) else v for v in rec))
    return out, sum(c.rows_held for c in chunks)


@pytest.fixture(scope="module")
def complete(tmp_path_factory):
    """Readings of each complete log."""
    folder = tmp_path_factory.mktemp("complete")
    out = {}
    for fmt, text in LOGS.items():
        p = folder / f"{fmt}.log"
        p.write_text(text)
        values, held = _values(fmt, p)
        assert held == 0 and len(values) == 12, (fmt, values)
        out[fmt] = values
    return out


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    fmt=st.sampled_from(sorted(LOGS)),
    cuts=st.lists(st.floats(0, 1, exclude_max=True), min_size=1, max_size=5),
)
def test_growing_file_never_yields_a_value_the_complete_file_lacks(complete, tmp_path, fmt, cuts):
    data = LOGS[fmt].encode()
    p = tmp_path / f"growing-{fmt}.log"
    p.write_bytes(b"")
    written = 0
    for cut in sorted(cuts):
        upto = max(written, int(cut * len(data)))
        with open(p, "ab") as fh:  # the logger appends the next piece
            fh.write(data[written:upto])
        written = upto
        values, held = _values(fmt, p)
        assert values <= complete[fmt], (data[:written][-80:], values - complete[fmt])
        ends_cut = written > 0 and not data[:written].endswith(b"\n")
        if held is not None:
            partial = data[:written].rsplit(b"\n", 1)[-1].strip()
            assert held == (1 if ends_cut and partial else 0)
    with open(p, "ab") as fh:
        fh.write(data[written:])
    assert _values(fmt, p) == (complete[fmt], 0)
