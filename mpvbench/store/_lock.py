"""The store's write lock: an OS lock on the store folder itself.

The lock is ``flock`` on an open handle of the store folder, so no file can be deleted to break
it (deleting ``.lock`` while a writer runs changes nothing) and the kernel releases it when the
holder dies, however it dies. ``.lock`` only tells a waiting process who holds the lock.
Where ``fcntl`` is missing (Windows), :mod:`filelock` locks ``.lock.flock``, which is never
unlinked.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from mpvbench.errors import StoreError, StoreLockedError

try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

log = logging.getLogger(__name__)

HOLDER_FILE = ".lock"
#: Seconds between two attempts while waiting for the lock [s].
POLL_S = 0.1


def _describe(holder: dict) -> str:
    pid = holder.get("pid", "?")
    what = holder.get("purpose") or "a writer"
    since = holder.get("since", "")
    command = holder.get("command")
    text = f"{what} in process {pid}"
    if command:
        text += f" ({command})"
    if since:
        text += f", since {since}"
    return text


class StoreLock:
    """Exclusive write lock of one store folder.

    Parameters
    ----------
    root : Path
        The store folder (must exist).
    timeout : float
        Seconds to wait for another writer [s].
    purpose : str
        What the holder does (shown to a waiting process), e.g. ``"ingest"``.
    on_wait : callable, optional
        Called once with a message when the lock is busy and this process starts waiting.
    """

    def __init__(
        self,
        root: Path,
        *,
        timeout: float = 600.0,
        purpose: str = "write",
        on_wait: Callable[[str], None] | None = None,
    ):
        self.root = root
        self.timeout = timeout
        self.purpose = purpose
        self.on_wait = on_wait
        self._fd: int | None = None
        self._filelock = None

    def holder(self) -> dict:
        """What ``.lock`` says about the current holder (empty when unknown)."""
        try:
            return json.loads((self.root / HOLDER_FILE).read_text(encoding="utf-8")) or {}
        except (OSError, ValueError, UnicodeError):
            return {}

    def _try(self) -> bool:
        if fcntl is None:  # pragma: no cover - Windows
            from filelock import FileLock, Timeout

            if self._filelock is None:
                self._filelock = FileLock(str(self.root / ".lock.flock"))
            try:
                self._filelock.acquire(timeout=0)
                return True
            except Timeout:
                return False
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False

    def acquire(self) -> StoreLock:
        holder_path = self.root / HOLDER_FILE
        if holder_path.is_dir() and not holder_path.is_symlink():
            raise StoreError(
                f"{holder_path} is a folder; the store keeps its lock holder's details in that "
                "name: remove or rename the folder"
            )
        if fcntl is not None:
            try:
                self._fd = os.open(self.root, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
            except OSError as exc:
                raise StoreError(f"{self.root}: cannot open the store folder ({exc})") from exc
        deadline = time.monotonic() + self.timeout
        waited = False
        while not self._try():
            if not waited:
                waited = True
                message = (
                    f"waiting up to {self.timeout:g} s for the lock of {self.root}, held by "
                    f"{_describe(self.holder())}"
                )
                log.info(message)
                if self.on_wait is not None:
                    self.on_wait(message)
            if time.monotonic() >= deadline:
                holder = _describe(self.holder())
                self._close()
                raise StoreLockedError(
                    f"{self.root} is locked by {holder}; waited {self.timeout:g} s "
                    "(try again when it has finished)"
                )
            time.sleep(POLL_S)
        try:
            self._write_holder()
        except OSError as exc:
            self.release()
            raise StoreError(f"{holder_path}: cannot write the lock holder ({exc})") from exc
        return self

    def _write_holder(self) -> None:
        info = {
            "pid": os.getpid(),
            "purpose": self.purpose,
            "command": " ".join(Path(a).name if i == 0 else a for i, a in enumerate(sys.argv))[
                :200
            ],
            "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        path = self.root / HOLDER_FILE
        tmp = self.root / (HOLDER_FILE + ".tmp")
        tmp.write_text(json.dumps(info), encoding="utf-8")
        os.replace(tmp, path)

    def _close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def release(self) -> None:
        try:
            (self.root / HOLDER_FILE).unlink(missing_ok=True)
        except OSError:
            pass
        if self._filelock is not None:  # pragma: no cover - Windows
            self._filelock.release()
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            self._close()

    def __enter__(self) -> StoreLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
