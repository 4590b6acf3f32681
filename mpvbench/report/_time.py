"""The one wall clock of the report: every time it names and every time axis it draws.

Results hold UTC stamps (the start of each step); the SimBench grids are German, so the report
speaks Europe/Berlin time and names the zone with the abbreviations the period spans.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

__all__ = ["LOCAL_TZ", "local_time", "zone_label"]

#: wall clock of the report's times and time axes
LOCAL_TZ = "Europe/Berlin"


def local_time(ts: Any, tz: str = LOCAL_TZ) -> str:
    """A UTC time stamp as local wall clock with its zone, e.g. ``2016-04-02 13:15 CEST``."""
    t = pd.Timestamp(ts)
    t = t.tz_localize("UTC") if t.tzinfo is None else t
    return t.tz_convert(tz).strftime("%Y-%m-%d %H:%M %Z")


def zone_label(ts: Any, tz: str = LOCAL_TZ) -> str:
    """The zone of a time axis with the abbreviations it spans, e.g. ``Europe/Berlin (CEST)``."""
    index = pd.DatetimeIndex(pd.Series(ts).dropna().unique())
    if not len(index):
        return tz
    index = index.tz_localize("UTC") if index.tz is None else index
    names = list(dict.fromkeys(index.tz_convert(tz).strftime("%Z")))
    return f"{tz} ({', '.join(names)})"
