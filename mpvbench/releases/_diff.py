"""What changed between two stores (e.g. two releases ingested side by side).

The comparison runs per system and calendar month (UTC) on the readings' values
(``p_w``, ``e_wh``, ``temp_c``, keyed by ``ts``). A digest of every month is computed in each
store first; only months whose digests differ are read row by row. Each month is classed as

* ``added`` / ``removed``: present in one store only;
* ``changed``: present in both, with rows added or removed, values revised, or rows shifted in
  time (the values of one store reappear a constant number of intervals later or earlier in the
  other, which revised time stamps produce).

The systems table is compared column by column. Both stores are only read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.errors import StoreError

__all__ = ["StoreDiff", "diff_stores", "compare_month", "VALUE_COLUMNS"]

#: Reading columns whose values are compared.
VALUE_COLUMNS = ("p_w", "e_wh", "temp_c")
#: Values closer than this are equal [W, Wh, degC]: far below the 0.01 W resolution of the files.
TOLERANCE = 1e-9
#: Largest time shift looked for, in intervals of the month's median spacing (96 = one day at 15 min).
MAX_SHIFT_STEPS = 96
#: Share of the revised non-zero power values that one shift must explain to call a month shifted.
SHIFT_SHARE = 0.9

_MONTH_COLUMNS = [
    "system_id",
    "month",
    "change",
    "rows_a",
    "rows_b",
    "rows_added",
    "rows_removed",
    "revised_p_w",
    "revised_e_wh",
    "revised_temp_c",
    "max_abs_delta_p_w",
    "shift_s",
    "shifted_rows",
]


@dataclass
class StoreDiff:
    """Result of :func:`diff_stores`.

    Attributes
    ----------
    store_a, store_b : str
        The two stores (paths).
    systems_added, systems_removed : list of str
        Systems only in B, only in A.
    system_changes : list of dict
        ``{"system_id", "column", "a", "b"}`` for every metadata value that differs.
    months : pandas.DataFrame
        One row per system and month that differs (columns: ``system_id``, ``month``
        (``YYYY-MM``, UTC), ``change`` (added|removed|changed), ``rows_a``, ``rows_b``,
        ``rows_added``, ``rows_removed``, ``revised_p_w``, ``revised_e_wh``, ``revised_temp_c``,
        ``max_abs_delta_p_w`` [W], ``shift_s`` (time shift of B against A [s], null if none),
        ``shifted_rows``).
    months_compared : int
        System-months present in both stores.
    """

    store_a: str
    store_b: str
    systems_added: list[str] = field(default_factory=list)
    systems_removed: list[str] = field(default_factory=list)
    system_changes: list[dict[str, Any]] = field(default_factory=list)
    months: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=_MONTH_COLUMNS))
    months_compared: int = 0

    @property
    def identical(self) -> bool:
        return not (
            self.systems_added or self.systems_removed or self.system_changes or len(self.months)
        )

    def to_dict(self) -> dict[str, Any]:
        months = self.months.astype(object).where(self.months.notna(), None)
        return {
            "store_a": self.store_a,
            "store_b": self.store_b,
            "identical": self.identical,
            "systems_added": self.systems_added,
            "systems_removed": self.systems_removed,
            "system_changes": self.system_changes,
            "months_compared": self.months_compared,
            "months": months.to_dict(orient="records"),
        }

    def summary(self) -> str:
        """A plain-text report: systems, then one line per changed system-month."""
        lines = [f"A: {self.store_a}", f"B: {self.store_b}"]
        if self.identical:
            lines.append(f"identical: {self.months_compared} system-months compared, no change")
            return "\n".join(lines)
        if self.systems_added:
            lines.append("systems added: " + ", ".join(self.systems_added))
        if self.systems_removed:
            lines.append("systems removed: " + ", ".join(self.systems_removed))
        for c in self.system_changes:
            lines.append(f"system {c['system_id']}: {c['column']} {c['a']!r} -> {c['b']!r}")
        if len(self.months):
            table = self.months.copy()
            table["shift_s"] = table["shift_s"].map(lambda s: "" if pd.isna(s) else f"{s:+.0f}")
            table["max_abs_delta_p_w"] = table["max_abs_delta_p_w"].map(
                lambda v: "" if pd.isna(v) else f"{v:.3f}"
            )
            lines.append(table.to_string(index=False))
        counts = self.months["change"].value_counts() if len(self.months) else {}
        lines.append(
            f"{counts.get('added', 0)} system-months added, {counts.get('removed', 0)} removed, "
            f"{counts.get('changed', 0)} changed of {self.months_compared} in both"
        )
        return "\n".join(lines)


def _open(store) -> Any:
    import mpvbench

    s = store if hasattr(store, "sql") else mpvbench.open_store(store)
    if not (s.path / "manifest.json").exists():
        raise StoreError(f"{s.path}: no store here")
    s.require_intact(("readings", "systems"), command="diff")
    return s


def _digests(store) -> pd.DataFrame:
    cols = ", ".join(VALUE_COLUMNS)
    df = store.sql(
        "SELECT system_id, strftime(date_trunc('month', ts), '%Y-%m') AS month, "
        f"count(*) AS n, bit_xor(hash(ts, {cols})) AS digest FROM readings GROUP BY 1, 2"
    )
    return df.set_index(["system_id", "month"]).sort_index()


def _month_bounds(month: str) -> tuple[pd.Timestamp, pd.Timestamp]:
    start = pd.Timestamp(month + "-01", tz="UTC")
    return start, start + pd.offsets.MonthBegin(1)


def _rows(store, system_id: str, start: pd.Timestamp, end: pd.Timestamp) -> pd.DataFrame:
    """Readings of one system in ``[start, end)``, indexed by ``ts``."""
    df = store.sql(
        f"SELECT ts, {', '.join(VALUE_COLUMNS)} FROM readings "
        "WHERE system_id = ? AND ts >= ? AND ts < ? ORDER BY ts",
        [system_id, start.to_pydatetime(), end.to_pydatetime()],
    )
    return df.set_index("ts")


def _differs(a: pd.Series, b: pd.Series, tolerance: float) -> np.ndarray:
    a_na, b_na = a.isna().to_numpy(), b.isna().to_numpy()
    av, bv = a.to_numpy(dtype=float), b.to_numpy(dtype=float)
    with np.errstate(invalid="ignore"):
        far = np.abs(av - bv) > tolerance
    return (a_na != b_na) | (~a_na & ~b_na & far)


def _best_shift(
    a: pd.Series, b: pd.Series, candidates: pd.Index, max_steps: int, tolerance: float
) -> tuple[pd.Timedelta | None, int]:
    """The constant shift d such that b(t + d) == a(t) for most non-zero ``a`` at ``candidates``."""
    a = a.dropna()
    idx = candidates[a.reindex(candidates).fillna(0).abs().to_numpy() > tolerance]
    if len(idx) < 2 or len(a) < 3:
        return None, 0
    step = pd.Series(a.index).diff().median()
    if pd.isna(step) or step <= pd.Timedelta(0):
        return None, 0
    target = a.reindex(idx).to_numpy()
    best, best_n = None, 0
    for k in range(-max_steps, max_steps + 1):
        if k == 0:
            continue
        moved = b.reindex(idx + k * step).to_numpy(dtype=float)
        with np.errstate(invalid="ignore"):
            n = int(np.sum(np.abs(moved - target) <= tolerance))
        if n > best_n:
            best, best_n = k * step, n
    if best is None or best_n < SHIFT_SHARE * len(idx):
        return None, 0
    return best, best_n


def compare_month(
    a: pd.DataFrame,
    b: pd.DataFrame,
    *,
    tolerance: float = TOLERANCE,
    max_shift_steps: int = MAX_SHIFT_STEPS,
    b_context: pd.DataFrame | None = None,
) -> dict[str, Any]:
    """Compare one system-month of two stores.

    Parameters
    ----------
    a, b : pandas.DataFrame
        Readings indexed by ``ts`` with the :data:`VALUE_COLUMNS`.
    tolerance : float
        Values closer than this are equal [unit of the column].
    max_shift_steps : int
        Largest shift looked for [intervals].
    b_context : pandas.DataFrame, optional
        B's readings around the month (for shifts across the month boundary); default ``b``.

    Returns
    -------
    dict
        ``rows_a``, ``rows_b``, ``rows_added``, ``rows_removed``, ``revised_<column>``,
        ``max_abs_delta_p_w`` [W] (None without revisions), ``shift_s`` [s] (None when no single
        shift explains the revised power values) and ``shifted_rows``.
    """
    common = a.index.intersection(b.index)
    out: dict[str, Any] = {
        "rows_a": len(a),
        "rows_b": len(b),
        "rows_added": int(len(b.index.difference(a.index))),
        "rows_removed": int(len(a.index.difference(b.index))),
    }
    revised_p = np.zeros(len(common), dtype=bool)
    for col in VALUE_COLUMNS:
        mask = _differs(a.loc[common, col], b.loc[common, col], tolerance)
        out[f"revised_{col}"] = int(mask.sum())
        if col == "p_w":
            revised_p = mask
    if revised_p.any():
        delta = (b.loc[common, "p_w"] - a.loc[common, "p_w"]).abs().to_numpy()[revised_p]
        out["max_abs_delta_p_w"] = float(np.nanmax(delta)) if np.isfinite(delta).any() else None
    else:
        out["max_abs_delta_p_w"] = None
    out["shift_s"], out["shifted_rows"] = None, 0
    if revised_p.sum() >= 2:
        context = b if b_context is None else b_context
        shift, n = _best_shift(
            a["p_w"], context["p_w"], common[revised_p], max_shift_steps, tolerance
        )
        if shift is not None:
            out["shift_s"], out["shifted_rows"] = float(shift.total_seconds()), n
    return out


def diff_stores(
    store_a,
    store_b,
    *,
    tolerance: float = TOLERANCE,
    max_shift_steps: int = MAX_SHIFT_STEPS,
) -> StoreDiff:
    """Compare the readings and systems of two stores.

    Parameters
    ----------
    store_a, store_b : Store or path
        The older and the newer store (e.g. two releases, each ingested into its own store).
    tolerance : float
        Values closer than this are equal [unit of the column].
    max_shift_steps : int
        Largest time shift looked for [intervals].

    Returns
    -------
    StoreDiff

    Raises
    ------
    StoreError
        A path holds no store.
    """
    a, b = _open(store_a), _open(store_b)
    result = StoreDiff(store_a=str(a.path), store_b=str(b.path))

    sys_a = a.systems().set_index("system_id")
    sys_b = b.systems().set_index("system_id")
    result.systems_added = sorted(set(sys_b.index) - set(sys_a.index))
    result.systems_removed = sorted(set(sys_a.index) - set(sys_b.index))
    for sid in sorted(set(sys_a.index) & set(sys_b.index)):
        for col in sorted(set(sys_a.columns) & set(sys_b.columns)):
            va, vb = sys_a.at[sid, col], sys_b.at[sid, col]
            if (pd.isna(va) and pd.isna(vb)) or va == vb:
                continue
            if isinstance(va, float) and isinstance(vb, float) and abs(va - vb) <= tolerance:
                continue
            result.system_changes.append(
                {"system_id": sid, "column": col, "a": _plain(va), "b": _plain(vb)}
            )

    da, db = _digests(a), _digests(b)
    rows = []
    for key in da.index.difference(db.index):
        rows.append(_month_row(key, "removed", rows_a=int(da.at[key, "n"])))
    for key in db.index.difference(da.index):
        rows.append(_month_row(key, "added", rows_b=int(db.at[key, "n"])))
    both = da.index.intersection(db.index)
    result.months_compared = len(both)
    for key in both:
        if da.at[key, "n"] == db.at[key, "n"] and da.at[key, "digest"] == db.at[key, "digest"]:
            continue
        sid, month = key
        start, end = _month_bounds(month)
        ma = _rows(a, sid, start, end)
        # B a day either side as well, so that shifts across the month's edges are seen
        context = _rows(b, sid, start - pd.Timedelta(days=1), end + pd.Timedelta(days=1))
        mb = context[(context.index >= start) & (context.index < end)]
        stats = compare_month(
            ma, mb, tolerance=tolerance, max_shift_steps=max_shift_steps, b_context=context
        )
        if any(stats[k] for k in ("rows_added", "rows_removed")) or any(
            stats[f"revised_{c}"] for c in VALUE_COLUMNS
        ):
            rows.append(_month_row(key, "changed", **stats))
    months = pd.DataFrame(rows, columns=_MONTH_COLUMNS)
    if len(months):
        months = months.sort_values(["system_id", "month"], kind="stable").reset_index(drop=True)
        for col in _MONTH_COLUMNS[3:]:
            if col not in ("max_abs_delta_p_w", "shift_s"):
                months[col] = months[col].fillna(0).astype("int64")
    result.months = months
    return result


def _month_row(key, change: str, **stats) -> dict[str, Any]:
    sid, month = key
    row = dict.fromkeys(_MONTH_COLUMNS)
    row.update(system_id=sid, month=month, change=change, rows_a=0, rows_b=0)
    row.update(stats)
    if change == "added":
        row["rows_added"] = row["rows_b"]
    elif change == "removed":
        row["rows_removed"] = row["rows_a"]
    return row


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if value is pd.NA or (isinstance(value, float) and np.isnan(value)):
        return None
    return value
