"""Polled devices: statuses that repeat a coarse device stamp are samples of one interval.

The polled-plug fixture (``tests/ingest/_polled.py``) is a device simulated second by second; its
truth (power per second, counter per second) is the reference, never the reader's output.
"""

from __future__ import annotations

import gzip
import json
import os
import time

import numpy as np
import pandas as pd
import pytest

import mpvbench
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.pipeline import ingest
from mpvbench.ingest.readers.shelly import read_shelly_gen1, read_shelly_gen2
from tests.ingest._polled import DEVICE, START, polled_plug_log
from tests.ingest.test_readers_common import collect, settle, utc

SYSTEMS_TOML = f"""
[sites.home]
latitude_deg = 49.0
longitude_deg = 8.4
timezone = "Europe/Berlin"

[systems.plug]
site = "home"
device_ids = ["{DEVICE}"]
files = ["plug/*"]
"""


@pytest.fixture(scope="module")
def polled(tmp_path_factory):
    """The 4-day, 30-s curl log (11,520 lines) ingested into a store."""
    log = polled_plug_log(days=4)
    raw = tmp_path_factory.mktemp("polled") / "raw"
    (raw / "plug").mkdir(parents=True)
    (raw / "systems.toml").write_text(SYSTEMS_TOML)
    path = raw / "plug" / "plug.jsonl.gz"  # a finished log (gzip is complete by construction)
    path.write_bytes(gzip.compress(("\n".join(log.lines) + "\n").encode()))
    store = raw.parent / "store"
    report = ingest(raw, store=store, progress=False)
    return log, report, mpvbench.open_store(store)


def test_polled_plug_yields_one_reading_per_device_minute(polled):
    """11,520 polls, two per ``minute_ts``: 5,760 readings, one per minute, nothing quarantined,
    and the accounting invariant holds for the file and in the store.

    At night a poll can repeat the one before byte for byte (0 W, the counter still, the same
    0.1 V and 0.1 degC): such a line is an exact duplicate, as a line written twice would be,
    and its minute is the one status it repeats.
    """
    log, report, store = polled
    (f,) = [f for f in report.files if f.path == "plug/plug.jsonl.gz"]
    assert len(log.lines) == 11_520
    repeats = sum(a == b for a, b in zip(log.lines, log.lines[1:]))
    assert 0 < repeats < 100  # the fixture has some, at night (a test that can fail)
    assert (f.status, f.rows_read, f.rows_accepted) == ("ingested", 11_520, 11_520 - repeats)
    assert (f.rows_quarantined, f.rows_duplicate, f.rows_skipped) == (0, repeats, 0)
    assert f.rows_combined == 5_760 - repeats and f.rows_held == 0
    assert f.rows_read == f.rows_accepted + f.rows_quarantined + f.rows_duplicate + f.rows_skipped
    r = store.readings()
    assert len(r) == 5_760 and store.check() == []
    assert (r.ts.diff().dropna() == pd.Timedelta(minutes=1)).all()
    assert r.ts.iloc[0] == pd.Timestamp(START - 60, unit="s", tz="UTC")
    combined = r.n_samples.notna()
    assert combined.sum() == 5_760 - repeats and (r.n_samples[combined] == 2).all()
    assert (r.interval_s[combined] == 60.0).all()
    assert (r.p_w[~combined] == 0.0).all() and r.interval_s[~combined].isna().all()
    ingests = store.ingests()
    row = ingests[ingests.path.str.endswith("plug.jsonl.gz")].iloc[0]
    assert (row.rows_accepted, row.rows_combined, row.rows_quarantined) == (
        11_520 - repeats,
        5_760 - repeats,
        0,
    )


def test_polled_plug_power_is_the_minute_mean_and_energy_the_counter_delta(polled):
    """Each reading's power is the true mean over its minute, and the readings' energy over the
    four days equals the counter's delta.

    Tolerances: ``by_minute`` is written with 3 decimals of mWh, so a minute's energy is off by
    at most 0.0005 mWh, its mean power by 0.0005 * 0.06 = 3e-5 W; over 5,760 minutes the
    energy by at most 2.9 mWh.
    """
    log, _, store = polled
    r = store.readings()
    starts = np.array([int(t.timestamp()) for t in r.ts])
    truth = np.array([log.minute_mean_w(int(t)) if t >= START else 0.0 for t in starts])
    np.testing.assert_allclose(r.p_w.to_numpy(), truth, rtol=0, atol=3e-5)
    e_readings = float(r.p_w.sum()) * 60.0 / 3600.0  # one reading per minute
    e_counter = log.counter_at(int(starts[-1]) + 60) - log.counter_at(START)
    assert e_readings == pytest.approx(e_counter, abs=2.9e-3)
    assert e_counter > 10_000  # four sunny-ish days of an 800 W plug: a test that can fail
    # a known line: the minute 2024-06-02 12:00 UTC, polled at 12:01:0x and 12:01:3x
    noon = r.set_index("ts").loc[utc("2024-06-02 12:00")]
    k = int(np.searchsorted(log.poll_t, START + 86400 + 12 * 3600 + 60))
    first, second = json.loads(log.lines[k]), json.loads(log.lines[k + 1])
    assert first["aenergy"]["minute_ts"] == second["aenergy"]["minute_ts"] == START + 129_600
    assert noon.p_w == pytest.approx(first["aenergy"]["by_minute"][0] * 0.06, abs=1e-9)
    assert noon.e_wh == first["aenergy"]["total"]  # the counter of the first sample
    assert noon.temp_c == pytest.approx(
        (first["temperature"]["tC"] + second["temperature"]["tC"]) / 2
    )
    assert noon.source_row == k + 1 and noon.n_samples == 2


def test_combined_readings_do_not_depend_on_chunk_boundaries(tmp_path):
    """The two polls of a minute may lie in two chunks (blocks of about 64 KB): a run stays open
    across the boundary."""
    log = polled_plug_log(days=1)
    p = tmp_path / "plug.jsonl"
    p.write_text("\n".join(log.lines) + "\n")
    settle(p)
    whole, _, n, one = collect(read_shelly_gen2, p, ReadContext(system_id="plug"))
    pieces, _, n2, chunks = collect(
        read_shelly_gen2, p, ReadContext(system_id="plug", chunk_rows=7)
    )
    assert len(chunks) > 2 * len(one) and n == n2 == 2_880
    from mpvbench.ingest.readers._common import iter_line_blocks

    blocks = list(iter_line_blocks(p, chunk_rows=7))
    minute = [[json.loads(b.text(i))["aenergy"]["minute_ts"] for i in (0, -1)] for b in blocks]
    assert any(a[1] == b[0] for a, b in zip(minute, minute[1:]))  # a minute across a boundary
    pd.testing.assert_frame_equal(whole, pieces)
    assert whole.ts.nunique() == 1_440  # (a night poll repeated byte for byte: its copy too)


def test_an_inverted_polled_plug_gives_the_generation_positive(tmp_path):
    """A Plus Plug S mounted the wrong way round (``invert_power = true``): the device shows the
    inverter's power as negative ``apower`` and counts it in ``ret_aenergy``. The combined
    readings are the true minute means, positive, as for the plug mounted the right way; the
    counter is the returned-energy counter.

    The fixture is the polled-plug log with the generation moved to ``ret_aenergy`` and
    ``apower`` negated, as the Gen2 Switch status documents both. Tolerance as in the test of
    the plug mounted the right way (``by_minute`` has 3 decimals of mWh: 3e-5 W).
    """
    log = polled_plug_log(days=1)
    lines = []
    for line in log.lines:
        status = json.loads(line)
        status["apower"] = -status["apower"] if status["apower"] else 0.0
        status["ret_aenergy"] = status["aenergy"]
        status["aenergy"] = {
            "total": 0.0,
            "by_minute": [0.0, 0.0, 0.0],
            "minute_ts": status["ret_aenergy"]["minute_ts"],
        }
        lines.append(json.dumps(status, separators=(",", ":")))
    raw = tmp_path / "raw"
    (raw / "plug").mkdir(parents=True)
    (raw / "systems.toml").write_text(SYSTEMS_TOML + "invert_power = true\n")
    (raw / "plug" / "plug.jsonl.gz").write_bytes(gzip.compress(("\n".join(lines) + "\n").encode()))
    ingest(raw, store=tmp_path / "store", progress=False)
    r = mpvbench.open_store(tmp_path / "store").readings()
    assert len(r) == 1_440 and r.n_samples.notna().sum() > 1_400
    starts = np.array([int(t.timestamp()) for t in r.ts])
    truth = np.array([log.minute_mean_w(int(t)) if t >= START else 0.0 for t in starts])
    assert truth.max() > 300.0  # a sunny day: a test that can fail
    np.testing.assert_allclose(r.p_w.to_numpy(), truth, rtol=0, atol=3e-5)
    counter = np.array([log.counter_at(int(t) + 60) for t in starts[1:]])
    assert (r.e_wh.to_numpy()[1:] >= counter - 1e-3).all()  # the returned-energy counter


def _status(apower, total, minute_ts, *, by_minute=None, volt=230.0, tc=40.0, ts=None):
    aenergy = {"total": total, "minute_ts": minute_ts}
    if by_minute is not None:
        aenergy["by_minute"] = by_minute
    obj = {"id": 0, "apower": apower, "voltage": volt, "aenergy": aenergy}
    obj["temperature"] = {"tC": tc}
    if ts is not None:
        obj["ts"] = ts
    return json.dumps(obj)


T = 1_714_557_600  # 2024-05-01T10:00:00Z


def test_without_by_minute_the_reading_is_the_mean_of_the_samples(tmp_path):
    """A firmware or proxy that drops ``by_minute``: the mean of the polled powers."""
    p = tmp_path / "s.jsonl"
    lines = [
        _status(300.0, 10.0, T, tc=40.0),
        _status(330.0, 10.2, T, tc=41.0, volt=231.0),
        _status(360.0, 10.4, T, tc=42.0, volt=232.0),
        _status(100.0, 10.6, T + 60),
    ]
    p.write_text("\n".join(lines) + "\n")
    settle(p)
    r, rej, n, chunks = collect(read_shelly_gen2, p, ReadContext(system_id="s"))
    assert n == 4 and rej.empty and sum(c.rows_combined for c in chunks) == 2
    first = r.iloc[0]
    assert first.ts == utc("2024-05-01 10:00") and first.p_w == pytest.approx(330.0)
    assert (first.interval_s, first.n_samples, first.e_wh) == (60.0, 3.0, 10.0)
    assert first.temp_c == pytest.approx(41.0) and first.source_row == 1
    # a stamp with one sample stays what it was: an instantaneous reading
    last = r.iloc[1]
    assert (last.p_w, np.isnan(last.interval_s), np.isnan(last.n_samples)) == (100.0, True, True)


def test_a_collector_stamp_wins_and_equal_fine_stamps_stay_conflicts(tmp_path):
    """With a collector's ``ts`` each poll is a reading at its own time; two polls that name
    the same fine stamp with other values are a genuine conflict."""
    raw = tmp_path / "raw" / "s"
    raw.mkdir(parents=True)
    lines = [
        _status(300.0, 10.0, T, ts=T + 61.2),
        _status(330.0, 10.2, T, ts=T + 91.2),
        _status(340.0, 10.3, T, ts=T + 91.2),  # same collector stamp, other values
    ]
    (raw / "log.jsonl").write_text("\n".join(lines) + "\n")
    report = ingest(tmp_path / "raw", store=tmp_path / "store", progress=False)
    (f,) = report.files
    assert (f.rows_accepted, f.rows_quarantined, f.rows_combined) == (2, 1, 0)
    s = mpvbench.open_store(tmp_path / "store")
    assert s.readings().ts.tolist() == [utc("2024-05-01 10:01:01.2"), utc("2024-05-01 10:01:31.2")]
    assert s.quarantine().reason.iloc[0].startswith("conflicting reading: row 2 has other values")


def test_statuses_that_cannot_be_samples_of_one_minute_are_conflicts(tmp_path):
    """Same ``minute_ts`` but another energy of that minute (a second device mapped onto the
    system, a clock reset), or a counter that ran further than a plug can in a minute: not
    samples of one interval, so the pipeline quarantines them."""
    raw = tmp_path / "raw" / "s"
    raw.mkdir(parents=True)
    lines = [
        _status(300.0, 10.0, T, by_minute=[5000.0, 0, 0]),
        _status(310.0, 10.1, T, by_minute=[5000.0, 0, 0], volt=231.0),
        _status(999.0, 10.2, T, by_minute=[1234.0, 0, 0], volt=232.0),  # other minute energy
        _status(305.0, 90.0, T, by_minute=[5000.0, 0, 0], volt=233.0),  # +80 Wh in a minute
    ]
    (raw / "log.jsonl").write_text("\n".join(lines) + "\n")
    report = ingest(tmp_path / "raw", store=tmp_path / "store", progress=False)
    (f,) = report.files
    assert (f.rows_read, f.rows_accepted, f.rows_combined, f.rows_quarantined) == (4, 2, 1, 2)
    s = mpvbench.open_store(tmp_path / "store")
    (reading,) = s.readings().itertuples()
    assert reading.p_w == pytest.approx(5000.0 * 0.06) and reading.n_samples == 2
    assert sorted(s.quarantine().source_row) == [3, 4]
    assert s.quarantine().reason.str.startswith("conflicting reading").all()


def test_a_line_written_twice_is_an_exact_duplicate_not_a_second_sample(tmp_path):
    raw = tmp_path / "raw" / "s"
    raw.mkdir(parents=True)
    a = _status(300.0, 10.0, T, by_minute=[5000.0, 0, 0])
    b = _status(310.0, 10.1, T, by_minute=[5000.0, 0, 0], volt=231.0)
    (raw / "log.jsonl").write_text("\n".join([a, a, b, b]) + "\n")
    report = ingest(tmp_path / "raw", store=tmp_path / "store", progress=False)
    (f,) = report.files
    assert (f.rows_accepted, f.rows_combined, f.rows_duplicate, f.rows_quarantined) == (2, 1, 2, 0)
    s = mpvbench.open_store(tmp_path / "store")
    assert s.readings().n_samples.tolist() == [2]
    assert sorted(s.sql("SELECT source_row FROM duplicates").source_row) == [2, 4]


def test_gen1_polled_twice_a_second_is_one_reading_per_second(tmp_path):
    """Gen1 ``unixtime`` counts whole seconds: polls at 0.5 s share it."""
    p = tmp_path / "status.jsonl"

    def status(unixtime, power, total, tc):
        return json.dumps(
            {
                "mac": "A8032AB12345",
                "unixtime": unixtime,
                "meters": [{"power": power, "overpower": 0.0, "is_valid": True, "total": total}],
                "temperature": tc,
            }
        )

    p.write_text(
        "\n".join(
            [
                status(T, 300.0, 6000, 40.0),
                status(T, 320.0, 6000, 40.2),
                status(T + 1, 310.0, 6005, 40.2),
                status(T + 1, 330.0, 6005, 40.4),
            ]
        )
        + "\n"
    )
    settle(p)
    r, rej, n, chunks = collect(read_shelly_gen1, p, ReadContext(system_id="g1"))
    assert n == 4 and rej.empty and sum(c.rows_combined for c in chunks) == 2
    assert r.ts.tolist() == [utc("2024-05-01 10:00:00"), utc("2024-05-01 10:00:01")]
    assert r.p_w.tolist() == [310.0, 320.0] and (r.interval_s == 1.0).all()
    assert r.e_wh.tolist() == [100.0, 6005 / 60] and r.temp_c.iloc[0] == pytest.approx(40.1)


def test_the_last_minute_of_a_log_still_being_written_is_held_back(tmp_path):
    """A poll loop is writing the file: its last device minute may get more samples, so it is
    held back (the file is ``partial``) and read once it is over; no conflict follows."""
    now = int(time.time())
    minute = (now // 60) * 60
    raw = tmp_path / "raw" / "s"
    raw.mkdir(parents=True)
    path = raw / "log.jsonl"
    old = [
        _status(200.0, 5.0, minute - 600, by_minute=[3000.0, 0, 0]),
        _status(210.0, 5.1, minute - 600, by_minute=[3000.0, 0, 0], volt=231.0),
    ]
    recent = _status(300.0, 10.0, minute - 60, by_minute=[5000.0, 0, 0])
    path.write_text("\n".join([*old, recent]) + "\n")
    store = tmp_path / "store"
    report = ingest(tmp_path / "raw", store=store, progress=False)
    (f,) = report.files
    assert (f.rows_read, f.rows_accepted, f.rows_held) == (2, 2, 1)
    assert "held back" in f.message
    s = mpvbench.open_store(store)
    assert s.ingests().status.tolist() == ["partial"]
    # the loop writes the second poll of that minute; the minute ends, the file settles
    with open(path, "a") as fh:
        fh.write(_status(320.0, 10.2, minute - 60, by_minute=[5000.0, 0, 0], volt=232.0) + "\n")
    past = time.time() - 600
    os.utime(path, (past, past))
    report = ingest(tmp_path / "raw", store=store, progress=False)
    (f,) = report.files
    # read again whole: the first minute's reading repeats the stored one (its second sample
    # is counted as combined into it), the held minute is complete now
    assert (f.rows_read, f.rows_accepted, f.rows_duplicate, f.rows_quarantined) == (4, 3, 1, 0)
    assert (f.rows_combined, f.rows_held, f.status) == (2, 0, "ingested")
    r = mpvbench.open_store(store).readings()
    assert r.n_samples.tolist() == [2, 2]
    assert r.p_w.tolist() == pytest.approx([3000.0 * 0.06, 5000.0 * 0.06])
