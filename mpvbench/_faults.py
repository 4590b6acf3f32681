"""Crash points for the crash-consistency tests.

The store's write path calls :func:`checkpoint` between every step that changes files. When the
environment variable ``MPVBENCH_CRASH_AT`` holds a number N, the N-th checkpoint kills the
process with SIGKILL, exactly as a power cut or ``kill -9`` would. Without the variable a
checkpoint costs one dictionary look-up. ``MPVBENCH_CRASH_AT=list`` prints every checkpoint name
to stderr instead, so that a test can count them.
"""

from __future__ import annotations

import os
import signal
import sys

_count = 0


def checkpoint(name: str) -> None:
    """Mark a point where a crash must leave the store consistent."""
    global _count
    target = os.environ.get("MPVBENCH_CRASH_AT")
    if not target:
        return
    _count += 1
    if target == "list":
        print(f"checkpoint {_count} {name}", file=sys.stderr, flush=True)
    elif target.isdigit() and _count == int(target):
        os.kill(os.getpid(), signal.SIGKILL)


def worker_checkpoint(name: str) -> None:
    """In an ingest worker process: SIGKILL itself when ``MPVBENCH_KILL_WORKER`` is a part of
    ``name`` (the raw file it is about to read), as an out-of-memory killer would."""
    target = os.environ.get("MPVBENCH_KILL_WORKER")
    if target and target in name:
        os.kill(os.getpid(), signal.SIGKILL)
