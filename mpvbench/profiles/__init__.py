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

from mpvbench.profiles._build import (
    CHUNK_DAYS,
    EXCLUDING_CHECKS,
    INVALIDATING_CHECKS,
    ProfileBuild,
    SystemIntervals,
    build_profiles,
    fill_systems,
    parse_resolution,
    profiles_from_frames,
    resample_system,
)
from mpvbench.profiles._fill import MAX_SELF_FILL_S, SHORT_GAP_S, Sibling, fill_gaps
from mpvbench.profiles._potential import PotentialSystem, potential_ac_w
from mpvbench.profiles._resample import max_span_s, resample_spans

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
