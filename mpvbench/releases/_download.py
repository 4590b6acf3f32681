"""Fetch a release's files over HTTP(S), verified, resumable and retried, bounded.

Each file is written to ``OUT_DIR/<path>.part`` and renamed to ``OUT_DIR/<path>`` only once its
size and sha256 match the manifest. An interrupted transfer (a dropped connection, a killed
process) resumes from the bytes already in the ``.part`` file with an HTTP ``Range`` request; a
server that ignores ``Range`` (answers 200) is read again from the start. A file already present
with the recorded checksum is not fetched again.

Bounds: no file grows past the size the manifest records (the transfer stops with an error at
the first byte beyond it, whatever the server's ``Content-Length`` says, or without one; a file
without a recorded size stops at :data:`MAX_UNVERIFIED_BYTES`); ``.part`` files are opened
without following symbolic links, and only inside OUT_DIR; the retries of a run share one
budget (:data:`RETRIES`), and a host that never answered fails the run once that budget is
spent, naming the host, instead of each file trying on its own; a file whose checksum or size
is wrong is fetched once more from the start within the run.
"""

from __future__ import annotations

import datetime as dt
import http.client
import logging
import os
import socket
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mpvbench import __version__
from mpvbench.errors import ConfigError, DownloadError
from mpvbench.releases._manifest import (
    DEFAULT_URL,
    REPOSITORY,
    Release,
    ReleaseFile,
    complete_release,
    get_release,
    load_releases,
    read_manifest,
    sha256_file,
    write_manifest,
)

__all__ = ["download", "DownloadReport", "FileResult", "file_url"]

logger = logging.getLogger(__name__)

#: Failed attempts a run may retry in all, over all its files (a file's first attempt is not a
#: retry).
RETRIES = 5
#: Failed attempts after which a host that never answered in this run is taken as unreachable.
UNREACHABLE_ATTEMPTS = 3
#: Largest file fetched when the manifest records no size [bytes].
MAX_UNVERIFIED_BYTES = 1 << 30
#: Wait before the first retry [s]; doubled after each failed attempt.
BACKOFF_S = 1.0
#: Socket timeout of one request [s].
TIMEOUT_S = 60.0
#: Bytes read per call.
CHUNK_BYTES = 1 << 16

_TRANSIENT = (
    urllib.error.URLError,
    http.client.HTTPException,  # IncompleteRead, RemoteDisconnected, BadStatusLine
    ConnectionError,
    socket.timeout,
    TimeoutError,
)


class _Transient(Exception):
    """A failure worth retrying (connection dropped, 5xx, 429, a short body)."""


class _TooLong(Exception):
    """The server sent more bytes than the file has: the transfer is stopped."""


@dataclass
class _Run:
    """What the files of one run share: the retry budget and whether the host ever answered."""

    retries_left: int
    reached: bool = False
    unreachable: str | None = None
    backoff_s: float = 1.0
    failures: int = 0

    def next_wait(self) -> float:
        """Wait before the next retry [s]: doubled after each failure of the run."""
        return self.backoff_s * 2 ** (self.failures - 1)


def _open_part(part: Path, out_dir: Path, *, append: bool) -> int:
    """A file descriptor for writing ``part``: never through a symbolic link, never outside
    ``out_dir`` (a link planted at the name is removed, not followed)."""
    root = out_dir.resolve()
    parent = part.parent.resolve()
    if parent != root and root not in parent.parents:
        raise OSError(f"{part.parent} is not inside {out_dir} (a symbolic link?)")
    if part.is_symlink():
        logger.warning("%s: a symbolic link, not a partial download: removed", part)
        part.unlink()
    flags = os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    flags |= os.O_APPEND if append else os.O_TRUNC
    return os.open(part, flags, 0o644)


def _part_size(part: Path) -> int:
    """Bytes of an earlier attempt in ``part`` (0 when absent or not a regular file)."""
    try:
        st = os.lstat(part)
    except FileNotFoundError:
        return 0
    import stat as _stat

    return st.st_size if _stat.S_ISREG(st.st_mode) else 0


@dataclass
class FileResult:
    """What happened to one file: ``downloaded``, ``present`` (already there and verified),
    ``failed`` or ``missing`` (HTTP 404 for a file of an unverified release)."""

    path: str
    status: str
    size_bytes: int | None = None
    sha256: str | None = None
    verified: bool = False  # checked against a recorded checksum
    resumed_from: int = 0  # bytes of an earlier attempt reused [bytes]
    attempts: int = 0
    message: str | None = None


@dataclass
class DownloadReport:
    """Outcome of :func:`download`."""

    release_id: str
    commit: str
    out_dir: Path
    files: list[FileResult] = field(default_factory=list)
    manifest_written: Path | None = None

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def failed(self) -> list[FileResult]:
        return [f for f in self.files if f.status == "failed"]

    @property
    def bytes_downloaded(self) -> int:
        return sum(
            (f.size_bytes or 0) - f.resumed_from for f in self.files if f.status == "downloaded"
        )

    def count(self, status: str) -> int:
        return sum(f.status == status for f in self.files)

    def to_dict(self) -> dict[str, Any]:
        return {
            "release_id": self.release_id,
            "commit": self.commit,
            "out_dir": str(self.out_dir),
            "ok": self.ok,
            "manifest_written": str(self.manifest_written) if self.manifest_written else None,
            "files": [vars(f) for f in self.files],
        }


def file_url(base: str, release: Release, path: str) -> str:
    """URL of one file of a release.

    ``base`` may hold the placeholders ``{commit}``, ``{id}`` and ``{path}``; without any, the file
    is looked up at ``BASE/<commit>/<path>`` (the layout of raw.githubusercontent.com).
    """
    scheme = urllib.parse.urlsplit(base).scheme
    if scheme not in ("http", "https", "file"):
        raise ConfigError(f"--url {base!r}: needs an http://, https:// or file:// address")
    quoted = urllib.parse.quote(path)
    if any(p in base for p in ("{commit}", "{path}", "{id}")):
        try:
            return base.format(commit=release.commit, path=quoted, id=release.id)
        except (KeyError, IndexError, ValueError) as exc:
            raise ConfigError(
                f"--url {base!r}: only the placeholders {{commit}}, {{id}} and {{path}} are known"
            ) from exc
    return f"{base.rstrip('/')}/{release.commit}/{quoted}"


def _unknown_release(ref: str, releases: Sequence[Release]) -> Release:
    """A release for a commit no manifest knows; its file list is that of the newest release."""
    template = releases[-1]
    return Release(
        id=f"mpvbench-{ref[:12]}",
        commit=ref,
        files=tuple(ReleaseFile(path=f.path) for f in template.files),
        dataset=template.dataset,
        repository=template.repository,
        licence="NOASSERTION",
        licence_url=f"{REPOSITORY}/blob/{ref}/LICENSE",
        notes=(
            f"Checksums computed by mpvbench {__version__} on download "
            f"({dt.datetime.now(dt.timezone.utc):%Y-%m-%d}); file list taken from {template.id}."
        ),
    )


def _open(url: str, offset: int, timeout_s: float):
    headers = {"User-Agent": f"mpvbench/{__version__}"}
    if offset:
        headers["Range"] = f"bytes={offset}-"
    return urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout_s)


def _fetch_once(
    url: str,
    part: Path,
    expected_size: int | None,
    timeout_s: float,
    bar,
    out_dir: Path,
    run: _Run,
) -> None:
    """One attempt: append to ``part`` from its current size. Raises _Transient to retry,
    _TooLong when the server sends more than the file has."""
    offset = _part_size(part)
    if expected_size is not None and offset >= expected_size:
        if offset > expected_size:
            part.unlink()  # longer than the file: cannot be a prefix of it
            offset = 0
        else:
            return
    limit = expected_size if expected_size is not None else MAX_UNVERIFIED_BYTES
    try:
        resp = _open(url, offset, timeout_s)
    except urllib.error.HTTPError as exc:
        run.reached = True  # the host answered, with an error
        if exc.code == 416 and offset:  # nothing after offset: the part is complete (or wrong)
            return
        if exc.code in (408, 429) or exc.code >= 500:
            raise _Transient(f"HTTP {exc.code} {exc.reason}") from exc
        raise
    run.reached = True
    with resp:
        status = resp.status
        if offset and status == 206:
            content_range = resp.headers.get("Content-Range", "")
            if not content_range.startswith(f"bytes {offset}-"):
                raise _Transient(f"server answered Range {offset}- with {content_range!r}")
        elif offset:
            logger.info("%s: server ignored the Range request; reading from the start", url)
            offset = 0
        if bar is not None and offset == 0 and part.exists():
            bar.update(-part.stat().st_size)
        length = resp.headers.get("Content-Length")
        want = int(length) if length and length.isdigit() else None
        room = limit - offset  # bytes the file may still take
        what = "the manifest records" if expected_size is not None else "a file may have"
        if want is not None and want > room:
            raise _TooLong(
                f"the server announces {offset + want} bytes, more than the {limit} {what}"
            )
        got = 0
        fd = _open_part(part, out_dir, append=bool(offset))
        with os.fdopen(fd, "wb") as fh:
            try:
                while block := resp.read(min(CHUNK_BYTES, room - got + 1)):
                    if got + len(block) > room:  # the first byte beyond the file's size
                        fh.write(block[: room - got])
                        raise _TooLong(
                            f"the server sent more than the {limit} bytes {what}; stopped at "
                            "the first byte beyond them"
                        )
                    fh.write(block)
                    got += len(block)
                    if bar is not None:
                        bar.update(len(block))
            finally:
                fh.flush()
                os.fsync(fh.fileno())
        if want is not None and got < want:
            raise _Transient(f"connection closed after {got} of {want} bytes")


def _inside(path: Path, out_dir: Path) -> bool:
    root = out_dir.resolve()
    real = path.resolve()
    return real == root or root in real.parents


def _download_file(
    url: str,
    target: Path,
    rf: ReleaseFile,
    *,
    out_dir: Path,
    run: _Run,
    timeout_s: float,
    bar,
    sleep: Callable[[float], None],
) -> FileResult:
    part = target.with_name(target.name + ".part")
    result = FileResult(path=rf.path, status="failed")
    if not _inside(target.parent, out_dir) or ".." in Path(rf.path).parts:
        result.message = f"{rf.path}: would be written outside {out_dir}; not fetched"
        return result
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        result.message = f"cannot create {target.parent}: {exc.strerror or exc}"
        return result
    if not _inside(target.parent, out_dir):  # a link among the folders made above
        result.message = f"{rf.path}: would be written outside {out_dir}; not fetched"
        return result
    result.resumed_from = resumed_from = _part_size(part)
    if resumed_from and bar is not None:
        bar.update(resumed_from)
    refetched = False
    while True:
        failure = _attempts(url, part, rf, result, out_dir, run, timeout_s, bar, sleep)
        if failure is not None:
            return failure
        sha, size = sha256_file(part)
        result.size_bytes, result.sha256 = size, sha
        problem = None
        if rf.size_bytes is not None and size != rf.size_bytes:
            problem = f"size mismatch: expected {rf.size_bytes} bytes, got {size}"
        elif rf.sha256 is not None and sha != rf.sha256:
            problem = f"checksum mismatch: expected sha256 {rf.sha256}, got {sha}"
        if problem is None:
            break
        part.unlink()
        if refetched:
            result.message = f"{rf.path}: {problem} (fetched twice); the partial file was deleted"
            return result
        logger.warning("%s: %s; fetching it once more from the start", rf.path, problem)
        refetched = True
        if bar is not None:
            bar.update(-size)
    os.replace(part, target)
    result.status = "downloaded"
    result.verified = rf.sha256 is not None
    return result


def _attempts(url, part, rf, result, out_dir, run, timeout_s, bar, sleep) -> FileResult | None:
    """Fetch ``part`` completely, retrying within the run's budget; the failed result, or None
    once the transfer ended."""
    while True:
        result.attempts += 1
        try:
            _fetch_once(url, part, rf.size_bytes, timeout_s, bar, out_dir, run)
            return None
        except urllib.error.HTTPError as exc:
            if exc.code == 404:
                result.status = "missing"
                result.message = f"HTTP 404: {url} not found"
                part.unlink(missing_ok=True)
                return result
            result.message = f"HTTP {exc.code} {exc.reason} for {url}"
            return result
        except _TooLong as exc:
            part.unlink(missing_ok=True)
            result.message = f"{rf.path}: {exc} ({url}); the partial file was deleted"
            return result
        except (_Transient, *_TRANSIENT) as exc:
            last_error = str(exc) or type(exc).__name__
            run.failures += 1
            if run.retries_left <= 0:
                if not run.reached:
                    host = urllib.parse.urlsplit(url).netloc or url
                    run.unreachable = f"{host} cannot be reached ({last_error})"
                result.message = (
                    f"gave up after {result.attempts} attempts (the run's retries are "
                    f"spent): {last_error} ({url})"
                )
                return result
            if not run.reached and run.failures >= UNREACHABLE_ATTEMPTS:
                host = urllib.parse.urlsplit(url).netloc or url
                run.unreachable = f"{host} cannot be reached ({last_error})"
                result.message = f"gave up after {result.attempts} attempts: {run.unreachable}"
                return result
            run.retries_left -= 1
            wait = run.next_wait()
            logger.warning(
                "%s: %s; retrying in %.1f s (%d retries left in this run)",
                rf.path,
                last_error,
                wait,
                run.retries_left,
            )
            sleep(wait)
        except OSError as exc:  # not a network error (those are caught above): the local disk
            result.message = f"cannot write {part}: {exc.strerror or exc}"
            return result


def download(
    out_dir: str | os.PathLike[str],
    *,
    release: str | Release = "latest",
    url: str = DEFAULT_URL,
    allow_unverified: bool = False,
    manifests: Sequence[str | os.PathLike[str]] = (),
    retries: int = RETRIES,
    backoff_s: float = BACKOFF_S,
    timeout_s: float = TIMEOUT_S,
    progress: bool | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> DownloadReport:
    """Download the files of an MPVBench release into ``out_dir``, verifying every checksum.

    Files land at ``out_dir/<path>`` (``out_dir/data/p_watt.csv``), ready for
    ``mpvbench ingest out_dir/data``.

    Parameters
    ----------
    out_dir : path
        Target folder (created if missing).
    release : str or Release
        A release id, date, commit (prefix) or ``latest``; see :func:`get_release`. A commit no
        manifest knows is fetched only with ``allow_unverified`` (its file list is that of the
        newest known release).
    url : str
        Base URL (a mirror); see :func:`file_url`. Default: GitHub's raw files of the public
        repository.
    allow_unverified : bool
        Accept files whose checksum no manifest records (an unknown commit, or files a manifest
        lists without sha256). Their checksums are computed and written to a new manifest,
        ``out_dir/<release id>.toml``.
    manifests : sequence of path
        More manifest files or folders (see :func:`load_releases`).
    retries : int
        Failed attempts the run retries in all, over all files (0: none).
    backoff_s : float
        Wait before the first retry [s]; doubled after each failed attempt of the run.
    timeout_s : float
        Socket timeout of one request [s].
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal).

    Returns
    -------
    DownloadReport

    Raises
    ------
    ConfigError
        Unknown release without ``allow_unverified``; a bad URL template.
    DownloadError
        A file could not be fetched or did not match its checksum; the message names every such
        file (the others are kept, a second run fetches only what is missing).
    """
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ConfigError(f"retries must be an integer >= 0, got {retries!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} exists and is not a folder")
    known = load_releases(manifests)
    if isinstance(release, Release):
        rel = release
    else:
        rel = get_release(release, known)
        if rel is None:
            if not allow_unverified:
                raise ConfigError(
                    f"release {release!r} is not in the manifests (known: "
                    f"{', '.join(r.id for r in known)}); pass --allow-unverified to fetch "
                    "an unknown commit and record its checksums"
                )
            rel = _unknown_release(release, known)
    local = out / f"{rel.id}.toml"
    if not rel.verified and local.is_file():
        # checksums a first unverified download computed: a second run checks against them
        rel = complete_release(rel, read_manifest(local))
    unverified = [f.path for f in rel.files if not f.verified]
    if unverified and not allow_unverified:
        raise ConfigError(
            f"{rel.id}: no recorded checksum for {', '.join(unverified)}; pass "
            "--allow-unverified to fetch them anyway and record their checksums"
        )
    out.mkdir(parents=True, exist_ok=True)
    report = DownloadReport(release_id=rel.id, commit=rel.commit, out_dir=out)

    todo: list[ReleaseFile] = []
    for rf in rel.files:
        target = out / rf.path
        if target.is_file() and rf.verified:
            sha, size = sha256_file(target)
            if sha == rf.sha256:
                report.files.append(
                    FileResult(rf.path, "present", size_bytes=size, sha256=sha, verified=True)
                )
                continue
            logger.warning("%s: present but its checksum differs; downloading it again", rf.path)
        todo.append(rf)

    if progress is None:
        progress = sys.stderr.isatty()
    bar = None
    if progress and todo:
        from tqdm import tqdm

        total = sum(f.size_bytes or 0 for f in todo) or None
        bar = tqdm(total=total, unit="B", unit_scale=True, desc=rel.id, file=sys.stderr)
    run = _Run(retries_left=retries, backoff_s=backoff_s)
    try:
        for rf in todo:
            if run.unreachable is not None:  # the host never answered: the rest is not tried
                report.files.append(
                    FileResult(rf.path, "failed", message=f"not tried: {run.unreachable}")
                )
                continue
            if bar is not None:
                bar.set_postfix_str(rf.path, refresh=False)
            result = _download_file(
                file_url(url, rel, rf.path),
                out / rf.path,
                rf,
                out_dir=out,
                run=run,
                timeout_s=timeout_s,
                bar=bar,
                sleep=sleep,
            )
            logger.info("%s: %s", rf.path, result.message or result.status)
            report.files.append(result)
    finally:
        if bar is not None:
            bar.close()
    order = {f.path: i for i, f in enumerate(rel.files)}
    report.files.sort(key=lambda r: order[r.path])

    got = [r for r in report.files if r.status in ("downloaded", "present")]
    if not rel.verified and got and not report.failed:
        computed = {r.path: r for r in got}
        new = replace(
            rel,
            files=tuple(
                ReleaseFile(f.path, computed[f.path].size_bytes, computed[f.path].sha256)
                for f in rel.files
                if f.path in computed
            ),
        )
        report.manifest_written = write_manifest(new, local)
    if run.unreachable is not None:
        raise DownloadError(
            f"{rel.id}: {run.unreachable}; nothing more was tried ({len(report.failed)} files "
            "not fetched); check the address and the network, then run the command again",
            report=report,
        )
    problems = [r.message or r.path for r in report.failed]
    missing = [r.path for r in report.files if r.status == "missing"]
    if missing and (rel.verified or not got):
        problems.append(f"not found on the server: {', '.join(missing)}")
    if problems:
        raise DownloadError(
            f"{rel.id}: {len(problems)} problem(s): " + "; ".join(problems),
            report=report,
        )
    return report
