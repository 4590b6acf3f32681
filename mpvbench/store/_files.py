"""The store's files on disk: layout, the manifest, and flushing.

Layout (all paths relative to the store folder)::

    manifest.json                                   committed state (replaced atomically)
    readings/system_id=<id>/year=<yyyy>/<txid>-<n>.parquet
    quarantine/<txid>.parquet
    duplicates/<txid>.parquet
    ingests/<txid>.parquet
    systems/<txid>.parquet                          the current systems table is the manifest's
    flags/<txid>-<n>.parquet, profiles/...          written by validate and profiles
    catalog.duckdb                                  DuckDB views over the committed files (derived)
    .txn/<txid>.json                                journal of a transaction in progress
    .lock                                           who holds the write lock (information only)

The manifest lists every committed data file. Every file a transaction writes carries the
transaction's id as its name's prefix, and the transaction's journal exists before its first file
does: that is how the store proves which unlisted files it wrote itself (see
:mod:`mpvbench.store._txn`). Files that no journal accounts for are never deleted.
"""

from __future__ import annotations

import json
import os
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import quote

from mpvbench import _schema
from mpvbench._faults import checkpoint
from mpvbench.errors import StoreError
from mpvbench.store._integrity import FileDigest

MANIFEST = "manifest.json"
FORMAT_VERSION = 1
#: Tables and their folders; ``systems`` holds one current file, every other table a list.
TABLE_DIRS = tuple(_schema.TABLES)
#: Names the store itself creates at its top level (a folder holding any of them without a
#: manifest is a damaged store, or someone else's folder: it is never written to).
STORE_NAMES = frozenset({*TABLE_DIRS, MANIFEST, "catalog.duckdb", ".txn"})
JOURNAL_DIR = ".txn"
#: Manifest key of the committed files' sizes and checksums: ``{rel: {"size_bytes", "sha256"}}``
#: (absent in stores written before checksums were recorded).
FILES_KEY = "files"

RECOVERY_HINT = (
    "nothing was changed or deleted; to start afresh, move this folder aside and ingest the raw "
    "files again into a new store (`mpvbench ingest RAW --store NEW_FOLDER`)"
)


def empty_manifest() -> dict[str, Any]:
    manifest: dict[str, Any] = {"format_version": FORMAT_VERSION, "generation": 0}
    for table in TABLE_DIRS:
        manifest[table] = None if table == "systems" else []
    return manifest


def store_entries(root: Path) -> list[str]:
    """Top-level names in ``root`` that belong to a store's layout."""
    try:
        return sorted(p.name for p in root.iterdir() if p.name in STORE_NAMES)
    except FileNotFoundError:
        return []
    except NotADirectoryError as exc:
        raise StoreError(f"{root} is not a folder") from exc
    except OSError as exc:
        raise StoreError(f"{root}: cannot list the folder ({exc.strerror or exc})") from exc


def _valid_rel(rel: Any, table: str) -> bool:
    if not isinstance(rel, str) or not rel:
        return False
    path = PurePosixPath(rel)
    return not path.is_absolute() and ".." not in path.parts and path.parts[0] == table


def validate_manifest(manifest: Any, where: Path) -> dict[str, Any]:
    """Check the manifest's shape; return it with absent (newer) tables filled in as empty."""
    prefix = f"{where}: the store's manifest is damaged"
    if not isinstance(manifest, dict):
        raise StoreError(f"{prefix} (not a JSON object); {RECOVERY_HINT}")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise StoreError(
            f"{where}: store format version {manifest.get('format_version')!r} is not "
            f"{FORMAT_VERSION}; this mpvbench cannot read it"
        )
    generation = manifest.get("generation")
    if not isinstance(generation, int) or isinstance(generation, bool) or generation < 0:
        raise StoreError(f"{prefix} (generation {generation!r}); {RECOVERY_HINT}")
    out = dict(manifest)
    for table in TABLE_DIRS:
        value = manifest.get(table, None if table == "systems" else [])
        if table == "systems":
            ok = value is None or _valid_rel(value, table)
        else:
            ok = isinstance(value, list) and all(_valid_rel(r, table) for r in value)
        if not ok:
            raise StoreError(f"{prefix} (entry {table!r}); {RECOVERY_HINT}")
        out[table] = value
    files = manifest.get(FILES_KEY, {})
    if not isinstance(files, dict):
        raise StoreError(f"{prefix} (entry {FILES_KEY!r}); {RECOVERY_HINT}")
    out[FILES_KEY] = files
    return out


def read_manifest(root: Path) -> dict[str, Any]:
    """The committed manifest; an empty one for a new store.

    A folder that holds store files but no manifest is reported, never taken for a new store.
    """
    path = root / MANIFEST
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        found = [n for n in store_entries(root) if n != JOURNAL_DIR]
        journals = root / JOURNAL_DIR
        if found and journals.is_dir() and any(journals.glob("*.json")):
            return empty_manifest()  # the first transaction was interrupted: nothing committed
        if found:
            raise StoreError(
                f"{root}: {MANIFEST} is missing but the folder holds {', '.join(found)}; it is "
                f"a damaged store or not a store at all; {RECOVERY_HINT}"
            ) from None
        return empty_manifest()
    except IsADirectoryError:
        raise StoreError(f"{path} is a folder, not the store's manifest; {RECOVERY_HINT}") from None
    except (OSError, UnicodeError) as exc:
        raise StoreError(f"{path}: the store's manifest cannot be read ({exc})") from exc
    try:
        manifest = json.loads(text)
    except ValueError as exc:
        raise StoreError(
            f"{path}: the store's manifest is damaged (not JSON: {exc}); {RECOVERY_HINT}"
        ) from exc
    return validate_manifest(manifest, path)


def table_files(manifest: dict[str, Any], table: str) -> list[str]:
    """Relative paths of the committed files of one table."""
    value = manifest.get(table)
    if table == "systems":
        return [value] if value else []
    return list(value or [])


def committed_files(manifest: dict[str, Any]) -> set[str]:
    return {rel for table in TABLE_DIRS for rel in table_files(manifest, table)}


def recorded_digests(manifest: dict[str, Any]) -> dict[str, FileDigest]:
    """Size and sha256 the manifest records per committed file (files without one are absent:
    a store written before checksums were recorded)."""
    listed = committed_files(manifest)
    out = {}
    for rel, entry in (manifest.get(FILES_KEY) or {}).items():
        digest = FileDigest.from_json(entry)
        if digest is not None and rel in listed:
            out[rel] = digest
    return out


def fsync_path(path: Path) -> None:
    """Flush a file (or a folder's entries) to stable storage."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(path: Path, data: Any, *, name: str | None = None) -> None:
    """Replace ``path`` with ``data`` as JSON: temporary file, flush, rename, flush the folder."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1, sort_keys=True)
        fh.flush()
        os.fsync(fh.fileno())
    if name:
        checkpoint(f"{name} written")
    os.replace(tmp, path)
    if name:
        checkpoint(f"{name} replaced")
    fsync_path(path.parent)


def write_manifest(root: Path, manifest: dict[str, Any]) -> None:
    """Replace the manifest atomically."""
    write_json_atomic(root / MANIFEST, manifest, name="manifest")


def partition_dir(system_id: str, year: int) -> str:
    """Relative folder of a readings partition (hive style; the id is percent-encoded)."""
    return f"readings/system_id={quote(system_id, safe='')}/year={year:04d}"
