"""Line-oriented raw files with an exact account of what each line is.

A :class:`LineFile` holds the lines of one raw file in order, each with its kind:

``good``
    a reading a correct reader accepts;
``corrupt``
    a line a correct reader must reject (truncated JSON, non-numeric or empty power, garbage, an
    unparseable or nonexistent time, ``is_valid: false``);
``duplicate``
    an exact copy of the line before it;
``non_reading``
    a well-formed line that is not a reading (a Tasmota ``STATE`` message), to be skipped (counted
    as a skipped row by the reader's documented rule, not quarantined);
``unavailable``
    a Home Assistant ``unavailable``/``unknown`` state, to be rejected.

Faults attach to lines by tag; line numbers are assigned only when the file is written, so that
insertions never invalidate them. Line numbers are 1-based physical lines of the decompressed
file, a header line included.
"""

from __future__ import annotations

import gzip
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

KINDS = ("good", "corrupt", "duplicate", "non_reading", "unavailable")
REJECTED_KINDS = ("corrupt", "unavailable")
SKIPPED_KINDS = ("non_reading",)


@dataclass
class Line:
    text: str
    t: float  # UTC epoch [s] of the reading the line stands for (NaN if none)
    kind: str = "good"
    tags: tuple[int, ...] = ()
    rec: int = -1  # index of the record the line was rendered from (-1: none)


@dataclass
class Fault:
    """One injected fault; ``lines`` is filled in when its file is written."""

    kind: str
    system_id: str
    file: str
    detail: str
    start: float | None = None  # UTC epoch [s]
    end: float | None = None
    lines: list[int] = field(default_factory=list)
    has_lines: bool = True
    extra: dict = field(default_factory=dict)  # further answer-key fields of the fault


class FaultLog:
    """All faults of a sample, in the order they were injected."""

    def __init__(self) -> None:
        self.faults: list[Fault] = []

    def add(self, fault: Fault) -> int:
        self.faults.append(fault)
        return len(self.faults) - 1


@dataclass
class LineFile:
    rel_path: str
    system_id: str
    header: str | None = None
    compress: bool = False
    lines: list[Line] = field(default_factory=list)
    extra: dict = field(default_factory=dict)  # further answer-key counts of the file

    # -- building -----------------------------------------------------------------------------
    def candidates(self, rng: np.random.Generator, k: int, *, exclude: set[int] = frozenset()):
        """``k`` distinct indices of untagged good lines whose neighbours are good and untagged."""
        clean = np.array([x.kind == "good" and not x.tags for x in self.lines], dtype=bool)
        inner = clean[:-2] & clean[1:-1] & clean[2:]
        ok = [int(i) + 1 for i in np.flatnonzero(inner) if int(i) + 1 not in exclude]
        picked = rng.choice(len(ok), size=k, replace=False)
        return sorted(ok[int(p)] for p in picked)

    def tag(self, index: int, fault_id: int) -> None:
        self.lines[index].tags = (*self.lines[index].tags, fault_id)

    def tag_window(self, t0: float, t1: float, fault_id: int) -> None:
        for line in self.lines:
            if line.kind == "good" and t0 <= line.t < t1:
                line.tags = (*line.tags, fault_id)

    def replace(self, index: int, text: str, fault_id: int) -> None:
        """Turn a good line into a corrupt one (the reading is lost)."""
        old = self.lines[index]
        self.lines[index] = Line(text, old.t, "corrupt", (fault_id,), old.rec)

    def insert(self, index: int, text: str, kind: str, fault_id: int | None, t: float) -> None:
        tags = () if fault_id is None else (fault_id,)
        self.lines.insert(index, Line(text, t, kind, tags))

    def duplicate(self, indices: list[int], fault_id: int) -> None:
        """Insert an exact copy after each of ``indices`` (processed from the back)."""
        for i in sorted(indices, reverse=True):
            old = self.lines[i]
            self.lines.insert(i + 1, Line(old.text, old.t, "duplicate", (fault_id,), old.rec))

    # -- writing ------------------------------------------------------------------------------
    def first_line_number(self) -> int:
        return 2 if self.header is not None else 1

    def write(self, out_dir: Path, log: FaultLog) -> dict:
        """Write the file (deterministic bytes) and return its accounting for the answer key."""
        offset = self.first_line_number()
        counts = dict.fromkeys(KINDS, 0)
        rejected_lines: list[int] = []
        skipped_lines: list[int] = []
        duplicate_lines: list[int] = []
        for i, line in enumerate(self.lines):
            no = i + offset
            counts[line.kind] += 1
            if line.kind in REJECTED_KINDS:
                rejected_lines.append(no)
            elif line.kind in SKIPPED_KINDS:
                skipped_lines.append(no)
            elif line.kind == "duplicate":
                duplicate_lines.append(no)
            for fid in line.tags:
                log.faults[fid].lines.append(no)
        text = "\n".join(
            ([self.header] if self.header is not None else []) + [x.text for x in self.lines]
        )
        write_bytes(out_dir / self.rel_path, (text + "\n").encode("utf-8"), compress=self.compress)
        return {
            "system_id": self.system_id,
            "header_lines": 1 if self.header is not None else 0,
            "lines": len(self.lines),
            "good": counts["good"],
            "rejected": sum(counts[k] for k in REJECTED_KINDS),
            "duplicates": counts["duplicate"],
            "corrupt": counts["corrupt"],
            "non_reading": counts["non_reading"],
            "unavailable": counts["unavailable"],
            "skipped": sum(counts[k] for k in SKIPPED_KINDS),
            "rejected_lines": rejected_lines,
            "duplicate_lines": duplicate_lines,
            "skipped_lines": skipped_lines,
            **self.extra,
        }


def write_bytes(path: Path, data: bytes, *, compress: bool = False) -> None:
    """Write ``data``; gzip without a file name and with mtime 0 so the bytes are reproducible."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if compress:
        buf = io.BytesIO()
        with gzip.GzipFile(filename="", mode="wb", fileobj=buf, mtime=0, compresslevel=6) as gz:
            gz.write(data)
        data = buf.getvalue()
    path.write_bytes(data)
