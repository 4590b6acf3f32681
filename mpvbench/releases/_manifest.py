"""Release manifests: which files make up an MPVBench release, with their sizes and sha256 sums.

A manifest is a small TOML file, one per release, in the repository's ``datasets/`` folder (shipped
with the package as ``mpvbench/datasets/``)::

    id = "mpvbench-2024-08-01"
    dataset = "MPVBench"
    date = 2024-08-01
    commit = "b0ad68c254bb6115bc96cf61eabd15b04b5c3cfc"
    repository = "https://github.com/KIT-IAI/MPVBench"
    licence = "BSD-2-Clause"                 # SPDX identifier; NOASSERTION when not recorded
    licence_url = "https://github.com/KIT-IAI/MPVBench/blob/<commit>/LICENSE"
    citation = "..."
    files = [
      { path = "data/p_watt.csv", size_bytes = 2365148, sha256 = "6474..." },
      { path = "data/p_watt_5min.csv" },   # size and checksum not recorded: unverified
    ]

Only metadata lives here; the data files stay in the upstream repository.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import os
import re
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from mpvbench.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = [
    "ReleaseFile",
    "Release",
    "load_releases",
    "complete_release",
    "get_release",
    "read_manifest",
    "write_manifest",
    "sha256_file",
    "REPOSITORY",
    "DEFAULT_URL",
]

#: The public repository of the MPVBench dataset.
REPOSITORY = "https://github.com/KIT-IAI/MPVBench"

#: Where a release's files are fetched from: ``{commit}``, ``{path}`` (and ``{id}``) are filled in.
DEFAULT_URL = "https://raw.githubusercontent.com/KIT-IAI/MPVBench/{commit}/{path}"

_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")
_REF_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._/-]*$")
_HEX_RE = re.compile(r"^[0-9a-f]{7,40}$")


@dataclass(frozen=True)
class ReleaseFile:
    """One file of a release.

    Attributes
    ----------
    path : str
        Path inside the upstream repository (``data/p_watt.csv``), POSIX separators.
    size_bytes : int or None
        Size [bytes]; None where the manifest does not record it.
    sha256 : str or None
        sha256 of the content (lower-case hex); None where not recorded (unverified).
    """

    path: str
    size_bytes: int | None = None
    sha256: str | None = None

    @property
    def verified(self) -> bool:
        """True when the manifest records a checksum that a download can be checked against."""
        return self.sha256 is not None


@dataclass(frozen=True)
class Release:
    """An MPVBench release: a commit of the upstream repository and the files it holds."""

    id: str
    commit: str
    files: tuple[ReleaseFile, ...]
    date: dt.date | None = None
    dataset: str = "MPVBench"
    repository: str = REPOSITORY
    licence: str = "NOASSERTION"
    licence_url: str | None = None
    licence_note: str | None = None
    citation: str | None = None
    notes: str | None = None
    source: str | None = None  # the manifest file it was read from
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def verified(self) -> bool:
        """True when every file has a recorded checksum."""
        return all(f.verified for f in self.files)

    def file(self, path: str) -> ReleaseFile:
        for f in self.files:
            if f.path == path:
                return f
        raise KeyError(path)

    def to_dict(self) -> dict[str, Any]:
        """The manifest as a TOML-ready dict (keys in manifest order, absent values left out)."""
        doc: dict[str, Any] = {"id": self.id, "dataset": self.dataset}
        if self.date is not None:
            doc["date"] = self.date
        doc["commit"] = self.commit
        doc["repository"] = self.repository
        doc["licence"] = self.licence
        for key in ("licence_url", "licence_note", "citation", "notes"):
            if getattr(self, key):
                doc[key] = getattr(self, key)
        doc.update(self.extra)
        doc["files"] = [
            {
                k: v
                for k, v in (("path", f.path), ("size_bytes", f.size_bytes), ("sha256", f.sha256))
                if v is not None
            }
            for f in self.files
        ]
        return doc


def sha256_file(path: str | os.PathLike[str], *, chunk_bytes: int = 1 << 20) -> tuple[str, int]:
    """sha256 (hex) and size [bytes] of a file, read in chunks."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while block := fh.read(chunk_bytes):
            h.update(block)
            size += len(block)
    return h.hexdigest(), size


def _parse(doc: dict[str, Any], source: str) -> Release:
    def need(key: str, kind: type) -> Any:
        value = doc.get(key)
        if not isinstance(value, kind) or (isinstance(value, str) and not value):
            raise ConfigError(f"{source}: field {key!r} is missing or not a {kind.__name__}")
        return value

    rid = need("id", str)
    commit = need("commit", str)
    if not _REF_RE.match(commit):
        raise ConfigError(f"{source}: field 'commit' {commit!r} is not a git reference")
    date = doc.get("date")
    if isinstance(date, str):
        try:
            date = dt.date.fromisoformat(date)
        except ValueError as exc:
            raise ConfigError(f"{source}: field 'date' {date!r} is not YYYY-MM-DD") from exc
    elif date is not None and not isinstance(date, dt.date):
        raise ConfigError(f"{source}: field 'date' must be a date (YYYY-MM-DD)")
    files = []
    seen: set[str] = set()
    for i, entry in enumerate(need("files", list), start=1):
        where = f"{source}: files[{i}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("path"), str):
            raise ConfigError(f"{where}: needs a 'path'")
        path = entry["path"]
        if path.startswith("/") or ".." in Path(path).parts or "\\" in path:
            raise ConfigError(f"{where}: path {path!r} must be relative, without '..'")
        if path in seen:
            raise ConfigError(f"{where}: path {path!r} is listed twice")
        seen.add(path)
        size = entry.get("size_bytes")
        if size is not None and (not isinstance(size, int) or size < 0):
            raise ConfigError(f"{where} ({path}): size_bytes must be a non-negative integer")
        sha = entry.get("sha256")
        if sha is not None and (not isinstance(sha, str) or not _SHA256_RE.match(sha)):
            raise ConfigError(f"{where} ({path}): sha256 must be 64 lower-case hex digits")
        unknown = set(entry) - {"path", "size_bytes", "sha256"}
        if unknown:
            raise ConfigError(f"{where} ({path}): unknown field(s) {', '.join(sorted(unknown))}")
        files.append(ReleaseFile(path=path, size_bytes=size, sha256=sha))
    known = {
        "id",
        "dataset",
        "date",
        "commit",
        "repository",
        "licence",
        "licence_url",
        "licence_note",
        "citation",
        "notes",
        "files",
    }
    return Release(
        id=rid,
        commit=commit,
        files=tuple(files),
        date=date,
        dataset=doc.get("dataset", "MPVBench"),
        repository=doc.get("repository", REPOSITORY),
        licence=doc.get("licence", "NOASSERTION"),
        licence_url=doc.get("licence_url"),
        licence_note=doc.get("licence_note"),
        citation=doc.get("citation"),
        notes=doc.get("notes"),
        source=source,
        extra={k: v for k, v in doc.items() if k not in known},
    )


def read_manifest(path: str | os.PathLike[str]) -> Release:
    """Read one manifest file.

    Raises
    ------
    ConfigError
        The file is not valid TOML or lacks a required field (the message names file and field).
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read release manifest ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not a valid TOML release manifest ({exc})") from exc
    return _parse(doc, str(path))


def write_manifest(release: Release, path: str | os.PathLike[str]) -> Path:
    """Write ``release`` as a manifest file (TOML) and return its path."""
    import tomli_w

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = f"# {release.dataset} release {release.id} (commit {release.commit})\n"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(header + tomli_w.dumps(release.to_dict()), encoding="utf-8")
    os.replace(tmp, path)
    return path


def _packaged_manifests() -> list[tuple[str, str]]:
    folder = resources.files("mpvbench") / "datasets"
    out = []
    if folder.is_dir():
        for entry in folder.iterdir():
            if entry.name.endswith(".toml"):
                out.append((f"mpvbench/datasets/{entry.name}", entry.read_text(encoding="utf-8")))
    return out


def load_releases(extra: Iterable[str | os.PathLike[str]] = ()) -> list[Release]:
    """Every known release, oldest first: the manifests shipped with mpvbench, plus ``extra``.

    Parameters
    ----------
    extra : iterable of path
        More manifest files, or folders whose ``*.toml`` files are manifests (e.g. the one that
        ``download(..., allow_unverified=True)`` writes for an unknown release).

    Raises
    ------
    ConfigError
        A manifest is invalid, or two manifests share an id.
    """
    releases = []
    for source, text in sorted(_packaged_manifests()):
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: not a valid TOML release manifest ({exc})") from exc
        releases.append(_parse(doc, source))
    for item in extra:
        item = Path(item)
        paths = sorted(item.glob("*.toml")) if item.is_dir() else [item]
        releases.extend(read_manifest(p) for p in paths)
    by_id: dict[str, Release] = {}
    for rel in releases:
        by_id[rel.id] = complete_release(by_id[rel.id], rel) if rel.id in by_id else rel
    return sorted(by_id.values(), key=lambda r: (r.date or dt.date.max, r.id))


def complete_release(base: Release, other: Release) -> Release:
    """``base`` with the sizes and checksums that ``other`` (same id and commit) adds.

    This is how a manifest written by a download (checksums computed for files that ``base``
    lists without them) completes a shipped one.

    Raises
    ------
    ConfigError
        The two disagree on the commit, on a recorded size or checksum, or on the file list.
    """
    where = f"release {base.id!r} ({base.source}, {other.source})"
    if base.commit != other.commit:
        raise ConfigError(f"{where}: two manifests with different commits")
    theirs = {f.path: f for f in other.files}
    files = []
    for f in base.files:
        o = theirs.pop(f.path, None)
        if o is None:
            files.append(f)
            continue
        for key in ("size_bytes", "sha256"):
            mine, their = getattr(f, key), getattr(o, key)
            if mine is not None and their is not None and mine != their:
                raise ConfigError(
                    f"{where}: {f.path} has {key} {mine} in one, {their} in the other"
                )
        files.append(
            ReleaseFile(
                f.path,
                f.size_bytes if f.size_bytes is not None else o.size_bytes,
                f.sha256 or o.sha256,
            )
        )
    if theirs:
        raise ConfigError(f"{where}: files {', '.join(sorted(theirs))} are not in {base.source}")
    return replace(base, files=tuple(files))


def get_release(ref: str, releases: Iterable[Release] | None = None) -> Release | None:
    """The known release that ``ref`` names, or None when no manifest knows it.

    Parameters
    ----------
    ref : str
        A release id (``mpvbench-2024-08-01``), its date (``2024-08-01``), a commit or a commit
        prefix of at least 7 hex digits, or ``latest`` (the newest known release).

    Raises
    ------
    ConfigError
        ``ref`` is empty, or a commit prefix that matches several releases.
    """
    releases = list(load_releases() if releases is None else releases)
    ref = (ref or "").strip()
    if not ref:
        raise ConfigError("release reference is empty (use an id, a date, a commit or 'latest')")
    if ref == "latest":
        return releases[-1] if releases else None
    for rel in releases:
        if ref in (rel.id, rel.commit) or (rel.date is not None and ref == rel.date.isoformat()):
            return rel
    if _HEX_RE.match(ref):
        hits = [rel for rel in releases if rel.commit.startswith(ref)]
        if len(hits) > 1:
            raise ConfigError(
                f"commit prefix {ref!r} matches several releases: {', '.join(r.id for r in hits)}"
            )
        if hits:
            return hits[0]
    return None
