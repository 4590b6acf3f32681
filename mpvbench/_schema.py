"""Column definitions of the store's tables, as Arrow schemas: the one place that names them.

Times are tz-aware UTC and mark the start of an interval; units travel with the column names.
"""

from __future__ import annotations

import pyarrow as pa

UTC_TS = pa.timestamp("us", tz="UTC")

#: Normalised raw readings (one row per system and time stamp).
READINGS = pa.schema(
    [
        pa.field("system_id", pa.string(), nullable=False),
        pa.field("ts", UTC_TS, nullable=False),
        pa.field(
            "p_w", pa.float64(), nullable=False
        ),  # AC power at the plug [W], generation positive
        pa.field(
            "e_wh", pa.float64()
        ),  # cumulative energy counter [Wh], null where the source has none
        pa.field("temp_c", pa.float64()),  # plug temperature [degC], null where absent
        pa.field(
            "interval_s", pa.float64()
        ),  # averaging period [s]; null for instantaneous samples
        pa.field(
            "n_samples", pa.int64()
        ),  # polled samples combined into the reading (one device interval); null: one raw row
        pa.field("source_format", pa.string(), nullable=False),
        pa.field("source_file", pa.string(), nullable=False),
        pa.field("source_row", pa.int64(), nullable=False),  # 1-based line number in the raw file
        pa.field("ingest_id", pa.string(), nullable=False),
    ]
)

#: Columns a reader produces; the pipeline adds source_format, source_file and ingest_id, and
#: ``n_samples`` where a reader of polled devices does not give it (null).
READER_COLUMNS = ["system_id", "ts", "p_w", "e_wh", "temp_c", "interval_s", "source_row"]

#: Rejected rows, with the raw text and the reason.
QUARANTINE = pa.schema(
    [
        pa.field("source_file", pa.string(), nullable=False),
        pa.field("source_row", pa.int64(), nullable=False),
        pa.field("raw", pa.string(), nullable=False),
        pa.field("reason", pa.string(), nullable=False),
        pa.field("system_id", pa.string()),
        pa.field("ingest_id", pa.string(), nullable=False),
    ]
)

#: Rows recorded as exact duplicates of a reading already accepted (same system, time and values).
DUPLICATES = pa.schema(
    [
        pa.field("system_id", pa.string(), nullable=False),
        pa.field("ts", UTC_TS, nullable=False),
        pa.field("source_file", pa.string(), nullable=False),
        pa.field("source_row", pa.int64(), nullable=False),
        pa.field("ingest_id", pa.string(), nullable=False),
    ]
)

#: One row per raw file and ingest.
INGESTS = pa.schema(
    [
        pa.field("ingest_id", pa.string(), nullable=False),
        pa.field("path", pa.string(), nullable=False),
        pa.field("sha256", pa.string(), nullable=False),
        pa.field("size_bytes", pa.int64(), nullable=False),
        pa.field("format", pa.string()),
        pa.field("rows_read", pa.int64(), nullable=False),
        pa.field("rows_accepted", pa.int64(), nullable=False),
        pa.field("rows_quarantined", pa.int64(), nullable=False),
        pa.field("rows_duplicate", pa.int64(), nullable=False),
        pa.field("rows_joined", pa.int64(), nullable=False),  # accepted onto another file's rows
        pa.field("rows_skipped", pa.int64()),  # not-data rows by the reader's rule (null: 0)
        # accepted as further samples of another row's device interval (null: 0)
        pa.field("rows_combined", pa.int64()),
        pa.field(
            "status", pa.string(), nullable=False
        ),  # ok | partial (last line held back) | failed | skipped
        pa.field("message", pa.string()),
        pa.field("started_at", UTC_TS, nullable=False),
        pa.field("release_id", pa.string()),  # the MPVBench release the file belongs to, if any
    ]
)

#: One row per system.
SYSTEMS = pa.schema(
    [
        pa.field("system_id", pa.string(), nullable=False),
        pa.field("site", pa.string()),
        pa.field("latitude_deg", pa.float64()),
        pa.field("longitude_deg", pa.float64()),
        pa.field("coordinates_approximate", pa.bool_()),
        pa.field("timezone", pa.string()),
        pa.field("tilt_deg", pa.float64()),
        pa.field("azimuth_deg", pa.float64()),  # pvlib convention: 180 = south, 90 = east
        pa.field("module_count", pa.int64()),
        pa.field("module_model", pa.string()),
        pa.field("module_wp", pa.float64()),
        pa.field("dc_power_w", pa.float64()),
        pa.field("inverter_model", pa.string()),
        pa.field("ac_power_w", pa.float64()),  # inverter rating [W]
        pa.field("meter_model", pa.string()),
        pa.field("source_file", pa.string()),
        pa.field(
            "metadata_flags", pa.string()
        ),  # '; '-separated contradictions found in the metadata
    ]
)

#: Flagged periods of the quality checks (merged intervals of each check's mask).
FLAGS = pa.schema(
    [
        pa.field("system_id", pa.string(), nullable=False),
        pa.field("start", UTC_TS, nullable=False),  # first flagged reading
        pa.field("end", UTC_TS, nullable=False),  # last flagged reading (inclusive)
        pa.field("check", pa.string(), nullable=False),  # outage, stuck, spike, ...
        pa.field("severity", pa.string(), nullable=False),  # error | warning | info
        pa.field("detail", pa.string()),
        pa.field("n_readings", pa.int64(), nullable=False),  # flagged readings in the period
        pa.field("validation_id", pa.string(), nullable=False),
    ]
)

#: Resampled, gap-filled profiles (one row per system and interval start).
PROFILES = pa.schema(
    [
        pa.field("system_id", pa.string(), nullable=False),
        pa.field("ts", UTC_TS, nullable=False),  # interval start
        pa.field("p_w", pa.float64()),  # mean AC power over the interval [W]; null where missing
        pa.field("e_wh", pa.float64()),  # energy in the interval [Wh]; null where missing
        pa.field("source", pa.string(), nullable=False),  # measured|interpolated|modelled|missing
        pa.field("coverage", pa.float64(), nullable=False),  # share of the interval with readings
        pa.field("fill_reason", pa.string()),  # the flag (check) or gap that caused a fill
        pa.field("profile_id", pa.string(), nullable=False),  # the build that wrote the row
    ]
)

#: One row per validation run and system/check: what was checked, found, and with which thresholds.
VALIDATIONS = pa.schema(
    [
        pa.field("validation_id", pa.string(), nullable=False),
        pa.field("started_at", UTC_TS, nullable=False),
        pa.field("system_id", pa.string()),  # null for a table-level (schema) check
        pa.field("check", pa.string(), nullable=False),  # outage, ..., or schema:<table>
        pa.field("severity", pa.string(), nullable=False),  # error | warning | info
        pa.field("n_readings", pa.int64(), nullable=False),  # readings (rows) checked
        pa.field("n_flagged", pa.int64(), nullable=False),  # readings (rows) flagged
        pa.field("share_flagged", pa.float64(), nullable=False),  # n_flagged / n_readings [0-1]
        pa.field("n_periods", pa.int64(), nullable=False),  # merged flagged periods
        pa.field("thresholds", pa.string()),  # JSON object of the thresholds used
        pa.field("detail", pa.string()),
    ]
)

#: The MPVBench releases a store's raw files came from (one row per ingest and release).
RELEASES = pa.schema(
    [
        pa.field("release_id", pa.string(), nullable=False),  # manifest id, mpvbench-2024-08-01
        pa.field("dataset", pa.string(), nullable=False),  # MPVBench
        pa.field("release_date", pa.date32()),  # date of the release (null if unknown)
        pa.field("commit", pa.string(), nullable=False),  # upstream git commit
        pa.field("licence", pa.string(), nullable=False),  # SPDX id, NOASSERTION if not recorded
        pa.field("citation", pa.string()),
        pa.field("files_in_release", pa.int64(), nullable=False),  # files the manifest lists
        pa.field("files_matched", pa.int64(), nullable=False),  # ingested files matching by sha256
        pa.field("files_unverified", pa.int64(), nullable=False),  # same name, no recorded sha256
        pa.field("files_modified", pa.int64(), nullable=False),  # same name, other sha256
        pa.field("complete", pa.bool_(), nullable=False),  # every file of the release matched
        pa.field("manifest_sha256", pa.string(), nullable=False),  # hash of the manifest's content
        pa.field("ingest_id", pa.string(), nullable=False),  # the ingest that recorded it
        pa.field("recorded_at", UTC_TS, nullable=False),
    ]
)

#: Every table of the store, by name (the store's views carry these names and columns).
TABLES: dict[str, pa.Schema] = {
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
