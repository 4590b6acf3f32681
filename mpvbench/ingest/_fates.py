"""File fates: which files under the raw path are read, and what became of each.

Every file under the ingested path ends as ``ingested``, ``already_ingested``, ``failed`` or
``skipped``, with its reason, and every data file that is read, skipped as not-data or fails has
a row in the store's ``ingests`` table. This module walks the raw path (:func:`walk`), applies
the documented skip rules (:data:`SKIP_RULES`), decides for each file whether it is to be read
(:meth:`Fates.plan`) and keeps the ``ingests`` rows (:meth:`Fates.record`). What happens to the
rows of a file that is read is the pipeline's business (:mod:`mpvbench.ingest.pipeline`).
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
import stat
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow.parquet as pq

from mpvbench.errors import IngestError
from mpvbench.ingest.detect import explain_format, resolve_format
from mpvbench.ingest.readers._lines import text_encoding

#: Extensions of files that are not data by rule: reported as skipped, never as failed, when no
#: reader recognises them. Any other file that no reader recognises looks like data: it fails.
NOT_DATA_EXTENSIONS = frozenset(
    {
        ".md", ".rst", ".pdf", ".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp", ".bmp",
        ".html", ".htm", ".css", ".js", ".py", ".ipynb", ".sh", ".bat", ".ps1", ".yml", ".yaml",
        ".doc", ".docx", ".odt", ".xls", ".xlsx", ".ods", ".ppt", ".pptx", ".bib", ".tex",
        ".exe", ".dll", ".so", ".pyc", ".ds_store", ".ini", ".cfg",
    }
)  # fmt: skip
#: The documented rules by which a file is skipped rather than read (README, docs/formats.md).
SKIP_RULES = {
    "hidden": "names starting with '.' (files and folders)",
    "not regular": "FIFOs, devices, sockets, broken links and link loops are never opened",
    "folder link": "symbolic links to folders are not followed",
    "documentation": "README*, LICENSE*, answer_key.json",
    "extension": "unrecognised files with a documentation, image, code or office extension",
}
#: Files never treated as data, whatever their content.
IGNORED_NAMES = {"answer_key.json", "readme.md", "license", "license.md", "license.txt"}
METADATA_FORMATS = {"mpvbench-metadata", "systems-toml"}

#: A file that loses more than this share of the rows it read to quarantine or to exact
#: duplicates of its own rows is named with a warning, and fails ``mpvbench ingest --strict``
#: [0-1]. Duplicates of another file's or an earlier ingest's readings are no loss: their
#: values are in the store (overlapping downloads, a growing file read again).
LOSS_WARN_SHARE = 0.01
#: Reasons a loss warning lists (the others are summed as "other").
LOSS_TOP_REASONS = 3
#: Characters of an example line shown in a warning.
EXAMPLE_CHARS = 160
_OWN_DUPLICATE = "exact duplicate of an earlier line of this file"
_UNKNOWN_DEVICE = re.compile(
    r"^no system for device '(.*)' \(add it to systems\.toml device_ids\)$"
)


def reason_kind(reason: str) -> str:
    """A quarantine reason without the row's own values, to count rows by it: the text before
    its first ``": "`` (``conflicting reading``, ``field 'power'``, ``invalid JSON``), else the
    whole reason with its digits masked (a time, a line length)."""
    head, sep, _ = reason.partition(": ")
    return head if sep else re.sub(r"\d+", "#", reason)


def loss_summary(
    rows_read: int,
    rejects: pd.DataFrame | None,
    own_duplicates: int,
    own_example: tuple[int, str] | None,
) -> dict[str, Any]:
    """What a file lost: ``rows``, ``rows_read``, ``share``, and its ``reasons`` (most rows
    first: ``reason``, ``rows``, ``line`` and ``example``, the first line's raw text)."""
    groups: dict[str, list] = {}
    if rejects is not None and len(rejects):
        ordered = rejects.sort_values("source_row", kind="stable")
        for row, raw, reason in zip(ordered.source_row, ordered.raw, ordered.reason):
            reason = str(reason)
            kind = reason_kind(reason)
            if kind in groups:
                groups[kind][0] += 1
            else:
                label = kind if kind != re.sub(r"\d+", "#", reason) else reason
                groups[kind] = [1, int(row), str(raw), label]
    if own_duplicates:
        row, raw = own_example if own_example is not None else (None, "")
        groups[_OWN_DUPLICATE] = [own_duplicates, row, raw, _OWN_DUPLICATE]
    ranked = sorted(groups.values(), key=lambda g: (-g[0], g[1] if g[1] is not None else 0))
    reasons = [
        {"reason": g[3], "rows": g[0], "line": g[1], "example": _clip(g[2])}
        for g in ranked[:LOSS_TOP_REASONS]
    ]
    rest = sum(g[0] for g in ranked[LOSS_TOP_REASONS:])
    if rest:
        reasons.append({"reason": "other", "rows": rest, "line": None, "example": ""})
    lost = sum(g[0] for g in ranked)
    return {
        "rows": lost,
        "rows_read": rows_read,
        "share": lost / rows_read if rows_read else 0.0,
        "reasons": reasons,
    }


def _clip(text: str) -> str:
    text = text.replace("\n", " ")
    return text if len(text) <= EXAMPLE_CHARS else text[: EXAMPLE_CHARS - 1] + "…"


def loss_message(loss: dict[str, Any]) -> str:
    """One line: how many rows a file lost, and to what, with an example line of each."""
    parts = []
    for r in loss["reasons"]:
        where = f" (e.g. line {r['line']}: {r['example']})" if r["line"] is not None else ""
        parts.append(f"{r['rows']:,} {r['reason']}{where}")
    return (
        f"lost {loss['rows']:,} of {loss['rows_read']:,} rows ({loss['share']:.1%}) to "
        f"quarantine and duplicates: {'; '.join(parts)}"
    )


def unknown_devices(rejects: pd.DataFrame | None) -> list[str]:
    """Device ids that rows were rejected for because no system lists them."""
    if rejects is None or not len(rejects):
        return []
    found = (m.group(1) for r in rejects.reason.astype(str) if (m := _UNKNOWN_DEVICE.match(r)))
    return list(dict.fromkeys(found))


def systems_toml_hint(devices: list[str], rel: str) -> str:
    """The ``systems.toml`` lines that map a file to a system: one system per device id the
    file names, or a ``files`` pattern for a file that names none."""
    if devices:
        blocks = [f"[systems.{_system_id_of(d)}]\ndevice_ids = [{_toml_str(d)}]" for d in devices]
    else:
        stem = Path(rel).parent.name or Path(rel).name.split(".")[0]
        blocks = [f"[systems.{_system_id_of(stem)}]\nfiles = [{_toml_str(rel)}]"]
    return "\n".join(blocks)


def _system_id_of(name: str) -> str:
    return re.sub(r"[^a-z0-9_-]+", "-", name.lower()).strip("-") or "my-system"


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


@dataclass
class FileReport:
    """What happened to one raw file."""

    path: str
    format: str | None
    status: str  # ingested | already_ingested | failed | skipped
    rows_read: int = 0
    rows_accepted: int = 0
    rows_quarantined: int = 0
    rows_duplicate: int = 0
    rows_joined: int = 0  # accepted by joining onto another file's readings (included in accepted)
    rows_skipped: int = 0  # not-data rows by the reader's documented rule
    rows_held: int = 0  # lines held back while the file is written (not part of rows_read)
    # accepted as further samples of a polled device's interval (included in accepted)
    rows_combined: int = 0
    message: str | None = None
    system_ids: list[str] = field(default_factory=list)
    # what the file lost to quarantine and duplicates of its own rows, when more than
    # LOSS_WARN_SHARE of its rows (see loss_summary)
    loss: dict[str, Any] | None = None
    # systems.toml lines that would give the file (or its unknown devices) a system
    hint: str | None = None


@dataclass
class SystemSummary:
    """One system at the end of an ingest: what the store holds, what this ingest added and
    rejected. ``system_id`` is None for rows that no system could be found for."""

    system_id: str | None
    readings: int  # readings in the store after the ingest
    added: int  # readings this ingest added
    rejected: int  # rows of this ingest quarantined
    duplicates: int  # rows of this ingest that repeat readings (values kept)
    warning: str | None = None

    @property
    def share_rejected(self) -> float | None:
        """Rejected share of this ingest's rows of the system (those that became readings,
        duplicates or quarantine) [0-1]; None when the ingest read none."""
        n = self.added + self.rejected + self.duplicates
        return self.rejected / n if n else None


@dataclass
class IngestReport:
    """Summary of one ingest."""

    ingest_id: str
    store: str
    raw_path: str
    committed: bool
    files: list[FileReport]
    systems: int
    seconds: float
    system_summaries: list[SystemSummary] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(f.status == status for f in self.files)

    @property
    def failed(self) -> list[FileReport]:
        return [f for f in self.files if f.status == "failed"]

    @property
    def ok(self) -> bool:
        """True when no file failed and something is in the store for this path."""
        return not self.failed and not self.nothing_read

    @property
    def lossy(self) -> list[FileReport]:
        """Files that lost more than :data:`LOSS_WARN_SHARE` of their rows."""
        return [f for f in self.files if f.loss is not None]

    def exit_code(self, *, strict: bool = False) -> int:
        """The command line's exit code: 1 when a file failed or nothing was ingested (now or
        before), and with ``strict`` also when a file lost more than :data:`LOSS_WARN_SHARE` of
        its rows; else 0."""
        if not self.ok or (strict and self.lossy):
            return 1
        return 0

    def outcome(self) -> str:
        """One line naming what happened (the last line of ``mpvbench ingest``)."""
        failed = self.failed
        if self.no_data:
            unmatched = [f for f in failed if f.hint is not None and f.format is not None]
            if unmatched:
                formats = ", ".join(sorted({f.format for f in unmatched}))
                n = len(unmatched)
                why = (
                    f"{n} file{'s' if n > 1 else ''} of a supported format ({formats}) "
                    f"match{'' if n > 1 else 'es'} no system: add the systems.toml lines shown "
                    "above"
                )
            elif failed:
                n = len(failed)
                why = f"{n} file{'s' if n > 1 else ''} failed (see the errors above)"
            else:
                why = "no file holds data in a supported format; see the table above and "
                why += "docs/formats.md"
            return f"no data was ingested ({why})"
        added = sum(s.added for s in self.system_summaries if s.system_id is not None)
        systems = sum(1 for s in self.system_summaries if s.added and s.system_id is not None)
        n_files = self.count("ingested")
        if self.committed and added:
            text = (
                f"ingested {added:,} readings of {systems} system{'s' if systems != 1 else ''} "
                f"from {n_files} file{'s' if n_files != 1 else ''}"
            )
        elif self.committed:
            text = f"ingested {n_files} file{'s' if n_files != 1 else ''}, no new readings"
        else:
            text = "nothing new: the store is unchanged"
        extra = []
        if failed:
            extra.append(f"{len(failed)} file{'s' if len(failed) > 1 else ''} failed")
        if self.lossy:
            n = len(self.lossy)
            extra.append(
                f"{n} file{'s' if n > 1 else ''} lost more than {LOSS_WARN_SHARE:.0%} of "
                f"{'their' if n > 1 else 'its'} rows"
            )
        empty = [s for s in self.system_summaries if s.warning and s.system_id is not None]
        if empty:
            extra.append(f"{len(empty)} system{'s' if len(empty) > 1 else ''} without readings")
        orphans = sum(s.rejected for s in self.system_summaries if s.system_id is None)
        if orphans:
            extra.append(f"{orphans:,} rows of devices no system lists")
        return text + (f"; {', '.join(extra)} (see above)" if extra else "")

    @property
    def no_data(self) -> bool:
        """True when no data file (metadata aside) was ingested now or before."""
        return not any(
            f.status in ("ingested", "already_ingested") and f.format not in METADATA_FORMATS
            for f in self.files
        )

    @property
    def nothing_read(self) -> bool:
        """True when no file was ingested now or before: the path held no data at all."""
        return not any(f.status in ("ingested", "already_ingested") for f in self.files)

    @property
    def rows_read(self) -> int:
        return sum(f.rows_read for f in self.files)

    @property
    def rows_accepted(self) -> int:
        return sum(f.rows_accepted for f in self.files)

    @property
    def rows_quarantined(self) -> int:
        return sum(f.rows_quarantined for f in self.files)

    @property
    def rows_duplicate(self) -> int:
        return sum(f.rows_duplicate for f in self.files)

    @property
    def rows_skipped(self) -> int:
        return sum(f.rows_skipped for f in self.files)

    @property
    def rows_combined(self) -> int:
        return sum(f.rows_combined for f in self.files)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["summary"] = {
            "files_ingested": self.count("ingested"),
            "files_already_ingested": self.count("already_ingested"),
            "files_failed": self.count("failed"),
            "files_skipped": self.count("skipped"),
            "rows_read": self.rows_read,
            "rows_accepted": self.rows_accepted,
            "rows_quarantined": self.rows_quarantined,
            "rows_duplicate": self.rows_duplicate,
            "rows_skipped": self.rows_skipped,
            "rows_combined": self.rows_combined,
            "systems": self.systems,
            "nothing_read": self.nothing_read,
            "files_lossy": len(self.lossy),
        }
        for s, d in zip(self.system_summaries, out["system_summaries"]):
            d["share_rejected"] = s.share_rejected
        out["outcome"] = self.outcome()
        return out


@dataclass
class Planned:
    """A file to read: where it is, what it is, and its report so far."""

    index: int  # position in path order (names its part files)
    path: Path  # resolved
    rel: str  # relative to the raw folder, as shown
    fmt: str
    sha: str
    size: int
    raw_path: Path  # as found under the raw path
    report: FileReport


def display(path) -> str:
    """A path as text that can be stored and printed (non-UTF-8 bytes shown as \\xNN)."""
    text = path.as_posix() if isinstance(path, Path) else str(path)
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        raw = os.fsencode(text)
        return raw.decode("utf-8", "backslashreplace")


def not_regular(path: Path) -> str | None:
    """Why ``path`` is not a regular file to read, or None when it is one."""
    try:
        mode = path.stat().st_mode  # follows links
    except FileNotFoundError:
        return "broken symbolic link" if path.is_symlink() else "vanished while listing"
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "symbolic link loop"
        return f"cannot stat: {exc.strerror or exc}"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISFIFO(mode):
        kind = "a FIFO (named pipe)"
    elif stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        kind = "a device"
    elif stat.S_ISSOCK(mode):
        kind = "a socket"
    elif stat.S_ISDIR(mode):
        kind = "a folder"
    else:
        kind = "not a regular file"
    return f"{kind}{' (through a symbolic link)' if path.is_symlink() else ''}, not read"


def not_data_reason(path: Path) -> str | None:
    """The documented rule by which an unrecognised file is not data, or None."""
    name = path.name.lower()
    suffix = Path(name[:-3] if name.endswith(".gz") else name).suffix
    if suffix in NOT_DATA_EXTENSIONS:
        return f"not a data file ({suffix} files are not read)"
    return None


def sha256_file(path: Path) -> tuple[str, int]:
    """The sha256 (hex) and size [bytes] of a file's content."""
    digest = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while block := fh.read(1 << 20):
            digest.update(block)
            size += len(block)
    return digest.hexdigest(), size


def walk(raw_path: Path, root: Path) -> tuple[list[Path], list[FileReport]]:
    """Regular files to read under ``raw_path`` (sorted by path relative to ``root``), and the
    reports of everything else.

    Hidden files and folders, symbolic links to folders, FIFOs, devices, sockets, broken links
    and link loops are never opened (reading a FIFO or ``/dev/zero`` would never end): each is
    reported as skipped with its reason.
    """
    if not raw_path.exists():
        raise IngestError(f"{raw_path}: no such file or folder")
    if not raw_path.is_dir():
        kind = not_regular(raw_path)
        if kind:
            raise IngestError(f"{raw_path}: {kind}; only regular files are read")
        return [raw_path], []
    found: list[Path] = []
    others: list[FileReport] = []

    def rel(path: Path) -> str:
        return display(path.relative_to(root))

    def on_error(exc: OSError) -> None:
        where = Path(exc.filename) if exc.filename else raw_path
        others.append(
            FileReport(rel(where), None, "skipped", message=f"cannot list: {exc.strerror}")
        )

    for dirpath, dirnames, filenames in os.walk(raw_path, onerror=on_error):
        here = Path(dirpath)
        keep = []
        for d in sorted(dirnames):
            if d.startswith("."):
                others.append(FileReport(rel(here / d), None, "skipped", message="hidden folder"))
            elif (here / d).is_symlink():
                others.append(
                    FileReport(
                        rel(here / d),
                        None,
                        "skipped",
                        message="symbolic link to a folder (not followed)",
                    )
                )
            else:
                keep.append(d)
        dirnames[:] = keep
        for name in filenames:
            path = here / name
            if name.startswith("."):
                others.append(FileReport(rel(path), None, "skipped", message="hidden file"))
                continue
            kind = not_regular(path)
            if kind:
                others.append(FileReport(rel(path), None, "skipped", message=kind))
            else:
                found.append(path)
    found.sort(key=lambda p: p.relative_to(root).as_posix())
    return found, others


def previous_ingests(
    store_root: Path, ingests_files: list[str]
) -> tuple[dict[str, str], set[tuple[str, str, str]]]:
    """Content already ingested (sha256 -> path), and files already recorded as skipped."""
    done: dict[str, str] = {}
    recorded: set[tuple[str, str, str]] = set()
    for rel in ingests_files:
        table = pq.read_table(store_root / rel, columns=["sha256", "path", "status"])
        for sha, path, status in zip(*(table[c].to_pylist() for c in table.column_names)):
            if status == "ok":
                done.setdefault(sha, path)
            elif status == "skipped":
                recorded.add((sha, path, status))
    return done, recorded


class Fates:
    """Decides the fate of each file before it is read, and keeps the ``ingests`` rows.

    Parameters
    ----------
    ingest_id : str
    started_at : pandas.Timestamp
        When the ingest started (UTC), recorded in every row.
    forced_format : str or None
        ``--format``: one reader for every data file.
    systems_config : SystemsConfig or None
        The ``systems.toml`` in force (a system's ``format`` forces its reader).
    done : dict
        sha256 -> path of the content already ingested (:func:`previous_ingests`).
    recorded : set
        ``(sha256, path, "skipped")`` of files already recorded as skipped.
    """

    def __init__(
        self,
        ingest_id: str,
        started_at: pd.Timestamp,
        *,
        forced_format: str | None,
        systems_config,
        done: dict[str, str],
        recorded: set[tuple[str, str, str]],
    ):
        self.ingest_id = ingest_id
        self.started_at = started_at
        self.forced_format = forced_format
        self.systems_config = systems_config
        self.done = done
        self.recorded = recorded
        self.seen_this_run: dict[str, str] = {}
        #: The rows of the ``ingests`` table this ingest writes, one per file.
        self.rows: list[dict[str, Any]] = []
        #: MPVBench Markdown metadata files met (parsed together once every file is planned).
        self.metadata_files: list[Path] = []

    def plan(self, index: int, path: Path, rel: str) -> FileReport | Planned:
        """Classify one file: a final report (skipped, already ingested, metadata, failed) or a
        file to read."""
        try:
            sha, size = sha256_file(path)
        except OSError as exc:
            return FileReport(rel, None, "failed", message=f"cannot read: {exc.strerror or exc}")
        if path.name.lower() in IGNORED_NAMES:
            return self.skip(path, rel, sha, size, "not a data file (documentation or answer key)")
        fmt, detect_error = explain_format(path)
        note = None
        if fmt == "systems-toml" or path.name == "systems.toml":
            fmt = "systems-toml"
        elif self.forced_format and fmt not in METADATA_FORMATS:
            fmt = self.forced_format
        elif self.systems_config is not None:
            fmt, _, note = resolve_format(path, rel, self.systems_config, fmt)
        if fmt in METADATA_FORMATS:
            if fmt == "mpvbench-metadata":
                self.metadata_files.append(path)
            if sha in self.done:
                return FileReport(
                    rel, fmt, "already_ingested", message=f"already ingested as {self.done[sha]}"
                )
            report = FileReport(rel, fmt, "ingested", message="metadata")
            self.record(path, sha, size, fmt, report)
            return report
        if fmt is None:
            reason = not_data_reason(path)
            if reason is not None:
                return self.skip(path, rel, sha, size, reason)
            msg = "not a supported format" + (f": {detect_error}" if detect_error else "")
            msg += "; see docs/formats.md, or map its columns in systems.toml (generic-csv)"
            report = FileReport(rel, None, "failed", message=msg)
            self.record(path, sha, size, None, report)
            return report
        if sha in self.done:
            return FileReport(
                rel, fmt, "already_ingested", message=f"already ingested as {self.done[sha]}"
            )
        if sha in self.seen_this_run:
            return FileReport(
                rel, fmt, "already_ingested", message=f"same content as {self.seen_this_run[sha]}"
            )
        self.seen_this_run[sha] = rel
        encoding = text_encoding(path)
        if encoding is not None:  # a decoding is announced (and recorded in ingests.message)
            decoded = f"read as {encoding} text (byte-order mark), decoded"
            note = f"{note}; {decoded}" if note else decoded
        report = FileReport(rel, fmt, "ingested", message=note)
        return Planned(index, path.resolve(), rel, fmt, sha, size, path, report)

    def skip(self, path: Path, rel: str, sha: str, size: int, message: str) -> FileReport:
        """A file skipped as not-data: recorded in ``ingests`` once, reported every time."""
        report = FileReport(rel, None, "skipped", message=message)
        key = (sha, display(path.resolve()), "skipped")
        if key not in self.recorded:
            self.recorded.add(key)
            self.record(path, sha, size, None, report)
        return report

    def record(self, path: Path, sha: str, size: int, fmt: str | None, report: FileReport) -> None:
        """Add the file's row to the ``ingests`` table (status ``partial`` when a line was held
        back: not done under its sha256, so read again next time)."""
        status = {"failed": "failed", "skipped": "skipped"}.get(report.status, "ok")
        if status == "ok" and report.rows_held:
            status = "partial"
        self.rows.append(
            {
                "ingest_id": self.ingest_id,
                "path": display(path.resolve()),
                "sha256": sha,
                "size_bytes": size,
                "format": fmt,
                "rows_read": report.rows_read,
                "rows_accepted": report.rows_accepted,
                "rows_quarantined": report.rows_quarantined,
                "rows_duplicate": report.rows_duplicate,
                "rows_joined": report.rows_joined,
                "rows_skipped": report.rows_skipped,
                "rows_combined": report.rows_combined,
                "status": status,
                "message": report.message,
                "started_at": self.started_at,
            }
        )
