"""The ingest pipeline: raw files in, one consistent store out.

``ingest(raw_path, store=...)`` walks a file or folder, detects each file's format, maps it to its
system, reads it in chunks, de-duplicates the readings and commits everything in one atomic step.

Rules (also in the README):

* **Idempotent.** A file whose content (sha256) was already ingested successfully is skipped and
  reported as such, whatever its path. A second run over the same folder adds nothing.
* **De-duplication.** A reading is keyed by ``(system_id, ts)``. The first reading of a key wins,
  in this order: readings already in the store, then files in the order of their path relative
  to the ingested folder, then rows in file order. A later row with the same key and the same
  values (``p_w``, ``e_wh``, ``temp_c``, ``interval_s``) is an *exact duplicate*: counted and
  recorded in the ``duplicates`` table. A later row with the same key and different values is
  quarantined with the reason "conflicting reading".
* **Accounting.** For every file: rows read = accepted + quarantined + exact duplicates +
  skipped (rows a reader recognises as not-data, e.g. Tasmota ``STATE`` messages).
* **Every file has a fate.** Each file under the ingested path ends as ``ingested``,
  ``already_ingested``, ``failed`` or ``skipped``, with its reason (:data:`SKIP_RULES`).
* **Atomic.** Everything is written through one store transaction
  (:meth:`mpvbench.store.Store.transaction`): new files under the transaction's name, published
  by one manifest rename. A killed ingest leaves the store as before; running it again completes
  it. The store's lock keeps two writers from interleaving.
* **Nothing lost.** Raw files are only read. Rejected rows keep their raw text and reason. A file
  that cannot be read at all is reported by name and reason; the others are still ingested.

The sequence, and where each step lives:

1. walk the raw path and decide each file's fate before reading it (:mod:`._fates`);
2. read each file with its format's reader, in this process or in a worker process
   (:mod:`._workers`), writing its readings into partition files as they come
   (:mod:`._writer`);
3. de-duplicate them against the keys already taken (:mod:`._dedup`), drop what it rejects,
   and keep the rejected rows in ``quarantine`` and ``duplicates``;
4. record every file in ``ingests``, update ``systems`` and commit the transaction.
"""

from __future__ import annotations

import collections
import functools
import logging
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np  # noqa: F401 - reached as ``pipeline.np`` by tests
import pandas as pd
import pyarrow as pa

from mpvbench import _schema
from mpvbench._faults import checkpoint
from mpvbench.errors import IngestError, MpvbenchError, NoSystemError, StoreError
from mpvbench.ingest._dedup import VALUE_COLUMNS as VALUE_COLUMNS
from mpvbench.ingest._dedup import FileKeys, KeyIndexes
from mpvbench.ingest._dedup import value_hash as _value_hash
from mpvbench.ingest._fates import IGNORED_NAMES as IGNORED_NAMES
from mpvbench.ingest._fates import (
    LOSS_WARN_SHARE,
    Fates,
    FileReport,
    IngestReport,
    Planned,
    SystemSummary,
    display,
    loss_message,
    loss_summary,
    previous_ingests,
    systems_toml_hint,
    unknown_devices,
    walk,
)
from mpvbench.ingest._fates import NOT_DATA_EXTENSIONS as NOT_DATA_EXTENSIONS
from mpvbench.ingest._fates import SKIP_RULES as SKIP_RULES
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest._workers import (
    WORKER_MAX_BYTES,
    WorkerDied,
    WorkerPool,
    prefetch,
    read_chunks,
)
from mpvbench.ingest._writer import (
    PartWriter,
    SideTables,
    drop_rows,
    duplicates_table,
    quarantine_table,
)
from mpvbench.ingest._writer import StoreWriteError as StoreWriteError
from mpvbench.ingest.readers._lines import raw_lines
from mpvbench.store import INGEST_TABLES, FileDigest, Store, Transaction, open_store

__all__ = ["ingest", "IngestReport", "FileReport"]

log = logging.getLogger(__name__)


@dataclass
class _FileState:
    """A file being read: its plan, the reader's rejects, and what de-duplication decided."""

    index: int
    path: Path
    rel: str
    fmt: str
    sha: str
    size: int
    raw_path: Path
    report: FileReport
    keys: FileKeys
    ctx: ReadContext | None = None
    part_writer: PartWriter | None = None
    written: list[str] = field(default_factory=list)
    digests: dict[str, FileDigest] = field(default_factory=dict)  # written file -> its digest
    rejects: list[pd.DataFrame] = field(default_factory=list)

    @classmethod
    def of(cls, p: Planned) -> _FileState:
        return cls(
            p.index, p.path, p.rel, p.fmt, p.sha, p.size, p.raw_path, p.report, FileKeys(p.index)
        )


class _Ingest:
    def __init__(
        self,
        tx: Transaction,
        raw_path: Path,
        *,
        fmt,
        tz,
        systems_file,
        chunk_rows,
        progress,
        workers=1,
        parallel_min_bytes=64 * 2**20,
    ):
        self.workers = workers
        self.parallel_min_bytes = parallel_min_bytes
        self.tx = tx
        self.store = tx.store
        self.root_store = tx.root
        self.raw_path = raw_path
        self.root = raw_path if raw_path.is_dir() else raw_path.parent
        self.forced_format = fmt
        self.tz = tz
        self.chunk_rows = chunk_rows
        self.progress = progress
        self.ingest_id = tx.id
        self.started_at = pd.Timestamp.now(tz="UTC")
        self.manifest = tx.manifest
        self.new_readings: list[str] = []  # readings files this ingest has finished
        # looked up here at run time, so that a test can force fingerprint collisions
        self.fingerprint = _value_hash
        self.indexes = KeyIndexes(
            self.root_store,
            lambda: self.manifest["readings"] + self.new_readings,
            self.fingerprint,
        )
        self.side = SideTables(tx)  # quarantine, duplicates
        # system (None: rows of no system) -> [readings added, rows rejected, duplicates]
        self.by_system: dict[str | None, list[int]] = {}
        self.systems_config = None
        self.inverted: set[str] = set()  # systems whose meter counts generation as negative
        self.systems_file = systems_file
        self.fates: Fates | None = None

    # -- configuration -----------------------------------------------------------------------
    def load_systems_config(self):
        path = self.systems_file
        if path is None and (self.root / "systems.toml").is_file():
            path = self.root / "systems.toml"
        if path is not None:
            from mpvbench.ingest.systems_toml import load_systems_toml

            self.systems_config = load_systems_toml(Path(path))
            self.inverted = {
                sid
                for sid, entry in self.systems_config.systems.items()
                if entry.get("invert_power")
            }

    def resolve_system(self, rel: str, fmt: str) -> str | None:
        cfg = self.systems_config
        if cfg is not None:
            sid = cfg.match_file(rel)
            if sid is not None:
                return sid
        if fmt == "mpvbench":
            return None
        parts = Path(rel).parts
        if len(parts) > 1:
            return parts[0]  # folder convention raw/<system_id>/...
        return None

    def context(self, state: _FileState) -> ReadContext:
        sid = self.resolve_system(state.rel, state.fmt)
        cfg = self.systems_config
        systems = dict(cfg.systems) if cfg is not None else {}
        return ReadContext(
            system_id=sid,
            tz=self.tz,
            options=systems.get(sid, {}) if sid else {},
            chunk_rows=self.chunk_rows,
            systems=systems,
        )

    # -- the whole run -------------------------------------------------------------------------
    def run(self) -> IngestReport:
        t0 = time.perf_counter()

        files, reports = walk(self.raw_path, self.root)
        self.load_systems_config()
        done, recorded = previous_ingests(self.root_store, self.manifest["ingests"])
        self.fates = fates = Fates(
            self.ingest_id,
            self.started_at,
            forced_format=self.forced_format,
            systems_config=self.systems_config,
            done=done,
            recorded=recorded,
        )
        total = 0
        for path in files:
            try:
                total += path.stat().st_size
            except OSError:
                pass
        bar = None
        if self.progress is True or (self.progress is None and sys.stderr.isatty()):
            from tqdm import tqdm

            bar = tqdm(total=total, unit="B", unit_scale=True, desc="ingest", leave=False)
        self.progress = bar
        pool = None
        if self.workers > 1 and len(files) > 1 and total >= self.parallel_min_bytes:
            pool = WorkerPool(self.workers, self._worker_task)  # warms up while files are hashed
        planned: list[FileReport | _FileState] = []
        for i, path in enumerate(files):
            got = fates.plan(i, path, display(path.relative_to(self.root)))
            planned.append(got if isinstance(got, FileReport) else _FileState.of(got))
        jobs = [p for p in planned if isinstance(p, _FileState)]
        for job in jobs:
            job.ctx = self.context(job)
        if pool is not None and len(jobs) < 2:
            pool.shutdown(wait=False)
            pool = None
        position = {id(job): k for k, job in enumerate(jobs)}
        try:
            for item in planned:
                if isinstance(item, FileReport):
                    reports.append(item)
                    continue
                k = position[id(item)]
                result = None
                if pool is not None:
                    try:
                        result = pool.result(jobs, k)
                    except WorkerDied:
                        log.warning(
                            "a worker process died while reading %s; reading the remaining "
                            "files in this process",
                            item.rel,
                        )
                        pool = None
                        for job in jobs[k:]:  # partial files of the dead workers
                            self.discard(job)
                if result is None:  # no pool, too large to send whole, or the pool died
                    reports.append(self._read(item, self._local_chunks(item)))
                else:
                    reports.append(self._read(item, result))
                if bar is not None:
                    bar.update(item.size)
        finally:
            if pool is not None:
                pool.shutdown(wait=True)
            if bar is not None:
                bar.close()
            try:
                self.side.close()
            except OSError as exc:
                raise StoreWriteError(self.root_store, exc) from exc
        try:
            self.write_systems(reports)
            committed = self.commit()
        except OSError as exc:
            raise StoreWriteError(self.root_store, exc) from exc
        n_systems = len(self.store.systems()) if self.store.exists else 0
        return IngestReport(
            ingest_id=self.ingest_id,
            store=str(self.root_store),
            raw_path=str(self.raw_path),
            committed=committed,
            files=reports,
            systems=n_systems,
            seconds=time.perf_counter() - t0,
            system_summaries=self.summarize_systems(),
        )

    def summarize_systems(self) -> list[SystemSummary]:
        """Per system: readings in the store, and what this ingest added and rejected."""
        stored: dict[str, int] = {}
        known: set[str] = set()
        if self.store.exists:
            counts = self.store.sql("SELECT system_id, count(*) AS n FROM readings GROUP BY 1")
            stored = dict(zip(counts.system_id, (int(n) for n in counts.n)))
            known = set(self.store.systems().system_id)
        out = []
        for sid in sorted(known | set(stored) | {s for s in self.by_system if s is not None}):
            added, rejected, dups = self.by_system.get(sid, (0, 0, 0))
            summary = SystemSummary(sid, stored.get(sid, 0), added, rejected, dups)
            if not summary.readings:
                summary.warning = (
                    f"no readings: all {rejected:,} of its rows were rejected"
                    if rejected
                    else "no readings: no file was matched to it (its 'files' patterns or "
                    "'device_ids' in systems.toml, or the folder RAW_PATH/<system_id>/)"
                )
            out.append(summary)
        if None in self.by_system:
            _, rejected, _ = self.by_system[None]
            out.append(
                SystemSummary(
                    None,
                    0,
                    0,
                    rejected,
                    0,
                    warning=f"{rejected:,} rows name devices that no system lists "
                    "(see the systems.toml lines above)",
                )
            )
        return out

    # -- per file ----------------------------------------------------------------------------
    def part_writer(self, state: _FileState, *, checkpoints: bool = True) -> PartWriter:
        return PartWriter(
            self.root_store,
            self.ingest_id,
            state.index,
            state.fmt,
            state.path.as_posix(),
            frozenset(self.inverted),
            fingerprint=self.fingerprint,
            checkpoints=checkpoints,
        )

    def _worker_task(self, job: _FileState) -> tuple | None:
        """What a worker needs to read ``job`` whole, or None to read it in this process."""
        if job.size > WORKER_MAX_BYTES:
            return None
        return job.fmt, job.path, job.ctx, self.part_writer(job, checkpoints=False)

    def _local_chunks(self, state: _FileState) -> Iterator[dict]:
        state.part_writer = self.part_writer(state)
        for chunk in prefetch(read_chunks(state.fmt, state.path, state.ctx)):
            yield state.part_writer.add(chunk)

    def _read(self, state: _FileState, result) -> FileReport:
        """Feed a file's chunks (an iterator, or a worker's finished list) through the store."""
        rel, fmt, path = state.rel, state.fmt, state.raw_path
        message = None
        no_system = False
        try:
            if isinstance(result, tuple):  # from a worker process (see read_in_worker)
                status, payload, written = result
                state.written = list(written)
                state.digests = dict(written) if isinstance(written, dict) else {}
                if status == "store-error":
                    raise StoreError(payload)
                if status == "no-system":
                    raise NoSystemError(payload)
                if status == "failed":
                    raise IngestError(payload)
                result = payload
            for chunk in result:
                self.process_chunk(state, chunk)
                if self.progress is not None:
                    self.progress.set_postfix_str(rel[-40:], refresh=False)
        except StoreError:
            self.discard(state)
            raise
        except NoSystemError as exc:
            message, no_system = str(exc), True
        except MpvbenchError as exc:
            message = str(exc)
        except (OSError, EOFError, UnicodeError, ValueError, KeyError, TypeError) as exc:
            message = f"{type(exc).__name__}: {exc}"
        except RecursionError:
            message = "nested too deeply to be read"
        if message is not None:
            self.discard(state)
            report = FileReport(rel, fmt, "failed", message=message)
            if no_system:
                from mpvbench.ingest.detect import head_devices

                devices = head_devices(state.path)
                if devices:
                    named = ", ".join(repr(d) for d in devices)
                    report.message += (
                        f" (its rows name the device{'s' * (len(devices) > 1)} {named})"
                    )
                report.hint = systems_toml_hint(devices, rel)
            self.fates.record(path, state.sha, state.size, fmt, report)
            return report
        try:
            self.finish_file(state)
        except OSError as exc:
            raise StoreWriteError(self.root_store, exc) from exc
        state.report.system_ids = sorted(state.keys.systems)
        if state.report.rows_held:
            n = state.report.rows_held
            held = (
                f"{n} line{'s' if n > 1 else ''} held back while the file is still being "
                "written (an unterminated last line, or the samples of a polled device's last "
                "interval): the next ingest reads the file again"
            )
            state.report.message = (
                f"{state.report.message}; {held}" if state.report.message else held
            )
        if state.report.loss is not None:
            lost = loss_message(state.report.loss)
            state.report.message = (
                f"{state.report.message}; {lost}" if state.report.message else lost
            )
        self.fates.record(path, state.sha, state.size, fmt, state.report)
        return state.report

    def process_chunk(self, state: _FileState, info: dict) -> None:
        """Count one written chunk (see :meth:`PartWriter.add`) and de-duplicate its rows."""
        report = state.report
        report.rows_read += info["rows_read"]
        report.rows_accepted += info["rows_joined"] + info.get("rows_combined", 0)
        report.rows_joined += info["rows_joined"]
        report.rows_combined += info.get("rows_combined", 0)
        report.rows_skipped += info.get("rows_skipped", 0)
        report.rows_held += info.get("rows_held", 0)
        if len(info["rejects"]):
            state.rejects.append(info["rejects"])
            report.rows_quarantined += len(info["rejects"])
        for part in info["parts"]:
            state.keys.add(self.indexes, part)

    def discard(self, state: _FileState) -> None:
        """Forget a file's partial results (its part files, its keys in the indexes)."""
        if state.part_writer is not None:
            state.part_writer.remove()
            state.part_writer = None
        prefix = f"{self.ingest_id}-{state.index:05d}"
        for path in (self.root_store / "readings").rglob(f"{prefix}*"):
            path.unlink(missing_ok=True)  # also files a dead worker left behind
        state.written = []
        state.digests = {}
        self.indexes.drop(state.index)

    def finish_file(self, state: _FileState) -> None:
        """Drop what de-duplication rejected, stage the file's readings, and write its
        quarantine and duplicates rows."""
        if state.part_writer is not None:
            state.written = state.part_writer.close()
            state.digests = dict(state.part_writer.digests)
        keys = state.keys
        for rel, drops in keys.drops.items():  # rows that de-duplication rejected
            verify = None
            if rel in keys.dup_checks:
                verify = functools.partial(self._verify_duplicates, keys, rel)
            digest = drop_rows(self.root_store, rel, drops, verify=verify)
            if digest is None:
                state.written.remove(rel)
                state.digests.pop(rel, None)
            else:
                state.digests[rel] = digest
        for rel in state.written:
            self.tx.add_file("readings", rel, digest=state.digests.get(rel))
        self.new_readings.extend(state.written)
        self.indexes.evict()
        report = state.report
        report.rows_accepted += keys.accepted
        report.rows_duplicate += keys.duplicate
        report.rows_quarantined += keys.conflicting
        frames = list(state.rejects)
        if keys.conflict_rows:
            raw = raw_lines(state.path, {row for row, _ in keys.conflict_rows})
            frames.append(
                pd.DataFrame(
                    {
                        "source_row": [row for row, _ in keys.conflict_rows],
                        "raw": [raw.get(row, "") for row, _ in keys.conflict_rows],
                        "reason": list(keys.conflict_rows.values()),
                        "system_id": [sid for _, sid in keys.conflict_rows],
                    }
                )
            )
        self._account(state, frames)
        source_file = state.path.as_posix()
        self.side.append("quarantine", quarantine_table(source_file, self.ingest_id, frames))
        self.side.append(
            "duplicates", duplicates_table(source_file, self.ingest_id, keys.duplicates)
        )
        checkpoint("file finished")

    def _account(self, state: _FileState, frames: list[pd.DataFrame]) -> None:
        """Per system what the file added and rejected; what it lost, when more than
        :data:`LOSS_WARN_SHARE` of its rows; the systems.toml lines for its unknown devices."""
        keys, report = state.keys, state.report
        rejects = pd.concat(frames, ignore_index=True) if frames else None
        for sid, n in keys.accepted_by.items():
            self.by_system.setdefault(sid, [0, 0, 0])[0] += n
        if rejects is not None:
            sids = rejects.get("system_id", pd.Series([None] * len(rejects)))
            for sid, n in collections.Counter(None if pd.isna(s) else str(s) for s in sids).items():
                self.by_system.setdefault(sid, [0, 0, 0])[1] += n
        for d in keys.duplicates:
            for sid, n in d["system_id"].value_counts().items():
                self.by_system.setdefault(str(sid), [0, 0, 0])[2] += int(n)
        lost = report.rows_quarantined + keys.duplicate_own
        if report.rows_read and lost > LOSS_WARN_SHARE * report.rows_read:
            example = None
            if keys.duplicate_own and keys.own_example is not None:
                raw = raw_lines(state.path, {keys.own_example})
                example = (keys.own_example, raw.get(keys.own_example, ""))
            report.loss = loss_summary(report.rows_read, rejects, keys.duplicate_own, example)
        devices = unknown_devices(rejects)
        if devices:
            report.hint = systems_toml_hint(devices, state.rel)

    def _verify_duplicates(self, keys: FileKeys, rel: str, table: pa.Table, keep) -> None:
        part = str(Path(rel).parent.as_posix())
        sources = [
            self.root_store / r
            for r in self.manifest["readings"] + self.new_readings
            if r.startswith(part + "/")
        ]
        keys.verify_duplicates(rel, table, keep, sources)

    # -- the store's other tables ----------------------------------------------------------------
    def write_systems(self, reports: list[FileReport]) -> None:
        """Stage a new systems table when metadata or systems changed."""
        from mpvbench.ingest.metadata import build_systems_table, parse_mpvbench_metadata

        old = self.store.systems() if self.manifest["systems"] else None
        meta = None
        metadata_files = self.fates.metadata_files
        system_files = [p for p in metadata_files if not p.name.startswith("00_")]
        if system_files:  # site files (00_*) alone describe no system
            try:
                meta = parse_mpvbench_metadata(metadata_files)
            except MpvbenchError as exc:
                for report in reports:
                    if report.format == "mpvbench-metadata" and report.status == "ingested":
                        report.status, report.message = "failed", str(exc)
                for row in self.fates.rows:
                    if row["format"] == "mpvbench-metadata" and row["status"] == "ok":
                        row["status"], row["message"] = "failed", str(exc)
        new = build_systems_table(meta, self.systems_config)
        seen = {sid for r in reports for sid in r.system_ids}
        frames = [f for f in (old, new) if f is not None and len(f)]
        merged = (
            pd.concat(frames, ignore_index=True)
            if frames
            else pd.DataFrame(columns=_schema.SYSTEMS.names)
        )
        merged = merged.drop_duplicates("system_id", keep="last")
        missing = sorted(seen - set(merged["system_id"]))
        if missing:
            merged = pd.concat([merged, pd.DataFrame({"system_id": missing})], ignore_index=True)
        merged = merged.reindex(columns=_schema.SYSTEMS.names).sort_values("system_id")
        merged = merged.reset_index(drop=True)
        table = pa.Table.from_pandas(merged, schema=_schema.SYSTEMS, preserve_index=False)
        if old is not None:
            old_table = pa.Table.from_pandas(
                old.reindex(columns=_schema.SYSTEMS.names),
                schema=_schema.SYSTEMS,
                preserve_index=False,
            )
            if old_table.equals(table):
                return
        if not len(table):
            return
        self.tx.replace("systems", table)

    def commit(self) -> bool:
        """Stage the ingests table and commit the transaction; False when nothing changed."""
        rows = self.fates.rows
        if rows:
            from mpvbench.releases import provenance

            ok = [(r["path"], r["sha256"]) for r in rows if r["status"] == "ok"]
            formats = {r["path"]: r["format"] for r in rows if r["status"] == "ok"}
            release_ids, releases = provenance(
                ok, ingest_id=self.ingest_id, recorded_at=self.started_at, formats=formats
            )
            for r in rows:
                r["release_id"] = release_ids.get(r["path"])
            frame = pd.DataFrame(rows)
            table = pa.Table.from_pandas(frame, schema=_schema.INGESTS, preserve_index=False)
            self.tx.append("ingests", table)
            if releases.num_rows:
                self.tx.append("releases", releases)
        if not self.tx.has_changes:
            self.tx.abort()
            return False
        self.tx.set("last_ingest", self.ingest_id)
        return self.tx.commit()


def ingest(
    raw_path: str | os.PathLike[str],
    *,
    store: Store | str | os.PathLike[str] | None = None,
    format: str | None = None,  # noqa: A002 - mirrors --format
    tz: str | None = None,
    systems_file: str | os.PathLike[str] | None = None,
    lock_timeout: float = 600.0,
    chunk_rows: int = 500_000,
    progress: bool | None = None,
    workers: int | None = None,
    parallel_min_bytes: int = 64 * 2**20,
    on_wait: Callable[[str], None] | None = None,
) -> IngestReport:
    """Read every supported file under ``raw_path`` into the store, atomically.

    Parameters
    ----------
    raw_path : path
        A raw file or a folder (walked recursively; hidden files are skipped).
    store : Store or path, optional
        Target store (default: :func:`mpvbench.store.default_store_path`). Created if missing.
    format : str, optional
        Force one reader for every data file (see ``mpvbench.ingest.readers.READERS``).
    tz : str, optional
        Time zone (IANA name or fixed offset such as ``Etc/GMT-1``) of naive local stamps;
        overrides each system's metadata and the readers' documented defaults.
    systems_file : path, optional
        A ``systems.toml``; default: ``systems.toml`` at the top of ``raw_path``.
    lock_timeout : float
        Seconds to wait for another ingest holding the store's lock [s].
    chunk_rows : int
        Rows per chunk handed from the readers (bounds memory).
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal).
    workers : int, optional
        Processes that parse files in parallel (default 1: none; the command line uses up to 2).
        Results do not depend on it: files are still de-duplicated and committed in path order.
        Worker processes are started with ``spawn``: a script that calls ``ingest`` with
        ``workers > 1`` must guard its entry point with ``if __name__ == "__main__":``.
    parallel_min_bytes : int
        Use worker processes only when the files to read add up to at least this many bytes
        (starting workers costs about a second).
    on_wait : callable, optional
        Called with a message (who holds the lock) when another writer holds the store.

    Returns
    -------
    IngestReport
    """
    from mpvbench.ingest.readers import READERS

    if format is not None and format not in READERS:
        raise IngestError(f"unknown format {format!r}; known: {', '.join(sorted(READERS))}")
    if tz is not None:
        try:
            from zoneinfo import ZoneInfo

            ZoneInfo(tz)
        except Exception as exc:  # noqa: BLE001 - any failure means an unusable zone
            raise IngestError(
                f"unknown time zone {tz!r} (use an IANA name such as "
                "'Europe/Berlin' or a fixed offset such as 'Etc/GMT-1')"
            ) from exc
    store = store if isinstance(store, Store) else open_store(store)
    if lock_timeout < 0:
        raise IngestError(f"lock_timeout must be >= 0 s, got {lock_timeout:g}")
    try:
        with store.transaction(lock_timeout=lock_timeout, purpose="ingest", on_wait=on_wait) as tx:
            store.require_intact(INGEST_TABLES, command="ingest")  # size and footer of each
            job = _Ingest(
                tx,
                Path(raw_path),
                fmt=format,
                tz=tz,
                systems_file=systems_file,
                chunk_rows=chunk_rows,
                progress=progress,
                workers=max(1, int(workers or 1)),
                parallel_min_bytes=parallel_min_bytes,
            )
            return job.run()
    except OSError as exc:  # the store's own files: a full disk, a size limit, permissions
        raise StoreWriteError(store.path, exc) from exc
