"""Shared reader machinery: line blocks, gzip, the DST rules of localize, device mapping."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from mpvbench.errors import IngestError
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers._common import (
    iter_line_blocks,
    localize,
    map_devices,
    parse_time_strings,
    to_float,
)


def collect(reader, path: Path, ctx: ReadContext, *, accounting: bool = True):
    """Run a reader; return (readings, rejects, rows_read, chunks), checking per-chunk accounting.

    ``rows_read == len(readings) + rows_joined + rows_combined + len(rejects) + rows_skipped``
    always; ``accounting=True`` also requires ``rows_joined == 0`` (every reader but MPVBench
    t_celsius files).
    """
    chunks = list(reader(path, ctx))
    for c in chunks:
        assert c.rows_read == (
            len(c.readings) + c.rows_joined + c.rows_combined + len(c.rejects) + c.rows_skipped
        )
        if accounting:
            assert c.rows_joined == 0
    readings = pd.concat([c.readings for c in chunks], ignore_index=True) if chunks else None
    rejects = pd.concat([c.rejects for c in chunks], ignore_index=True) if chunks else None
    return readings, rejects, sum(c.rows_read for c in chunks), chunks


def utc(s: str) -> pd.Timestamp:
    return pd.Timestamp(s, tz="UTC")


def test_line_blocks_number_physical_lines_and_skip_blanks(tmp_path):
    p = tmp_path / "x.txt"
    p.write_bytes(b"h\r\na\r\n\r\n\nb\nc")  # CRLF, blank lines, no final newline
    settle(p)  # a complete file: its unterminated last line is read
    blocks = list(iter_line_blocks(p, chunk_rows=2))
    lines = [(int(n), blk.text(i)) for blk in blocks for i, n in enumerate(blk.line_no)]
    assert lines == [(1, "h"), (2, "a"), (5, "b"), (6, "c")]
    assert sum(b.held for b in blocks) == 0


def settle(path: Path) -> None:
    """Date a file back past SETTLE_S: it is complete, no longer being written."""
    import os

    from mpvbench.ingest.readers._common import SETTLE_S

    old = path.stat().st_mtime - 2 * SETTLE_S
    os.utime(path, (old, old))


def test_unterminated_last_line_of_a_growing_file_is_held_back(tmp_path):
    """A cut '24.1' must not be read as '2' nor a cut stamp 'T10:1' as 10:01: held back."""
    from mpvbench.ingest.readers.mystrom import read_mystrom_json

    p = tmp_path / "growing.jsonl"
    full = '{"ts": "2024-05-01T10:00:00Z", "power": 312.4}\n{"ts": "2024-05-01T10:01:00Z", "power": 24.1}\n'
    cut = full[: full.rindex("24.1") + 1]  # ... "power": 2
    p.write_text(cut)
    r, rej, n, chunks = collect(read_mystrom_json, p, ReadContext(system_id="s"))
    assert n == 1 and r.p_w.tolist() == [312.4] and rej.empty
    assert sum(c.rows_held for c in chunks) == 1
    p.write_text(full[: full.index("T10:01") + 5])  # a cut stamp "...T10:0"
    r, rej, n, chunks = collect(read_mystrom_json, p, ReadContext(system_id="s"))
    assert n == 1 and sum(c.rows_held for c in chunks) == 1
    p.write_text(full)  # complete: the line is read
    r, rej, n, chunks = collect(read_mystrom_json, p, ReadContext(system_id="s"))
    assert r.p_w.tolist() == [312.4, 24.1] and sum(c.rows_held for c in chunks) == 0
    p.write_text(cut)
    settle(p)  # closed for good without a final newline: the last line is read as written
    r, rej, n, chunks = collect(read_mystrom_json, p, ReadContext(system_id="s"))
    assert r.p_w.tolist() == [312.4] and sum(c.rows_held for c in chunks) == 0
    assert rej.source_row.tolist() == [2] and rej.reason.iloc[0].startswith("invalid JSON")


def test_line_blocks_gzip_by_magic_bytes_and_chunking(tmp_path):
    body = "".join(f"line{i}\n" for i in range(1, 50_001)).encode()
    p = tmp_path / "no_suffix.log"  # gzip without .gz: detected by magic bytes
    p.write_bytes(gzip.compress(body))
    blocks = list(iter_line_blocks(p, chunk_rows=10_000))
    assert len(blocks) > 2  # bounded chunks, not the whole file
    nos = np.concatenate([b.line_no for b in blocks])
    np.testing.assert_array_equal(nos, np.arange(1, 50_001))
    assert blocks[-1].text(len(blocks[-1]) - 1) == "line50000"


def test_localize_fixed_offset():
    naive = pd.Series(pd.to_datetime(["2024-03-31 02:30", "2024-10-27 02:30"]))
    ts, bad, _ = localize(naive, "Etc/GMT-1")  # UTC+01:00 all year: no gap, no ambiguity
    assert not bad.any()
    assert list(ts) == [utc("2024-03-31 01:30"), utc("2024-10-27 01:30")]


def test_localize_dst_gap_is_rejected():
    naive = pd.Series(pd.to_datetime(["2024-03-31 01:45", "2024-03-31 02:15", "2024-03-31 03:00"]))
    ts, bad, reasons = localize(naive, "Europe/Berlin")
    assert bad.tolist() == [False, True, False]
    assert "does not exist in Europe/Berlin" in reasons[1]
    assert ts[0] == utc("2024-03-31 00:45") and ts[2] == utc("2024-03-31 01:00")


def test_localize_ambiguous_twice_first_is_dst_once_is_rejected():
    # Fall back 2024-10-27 03:00 CEST -> 02:00 CET: 02:00-02:59 local occurs twice.
    naive = pd.Series(pd.to_datetime(["2024-10-27 02:15", "2024-10-27 02:30", "2024-10-27 02:15"]))
    ts, bad, reasons = localize(naive, "Europe/Berlin", order=np.array([10, 11, 12]))
    assert bad.tolist() == [False, True, False]
    assert "ambiguous local time" in reasons[1]
    assert ts[0] == utc("2024-10-27 00:15")  # first occurrence: CEST (UTC+2)
    assert ts[2] == utc("2024-10-27 01:15")  # second: CET (UTC+1)


def test_localize_ambiguity_follows_file_order_not_position():
    naive = pd.Series(pd.to_datetime(["2024-10-27 02:15", "2024-10-27 02:15"]))
    ts, bad, _ = localize(naive, "Europe/Berlin", order=np.array([9, 3]))  # 2nd row came first
    assert not bad.any()
    assert ts[1] == utc("2024-10-27 00:15") and ts[0] == utc("2024-10-27 01:15")


def test_to_float_reasons():
    v, bad, reasons = to_float(pd.Series(["1.5", "abc", "", "nan", "-3"]), "power")
    assert bad.tolist() == [False, True, True, True, False]
    assert v[0] == 1.5 and v[4] == -3.0  # negative power kept as is
    assert reasons[1] == "field 'power': 'abc' is not a number"
    assert reasons[2] == "field 'power': empty or missing"
    assert "not a finite number" in reasons[3]


def test_parse_time_strings_mixed_forms():
    s = pd.Series(
        ["2024-05-01T10:00:00Z", "2024-05-01T12:00:00+02:00", "1714557600", "2024-05-01 12:00", "x"]
    )
    aware, naive, bad, reasons = parse_time_strings(s, "ts")
    assert bad.tolist() == [False, False, False, False, True]
    assert aware[0] == aware[1] == aware[2] == utc("2024-05-01 10:00")
    assert naive[3] == pd.Timestamp("2024-05-01 12:00") and pd.isna(aware[3])
    assert reasons[4] == "field 'ts': 'x' is not a time"


def test_map_devices_rules(tmp_path):
    ctx = ReadContext(systems={"s1": {"device_ids": ["AA:BB"]}})
    sid, bad, reasons = map_devices(pd.Series(["aa:bb", "cc"]), ctx, tmp_path / "f")
    assert list(sid) == ["s1", None] and bad.tolist() == [False, True]
    assert reasons[1] == "no system for device 'cc' (add it to systems.toml device_ids)"
    with pytest.raises(IngestError, match="f: no system for this file"):
        map_devices(None, ReadContext(), tmp_path / "f")


# --------------------------------------------------------------------------------------------
# Corrupted input: no traceback, every non-blank line accounted for with a reason.

_CLEAN = {
    "mystrom-json": '{"ts": "2024-05-01T10:00:00Z", "power": 312.4, "temperature": 24.1}\n'
    '{"ts": 1714557660, "power": 300, "mac": "plug-1"}\n',
    "mystrom-csv": "timestamp,power,Ws,relay,temperature\n"
    "2024-05-01T10:00:00Z,312.4,311.9,true,24.1\n1714557660,300,1,true,\n",
    "shelly-gen1": '{"mac": "plug-1", "unixtime": 1714557600, "meters": [{"power": 3.5, '
    '"is_valid": true, "timestamp": 1714564800, "total": 60}]}\n',
    "shelly-gen2": '{"id": 1, "src": "plug-1", "result": {"apower": 10, "aenergy": '
    '{"total": 1.5, "minute_ts": 1714557660}, "temperature": {"tC": 40}}}\n',
    "tasmota": 'tele/plug-1/SENSOR {"Time": "2024-05-01T12:00:00", "ENERGY": {"Total": 1.5, '
    '"Power": 312}}\ntele/plug-1/LWT Online\n',
    "homeassistant": "entity_id,state,last_changed\nplug-1,312.4,2024-05-01T10:00:00.000Z\n"
    "plug-1,unknown,2024-05-01T10:01:00.000Z\n",
}
_HEADER = {"mystrom-csv": 1, "homeassistant": 1}


def _corrupt_strategy():
    from hypothesis import strategies as st

    junk = st.sampled_from(
        [b"\n", b",", b"{", b'"', b"\x00", b"nan", b"\r", b"\r\n", b"\xff\xfe", b"}", b" ", b"-"]
    )
    edit = st.tuples(st.floats(0, 1), st.integers(0, 10_000), junk | st.binary(max_size=4))
    return st.sampled_from(sorted(_CLEAN)), st.lists(edit, max_size=6), st.integers(1, 4)


def _apply(data: bytes, edits) -> bytes:
    b = bytearray(data)
    for op, pos, junk in edits:
        if not b:
            break
        i = pos % len(b)
        if op < 0.35:
            b[i : i + 1] = junk
        elif op < 0.55:
            del b[i : i + 1 + pos % 7]
        elif op < 0.85:
            b[i:i] = junk
        else:
            del b[i:]
    return bytes(b)


def test_corrupted_files_never_raise_unexpected(tmp_path_factory):
    from hypothesis import HealthCheck, given, settings

    from mpvbench.errors import MpvbenchError
    from mpvbench.ingest.readers import READERS

    fmt_st, edits_st, repeat_st = _corrupt_strategy()
    systems = {"b1": {"device_ids": ["plug-1"], "timezone": "Europe/Berlin"}}
    folder = tmp_path_factory.mktemp("corrupt")

    @settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(fmt=fmt_st, edits=edits_st, repeat=repeat_st)
    def check(fmt, edits, repeat):
        text = _CLEAN[fmt]
        header, body = text.split("\n", 1) if fmt in _HEADER else ("", text)
        data = _apply(((header + "\n") if header else "").encode() + body.encode() * repeat, edits)
        path = folder / "f.dat"
        path.write_bytes(data)
        for ctx in (
            ReadContext(systems=systems, chunk_rows=2),
            ReadContext(system_id="b1", tz="Europe/Berlin", chunk_rows=3),
        ):
            try:
                chunks = list(READERS[fmt](path, ctx))
            except MpvbenchError:
                continue  # a whole-file problem, reported by name (e.g. header destroyed)
            total = sum(c.rows_held for c in chunks)  # an unterminated last line held back
            for c in chunks:
                # rows_combined: polled samples of one device interval (Shelly stamps)
                assert c.rows_read == (
                    len(c.readings) + c.rows_combined + len(c.rejects) + c.rows_skipped
                )
                assert c.rows_joined == 0
                assert c.rejects.reason.map(lambda r: isinstance(r, str) and r != "").all()
                assert c.readings.ts.notna().all() and c.readings.p_w.notna().all()
                total += c.rows_read
            # blank = empty or a lone "\r" (docs/formats.md); a BOM-only first line is blank too
            lines = [ln for ln in data.split(b"\n") if ln not in (b"", b"\r")]
            if (
                lines
                and data.startswith(b"\xef\xbb\xbf")
                and lines[0] in (b"\xef\xbb\xbf", b"\xef\xbb\xbf\r")
            ):
                lines = lines[1:]
            assert total == max(0, len(lines) - _HEADER.get(fmt, 0))

    check()


def test_raw_lines_after_a_stray_carriage_return(tmp_path):
    """After a lone '\\r' inside a line, raw texts must still be those of the rows' own lines.

    Text-mode iteration (``open(newline="")``) splits at the lone '\\r' and hands back the
    previous line's text for every later row number; raw_lines numbers lines as the readers do.
    """
    from mpvbench.ingest.readers._common import raw_lines
    from mpvbench.ingest.readers.mystrom import read_mystrom_csv

    body = (
        b"timestamp,power,Ws,relay,temperature\r\n"
        b"2024-05-01T10:00:00Z,1,1,true,20\r\n"
        b"2024-05-01T10:01:00Z,2\r,1,true,20\r\n"  # stray CR inside the line
        b"2024-05-01T10:02:00Z,x,1,true,20\r\n"
        b"2024-05-01T10:03:00Z,y,1,true,20\r\n"
    )
    for name, data in (("a.csv", body), ("b.csv.gz", gzip.compress(body))):
        p = tmp_path / name
        p.write_bytes(data)
        _, rej, _, _ = collect(read_mystrom_csv, p, ReadContext(system_id="s"))
        got = raw_lines(p, set(rej.source_row))
        assert got == dict(zip(rej.source_row, rej.raw))
        assert got[4] == "2024-05-01T10:02:00Z,x,1,true,20"
        assert got[5] == "2024-05-01T10:03:00Z,y,1,true,20"
        with open(p if name.endswith("csv") else p, "rb") as fh:
            head = fh.read(2)
        if head != b"\x1f\x8b":
            with open(p, encoding="utf-8", newline="") as fh:
                text_mode = dict(enumerate((ln.rstrip("\r\n") for ln in fh), start=1))
            assert text_mode[5] != got[5]  # the text-mode numbering is off by one here


def test_variable_maps_drive_field_names_and_units(tmp_path, monkeypatch):
    """Each reader's VARIABLE_MAP is the one mapping it reads by: change it, the output follows."""
    from mpvbench.ingest.readers import mystrom, shelly, tasmota

    p = tmp_path / "t.log"
    p.write_text('tele/p/SENSOR {"Time":"2024-05-01T12:00:00","ENERGY":{"Total":2.5,"Power":7}}\n')
    ctx = ReadContext(system_id="s", tz="UTC")
    assert collect(tasmota.read_tasmota, p, ctx)[0].e_wh.tolist() == [2500.0]
    monkeypatch.setitem(tasmota.VARIABLE_MAP, "ENERGY.Total", ("e_wh", 1.0))  # a Wh counter
    assert collect(tasmota.read_tasmota, p, ctx)[0].e_wh.tolist() == [2.5]

    g = tmp_path / "g.jsonl"
    g.write_text('{"unixtime": 1714557600, "meters": [{"power": 5, "total": 120}]}\n')
    assert collect(shelly.read_shelly_gen1, g, ctx)[0].e_wh.tolist() == [2.0]
    monkeypatch.setitem(shelly.GEN1_VARIABLE_MAP, "meters[0].total", ("e_wh", 1.0))
    assert collect(shelly.read_shelly_gen1, g, ctx)[0].e_wh.tolist() == [120.0]

    m = tmp_path / "m.jsonl"
    m.write_text('{"ts": 1714557600, "power": 1.0, "Ws": 3.0}\n')
    monkeypatch.delitem(mystrom.VARIABLE_MAP, "power")
    monkeypatch.setitem(mystrom.VARIABLE_MAP, "Ws", ("p_w", 2.0))
    monkeypatch.setattr(
        mystrom,
        "_JSON_SCHEMA",
        mystrom._JSON_SCHEMA.append(pa.field("Ws", pa.float64())),
    )
    assert collect(mystrom.read_mystrom_json, m, ctx)[0].p_w.tolist() == [6.0]


@pytest.mark.parametrize("chunk_rows", [1, 7, 500, 100_000])
def test_autumn_dst_repeated_wall_times_pair_across_chunks(tmp_path, chunk_rows):
    """A 5-second log across the fall-back hour: both occurrences of every repeated wall time
    are read, whatever the chunk size (first = CEST, second = CET); a wall time of the hour
    that occurs once is still rejected, at the end of the file."""
    from mpvbench.ingest.readers.mystrom import read_mystrom_json

    utc_ts = pd.date_range("2024-10-27 00:00", "2024-10-27 01:59:55", freq="5s", tz="UTC")
    wall = utc_ts.tz_convert("Europe/Berlin").tz_localize(None)
    lines = [f'{{"ts": "{w:%Y-%m-%dT%H:%M:%S}", "power": {i}}}' for i, w in enumerate(wall)]
    lines.append('{"ts": "2024-10-27T02:59:59", "power": -1}')  # in the hour, once
    p = tmp_path / "dst.jsonl"
    p.write_text("\n".join(lines) + "\n")
    ctx = ReadContext(system_id="s", tz="Europe/Berlin", chunk_rows=chunk_rows)
    r, rej, n, _ = collect(read_mystrom_json, p, ctx)
    assert n == len(lines) == 1441
    assert len(r) == 1440
    got = r.sort_values("source_row")
    assert got.ts.tolist() == list(utc_ts)
    assert got.p_w.tolist() == list(range(1440))
    assert rej.source_row.tolist() == [1441]
    assert "occurs once" in rej.reason.iloc[0]
