"""The worker pool: files parsed in parallel, and a reader run ahead in a thread.

With more than one worker, whole files are read and written (:class:`~mpvbench.ingest._writer.
PartWriter`) in worker processes, a few files ahead of the main process, which de-duplicates and
commits them in path order, so the result does not depend on the number of workers. A worker
that dies (killed, out of memory) costs nothing: :class:`WorkerPool` raises :class:`WorkerDied`
and the pipeline reads the remaining files itself. Workers exit with the main process.

In the main process, :func:`prefetch` runs a file's reader one or two chunks ahead in a thread,
so that parsing overlaps with de-duplication and writing.
"""

from __future__ import annotations

import concurrent.futures
import concurrent.futures.process
import logging
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from mpvbench._faults import worker_checkpoint
from mpvbench.errors import MpvbenchError, NoSystemError, StoreError
from mpvbench.ingest._types import Chunk, ReadContext
from mpvbench.ingest._writer import PartWriter

log = logging.getLogger(__name__)

#: Files larger than this are streamed in the main process rather than sent to a worker whole.
WORKER_MAX_BYTES = 512 * 2**20


def read_chunks(fmt: str, path: Path, ctx: ReadContext) -> Iterator[Chunk]:
    """The chunks of one raw file, from the reader of its format."""
    from mpvbench.ingest.readers import READERS

    return READERS[fmt](path, ctx)


def prefetch(chunks: Iterator[Chunk], depth: int = 2) -> Iterator[Chunk]:
    """Run a reader one or two chunks ahead in a thread, so that parsing (which releases the GIL
    in pyarrow and pandas) overlaps with de-duplication and writing. Exceptions of the reader
    are raised in the caller, at the position where they occurred."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def work() -> None:
        try:
            for chunk in chunks:
                while not stop.is_set():
                    try:
                        q.put(chunk, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put(exc)

    thread = threading.Thread(target=work, name="mpvbench-reader", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join(timeout=5)


def _worker_init(parent_pid: int) -> None:
    """In a worker process: exit as soon as the ingest's main process is gone."""
    import threading

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, name="mpvbench-parent-watch", daemon=True).start()


def _warm_up() -> None:
    """Import the readers in a fresh worker process."""
    import mpvbench.ingest.readers  # noqa: F401


def read_in_worker(fmt: str, path: Path, ctx: ReadContext, writer: PartWriter):
    """Read and write a whole file in a worker process.

    Returns ("ok", [chunk infos], {written file: its digest}), ("failed", message, []),
    ("no-system", message, []) or ("store-error", message, []).
    """
    worker_checkpoint(path.name)
    status = "failed"
    try:
        infos = [writer.add(c) for c in read_chunks(fmt, path, ctx)]
        writer.close()
        return "ok", infos, dict(writer.digests)
    except StoreError as exc:
        writer.remove()
        return "store-error", str(exc), []
    except NoSystemError as exc:
        message, status = str(exc), "no-system"
    except MpvbenchError as exc:
        message = str(exc)
    except (OSError, EOFError, UnicodeError, ValueError, KeyError, TypeError) as exc:
        message = f"{type(exc).__name__}: {exc}"
    writer.remove()
    return status, message, []


class WorkerDied(Exception):
    """A worker process died; the pool is shut down and the files not yet de-duplicated are to
    be read again in the main process."""


class WorkerPool:
    """Worker processes reading whole files ahead of the main process.

    Parameters
    ----------
    workers : int
        Processes (started with ``spawn``; they import the readers while the files are hashed).
    task : callable
        ``task(job)`` -> the arguments of :func:`read_in_worker` for a job, or None for a job to
        be read in the main process (too large to send whole).
    """

    def __init__(self, workers: int, task: Callable[[Any], tuple | None]):
        import multiprocessing

        self.workers = workers
        self.task = task
        self.pool: concurrent.futures.ProcessPoolExecutor | None = (
            concurrent.futures.ProcessPoolExecutor(
                max_workers=workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_worker_init,
                initargs=(os.getpid(),),
            )
        )
        for _ in range(workers):  # start the workers while the files are hashed
            self.pool.submit(_warm_up)
        self.futures: dict[int, concurrent.futures.Future] = {}
        self.ahead = 0

    def result(self, jobs: Sequence[Any], k: int):
        """The worker's result for ``jobs[k]`` (after submitting the jobs up to ``workers + 1``
        ahead), or None when it is to be read in the main process.

        Raises
        ------
        WorkerDied
            A worker process died (the pool is shut down).
        """
        assert self.pool is not None
        try:
            while self.ahead < len(jobs) and self.ahead < k + self.workers + 1:
                args = self.task(jobs[self.ahead])
                if args is not None:
                    self.futures[self.ahead] = self.pool.submit(read_in_worker, *args)
                self.ahead += 1
            future = self.futures.pop(k, None)
            return None if future is None else future.result()
        except concurrent.futures.process.BrokenProcessPool:
            self.shutdown(wait=False)
            raise WorkerDied from None

    def shutdown(self, *, wait: bool) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=wait, cancel_futures=True)
            self.pool = None
        self.futures = {}
