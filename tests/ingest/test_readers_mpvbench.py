"""MPVBench wide CSV reader: small fixtures and the real release."""

from __future__ import annotations

import gzip

import numpy as np
import pandas as pd
import pytest

from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers.mpvbench_release import read_mpvbench
from tests.ingest.test_readers_common import collect, utc

P = """time,1a,1b
2024-05-01 12:15:00,300.5,10
2024-05-01 12:00:00,299.0,abc

2024-05-01 12:30:00,,11
2024-03-31 02:15:00,1,2
"""
T = """time,1a,1b
2024-05-01 12:00:00,30.5,20
2024-05-01 12:15:00,31.0,x
2024-05-01 13:00:00,25,25
"""


def _write(tmp_path, suffix="", gz=False):
    for name, body in ((f"p_watt{suffix}.csv", P), (f"t_celsius{suffix}.csv", T)):
        p = tmp_path / (name + (".gz" if gz else ""))
        p.write_bytes(gzip.compress(body.encode()) if gz else body.encode())
    return tmp_path


@pytest.mark.parametrize("gz", [False, True])
def test_power_cells_join_temperature(tmp_path, gz):
    d = _write(tmp_path, "_15min", gz)
    r, rej, n, _ = collect(
        read_mpvbench, d / ("p_watt_15min.csv" + (".gz" if gz else "")), ReadContext()
    )
    assert n == 4 * 2  # 4 data lines x 2 systems (the blank line is not a row)
    assert len(r) + len(rej) == n
    one = r.set_index(["system_id", "source_row"])
    # 12:15 local at fixed UTC+1 = 11:15 UTC; rows in any order
    assert one.loc[("1a", 2), "ts"] == utc("2024-05-01 11:15")
    assert one.loc[("1a", 2), "p_w"] == 300.5 and one.loc[("1a", 2), "temp_c"] == 31.0
    assert np.isnan(one.loc[("1b", 2), "temp_c"])  # its temperature cell was 'x'
    assert one.loc[("1a", 3), "temp_c"] == 30.5
    assert (r.interval_s == 900).all()
    reasons = dict(zip(zip(rej.system_id, rej.source_row), rej.reason))
    assert reasons[("1b", 3)] == "field '1b': 'abc' is not a number"
    assert reasons[("1a", 5)] == "field '1a': empty or missing"
    assert (
        rej.set_index(["system_id", "source_row"]).loc[("1b", 3), "raw"]
        == "2024-05-01 12:00:00,299.0,abc"
    )


def test_temperature_file_accounting(tmp_path):
    d = _write(tmp_path)
    r, rej, n, _ = collect(read_mpvbench, d / "t_celsius.csv", ReadContext(), accounting=False)
    assert len(r) == 0 and n == 3 * 2
    reasons = dict(zip(zip(rej.system_id, rej.source_row), rej.reason))
    # accepted: 1a 12:00 and 1a 12:15 join power cells; rejected: 1b 12:00 (its power cell is
    # 'abc'), 1b 12:15 ('x'), and 13:00 (no power line at that time)
    assert set(reasons) == {("1b", 2), ("1b", 3), ("1a", 4), ("1b", 4)}
    assert "no accepted power reading" in reasons[("1a", 4)]
    assert reasons[("1b", 3)] == "field '1b': 'x' is not a number"
    assert n - len(rej) == 2


def test_dst_zone_gap_rejected_and_interval_inferred(tmp_path):
    d = _write(tmp_path)
    r, rej, n, _ = collect(read_mpvbench, d / "p_watt.csv", ReadContext(tz="Europe/Berlin"))
    gap = rej[rej.source_row == 6]
    assert len(gap) == 2 and gap.reason.str.contains("does not exist in Europe/Berlin").all()
    assert (r.interval_s == 900).all()  # no suffix: median spacing of the stamps
    assert r.set_index(["system_id", "source_row"]).loc[("1a", 2), "ts"] == utc("2024-05-01 10:15")


@pytest.mark.shared
def test_real_release(mpvbench_release):
    r, rej, n, _ = collect(read_mpvbench, mpvbench_release / "p_watt.csv", ReadContext())
    assert len(rej) == 0 and n == 34_848 * 5
    counts = r.groupby("system_id").ts.nunique()
    assert counts.to_dict() == {s: 34_848 for s in ["1a", "1b", "1c", "2a", "2b"]}
    assert r.temp_c.notna().all()
    # first line: 2023-08-04 00:00 at UTC+1; 1a temperature 22.27 degC from t_celsius.csv line 2
    first = r[(r.system_id == "1a") & (r.source_row == 2)].iloc[0]
    assert first.ts == utc("2023-08-03 23:00") and first.temp_c == pytest.approx(22.27, abs=1e-12)
    _, trej, tn, _ = collect(
        read_mpvbench, mpvbench_release / "t_celsius.csv", ReadContext(), accounting=False
    )
    assert tn == 34_848 * 5 and len(trej) == 0


@pytest.mark.shared
def test_real_release_stamp_convention_against_clear_sky(mpvbench_release):
    """Interval-start stamps at fixed UTC+1 match pvlib clear-sky timing for system 1a.

    For each clear-ish day, the power-weighted centroid of the interval midpoints is compared with
    the centroid of pvlib clear-sky plane-of-array irradiance (tilt 35, azimuth 122). With the
    stamps read as interval start the median offset is ~1 min (end-of-interval would shift it by
    15 min); winter and summer medians differ by ~20 min, far from the 60 min a DST clock would give.
    """
    pvlib = pytest.importorskip("pvlib")
    r, _, _, _ = collect(read_mpvbench, mpvbench_release / "p_watt.csv", ReadContext())
    a = r[r.system_id == "1a"].sort_values("ts")
    mid = pd.DatetimeIndex(a.ts) + pd.Timedelta("7.5min")
    loc = pvlib.location.Location(48.89, 8.70)
    cs = loc.get_clearsky(mid)
    sp = loc.get_solarposition(mid)
    poa = pvlib.irradiance.get_total_irradiance(
        35, 122, sp.apparent_zenith, sp.azimuth, cs.dni, cs.ghi, cs.dhi
    ).poa_global.to_numpy()
    minutes = (mid - mid.floor("D")).total_seconds().to_numpy() / 60
    g = pd.DataFrame(
        {"d": mid.floor("D"), "m": minutes, "p": a.p_w.clip(lower=0).to_numpy(), "c": poa}
    )
    g["mp"], g["mc"] = g.m * g.p, g.m * g.c
    s = g.groupby("d")[["p", "c", "mp", "mc"]].sum()
    s = s[s.p > s.p.median() * 0.5]  # days with enough production for a stable centroid
    off = s.mp / s.p - s.mc / s.c
    month = s.index.month
    winter = off[(month <= 2) | (month >= 11)].median()
    summer = off[(month >= 5) & (month <= 8)].median()
    # 5 min: a third of the 15-min ambiguity between start and end conventions
    assert abs(off.median()) < 5
    # 40 min: well below the 60 min a DST-following clock would produce
    assert abs(summer - winter) < 40


def _wide_without_sibling(path, n_fast: int, n_slow: int) -> pd.DataFrame:
    """A ``p_watt`` file of ``n_fast`` lines 10 s apart, then ``n_slow`` lines 300 s apart, with
    an empty cell, a bad stamp and a repeated line; returns the expected good cells (pandas)."""
    rng = np.random.default_rng(3)
    start = pd.Timestamp("2023-12-31 23:00:00")
    steps = np.concatenate([np.full(n_fast, 10), np.full(n_slow, 300)])
    wall = start + pd.to_timedelta(np.concatenate([[0], np.cumsum(steps[:-1])]), unit="s")
    df = pd.DataFrame(
        {
            "time": wall.strftime("%Y-%m-%d %H:%M:%S"),
            "1a": np.round(rng.uniform(0, 600, len(wall)), 1).astype(str),
            "2b": np.round(rng.uniform(0, 600, len(wall)), 1).astype(str),
        }
    )
    df.loc[7, "1a"] = ""
    df.loc[11, "time"] = "2024-13-01 00:00:00"
    df = pd.concat([df.iloc[:20], df.iloc[[19]], df.iloc[20:]], ignore_index=True)
    path.write_text(df.to_csv(index=False, lineterminator="\n"))
    cells = df.melt(id_vars="time", var_name="system_id", value_name="p_w")
    cells["source_row"] = np.tile(np.arange(2, len(df) + 2), 2)
    cells = cells[(cells["p_w"] != "") & (cells["time"] != "2024-13-01 00:00:00")]
    cells["ts"] = pd.to_datetime(cells["time"]).dt.tz_localize("Etc/GMT-1").dt.tz_convert("UTC")
    cells["p_w"] = cells["p_w"].astype(float)
    return cells[["system_id", "source_row", "ts", "p_w"]]


@pytest.mark.parametrize("chunk_rows", [500, 10**6])
def test_power_file_without_sibling_is_read_the_same_in_any_chunks(tmp_path, chunk_rows):
    """Read block by block (no t_celsius file, fixed offset): every cell as pandas reads it, the
    same whatever the chunk size, one system per chunk, and the interval estimated from the
    first 100,000 good stamps (60,000 lines at 10 s, then 300 s: median 10 s; over the whole
    file it would be 300 s)."""
    path = tmp_path / "p_watt.csv"
    expected = _wide_without_sibling(path, 60_000, 90_000)
    r, rej, n, chunks = collect(read_mpvbench, path, ReadContext(chunk_rows=chunk_rows))
    assert n == 2 * 150_001
    assert all(c.readings["system_id"].nunique() <= 1 for c in chunks)
    assert max(len(c.readings) + len(c.rejects) for c in chunks) <= chunk_rows
    got = r.sort_values(["system_id", "source_row"]).reset_index(drop=True)
    exp = expected.sort_values(["system_id", "source_row"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(got[exp.columns], exp, check_dtype=False)
    assert (r["interval_s"] == 10.0).all()
    assert sorted(zip(rej.system_id, rej.source_row)) == [("1a", 9), ("1a", 13), ("2b", 13)]


def _mixed_wide(path, n_lines=20_000):
    """A wide file of clean blocks and blocks that need the per-cell path (blocks are at least
    64 KiB, about 1,800 lines here)."""
    rng = np.random.default_rng(7)
    t = pd.date_range("2024-05-01", periods=n_lines, freq="10s")
    lines = ["time,1a,2b"]
    for i, ts in enumerate(t):
        a = f"{rng.normal(300, 100):.{i % 9}f}"
        b = f"{rng.random() * 10 ** (i % 7 - 3):.6e}" if i % 2 else str(i % 1000)
        lines.append(f"{ts:%Y-%m-%d %H:%M:%S},{a},{b}")
    lines[101] = lines[101].rsplit(",", 1)[0] + ",abc"  # not a number
    lines[1500] = lines[1500].rsplit(",", 1)[0] + ","  # empty cell
    lines[2000] += ",7"  # one field too many
    lines[2500] = "2024-05-01T06:56:40Z," + lines[2500].split(",", 1)[1]  # stamp with offset
    lines[2700] = lines[2700].rsplit(",", 1)[0] + ",inf"  # not finite
    stamp, a, b = lines[12000].split(",")
    lines[12000] = f'{stamp},"{a}",{b}'  # a quoted value (per-cell path)
    lines[15000] += ",7"  # wrong field counts in otherwise clean blocks (typed path)
    lines[17000] = lines[17000].split(",")[0]
    path.write_text("\n".join(lines) + "\n")


def test_typed_blocks_read_as_the_per_cell_path(tmp_path, monkeypatch):
    """Blocks parsed straight to float64/datetime64 give exactly what the per-cell path gives
    (values, stamps, line numbers, rejects and reasons), and blocks with a bad cell fall back to
    it: the same file read with the fast path disabled is the reference."""
    from mpvbench.ingest.readers import mpvbench_release as mr

    path = tmp_path / "p_watt_10s.csv"
    _mixed_wide(path)
    used = []
    typed = mr._typed_block

    def spy(block, names):
        out = typed(block, names)
        used.append(out is not None)
        return out

    monkeypatch.setattr(mr, "_typed_block", spy)
    fast, fast_rej, n, _ = collect(read_mpvbench, path, ReadContext(chunk_rows=400))
    assert any(used) and not all(used)  # both paths were taken
    monkeypatch.setattr(mr, "_typed_block", lambda block, names: None)
    slow, slow_rej, n_slow, _ = collect(read_mpvbench, path, ReadContext(chunk_rows=400))
    assert n == n_slow == 2 * 20_000
    pd.testing.assert_frame_equal(fast, slow)
    pd.testing.assert_frame_equal(fast_rej, slow_rej)
    reasons = dict(zip(zip(fast_rej.system_id, fast_rej.source_row), fast_rej.reason))
    assert reasons[("2b", 102)] == "field '2b': 'abc' is not a number"
    assert reasons[("2b", 1501)] == "field '2b': empty or missing"
    assert reasons[("1a", 2001)] == "malformed line: expected 3 fields, found 4"
    assert "not a finite number" in reasons[("2b", 2701)]
    assert reasons[("1a", 15001)] == reasons[("2b", 15001)] == reasons[("1a", 2001)]
    assert reasons[("1a", 17001)] == "malformed line: expected 3 fields, found 1"
    assert len(fast_rej) == 3 + 3 * 2  # three bad cells, three malformed lines of two cells
    quoted = path.read_text().splitlines()[12000].split(",")[1]
    assert quoted.startswith('"')
    assert fast.set_index(["system_id", "source_row"]).loc[("1a", 12001), "p_w"] == float(
        quoted.strip('"')
    )
    # the stamp with an offset is read as the instant it names (06:56:40 UTC)
    one = fast.set_index(["system_id", "source_row"])
    assert one.loc[("1a", 2501), "ts"] == utc("2024-05-01 06:56:40")
    assert one.loc[("1a", 2), "ts"] == utc("2024-04-30 23:00:00")  # naive at UTC+01:00
