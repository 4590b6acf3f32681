"""Profiles: readings resampled to fixed intervals and gap-filled with pvlib.

>>> import mpvbench
>>> from mpvbench.profiles import build_profiles
>>> store = mpvbench.open_store("store")                      # doctest: +SKIP
>>> print(build_profiles(store, resolution="15min"))          # doctest: +SKIP
>>> store.profiles(system_ids=["1a"], start="2024-06-01")     # doctest: +SKIP

Every interval of every system gets a ``source``:

- ``measured``: readings cover all of it; ``e_wh`` is exactly their time-weighted energy
  (:mod:`mpvbench.profiles._resample`: aggregated readings as interval means, instantaneous
  samples by the trapezoidal rule, or the meter's own energy counter where it has one);
- ``interpolated``: a short gap (at most an hour), or the uncovered rest of a partly measured
  interval;
- ``modelled``: clear-sky potential from the system's metadata (pvlib: Ineichen with Linke
  turbidity, Hay-Davies transposition, Faiman cell temperature, PVWatts DC and inverter,
  clipping at the rating) times a clear-sky index from a same-site system measured at the time,
  else (up to 3 days) from a system at another site within 50 km where it reproduces this one
  better than its own measurements do, else from the system's own measurements around the gap;
  nights are 0 W;
- ``missing``: nothing could be said (a gap longer than 3 days with no same-site system, or a
  period flagged ``not_commissioned``/``decommissioned``/``inverted_sign``).

``fill_reason`` names the flag whose readings were discarded (``outage``, ``stuck``, ``spike``,
``negative_power``, ``night_production``, ``inverted_sign``, ...) or ``gap`` for readings that
are simply absent, ``gap+counter`` where the meter's energy counter spans the gap and the fill
holds exactly its increase (:func:`mpvbench.profiles._fill.constrain_to_counter`);
``coverage`` is the share of the interval backed by readings. Readings are never modified.
Every build ends with one line per system (:mod:`mpvbench.profiles._summary`).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "CHUNK_DAYS",
    "EXCLUDING_CHECKS",
    "INVALIDATING_CHECKS",
    "MAX_SELF_FILL_S",
    "SHORT_GAP_S",
    "PotentialSystem",
    "ProfileBuild",
    "Sibling",
    "SystemIntervals",
    "build_profiles",
    "export_profiles",
    "fill_gaps",
    "fill_systems",
    "max_span_s",
    "parse_resolution",
    "potential_ac_w",
    "profiles_from_frames",
    "resample_spans",
    "resample_system",
]

#: public name -> module that defines it, imported on first access (with pvlib, pandas)
_LAZY = {
    "CHUNK_DAYS": "mpvbench.profiles._build",
    "EXCLUDING_CHECKS": "mpvbench.profiles._build",
    "INVALIDATING_CHECKS": "mpvbench.profiles._build",
    "ProfileBuild": "mpvbench.profiles._build",
    "SystemIntervals": "mpvbench.profiles._build",
    "build_profiles": "mpvbench.profiles._build",
    "fill_systems": "mpvbench.profiles._build",
    "parse_resolution": "mpvbench.profiles._build",
    "profiles_from_frames": "mpvbench.profiles._build",
    "resample_system": "mpvbench.profiles._build",
    "MAX_SELF_FILL_S": "mpvbench.profiles._fill",
    "SHORT_GAP_S": "mpvbench.profiles._fill",
    "Sibling": "mpvbench.profiles._fill",
    "fill_gaps": "mpvbench.profiles._fill",
    "PotentialSystem": "mpvbench.profiles._potential",
    "potential_ac_w": "mpvbench.profiles._potential",
    "max_span_s": "mpvbench.profiles._resample",
    "resample_spans": "mpvbench.profiles._resample",
}


def export_profiles(store, path, *, system_ids=None, start=None, end=None) -> int:
    """Write the store's profiles to ``path`` (``.parquet`` or ``.csv``); returns the row count.

    Raises
    ------
    mpvbench.errors.ConfigError
        An extension other than .parquet or .csv.
    """
    from pathlib import Path

    from mpvbench.errors import ConfigError

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise ConfigError(f"--export: {path} must end in .parquet or .csv")
    df = store.profiles(system_ids=system_ids, start=start, end=end)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".parquet":
        df.to_parquet(path, index=False)
    else:
        out = df.copy()
        out["ts"] = out["ts"].dt.strftime("%Y-%m-%dT%H:%M:%SZ")
        out.to_csv(path, index=False)
    return len(df)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mpvbench.profiles' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
