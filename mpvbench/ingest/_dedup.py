"""De-duplication: the ``(system_id, ts)`` keys already taken, and what a new row of a key is.

A reading is keyed by ``(system_id, ts)``. The first reading of a key wins: those already in the
store, then files in path order, then rows in file order. A later row with the same key and the
same values (:data:`VALUE_COLUMNS`) is an *exact duplicate*; with other values it is a
*conflicting reading*. Values are compared by a 64-bit fingerprint (:func:`value_hash`), and the
rows it takes for exact duplicates are compared value by value before they are dropped
(:func:`verify_duplicates`), so that a collision of fingerprints never loses a reading.

:class:`KeyIndexes` holds the keys of the readings partitions (committed files and the files
this ingest has finished), :class:`FileKeys` what de-duplication decided for the rows of one
raw file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench.store import partition_dir

#: Value columns compared to tell an exact duplicate from a conflicting reading.
VALUE_COLUMNS = ["p_w", "e_wh", "temp_c", "interval_s"]
#: Partition key indexes kept in memory between files (each costs 16 bytes a reading).
CACHED_PARTITIONS = 2

_MIX = np.array(
    [0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0xD6E8FEB86659FD93],
    dtype=np.uint64,
)
#: Rows per slice of the value fingerprint: a few arrays of this many 8-byte values stay in the
#: processor's cache, and a chunk takes few enough numpy calls that a reader thread running
#: beside it rarely makes it wait for the interpreter lock.
_HASH_SLICE = 1 << 17

Fingerprint = Callable[[dict], np.ndarray]


def value_hash(cols) -> np.ndarray:
    """A 64-bit fingerprint of each row's values (NaN = absent compares equal to NaN).

    splitmix64 finalisers over the IEEE-754 bits of each value column, combined column by
    column; equal values give equal fingerprints, and a collision of unequal rows is as likely as
    that of two random 64-bit numbers. Computed in slices of :data:`_HASH_SLICE` rows, so that
    the intermediate arrays stay in the processor's cache.
    """
    n = len(cols["p_w"])
    columns = []
    for k, col in enumerate(VALUE_COLUMNS):
        x = np.asarray(cols[col], dtype=np.float64)
        const = _constant(x)
        if const is not None:  # a column of one value (often all absent): hash it once
            columns.append((True, _mix_column(np.array([const]), k)))
        else:
            columns.append((False, x))
    out = np.zeros(n, dtype=np.uint64)
    for a in range(0, n, _HASH_SLICE):
        part = out[a : a + _HASH_SLICE]
        for k, (mixed, x) in enumerate(columns):
            h = x if mixed else _mix_column(x[a : a + _HASH_SLICE], k)
            # part = (part ^ h) * _MIX[3] + (k + 1), in place
            np.bitwise_xor(part, h, out=part)
            np.multiply(part, _MIX[3], out=part)
            np.add(part, np.uint64(k + 1), out=part)
    return out


def _constant(x: np.ndarray) -> float | None:
    """The one value of a column holding only that value (NaN for all absent), else None."""
    if not len(x):
        return None
    first = x[0]
    if np.isnan(first):
        return float("nan") if np.isnan(x).all() else None
    if x[-1] != first or (x[:: max(1, len(x) // 64)] != first).any():  # a cheap look first
        return None
    return float(first) if (x == first).all() else None


def _mix_column(x: np.ndarray, k: int) -> np.ndarray:
    """The splitmix64 finaliser of column ``k``'s IEEE-754 bits (one NaN; -0.0 as 0.0)."""
    with np.errstate(over="ignore", invalid="ignore"):
        x = x + 0.0  # a copy, -0.0 as 0.0
        nan = np.isnan(x)
        if nan.any():
            x[nan] = np.nan  # one NaN bit pattern
        x = x.view(np.uint64)
        tmp = np.empty_like(x)
        np.bitwise_xor(x, _MIX[k], out=x)
        for shift, mul in ((30, _MIX[1]), (27, _MIX[2])):
            np.bitwise_xor(x, np.right_shift(x, np.uint64(shift), out=tmp), out=x)
            np.multiply(x, mul, out=x)
        np.bitwise_xor(x, np.right_shift(x, np.uint64(31), out=tmp), out=x)
    return x


class KeyIndex:
    """The (ts, value-hash) keys of one readings partition, as sorted runs.

    Readings of one file usually cover one time span, so each run is sorted and runs rarely
    overlap: a look-up only searches the runs whose span overlaps the chunk.
    """

    def __init__(self) -> None:
        self.runs: list[tuple[int, np.ndarray, np.ndarray]] = []  # (owner, ts, hash)

    def add(self, owner: int, ts: np.ndarray, vh: np.ndarray) -> None:
        if len(ts) and (ts[1:] >= ts[:-1]).all():  # already in time order (the common case)
            self.runs.append((owner, ts, vh))
        elif len(ts):
            order = np.argsort(ts, kind="stable")
            self.runs.append((owner, ts[order], vh[order]))

    def drop(self, owner: int) -> None:
        self.runs = [run for run in self.runs if run[0] != owner]

    def lookup(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each ts: whether the key exists, the stored value hash where it does, and the
        owner of the key (-1: a committed file, else the position of this ingest's file)."""
        found = np.zeros(len(ts), dtype=bool)
        stored = np.zeros(len(ts), dtype=np.uint64)
        owner = np.full(len(ts), -2, dtype=np.int64)
        if not len(ts) or not self.runs:
            return found, stored, owner
        lo, hi = ts.min(), ts.max()
        for run_owner, run_ts, run_vh in self.runs:
            if run_ts[0] > hi or run_ts[-1] < lo:
                continue
            pos = np.searchsorted(run_ts, ts)
            pos_c = np.minimum(pos, len(run_ts) - 1)
            hit = (run_ts[pos_c] == ts) & ~found
            stored[hit] = run_vh[pos_c[hit]]
            owner[hit] = run_owner
            found |= hit
        return found, stored, owner


class KeyIndexes:
    """The key index of each readings partition, built from its files when first needed.

    Parameters
    ----------
    store_root : Path
        The store's folder.
    readings_files : callable
        Returns the readings files (relative to ``store_root``) whose keys are taken: the
        committed ones and those this ingest has finished.
    fingerprint : callable
        The value fingerprint (:func:`value_hash`).
    """

    def __init__(
        self, store_root: Path, readings_files: Callable[[], list[str]], fingerprint: Fingerprint
    ):
        self.store_root = store_root
        self.readings_files = readings_files
        self.fingerprint = fingerprint
        self.indexes: dict[str, KeyIndex] = {}

    def get(self, part: str) -> KeyIndex:
        """The keys of one partition (``readings/system_id=.../year=...``).

        At most :data:`CACHED_PARTITIONS` indexes are kept in memory between files (files come
        sorted by path, so usually by system); an evicted one is rebuilt from its files.
        """
        index = self.indexes.pop(part, None)
        if index is None:
            index = KeyIndex()
            for rel in (r for r in self.readings_files() if r.startswith(part + "/")):
                table = pq.read_table(self.store_root / rel, columns=["ts", *VALUE_COLUMNS])
                cols = {c: table[c].to_numpy() for c in VALUE_COLUMNS}
                ts = table["ts"].cast(pa.int64()).to_numpy()
                index.add(-1, ts, self.fingerprint(cols))
        self.indexes[part] = index  # most recently used last
        return index

    def evict(self) -> None:
        """Between files: keep only the most recently used partition indexes."""
        while len(self.indexes) > CACHED_PARTITIONS:
            del self.indexes[next(iter(self.indexes))]

    def drop(self, owner: int) -> None:
        """Forget the keys a file added (its results are discarded)."""
        for index in self.indexes.values():
            index.drop(owner)


@dataclass
class FileKeys:
    """What de-duplication decided for the rows of one raw file."""

    owner: int  # the file's position in path order
    accepted: int = 0
    duplicate: int = 0
    # exact duplicates of rows of this same file (not of another file's or an earlier ingest's)
    duplicate_own: int = 0
    own_example: int | None = None  # the line of the first of them
    conflicting: int = 0
    systems: set[str] = field(default_factory=set)
    accepted_by: dict[str, int] = field(default_factory=dict)  # readings per system
    # readings file -> offsets (in the file) of rows that de-duplication rejected
    drops: dict[str, list[np.ndarray]] = field(default_factory=dict)
    duplicates: list[pd.DataFrame] = field(default_factory=list)
    # (row, system) -> reason, raw text filled in later (a wide line holds several systems)
    conflict_rows: dict[tuple[int, str], str] = field(default_factory=dict)
    # readings files -> (system, file offsets, stamps, source rows) of rows taken as exact
    # duplicates by their value fingerprint: their values are compared before they are dropped
    dup_checks: dict[str, list] = field(default_factory=dict)

    def add(self, indexes: KeyIndexes, part: dict) -> None:
        """De-duplicate the rows of one written partition piece (see ``PartWriter.add``):
        ``sid``, ``year``, ``rel`` (its readings file), ``offset`` (of its first row in that
        file), ``ts``, ``vh`` (fingerprints) and ``source_row``, in file order."""
        sid = part["sid"]
        index = indexes.get(partition_dir(sid, part["year"]))
        ts, vh = part["ts"], part["vh"]
        # first within the chunk, in row order
        if len(ts) < 2 or (ts[1:] > ts[:-1]).all():  # strictly increasing: the common case
            order = None
            first = np.ones(len(ts), dtype=bool)
            ts_s, vh_s = ts, vh
        else:
            order = np.argsort(ts, kind="stable")
            ts_s, vh_s = ts[order], vh[order]
            first = np.ones(len(ts_s), dtype=bool)
            first[1:] = ts_s[1:] != ts_s[:-1]
        found, stored, owner = index.lookup(ts_s)
        if order is None and not found.any():  # nothing to de-duplicate
            accept_rows = None
        else:
            if order is None:
                order = np.arange(len(ts))
            group_start = np.maximum.accumulate(np.where(first, np.arange(len(ts_s)), 0))
            dup_in = ~first & (vh_s == vh_s[group_start])
            conflict_in = ~first & ~dup_in
            dup_idx = found & (stored == vh_s) & first
            conflict_idx = found & (stored != vh_s) & first
            accept = first & ~found
            rows = part["source_row"][order]
            duplicate = dup_in | dup_idx
            conflict = conflict_in | conflict_idx
            own = dup_in | (dup_idx & (owner == self.owner))
            if own.any():
                self.duplicate_own += int(own.sum())
                first_own = int(rows[own].min())
                if self.own_example is None or first_own < self.own_example:
                    self.own_example = first_own
            if duplicate.any():
                self.duplicates.append(
                    pd.DataFrame(
                        {
                            "system_id": sid,
                            "ts": ts_s[duplicate],
                            "source_row": rows[duplicate],
                        }
                    )
                )
                self.duplicate += int(duplicate.sum())
                self.dup_checks.setdefault(part["rel"], []).append(
                    (sid, part["offset"] + order[duplicate], ts_s[duplicate], rows[duplicate])
                )
            if conflict.any():
                first_row = rows[group_start]
                for i in np.flatnonzero(conflict):
                    when = pd.Timestamp(int(ts_s[i]), unit="us", tz="UTC").isoformat()
                    if conflict_in[i]:
                        reason = (
                            f"conflicting reading: row {first_row[i]} has other values for "
                            f"system {sid!r} at {when}"
                        )
                    else:
                        reason = (
                            f"conflicting reading: the store already holds other values for "
                            f"system {sid!r} at {when}"
                        )
                    self.conflict_rows[(int(rows[i]), sid)] = reason
                self.conflicting += int(conflict.sum())
            accept_rows = np.sort(order[accept])  # back to file order
            drop = np.ones(len(ts), dtype=bool)
            drop[accept_rows] = False
            self.drops.setdefault(part["rel"], []).append(part["offset"] + np.flatnonzero(drop))
            if not len(accept_rows):
                return
        if accept_rows is not None:
            ts, vh = ts[accept_rows], vh[accept_rows]
        index.add(self.owner, ts, vh)
        self.accepted += len(ts)
        self.accepted_by[sid] = self.accepted_by.get(sid, 0) + len(ts)
        self.systems.add(sid)

    def verify_duplicates(
        self, rel: str, table: pa.Table, keep: np.ndarray, sources: list[Path]
    ) -> None:
        """Compare the values of rows taken as exact duplicates with those of the readings they
        repeat; a row whose values differ (two values with the same 64-bit fingerprint) becomes
        a conflicting reading.

        Parameters
        ----------
        rel : str
            The readings file (relative to the store) holding the rows.
        table : pyarrow.Table
            Its content as written; ``keep`` marks the rows de-duplication accepted.
        sources : list of Path
            The other readings files of its partition (committed, or finished by this ingest).
        """
        import pyarrow.compute as pc

        checks = self.dup_checks.pop(rel)
        offsets = np.concatenate([c[1] for c in checks])
        stamps = np.concatenate([c[2] for c in checks])
        rows = np.concatenate([c[3] for c in checks])
        sid = checks[0][0]
        mine = {c: table[c].to_numpy(zero_copy_only=False)[offsets] for c in VALUE_COLUMNS}
        wanted = pa.array(np.unique(stamps), pa.int64())
        winners: dict[int, tuple] = {}
        frames = [table.filter(pa.array(keep))] if keep.any() else []
        frames += [pq.read_table(f, columns=["ts", *VALUE_COLUMNS]) for f in sources]
        for frame in frames:
            ts = frame["ts"].cast(pa.int64())
            sel = frame.filter(pc.is_in(ts, value_set=wanted))
            if not sel.num_rows:
                continue
            sel_ts = sel["ts"].cast(pa.int64()).to_numpy()
            vals = [sel[c].to_numpy(zero_copy_only=False).astype(np.float64) for c in VALUE_COLUMNS]
            for i, t in enumerate(sel_ts):
                winners.setdefault(int(t), tuple(v[i] for v in vals))
        bad = []
        for i, t in enumerate(stamps):
            theirs = winners.get(int(t))
            if theirs is None:
                continue
            for col, other in zip(VALUE_COLUMNS, theirs):
                a = float(mine[col][i]) if mine[col][i] is not None else np.nan
                if not (a == other or (np.isnan(a) and np.isnan(other))):
                    bad.append(i)
                    break
        if not bad:
            return
        bad_rows = {int(rows[i]) for i in bad}
        for i in bad:
            when = pd.Timestamp(int(stamps[i]), unit="us", tz="UTC").isoformat()
            self.conflict_rows[(int(rows[i]), sid)] = (
                f"conflicting reading: other values for system {sid!r} at {when} are already "
                "accepted"
            )
        self.duplicates = [
            d[~d["source_row"].isin(bad_rows) | (d["system_id"] != sid)] for d in self.duplicates
        ]
        self.duplicate -= len(bad_rows)
        self.duplicate_own = min(self.duplicate_own, self.duplicate)
        self.conflicting += len(bad_rows)
