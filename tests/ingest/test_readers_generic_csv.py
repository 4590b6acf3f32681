"""Generic CSV reader with a systems.toml column mapping."""

from __future__ import annotations

import gzip

import pytest

from mpvbench.errors import ConfigError, IngestError
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers.generic_csv import read_generic_csv
from tests.ingest.test_readers_common import collect, utc

MAPPING = {
    "ts": "Zeit",
    "p_kw": "Leistung",
    "e_kwh": "Zaehler",
    "ts_format": "%d.%m.%Y %H:%M",
    "delimiter": ";",
    "decimal": ",",
    "skip_rows": 1,
}


def test_generic_csv_mapping(tmp_path):
    p = tmp_path / "export.csv.gz"
    body = (
        "# exported by a logger\n"
        "Zeit;Leistung;Zaehler\n"
        "01.05.2024 12:00;0,3124;1.234,5\n"
        "01.05.2024 12:01;x;1\n"
        "2024-05-01;1;1\n"
    )
    p.write_bytes(gzip.compress(body.encode()))
    ctx = ReadContext(
        system_id="g", options={"csv": MAPPING}, systems={"g": {"timezone": "Europe/Berlin"}}
    )
    r, rej, n, _ = collect(read_generic_csv, p, ctx)
    assert n == 3
    assert r.ts.tolist() == [utc("2024-05-01 10:00")]
    assert r.p_w.iloc[0] == pytest.approx(312.4, abs=1e-9)  # kW -> W
    assert r.e_wh.iloc[0] == pytest.approx(1_234_500.0, abs=1e-6)  # kWh -> Wh, '.' thousands
    reasons = dict(zip(rej.source_row, rej.reason))
    assert reasons == {
        4: "field 'Leistung': 'x' is not a number",
        5: "field 'Zeit': '2024-05-01' is not a time",
    }


def test_generic_csv_errors(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("t,p\n2024-05-01T10:00:00Z,1\n")
    with pytest.raises(IngestError, match="needs a system"):
        collect(read_generic_csv, p, ReadContext(options={"csv": {"ts": "t", "p_w": "p"}}))
    with pytest.raises(ConfigError, match="not a column"):
        collect(
            read_generic_csv,
            p,
            ReadContext(system_id="g", options={"csv": {"ts": "t", "p_w": "q"}}),
        )
    r, _, _, _ = collect(
        read_generic_csv, p, ReadContext(system_id="g", options={"csv": {"ts": "t", "p_w": "p"}})
    )
    assert r.ts.tolist() == [utc("2024-05-01 10:00")] and r.p_w.tolist() == [1.0]


# Shelly EM / 3EM em_data.csv download (Gen1 API /emeter/<i>/em_data.csv): UTC stamps, energy
# per 10-minute interval.
EM_DATA = (
    "Date/time UTC,Active energy Wh,Returned energy Wh,Min V,Max V\n"
    "2024-05-01 10:00,1.5,51.5,229.1,232.4\n"  # net -50 Wh in 600 s = -300 W
    "2024-05-01 10:10,2.0,62.0,229.0,232.0\n"  # -60 Wh -> -360 W
    "2024-05-01 10:20,x,10.0,229.0,232.0\n"
    "2024-05-01 10:30,40.0,0.0,229.0,232.0\n"  # +40 Wh -> 240 W
)


def test_shelly_em_data_csv_mean_power_over_interval(tmp_path):
    from mpvbench.ingest.detect import detect_format
    from mpvbench.ingest.readers.generic_csv import read_shelly_em_csv

    p = tmp_path / "em_data.csv"
    p.write_text(EM_DATA)
    assert detect_format(p) == "shelly-em-csv"
    r, rej, n, _ = collect(read_shelly_em_csv, p, ReadContext(system_id="em"))
    assert n == 4
    assert r.ts.tolist() == [
        utc("2024-05-01 10:00"),
        utc("2024-05-01 10:10"),
        utc("2024-05-01 10:30"),
    ]
    assert r.p_w.tolist() == [pytest.approx(-300.0), pytest.approx(-360.0), pytest.approx(240.0)]
    assert (r.interval_s == 600.0).all() and r.e_wh.isna().all()
    assert rej.reason.tolist() == ["field 'Active energy Wh': 'x' is not a number"]


def test_generic_csv_energy_per_interval_with_end_stamps(tmp_path):
    p = tmp_path / "meter.csv"
    p.write_text(
        "end,kwh\n"
        "2024-05-01T10:15:00Z,0.025\n"  # 25 Wh over the 15 min ending 10:15 -> 100 W from 10:00
        "2024-05-01T10:30:00Z,0.05\n"
    )
    mapping = {"ts": "end", "e_interval_kwh": "kwh", "interval_s": 900, "ts_marks": "end"}
    r, rej, _, _ = collect(
        read_generic_csv, p, ReadContext(system_id="m", options={"csv": mapping})
    )
    assert rej.empty
    assert r.ts.tolist() == [utc("2024-05-01 10:00"), utc("2024-05-01 10:15")]
    assert r.p_w.tolist() == [pytest.approx(100.0), pytest.approx(200.0)]
    assert (r.interval_s == 900.0).all()


def test_generic_csv_mean_power_with_end_stamps_derives_interval(tmp_path):
    p = tmp_path / "means.csv"
    p.write_text("t,w\n2024-05-01T10:05:00Z,10\n2024-05-01T10:10:00Z,20\n2024-05-01T10:15:00Z,30\n")
    mapping = {"ts": "t", "p_w": "w", "ts_marks": "end"}
    r, _, _, _ = collect(read_generic_csv, p, ReadContext(system_id="m", options={"csv": mapping}))
    assert r.ts.tolist()[0] == utc("2024-05-01 10:00") and (r.interval_s == 300.0).all()


def test_generic_csv_bad_interval_options(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("t,w\n2024-05-01T10:05:00Z,10\n")
    for bad in ({"ts_marks": "middle"}, {"interval_s": -5}):
        mapping = {"ts": "t", "p_w": "w", **bad}
        with pytest.raises(ConfigError, match=r"\[systems\.m\.csv\]"):
            collect(read_generic_csv, p, ReadContext(system_id="m", options={"csv": mapping}))


def test_one_unbalanced_quote_quarantines_its_line_only(tmp_path):
    """One `"` left open in a 60,000-line CSV: that line is a reject, every other line is read."""
    from mpvbench.ingest.readers.mystrom import read_mystrom_csv

    lines = ["timestamp,power,Ws,relay,temperature"]
    for i in range(60_000):
        lines.append(f"{1714557600 + i},{i % 500},1,true,20")
    lines[30_001] = '1714587600,"12,1,true,20'
    p = tmp_path / "big.csv"
    p.write_text("\n".join(lines) + "\n")
    r, rej, n, _ = collect(read_mystrom_csv, p, ReadContext(system_id="s", chunk_rows=20_000))
    assert n == 60_000 and len(r) == 59_999
    assert rej.source_row.tolist() == [30_002]
    assert rej.raw.tolist() == ['1714587600,"12,1,true,20']
    assert "unbalanced quote" in rej.reason.iloc[0]
