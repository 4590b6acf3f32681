"""Export a store's profiles and systems as a Frictionless data package.

The folder gets ``profiles.csv`` and ``systems.csv`` (with Parquet copies beside them) and a
``datapackage.json`` that describes every field with its type, unit and meaning (Frictionless
Table Schema), the primary and foreign keys, and the licence and citation of the MPVBench
release the readings came from (found by the sha256 of the ingested files). Any tool that reads
Frictionless data packages (``frictionless validate``, R's ``frictionless``, pandas) can then use
the data without mpvbench.

When the store has no profiles yet, the readings are exported instead (resource ``readings``);
the package's description says so and a warning is logged.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench import __version__, _schema
from mpvbench.errors import StoreError

__all__ = ["export_datapackage", "FIELDS"]

logger = logging.getLogger(__name__)

#: column -> (description, unit) of every exported field; unit None for unit-less fields.
FIELDS: dict[str, tuple[str, str | None]] = {
    "system_id": ("System identifier, as in the MPVBench files (1a, 1b, 2a, 2b, 1c).", None),
    "ts": ("Interval start, UTC (ISO 8601).", None),
    "p_w": ("Mean AC active power at the plug over the interval, generation positive.", "W"),
    "e_wh": ("Energy in the interval (profiles) or cumulative counter (readings).", "Wh"),
    "temp_c": ("Temperature reported by the smart plug.", "degC"),
    "interval_s": ("Averaging period of the source; empty for instantaneous samples.", "s"),
    "source": ("Origin of the value: measured, interpolated, modelled or missing.", None),
    "coverage": ("Share of the interval backed by readings (0 to 1).", "1"),
    "fill_reason": ("The quality flag or gap that caused a fill.", None),
    "profile_id": ("The profile build that wrote the row.", None),
    "site": ("Site name.", None),
    "latitude_deg": ("Latitude (WGS 84).", "deg"),
    "longitude_deg": ("Longitude (WGS 84).", "deg"),
    "coordinates_approximate": ("True when the coordinates are the site's approximate ones.", None),
    "timezone": ("IANA time zone of the site.", None),
    "tilt_deg": ("Module tilt from horizontal.", "deg"),
    "azimuth_deg": ("Module azimuth, pvlib convention: 180 = south, 90 = east.", "deg"),
    "module_count": ("Number of PV modules.", None),
    "module_model": ("PV module model, as written in the metadata.", None),
    "module_wp": ("Rated power of one module at STC.", "W"),
    "dc_power_w": ("Rated DC power of the system (modules x Wp).", "W"),
    "inverter_model": ("Microinverter model.", None),
    "ac_power_w": ("Microinverter AC rating.", "W"),
    "meter_model": ("Smart-plug meter model.", None),
    "source_file": ("Metadata file the row was read from.", None),
    "metadata_flags": ("Contradictions found in the metadata, separated by '; '.", None),
}

_TYPES = {
    pa.string(): "string",
    pa.float64(): "number",
    pa.int64(): "integer",
    pa.bool_(): "boolean",
    _schema.UTC_TS: "datetime",
}

_READINGS_COLUMNS = ["system_id", "ts", "p_w", "e_wh", "temp_c", "interval_s"]

#: The resources an export can write (their files are replaced by the next export).
_RESOURCES = ("profiles", "readings", "systems")


def _table_schema(schema: pa.Schema, primary_key: list[str]) -> dict[str, Any]:
    fields = []
    for f in schema:
        desc, unit = FIELDS.get(f.name, ("", None))
        entry: dict[str, Any] = {"name": f.name, "type": _TYPES[f.type]}
        if desc:
            entry["description"] = desc + (f" [{unit}]" if unit else "")
        if unit:
            entry["unit"] = unit
        if not f.nullable or f.name in primary_key:
            entry["constraints"] = {"required": True}
        fields.append(entry)
    return {"fields": fields, "primaryKey": primary_key, "missingValues": [""]}


def _csv_frame(df: pd.DataFrame, schema: pa.Schema) -> pd.DataFrame:
    out = df.copy()
    for f in schema:
        if f.type == _schema.UTC_TS:
            ts = pd.to_datetime(out[f.name], utc=True)
            out[f.name] = ts.dt.strftime("%Y-%m-%dT%H:%M:%SZ").where(ts.notna(), None)
        elif f.type == pa.bool_():
            out[f.name] = out[f.name].map({True: "true", False: "false"})
        elif f.type == pa.int64():
            out[f.name] = out[f.name].astype("Int64")
    return out


def _has_table(store, name: str) -> bool:
    df = store.sql(
        "SELECT count(*) AS n FROM information_schema.tables WHERE table_name = ?", [name]
    )
    return bool(df.n.iloc[0])


class _Writer:
    """One resource: CSV (and Parquet) written system by system, so memory stays bounded."""

    def __init__(self, out: Path, name: str, schema: pa.Schema, parquet: bool):
        self.schema = schema
        self.csv = out / f"{name}.csv"
        self.parquet = out / f"{name}.parquet" if parquet else None
        self._pq: pq.ParquetWriter | None = None
        self._header = True
        self.rows = 0

    def add(self, df: pd.DataFrame) -> None:
        df = df[[f.name for f in self.schema]]
        _csv_frame(df, self.schema).to_csv(
            self.csv, mode="w" if self._header else "a", header=self._header, index=False
        )
        self._header = False
        if self.parquet is not None:
            if self._pq is None:
                self._pq = pq.ParquetWriter(self.parquet, self.schema)
            self._pq.write_table(pa.Table.from_pandas(df, schema=self.schema, preserve_index=False))
        self.rows += len(df)

    def close(self) -> None:
        if self._header:  # no rows: a header-only CSV
            self.add(pd.DataFrame({f.name: pd.Series(dtype=object) for f in self.schema}))
        if self._pq is not None:
            self._pq.close()
        elif self.parquet is not None:
            pq.write_table(self.schema.empty_table(), self.parquet)


def _release_of(store):
    from mpvbench.releases._match import identify_release

    ingests = store.sql("SELECT DISTINCT path, sha256, format FROM ingests WHERE status = 'ok'")
    formats = dict(zip(ingests.path, ingests.format))
    return identify_release(zip(ingests.path, ingests.sha256), formats=formats)


#: The file that marks a folder as a package this export wrote (with the files it wrote).
MARKER = ".mpvbench-export.json"


def _check_target(out: Path, store_root: Path, force: bool) -> str:
    """What the target folder is: ``new``, ``empty``, ``package`` (an earlier export's, by its
    marker) or ``other`` (only with ``force``); a StoreError for anything it must not be."""
    if out.is_symlink():
        raise StoreError(
            f"{out}: is a symbolic link; export writes only into a real folder (give the folder "
            "it points to, if that is where the package should go)"
        )
    for parent in [out, *out.parents]:
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                raise StoreError(f"{parent}: exists and is not a folder; cannot export into {out}")
            break
    real, root = out.resolve(), store_root.resolve()
    if real == root or root in real.parents:
        raise StoreError(
            f"{out}: is inside the store {store_root}; export into a folder of its own"
        )
    if not out.exists():
        return "new"
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return "empty"
    owned = _owned(out)
    if owned is not None and set(entries) <= owned | {MARKER}:
        return "package"
    if force:
        return "other"
    foreign = [e for e in entries if owned is None or e not in owned | {MARKER}]
    shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
    raise StoreError(
        f"{out}: holds files this export did not write ({shown}); export into a new or empty "
        "folder, or pass --force to add the package's files there (files of the same names "
        "are replaced, nothing else is touched)"
    )


def _owned(out: Path) -> set[str] | None:
    """The files an earlier export wrote into ``out`` (from its marker), or None."""
    marker = out / MARKER
    if marker.is_symlink() or not marker.is_file():
        return None
    try:
        doc = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeError):
        return None
    files = doc.get("files") if isinstance(doc, dict) else None
    if doc.get("written_by") != "mpvbench export" or not isinstance(files, list):
        return None
    return {f for f in files if isinstance(f, str) and "/" not in f and f not in ("", ".", "..")}


def _publish(tmp: Path, out: Path, state: str) -> None:
    """Move the package written in ``tmp`` to ``out`` (see :func:`_check_target`)."""
    if state in ("new", "empty"):
        os.replace(tmp, out)  # a rename; an empty folder is replaced
        return
    if state == "package":
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        for p in old.iterdir():
            p.unlink()
        old.rmdir()
        return
    # --force into a folder of other files: our files replace theirs by name, one by one
    previous = _owned(out) or set()
    written = {p.name for p in tmp.iterdir()}
    for p in sorted(tmp.iterdir()):
        os.replace(p, out / p.name)
    for name in previous - written:
        stale = out / name
        if stale.is_file() and not stale.is_symlink():
            stale.unlink()
    tmp.rmdir()


def export_datapackage(
    store,
    out_dir: str | os.PathLike[str],
    *,
    parquet: bool = True,
    force: bool = False,
) -> Path:
    """Write the store's profiles and systems as a Frictionless data package.

    Parameters
    ----------
    store : Store or path
        The store to read (only read).
    out_dir : path
        Target folder: new, empty, or holding a package an earlier export wrote (recognised by
        its marker file ``.mpvbench-export.json``, which lists the files it wrote); that package
        is replaced. Anything else is refused unless ``force``. The package is written into a
        temporary folder beside it and renamed into place; a symbolic link, a folder inside
        the store, or a path below a regular file is refused.
    parquet : bool
        Also write each resource as Parquet (listed in ``datapackage.json`` as resources
        ``<name>-parquet`` with the same Table Schema).
    force : bool
        Write into a folder that holds other files too: the package's files replace files of
        the same names, nothing else there is touched.

    Returns
    -------
    Path
        The ``datapackage.json`` written.

    Raises
    ------
    StoreError
        The path holds no store, or the store has no readings to export.
    """
    import mpvbench

    store = store if hasattr(store, "sql") else mpvbench.open_store(store)
    if not (store.path / "manifest.json").exists():
        raise StoreError(f"{store.path}: no store here")
    store.require_intact(
        ("profiles", "readings", "systems", "ingests"), command="export", full=("profiles",)
    )
    out = Path(out_dir)
    state = _check_target(out, store.path, force)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"{out.parent}: cannot create the folder ({exc.strerror})") from exc
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # a folder as mkdir would make it, not mkdtemp's private one
    try:
        target = _write_package(store, tmp, parquet)
        files = sorted(p.name for p in tmp.iterdir())
        marker = {"written_by": "mpvbench export", "version": __version__, "files": files}
        (tmp / MARKER).write_text(json.dumps(marker, indent=1) + "\n", encoding="utf-8")
        _publish(tmp, out, state)
    except BaseException:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / target.name


def _write_package(store, out: Path, parquet: bool) -> Path:
    """Write the package's files into ``out`` (a new, empty folder)."""

    n_profiles = 0
    if _has_table(store, "profiles"):
        n_profiles = int(store.sql("SELECT count(*) AS n FROM profiles").n.iloc[0])
    if n_profiles:
        name, schema, key = "profiles", _schema.PROFILES, ["system_id", "ts"]
        columns = [f.name for f in schema]
        note = "15-minute profiles of the store (`profiles` table)."
    else:
        name, key = "readings", ["system_id", "ts"]
        schema = pa.schema([_schema.READINGS.field(c) for c in _READINGS_COLUMNS])
        columns = _READINGS_COLUMNS
        note = (
            "The store has no profiles (run `mpvbench profiles` first): this package holds the "
            "normalised readings instead of 15-minute profiles."
        )
        logger.warning("%s: no profiles in the store; exporting the readings instead", store.path)
    ids = store.sql(f"SELECT DISTINCT system_id FROM {name} ORDER BY 1").system_id.tolist()
    if not ids and name == "readings":
        raise StoreError(f"{store.path}: the store has no readings to export")

    data = _Writer(out, name, schema, parquet)
    for sid in ids:
        data.add(
            store.sql(
                f"SELECT {', '.join(columns)} FROM {name} WHERE system_id = ? ORDER BY ts", [sid]
            )
        )
    data.close()
    systems = _Writer(out, "systems", _schema.SYSTEMS, parquet)
    systems.add(store.systems())
    systems.close()

    match = _release_of(store)
    rel = match.release if match.release_id else None
    description = note + (
        f" Readings from {rel.dataset} release {rel.id} (commit {rel.commit})."
        if rel
        else " The readings match no known MPVBench release (by sha256 of the ingested files)."
    )
    data_schema = _table_schema(schema, key)
    data_schema["foreignKeys"] = [
        {"fields": "system_id", "reference": {"resource": "systems", "fields": "system_id"}}
    ]
    resources: list[dict[str, Any]] = [
        {
            "name": name,
            "path": data.csv.name,
            "profile": "tabular-data-resource",
            "format": "csv",
            "mediatype": "text/csv",
            "encoding": "utf-8",
            "description": note,
            "schema": data_schema,
        },
        {
            "name": "systems",
            "path": systems.csv.name,
            "profile": "tabular-data-resource",
            "format": "csv",
            "mediatype": "text/csv",
            "encoding": "utf-8",
            "description": "One row per MPV system: site, orientation and hardware.",
            "schema": _table_schema(_schema.SYSTEMS, ["system_id"]),
        },
    ]
    if parquet:
        for res, writer in ((resources[0], data), (resources[1], systems)):
            schema_copy = {k: v for k, v in res["schema"].items() if k != "foreignKeys"}
            resources.append(
                {
                    "name": f"{res['name']}-parquet",
                    "path": writer.parquet.name,
                    "profile": "tabular-data-resource",
                    "format": "parquet",
                    "mediatype": "application/vnd.apache.parquet",
                    "description": f"The {res['name']} resource as Parquet (same fields).",
                    "schema": schema_copy,
                }
            )
    package: dict[str, Any] = {
        "name": "mpvbench-export",
        "title": "MPVBench balcony PV profiles and systems",
        "description": description,
        "created": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "profile": "data-package",
        "keywords": ["photovoltaics", "balcony PV", "mini-PV", "smart plug"],
        "contributors": [{"title": f"mpvbench {__version__}", "role": "contributor"}],
        "resources": resources,
        "mpvbench": {
            "version": __version__,
            "data": name,
            "rows": data.rows,
            "release_id": rel.id if rel else None,
            "release_match": match.reason or "matched",
        },
    }
    if rel:
        package["sources"] = [{"title": f"{rel.dataset} {rel.id}", "path": rel.repository}]
        if rel.licence != "NOASSERTION":
            package["licenses"] = [{"name": rel.licence, "path": rel.licence_url or rel.repository}]
        if rel.citation:
            package["citation"] = rel.citation
    target = out / "datapackage.json"
    target.write_text(json.dumps(package, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return target
