"""Time zones: the zone of naive stamps, the DST rules, pairing of repeated wall times."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.errors import IngestError
from mpvbench.ingest._types import Chunk
from mpvbench.ingest.readers._frames import empty_readings, make_rejects


def resolve_tz(ctx: Any, system_id: str | None, *, default: str | None = None) -> str | None:
    """Zone for naive/local stamps: ``ctx.tz``, else the system's ``timezone``, else ``default``."""
    if ctx.tz:
        return str(ctx.tz)
    entry = ctx.systems.get(system_id) if system_id is not None else None
    if entry and entry.get("timezone"):
        return str(entry["timezone"])
    if ctx.options and ctx.options.get("timezone"):
        return str(ctx.options["timezone"])
    return default


class DstPairing:
    """Pairs the repeated wall times of the autumn DST change across a whole file.

    A wall time of the fall-back hour read once so far (first occurrence) is held back by the
    :class:`ChunkBuilder` as *pending* until a later chunk of the file repeats it (then it is a
    reading, in summer time, in that later chunk) or the file ends (then it is a reject: occurs
    once). Readers create one per file and yield :meth:`final_chunk` at the end.
    """

    def __init__(self) -> None:
        self.seen: dict[tuple[str, Any], int] = {}
        self.pending: np.ndarray | None = None  # mask over the rows of the last localize call
        self.reason_of: dict[int, str] = {}  # row of the last localize call -> reason if alone
        self.held: dict[tuple[str, Any], list[dict]] = {}  # key -> deferred rows
        self.released: list[dict] = []

    def begin(self) -> None:
        """Start a chunk."""
        self.pending = None
        self.reason_of = {}

    def release(self, keys: Sequence[tuple[str, Any]]) -> None:
        for k in keys:
            self.released.extend(self.held.pop(k, []))

    def final_chunk(self) -> Chunk | None:
        """The rows still pending at the end of the file, as rejects (occur once)."""
        rows = [r for rs in self.held.values() for r in rs]
        self.held = {}
        if not rows:
            return None
        rows.sort(key=lambda r: r["source_row"])
        rejects = make_rejects(
            [r["source_row"] for r in rows],
            [r["raw"] for r in rows],
            [r["reason"] for r in rows],
            [r["system_id"] for r in rows],
        )
        return Chunk(readings=empty_readings(), rejects=rejects, rows_read=len(rows))


def localize(
    naive: pd.Series,
    tz: str,
    order: np.ndarray | pd.Series | None = None,
    *,
    groups: np.ndarray | pd.Series | None = None,
    pairing: DstPairing | None = None,
) -> tuple[pd.Series, np.ndarray, list[str | None]]:
    """Turn wall-clock stamps of zone ``tz`` into UTC, applying the DST rules of mpvbench.

    Parameters
    ----------
    naive : pandas.Series
        datetime64[ns] wall-clock stamps (NaT allowed: passed through, not rejected here).
    tz : str
        IANA zone (``Europe/Berlin``) or fixed offset zone (``Etc/GMT-1`` = UTC+01:00).
    order : array-like of int, optional
        File order of the rows (e.g. their line numbers); default: the order of ``naive``.
    groups : array-like, optional
        Rows of different groups (systems, devices) are treated independently for ambiguity.
    pairing : DstPairing, optional
        State of the whole file: occurrences of ambiguous wall times in earlier chunks. With it,
        a first occurrence not yet repeated is *pending* (``pairing.pending`` marks it; its
        ``ts`` is the summer-time reading) instead of rejected, until a later chunk repeats it
        or the file ends.

    Returns
    -------
    ts : pandas.Series
        datetime64[ns, UTC], NaT for rejected rows.
    reject : numpy.ndarray
        Mask of rows whose local time does not exist or is ambiguous.
    reasons : list of str or None

    Notes
    -----
    * A local time in the spring-forward gap does not exist: rejected.
    * A local time in the fall-back hour is ambiguous. When the same wall time occurs at least
      twice (within the same group; within these rows, or with ``pairing`` within the whole
      file), the first occurrence in file order
      is read as daylight-saving (summer) time and the later ones as standard time. A wall time
      that occurs once is rejected as ambiguous.
    """
    naive = pd.Series(naive).reset_index(drop=True).astype("datetime64[ns]")
    n = len(naive)
    if pairing is not None:
        pairing.pending, pairing.reason_of = np.zeros(n, dtype=bool), {}
    try:
        loc_dst = naive.dt.tz_localize(tz, ambiguous=np.ones(n, dtype=bool), nonexistent="NaT")
    except Exception as exc:  # unknown zone name
        raise IngestError(f"unknown time zone {tz!r}: {exc}") from exc
    present = naive.notna().to_numpy()
    nonexistent = loc_dst.isna().to_numpy() & present
    loc_std = naive.dt.tz_localize(tz, ambiguous=np.zeros(n, dtype=bool), nonexistent="NaT")
    ambiguous = (loc_dst != loc_std).to_numpy() & present & ~nonexistent
    is_dst = np.ones(n, dtype=bool)
    reject = nonexistent.copy()
    reasons: list[str | None] = [None] * n
    for i in np.flatnonzero(nonexistent):
        reasons[i] = f"time {naive.iloc[i]} does not exist in {tz} (daylight-saving gap)"
    if ambiguous.any():
        idx = np.flatnonzero(ambiguous)
        frame = pd.DataFrame(
            {
                "pos": idx,
                "wall": naive.to_numpy()[idx],
                "order": (np.asarray(order)[idx] if order is not None else idx),
                "group": (np.asarray(groups, dtype=object)[idx] if groups is not None else ""),
            }
        )
        frame["group"] = frame["group"].astype(str)
        frame = frame.sort_values(["group", "wall", "order"], kind="stable")
        keys = frame[["group", "wall"]]
        rank = frame.groupby(["group", "wall"], sort=False).cumcount().to_numpy()
        count = keys.groupby(["group", "wall"], sort=False)["wall"].transform("size").to_numpy()
        pos = frame["pos"].to_numpy()
        if pairing is not None:
            key_list = list(zip(frame["group"], frame["wall"]))
            prior = np.array([pairing.seen.get(k, 0) for k in key_list], dtype=np.int64)
            for k in dict.fromkeys(key_list):
                pairing.seen[k] = pairing.seen.get(k, 0) + int(count[key_list.index(k)])
            later = (rank + prior) > 0
            pairing.release([k for k, lt, r in zip(key_list, later, rank) if lt and r == 0])
            first_alone = ~later & (count == 1)
            pending = np.zeros(n, dtype=bool)
            pending[pos[first_alone]] = True
            pairing.pending = pending
            for i, k in zip(pos[first_alone], [kk for kk, a in zip(key_list, first_alone) if a]):
                pairing.reason_of[int(i)] = (
                    f"ambiguous local time {naive.iloc[i]} in {tz} (occurs once, cannot tell DST)",
                    tuple(k),
                )
            is_dst[pos[later]] = False
            ts = naive.dt.tz_localize(tz, ambiguous=is_dst, nonexistent="NaT").dt.tz_convert("UTC")
            ts = ts.astype("datetime64[ns, UTC]")
            ts[reject] = pd.NaT
            return ts, reject, reasons
        single = pos[count == 1]
        reject[single] = True
        for i in single:
            reasons[i] = (
                f"ambiguous local time {naive.iloc[i]} in {tz} (occurs once, cannot tell DST)"
            )
        later = pos[(count > 1) & (rank > 0)]
        is_dst[later] = False
    ts = naive.dt.tz_localize(tz, ambiguous=is_dst, nonexistent="NaT").dt.tz_convert("UTC")
    ts = ts.astype("datetime64[ns, UTC]")
    ts[reject] = pd.NaT
    return ts, reject, reasons


def localize_rows(
    aware: pd.Series,
    naive: pd.Series,
    system_id: np.ndarray,
    ctx: Any,
    path: Path,
    *,
    order: np.ndarray,
    default_tz: str | None = None,
    what: str = "local time stamps",
    pairing: DstPairing | None = None,
) -> tuple[pd.Series, np.ndarray, list[str | None]]:
    """UTC stamps for rows with aware stamps (as is) or naive ones (localised per system zone).

    With ``pairing`` (one per file), ``pairing.pending`` afterwards marks the rows whose
    ambiguous wall time is not yet repeated (see :class:`DstPairing`).

    Raises
    ------
    IngestError
        When naive stamps occur and no zone is known (``--tz``, systems.toml, or a default).
    """
    ts = aware.reset_index(drop=True).astype("datetime64[ns, UTC]")
    n = len(ts)
    bad = np.zeros(n, dtype=bool)
    reasons: list[str | None] = [None] * n
    naive = naive.reset_index(drop=True)
    need = naive.notna().to_numpy()
    pending = np.zeros(n, dtype=bool)
    alone: dict[int, str] = {}
    if pairing is not None:
        pairing.pending, pairing.reason_of = pending, alone
    if not need.any():
        return ts, bad, reasons
    sids = pd.Series(system_id, dtype=object).fillna("")
    for sid in pd.unique(sids[need]):
        rows = np.flatnonzero(need & (sids == sid).to_numpy())
        tz = resolve_tz(ctx, sid or None, default=default_tz)
        if tz is None:
            raise IngestError(
                f"{path}: {what} need a time zone for system '{sid or '?'}': pass --tz or set "
                "'timezone' for the system or its site in systems.toml"
            )
        loc, rej, rs = localize(
            naive.iloc[rows],
            tz,
            order=np.asarray(order)[rows],
            groups=np.full(len(rows), sid, dtype=object),
            pairing=pairing,
        )
        if pairing is not None and pairing.pending is not None:
            pending[rows[pairing.pending]] = True
            for j, why in pairing.reason_of.items():
                alone[int(rows[j])] = why
        vals = ts.dt.tz_localize(None).to_numpy()
        vals[rows] = loc.dt.tz_localize(None).to_numpy()
        ts = pd.Series(vals).dt.tz_localize("UTC")
        bad[rows] = rej
        for j, i in enumerate(rows):
            if rs[j] is not None:
                reasons[i] = rs[j]
    if pairing is not None:
        pairing.pending, pairing.reason_of = pending, alone
    return ts, bad, reasons
