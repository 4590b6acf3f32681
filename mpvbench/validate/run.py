"""Validate a store: schema checks of every table, the quality checks of every system.

>>> from mpvbench.validate import validate_store
>>> report = validate_store("mpvbench-store")          # doctest: +SKIP
>>> report.ok, report.systems["1a"]["checks"]["outage"]["n_flagged"]   # doctest: +SKIP

The quality checks run one system at a time (one system's readings in memory), so the memory
needed grows with the longest system, not the store. Their masks become the ``flags`` table
(merged intervals of each mask, ``severity`` = ``warning``) and one ``validations`` row per
system and check; both are written through the store's transaction API, and a re-run replaces
the previous run's flags.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import json
import logging
import os
import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from mpvbench import _schema
from mpvbench.errors import ConfigError, StoreError
from mpvbench.validate import checks as C
from mpvbench.validate import clipping as CL
from mpvbench.validate import counter as CT
from mpvbench.validate.checks import INVALIDATING_CHECKS as INVALIDATING
from mpvbench.validate.schemas import SCHEMAS, Failure, arrow_to_pandas, validate_frame

logger = logging.getLogger(__name__)

__all__ = ["ValidationReport", "validate_store", "check_schemas", "validate_system", "load_config"]

#: rows read at a time when a large file's schema is checked
SCHEMA_BATCH_ROWS = 1_000_000
#: flagged readings shown per system and check
N_EXAMPLES = 3
#: periods kept per system and check in the report (the flags table has all)
N_PERIODS_REPORTED = 20
#: a system whose energy from power and from its counter differ by more than this share gets a
#: warning in its summary line [-]
SUMMARY_MAX_MISMATCH_SHARE = 0.05
#: a system that lost more than this share of its rows at ingest gets a warning [-]
SUMMARY_MAX_REJECTED_SHARE = 0.01
#: a system whose valid readings hold less energy than this has "no measured energy" [Wh]
SUMMARY_MIN_ENERGY_WH = 1.0
#: appended to the detail of a metadata finding
METADATA_SUFFIX = " (metadata finding; the readings are not in doubt)"
#: resolution of the same-site comparisons (production, temperature, clock reference) [s]
SITE_BUCKET_S = 300

_READING_COLUMNS = ["ts", "p_w", "e_wh", "temp_c", "interval_s", "source_file", "source_row"]


@dataclass
class ValidationReport:
    """What a validation run found.

    Attributes
    ----------
    validation_id : str
    started_at : pandas.Timestamp
    schema_errors : list of dict
        One per failed check: table, file, column, check, n_rows, rows, values, message.
    tables : dict
        Per table: files and rows checked.
    systems : dict
        Per system: ``n_readings``, ``checks`` (per check: ``n_flagged``, ``share``,
        ``n_periods``, ``periods``, ``examples``, ``detail``) and ``notes``.
    flags : pandas.DataFrame
        The flags written (columns of ``mpvbench._schema.FLAGS``).
    thresholds : dict
        The default thresholds used (per-system overrides in ``systems[...]['thresholds']``).
    written : bool
        Whether flags and validations were written to the store.
    skipped : str or None
        Why the quality checks did not run (schema errors in readings or systems).
    repaired : list of str
        Damaged files of the flags and validations tables that this validation replaced.
    """

    validation_id: str
    started_at: pd.Timestamp
    schema_errors: list[dict] = field(default_factory=list)
    tables: dict[str, dict] = field(default_factory=dict)
    systems: dict[str, dict] = field(default_factory=dict)
    flags: pd.DataFrame | None = None
    thresholds: dict = field(default_factory=dict)
    written: bool = False
    skipped: str | None = None
    repaired: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No schema error (data-quality findings are warnings)."""
        return not self.schema_errors

    def to_dict(self) -> dict:
        return {
            "validation_id": self.validation_id,
            "started_at": self.started_at.isoformat(),
            "ok": self.ok,
            "schema": {"tables": self.tables, "errors": self.schema_errors},
            "systems": self.systems,
            "n_flags": 0 if self.flags is None else len(self.flags),
            "written": self.written,
            "skipped": self.skipped,
            "repaired": self.repaired,
            "thresholds": self.thresholds,
        }


# -- configuration -----------------------------------------------------------------------------


def load_config(path: str | os.PathLike | None) -> tuple[dict, dict[str, dict]]:
    """Threshold overrides from a TOML file: ``[validate]`` and ``[systems.<id>.validate]``.

    A ``systems.toml`` works as it is. Returns (global overrides, per-system overrides).

    The file must be a regular file of at most
    :data:`~mpvbench._config_file.MAX_CONFIG_BYTES` (a FIFO or a device is refused before it is
    read); every threshold must be a number within the range of its kind
    (:data:`mpvbench.validate.checks.THRESHOLD_KINDS`). Anything else is a ConfigError naming
    the file and the key, raised before the store is read.
    """
    if path is None:
        return {}, {}
    from mpvbench._config_file import read_toml

    p = Path(path)
    doc = read_toml(p, what="config file")
    glob = doc.get("validate", {})
    if not isinstance(glob, dict):
        raise ConfigError(f"{p}: [validate] must be a table of threshold = number")
    systems = doc.get("systems", {})
    if not isinstance(systems, dict):
        raise ConfigError(
            f"{p}: 'systems' must be a table of [systems.<id>] tables, not a "
            f"{type(systems).__name__}"
        )
    per = {}
    for sid, entry in systems.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"{p}: [systems.{sid}] must be a table")
        if "validate" in entry:
            if not isinstance(entry["validate"], dict):
                raise ConfigError(f"{p}: [systems.{sid}.validate] must be a table")
            per[str(sid)] = entry["validate"]
    C.Thresholds.from_mapping(glob, where=f"{p} [validate]")  # fail early, before the store
    for sid, values in per.items():
        C.Thresholds.from_mapping(values, where=f"{p} [systems.{sid}.validate]")
    return glob, per


# -- schema checks -----------------------------------------------------------------------------


def _arrow_type_ok(actual: pa.DataType, expected: pa.DataType) -> bool:
    if pa.types.is_dictionary(actual):
        actual = actual.value_type
    if pa.types.is_large_string(actual):
        actual = pa.string()
    return actual == expected


def check_schemas(
    store,
    *,
    progress: Callable[[str], None] | None = None,
    skip: frozenset[str] = frozenset(),
) -> tuple[list, dict]:
    """Schema checks of every committed file of every table (lazy: every failure reported).

    Each file is first checked against the size and sha256 the manifest records for it (a
    damaged file is reported with the command that repairs it, and not read further); its
    Arrow schema is compared with :data:`mpvbench._schema.TABLES` (column names and types),
    then its rows are validated with the table's pandera schema in batches of
    :data:`SCHEMA_BATCH_ROWS`; keys that must be unique across files (readings: system and
    time) are checked across files by :func:`validate_store`, one system at a time.
    ``skip``: files (relative to the store) not checked, e.g. damaged flags that this
    validation replaces.

    Returns
    -------
    (errors, tables)
        ``errors``: one dict per failure (table, file, column, check, n_rows, rows, values,
        message); ``tables``: per table the files and rows checked.
    """
    from mpvbench.store._integrity import full_check, repair_command

    errors: list[dict] = []
    tables: dict[str, dict] = {}
    manifest = store.manifest
    digests = store.digests()
    for table, expected in _schema.TABLES.items():
        if table != "systems" and table not in manifest:
            continue
        files = store.files(table)
        info = {"files": len(files), "rows": 0}
        tables[table] = info
        seen = set()
        for path in files:
            if path in seen:
                continue
            seen.add(path)
            rel = path.relative_to(store.path.resolve()).as_posix()
            if rel in skip:
                continue
            if progress:
                progress(rel)
            damage = full_check(path, digests.get(rel))
            if damage is None:
                try:
                    pf = pq.ParquetFile(path)
                except Exception as exc:  # noqa: BLE001 - any unreadable file is a finding
                    damage = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if damage is not None:
                errors.append(_damaged(table, rel, damage, repair_command(table, store.path)))
                continue
            actual = pf.schema_arrow
            problems = False
            absent = []
            for f in expected:
                if f.name not in actual.names:
                    if f.nullable:  # an older file: the store's views read it as null
                        absent.append(f)
                        continue
                    errors.append(
                        _error(table, rel, f.name, "missing_from_file", 1, (), ("missing",))
                    )
                    problems = True
                elif not _arrow_type_ok(actual.field(f.name).type, f.type):
                    got = str(actual.field(f.name).type)
                    errors.append(_error(table, rel, f.name, f"arrow_type {f.type}", 1, (), (got,)))
                    problems = True
            for name in actual.names:
                if name not in expected.names:
                    errors.append(
                        _error(table, rel, name, "not_in_schema", 1, (), ("extra column",))
                    )
            if problems:
                continue
            offset = 0
            present = [n for n in expected.names if n in actual.names]
            try:
                for batch in pf.iter_batches(batch_size=SCHEMA_BATCH_ROWS, columns=present):
                    part = pa.Table.from_batches([batch])
                    for f in absent:
                        part = part.append_column(f, pa.nulls(part.num_rows, f.type))
                    frame = arrow_to_pandas(part.select(expected.names))
                    for fail in validate_frame(table, frame, schema=SCHEMAS[table]):
                        errors.append(_from_failure(fail, rel, offset))
                    offset += batch.num_rows
            except (pa.ArrowException, OSError) as exc:  # a page that does not decode
                reason = f"cannot be decoded after row {offset} ({str(exc).splitlines()[0]})"
                errors.append(_damaged(table, rel, reason, repair_command(table, store.path)))
            info["rows"] += offset
            pa.default_memory_pool().release_unused()  # the pool keeps freed batches otherwise
    return errors, tables


def _error(table, file, column, check, n_rows, rows, values) -> dict:
    fail = Failure(table, column, check, n_rows, tuple(rows), tuple(values))
    return {
        "table": table,
        "file": file,
        "column": column,
        "check": check,
        "n_rows": n_rows,
        "rows": list(rows),
        "values": list(values),
        "message": fail.describe(file),
    }


def _damaged(table: str, file: str, problem: str, repair: str) -> dict:
    """A schema error for a file that is damaged (its bytes, not its rows, are wrong)."""
    error = _error(table, file, "*", "intact", 1, (), (problem,))
    error["message"] = f"table {table}: {file} is damaged: {problem}; {repair}"
    return error


def _from_failure(fail: Failure, file: str, offset: int) -> dict:
    rows = tuple(r + offset for r in fail.rows)
    return _error(fail.table, file, fail.column, fail.check, fail.n_rows, rows, fail.values)


# -- quality checks ----------------------------------------------------------------------------


def _site_buckets(store) -> pd.DataFrame:
    """Per system and 5-minute bucket: mean power and mean non-zero temperature."""
    return store.sql(
        f"""
        SELECT system_id,
               to_timestamp(floor(epoch(ts) / {SITE_BUCKET_S}) * {SITE_BUCKET_S}) AS bucket,
               avg(p_w) AS p_w,
               avg(CASE WHEN temp_c <> 0 THEN temp_c END) AS temp_c
        FROM readings GROUP BY 1, 2 ORDER BY 1, 2
        """
    )


def _merge_periods(
    system_id: str,
    ts: pd.Series,
    mask: np.ndarray,
    check: str,
    detail: str | Sequence[str],
    vid: str,
    severity: str = "warning",
) -> pd.DataFrame:
    """The merged periods of one check's mask; ``detail``: one text, or one per period."""
    starts, ends = C._runs(mask)
    if len(starts) == 0:
        return pd.DataFrame(columns=_schema.FLAGS.names)
    t = pd.DatetimeIndex(ts)
    if isinstance(detail, str):
        texts: Any = detail
    else:
        texts = list(detail)
        if len(texts) != len(starts):  # per-event texts of events merged into fewer periods
            texts = ["; ".join(texts)] * len(starts) if texts else ""
    return pd.DataFrame(
        {
            "system_id": system_id,
            "start": t[starts],
            "end": t[ends - 1],
            "check": check,
            "severity": severity,
            "detail": texts,
            "n_readings": (ends - starts).astype(np.int64),
            "validation_id": vid,
        }
    )


def _ingest_rejections(store) -> dict[str, tuple[int, int]]:
    """Per system: rows quarantined and rows recorded as exact duplicates at ingest."""
    out: dict[str, list[int]] = {}
    for k, table in enumerate(("quarantine", "duplicates")):
        if table not in store.manifest:
            continue
        try:
            counts = store.sql(
                f"SELECT system_id, count(*) AS n FROM {table} "
                "WHERE system_id IS NOT NULL GROUP BY 1"
            )
        except StoreError:
            continue
        for row in counts.itertuples():
            out.setdefault(str(row.system_id), [0, 0])[k] = int(row.n)
    return {sid: (q, d) for sid, (q, d) in out.items()}


def _summary(sid: str, n: int, notes: dict, details: dict, rejected: dict) -> dict:
    """The per-system line of the report: readings, rejected share, energies, doubts, warnings."""
    q, d = rejected.get(sid, (0, 0))
    energy = notes.get("energy", {})
    power, counter = energy.get("power_wh"), energy.get("counter_wh")
    mismatch = (power - counter) / counter if counter else None
    warnings = []
    if energy.get("valid_power_wh", 0.0) < SUMMARY_MIN_ENERGY_WH:
        by = energy.get("doubted_by") or {}
        why = (
            "every reading is flagged " + ", ".join(f"{c} ({k:,})" for c, k in by.items())
            if by
            else "the readings hold no production"
        )
        warnings.append(f"no measured energy: {why}")
        if "inverted_sign" in by:
            warnings.append(details["inverted_sign"])
    if mismatch is not None and abs(mismatch) > SUMMARY_MAX_MISMATCH_SHARE:
        warnings.append(
            f"the power's energy and the counter's differ by {mismatch:+.1%} "
            f"(more than {SUMMARY_MAX_MISMATCH_SHARE:.0%}): see energy_mismatch"
        )
    total = n + q + d
    if total and q / total > SUMMARY_MAX_REJECTED_SHARE:
        warnings.append(
            f"{q / total:.1%} of its rows were rejected at ingest ({q:,} in the quarantine "
            "table, with their reasons)"
        )
    return {
        "readings": n,
        "quarantined": q,
        "duplicates": d,
        "rejected_share": q / total if total else 0.0,
        "power_all_wh": energy.get("power_all_wh"),
        "power_wh": power,
        "counter_wh": counter,
        "mismatch_share": mismatch,
        "valid_power_wh": energy.get("valid_power_wh"),
        "counter_resets": energy.get("resets", 0),
        "doubted_share": energy.get("doubted_share", 0.0),
        "doubted_by": energy.get("doubted_by", {}),
        "warnings": warnings,
    }


def _lookup(series: pd.Series, keys: np.ndarray, missing) -> np.ndarray:
    """``series`` (sorted float index) at ``keys``, ``missing`` where absent (no hash index)."""
    index = series.index.to_numpy(dtype=float)
    values = series.to_numpy()
    if len(index) == 0:
        return np.full(len(keys), missing)
    pos = np.clip(np.searchsorted(index, keys), 0, len(index) - 1)
    return np.where(index[pos] == keys, values[pos], missing)


def _potential_w(t_s: np.ndarray, system: C.SystemInfo, sun: C.SunData) -> np.ndarray | None:
    """The system's unclipped clear-sky AC potential at epoch seconds ``t_s`` [W].

    pvlib's chain of :mod:`mpvbench.profiles._potential` without the inverter limit, on the
    sun's 5-minute grid (its solar position and Ineichen clear sky, computed once for all the
    checks), interpolated; None without coordinates or module power (a limit cannot be told
    from a frozen meter without it).
    """
    if not system.located or not system.dc_power_w or "grid" not in sun.extra or len(t_s) == 0:
        return None
    from mpvbench.profiles._potential import PotentialSystem, potentials_at

    ps = PotentialSystem.from_row(
        {
            "latitude_deg": system.latitude_deg,
            "longitude_deg": system.longitude_deg,
            "tilt_deg": system.tilt_deg,
            "azimuth_deg": system.azimuth_deg,
            "dc_power_w": system.dc_power_w,
            "ac_power_w": system.ac_power_w,
        }
    )
    grid = sun.extra["grid"]
    _, pot = potentials_at(ps, grid, sun.extra["solpos"], sun.extra["clearsky"])
    return np.interp(t_s, grid.asi8.astype(np.float64) / 1e9, pot)


def validate_system(
    readings: pd.DataFrame,
    system: C.SystemInfo,
    th: C.Thresholds,
    *,
    site: pd.DataFrame | None = None,
    ratings: dict[str, float] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any], dict]:
    """Run every check on one system's readings.

    Parameters
    ----------
    readings : pandas.DataFrame
        The system's readings sorted by ``ts`` (columns of the readings table).
    system : SystemInfo
    th : Thresholds
    site : pandas.DataFrame, optional
        The other systems of the site: ``system_id``, ``bucket`` (5-minute UTC), ``p_w``,
        ``temp_c`` (bucket means).
    ratings : dict, optional
        AC rating [W] of each of those systems.

    Returns
    -------
    (masks, details, notes)
        ``masks``: check name -> boolean array aligned to ``readings``; ``details``: check
        name -> text, or a list of one text per flagged period; ``notes``: what the checks
        could not do or assumed, and the system's energies (``energy``).
    """
    if not isinstance(readings.index, pd.RangeIndex) or readings.index.start != 0:
        readings = readings.reset_index(drop=True)
    n = len(readings)
    notes: dict[str, Any] = {}
    t_mid = C._midpoints(readings)
    sun = C.sun_data(t_mid, system)
    if not system.located:
        notes["sun"] = "no coordinates: daylight, outage, night and orientation checks skipped"
    masks: dict[str, np.ndarray] = {}
    details: dict[str, Any] = {}
    p = readings["p_w"].to_numpy(dtype=float)
    lit = C.daylight(sun, th)

    # a meter that counts generation as negative explains the other power findings of its days
    inverted, inv_info = C.inverted_sign(readings, sun, system, th)
    inverted = inverted.to_numpy()
    masks["inverted_sign"] = inverted
    if inverted.any():
        details["inverted_sign"] = (
            f"daylight power is negative on {inv_info['inverted_days']} of {inv_info['days']} "
            f"days and follows the clear-sky shape (r = {inv_info['corr']:.2f}): the meter counts "
            f"generation as negative; set invert_power = true under [systems.{system.system_id}] "
            "in systems.toml and ingest the raw files into a new store"
        )
    else:
        details["inverted_sign"] = (
            f"daylight power below -{th.inverted_min_p_w:g} W with a clear-sky shape"
        )
    p_gen = np.where(inverted, -p, p)

    lead, trail = C.commissioning(readings, th, p_w=p_gen)
    masks["not_commissioned"] = lead.to_numpy()
    details["not_commissioned"] = f"no reading above {th.production_min_p_w:g} W before this"
    masks["decommissioned"] = trail.to_numpy()
    details["decommissioned"] = f"no reading above {th.production_min_p_w:g} W after this"
    explained = masks["not_commissioned"] | masks["decommissioned"]

    site_producing = None
    site_known = None
    site_temp = None
    reference = None
    bucket = np.floor(C._epoch_s(readings["ts"]) / SITE_BUCKET_S) * SITE_BUCKET_S
    if site is not None and len(site):
        ratings = ratings or {}
        site = site.copy()
        site["t"] = C._epoch_s(site["bucket"])
        share = site["system_id"].map(lambda s: ratings.get(s) or 600.0)
        site["producing"] = site["p_w"].abs() > th.site_producing_share * share
        prod = site.groupby("t")["producing"].any()
        site_producing = _lookup(prod, bucket, False).astype(bool)
        site_known = _lookup(pd.Series(True, index=prod.index), bucket, False).astype(bool)
        temps = site.dropna(subset=["temp_c"])
        counts = temps.groupby("t")["temp_c"].count()
        med = temps.groupby("t")["temp_c"].median().where(counts >= 2)
        site_temp = _lookup(med, bucket, np.nan)
        ref = site.groupby("t")["p_w"].mean()
        reference = pd.Series(
            ref.to_numpy(),
            index=pd.to_datetime(ref.index.to_numpy() + SITE_BUCKET_S / 2, unit="s", utc=True),
        )
        notes["same_site"] = sorted(site["system_id"].unique().tolist())

    if system.located:
        masks["outage"] = C.outage(
            readings, sun, th, site_producing=site_producing, exclude=explained | inverted
        ).to_numpy()
        details["outage"] = (
            f"p_w <= {th.outage_max_p_w:g} W while clear-sky GHI > "
            f"{th.outage_min_clearsky_ghi:g} W/m2 for >= {th.outage_min_duration_s / 3600:g} h "
            f"(>= {th.outage_min_duration_site_s / 60:g} min while a same-site system produced)"
        )
        masks["night_production"] = C.night_production(readings, sun, th).to_numpy()
        details["night_production"] = (
            f"p_w > {th.night_min_p_w:g} W with the sun below {th.night_max_elevation_deg:g} deg"
        )
    masks["sensor_offline"] = C.sensor_offline(readings, th, site_median_c=site_temp).to_numpy()
    del site_temp, bucket  # one system's arrays are large: free what the later checks need not
    details["sensor_offline"] = (
        f"temp_c exactly 0.0 for >= {th.sensor_zero_min_run} readings, or > "
        f"{th.sensor_site_max_diff_k:g} K from the site's other plugs"
    )
    masks["spike"] = C.spike(readings, system, th).to_numpy()
    details["spike"] = (
        f"p_w > {th.spike_rating_factor:g} x inverter rating"
        + (f" ({system.ac_power_w:g} W)" if system.ac_power_w else " (no rating: skipped)")
        + f" and > {th.spike_jump_share:g} x rating above its neighbours"
    )

    # clipping first: the stuck check spares a plateau that an inverter limit explains
    potential = _potential_w(t_mid, system, sun) if system.located else None
    levels = CL.clipping_levels(readings, system, th, daylight=lit, exclude=masks["spike"])
    potential, factor = CL.rescaled_potential(readings, potential, levels, th, daylight=lit)
    if factor != 1.0:
        notes["clipping_potential"] = (
            f"the readings exceed the clear-sky potential of the metadata by {factor:.2f}x: "
            "the clipping check scales it up (the module power in the metadata is too low)"
        )
    candidate, level_of = CL.plateau_candidates(
        readings, levels, potential, th, daylight=lit,
        site_producing=site_producing, site_known=site_known,
    )  # fmt: skip
    masks["stuck"] = C.stuck(readings, th, plateau=candidate).to_numpy()
    details["stuck"] = (
        f"p_w > {th.stuck_min_p_w:g} W unchanged (to {th.stuck_decimals} decimals) for >= "
        f"{th.stuck_min_duration_s / 60:g} min, not explained by an inverter limit"
    )
    masks["clipping"] = CL.clipping(
        readings, candidate, level_of, potential, th, rating_w=system.ac_power_w,
        stuck=masks["stuck"],
    ).to_numpy()  # fmt: skip
    del candidate
    if potential is None:
        notes["clipping"] = (
            "no coordinates or module power: no clear-sky potential, clipping not detected"
        )
    clipped_levels = sorted({float(x) for x in level_of[masks["clipping"]]})
    details["clipping"] = _clipping_detail(clipped_levels, system, th)
    del level_of, potential
    masks["negative_power"] = C.negative_power(readings, th).to_numpy() & ~inverted
    details["negative_power"] = f"p_w < {th.negative_min_p_w:g} W"
    irregular, duplicate, stamp_info = C.stamp_checks(readings, th)
    masks["irregular_stamps"] = irregular.to_numpy()
    masks["duplicate_stamps"] = duplicate.to_numpy()
    step = stamp_info.get("step_s", float("nan"))
    details["irregular_stamps"] = (
        f"stamp off the logger's {step:g} s schedule by > {th.irregular_max_phase_share:g} step"
    )
    details["duplicate_stamps"] = (
        f"stamp < {th.duplicate_max_step_share:g} x {step:g} s after the previous one"
    )
    if stamp_info.get("event_driven"):
        notes["irregular_stamps"] = (
            f"{stamp_info['irregular_share']:.0%} of the stamps are off any schedule: the "
            "logger records on events, so irregular stamps are not flagged"
        )
    masks["dst_gap"] = C.dst_gap(readings, system, th).to_numpy()
    details["dst_gap"] = f"one-hour gap or repeated hour at a DST change of {system.timezone}"
    masks["clock_jump"] = C.clock_jump(readings, sun, th, reference=reference).to_numpy()
    details["clock_jump"] = (
        "whole-hour backward step, or forward jump after which the data continue (the energy "
        "counter advanced by one step, or the power fits "
        + ("the same-site systems" if reference is not None else "the clear-sky shape")
        + " better shifted back)"
    )

    # the energy counter as a witness
    steps = CT.counter_steps(readings, th)
    masks["counter_reset"] = CT.counter_reset(
        readings, steps, exclude=masks["clock_jump"]
    ).to_numpy()
    resets = np.flatnonzero(masks["counter_reset"])
    e_all = readings["e_wh"].to_numpy(dtype=float, na_value=np.nan) if "e_wh" in readings else None
    details["counter_reset"] = [
        f"the energy counter fell from {e_all[i - 1]:.1f} Wh to {e_all[i]:.1f} Wh (a reset or "
        "a rollover): the energy of that step is taken from the power"
        for i in resets
    ] or "the energy counter fell (a reset or a rollover)"
    mismatch, days = CT.energy_mismatch(readings, steps, system, th, exclude=inverted)
    masks["energy_mismatch"] = mismatch.to_numpy()
    details["energy_mismatch"] = [
        f"{d['day']}: the power integrates to {d['power_wh']:.0f} Wh, the energy counter rose "
        f"by {d['counter_wh']:.0f} Wh ({_signed_share(d['power_wh'], d['counter_wh'])})"
        for d in days
    ] or (
        f"a solar day whose power and counter energies differ by > "
        f"{th.energy_mismatch_max_share:.0%} (and > {th.energy_mismatch_min_wh:g} Wh)"
    )
    doubted = np.zeros(n, dtype=bool)
    for check in INVALIDATING:
        if check in masks:
            doubted |= masks[check]
    totals = CT.energy_totals(steps, valid=~doubted, exclude=inverted)
    totals["doubted_share"] = float(doubted.mean()) if n else 0.0
    totals["doubted_by"] = {
        c: int(masks[c].sum()) for c in INVALIDATING if c in masks and masks[c].any()
    }
    notes["energy"] = totals
    del steps

    # metadata against data: system-level findings (the period spans the system's readings)
    suspect = masks["spike"] | explained | masks.get("outage", np.zeros(n, bool)) | inverted
    bad, text, peak = C.rating_mismatch(readings, system, th, exclude=masks["spike"])
    notes["observed_peak_w"] = peak
    masks["rating_mismatch"] = np.full(n, bad)
    details["rating_mismatch"] = text + METADATA_SUFFIX
    est = C.estimate_orientation(readings, system, th, exclude=suspect) if system.located else None
    bad, text = C.orientation_mismatch(est, system, th)
    notes["orientation"] = est
    masks["orientation_mismatch"] = np.full(n, bad)
    details["orientation_mismatch"] = text + METADATA_SUFFIX
    return masks, details, notes


def _signed_share(power_wh: float, counter_wh: float) -> str:
    if counter_wh > 0:
        return f"power {(power_wh - counter_wh) / counter_wh:+.1%} against the counter"
    return "the counter did not rise"


def _clipping_detail(levels: list[float], system: C.SystemInfo, th: C.Thresholds) -> str:
    where = " and ".join(f"{lv:.0f} W" for lv in levels) if levels else "an inverter limit"
    rating = f" (rating {system.ac_power_w:.0f} W)" if system.ac_power_w else ""
    return (
        f"power flat at {where}{rating} for >= {th.clipping_min_duration_s / 60:g} min while the "
        "clear-sky potential exceeds it: the inverter clips (information only; the readings "
        "stay measured)"
    )


def _release_memory() -> None:
    """Return freed memory to the system between systems: Python's garbage, Arrow's pool, and
    the C heap (glibc keeps freed pages of a process that allocates and frees large arrays;
    ``malloc_trim`` hands them back, as dask.distributed does for its workers)."""
    gc.collect()
    pa.default_memory_pool().release_unused()
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


def _load_libc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return libc if libc is not None and hasattr(libc, "malloc_trim") else None


_LIBC = _load_libc()


def _file_systems(path) -> tuple[str, str] | None:
    """(min, max) of a readings file's ``system_id`` from its row-group statistics."""
    meta = pq.ParquetFile(path).metadata
    col = meta.schema.to_arrow_schema().get_field_index("system_id")
    lo, hi = None, None
    for g in range(meta.num_row_groups):
        stats = meta.row_group(g).column(col).statistics
        if stats is None or not stats.has_min_max:
            return None
        lo = stats.min if lo is None else min(lo, stats.min)
        hi = stats.max if hi is None else max(hi, stats.max)
    return (lo, hi) if lo is not None else None


def _system_readings(store, system_id: str, ranges: dict | None = None) -> pd.DataFrame:
    """One system's readings sorted by time, read from the store's committed Parquet files.

    Only the files whose statistics can hold the system are read (the store partitions its
    files by system), so memory grows with one system, not the store; file names stay
    categorical (one string each).
    """
    ranges = ranges if ranges is not None else {}
    parts = []
    for path in dict.fromkeys(store.files("readings")):
        if path not in ranges:
            ranges[path] = _file_systems(path)
        r = ranges[path]
        if r is not None and not (r[0] <= system_id <= r[1]):
            continue
        t = pq.read_table(path, columns=["system_id", *_READING_COLUMNS])
        if r is None or r[0] != r[1]:
            t = t.filter(pc.equal(t.column("system_id").cast(pa.string()), system_id))
        if t.num_rows:
            parts.append(t.drop_columns(["system_id"]))
    if not parts:
        return pd.DataFrame(columns=_READING_COLUMNS)
    # file names stay dictionary-encoded; pandas unifies the dictionaries into one categorical
    table = pa.concat_tables(parts)
    del parts
    # one block per column, each freed as soon as it is converted: no second copy of the table
    frame = table.to_pandas(self_destruct=True, split_blocks=True)
    del table
    _release_memory()  # the files' tables are gone: the checks' arrays reuse that memory
    if not isinstance(frame["source_file"].dtype, pd.CategoricalDtype):
        frame["source_file"] = frame["source_file"].astype("category")
    t_int = pd.DatetimeIndex(frame["ts"]).asi8
    if len(t_int) > 1 and (np.diff(t_int) < 0).any():
        frame = frame.iloc[np.argsort(t_int, kind="stable")].reset_index(drop=True)
    return frame


def _examples(readings: pd.DataFrame, mask: np.ndarray) -> list[dict]:
    idx = np.flatnonzero(mask)[:N_EXAMPLES]
    out = []
    for i in idx:
        row = readings.iloc[int(i)]
        ex = {"ts": pd.Timestamp(row["ts"]).isoformat(), "p_w": float(row["p_w"])}
        if "temp_c" in readings and pd.notna(row["temp_c"]):
            ex["temp_c"] = float(row["temp_c"])
        out.append(ex)
    return out


def _new_id(started: pd.Timestamp) -> str:
    return f"{started:%Y%m%dT%H%M%SZ}-{os.getpid()}-{secrets.token_hex(3)}"


def validate_store(
    store,
    *,
    system_ids: Sequence[str] | str | None = None,
    config: str | os.PathLike | None = None,
    thresholds: dict | None = None,
    write: bool = True,
    progress: Callable[[str], None] | None = None,
) -> ValidationReport:
    """Schema checks of every table and quality checks of every system; flags written.

    Parameters
    ----------
    store : Store or path
        The store (``mpvbench.open_store``) or its folder.
    system_ids : str or sequence of str, optional
        Only these systems (flags of the other systems are kept).
    config : path, optional
        TOML file with threshold overrides (``[validate]``, ``[systems.<id>.validate]``).
    thresholds : dict, optional
        Further overrides of the global thresholds (name -> number).
    write : bool, default True
        Write the flags and validations into the store (skipped, and said so, when the
        schema checks found errors: flags over invalid tables would mislead).
    progress : callable, optional
        Called with a short label before each file or system.

    Returns
    -------
    ValidationReport
    """
    from mpvbench.store import Store, open_store

    if not isinstance(store, Store):
        store = open_store(store)
    if not store.path.is_dir():
        raise StoreError(f"{store.path}: no store here (run `mpvbench ingest` first)")
    started = pd.Timestamp.now(tz="UTC").floor("us")
    vid = _new_id(started)
    glob, per = load_config(config)
    glob = {**glob, **(thresholds or {})}
    base = C.Thresholds.from_mapping(glob, where="thresholds")
    report = ValidationReport(vid, started, thresholds=base.as_dict())

    from mpvbench.store import INGEST_TABLES

    # size and footer of each file (the columns are the schema checks' to report in detail)
    store.require_intact(INGEST_TABLES, command="validate", schemas=False)
    # damaged files of the tables this validation rewrites are replaced, not reported
    own_damage = [p for p in store.verify(OWN_TABLES, full=True) if p.kind != "unrecorded"]
    for problem in own_damage:
        report.repaired.append(f"{problem.rel}: {problem.problem}; replaced by this validation")
    skip = frozenset(p.rel for p in own_damage)
    report.schema_errors, report.tables = check_schemas(store, progress=progress, skip=skip)
    broken = sorted({e["table"] for e in report.schema_errors} & {"readings", "systems"})
    if broken:
        # checks over tables that fail their schema would report the damage as data quality
        report.skipped = (
            f"quality checks not run: the {' and '.join(broken)} table(s) fail their schema"
        )
        report.flags = pd.DataFrame(columns=_schema.FLAGS.names)
        if write:  # the failed run is recorded (profiles refuses such a store), flags kept
            _write(store, None, pd.DataFrame(_schema_rows(report, vid, started)), None, skip)
        return report

    systems = store.systems()
    if isinstance(system_ids, str):
        system_ids = [system_ids]
    known = set(systems["system_id"]) | set(
        store.sql("SELECT DISTINCT system_id FROM readings")["system_id"]
    )
    if system_ids is not None:
        unknown = [s for s in system_ids if s not in known]
        if unknown:
            raise ConfigError(
                f"unknown system {', '.join(unknown)}; the store has {', '.join(sorted(known))}"
            )
    targets = sorted(system_ids if system_ids is not None else known)
    info = {
        row["system_id"]: C.SystemInfo.from_row(row) for row in systems.to_dict(orient="records")
    }
    buckets = _site_buckets(store) if targets else None
    rejected = _ingest_rejections(store)
    store.close()  # DuckDB keeps the aggregation's memory while its connection lives
    ratings = {sid: s.ac_power_w for sid, s in info.items()}

    flag_frames = []
    val_rows = []
    file_ranges: dict = {}
    for sid in targets:
        if progress:
            progress(sid)
        system = info.get(sid, C.SystemInfo(sid))
        th = base.updated(per.get(sid, {}), where=f"[systems.{sid}.validate]")
        readings = _system_readings(store, sid, file_ranges)
        same_site = None
        if system.site is not None and buckets is not None:
            others = [o for o, s in info.items() if s.site == system.site and o != sid]
            same_site = buckets[buckets["system_id"].isin(others)]
        ts_int = pd.DatetimeIndex(readings["ts"]).asi8
        repeated = np.flatnonzero(ts_int[1:] == ts_int[:-1]) + 1
        if len(repeated):
            # one stamp in two files (each file alone passed its unique-key check)
            values = tuple(
                f"{sid} {pd.Timestamp(readings['ts'].iloc[i]).isoformat()}" for i in repeated[:20]
            )
            report.schema_errors.append(
                _error(
                    "readings",
                    "*",
                    "system_id, ts",
                    "unique_across_files",
                    len(repeated),
                    (),
                    values,
                )
            )
        masks, details, notes = validate_system(
            readings, system, th, site=same_site, ratings=ratings
        )
        n = len(readings)
        entry = {"n_readings": n, "checks": {}, "notes": _jsonable(notes)}
        if th != base:
            entry["thresholds"] = {k: v for k, v in th.as_dict().items() if base.as_dict()[k] != v}
        for check in C.CHECKS:
            if check not in masks:
                entry["checks"][check] = {"skipped": True, "detail": notes.get("sun", "")}
                continue
            mask = masks[check]
            severity = "info" if check in C.INFO_CHECKS else "warning"
            periods = _merge_periods(
                sid, readings["ts"], mask, check, details[check], vid, severity
            )
            flag_frames.append(periods)
            k = int(mask.sum())
            text = details[check] if isinstance(details[check], str) else "; ".join(details[check])
            entry["checks"][check] = {
                "severity": severity,
                "metadata": check in C.METADATA_CHECKS,
                "n_flagged": k,
                "share": k / n if n else 0.0,
                "n_periods": len(periods),
                "periods": [
                    {
                        "start": r.start.isoformat(),
                        "end": r.end.isoformat(),
                        "n_readings": int(r.n_readings),
                    }
                    for r in periods.head(N_PERIODS_REPORTED).itertuples()
                ],
                "examples": _examples(readings, mask),
                "detail": text,
            }
            val_rows.append(
                {
                    "validation_id": vid,
                    "started_at": started,
                    "system_id": sid,
                    "check": check,
                    "severity": severity,
                    "n_readings": n,
                    "n_flagged": k,
                    "share_flagged": k / n if n else 0.0,
                    "n_periods": len(periods),
                    "thresholds": json.dumps(th.as_dict(), sort_keys=True),
                    "detail": text,
                }
            )
        entry["summary"] = _summary(sid, n, notes, details, rejected)
        report.systems[sid] = entry
        del readings, masks
        _release_memory()  # one system's arrays are gone before the next one's are made
    val_rows.extend(_schema_rows(report, vid, started))
    frames = [f for f in flag_frames if len(f)]
    flags = (
        pd.concat(frames, ignore_index=True)
        if frames
        else pd.DataFrame({c: pd.Series(dtype=object) for c in _schema.FLAGS.names})
    )
    report.flags = flags
    if write:
        if report.schema_errors:
            # the failed run is recorded (profiles refuses such a store); the flags are kept
            logger.warning("schema errors: flags not written, the failed validation recorded")
            rows = [r for r in val_rows if str(r["check"]).startswith("schema:")]
            _write(store, None, pd.DataFrame(rows), None, skip)
        else:
            _write(store, flags, pd.DataFrame(val_rows), targets if system_ids else None, skip)
            report.written = True
    return report


#: Tables that a validation writes: a damaged file of theirs is replaced, not an error.
OWN_TABLES = ("flags", "validations")


def _schema_rows(report: ValidationReport, vid: str, started: pd.Timestamp) -> list[dict]:
    """One ``validations`` row per table: ``schema:<table>``, its failures (``ok`` if none)."""
    rows = []
    for table, tinfo in report.tables.items():
        errs = [e for e in report.schema_errors if e["table"] == table]
        n_rows = int(tinfo["rows"])
        n_flagged = int(min(sum(e["n_rows"] for e in errs), max(n_rows, 1 if errs else 0)))
        rows.append(
            {
                "validation_id": vid,
                "started_at": started,
                "system_id": None,
                "check": f"schema:{table}",
                "severity": "error",
                "n_readings": n_rows,
                "n_flagged": n_flagged,
                "share_flagged": n_flagged / n_rows if n_rows else (1.0 if errs else 0.0),
                "n_periods": 0,
                "thresholds": None,
                "detail": "; ".join(e["message"] for e in errs[:5]) or "ok",
            }
        )
    return rows


def _to_table(frame: pd.DataFrame, schema: pa.Schema) -> pa.Table:
    frame = frame.reindex(columns=schema.names)
    return pa.Table.from_pandas(frame, schema=schema, preserve_index=False)


def _write(
    store,
    flags: pd.DataFrame | None,
    validations: pd.DataFrame,
    only: list | None,
    damaged: frozenset[str] = frozenset(),
) -> None:
    """Replace the flags (of ``only`` systems, or all; ``None``: keep them) and append the
    validation rows. ``damaged``: files of the flags and validations tables that cannot be
    read; the validations table is then rewritten from its readable files."""
    if not hasattr(store, "transaction"):
        raise StoreError("this store has no transaction API; cannot write flags")
    with store.transaction(lock_timeout=600.0) as tx:
        if flags is not None:
            if only is not None:
                if damaged & set(tx.manifest.get("flags") or []):
                    raise StoreError(
                        f"{store.path}: a file of the flags table is damaged; validate every "
                        "system (without --system) to rewrite the flags"
                    )
                old = store.table("flags") if "flags" in store.manifest else None
                if old is not None and len(old):
                    kept = old[~old["system_id"].isin(only)]
                    flags = pd.concat([kept, flags], ignore_index=True) if len(kept) else flags
            flags = flags.sort_values(["system_id", "check", "start"], kind="stable")
            tx.replace("flags", _to_table(flags, _schema.FLAGS))
        new = _to_table(validations, _schema.VALIDATIONS)
        lost = damaged & set(tx.manifest.get("validations") or [])
        if lost:
            kept = [
                pq.read_table(store.path / rel, schema=_schema.VALIDATIONS)
                for rel in tx.manifest.get("validations") or []
                if rel not in lost
            ]
            logger.warning(
                "%s: %d damaged file(s) of the validations table dropped (the history of "
                "earlier validations they held is lost)",
                store.path,
                len(lost),
            )
            tx.replace("validations", pa.concat_tables([*kept, new]))
        else:
            tx.append("validations", new)
        tx.commit()


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, pd.Timestamp):
        return x.isoformat()
    return x
