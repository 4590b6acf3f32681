"""Household PV already on the feeder (not MPVs): given per bus, modelled with pvlib, or given.

``[base.pv]`` of a study (:class:`mpvbench.simulate.config.PvConfig`):

``systems = "pv.csv"``
    One row per PV system: ``bus`` (a bus index or a unique bus ``name``), ``kwp`` (module power
    [kWp]), ``tilt_deg`` and ``azimuth_deg`` (module plane [deg], pvlib convention: 180 = south,
    90 = east), optionally ``kva`` (inverter rating [kVA], default ``kwp``) and ``name``. Each
    becomes a pandapower sgen of ``type = "PV"`` (``p_mw = kwp / 1000``, ``sn_mva = kva / 1000``,
    orientation in the columns ``pv_tilt_deg`` and ``pv_azimuth_deg``), a Q-controlled inverter
    like SimBench's PV.
``table = "pv_profiles.csv"``
    Given profiles of sgens, in the format of a load table (:mod:`mpvbench.simulate.loads`), by
    sgen name or index; generation positive.

Model (``weather = "clearsky"``): the clear-sky AC power of each system at the study's site
(``latitude_deg``, ``longitude_deg``), by the pvlib chain of the store's gap filling
(:func:`mpvbench.profiles._potential.potential_ac_w`: NREL SPA solar position, Ineichen clear sky
with pvlib's Linke turbidity climatology, Hay-Davies transposition, Faiman cell temperature,
PVWatts DC and inverter) per kWp, clipped at the inverter's rating. A clear sky every day is the
upper envelope of PV feed-in: the conservative basis of a hosting study.

Every other non-MPV sgen of a grid without SimBench profiles (a PV unit of the grid file itself,
the PV added at each BES bus) is modelled the same way with its ``p_mw`` as kWp and, where it has
no ``pv_tilt_deg``/``pv_azimuth_deg``, :data:`DEFAULT_TILT_DEG` and :data:`DEFAULT_AZIMUTH_DEG`
(announced in the log and counted in the scenario's ``info``).
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError
from mpvbench.simulate.mpv_profiles import w_to_mw

if TYPE_CHECKING:  # pragma: no cover
    from pandapower.auxiliary import pandapowerNet

    from mpvbench.simulate.config import PvConfig

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_TILT_DEG",
    "DEFAULT_AZIMUTH_DEG",
    "HOUSEHOLD_PV_TYPE",
    "read_pv_systems",
    "add_household_pv",
    "clearsky_per_kwp_w",
    "pv_profiles_mw",
]

#: orientation of a PV sgen that gives none [deg] (the store's own default)
DEFAULT_TILT_DEG = 30.0
DEFAULT_AZIMUTH_DEG = 180.0
#: ``net.sgen.type`` of household PV (the same as SimBench's PV, so it is Q-controlled alike)
HOUSEHOLD_PV_TYPE = "PV"
_REQUIRED = ("bus", "kwp", "tilt_deg", "azimuth_deg")


def _schema():
    import pandera.pandas as pa

    return pa.DataFrameSchema(
        {
            "bus": pa.Column(str, nullable=False, description="bus index or name"),
            "kwp": pa.Column(
                float, pa.Check.gt(0), nullable=False, description="module power [kWp]"
            ),
            "tilt_deg": pa.Column(
                float, pa.Check.in_range(0, 90), nullable=False, description="tilt [deg]"
            ),
            "azimuth_deg": pa.Column(
                float, pa.Check.in_range(0, 360), nullable=False, description="azimuth [deg]"
            ),
            "kva": pa.Column(float, pa.Check.gt(0), nullable=False, description="inverter [kVA]"),
            "name": pa.Column(str, nullable=False),
        },
        strict=True,
        name="PV systems",
    )


def read_pv_systems(path: str | Path, net: pandapowerNet) -> pd.DataFrame:
    """The PV systems of a ``pv.systems`` CSV, validated (pandera) and matched to buses.

    Returns
    -------
    DataFrame
        ``bus`` (index in ``net.bus``), ``kwp``, ``tilt_deg``, ``azimuth_deg``, ``kva``, ``name``.

    Raises
    ------
    ConfigError
        ``pv.systems FILE, row R, field F: ...`` for a missing column, a bad value or an unknown
        bus.
    """
    import pandera.pandas as pa

    path = Path(path)
    where = f"pv.systems {path}"
    if not path.is_file():
        raise ConfigError(f"{where}: file not found")
    try:
        raw = pd.read_csv(path, dtype=str)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: cannot read it as CSV ({exc})") from None
    missing = [c for c in _REQUIRED if c not in raw]
    if missing:
        raise ConfigError(f"{where}: no column {', '.join(missing)} (needs {', '.join(_REQUIRED)})")
    extra = [c for c in raw.columns if c not in (*_REQUIRED, "kva", "name")]
    if extra:
        raise ConfigError(f"{where}: unknown column {', '.join(extra)}")
    frame = pd.DataFrame({"bus": raw["bus"].astype(str).str.strip()})
    for col in ("kwp", "tilt_deg", "azimuth_deg"):
        frame[col] = pd.to_numeric(raw[col], errors="coerce").astype(float)
    frame["kva"] = pd.to_numeric(raw.get("kva", raw["kwp"]), errors="coerce").astype(float)
    frame["kva"] = frame["kva"].fillna(frame["kwp"])
    names = raw["name"] if "name" in raw else pd.Series([None] * len(raw))
    frame["name"] = [
        str(n) if isinstance(n, str) and n.strip() else f"household PV {k}"
        for k, n in enumerate(names)
    ]
    try:
        _schema().validate(frame, lazy=True)
    except pa.errors.SchemaErrors as exc:
        parts = []
        for _, case in exc.failure_cases.head(8).iterrows():
            idx = case.get("index")
            row = f"row {int(idx) + 2}, " if idx is not None and not pd.isna(idx) else ""
            value = raw.at[int(idx), case["column"]] if row and case["column"] in raw else None
            parts.append(f"{row}field {case['column']}: {value!r} fails {case['check']}")
        raise ConfigError(f"{where}: " + "; ".join(parts)) from None
    by_name = {}
    if "name" in net.bus:
        names_bus = net.bus["name"].dropna().astype(str)
        by_name = {n: int(i) for i, n in names_bus[~names_bus.duplicated(keep=False)].items()}
    buses = []
    for row, key in enumerate(frame["bus"], start=2):
        if key in by_name:
            buses.append(by_name[key])
            continue
        try:
            idx = int(float(key))
        except ValueError:
            idx = None
        if idx is None or idx not in net.bus.index:
            raise ConfigError(f"{where}, row {row}, field bus: the grid has no bus {key!r}")
        buses.append(idx)
    frame["bus"] = np.asarray(buses, dtype=np.int64)
    return frame


def add_household_pv(net: pandapowerNet, systems: pd.DataFrame) -> list[int]:
    """Create one PV sgen per system (in place); returns their indices."""
    import pandapower as pp

    if not len(systems):
        return []
    idx = pp.create_sgens(
        net,
        systems["bus"].to_numpy(),
        p_mw=systems["kwp"].to_numpy(float) / 1000.0,
        q_mvar=np.zeros(len(systems)),
        sn_mva=systems["kva"].to_numpy(float) / 1000.0,
        name=list(systems["name"]),
        type=HOUSEHOLD_PV_TYPE,
    )
    net.sgen.loc[idx, "pv_tilt_deg"] = systems["tilt_deg"].to_numpy(float)
    net.sgen.loc[idx, "pv_azimuth_deg"] = systems["azimuth_deg"].to_numpy(float)
    return [int(i) for i in idx]


@functools.lru_cache(maxsize=64)
def _clearsky_cached(
    lat: float, lon: float, tilt: float, azimuth: float, ac_ratio: float, start_ns: int, n: int
) -> np.ndarray:
    from mpvbench.profiles._potential import PotentialSystem, potential_ac_w

    starts = pd.date_range(pd.Timestamp(start_ns, tz="UTC"), periods=n, freq="15min")
    system = PotentialSystem(lat, lon, tilt, azimuth, pdc0_w=1000.0, ac_power_w=1000.0 * ac_ratio)
    out = potential_ac_w(system, starts, 900.0)
    out.setflags(write=False)
    return out


def clearsky_per_kwp_w(
    timestamps: pd.DatetimeIndex,
    *,
    latitude_deg: float,
    longitude_deg: float,
    tilt_deg: float,
    azimuth_deg: float,
    ac_ratio: float = 1.0,
) -> np.ndarray:
    """Mean clear-sky AC power per kWp of each 15-minute step [W/kWp] (module docstring).

    ``ac_ratio`` is the inverter rating per module power [kVA/kWp]; power is clipped there.
    """
    ts = pd.DatetimeIndex(timestamps).tz_convert("UTC")
    if len(ts) == 0:
        return np.zeros(0)
    regular = len(ts) == 1 or (np.diff(ts.asi8) == 900 * 10**9).all()
    if not regular:
        from mpvbench.profiles._potential import PotentialSystem, potential_ac_w

        system = PotentialSystem(
            latitude_deg, longitude_deg, tilt_deg, azimuth_deg, 1000.0, 1000.0 * ac_ratio
        )
        return potential_ac_w(system, ts, 900.0)
    return _clearsky_cached(
        float(latitude_deg),
        float(longitude_deg),
        float(tilt_deg),
        float(azimuth_deg),
        float(ac_ratio),
        int(ts[0].value),
        len(ts),
    )


def _column(df: pd.DataFrame, name: str) -> np.ndarray:
    """A column as floats (NaN where missing or not a number; all NaN without the column)."""
    if name not in df:
        return np.full(len(df), np.nan)
    return pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)


def pv_profiles_mw(
    net: pandapowerNet, columns: np.ndarray, cfg: PvConfig, timestamps: pd.DatetimeIndex
) -> tuple[np.ndarray, dict[str, int]]:
    """Modelled power of the sgens at positions ``columns`` of ``net.sgen`` [MW], (T, n_columns).

    Each sgen is a PV system of ``p_mw`` kWp/1000 (its module power) with inverter rating
    ``sn_mva`` (``p_mw`` where missing) and the orientation of ``pv_tilt_deg``/``pv_azimuth_deg``
    (defaults where missing). Returns the profiles and ``{"pv_default_orientation": n}``, the
    number of sgens given the default orientation.
    """
    sgen = net.sgen.iloc[np.asarray(columns, dtype=np.int64)]
    kwp = sgen["p_mw"].to_numpy(float) * 1000.0
    sn = _column(sgen, "sn_mva") * 1000.0
    ratio = np.where(np.isfinite(sn) & (sn > 0) & (kwp > 0), sn / np.where(kwp > 0, kwp, 1), 1.0)

    def col(name: str, default: float) -> tuple[np.ndarray, np.ndarray]:
        values = _column(sgen, name)
        missing = ~np.isfinite(values)
        return np.where(missing, default, values), missing

    tilt, no_tilt = col("pv_tilt_deg", DEFAULT_TILT_DEG)
    azimuth, no_az = col("pv_azimuth_deg", DEFAULT_AZIMUTH_DEG)
    defaulted = no_tilt | no_az
    if defaulted.any():
        log.info(
            "%d PV sgen(s) without orientation (e.g. %r): tilt %g deg, azimuth %g deg assumed",
            int(defaulted.sum()),
            str(sgen["name"].iloc[int(np.flatnonzero(defaulted)[0])]) if "name" in sgen else "",
            DEFAULT_TILT_DEG,
            DEFAULT_AZIMUTH_DEG,
        )
    out = np.zeros((len(timestamps), len(sgen)))
    for k in range(len(sgen)):
        if kwp[k] <= 0:
            continue
        per_kwp = clearsky_per_kwp_w(
            timestamps,
            latitude_deg=cfg.latitude_deg,
            longitude_deg=cfg.longitude_deg,
            tilt_deg=float(tilt[k]),
            azimuth_deg=float(azimuth[k]),
            ac_ratio=float(ratio[k]),
        )
        out[:, k] = w_to_mw(per_kwp * kwp[k])
    return out, {"pv_default_orientation": int(defaulted.sum())}
