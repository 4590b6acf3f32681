"""Format detection."""

from __future__ import annotations

import gzip

import pytest

from mpvbench.ingest.detect import detect_format

SAMPLES = {
    "a.jsonl": (
        '{"ts": "2024-05-01T10:00:00Z", "power": 312.4, "Ws": 311.9, "relay": true, "temperature": 24.1}\n',
        "mystrom-json",
    ),
    "b.csv": (
        "timestamp,power,Ws,relay,temperature\n2024-05-01T10:00:00Z,1,1,true,20\n",
        "mystrom-csv",
    ),
    "c.jsonl": (
        '{"mac": "A8", "unixtime": 1714557600, "meters": [{"power": 1, "total": 2}]}\n',
        "shelly-gen1",
    ),
    "d.jsonl": (
        '{"id": 0, "apower": 1.0, "aenergy": {"total": 1}, "ts": 1714557600}\n',
        "shelly-gen2",
    ),
    "e.jsonl": ('{"id": 1, "src": "shellyplus1pm-x", "result": {"apower": 1.0}}\n', "shelly-gen2"),
    "f.log": (
        'tele/plug/LWT Online\ntele/plug/SENSOR {"Time": "2024-05-01T12:00:00", "ENERGY": {"Power": 1}}\n',
        "tasmota",
    ),
    "g.jsonl": ('{"Time": "2024-05-01T12:00:00", "ENERGY": {"Power": 1, "Total": 2}}\n', "tasmota"),
    "history.csv": (
        "entity_id,state,last_changed\nsensor.p,1,2024-05-01T10:00:00Z\n",
        "homeassistant",
    ),
    "p_watt_5min.csv": ("time,1a,1b\n2024-01-01 00:00:00,0,0\n", "mpvbench"),
    "t_celsius.csv": ("time,1a\n2024-01-01 00:00:00,20\n", "mpvbench"),
    "01a_mpv_metadata.md": ("# Technical Overview: 01MPV\n", "mpvbench-metadata"),
    "00_pf_mpv_metadata.md": ("### MPVBench in Pforzheim\n", "mpvbench-metadata"),
    "systems.toml": ("[systems.a]\n", "systems-toml"),
    "README.md": ("# A dataset\n\nSome text, power, time\n", None),
    "LICENSE": ("MIT License\n", None),
    "answer_key.json": ('{"faults": [{"kind": "outage", "power": 0, "ts": "x"}]}\n', None),
    "answer_key2.json": ('[{"kind": "outage"}]\n', None),
    "plain.csv": ("ts,p\n2024-05-01T10:00:00Z,1\n", None),  # generic CSV is never detected
    "empty.csv": ("", None),
}


@pytest.mark.parametrize("name", sorted(SAMPLES))
@pytest.mark.parametrize("gz", [False, True])
def test_detect(tmp_path, name, gz):
    text, expected = SAMPLES[name]
    p = tmp_path / (name + (".gz" if gz else ""))
    p.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    assert detect_format(p) == expected


def test_detect_gzip_without_suffix_and_binary(tmp_path):
    p = tmp_path / "log.dat"
    p.write_bytes(gzip.compress(SAMPLES["history.csv"][0].encode()))
    assert detect_format(p) == "homeassistant"
    q = tmp_path / "img.png"
    q.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00")
    assert detect_format(q) is None


@pytest.mark.shared
def test_detect_real_release(mpvbench_release):
    found = {p.name: detect_format(p) for p in mpvbench_release.iterdir()}
    assert found["p_watt.csv"] == found["t_celsius.csv"] == "mpvbench"
    assert {k for k, v in found.items() if v == "mpvbench-metadata"} == {
        f"{s}_mpv_metadata.md" for s in ("00_ka", "00_pf", "01a", "01b", "01c", "02a", "02b")
    }


def test_resolve_format_forces_the_systems_format_however_matched(tmp_path):
    from mpvbench.ingest.detect import resolve_format
    from mpvbench.ingest.systems_toml import parse_systems_toml

    cfg = parse_systems_toml(
        {
            "systems": {
                "pat": {"format": "generic-csv", "files": ["logs/pat-*.csv"]},
                "folder": {"format": "generic-csv"},
                "dev": {"format": "tasmota", "device_ids": ["plug-7"]},
                "plain": {"files": ["plain.csv"]},
            }
        }
    )
    csv_body = "timestamp,power,Ws,relay,temperature\n2024-05-01T10:00:00Z,1,1,true,20\n"
    (tmp_path / "logs").mkdir()
    (tmp_path / "folder").mkdir()
    a = tmp_path / "logs" / "pat-1.csv"
    b = tmp_path / "folder" / "x.csv"
    c = tmp_path / "bare.jsonl"
    d = tmp_path / "plain.csv"
    for f in (a, b, d):
        f.write_text(csv_body)
    c.write_text('tele/plug-7/SENSOR {"Time":"2024-05-01T12:00:00","ENERGY":{"Power":1}}\n')
    fmt, sid, note = resolve_format(a, "logs/pat-1.csv", cfg, detect_format(a))
    assert (fmt, sid) == ("generic-csv", "pat")
    assert note == (
        "format 'generic-csv' from systems.toml [systems.pat] (matched by files pattern; "
        "detected: mystrom-csv)"
    )
    assert resolve_format(b, "folder/x.csv", cfg, detect_format(b))[:2] == ("generic-csv", "folder")
    fmt, sid, note = resolve_format(c, "bare.jsonl", cfg, detect_format(c))
    assert (fmt, sid) == ("tasmota", "dev") and "device id 'plug-7'" in note
    assert resolve_format(d, "plain.csv", cfg, detect_format(d)) == ("mystrom-csv", None, None)
    assert resolve_format(d, "plain.csv", None, "mystrom-csv") == ("mystrom-csv", None, None)


@pytest.mark.parametrize(
    "name, data, reason",
    [
        ("deep.jsonl", b"[" * 100_000 + b"]" * 100_000 + b"\n", "not a supported format"),
        ("deep2.jsonl", b'{"a":' * 50_000 + b"1" + b"}" * 50_000 + b"\n", "nested too deeply"),
        ("u32.csv", "timestamp,power\n1,2\n".encode("utf-32"), "UTF-32 LE text (byte-order mark)"),
        ("u16nobom.csv", "timestamp,power\n1,2\n".encode("utf-16-le"), "UTF-16 text without"),
        ("bin.log", b"tele/p/SENSOR {}\n\x00\x01\x02" * 10, "binary content (NUL bytes"),
        ("empty.log", b"", "empty file"),
    ],
)
def test_unreadable_files_have_a_reason_not_a_traceback(tmp_path, name, data, reason):
    from mpvbench.ingest.detect import explain_format

    p = tmp_path / name
    p.write_bytes(data)
    fmt, why = explain_format(p)
    assert fmt is None and why.startswith(reason) or reason in why
    assert detect_format(p) is None


@pytest.mark.parametrize("encoding", ["utf-16-le", "utf-16-be"])
def test_utf16_with_a_byte_order_mark_is_read_as_text(tmp_path, encoding):
    """Windows PowerShell 5.1's ``Out-File`` and ``>`` write UTF-16 LE with a mark (CRLF)."""
    from mpvbench.ingest.readers._common import raw_lines, text_encoding

    text = "timestamp,power,Ws,relay,temperature\r\n2024-05-01T10:00:00Z,312.4,311.9,true,24.1\r\n"
    bom = "\ufeff".encode(encoding)
    p = tmp_path / "plug.csv"
    p.write_bytes(bom + text.encode(encoding))
    assert detect_format(p) == "mystrom-csv"
    assert text_encoding(p) == encoding.upper().replace("UTF-16-", "UTF-16 ")
    assert raw_lines(p, {2}) == {2: "2024-05-01T10:00:00Z,312.4,311.9,true,24.1"}
    (tmp_path / "plain.csv").write_text(text)
    assert text_encoding(tmp_path / "plain.csv") is None


def test_non_utf8_file_name(tmp_path):
    import os

    from mpvbench.ingest.detect import explain_format

    raw = os.fsencode(str(tmp_path)) + b"/log-\xff.jsonl"
    with open(raw, "wb") as fh:
        fh.write(b'{"ts": 1714557600, "power": 1}\n')
    fmt, why = explain_format(tmp_path / os.fsdecode(b"log-\xff.jsonl"))
    assert fmt is None and why.startswith("file name is not valid UTF-8")


@pytest.mark.parametrize(
    "line, fmt",
    [
        (
            '12:00:05.120 MQT: tele/p/SENSOR = {"Time":"2024-05-01T12:00:05","ENERGY":{"Power":1}}',
            "tasmota",
        ),
        (
            'shellyplus1pm-x/events/rpc {"src":"x","method":"NotifyStatus","params":{"ts":1}}',
            "shelly-gen2",
        ),
        ('shellyplus1pm-x/status/switch:0 {"id":0,"apower":1}', "shelly-gen2"),
        ('{"src":"x","method":"NotifyFullStatus","params":{"ts":1,"em:0":{}}}', "shelly-gen2"),
        ('{"id":1,"src":"x","result":{"em1:0":{"act_power":1}}}', "shelly-gen2"),
    ],
)
def test_detect_recorded_variants(tmp_path, line, fmt):
    p = tmp_path / "x.log"
    p.write_text(line + "\n")
    assert detect_format(p) == fmt
