"""Which release a set of raw files came from, by sha256: provenance for the store.

The ingest hashes every file it reads; :func:`identify_release` maps those checksums to the
manifests, so that the store can record the release id next to each file in ``ingests`` and keep
one row per release in the ``releases`` table (:data:`RELEASES`).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import PurePosixPath

import pyarrow as pa

from mpvbench._schema import RELEASES
from mpvbench.releases._manifest import Release, load_releases

__all__ = [
    "FileMatch",
    "ReleaseMatch",
    "identify_release",
    "match_release",
    "match_files",
    "releases_table",
    "provenance",
    "RELEASES",
]

# The ``releases`` table (mpvbench._schema.RELEASES): one row per release and ingest whose files
# the store holds; per-file provenance is the ``release_id`` column of ``ingests`` (the id of the
# release a file's sha256 belongs to, null for files of no known release).


@dataclass(frozen=True)
class FileMatch:
    """How one raw file relates to the known releases.

    Attributes
    ----------
    path : str
        The file as given (relative to the ingest's RAW_PATH).
    sha256 : str
    status : str
        ``matched`` (its sha256 and its name are those of a file of the chosen release),
        ``unverified`` (same name as a file the chosen release lists without a checksum),
        ``modified`` (same name as a file of the chosen release, other sha256), ``renamed``
        (the content of a release file under another name: not credited), ``foreign`` (a file
        in the release's own formats that is none of its files, e.g. an edited copy saved as
        ``p_watt_fixed.csv``), or ``unknown`` (no release file).
    release_id : str or None
        The chosen release for ``matched``, ``unverified`` and ``modified``, else None.
    release_path : str or None
        The file's path in that release (``data/p_watt.csv``).
    candidates : tuple of str
        Every release holding a file with this sha256 (metadata files are shared by many).
    """

    path: str
    sha256: str
    status: str
    release_id: str | None = None
    release_path: str | None = None
    candidates: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReleaseMatch:
    """Result of :func:`identify_release`.

    ``release_id`` is None when the files match no release, match several equally (only
    metadata files that every release shares), mix files of different releases, or include a
    modified copy of one of the release's files (``modified``).
    """

    release_id: str | None
    release: Release | None
    files: dict[str, FileMatch] = field(default_factory=dict)
    reason: str = ""

    @property
    def complete(self) -> bool:
        """Every file of the release was among the given files, with its checksum."""
        if self.release is None:
            return False
        held = {f.release_path for f in self.files.values() if f.status == "matched"}
        return all(f.path in held for f in self.release.files)


def _basename(path: str) -> str:
    return PurePosixPath(str(path).replace("\\", "/")).name


def _as_pairs(files: Mapping[str, str] | Iterable[tuple[str, str]]) -> list[tuple[str, str]]:
    items = files.items() if isinstance(files, Mapping) else files
    return [(str(p), str(s).lower()) for p, s in items]


#: Formats of the files a release holds (:mod:`mpvbench.ingest.detect`): a file read in one of
#: these that is not one of the release's files is data in the release's layout from elsewhere.
RELEASE_FORMATS = frozenset({"mpvbench", "mpvbench-metadata"})


def identify_release(
    files: Mapping[str, str] | Iterable[tuple[str, str]],
    releases: Sequence[Release] | None = None,
    *,
    formats: Mapping[str, str | None] | None = None,
) -> ReleaseMatch:
    """Match raw files to a known release by their sha256, at the release's own paths.

    A file is credited to a release only when both its content (sha256) and its name are
    those of one of the release's files: a renamed copy is not credited, and a file in the
    release's own formats that is none of its files (an edited copy under another name)
    prevents the match, as a modified file of the same name does.

    Parameters
    ----------
    files : mapping or iterable of (path, sha256)
        The ingested files (path as the ingest records it, sha256 hex of the content).
    releases : sequence of Release, optional
        Default: :func:`load_releases`.
    formats : mapping, optional
        path -> the format the file was read in (the ``format`` of ``ingests``).

    Returns
    -------
    ReleaseMatch
        The release whose files explain every matching checksum, unambiguously, with a
        :class:`FileMatch` per file. Files of no release (a ``systems.toml``, other vendors' logs)
        do not prevent a match; a file that has the name of one of the release's files but other
        content does (``modified``: the readings no longer are that release's).
    """
    rels = list(load_releases() if releases is None else releases)
    by_sha: dict[str, list[tuple[str, str]]] = {}
    for rel in rels:
        for f in rel.files:
            if f.sha256:
                by_sha.setdefault(f.sha256, []).append((rel.id, f.path))
    pairs = _as_pairs(files)
    cands = {p: tuple(dict.fromkeys(rid for rid, _ in by_sha.get(s, ()))) for p, s in pairs}

    chosen: Release | None = None
    reason = ""
    matched_sets = [set(c) for c in cands.values() if c]
    if not matched_sets:
        reason = "no file matches a known release"
    else:
        common = set.intersection(*matched_sets)
        if not common:
            reason = "the files come from different releases"
        elif len(common) > 1:
            reason = "the files match several releases: " + ", ".join(sorted(common))
        else:
            chosen = next(r for r in rels if r.id in common)

    formats = dict(formats or {})
    out: dict[str, FileMatch] = {}
    for path, sha in pairs:
        c = cands[path]
        if chosen is not None:
            rpaths = [rp for rid, rp in by_sha.get(sha, ()) if rid == chosen.id]
            # identical files (02a and 02b copy 01b's metadata): only the one of the same name
            same = [rp for rp in rpaths if _basename(rp) == _basename(path)]
            if same:
                out[path] = FileMatch(path, sha, "matched", chosen.id, same[0], c)
                continue
            same_name = [f for f in chosen.files if _basename(f.path) == _basename(path)]
            if same_name:
                status = "unverified" if same_name[0].sha256 is None else "modified"
                out[path] = FileMatch(path, sha, status, chosen.id, same_name[0].path, c)
                continue
            if rpaths:
                out[path] = FileMatch(path, sha, "renamed", chosen.id, rpaths[0], c)
                continue
            if formats.get(path) in RELEASE_FORMATS:
                out[path] = FileMatch(path, sha, "foreign", chosen.id, None, c)
                continue
        out[path] = FileMatch(path, sha, "unknown", None, None, c)
    modified = [m.path for m in out.values() if m.status in ("modified", "foreign")]
    if chosen is not None and modified:
        reason = (
            f"{chosen.id}: modified copies of its files (or files in its layout that are none "
            f"of them): {', '.join(modified)}"
        )
        return ReleaseMatch(None, chosen, out, reason)
    return ReleaseMatch(chosen.id if chosen else None, chosen, out, reason)


def match_release(
    files: Mapping[str, str] | Iterable[tuple[str, str]],
    releases: Sequence[Release] | None = None,
    *,
    formats: Mapping[str, str | None] | None = None,
) -> str | None:
    """The id of the release the files come from, or None; see :func:`identify_release`."""
    return identify_release(files, releases, formats=formats).release_id


def match_files(
    files: Mapping[str, str] | Iterable[tuple[str, str]],
    releases: Sequence[Release] | None = None,
) -> dict[str, str | None]:
    """Per file: the id of the release it belongs to (None for files of no known release)."""
    return provenance(files, ingest_id="", releases=releases)[0]


def _manifest_sha256(release: Release) -> str:
    import hashlib
    import json

    doc = release.to_dict()
    return hashlib.sha256(
        json.dumps(doc, sort_keys=True, default=str, ensure_ascii=False).encode()
    ).hexdigest()


def releases_table(
    match: ReleaseMatch, *, ingest_id: str, recorded_at: dt.datetime | None = None
) -> pa.Table:
    """Rows of the ``releases`` table (schema :data:`RELEASES`) for one ingest's files.

    One row when the files belong to a release (``match.release_id`` set), none otherwise.
    """
    if match.release_id is None or match.release is None:
        return RELEASES.empty_table()
    rel = match.release
    statuses = [f.status for f in match.files.values() if f.release_id == rel.id]
    when = recorded_at or dt.datetime.now(dt.timezone.utc)
    row = {
        "release_id": rel.id,
        "dataset": rel.dataset,
        "release_date": rel.date,
        "commit": rel.commit,
        "licence": rel.licence,
        "citation": rel.citation,
        "files_in_release": len(rel.files),
        "files_matched": statuses.count("matched"),
        "files_unverified": statuses.count("unverified"),
        "files_modified": statuses.count("modified"),
        "complete": match.complete,
        "manifest_sha256": _manifest_sha256(rel),
        "ingest_id": ingest_id,
        "recorded_at": when,
    }
    return pa.Table.from_pylist([row], schema=RELEASES)


def provenance(
    files: Mapping[str, str] | Iterable[tuple[str, str]],
    *,
    ingest_id: str,
    recorded_at: dt.datetime | None = None,
    releases: Sequence[Release] | None = None,
    formats: Mapping[str, str | None] | None = None,
) -> tuple[dict[str, str | None], pa.Table]:
    """Provenance of one ingest's files, in the two forms the store keeps.

    Parameters
    ----------
    files : mapping or iterable of (path, sha256)
        The files the ingest read (as in its ``ingests`` rows).
    ingest_id : str
    recorded_at : datetime, optional
        Default: now (UTC).
    formats : mapping, optional
        path -> format the file was read in (see :func:`identify_release`).

    Returns
    -------
    release_ids : dict
        path -> release id, for the ``release_id`` column of ``ingests`` (None for files of no
        known release, and for every file when the set is ambiguous or holds a modified copy).
    table : pyarrow.Table
        Rows for the ``releases`` table (schema :data:`RELEASES`): one when the files are a
        release's, else none.
    """
    m = identify_release(files, releases, formats=formats)
    ids = {
        p: fm.release_id if m.release_id and fm.status in ("matched", "unverified") else None
        for p, fm in m.files.items()
    }
    return ids, releases_table(m, ingest_id=ingest_id, recorded_at=recorded_at)
