"""What a profile build holds, per system: the figures a user checks at a glance.

One row per system (:func:`summarise`): intervals per source, the shares measured, filled
(interpolated or modelled) and missing, the energy measured and filled, and the meter's own
counter beside the profile's energy over the intervals where both can be compared. Then one line
per system and a warning for any system without measured energy (naming the flags that
discarded its readings) or whose profile and counter differ by more than
:data:`MAX_COUNTER_MISMATCH_SHARE` (:func:`system_lines`).

The comparison with the counter covers the intervals its spans cover in full (gaps included:
the counter runs on while the logger is down) whose value is measured or fills a plain gap
(``fill_reason`` ``gap`` or ``gap+counter``); intervals filled because a flag discarded their
readings (an outage, a stuck value) are left out on both sides, since there the profile models
what the counter did not see.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from mpvbench.profiles._build import SystemIntervals

__all__ = ["MAX_COUNTER_MISMATCH_SHARE", "summarise", "system_lines"]

#: a profile whose energy differs from the counter's by more than this share is warned about [-]
MAX_COUNTER_MISMATCH_SHARE = 0.05
#: less energy than this over the measured intervals is "no measured energy" [Wh]
MIN_MEASURED_WH = 1.0
SOURCES = ("measured", "interpolated", "modelled", "missing")


def summarise(
    profiles: pd.DataFrame, intervals: Sequence[SystemIntervals], resolution_s: float
) -> pd.DataFrame:
    """One row per system (columns in the module docstring; energies [kWh] and shares [0-1])."""
    rows = []
    by_system = dict(tuple(profiles.groupby("system_id", sort=False))) if len(profiles) else {}
    for iv in intervals:
        sub = by_system.get(iv.system_id, profiles.iloc[:0])
        source = sub["source"].to_numpy(dtype=str)
        e = sub["e_wh"].to_numpy(dtype=float)
        reason = sub["fill_reason"].to_numpy(dtype=object)
        n = len(sub)
        counts = {s: int((source == s).sum()) for s in SOURCES}
        measured = source == "measured"
        filled = np.isin(source, ("interpolated", "modelled"))
        row = {
            "system_id": iv.system_id,
            "intervals": n,
            **counts,
            "flagged_readings": iv.flagged_readings,
            "e_kwh": round(float(np.nansum(e)) / 1000.0, 1),
            "readings": iv.readings,
            "measured_share": counts["measured"] / n if n else 0.0,
            "filled_share": (counts["interpolated"] + counts["modelled"]) / n if n else 0.0,
            "missing_share": counts["missing"] / n if n else 0.0,
            "measured_kwh": float(np.nansum(e[measured])) / 1000.0,
            "filled_kwh": float(np.nansum(e[filled])) / 1000.0,
            "missing_reasons": _reasons(reason[source == "missing"]),
            "fill_reasons": _reasons(reason[filled]),
            "counter_kwh": None,
            "compared_kwh": None,
        }
        if iv.counter_e_wh is not None and n == len(iv.counter_e_wh):
            full = iv.counter_covered_s >= resolution_s - 1e-6
            plain = measured | np.isin(reason.astype(str), ("gap", "gap+counter"))
            both = full & plain & np.isfinite(e)
            if both.any():
                row["counter_kwh"] = float(iv.counter_e_wh[both].sum()) / 1000.0
                row["compared_kwh"] = float(e[both].sum()) / 1000.0
        rows.append(row)
    return pd.DataFrame(rows)


def _reasons(values: np.ndarray) -> dict[str, int]:
    if len(values) == 0:
        return {}
    s = pd.Series(values).fillna("gap").astype(str).value_counts()
    return {str(k): int(v) for k, v in s.items()}


def warnings_of(row: pd.Series | dict) -> list[str]:
    """The warnings of one summary row."""
    out = []
    if row["measured_kwh"] * 1000.0 < MIN_MEASURED_WH:
        reasons = {**row["missing_reasons"], **row["fill_reasons"]}
        why = ", ".join(f"{k} ({v:,} intervals)" for k, v in reasons.items()) or "no readings"
        text = f"no measured energy: {why}"
        if "inverted_sign" in reasons:
            text += (
                "; the meter counts generation as negative: set invert_power = true under "
                f"[systems.{row['system_id']}] in systems.toml and ingest the raw files into "
                "a new store"
            )
        out.append(text)
    counter, compared = row.get("counter_kwh"), row.get("compared_kwh")
    if counter is not None and pd.notna(counter) and counter > 0:
        diff = (compared - counter) / counter
        if abs(diff) > MAX_COUNTER_MISMATCH_SHARE:
            out.append(
                f"the profile holds {diff:+.1%} against the meter's counter over the intervals "
                f"both cover (more than {MAX_COUNTER_MISMATCH_SHARE:.0%})"
            )
    return out


def system_lines(summary: pd.DataFrame) -> list[str]:
    """One line per system, then its warnings (``WARNING <system>: ...``)."""
    lines = []
    for row in summary.to_dict("records"):
        sid = row["system_id"]
        parts = [
            f"{row['readings']:,} readings",
            f"{row['intervals']:,} intervals: measured {row['measured_share']:.1%}, filled "
            f"{row['filled_share']:.1%}, missing {row['missing_share']:.1%}",
            f"{row['measured_kwh'] + row['filled_kwh']:,.2f} kWh ({row['measured_kwh']:,.2f} "
            f"measured + {row['filled_kwh']:,.2f} filled)",
        ]
        if row["missing_share"] > 0 and row["missing_reasons"]:
            parts[-2] += " (missing: " + ", ".join(row["missing_reasons"]) + ")"
        counter, compared = row.get("counter_kwh"), row.get("compared_kwh")
        if counter is not None and pd.notna(counter):
            diff = f" ({(compared - counter) / counter:+.1%})" if counter > 0 else ""
            parts.append(
                f"counter {counter:,.2f} kWh where the profile holds {compared:,.2f} kWh{diff}"
            )
        else:
            parts.append("no counter")
        lines.append(f"{sid}: " + "; ".join(parts))
        lines.extend(f"  WARNING {sid}: {w}" for w in warnings_of(row))
    return lines
