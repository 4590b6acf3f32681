"""Clear-sky potential of a system from its metadata, with pvlib.

Chain, evaluated at ``SUBSTEPS`` instants inside each interval and averaged (so that an interval
at sunrise gets its mean power, not the power at one instant):

1. solar position (``pvlib.location.Location.get_solarposition``, NREL SPA);
2. clear sky: Ineichen with pvlib's monthly Linke turbidity climatology
   (``Location.get_clearsky(model="ineichen")``, which reads ``LinkeTurbidities.h5`` shipped inside
   the pvlib package — no download); the site's altitude from ``pvlib.location.lookup_altitude``
   (also shipped), 0 m where that fails;
3. transposition to the module plane: Hay-Davies sky diffuse, ground reflection with albedo 0.2,
   physical incidence-angle modifier on the beam (``pvlib.iam.physical``);
4. cell temperature: Faiman with a climatological air temperature (``AIR_TEMP_MEAN_C`` ±
   ``AIR_TEMP_AMPLITUDE_C`` over the year, coldest mid-January, Central Europe) and 1 m/s wind —
   the store has no weather data; a clear-sky index taken from measurements absorbs the rest;
5. DC power: PVWatts (``pvlib.pvsystem.pvwatts_dc``) with ``pdc0 = module_count * module_wp``
   and ``SYSTEM_LOSS``;
6. AC power: PVWatts inverter (``pvlib.inverter.pvwatts``), clipping at the rating ``ac_power_w``.

Missing metadata is replaced by the documented defaults below; every replacement is returned as
a note so that the caller can announce and record it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import pvlib

__all__ = [
    "SUBSTEPS",
    "SYSTEM_LOSS",
    "ETA_INV_NOM",
    "GAMMA_PDC",
    "AIR_TEMP_MEAN_C",
    "AIR_TEMP_AMPLITUDE_C",
    "DEFAULT_TILT_DEG",
    "DEFAULT_AZIMUTH_DEG",
    "DEFAULT_AC_POWER_W",
    "PotentialSystem",
    "potential_ac_w",
    "potentials_ac_w",
    "potentials_at",
]

log = logging.getLogger(__name__)

#: evaluation instants per interval [-]
SUBSTEPS = 3
#: DC losses (wiring, mismatch, soiling) [-]
SYSTEM_LOSS = 0.05
#: nominal inverter efficiency (PVWatts) [-]
ETA_INV_NOM = 0.96
#: power temperature coefficient of crystalline modules [1/K]
GAMMA_PDC = -0.0037
#: mean and half range of the air-temperature climatology [degC]
AIR_TEMP_MEAN_C = 10.0
AIR_TEMP_AMPLITUDE_C = 9.0
WIND_SPEED = 1.0  # [m/s]
ALBEDO = 0.2
#: defaults where the metadata is missing
DEFAULT_TILT_DEG = 30.0
DEFAULT_AZIMUTH_DEG = 180.0
DEFAULT_AC_POWER_W = 800.0  # the German balcony-PV limit


@dataclass
class PotentialSystem:
    """What the potential needs from a ``systems`` row, with defaults filled in.

    Attributes
    ----------
    latitude_deg, longitude_deg : float
        Coordinates [deg].
    tilt_deg, azimuth_deg : float
        Module plane [deg], pvlib convention (180 = south).
    pdc0_w : float
        DC rating [W].
    ac_power_w : float
        Inverter rating [W].
    notes : list of str
        Defaults used for missing metadata.
    """

    latitude_deg: float
    longitude_deg: float
    tilt_deg: float
    azimuth_deg: float
    pdc0_w: float
    ac_power_w: float
    notes: list[str] = field(default_factory=list)

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> PotentialSystem | None:
        """From a row of ``store.systems()``; None without coordinates (no potential possible)."""

        def num(key: str) -> float:
            try:
                value = float(row.get(key))
            except (TypeError, ValueError):
                return float("nan")
            return value

        lat, lon = num("latitude_deg"), num("longitude_deg")
        if not (np.isfinite(lat) and np.isfinite(lon)):
            return None
        notes: list[str] = []
        tilt, azimuth = num("tilt_deg"), num("azimuth_deg")
        if not np.isfinite(tilt):
            tilt = DEFAULT_TILT_DEG
            notes.append(f"tilt_deg missing: {DEFAULT_TILT_DEG:g} deg assumed")
        if not np.isfinite(azimuth):
            azimuth = DEFAULT_AZIMUTH_DEG
            notes.append(f"azimuth_deg missing: {DEFAULT_AZIMUTH_DEG:g} deg (south) assumed")
        ac = num("ac_power_w")
        if not (np.isfinite(ac) and ac > 0):
            ac = DEFAULT_AC_POWER_W
            notes.append(f"ac_power_w missing: {DEFAULT_AC_POWER_W:g} W assumed")
        pdc0 = num("module_count") * num("module_wp")
        if not (np.isfinite(pdc0) and pdc0 > 0):
            pdc0 = num("dc_power_w")
            if not (np.isfinite(pdc0) and pdc0 > 0):
                pdc0 = ac
                notes.append(f"module power missing: pdc0 = ac_power_w = {ac:g} W assumed")
            else:
                notes.append("module_count x module_wp missing: dc_power_w used")
        return cls(lat, lon, tilt, azimuth, pdc0, ac, notes)


def _air_temp_c(times: pd.DatetimeIndex) -> np.ndarray:
    doy = np.asarray(times.dayofyear, dtype=float)
    return AIR_TEMP_MEAN_C - AIR_TEMP_AMPLITUDE_C * np.cos(2 * np.pi * (doy - 15.0) / 365.25)


def _altitude_m(lat: float, lon: float) -> float:
    try:
        return float(pvlib.location.lookup_altitude(lat, lon))
    except Exception as exc:  # noqa: BLE001 - any failure of the lookup falls back to sea level
        log.warning("altitude lookup failed at %.3f, %.3f (%s): 0 m assumed", lat, lon, exc)
        return 0.0


def potential_ac_w(
    system: PotentialSystem, starts: pd.DatetimeIndex, resolution_s: float, *, clip: bool = True
) -> np.ndarray:
    """Mean clear-sky AC power of each interval [W].

    Parameters
    ----------
    system : PotentialSystem
        Coordinates, orientation and ratings.
    starts : DatetimeIndex
        Interval starts, tz-aware.
    resolution_s : float
        Interval length [s].
    clip : bool, default True
        Clip at the inverter rating; False: what an inverter of the same nominal efficiency
        without a limit would deliver (what the modules could give: the clipping check of
        :mod:`mpvbench.validate.clipping` compares a plateau with it).

    Returns
    -------
    array
        Mean AC power over each interval [W], 0 at night, at most ``system.ac_power_w`` when
        ``clip``.
    """
    clipped, unclipped = potentials_ac_w(system, starts, resolution_s)
    return clipped if clip else unclipped


def potentials_ac_w(
    system: PotentialSystem, starts: pd.DatetimeIndex, resolution_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`potential_ac_w` clipped and unclipped, from one evaluation of the chain [W]."""
    starts = pd.DatetimeIndex(starts)
    if starts.tz is None:
        raise ValueError("interval starts must be tz-aware")
    if len(starts) == 0:
        return np.zeros(0), np.zeros(0)
    offsets = (np.arange(SUBSTEPS) + 0.5) * resolution_s / SUBSTEPS
    times = pd.DatetimeIndex(
        (starts.asi8[:, None] + (offsets * 1e9).astype(np.int64)[None, :]).ravel(), tz="UTC"
    )
    loc = pvlib.location.Location(
        system.latitude_deg,
        system.longitude_deg,
        tz="UTC",
        altitude=_altitude_m(system.latitude_deg, system.longitude_deg),
    )
    solpos = loc.get_solarposition(times)
    cs = loc.get_clearsky(times, model="ineichen", solar_position=solpos)
    clipped, unclipped = potentials_at(system, times, solpos, cs)
    return (
        clipped.reshape(len(starts), SUBSTEPS).mean(axis=1),
        unclipped.reshape(len(starts), SUBSTEPS).mean(axis=1),
    )


def potentials_at(
    system: PotentialSystem,
    times: pd.DatetimeIndex,
    solpos: pd.DataFrame,
    clearsky: pd.DataFrame,
) -> tuple[np.ndarray, np.ndarray]:
    """Clear-sky AC power at instants whose solar position and clear sky are known [W].

    Steps 3-6 of the module docstring on pvlib's ``get_solarposition`` and ``get_clearsky``
    frames of ``times`` (the clipping check passes the ones it has computed for the sun), with
    and without the inverter limit.
    """
    dni_extra = pvlib.irradiance.get_extra_radiation(times)
    airmass = pvlib.atmosphere.get_relative_airmass(solpos["apparent_zenith"])
    poa = pvlib.irradiance.get_total_irradiance(
        system.tilt_deg,
        system.azimuth_deg,
        solpos["apparent_zenith"],
        solpos["azimuth"],
        clearsky["dni"],
        clearsky["ghi"],
        clearsky["dhi"],
        dni_extra=dni_extra,
        airmass=airmass,
        albedo=ALBEDO,
        model="haydavies",
    )
    aoi = pvlib.irradiance.aoi(
        system.tilt_deg, system.azimuth_deg, solpos["apparent_zenith"], solpos["azimuth"]
    )
    iam = np.nan_to_num(np.asarray(pvlib.iam.physical(aoi)))
    direct = np.nan_to_num(np.asarray(poa["poa_direct"], dtype=float))
    diffuse = np.nan_to_num(np.asarray(poa["poa_diffuse"], dtype=float))
    poa_global = np.clip(direct + diffuse, 0.0, None)
    poa_eff = np.clip(direct * iam + diffuse, 0.0, None)
    temp_cell = np.asarray(pvlib.temperature.faiman(poa_global, _air_temp_c(times), WIND_SPEED))
    pdc = np.asarray(
        pvlib.pvsystem.pvwatts_dc(poa_eff, temp_cell, system.pdc0_w, GAMMA_PDC), dtype=float
    ) * (1.0 - SYSTEM_LOSS)
    night = np.asarray(solpos["apparent_zenith"]) >= 90.0
    out = []
    for pac_w in (system.ac_power_w, max(system.ac_power_w, system.pdc0_w * 2.0)):
        pac = np.asarray(
            pvlib.inverter.pvwatts(pdc, pac_w / ETA_INV_NOM, eta_inv_nom=ETA_INV_NOM),
            dtype=float,
        )
        pac = np.clip(np.nan_to_num(pac), 0.0, pac_w)
        pac[night] = 0.0
        out.append(pac)
    return out[0], out[1]
