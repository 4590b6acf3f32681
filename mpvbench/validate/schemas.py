"""pandera schemas of every table the project writes: the store's and a study's results folder.

One schema per table, as code: each column states its dtype, nullability, value checks and a
description with its unit; table-level checks cover unique keys and time order. The Arrow
schemas in :mod:`mpvbench._schema` (what the store writes) and
:data:`mpvbench.simulate.study.TABLE_SCHEMAS` (what a study writes) are checked against these in
the test suite, column by column, so that the two cannot drift apart.

The frames validated are those :func:`arrow_to_pandas` makes of an Arrow table: strings as
``string``, integers as ``Int64`` and booleans as ``boolean`` (pandas' nullable dtypes, so that a
null stays a null), floats as ``float64`` (null as NaN) and times as ``datetime64[us, UTC]``
(``[ns, UTC]`` in a study's results).

>>> from mpvbench.validate.schemas import SCHEMAS, validate_frame
>>> failures = validate_frame("readings", frame)        # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import pandera.pandas as pa
import pyarrow
from pandera.engines import pandas_engine

__all__ = [
    "SCHEMAS",
    "RESULT_SCHEMAS",
    "Failure",
    "arrow_to_pandas",
    "validate_frame",
    "P_W_ABS_MAX",
    "TEMP_C_MIN",
    "TEMP_C_MAX",
]

#: |p_w| above this is no balcony plug (a 16 A Schuko circuit carries 3.7 kW): a unit error [W]
P_W_ABS_MAX = 10_000.0
#: plug temperatures outside this range are not physical readings [degC]
TEMP_C_MIN, TEMP_C_MAX = -50.0, 120.0
#: failure cases kept per column and check (the count is always complete)
MAX_EXAMPLES = 20

UTC_US = pandas_engine.DateTime(tz="UTC", unit="us")
UTC_NS = pandas_engine.DateTime(tz="UTC", unit="ns")

_ARROW_TO_PANDAS = {
    pyarrow.string(): pd.StringDtype(),
    pyarrow.int64(): pd.Int64Dtype(),
    pyarrow.int32(): pd.Int32Dtype(),
    pyarrow.bool_(): pd.BooleanDtype(),
}

SEVERITIES = ["error", "warning", "info"]
SOURCES = ["measured", "interpolated", "modelled", "missing"]
INGEST_STATUS = ["ok", "failed", "skipped"]


def arrow_to_pandas(table: pyarrow.Table) -> pd.DataFrame:
    """The pandas frame a schema validates: nullable dtypes for strings, integers, booleans.

    Dictionary-encoded strings (the readings' ids and file names) stay categorical, so that a
    text check runs once per distinct value, not once per row.
    """
    for i, f in enumerate(table.schema):
        if pyarrow.types.is_date(f.type):  # dates as naive datetime64[ns] (pandera's unit)
            table = table.set_column(i, f.name, table.column(i).cast(pyarrow.timestamp("ns")))
    return table.to_pandas(types_mapper=_ARROW_TO_PANDAS.get)


def _is_text(series: pd.Series) -> bool:
    dtype = series.dtype
    if isinstance(dtype, pd.CategoricalDtype):
        return bool(series.cat.categories.map(type).isin([str]).all())
    return isinstance(dtype, pd.StringDtype)


#: dtype of a text column as the schemas state it (``string``, or categorical of strings)
TEXT = "string"


def _col(dtype, description: str, *checks: pa.Check, nullable: bool = False) -> pa.Column:
    return pa.Column(dtype, list(checks), nullable=nullable, description=description)


def _text(description: str, *, nullable: bool = False, isin=None, checks=()) -> pa.Column:
    """A text column: pandas ``string`` or a categorical of strings, non-empty values."""
    all_checks = [
        pa.Check(_is_text, name="dtype_text", error="expected a string or categorical column"),
        pa.Check(lambda s: s.str.len() >= 1, name="non_empty"),
        *checks,
    ]
    if isin is not None:
        all_checks.append(pa.Check.isin(isin))
    return pa.Column(
        None, all_checks, nullable=nullable, description=description, metadata={"dtype": TEXT}
    )


def _note(description: str) -> pa.Column:
    """Free text that may be null or empty."""
    return pa.Column(
        None,
        [pa.Check(_is_text, name="dtype_text")],
        nullable=True,
        description=description,
        metadata={"dtype": TEXT},
    )


def _finite(series: pd.Series) -> pd.Series:
    return pd.Series(np.isfinite(series.to_numpy(dtype=float, na_value=np.nan)), series.index)


FINITE = pa.Check(_finite, name="finite", element_wise=False, ignore_na=True)


def _time_increasing(key: str, time: str):
    """Element-wise check: each row's time is after the previous row's of the same key."""

    def check(df: pd.DataFrame) -> pd.Series:
        if len(df) == 0:
            return pd.Series([], dtype=bool)
        keys = df[key]
        if isinstance(keys.dtype, pd.CategoricalDtype):
            codes = keys.cat.codes.to_numpy()
            same = np.zeros(len(df), dtype=bool)
            same[1:] = codes[1:] == codes[:-1]
        else:
            same = keys.eq(keys.shift()).fillna(False).to_numpy(dtype=bool)
        t = pd.DatetimeIndex(df[time]).asi8  # integers: no Timestamp objects
        later = np.ones(len(df), dtype=bool)
        later[1:] = t[1:] > t[:-1]
        return pd.Series(~same | later, index=df.index)

    return pa.Check(check, name=f"{time}_increasing_per_{key}", element_wise=False)


def _ordered(lo: str, hi: str):
    def check(df: pd.DataFrame) -> pd.Series:
        return (df[hi] >= df[lo]).fillna(True)

    return pa.Check(check, name=f"{lo}_le_{hi}")


def _share_consistent(df: pd.DataFrame) -> pd.Series:
    n = df["n_readings"].astype(float)
    expected = (df["n_flagged"].astype(float) / n.where(n > 0)).fillna(0.0)
    return (df["share_flagged"] - expected).abs() <= 1e-9


READINGS = pa.DataFrameSchema(
    {
        "system_id": _text("System identifier (systems.system_id)."),
        "ts": _col(UTC_US, "Time stamp, tz-aware UTC, start of the averaging interval."),
        "p_w": _col(
            "float64",
            "AC power at the plug [W], generation positive.",
            FINITE,
            pa.Check.in_range(-P_W_ABS_MAX, P_W_ABS_MAX),
        ),
        "e_wh": _col(
            "float64",
            "Cumulative energy counter [Wh]; null where the source has none.",
            FINITE,
            pa.Check.ge(0.0),
            nullable=True,
        ),
        "temp_c": _col(
            "float64",
            "Plug temperature [degC]; null where absent.",
            FINITE,
            pa.Check.in_range(TEMP_C_MIN, TEMP_C_MAX),
            nullable=True,
        ),
        "interval_s": _col(
            "float64",
            "Averaging period of an aggregated source [s]; null for instantaneous samples.",
            FINITE,
            pa.Check.gt(0.0),
            nullable=True,
        ),
        "n_samples": _col(
            "Int64",
            "Polled samples combined into the reading, one device interval [-]; null: one raw row.",
            pa.Check.ge(2),
            nullable=True,
        ),
        "source_format": _text("Raw format the reading came from (mpvbench, shelly-gen1, ...)."),
        "source_file": _text("Raw file, relative to the ingested folder."),
        "source_row": _col("Int64", "1-based line number in the raw file [-].", pa.Check.ge(1)),
        "ingest_id": _text("Ingest that wrote the row (ingests.ingest_id)."),
    },
    checks=[_time_increasing("system_id", "ts")],
    unique=["system_id", "ts"],
    strict=True,
    ordered=True,
    name="readings",
    description="Normalised raw readings, one row per system and time stamp.",
)

SYSTEMS = pa.DataFrameSchema(
    {
        "system_id": _text("System identifier."),
        "site": _text("Site the system belongs to (systems sharing the sky).", nullable=True),
        "latitude_deg": _col(
            "float64", "Latitude [deg], north positive.", pa.Check.in_range(-90, 90), nullable=True
        ),
        "longitude_deg": _col(
            "float64",
            "Longitude [deg], east positive.",
            pa.Check.in_range(-180, 180),
            nullable=True,
        ),
        "coordinates_approximate": _col(
            "boolean", "True where the coordinates locate the town only.", nullable=True
        ),
        "timezone": _text("IANA time zone of the site (Europe/Berlin).", nullable=True),
        "tilt_deg": _col(
            "float64", "Module tilt from horizontal [deg].", pa.Check.in_range(0, 90), nullable=True
        ),
        "azimuth_deg": _col(
            "float64",
            "Module azimuth [deg], pvlib convention: 180 = south, 90 = east.",
            pa.Check.in_range(0, 360),
            nullable=True,
        ),
        "module_count": _col("Int64", "Number of PV modules [-].", pa.Check.ge(1), nullable=True),
        "module_model": _text("PV module make and model.", nullable=True),
        "module_wp": _col(
            "float64", "Module STC rating [W].", pa.Check.in_range(1, 1000), nullable=True
        ),
        "dc_power_w": _col(
            "float64", "Array STC rating [W].", pa.Check.in_range(1, 20_000), nullable=True
        ),
        "inverter_model": _text("Microinverter make and model.", nullable=True),
        "ac_power_w": _col(
            "float64", "Inverter AC rating [W].", pa.Check.in_range(1, 10_000), nullable=True
        ),
        "meter_model": _text("Smart plug or meter make and model.", nullable=True),
        "source_file": _text("Metadata file the row was read from.", nullable=True),
        "metadata_flags": _note("'; '-separated contradictions found in the metadata."),
    },
    unique=["system_id"],
    strict=True,
    ordered=True,
    name="systems",
    description="One row per system: location, orientation, ratings.",
)

QUARANTINE = pa.DataFrameSchema(
    {
        "source_file": _text("Raw file of the rejected row."),
        "source_row": _col("Int64", "1-based line number in the raw file [-].", pa.Check.ge(1)),
        "raw": pa.Column(
            None,
            [pa.Check(_is_text, name="dtype_text")],
            description="The raw text of the rejected row.",
            metadata={"dtype": TEXT},
        ),
        "reason": _text("Why the row was rejected."),
        "system_id": _text("System of the row, where known.", nullable=True),
        "ingest_id": _text("Ingest that rejected the row."),
    },
    strict=True,
    ordered=True,
    name="quarantine",
    description="Rejected raw rows with their text and reason.",
)

DUPLICATES = pa.DataFrameSchema(
    {
        "system_id": _text("System identifier."),
        "ts": _col(UTC_US, "Time stamp of the duplicated reading, tz-aware UTC."),
        "source_file": _text("Raw file of the duplicate row."),
        "source_row": _col("Int64", "1-based line number in the raw file [-].", pa.Check.ge(1)),
        "ingest_id": _text("Ingest that recorded the duplicate."),
    },
    strict=True,
    ordered=True,
    name="duplicates",
    description="Rows recorded as exact duplicates of an accepted reading.",
)

_COUNT = pa.Check.ge(0)
INGESTS = pa.DataFrameSchema(
    {
        "ingest_id": _text("Ingest identifier."),
        "path": _text("Raw file, relative to the ingested folder."),
        "sha256": _text(
            "SHA-256 of the raw file (hex).", checks=[pa.Check.str_matches(r"^[0-9a-f]{64}$")]
        ),
        "size_bytes": _col("Int64", "Size of the raw file [bytes].", _COUNT),
        "format": _text("Detected or given raw format.", nullable=True),
        "rows_read": _col("Int64", "Data rows read [-].", _COUNT),
        "rows_accepted": _col("Int64", "Rows accepted into readings [-].", _COUNT),
        "rows_quarantined": _col("Int64", "Rows rejected to quarantine [-].", _COUNT),
        "rows_duplicate": _col("Int64", "Rows recorded as exact duplicates [-].", _COUNT),
        "rows_joined": _col("Int64", "Accepted rows joined onto another file's rows [-].", _COUNT),
        "rows_skipped": _col(
            "Int64", "Rows skipped as not-data by the reader's rule [-].", _COUNT, nullable=True
        ),
        "rows_combined": _col(
            "Int64",
            "Accepted rows combined as samples into another row's reading [-].",
            _COUNT,
            nullable=True,
        ),
        "status": _text("Outcome of the file.", isin=INGEST_STATUS),
        "message": _note("What happened, where not ok."),
        "started_at": _col(UTC_US, "Start of the ingest, tz-aware UTC."),
        "release_id": _text("MPVBench release the file belongs to, if any.", nullable=True),
    },
    unique=["ingest_id", "path"],
    strict=True,
    ordered=True,
    name="ingests",
    description="One row per raw file and ingest.",
)

FLAGS = pa.DataFrameSchema(
    {
        "system_id": _text("System identifier."),
        "start": _col(UTC_US, "First flagged reading, tz-aware UTC."),
        "end": _col(UTC_US, "Last flagged reading (inclusive), tz-aware UTC."),
        "check": _text("Quality check that flagged the period (outage, stuck, spike, ...)."),
        "severity": _text(
            "error (schema), warning (data quality) or info (a finding that doubts no reading).",
            isin=SEVERITIES,
        ),
        "detail": _note("What was found, with the threshold used."),
        "n_readings": _col("Int64", "Flagged readings in the period [-].", pa.Check.ge(1)),
        "validation_id": _text("Validation run that wrote the row."),
    },
    checks=[_ordered("start", "end")],
    unique=["system_id", "check", "start"],
    strict=True,
    ordered=True,
    name="flags",
    description="Flagged periods: merged intervals of each quality check's mask.",
)

PROFILES = pa.DataFrameSchema(
    {
        "system_id": _text("System identifier."),
        "ts": _col(UTC_US, "Interval start, tz-aware UTC."),
        "p_w": _col("float64", "Mean AC power over the interval [W].", FINITE, nullable=True),
        "e_wh": _col("float64", "Energy in the interval [Wh].", FINITE, nullable=True),
        "source": _text("Where the value came from.", isin=SOURCES),
        "coverage": _col(
            "float64", "Share of the interval backed by readings [0-1].", pa.Check.in_range(0, 1)
        ),
        "fill_reason": _note("The flag or gap that caused a fill."),
        "profile_id": _text("Profile build that wrote the row."),
    },
    checks=[_time_increasing("system_id", "ts")],
    unique=["system_id", "ts"],
    strict=True,
    ordered=True,
    name="profiles",
    description="Resampled, gap-filled profiles, one row per system and interval.",
)

VALIDATIONS = pa.DataFrameSchema(
    {
        "validation_id": _text("Validation run identifier."),
        "started_at": _col(UTC_US, "Start of the validation run, tz-aware UTC."),
        "system_id": _text("System checked; null for a table-level check.", nullable=True),
        "check": _text("Quality check, or schema:<table> for a schema check."),
        "severity": _text(
            "error (schema), warning (data quality) or info (a finding that doubts no reading).",
            isin=SEVERITIES,
        ),
        "n_readings": _col("Int64", "Readings (rows) checked [-].", _COUNT),
        "n_flagged": _col("Int64", "Readings (rows) flagged [-].", _COUNT),
        "share_flagged": _col(
            "float64", "Flagged share of the checked readings [0-1].", pa.Check.in_range(0, 1)
        ),
        "n_periods": _col("Int64", "Merged flagged periods [-].", _COUNT),
        "thresholds": _note("JSON object of the thresholds used."),
        "detail": _note("Summary of the finding."),
    },
    checks=[pa.Check(_share_consistent, name="share_is_flagged_over_checked")],
    unique=["validation_id", "system_id", "check"],
    strict=True,
    ordered=True,
    name="validations",
    description="One row per validation run and system/check.",
)

RELEASES = pa.DataFrameSchema(
    {
        "release_id": _text("Release manifest id (mpvbench-2024-08-01)."),
        "dataset": _text("Dataset name (MPVBench)."),
        "release_date": _col("datetime64[ns]", "Date of the release (midnight).", nullable=True),
        "commit": _text("Upstream git commit of the release."),
        "licence": _text("SPDX licence id (NOASSERTION if not recorded)."),
        "citation": _note("How to cite the release."),
        "files_in_release": _col("Int64", "Files the manifest lists [-].", _COUNT),
        "files_matched": _col("Int64", "Ingested files matching by sha256 [-].", _COUNT),
        "files_unverified": _col("Int64", "Same name, no recorded sha256 [-].", _COUNT),
        "files_modified": _col("Int64", "Same name, another sha256 [-].", _COUNT),
        "complete": _col("boolean", "Every file of the release matched."),
        "manifest_sha256": _text(
            "SHA-256 of the manifest's content (hex).",
            checks=[pa.Check.str_matches(r"^[0-9a-f]{64}$")],
        ),
        "ingest_id": _text("Ingest that recorded the release."),
        "recorded_at": _col(UTC_US, "When the release was recorded, tz-aware UTC."),
    },
    unique=["release_id", "ingest_id"],
    strict=True,
    ordered=True,
    name="releases",
    description="The MPVBench releases a store's raw files came from.",
)

#: Schemas of the store's tables, by table name (the keys of ``mpvbench._schema.TABLES``).
SCHEMAS: dict[str, pa.DataFrameSchema] = {
    "readings": READINGS,
    "systems": SYSTEMS,
    "quarantine": QUARANTINE,
    "duplicates": DUPLICATES,
    "ingests": INGESTS,
    "flags": FLAGS,
    "profiles": PROFILES,
    "validations": VALIDATIONS,
    "releases": RELEASES,
}

# -- a study's results folder ----------------------------------------------------------------

_RESULT_KEY = {
    "scenario_id": _text("Scenario identifier."),
    "step": _col("Int32", "Time step index of the study horizon [-].", pa.Check.ge(0)),
    "ts": _col(UTC_NS, "Time step start, tz-aware UTC."),
}


def _result(name: str, columns: dict, key: str, description: str) -> pa.DataFrameSchema:
    return pa.DataFrameSchema(
        {**_RESULT_KEY, **columns},
        unique=["scenario_id", "step", *([key] if key else [])],
        strict=True,
        ordered=True,
        name=name,
        description=description,
    )


_INDEX = pa.Check.ge(0)
RESULT_SCHEMAS: dict[str, pa.DataFrameSchema] = {
    "metrics": pa.DataFrameSchema(
        {
            "scenario_id": _text("Scenario identifier."),
            "vm_mean_pu": _col("float64", "Mean bus voltage [p.u.].", pa.Check.in_range(0, 2)),
            "vm_min_pu": _col("float64", "Lowest bus voltage [p.u.].", pa.Check.in_range(0, 2)),
            "vm_max_pu": _col("float64", "Highest bus voltage [p.u.].", pa.Check.in_range(0, 2)),
            "pv_mwh": _col("float64", "PV energy (without MPV) [MWh].", pa.Check.ge(0)),
            "mpv_mwh": _col("float64", "MPV energy [MWh].", pa.Check.ge(0)),
            "load_mwh": _col("float64", "Load energy [MWh].", pa.Check.ge(0)),
        },
        unique=["scenario_id"],
        strict=False,  # the metrics module adds columns; these are the ones relied on
        name="metrics",
        description="One row per scenario: the study's figures.",
    ),
    "bus": _result(
        "bus",
        {
            "bus": _col("Int64", "Bus index in net.bus [-].", _INDEX),
            "vm_pu": _col("float64", "Voltage magnitude [p.u.].", pa.Check.in_range(0, 2)),
            "va_degree": _col("float64", "Voltage angle [deg].", pa.Check.in_range(-180, 180)),
            "zone": _col(
                "Int64", "Feeder control zone (-1: substation side) [-].", pa.Check.ge(-1)
            ),
        },
        "bus",
        "Per step and bus: voltage.",
    ),
    "line": _result(
        "line",
        {
            "line": _col("Int64", "Line index in net.line [-].", _INDEX),
            "loading_percent": _col("float64", "Line loading [%].", pa.Check.ge(0)),
            "pl_mw": _col("float64", "Active power losses [MW].", FINITE),
            "i_ka": _col("float64", "Current [kA].", pa.Check.ge(0)),
        },
        "line",
        "Per step and line: loading and losses.",
    ),
    "trafo": _result(
        "trafo",
        {
            "trafo": _col("Int64", "Transformer index in net.trafo [-].", _INDEX),
            "loading_percent": _col("float64", "Transformer loading [%].", pa.Check.ge(0)),
            "pl_mw": _col("float64", "Active power losses [MW].", FINITE),
        },
        "trafo",
        "Per step and transformer: loading and losses.",
    ),
    "element": pa.DataFrameSchema(
        {
            **_RESULT_KEY,
            "element_type": _text("load, pv, mpv or bes.", isin=["load", "pv", "mpv", "bes"]),
            "element": _col("Int64", "Index in net.load / net.sgen / net.storage [-].", _INDEX),
            "bus": _col("Int64", "Bus index [-].", _INDEX),
            "p_mw": _col("float64", "Active power [MW], pandapower's sign per table.", FINITE),
            "q_mvar": _col("float64", "Reactive power [Mvar], pandapower's sign.", FINITE),
        },
        unique=["scenario_id", "step", "element_type", "element"],
        strict=True,
        ordered=True,
        name="element",
        description="Per step and element: active and reactive power.",
    ),
    "storage": _result(
        "storage",
        {
            "storage": _col("Int64", "Storage index in net.storage [-].", _INDEX),
            "bus": _col("Int64", "Bus index [-].", _INDEX),
            "soc": _col("float64", "State of charge [0-1].", pa.Check.in_range(0, 1)),
            "p_mw": _col("float64", "Active power [MW], charging positive.", FINITE),
            "e_mwh": _col("float64", "Stored energy [MWh].", pa.Check.ge(0)),
        },
        "storage",
        "Per step and battery: state of charge and power.",
    ),
    "steps": _result(
        "steps",
        {"simbench_ts": _col(UTC_NS, "Start of the SimBench profile step used, tz-aware UTC.")},
        "",
        "Per step: the SimBench profile step its loads, PV and storage profiles come from.",
    ),
    "summary": pa.DataFrameSchema(
        {
            "point": _col("Int64", "Sweep point, from 0 in the study's order [-].", _INDEX),
            "metric": _text("A numeric column of metrics.parquet."),
            "n": _col("Int64", "Repetitions with a finite value [-].", pa.Check.ge(0)),
            **{
                stat: _col(
                    "float64",
                    f"{label} over the repetitions [the metric's unit]; NaN without values.",
                    nullable=True,
                )
                for stat, label in (
                    ("mean", "Mean"),
                    ("std", "Standard deviation (ddof 1)"),
                    ("min", "Minimum"),
                    ("p5", "5th percentile"),
                    ("p50", "Median"),
                    ("p95", "95th percentile"),
                    ("max", "Maximum"),
                )
            },
        },
        unique=["point", "metric"],
        strict=False,  # the swept parameters' columns come between point and metric
        name="summary",
        description="Per sweep point and metric: the spread over the Monte Carlo repetitions.",
    ),
}


# -- running a schema ------------------------------------------------------------------------


@dataclass(frozen=True)
class Failure:
    """One failed column check of a table, with the rows that failed it.

    Attributes
    ----------
    table, column, check : str
        Where and what (``column`` is ``"*"`` for a table-level check).
    n_rows : int
        Number of failing rows (or 1 for a failure without rows, e.g. a missing column).
    rows : tuple of int
        0-based row numbers of the first failures in the frame validated (at most
        :data:`MAX_EXAMPLES`).
    values : tuple of str
        The failing values of those rows, as text.
    """

    table: str
    column: str
    check: str
    n_rows: int
    rows: tuple[int, ...]
    values: tuple[str, ...]

    def describe(self, where: str = "") -> str:
        rows = ", ".join(str(r) for r in self.rows[:5])
        more = f" (+{self.n_rows - 5} more)" if self.n_rows > 5 else ""
        values = ", ".join(self.values[:5])
        loc = f" in {where}" if where else ""
        row_text = f"; rows {rows}{more}: {values}" if self.rows else ""
        return f"table {self.table}, column {self.column}: {self.check}{loc}{row_text}"


def validate_frame(
    table: str, frame: pd.DataFrame, *, schema: pa.DataFrameSchema | None = None
) -> list[Failure]:
    """Validate ``frame`` lazily against the schema of ``table``; every failure reported.

    Parameters
    ----------
    table : str
        A key of :data:`SCHEMAS` or :data:`RESULT_SCHEMAS`.
    frame : pandas.DataFrame
        The table's rows (as made by :func:`arrow_to_pandas`), with a default RangeIndex so
        that the reported rows are positions in it.
    schema : pandera.DataFrameSchema, optional
        Another schema to use.

    Returns
    -------
    list of Failure
        Empty when the frame is valid. Never raises for invalid data.
    """
    schema = schema or SCHEMAS.get(table) or RESULT_SCHEMAS[table]
    try:
        schema.validate(frame, lazy=True)
    except pa.errors.SchemaErrors as exc:
        return _failures(table, exc.failure_cases, schema)
    return []


#: the column a table-level check is about, by check name (for the report)
_TABLE_CHECK_COLUMN = {
    "ts_increasing_per_system_id": "ts",
    "start_le_end": "start, end",
    "share_is_flagged_over_checked": "share_flagged",
}


def _failures(table: str, cases: pd.DataFrame, schema: pa.DataFrameSchema) -> list[Failure]:
    cases = cases.copy()
    cases["check"] = cases["check"].astype(str)
    cases["column"] = cases["column"].astype(object).where(cases["column"].notna(), "*")
    frame_level = (cases["schema_context"] == "DataFrameSchema") & cases["index"].notna()
    unique = ", ".join(schema.unique or []) if isinstance(schema.unique, list) else "*"
    label = cases["check"].map(_TABLE_CHECK_COLUMN)
    label = label.where(label.notna(), unique if unique else "*")
    cases.loc[frame_level, "column"] = label[frame_level]
    missing = cases["column"].astype(str) == (schema.name or table)
    cases.loc[missing, "column"] = cases.loc[missing, "failure_case"].astype(str)
    out = []
    for (column, check), group in cases.groupby(["column", "check"], sort=True):
        with_rows = group[group["index"].notna()].drop_duplicates("index")
        rows = tuple(int(r) for r in with_rows["index"].head(MAX_EXAMPLES))
        if len(with_rows):
            values = tuple(str(v) for v in with_rows["failure_case"].head(MAX_EXAMPLES))
        else:
            values = tuple(str(v) for v in group["failure_case"].head(MAX_EXAMPLES))
        n = int(len(with_rows)) if len(with_rows) else 1
        out.append(Failure(table, str(column), check, n, rows, values))
    return out
