"""Vendor files as owners really get them, not as a reader would like them.

* Shelly EM ``em_data.csv`` downloaded from the device (Gen1 API ``/emeter/<i>/em_data.csv``):
  the columns name the channel, ``Active energy Wh (1)``, ``Returned energy Wh (1)`` (``(2)`` for
  the second clamp, ``(A)``..``(C)`` the phases of a 3EM); two downloads concatenated repeat
  the header line.
* Windows PowerShell 5.1: ``Export-Csv`` writes ``#TYPE System.Management.Automation.
  PSCustomObject`` before the header and quotes every field; ``Out-File`` and ``>`` / ``>>``
  write UTF-16 LE with a byte-order mark (and CRLF line ends); Notepad's "Unicode big endian"
  writes UTF-16 BE with a mark.

Every fixture is written here from the documented payloads, with its exact UTC stamps and values
asserted, and the accounting invariant checked for every file.
"""

from __future__ import annotations

import json

import pytest

import mpvbench
from mpvbench.cli import cli
from mpvbench.ingest.pipeline import ingest
from tests.ingest.test_readers_common import settle, utc

# -- the fixtures --------------------------------------------------------------------------------
#: Shelly EM (Gen1), channel 2 on the PV circuit, 10-min records of one morning (UTC), as
#: downloaded from the device's web UI; the PV's generation is the returned energy.
EM_CH2 = (
    "Date/time UTC,Active energy Wh (2),Returned energy Wh (2),Min V,Max V\n"
    "2024-06-01 05:00,0.00,4.50,229.8,231.6\n"
    "2024-06-01 05:10,0.00,9.00,230.1,232.0\n"
    "2024-06-01 05:20,0.00,15.75,230.0,232.4\n"
    "2024-06-01 05:30,0.10,21.60,229.5,231.9\n"
)
#: The same device's download of the next hour appended to the first (cat a.csv b.csv), which
#: repeats the header; the second download starts with the last record of the first.
EM_CONCATENATED = (
    EM_CH2
    + "Date/time UTC,Active energy Wh (2),Returned energy Wh (2),Min V,Max V\n"
    + "2024-06-01 05:30,0.10,21.60,229.5,231.9\n"
    + "2024-06-01 05:40,0.00,28.20,230.3,232.8\n"
    + "2024-06-01 05:50,0.00,34.80,230.2,232.6\n"
)
#: PowerShell 5.1 polling a myStrom switch every 10 s:
#:   [pscustomobject]@{timestamp=(Get-Date).ToUniversalTime().ToString('o'); power=$r.power;
#:     Ws=$r.Ws; relay=$r.relay; temperature=$r.temperature} | Export-Csv plug.csv -Append
PS_EXPORT_CSV = (
    "#TYPE System.Management.Automation.PSCustomObject\r\n"
    '"timestamp","power","Ws","relay","temperature"\r\n'
    '"2024-06-01T10:00:00.4817230Z","412.3","411.9","True","31.25"\r\n'
    '"2024-06-01T10:00:10.5021417Z","415.8","415.1","True","31.31"\r\n'
    '"2024-06-01T10:00:20.4990012Z","409.7","410.2","True","31.37"\r\n'
)
DEVICE = "shellyplusplugs-e8db84d5a1b2"


def _gen2(ts: float, apower: float, total: float) -> str:
    """A ``Switch.GetStatus`` response of a Plus Plug S, as PowerShell's ConvertTo-Json
    -Compress writes it, with the collector's stamp added."""
    return json.dumps(
        {
            "ts": ts,
            "id": 1,
            "src": DEVICE,
            "result": {
                "id": 0,
                "source": "init",
                "output": True,
                "apower": apower,
                "voltage": 231.4,
                "current": round(apower / 231.4, 3),
                "aenergy": {
                    "total": total,
                    "by_minute": [0, 0, 0],
                    "minute_ts": int(ts) // 60 * 60,
                },
                "temperature": {"tC": 38.2, "tF": 100.8},
            },
        },
        separators=(",", ":"),
    )


#: PowerShell 5.1: Invoke-RestMethod ... | ConvertTo-Json -Compress >> plug.jsonl (UTF-16 LE)
PS_OUT_FILE = "".join(
    _gen2(t, p, e) + "\r\n"
    for t, p, e in [
        (1717236000.0, 512.6, 20100.125),
        (1717236030.0, 518.0, 20104.400),
        (1717236060.0, 523.9, 20108.705),
    ]
)
#: A Home Assistant history.csv opened in Notepad and saved as "Unicode big endian".
HA_UTF16_BE = (
    "entity_id,state,last_changed\r\n"
    "sensor.balcony_power,288.4,2024-06-01T09:00:00.000Z\r\n"
    "sensor.balcony_power,301.2,2024-06-01T09:00:30.000Z\r\n"
)

SYSTEMS_TOML = f"""
[sites.home]
latitude_deg = 49.0
longitude_deg = 8.4
timezone = "Europe/Berlin"

[systems.em-pv]
site = "home"
files = ["em/*.csv"]
invert_power = true          # the PV feeds in: returned energy on the clamp

[systems.mystrom-pv]
site = "home"
files = ["mystrom/*.csv"]

[systems.plug]
site = "home"
device_ids = ["{DEVICE}"]

[systems.ha-pv]
site = "home"
files = ["ha/*.csv"]
device_ids = ["sensor.balcony_power"]
"""


def _write_variants(raw):
    (raw / "em").mkdir(parents=True)
    (raw / "mystrom").mkdir()
    (raw / "ha").mkdir()
    (raw / "systems.toml").write_text(SYSTEMS_TOML)
    (raw / "em" / "em_data.csv").write_text(EM_CH2)
    (raw / "em" / "em_data_concatenated.csv").write_text(EM_CONCATENATED.replace("05:", "06:"))
    (raw / "mystrom" / "plug.csv").write_bytes(PS_EXPORT_CSV.encode("ascii"))
    (raw / "plug.jsonl").write_bytes(b"\xff\xfe" + PS_OUT_FILE.encode("utf-16-le"))
    (raw / "ha" / "history.csv").write_bytes(b"\xfe\xff" + HA_UTF16_BE.encode("utf-16-be"))
    for path in raw.rglob("*"):
        if path.is_file():
            settle(path)


@pytest.fixture
def variants(tmp_path):
    raw = tmp_path / "raw"
    _write_variants(raw)
    report = ingest(raw, store=tmp_path / "store", progress=False)
    return report, mpvbench.open_store(tmp_path / "store")


def test_every_variant_is_ingested(variants):
    report, store = variants
    data = {f.path: f for f in report.files if f.format != "systems-toml"}
    assert sorted(data) == [
        "em/em_data.csv",
        "em/em_data_concatenated.csv",
        "ha/history.csv",
        "mystrom/plug.csv",
        "plug.jsonl",
    ]
    assert {f.path: f.status for f in data.values()} == dict.fromkeys(data, "ingested")
    for f in data.values():
        assert f.rows_read == (
            f.rows_accepted + f.rows_quarantined + f.rows_duplicate + f.rows_skipped
        ), f
        assert f.rows_quarantined == 0, f
    assert data["plug.jsonl"].format == "shelly-gen2"
    assert "UTF-16 LE" in data["plug.jsonl"].message
    assert data["ha/history.csv"].format == "homeassistant"
    assert "UTF-16 BE" in data["ha/history.csv"].message
    assert data["mystrom/plug.csv"].format == "mystrom-csv"
    assert data["em/em_data.csv"].format == "shelly-em-csv"
    concatenated = data["em/em_data_concatenated.csv"]
    # the repeated header is skipped, the record both downloads hold is an exact duplicate
    assert (concatenated.rows_read, concatenated.rows_accepted) == (8, 6)
    assert (concatenated.rows_skipped, concatenated.rows_duplicate) == (1, 1)
    # 1 of its 8 rows repeats an earlier line of the file: named, with the line
    assert [f.path for f in report.lossy] == ["em/em_data_concatenated.csv"]
    (why,) = concatenated.loss["reasons"]
    assert why == {
        "reason": "exact duplicate of an earlier line of this file",
        "rows": 1,
        "line": 7,
        "example": "2024-06-01 06:30,0.10,21.60,229.5,231.9",
    }
    assert store.check() == []
    assert report.outcome() == (
        "ingested 18 readings of 4 systems from 6 files; 1 file lost more than 1% of its "
        "rows (see above)"
    )


def test_known_lines_have_their_exact_stamps_and_values(variants):
    _, store = variants
    r = store.readings().set_index(["system_id", "ts"])
    # EM: 4.50 Wh returned in 10 min = 27 W fed in, sign flipped by invert_power
    em = r.loc["em-pv"]
    assert em.loc[utc("2024-06-01 05:00"), "p_w"] == pytest.approx(4.50 * 6)
    assert em.loc[utc("2024-06-01 05:30"), "p_w"] == pytest.approx((21.60 - 0.10) * 6)
    assert em.loc[utc("2024-06-01 06:50"), "p_w"] == pytest.approx(34.80 * 6)
    assert (em.interval_s == 600.0).all() and len(em) == 10
    # PowerShell's round-trip stamps (7 fractional digits, Z): microseconds kept, UTC
    ms = r.loc["mystrom-pv"]
    assert ms.index.tolist() == [
        utc("2024-06-01 10:00:00.481723"),
        utc("2024-06-01 10:00:10.502141"),
        utc("2024-06-01 10:00:20.499001"),
    ]
    assert ms.p_w.tolist() == [412.3, 415.8, 409.7] and ms.temp_c.iloc[0] == 31.25
    # UTF-16 LE JSON lines with CRLF: the collector's stamps
    plug = r.loc["plug"]
    assert plug.index.tolist() == [
        utc("2024-06-01 10:00"),
        utc("2024-06-01 10:00:30"),
        utc("2024-06-01 10:01"),
    ]
    assert plug.p_w.tolist() == [512.6, 518.0, 523.9] and plug.e_wh.iloc[2] == 20108.705
    # UTF-16 BE Home Assistant export
    ha = r.loc["ha-pv"]
    assert ha.index.tolist() == [utc("2024-06-01 09:00"), utc("2024-06-01 09:00:30")]
    assert ha.p_w.tolist() == [288.4, 301.2]


def test_quarantined_raw_text_of_a_utf16_file_is_decoded(tmp_path):
    """Raw text kept in quarantine is the decoded line, numbered as the reader numbers it."""
    raw = tmp_path / "raw" / "plug"
    raw.mkdir(parents=True)
    text = PS_OUT_FILE.replace('"apower":518.0', '"apower":"n/a"')
    (raw / "log.jsonl").write_bytes(b"\xff\xfe" + text.encode("utf-16-le"))
    settle(raw / "log.jsonl")
    ingest(tmp_path / "raw", store=tmp_path / "store", progress=False)
    (q,) = mpvbench.open_store(tmp_path / "store").quarantine().itertuples()
    assert q.source_row == 2 and '"apower":"n/a"' in q.raw and q.raw.startswith('{"ts":')


def test_an_unmatched_file_names_its_device_and_the_lines_to_add(tmp_path):
    """The run says which device the file names and prints the systems.toml lines; pasted in,
    they make the next run ingest it."""
    from click.testing import CliRunner

    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "systems.toml").write_text(SYSTEMS_TOML.split("[systems.")[0])  # a site, no system
    (raw / "plug.jsonl").write_text(PS_OUT_FILE)
    settle(raw / "plug.jsonl")
    args = ["ingest", str(raw), "--store", str(tmp_path / "store"), "--no-progress"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 1
    err = result.stderr
    assert "Error: plug.jsonl: " in err and "no system for this file" in err
    lines = [ln.strip() for ln in err.splitlines()]
    k = lines.index("to give it a system, add to systems.toml:")
    assert lines[k + 1 : k + 3] == [f"[systems.{DEVICE}]", f'device_ids = ["{DEVICE}"]']
    last = err.strip().splitlines()[-1]
    assert last == (
        f"Error: {raw}: no data was ingested (1 file of a supported format (shelly-gen2) "
        "matches no system: add the systems.toml lines shown above)"
    )
    with open(raw / "systems.toml", "a") as fh:
        fh.write("\n" + "\n".join(lines[k + 1 : k + 3]) + "\n")
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert result.stdout.strip().splitlines()[-1] == (
        "ingested 3 readings of 1 system from 2 files"
    )
