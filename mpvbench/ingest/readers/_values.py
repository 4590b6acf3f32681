"""Values: numbers, NaN/inf text, epoch and ISO-8601 stamps, VARIABLE_MAP look-ups."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

_NONFINITE = re.compile(r"^\s*[+-]?(nan|inf|infinity)\s*$", re.IGNORECASE)


def nonfinite_text(values: pd.Series) -> np.ndarray:
    """Mask of strings that spell NaN or infinity (rejected, not read as numbers)."""
    s = values.astype("string")
    return s.str.match(_NONFINITE.pattern, case=False).fillna(False).to_numpy(dtype=bool)


def to_float(
    values: pd.Series, field: str, *, required: bool = True, decimal: str = "."
) -> tuple[np.ndarray, np.ndarray, list[str | None]]:
    """Parse text to float64 [unit of the field], vectorised.

    Returns
    -------
    value : numpy.ndarray
        float64, NaN where empty or bad.
    bad : numpy.ndarray
        bool mask of rows to reject (non-numeric, NaN/inf text, or empty when ``required``).
    reasons : list of str or None
        Reason per row (``None`` where the value is fine).
    """
    if isinstance(values, (pa.Array, pa.ChunkedArray)):
        if pa.types.is_floating(values.type) or pa.types.is_integer(values.type):
            values = pd.Series(values.to_numpy(zero_copy_only=False), dtype=np.float64)
        elif decimal == ".":
            fast = _try_cast(values, pa.float64())
            if fast is None:
                values = pd.Series(values.to_pandas(), dtype=object)
            else:
                v = np.asarray(fast.to_numpy(zero_copy_only=False), dtype=np.float64)
                if np.isfinite(v).all():
                    return v, np.zeros(len(v), dtype=bool), [None] * len(v)
                values = pd.Series(values.to_pandas(), dtype=object)
        else:
            values = pd.Series(values.to_pandas(), dtype=object)
    if values.dtype.kind in "fiu":
        value = values.to_numpy(dtype=np.float64)
        finite = np.isfinite(value)
        empty = np.isnan(value)
        bad = ~finite & ~empty if not required else ~finite
        reasons: list[str | None] = [None] * len(value)
        for i in np.flatnonzero(bad):
            v = value[i]
            reasons[i] = (
                f"field '{field}': empty or missing"
                if np.isnan(v)
                else f"field '{field}': '{v}' is not finite"
            )
        return np.where(finite, value, np.nan), bad, reasons
    s = values.astype("string").str.strip()
    if decimal != ".":
        s = s.str.replace(".", "", regex=False).str.replace(decimal, ".", regex=False)
    empty = (s.isna() | (s == "")).to_numpy(dtype=bool)
    num = pd.to_numeric(s.where(~pd.Series(empty, index=s.index)), errors="coerce")
    value = num.to_numpy(dtype=np.float64, na_value=np.nan)
    nonfinite = nonfinite_text(s)
    unparsed = np.isnan(value) & ~empty
    bad = unparsed | nonfinite
    if required:
        bad = bad | empty
    value = np.where(bad, np.nan, value)
    reasons = [None] * len(value)
    raw = values.to_numpy(dtype=object)
    for i in np.flatnonzero(bad):
        if empty[i]:
            reasons[i] = f"field '{field}': empty or missing"
        elif nonfinite[i]:
            reasons[i] = f"field '{field}': '{raw[i]}' is not a finite number"
        else:
            reasons[i] = f"field '{field}': '{raw[i]}' is not a number"
    return value, bad, reasons


#: Unix epoch stamps: the unit is told by the magnitude of the number [s]: below 1e11 seconds
#: (up to year 5138), below 1e14 milliseconds (Node-RED, JavaScript ``Date.now()``), below 1e17
#: microseconds; larger values are rejected. Fractions are rounded to the microsecond.
EPOCH_UNITS = ((1e11, 1e9, "s"), (1e14, 1e6, "ms"), (1e17, 1e3, "us"))


#: The largest epoch [ns] taken: a margin below 2**63 (2262-04-11), so that the rounding of the
#: fraction cannot overflow either.
_MAX_EPOCH_NS = 9.2e18


def epoch_to_utc(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unix epoch numbers in s, ms or us (told by magnitude, :data:`EPOCH_UNITS`) to UTC.

    Returns
    -------
    ts : numpy.ndarray
        datetime64[ns] (UTC, naive form), NaT where bad.
    bad : numpy.ndarray
        Mask of values that are not finite, too large for any of the units, or beyond the
        range of nanosecond stamps (before 1678 or after 2261).
    """
    v = np.asarray(values, dtype=np.float64)
    mag = np.abs(v)
    factor = np.zeros(len(v), dtype=np.int64)
    for limit, f, _unit in reversed(EPOCH_UNITS):
        factor[mag < limit] = int(f)
    # nanoseconds must fit int64 (years 1678-2261): beyond, the product wraps around silently
    with np.errstate(invalid="ignore", over="ignore"):
        ok = np.isfinite(v) & (factor > 0) & (mag * factor < _MAX_EPOCH_NS)
    vv = np.where(ok, v, 0.0)
    whole = np.floor(vv)
    # integer part exactly, fraction rounded to the microsecond (the store's resolution; a
    # float64 epoch in seconds holds no more: 1714557600.1 is 1714557600.09999990...)
    frac_us = np.round((vv - whole) * (factor // 1000)).astype(np.int64)
    ns = whole.astype(np.int64) * factor + frac_us * 1000
    out = ns.view("datetime64[ns]").copy()
    out[~ok] = np.datetime64("NaT")
    return out, ~ok


_OFFSET_RE = r"(?:[zZ]|[+-]\d\d(?::?\d\d)?)$"
_EPOCH_RE = r"^[+-]?\d+(?:\.\d*)?(?:[eE][+-]?\d+)?$"


def _try_cast(values: pa.Array, typ: pa.DataType) -> pa.Array | None:
    """``pc.cast`` or None when it fails (probing a small slice first: failing casts are slow)."""
    try:
        pc.cast(values.slice(0, 64), typ)
        return pc.cast(values, typ)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None


def _fast_times(
    values: pa.Array, field: str, fmt: str | None, index: pd.RangeIndex
) -> tuple[pd.Series, pd.Series, np.ndarray, list[str | None]] | None:
    """Vectorised parse when every non-null stamp has the same form; None if not."""
    n = len(values)
    null = values.is_null().to_numpy(zero_copy_only=False)
    reasons: list[str | None] = [None] * n
    for i in np.flatnonzero(null):
        reasons[i] = f"field '{field}': empty or missing"
    aware = pd.Series(pd.NaT, index=index, dtype="datetime64[ns, UTC]")
    naive = pd.Series(pd.NaT, index=index, dtype="datetime64[ns]")
    if fmt is None:
        ep_arr = _try_cast(values, pa.float64())
        if ep_arr is not None:
            ep = np.asarray(ep_arr.to_numpy(zero_copy_only=False), dtype=np.float64)
            vals, bad_ep = epoch_to_utc(np.where(null, 0.0, ep))
            if not (bad_ep & ~null).any():
                vals[null] = np.datetime64("NaT")
                aware = pd.Series(vals, index=index).dt.tz_localize("UTC")
                return aware, naive, null.copy(), reasons
        for typ in (pa.timestamp("ns", "UTC"), pa.timestamp("ns")):
            cast = _try_cast(values, typ)
            if cast is None:
                continue
            vals = cast.cast(pa.int64()).fill_null(np.iinfo(np.int64).min).to_numpy()
            series = pd.Series(vals.view("datetime64[ns]"), index=index)
            if typ.tz:
                return series.dt.tz_localize("UTC"), naive, null.copy(), reasons
            return aware, series, null.copy(), reasons
    return None


def parse_time_strings(
    values: pd.Series, field: str, *, fmt: str | None = None
) -> tuple[pd.Series, pd.Series, np.ndarray, list[str | None]]:
    """Parse stamps that are ISO-8601 (with or without offset), unix epoch seconds, or ``fmt``.

    Returns
    -------
    aware : pandas.Series
        datetime64[ns, UTC]; NaT where the stamp is naive or bad.
    naive : pandas.Series
        datetime64[ns] wall-clock time for naive stamps (to be localised), NaT elsewhere.
    bad : numpy.ndarray
        Mask of unparseable or empty stamps.
    reasons : list of str or None
    """
    n = len(values)
    index = pd.RangeIndex(n)
    aware = pd.Series(pd.NaT, index=index, dtype="datetime64[ns, UTC]")
    naive = pd.Series(pd.NaT, index=index, dtype="datetime64[ns]")
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if isinstance(values, pa.Array):
        if pa.types.is_string(values.type) or pa.types.is_large_string(values.type):
            fast = _fast_times(values, field, fmt, index) if n else None
            if fast is not None:
                return fast
            values = pd.Series(values.to_pandas(), dtype=object)
        else:
            values = pd.Series(values.to_numpy(zero_copy_only=False))
    if values.dtype.kind in "fiu":
        v = values.to_numpy(dtype=np.float64)
        vals, bad = epoch_to_utc(v)
        aware = pd.Series(vals, index=index).dt.tz_localize("UTC")
        reasons = [None if not b else f"field '{field}': empty or not a time" for b in bad]
        return aware, naive, bad, reasons
    s = values.astype("string").str.strip().reset_index(drop=True)
    empty = (s.isna() | (s == "")).to_numpy(dtype=bool)
    filled = s.fillna("")
    if fmt:
        has_offset = np.zeros(n, dtype=bool)
        if "%z" in fmt or "%Z" in fmt:
            parsed = pd.to_datetime(filled, format=fmt, errors="coerce", utc=True)
            aware = parsed.astype("datetime64[ns, UTC]")
        else:
            naive = pd.to_datetime(filled, format=fmt, errors="coerce").astype("datetime64[ns]")
        ok = (aware.notna() | naive.notna()).to_numpy()
    else:
        is_epoch = filled.str.match(_EPOCH_RE).fillna(False).to_numpy(dtype=bool)
        has_offset = filled.str.contains(_OFFSET_RE, regex=True).fillna(False).to_numpy(dtype=bool)
        has_offset &= ~is_epoch
        aw = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")  # UTC, naive form
        nv = np.full(n, np.datetime64("NaT"), dtype="datetime64[ns]")
        if is_epoch.any():
            ep = pd.to_numeric(filled[is_epoch], errors="coerce").to_numpy(dtype=np.float64)
            aw[is_epoch] = epoch_to_utc(ep)[0]
        if has_offset.any():
            parsed = pd.to_datetime(filled[has_offset], format="ISO8601", errors="coerce", utc=True)
            aw[has_offset] = (
                pd.DatetimeIndex(parsed)
                .tz_convert("UTC")
                .tz_localize(None)
                .to_numpy("datetime64[ns]")
            )
        rest = ~has_offset & ~is_epoch & ~empty
        if rest.any():
            nv[rest] = _naive_iso(filled[rest])
        aware = pd.Series(aw, index=index).dt.tz_localize("UTC")
        naive = pd.Series(nv, index=index)
        ok = (aware.notna() | naive.notna()).to_numpy()
    bad = ~ok
    raw = values.to_numpy(dtype=object)
    reasons = [None] * n
    for i in np.flatnonzero(bad):
        if empty[i]:
            reasons[i] = f"field '{field}': empty or missing"
        else:
            reasons[i] = f"field '{field}': '{raw[i]}' is not a time"
    return aware, naive, bad, reasons


#: A time followed by a UTC offset that does not end the text (two stamps run together).
_INNER_OFFSET_RE = r"\d\d:\d\d(?::\d\d(?:\.\d*)?)?(?:[zZ]|[+-]\d\d(?::?\d\d)?)."


def _naive_iso(text: pd.Series) -> np.ndarray:
    """ISO-8601 stamps without a trailing offset as datetime64[ns] wall-clock times, NaT where
    one does not parse. Total: a text with an offset inside it (two cells run together, as
    ``1900-01-01T00:00:00Z2024-03-31 10:45:00``) is not a time; pandas would read it as an
    aware time, and every stamp after it in the batch as UTC too."""
    import warnings

    out = np.full(len(text), np.datetime64("NaT"), dtype="datetime64[ns]")
    inner = text.str.contains(_INNER_OFFSET_RE, regex=True).fillna(False).to_numpy(dtype=bool)
    take = ~inner
    if not take.any():
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pandas' FutureWarning about mixed time zones
        parsed = pd.to_datetime(text[take], format="ISO8601", errors="coerce")
        if isinstance(parsed.dtype, pd.DatetimeTZDtype):
            values = parsed.dt.tz_convert("UTC").dt.tz_localize(None).to_numpy("datetime64[ns]")
        elif parsed.dtype.kind == "M":
            values = parsed.to_numpy(dtype="datetime64[ns]")
        else:  # still mixed: one stamp at a time, naive ones only
            values = np.full(len(parsed), np.datetime64("NaT"), dtype="datetime64[ns]")
            for i, x in enumerate(text[take]):
                one = pd.to_datetime(x, format="ISO8601", errors="coerce")
                if isinstance(one, pd.Timestamp) and one.tzinfo is None:
                    values[i] = one.to_datetime64()
    out[take] = values
    return out


def field_of(variable_map: Mapping[str, Any], column: str) -> tuple[str, float]:
    """``(vendor field, factor to the column's unit)`` of ``column`` in a reader's VARIABLE_MAP.

    A reader's ``VARIABLE_MAP`` is ``{vendor field: (mpvbench column, factor)}``: it names the
    fields the reader reads and the unit conversion it applies (``column = factor * field``).
    """
    for field, (col, factor) in variable_map.items():
        if col == column:
            return field, float(factor)
    raise KeyError(f"no field for column {column!r} in the reader's VARIABLE_MAP")
