"""Load profiles where SimBench has none: BDEW standard load profiles and a user's table.

References, independent of the code under test:

* ``H0_SUMMER_WORKDAY`` etc. are BDEW's published H0 table values [W per 1000 kWh/a] (the VDEW
  "Repräsentative Lastprofile" spreadsheet as BDEW distributes it, 1999; here in the tidy form of
  the CC0 R package standardlastprofile, ``inst/extdata/slp.csv``), given to 0.1 W.
* ``DYNAMISATION_R`` are the factors of BDEW's dynamisation polynomial that the same R package
  tests (``tests/testthat/test-dynamization_fun.R``), an implementation apart from demandlib.
* demandlib itself, for the whole year (the library the profiles come from).
"""

from __future__ import annotations

import numpy as np
import pandapower as pp
import pandas as pd
import pytest

from mpvbench.errors import ConfigError
from mpvbench.simulate.config import LoadsConfig, StudyConfig
from mpvbench.simulate.loads import (
    LOCAL_TZ,
    bdew_power_kw_per_kwh,
    load_profiles,
    read_profile_table,
)

# fmt: off
#: BDEW H0, summer (15 May - 14 Sep), workday, 96 quarter hours from 00:00 [W per 1000 kWh/a]
H0_SUMMER_WORKDAY = [
    86.3, 76.9, 68.8, 62.4, 58.0, 55.3, 53.6, 52.4, 51.3, 50.3, 49.2, 48.3, 47.5, 46.9, 46.5, 46.6,
    47.1, 48.0, 49.3, 50.8, 52.7, 55.6, 60.5, 68.2, 79.2, 92.0, 104.7, 115.7, 123.5, 128.6, 132.0,
    134.8, 137.8, 140.7, 143.2, 144.8, 145.3, 144.9, 143.8, 142.3, 140.8, 139.5, 138.5, 138.2,
    138.6, 140.1, 142.6, 146.5, 151.5, 156.7, 160.7, 162.3, 160.5, 156.1, 150.2, 144.0, 138.4,
    133.6, 129.4, 125.7, 122.4, 119.6, 117.4, 115.7, 114.6, 114.2, 114.6, 115.7, 117.6, 120.3,
    123.9, 128.2, 133.2, 138.9, 145.1, 151.5, 157.9, 163.8, 168.3, 170.6, 170.4, 168.3, 165.3,
    162.3, 160.1, 158.4, 156.8, 154.8, 151.9, 147.9, 142.5, 135.7, 127.2, 117.5, 107.1, 96.5,
]
# fmt: on
#: BDEW's dynamisation factors at days 1, 100, 200, 300, 366 (R standardlastprofile's test)
DYNAMISATION_R = {1: 1.24203012, 100: 1.0288, 200: 0.7848, 300: 1.0168, 366: 1.25968523}


def bdew_dynamisation(day_of_year: float) -> float:
    """BDEW's polynomial as BDEW publishes it (day of the year t = 1 .. 366)."""
    t = float(day_of_year)
    return -3.92e-10 * t**4 + 3.2e-7 * t**3 - 7.02e-5 * t**2 + 2.1e-3 * t + 1.24


def _day(date: str) -> pd.DatetimeIndex:
    """The UTC steps of one local day."""
    local = pd.date_range(pd.Timestamp(date, tz=LOCAL_TZ), periods=96, freq="15min")
    return local.tz_convert("UTC")


def _grid(n_loads: int = 3) -> pp.pandapowerNet:
    net = pp.create_empty_network()
    b0 = pp.create_bus(net, 0.4)
    pp.create_ext_grid(net, b0)
    for k in range(n_loads):
        b = pp.create_bus(net, 0.4)
        pp.create_line(net, b0, b, 0.05, "NAYY 4x50 SE")
        pp.create_load(net, b, p_mw=0.005, q_mvar=0.0, name=f"house {k}")
    return net


def test_the_reference_polynomial_is_bdews():
    for day, factor in DYNAMISATION_R.items():
        assert bdew_dynamisation(day) == pytest.approx(factor, abs=5e-9)


def test_building_profiles_leaves_the_warning_filters_alone():
    """demandlib sets ``warnings.simplefilter("error")`` while it builds a year: not for us."""
    import warnings

    from mpvbench.simulate.loads import _demandlib_year

    _demandlib_year.cache_clear()
    before = list(warnings.filters)
    bdew_power_kw_per_kwh("H0", _day("2015-07-01"), state="BY")
    assert warnings.filters == before


def test_h0_annual_energy_is_exact():
    """Over the UTC steps of the local year 2016 a 3500 kWh/a load draws 3500 kWh (1e-9 relative:
    a sum of 35 136 floats)."""
    cfg = LoadsConfig(source="bdew", annual_kwh=3500.0)
    year = pd.date_range(
        pd.Timestamp("2016-01-01", tz=LOCAL_TZ),
        pd.Timestamp("2017-01-01", tz=LOCAL_TZ),
        freq="15min",
        inclusive="left",
    ).tz_convert("UTC")
    p, q, info = load_profiles(_grid(1), cfg, year)
    assert p.shape == (35_136, 1)
    assert p.sum() * 0.25 * 1000 == pytest.approx(3500.0, rel=1e-9)
    assert info["load_source"] == {0: "bdew:H0"} and info["annual_kwh"] == {0: 3500.0}
    # the p_mw rule: the profile then peaks at the load's p_mw
    p_rule, _, _ = load_profiles(_grid(1), LoadsConfig(source="bdew"), year)
    assert p_rule.max() == pytest.approx(0.005, rel=1e-12)


def test_h0_is_demandlibs_h0_dyn_on_the_local_calendar():
    """Every step of 2016 equals demandlib's ``h0_dyn`` at its Berlin wall-clock time, scaled by one
    constant (the normalisation over the UTC year): 1e-12 relative, float rounding. The hours the
    DST changes skip (27 March) and double (30 October) are the only differences."""
    import holidays
    from demandlib import bdew

    days = holidays.country_holidays("DE", subdiv="BW", years=2016)
    ref = bdew.ElecSlp(2016, holidays=dict(days)).get_profiles()["h0_dyn"]
    year = pd.date_range(
        pd.Timestamp("2016-01-01", tz=LOCAL_TZ), periods=35_136, freq="15min"
    ).tz_convert("UTC")
    ours = bdew_power_kw_per_kwh("H0", year, state="BW", dynamisation=True)
    wall = year.tz_convert(LOCAL_TZ).tz_localize(None)
    ratio = ours / ref.reindex(wall).to_numpy()
    assert np.nanmax(ratio) / np.nanmin(ratio) - 1 < 1e-12
    # demandlib's h0_dyn sums to 1.00085 over the year; ours is normalised to exactly 1
    assert ratio[0] * 0.25 == pytest.approx(1 / ref.sum(), rel=2e-4)
    assert len(set(wall)) == 35_136 - 4  # the autumn hour read twice, the spring hour never


def test_a_summer_workday_has_the_published_h0_shape():
    """20 July 2016 (a Wednesday, summer): the day equals BDEW's table times the dynamisation
    factor of day 202, up to one scale factor (the year's normalisation).

    Tolerance 0.15 W per 1000 kWh/a: the published table is rounded to 0.1 W (demandlib carries
    two decimals, up to 0.06 W apart from it), and demandlib evaluates the polynomial at the
    quarter hour's fraction of a day with a coefficient -3.916649e-10 adjusted for normalisation,
    which moves the factor by less than 0.1 % within a July day.
    """
    steps = _day("2016-07-20")
    ours = bdew_power_kw_per_kwh("H0", steps, state="BW", dynamisation=True) * 1e6
    expected = np.array(H0_SUMMER_WORKDAY) * bdew_dynamisation(202)
    scale = float(ours @ expected / (ours @ ours))
    assert abs(scale - 1) < 0.01  # the table is itself normalised to about 1000 kWh/a
    np.testing.assert_allclose(ours * scale, expected, atol=0.15, rtol=0)
    # without the dynamisation the day is the table itself
    static = bdew_power_kw_per_kwh("H0", steps, state="BW", dynamisation=False) * 1e6
    scale = float(static @ np.array(H0_SUMMER_WORKDAY) / (static @ static))
    np.testing.assert_allclose(static * scale, H0_SUMMER_WORKDAY, atol=0.1, rtol=0)


def test_day_types_follow_the_chosen_states_holidays():
    """Corpus Christi (26 May 2016) is a public holiday in Baden-Württemberg, not in Berlin: a
    Sunday there, a workday here; the Saturday and Sunday of the same season differ from both."""
    holiday = _day("2016-05-26")

    def shape(state, steps):
        v = bdew_power_kw_per_kwh("H0", steps, state=state, dynamisation=False)
        return v / v.sum()

    sunday = shape("BW", _day("2016-05-29"))
    workday = shape("BW", _day("2016-05-25"))
    saturday = shape("BW", _day("2016-05-28"))
    np.testing.assert_allclose(shape("BW", holiday), sunday, rtol=1e-12)
    np.testing.assert_allclose(shape("BE", holiday), workday, rtol=1e-12)
    assert np.abs(saturday - sunday).max() > 1e-3 and np.abs(workday - sunday).max() > 1e-3


def test_dst_days_take_local_wall_clock_values():
    """On 27 March 2016 the local day has 92 quarter hours: 01:45 is followed by 03:00."""
    local = pd.date_range(pd.Timestamp("2016-03-27", tz=LOCAL_TZ), periods=92, freq="15min")
    assert local[8].hour == 3  # 00:00 .. 01:45 are 8 steps, then 03:00
    v = bdew_power_kw_per_kwh("H0", local.tz_convert("UTC"), state="BW", dynamisation=False)
    full = bdew_power_kw_per_kwh("H0", _day("2016-04-03"), state="BW", dynamisation=False)
    # both Sundays of the transition period: the same values, the 02:00-02:45 ones left out
    np.testing.assert_allclose(v, np.r_[full[:8], full[12:]], rtol=1e-12)


def test_other_profiles_and_a_profile_column():
    net = _grid(2)
    net.load["slp"] = ["G1", None]
    cfg = LoadsConfig(source="bdew", profile_column="slp", annual_kwh=1000.0)
    steps = _day("2016-07-23")  # a Saturday: G1 (office 8-18 h workdays) stays near its base
    p, _, info = load_profiles(net, cfg, steps)
    assert info["load_source"] == {0: "bdew:G1", 1: "bdew:H0"}
    g1 = bdew_power_kw_per_kwh("G1", steps, state="BW")
    np.testing.assert_allclose(p[:, 0], g1 * 1000 / 1000, rtol=1e-12)
    net.load.loc[1, "slp"] = "X9"
    with pytest.raises(ConfigError, match="load 1 has profile 'X9'"):
        load_profiles(net, cfg, steps)


def test_reactive_power_from_the_power_factor():
    net = _grid(2)
    net.load.loc[1, "q_mvar"] = 0.001  # given by the grid: its own q/p = 0.2 is kept
    steps = _day("2016-07-20")
    p, q, _ = load_profiles(net, LoadsConfig(source="bdew"), steps)
    np.testing.assert_allclose(q[:, 0], p[:, 0] * np.tan(np.arccos(0.95)), rtol=1e-12)
    np.testing.assert_allclose(q[:, 1], p[:, 1] * 0.2, rtol=1e-12)
    p, q, _ = load_profiles(net, LoadsConfig(source="bdew", cos_phi=0.9), steps)
    np.testing.assert_allclose(q, p * np.tan(np.arccos(0.9)), rtol=1e-12)


def test_energy_from_a_file_or_a_column(tmp_path):
    net = _grid(2)
    path = tmp_path / "energy.csv"
    path.write_text("load,annual_kwh\nhouse 0,2000\n1,4500\n", encoding="utf-8")
    _, _, info = load_profiles(
        net, LoadsConfig(source="bdew", energy_file=str(path)), _day("2016-07-20")
    )
    assert info["annual_kwh"] == {0: 2000.0, 1: 4500.0}
    path.write_text("load,annual_kwh\nhouse 0,2000\nhouse 7,10\n", encoding="utf-8")
    with pytest.raises(
        ConfigError, match="row 3: the grid has no load named or numbered 'house 7'"
    ):
        load_profiles(net, LoadsConfig(source="bdew", energy_file=str(path)), _day("2016-07-20"))
    net.load["e"] = [1000.0, -5.0]
    with pytest.raises(ConfigError, match="load 1 has e = -5.0"):
        load_profiles(net, LoadsConfig(source="bdew", energy_column="e"), _day("2016-07-20"))


# --- a user's table -------------------------------------------------------------------------------


STEPS = pd.date_range("2016-07-20 08:00", periods=8, freq="15min", tz="UTC")


def _wide_csv(path, steps=STEPS, extra_rows=2, names=("house 0", "house 1", "2")):
    rng = np.random.default_rng(3)
    stamps = pd.date_range(
        steps[0] - pd.Timedelta("15min"), periods=len(steps) + extra_rows, freq="15min"
    )
    values = np.round(rng.uniform(100, 4000, size=(len(stamps), len(names))), 3)
    frame = pd.DataFrame(values, columns=[f"{n} [W]" for n in names])
    frame.insert(0, "ts", [s.tz_convert("Europe/Berlin").isoformat() for s in stamps])
    frame.to_csv(path, index=False)
    return pd.DataFrame(values, index=stamps, columns=list(names))


def test_a_study_uses_exactly_the_users_values(tmp_path):
    """A study whose loads come from a CSV: every load's p_mw in element.parquet is the table's
    W value / 1e6, bit for bit (no noise; W -> MW is one division), and q follows cos phi 0.95."""
    from mpvbench.simulate import run_study

    net = _grid(3)
    grid = tmp_path / "grid.json"
    pp.to_json(net, str(grid))
    table = tmp_path / "loads.csv"
    given = _wide_csv(table)
    study = StudyConfig(
        base={
            "grid": str(grid),
            "start": STEPS[0].isoformat(),
            "n_steps": len(STEPS),
            "beta": 0.5,
            "loads": {"source": "table", "table": str(table)},
        }
    )
    result = run_study(study, out=tmp_path / "res", progress=False)
    loads = result.element[result.element.element_type == "load"]
    got = loads.pivot(index="ts", columns="element", values="p_mw")
    want = given.loc[STEPS].to_numpy() / 1e6
    np.testing.assert_array_equal(got.to_numpy(), want)
    got_q = loads.pivot(index="ts", columns="element", values="q_mvar").to_numpy()
    np.testing.assert_allclose(got_q, want * np.tan(np.arccos(0.95)), rtol=1e-12)
    assert result.scenarios.load_sources.iloc[0] == "table=3"


def test_long_tables_with_reactive_power(tmp_path):
    net = _grid(2)
    rows = []
    for s in STEPS:
        rows += [(s.isoformat(), "house 0", 1.5, 0.3), (s.isoformat(), "1", 2.0, -0.1)]
    path = tmp_path / "long.parquet"
    frame = pd.DataFrame(rows, columns=["ts", "load", "p_kw", "q_kvar"])
    frame["ts"] = pd.to_datetime(frame["ts"])
    frame.to_parquet(path)
    p, q = read_profile_table(path, net, STEPS)
    assert (p[0] == 0.0015).all() and (p[1] == 0.002).all()
    assert (q[0] == 0.0003).all() and (q[1] == -0.0001).all()


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda f: f.assign(ts=f.ts.str.slice(0, 19)), r"row 2, field ts: .* has no UTC offset"),
        (lambda f: f.rename(columns={"house 0 [W]": "house 0"}), "column 'house 0' names no unit"),
        (
            lambda f: f.rename(columns={"house 0 [W]": "house 9 [W]"}),
            "no load named or numbered 'house 9'",
        ),
        (
            lambda f: f.assign(**{"house 1 [W]": f["house 1 [W]"].where(f.index != 3)}),
            r"row 5, field house 1 \[W\]: nan is empty or not a number",
        ),
        (
            lambda f: pd.concat([f, f.iloc[[2]]]),
            r"row 4, field ts: '2016-07-20T08:15:00\+00:00' appears twice",
        ),
        (
            lambda f: f.drop(index=4),
            r"load 0 has no value at 1 of the study's 8 steps \(first 2016-07-20T08:45",
        ),
        (
            lambda f: f.assign(ts=f.ts.str.replace(":00+", ":07+", regex=False)),
            "on the 15-minute grid",
        ),
    ],
)
def test_table_errors_name_file_row_and_field(tmp_path, mutate, message):
    net = _grid(3)
    path = tmp_path / "loads.csv"
    _wide_csv(path)
    frame = pd.read_csv(path, dtype={"ts": str})
    mutate(frame).to_csv(path, index=False)
    with pytest.raises(ConfigError, match=message) as err:
        read_profile_table(path, net, STEPS)
    assert str(path) in str(err.value)


def test_loads_missing_from_the_table(tmp_path):
    net = _grid(3)
    path = tmp_path / "loads.csv"
    _wide_csv(path, names=("house 0", "house 1"))
    with pytest.raises(ConfigError, match="no profile for load 2 .*others = 'bdew'"):
        load_profiles(net, LoadsConfig(source="table", table=str(path)), STEPS)
    p, _, info = load_profiles(
        net, LoadsConfig(source="table", table=str(path), others="bdew", annual_kwh=3500.0), STEPS
    )
    assert info["load_source"] == {0: "table", 1: "table", 2: "bdew:H0"}
    np.testing.assert_allclose(
        p[:, 2], bdew_power_kw_per_kwh("H0", STEPS, state="BW") * 3500 / 1000, rtol=1e-12
    )
