"""Frames: the readings and rejects frames handed to the pipeline."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from mpvbench._schema import READER_COLUMNS


def empty_readings() -> pd.DataFrame:
    """A readings frame with no rows and the reader columns' dtypes."""
    return make_readings(
        system_id=np.array([], dtype=object),
        ts=pd.Series([], dtype="datetime64[ns, UTC]"),
        p_w=np.array([], dtype=np.float64),
        source_row=np.array([], dtype=np.int64),
    )


def empty_rejects() -> pd.DataFrame:
    """A rejects frame with no rows (a copy of one built once: building a frame costs more)."""
    return _EMPTY_REJECTS.copy()


def make_readings(
    *,
    system_id: Any,
    ts: Any,
    p_w: Any,
    source_row: Any,
    e_wh: Any = None,
    temp_c: Any = None,
    interval_s: Any = None,
    n_samples: Any = None,
) -> pd.DataFrame:
    """Assemble a readings frame in ``READER_COLUMNS`` order with the contract's dtypes, and
    ``n_samples`` last where it is given (readers of polled devices)."""
    p = np.asarray(p_w, dtype=np.float64)
    n = len(p)

    def _col(v: Any) -> np.ndarray:
        if v is None:
            return np.full(n, np.nan)
        if np.isscalar(v):
            return np.full(n, float(v))
        return np.asarray(v, dtype=np.float64)

    if isinstance(system_id, pd.Categorical):  # one code per row, no string per row
        sid = system_id
    else:
        sid = np.asarray(system_id, dtype=object)
        if sid.ndim == 0:
            sid = np.full(n, sid.item(), dtype=object)
    if isinstance(ts, pd.Series) and str(ts.dtype) == "datetime64[ns, UTC]":
        ts_col = ts.reset_index(drop=True)
    elif isinstance(ts, pd.DatetimeIndex) and str(ts.dtype) == "datetime64[ns, UTC]":
        ts_col = pd.Series(ts, copy=False)
    elif n:
        ts_col = pd.Series(pd.DatetimeIndex(ts).tz_convert("UTC"), dtype="datetime64[ns, UTC]")
    else:
        ts_col = pd.Series([], dtype="datetime64[ns, UTC]")
    cols = {
        "system_id": pd.Series(sid, dtype=None if isinstance(sid, pd.Categorical) else object),
        "ts": ts_col,
        "p_w": p,
        "e_wh": _col(e_wh),
        "temp_c": _col(temp_c),
        "interval_s": _col(interval_s),
        "source_row": np.asarray(source_row, dtype=np.int64),
    }
    if n_samples is not None:
        cols["n_samples"] = _col(n_samples)
    # Built in READER_COLUMNS order, without a reindexing copy.
    return pd.DataFrame(
        {c: cols[c] for c in [*READER_COLUMNS, "n_samples"] if c in cols}, copy=False
    )


def make_rejects(source_row: Any, raw: Any, reason: Any, system_id: Any) -> pd.DataFrame:
    """Assemble a rejects frame (``source_row`` int64, ``raw``, ``reason``, ``system_id``)."""
    return pd.DataFrame(
        {
            "source_row": np.asarray(source_row, dtype=np.int64),
            "raw": pd.Series(list(raw), dtype=object),
            "reason": pd.Series(list(reason), dtype=object),
            "system_id": pd.Series(list(system_id), dtype=object),
        }
    )


def combine_reasons(
    *pairs: tuple[np.ndarray, list[str | None]],
) -> tuple[np.ndarray, list[str | None]]:
    """Combine several (mask, reasons) pairs: the first reason of a row wins."""
    n = len(pairs[0][0])
    bad = np.zeros(n, dtype=bool)
    reasons: list[str | None] = [None] * n
    for mask, rs in pairs:
        for i in np.flatnonzero(mask & ~bad):
            reasons[i] = rs[i]
        bad |= mask
    return bad, reasons


_EMPTY_REJECTS = make_rejects([], [], [], [])
