"""Quality checks of one system's readings: each returns a boolean mask aligned to the readings.

A check never drops or edits a reading; it says which readings it doubts (pvanalytics'
convention, e.g. :func:`pvanalytics.quality.gaps.stale_values_round`). Every threshold is a
named module constant and a field of :class:`Thresholds`, which ``systems.toml`` (a
``[validate]`` table, or ``validate`` keys per system) or a ``--config`` file can override.

The readings frame of a check has the columns of the store's ``readings`` table (at least
``ts``, ``p_w``; ``temp_c``, ``interval_s``, ``source_file``, ``source_row`` where a check needs
them), sorted by ``ts``, one system. Time stamps mark the start of an averaging interval; the
sun is taken at the middle of it.

Where pvanalytics is used, it is tuned for small single-inverter systems: its defaults assume
utility-scale plants logged every 1-15 minutes, where six equal values in a row are already
stale; a smart plug logging every 10 s with two decimals repeats a value for a minute at low
light, so the stale window here is a duration (:data:`STUCK_MIN_DURATION_S`) and only power
above :data:`STUCK_MIN_P_W` counts.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import pvlib
from pvanalytics.quality.gaps import stale_values_round

from mpvbench.errors import ConfigError
from mpvbench.validate._kinds import check_threshold

logger = logging.getLogger(__name__)

__all__ = [
    "CHECKS",
    "THRESHOLD_KINDS",
    "INVALIDATING_CHECKS",
    "EXCLUDING_CHECKS",
    "INFO_CHECKS",
    "METADATA_CHECKS",
    "Thresholds",
    "SystemInfo",
    "SunData",
    "sun_data",
    "daylight",
    "night",
    "outage",
    "commissioning",
    "sensor_offline",
    "stuck",
    "spike",
    "negative_power",
    "night_production",
    "stamp_checks",
    "dst_gap",
    "clock_jump",
    "inverted_sign",
    "estimate_orientation",
    "orientation_mismatch",
    "rating_mismatch",
]

#: the check names the flags table uses (the profiles stage reads them)
CHECKS = (
    "outage",
    "not_commissioned",
    "decommissioned",
    "sensor_offline",
    "stuck",
    "spike",
    "negative_power",
    "night_production",
    "irregular_stamps",
    "duplicate_stamps",
    "dst_gap",
    "clock_jump",
    "clipping",
    "inverted_sign",
    "energy_mismatch",
    "counter_reset",
    "orientation_mismatch",
    "rating_mismatch",
)
#: checks whose flagged readings are not valid power for the profiles, in the order that names
#: a fill's reason (``sensor_offline`` concerns the temperature only and leaves ``p_w`` alone)
INVALIDATING_CHECKS = (
    "outage",
    "stuck",
    "spike",
    "negative_power",
    "night_production",
    "inverted_sign",
    "not_commissioned",
    "decommissioned",
)
#: checks whose periods are never filled: the system was not there, or its power has the
#: wrong sign until ``invert_power`` is set and the files are ingested again
EXCLUDING_CHECKS = ("not_commissioned", "decommissioned", "inverted_sign")
#: checks whose findings are information only: the readings stay as measured
INFO_CHECKS = ("clipping", "counter_reset")
#: findings about a system's metadata rather than its readings (reported as findings, the
#: stored period spans the system's readings)
METADATA_CHECKS = ("orientation_mismatch", "rating_mismatch")

# -- thresholds (module constants; overridable through Thresholds) ----------------------------
#: sun elevation above which a reading is daylight [deg]
DAYLIGHT_MIN_ELEVATION_DEG = 0.0
#: sun elevation below which production is impossible (civil twilight and below) [deg]
NIGHT_MAX_ELEVATION_DEG = -6.0
#: clear-sky GHI above which a sustained zero is an outage, not low light [W/m^2]
OUTAGE_MIN_CLEARSKY_GHI = 250.0
#: power at or below which a reading counts as no production [W]
OUTAGE_MAX_P_W = 2.0
#: minimum duration of a run of no production under high potential [s]
OUTAGE_MIN_DURATION_S = 2 * 3600.0
#: the same, when a same-site system produced at the same time (stronger evidence) [s]
OUTAGE_MIN_DURATION_SITE_S = 1800.0
#: a same-site system "produces" above this share of its rating [-]
SITE_PRODUCING_SHARE = 0.05
#: power above which a system is producing (commissioning and decommissioning) [W]
PRODUCTION_MIN_P_W = 5.0
#: a leading or trailing span without production must last this long [s]
COMMISSIONING_MIN_S = 86400.0
#: a run of exactly 0.0 degC of at least this many readings is an offline sensor [-]
SENSOR_ZERO_MIN_RUN = 3
#: a plug temperature this far from the median of its site's other plugs is offline [K]
SENSOR_SITE_MAX_DIFF_K = 25.0
#: identical power for at least this long is a stuck value [s]
STUCK_MIN_DURATION_S = 1800.0
#: ... and at least this many readings [-]
STUCK_MIN_READINGS = 3
#: only power above this can be stuck (zeros at night repeat legitimately) [W]
STUCK_MIN_P_W = 5.0
#: decimals compared by the stuck check (the meters report 0-2 decimals) [-]
STUCK_DECIMALS = 2
#: a spike exceeds the inverter rating by this factor ... [-]
SPIKE_RATING_FACTOR = 1.1
#: ... and its neighbours' median by this share of the rating [-]
SPIKE_JUMP_SHARE = 0.3
#: readings on each side of the spike's neighbourhood [-]
SPIKE_HALF_WINDOW = 3
#: power below this is implausible for a plug-in inverter (standby draws ~1 W) [W]
NEGATIVE_MIN_P_W = -5.0
#: power above this at night is production at night [W]
NIGHT_MIN_P_W = 5.0
#: a step shorter than this share of the system's typical step is a duplicated stamp [-]
DUPLICATE_MAX_STEP_SHARE = 0.2
#: a stamp off the logger's schedule by more than this share of the step is irregular [-]
IRREGULAR_MAX_PHASE_SHARE = 0.2
#: a logger with more stamps off its daily schedule than this share runs free (no fixed
#: phase): its steps, not its phases, are compared with the typical step [-]
IRREGULAR_FREE_RUNNING_SHARE = 0.05
#: a logger with more irregular stamps than this share is event-driven: not flagged [-]
IRREGULAR_NATIVE_SHARE = 0.5
#: a gap of one hour +- this many steps at a DST change is a missing DST hour [-]
DST_TOLERANCE_STEPS = 3.0
#: a forward jump of whole hours +- this many steps may be a clock jump [-]
CLOCK_JUMP_TOLERANCE_STEPS = 3.0
#: a jumped segment ends at the next gap or after this long [s]
CLOCK_JUMP_MAX_S = 12 * 3600.0
#: the shifted correlation must beat the unshifted one by this much [-]
CLOCK_JUMP_MIN_GAIN = 0.1
#: ... or fit well (at least this correlation) ... [-]
CLOCK_JUMP_MIN_CORR = 0.9
#: ... leaving at most this share of the variance unexplained that the unshifted one leaves
#: (a smooth clear day still correlates 0.93 with itself an hour off) [-]
CLOCK_JUMP_MAX_UNEXPLAINED_RATIO = 0.5
#: power at both sides of a jump above which the energy counter can witness it [W]
CLOCK_JUMP_COUNTER_MIN_P_W = 20.0
#: a counter that advanced by less than this share of the energy the stamps' gap would hold
#: continued through the jump: the data continued, the clock jumped [-]
CLOCK_JUMP_COUNTER_MAX_SHARE = 0.5
#: clipping: a reading within this share of the clipping level is on the plateau [-]
CLIPPING_TOLERANCE_SHARE = 0.01
#: ... or within this many watts of it (meters report whole watts and jitter by 1-2 W) [W]
CLIPPING_TOLERANCE_W = 3.0
#: a plateau lasts at least this long to be flagged as clipping [s]
CLIPPING_MIN_DURATION_S = 900.0
#: ... and holds at least this many readings (two quarter-hour means near the rating are a
#: smooth peak as often as a plateau) [-]
CLIPPING_MIN_READINGS = 3
#: readings off the plateau for at most this long (meter noise, a passing cloud's edge) do not
#: break it [s]
CLIPPING_MAX_BREAK_S = 60.0
#: the system's unclipped clear-sky potential reaches this share of the level on the plateau
#: (the potential comes from metadata and misses the system's own losses) [-]
CLIPPING_MIN_POTENTIAL_SHARE = 0.9
#: over a plateau at an observed level (not the rating) the potential varies by at least this
#: share of the level (a flat power under a curved potential; a smooth noon peak is no
#: plateau) [-]
CLIPPING_MIN_SWING_SHARE = 0.05
#: percentile of daylight power taken as the observed plateau level [%]
CLIPPING_LEVEL_PERCENTILE = 99.5
#: metadata that understates the modules (copied from another system) would hide every
#: plateau: where this percentile of measured power over potential (unclipped readings, the
#: sun up) ... [%]
CLIPPING_RESCALE_PERCENTILE = 95.0
#: ... exceeds this ratio, the potential is scaled up by it [-]
CLIPPING_RESCALE_MIN_RATIO = 1.2
#: inverted_sign: daylight power below minus this is negative (standby is within it) [W]
INVERTED_MIN_P_W = 5.0
#: a day is inverted when its negative daylight energy is at least this many times its
#: positive daylight energy ... [-]
INVERTED_MIN_RATIO = 4.0
#: ... and at least this much [Wh]
INVERTED_MIN_WH = 20.0
#: ... and the negated power follows the clear-sky GHI with at least this correlation [-]
INVERTED_MIN_CORR = 0.3
#: a load (not an inverter) draws by night too: the mean negative power by day must be this
#: many times the mean negative power at night [-]
INVERTED_DAY_NIGHT_RATIO = 5.0
#: energy_mismatch: a day whose integrated power and counter differ by more than this share
#: of the larger ... [-]
ENERGY_MISMATCH_MAX_SHARE = 0.05
#: ... and by more than this is a mismatch (counter resolution, low days) [Wh]
ENERGY_MISMATCH_MIN_WH = 20.0
#: consecutive readings further apart than this multiple of the typical step are a gap:
#: neither the power nor the counter across it is compared [-]
ENERGY_MAX_SPAN_FACTOR = 3.0
#: a counter that falls by more than this was reset or rolled over [Wh]
COUNTER_RESET_MIN_DROP_WH = 0.5
#: orientation: at most this many clear days are fitted [-]
ORIENTATION_MAX_DAYS = 12
#: a day is clear when its total variation is at most this times twice its peak [-]
ORIENTATION_MAX_ROUGHNESS = 1.3
#: azimuth difference that is a mismatch (ignored when both tilts are below 15 deg) [deg]
ORIENTATION_AZIMUTH_TOL_DEG = 45.0
#: tilt difference that is a mismatch [deg]
ORIENTATION_TILT_TOL_DEG = 30.0
#: ... and the metadata's fit error must exceed the best fit's by this factor [-]
ORIENTATION_MIN_ERROR_RATIO = 1.5
#: observed peak above this factor of the inverter rating is a rating mismatch [-]
RATING_MAX_FACTOR = 1.05
#: observed peak above this factor of the array's STC rating is a mismatch [-]
RATING_MAX_DC_FACTOR = 1.1
#: percentile of power taken as the observed peak (robust to single spikes) [%]
RATING_PEAK_PERCENTILE = 99.9


@dataclass(frozen=True)
class Thresholds:
    """Every threshold of the checks; defaults are the module constants.

    Build one from a mapping with :meth:`from_mapping` (unknown keys are an error).
    """

    daylight_min_elevation_deg: float = DAYLIGHT_MIN_ELEVATION_DEG
    night_max_elevation_deg: float = NIGHT_MAX_ELEVATION_DEG
    outage_min_clearsky_ghi: float = OUTAGE_MIN_CLEARSKY_GHI
    outage_max_p_w: float = OUTAGE_MAX_P_W
    outage_min_duration_s: float = OUTAGE_MIN_DURATION_S
    outage_min_duration_site_s: float = OUTAGE_MIN_DURATION_SITE_S
    site_producing_share: float = SITE_PRODUCING_SHARE
    production_min_p_w: float = PRODUCTION_MIN_P_W
    commissioning_min_s: float = COMMISSIONING_MIN_S
    sensor_zero_min_run: int = SENSOR_ZERO_MIN_RUN
    sensor_site_max_diff_k: float = SENSOR_SITE_MAX_DIFF_K
    stuck_min_duration_s: float = STUCK_MIN_DURATION_S
    stuck_min_readings: int = STUCK_MIN_READINGS
    stuck_min_p_w: float = STUCK_MIN_P_W
    stuck_decimals: int = STUCK_DECIMALS
    spike_rating_factor: float = SPIKE_RATING_FACTOR
    spike_jump_share: float = SPIKE_JUMP_SHARE
    spike_half_window: int = SPIKE_HALF_WINDOW
    negative_min_p_w: float = NEGATIVE_MIN_P_W
    night_min_p_w: float = NIGHT_MIN_P_W
    duplicate_max_step_share: float = DUPLICATE_MAX_STEP_SHARE
    irregular_max_phase_share: float = IRREGULAR_MAX_PHASE_SHARE
    irregular_free_running_share: float = IRREGULAR_FREE_RUNNING_SHARE
    irregular_native_share: float = IRREGULAR_NATIVE_SHARE
    dst_tolerance_steps: float = DST_TOLERANCE_STEPS
    clock_jump_tolerance_steps: float = CLOCK_JUMP_TOLERANCE_STEPS
    clock_jump_max_s: float = CLOCK_JUMP_MAX_S
    clock_jump_min_gain: float = CLOCK_JUMP_MIN_GAIN
    clock_jump_min_corr: float = CLOCK_JUMP_MIN_CORR
    clock_jump_max_unexplained_ratio: float = CLOCK_JUMP_MAX_UNEXPLAINED_RATIO
    clock_jump_counter_min_p_w: float = CLOCK_JUMP_COUNTER_MIN_P_W
    clock_jump_counter_max_share: float = CLOCK_JUMP_COUNTER_MAX_SHARE
    clipping_tolerance_share: float = CLIPPING_TOLERANCE_SHARE
    clipping_tolerance_w: float = CLIPPING_TOLERANCE_W
    clipping_min_duration_s: float = CLIPPING_MIN_DURATION_S
    clipping_min_readings: int = CLIPPING_MIN_READINGS
    clipping_max_break_s: float = CLIPPING_MAX_BREAK_S
    clipping_min_potential_share: float = CLIPPING_MIN_POTENTIAL_SHARE
    clipping_min_swing_share: float = CLIPPING_MIN_SWING_SHARE
    clipping_level_percentile: float = CLIPPING_LEVEL_PERCENTILE
    clipping_rescale_percentile: float = CLIPPING_RESCALE_PERCENTILE
    clipping_rescale_min_ratio: float = CLIPPING_RESCALE_MIN_RATIO
    inverted_min_p_w: float = INVERTED_MIN_P_W
    inverted_min_ratio: float = INVERTED_MIN_RATIO
    inverted_min_wh: float = INVERTED_MIN_WH
    inverted_min_corr: float = INVERTED_MIN_CORR
    inverted_day_night_ratio: float = INVERTED_DAY_NIGHT_RATIO
    energy_mismatch_max_share: float = ENERGY_MISMATCH_MAX_SHARE
    energy_mismatch_min_wh: float = ENERGY_MISMATCH_MIN_WH
    energy_max_span_factor: float = ENERGY_MAX_SPAN_FACTOR
    counter_reset_min_drop_wh: float = COUNTER_RESET_MIN_DROP_WH
    orientation_max_days: int = ORIENTATION_MAX_DAYS
    orientation_max_roughness: float = ORIENTATION_MAX_ROUGHNESS
    orientation_azimuth_tol_deg: float = ORIENTATION_AZIMUTH_TOL_DEG
    orientation_tilt_tol_deg: float = ORIENTATION_TILT_TOL_DEG
    orientation_min_error_ratio: float = ORIENTATION_MIN_ERROR_RATIO
    rating_max_factor: float = RATING_MAX_FACTOR
    rating_max_dc_factor: float = RATING_MAX_DC_FACTOR
    rating_peak_percentile: float = RATING_PEAK_PERCENTILE

    @classmethod
    def from_mapping(cls, values: dict[str, Any], *, where: str = "config") -> Thresholds:
        """Defaults overridden by ``values`` (threshold name -> number)."""
        return cls().updated(values, where=where)

    def updated(self, values: dict[str, Any], *, where: str = "config") -> Thresholds:
        """A copy with ``values`` overriding; an unknown name, or a value outside the range of
        the threshold's kind (:data:`THRESHOLD_KINDS`), is a ConfigError naming it."""
        fields = {f.name: f for f in dataclasses.fields(self)}
        if not isinstance(values, dict):
            raise ConfigError(f"{where}: validate thresholds must be a table of name = number")
        changes = {}
        for name, value in values.items():
            if name not in fields:
                raise ConfigError(
                    f"{where}: unknown validate threshold {name!r}; known: "
                    + ", ".join(sorted(fields))
                )
            changes[name] = check_threshold(
                name,
                value,
                THRESHOLD_KINDS.get(name),
                integer=fields[name].type == "int",
                where=where,
            )
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


#: The kind of every threshold: which values it may take (see :mod:`mpvbench.validate._kinds`;
#: a new threshold declares its kind by a line here).
THRESHOLD_KINDS: dict[str, str] = {
    "daylight_min_elevation_deg": "elevation",
    "night_max_elevation_deg": "elevation",
    "outage_min_clearsky_ghi": "irradiance",
    "outage_max_p_w": "power",
    "outage_min_duration_s": "duration",
    "outage_min_duration_site_s": "duration",
    "site_producing_share": "share",
    "production_min_p_w": "power",
    "commissioning_min_s": "duration",
    "sensor_zero_min_run": "count",
    "sensor_site_max_diff_k": "kelvin",
    "stuck_min_duration_s": "duration",
    "stuck_min_readings": "count",
    "stuck_min_p_w": "power",
    "stuck_decimals": "decimals",
    "spike_rating_factor": "factor",
    "spike_jump_share": "share",
    "spike_half_window": "count",
    "negative_min_p_w": "power",
    "night_min_p_w": "power",
    "duplicate_max_step_share": "share",
    "irregular_max_phase_share": "share",
    "irregular_free_running_share": "share",
    "irregular_native_share": "share",
    "dst_tolerance_steps": "steps",
    "clock_jump_tolerance_steps": "steps",
    "clock_jump_max_s": "duration",
    "clock_jump_min_gain": "gain",
    "clock_jump_min_corr": "correlation",
    "clock_jump_max_unexplained_ratio": "share",
    "clock_jump_counter_min_p_w": "power",
    "clock_jump_counter_max_share": "share",
    "clipping_tolerance_share": "share",
    "clipping_tolerance_w": "power",
    "clipping_min_duration_s": "duration",
    "clipping_min_readings": "count",
    "clipping_max_break_s": "duration",
    "clipping_min_potential_share": "share",
    "clipping_min_swing_share": "share",
    "clipping_level_percentile": "percentile",
    "clipping_rescale_percentile": "percentile",
    "clipping_rescale_min_ratio": "factor",
    "inverted_min_p_w": "power",
    "inverted_min_ratio": "factor",
    "inverted_min_wh": "energy",
    "inverted_min_corr": "correlation",
    "inverted_day_night_ratio": "factor",
    "energy_mismatch_max_share": "share",
    "energy_mismatch_min_wh": "energy",
    "energy_max_span_factor": "factor",
    "counter_reset_min_drop_wh": "energy",
    "orientation_max_days": "count",
    "orientation_max_roughness": "factor",
    "orientation_azimuth_tol_deg": "angle",
    "orientation_tilt_tol_deg": "angle",
    "orientation_min_error_ratio": "factor",
    "rating_max_factor": "factor",
    "rating_max_dc_factor": "factor",
    "rating_peak_percentile": "percentile",
}


@dataclass(frozen=True)
class SystemInfo:
    """The metadata of one system that the checks use (a row of the ``systems`` table)."""

    system_id: str
    site: str | None = None
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    timezone: str | None = None
    tilt_deg: float | None = None
    azimuth_deg: float | None = None
    ac_power_w: float | None = None
    dc_power_w: float | None = None
    module_wp: float | None = None
    module_count: int | None = None

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> SystemInfo:
        kw = {}
        for f in dataclasses.fields(cls):
            v = row.get(f.name)
            kw[f.name] = None if v is None or (isinstance(v, float) and np.isnan(v)) else v
        if kw.get("dc_power_w") is None and kw.get("module_wp") and kw.get("module_count"):
            kw["dc_power_w"] = float(kw["module_wp"]) * int(kw["module_count"])
        return cls(**kw)

    @property
    def located(self) -> bool:
        return self.latitude_deg is not None and self.longitude_deg is not None


# -- sun ---------------------------------------------------------------------------------------


@dataclass
class SunData:
    """Sun at each reading's interval midpoint (``extra``: the 5-minute grid it came from)."""

    elevation_deg: np.ndarray
    ghi_clearsky: np.ndarray  # [W/m^2]
    extra: dict = field(default_factory=dict)


_GRID_S = 300  # solar position on a 5-minute grid, interpolated (the sun moves 1.25 deg)


def _epoch_s(ts: pd.Series | pd.DatetimeIndex) -> np.ndarray:
    values = pd.DatetimeIndex(ts).as_unit("us").asi8
    return values.astype(np.float64) / 1e6


def _midpoints(readings: pd.DataFrame) -> np.ndarray:
    t = _epoch_s(readings["ts"])
    if "interval_s" in readings:
        half = np.nan_to_num(readings["interval_s"].to_numpy(dtype=float, na_value=np.nan)) / 2
        t = t + half
    return t


def _grid(t_lo: float, t_hi: float) -> pd.DatetimeIndex:
    lo = np.floor(t_lo / _GRID_S) * _GRID_S
    hi = np.ceil(t_hi / _GRID_S) * _GRID_S + _GRID_S
    return pd.date_range(
        pd.Timestamp(lo, unit="s", tz="UTC"), pd.Timestamp(hi, unit="s", tz="UTC"), freq="300s"
    )


def sun_data(t_s: np.ndarray, system: SystemInfo) -> SunData:
    """pvlib solar position and Ineichen clear-sky GHI at epoch seconds ``t_s`` [s].

    Evaluated on a 5-minute grid and linearly interpolated: the sun moves 1.25 deg in 5 min, so
    the interpolation error in elevation is below 0.01 deg.
    """
    if not system.located or len(t_s) == 0:
        n = len(t_s)
        return SunData(np.full(n, np.nan), np.full(n, np.nan))
    grid = _grid(float(t_s.min()), float(t_s.max()))
    loc = pvlib.location.Location(float(system.latitude_deg), float(system.longitude_deg))
    sp = loc.get_solarposition(grid)
    cs = loc.get_clearsky(grid, model="ineichen", solar_position=sp)
    xg = grid.asi8.astype(np.float64) / 1e9
    elev = np.interp(t_s, xg, sp["apparent_elevation"].to_numpy())
    ghi = np.interp(t_s, xg, cs["ghi"].to_numpy())
    return SunData(elev, ghi, {"grid": grid, "solpos": sp, "clearsky": cs})


def daylight(sun: SunData, th: Thresholds) -> np.ndarray:
    """Readings with the sun above :data:`DAYLIGHT_MIN_ELEVATION_DEG`."""
    return np.nan_to_num(sun.elevation_deg, nan=-90.0) > th.daylight_min_elevation_deg


def night(sun: SunData, th: Thresholds) -> np.ndarray:
    """Readings with the sun below :data:`NIGHT_MAX_ELEVATION_DEG` (no production possible)."""
    return np.nan_to_num(sun.elevation_deg, nan=90.0) < th.night_max_elevation_deg


# -- helpers -----------------------------------------------------------------------------------


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) positions of the True runs of ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def typical_step_s(t_s: np.ndarray) -> float:
    """Median spacing of the stamps [s] (NaN with fewer than two readings)."""
    if len(t_s) < 2:
        return float("nan")
    return float(np.median(np.diff(t_s)))


def _series(mask: np.ndarray, readings: pd.DataFrame) -> pd.Series:
    return pd.Series(np.asarray(mask, dtype=bool), index=readings.index)


# -- power checks ------------------------------------------------------------------------------


def outage(
    readings: pd.DataFrame,
    sun: SunData,
    th: Thresholds,
    *,
    site_producing: np.ndarray | None = None,
    exclude: np.ndarray | None = None,
) -> pd.Series:
    """No production in daylight for a sustained period while the clear-sky potential is high.

    A run of readings with ``p_w <= OUTAGE_MAX_P_W`` among the readings whose clear-sky GHI
    exceeds :data:`OUTAGE_MIN_CLEARSKY_GHI` (readings of low potential neither count nor break
    the run) is an outage when it lasts :data:`OUTAGE_MIN_DURATION_S`, or
    :data:`OUTAGE_MIN_DURATION_SITE_S` when a same-site system produced during it.

    Parameters
    ----------
    site_producing : numpy.ndarray of bool, optional
        Per reading: another system of the site produced at that time.
    exclude : numpy.ndarray of bool, optional
        Readings already explained (not yet commissioned, decommissioned).
    """
    p = readings["p_w"].to_numpy(dtype=float)
    potential = np.nan_to_num(sun.ghi_clearsky) > th.outage_min_clearsky_ghi
    if exclude is not None:
        potential &= ~exclude
    pos = np.flatnonzero(potential)
    out = np.zeros(len(p), dtype=bool)
    if len(pos) == 0:
        return _series(out, readings)
    t = _epoch_s(readings["ts"])
    zero = p[pos] <= th.outage_max_p_w
    starts, ends = _runs(zero)
    site = site_producing[pos] if site_producing is not None else np.zeros(len(pos), bool)
    step = typical_step_s(t)
    for a, b in zip(starts, ends):
        idx = pos[a:b]
        # duration counted in daylight readings only (nights inside the run do not count)
        duration = (b - a) * (step if np.isfinite(step) else 0.0)
        duration = min(duration, t[idx[-1]] - t[idx[0]] + step)
        needed = th.outage_min_duration_site_s if site[a:b].any() else th.outage_min_duration_s
        if duration >= needed:
            out[idx] = True
    return _series(out, readings)


def commissioning(
    readings: pd.DataFrame, th: Thresholds, *, p_w: np.ndarray | None = None
) -> tuple[pd.Series, pd.Series]:
    """Leading and trailing spans without production: not yet commissioned, decommissioned.

    ``p_w`` [W], optional: the power to judge instead of the readings' (generation positive,
    e.g. the negated power of days an :func:`inverted_sign` meter counts negative).

    Returns
    -------
    (not_commissioned, decommissioned) : pandas.Series of bool
        The readings before the first and after the last reading above
        :data:`PRODUCTION_MIN_P_W`, where that span lasts :data:`COMMISSIONING_MIN_S`.
    """
    p = readings["p_w"].to_numpy(dtype=float) if p_w is None else np.asarray(p_w, dtype=float)
    t = _epoch_s(readings["ts"])
    n = len(p)
    lead = np.zeros(n, dtype=bool)
    trail = np.zeros(n, dtype=bool)
    producing = np.flatnonzero(p > th.production_min_p_w)
    if n == 0:
        return _series(lead, readings), _series(trail, readings)
    if len(producing) == 0:
        if t[-1] - t[0] >= th.commissioning_min_s:
            lead[:] = True  # never produced: the whole span is before commissioning
        return _series(lead, readings), _series(trail, readings)
    first, last = producing[0], producing[-1]
    if first > 0 and t[first] - t[0] >= th.commissioning_min_s:
        lead[:first] = True
    if last < n - 1 and t[-1] - t[last] >= th.commissioning_min_s:
        trail[last + 1 :] = True
    return _series(lead, readings), _series(trail, readings)


def stuck(
    readings: pd.DataFrame, th: Thresholds, *, plateau: np.ndarray | None = None
) -> pd.Series:
    """Power frozen at one non-zero value for :data:`STUCK_MIN_DURATION_S` or longer.

    :func:`pvanalytics.quality.gaps.stale_values_round` with a window of the readings in that
    duration (at least :data:`STUCK_MIN_READINGS`), marking the whole run; only values above
    :data:`STUCK_MIN_P_W` count (night zeros and standby repeat legitimately).

    Parameters
    ----------
    plateau : numpy.ndarray of bool, optional
        Readings an inverter limit explains (on the clipping level while the clear-sky
        potential exceeds it: :func:`mpvbench.validate.clipping.plateau_candidates`). A frozen
        run is not stuck when no more than :data:`STUCK_MIN_DURATION_S` of it lies outside
        them (the plateau's edges, where the modelled potential crosses the level); a run that
        goes on where no limit can explain it is stuck as a whole: one frozen value.
    """
    p = readings["p_w"].astype(float).reset_index(drop=True)
    t = _epoch_s(readings["ts"])
    step = typical_step_s(t)
    if not np.isfinite(step) or step <= 0:
        return _series(np.zeros(len(p), bool), readings)
    window = max(th.stuck_min_readings, int(np.ceil(th.stuck_min_duration_s / step)))
    if len(p) < window:
        return _series(np.zeros(len(p), bool), readings)
    stale = stale_values_round(p, window=window, decimals=th.stuck_decimals, mark="all")
    mask = stale.to_numpy(dtype=bool) & (p.to_numpy() > th.stuck_min_p_w)
    if plateau is not None and mask.any():
        plateau = np.asarray(plateau, dtype=bool)
        for a, b in zip(*_runs(mask)):
            unexplained = int((~plateau[a:b]).sum())
            if unexplained * step < th.stuck_min_duration_s:
                mask[a:b] = False  # an inverter limit holds the power there
    return _series(mask, readings)


def spike(readings: pd.DataFrame, system: SystemInfo, th: Thresholds) -> pd.Series:
    """Short excursions above the inverter rating (a sustained excess is a rating mismatch).

    A reading above :data:`SPIKE_RATING_FACTOR` x ``ac_power_w`` that also exceeds the median of
    its :data:`SPIKE_HALF_WINDOW` neighbours on each side by :data:`SPIKE_JUMP_SHARE` x rating.
    """
    p = readings["p_w"].to_numpy(dtype=float)
    rating = system.ac_power_w
    if not rating or len(p) == 0:
        return _series(np.zeros(len(p), bool), readings)
    above = p > th.spike_rating_factor * rating
    if not above.any():
        return _series(above, readings)
    k = th.spike_half_window
    s = pd.Series(p)
    # median of the neighbours without the reading itself
    left = s.shift(1).rolling(k, min_periods=1).median()
    right = s[::-1].shift(1).rolling(k, min_periods=1).median()[::-1]
    neighbours = np.fmin(left.to_numpy(), right.to_numpy())
    jump = p - np.nan_to_num(neighbours, nan=0.0) > th.spike_jump_share * rating
    return _series(above & jump, readings)


def negative_power(readings: pd.DataFrame, th: Thresholds) -> pd.Series:
    """Power below :data:`NEGATIVE_MIN_P_W` (more than a microinverter's standby draw)."""
    return _series(readings["p_w"].to_numpy(dtype=float) < th.negative_min_p_w, readings)


def night_production(readings: pd.DataFrame, sun: SunData, th: Thresholds) -> pd.Series:
    """Power above :data:`NIGHT_MIN_P_W` while the sun is below :data:`NIGHT_MAX_ELEVATION_DEG`
    (a clock or time-zone error, or a meter counting something else)."""
    p = readings["p_w"].to_numpy(dtype=float)
    return _series(night(sun, th) & (p > th.night_min_p_w), readings)


def _solar_day(t_s: np.ndarray, system: SystemInfo) -> np.ndarray:
    """Day number of each stamp [s] on the local solar clock (days break at solar midnight)."""
    lon = float(system.longitude_deg) if system.longitude_deg is not None else 0.0
    return np.floor((t_s + lon / 15.0 * 3600.0) / 86400.0).astype(np.int64)


def _local_day(t_s: np.ndarray, system: SystemInfo) -> np.ndarray:
    """Day number of each stamp [s] on the system's local calendar (its ``timezone``, DST
    included), else on the solar clock."""
    if not system.timezone or len(t_s) == 0:
        return _solar_day(t_s, system)
    ts = pd.DatetimeIndex(pd.to_datetime(np.asarray(t_s) * 1e9, utc=True))
    offset = (ts.tz_convert(system.timezone).tz_localize(None) - ts.tz_localize(None)).asi8 / 1e9
    return np.floor((np.asarray(t_s) + offset) / 86400.0).astype(np.int64)


def _weights_s(t_s: np.ndarray, span_max_s: float) -> np.ndarray:
    """Time each reading stands for [s]: to the next reading, at most ``span_max_s``."""
    if len(t_s) == 0:
        return np.zeros(0)
    dt = np.diff(t_s, append=t_s[-1])
    dt[-1] = np.median(dt[:-1]) if len(dt) > 1 else 0.0
    return np.clip(dt, 0.0, span_max_s)


def inverted_sign(
    readings: pd.DataFrame, sun: SunData, system: SystemInfo, th: Thresholds
) -> tuple[pd.Series, dict]:
    """Days whose daylight power is mostly negative with a clear-sky shape: a meter that counts
    generation as negative (the hint: ``invert_power = true`` in ``systems.toml``).

    Per solar day, the daylight readings' negative energy (below
    :data:`INVERTED_MIN_P_W`) must be at least :data:`INVERTED_MIN_WH` and
    :data:`INVERTED_MIN_RATIO` times their positive energy, the negated power must correlate
    with the clear-sky GHI by :data:`INVERTED_MIN_CORR`, and the mean negative power by day must
    be :data:`INVERTED_DAY_NIGHT_RATIO` times that at night (a load draws by night too). Days
    without production either way (no daylight energy above the minimum) take the verdict of
    the day before them (of the first decided day at the start).

    Returns
    -------
    (mask, info)
        ``mask``: every reading of an inverted day; ``info``: ``days`` (decided),
        ``inverted_days``, ``corr`` (median over the inverted days).
    """
    p = readings["p_w"].to_numpy(dtype=float)
    n = len(p)
    info: dict = {"days": 0, "inverted_days": 0}
    out = np.zeros(n, dtype=bool)
    if n < 10 or not system.located:
        return _series(out, readings), info
    t = _epoch_s(readings["ts"])
    step = typical_step_s(t)
    w = _weights_s(t, th.energy_max_span_factor * step) / 3600.0
    lit = daylight(sun, th) & np.isfinite(p)
    dark = night(sun, th) & np.isfinite(p)
    day = _solar_day(t, system)
    d0 = int(day.min())
    d = day - d0
    n_days = int(d.max()) + 1
    pz = np.nan_to_num(p)
    li = np.flatnonzero(lit)
    dl, pl, wl = d[li], pz[li], w[li]
    gl = np.nan_to_num(sun.ghi_clearsky[li])
    neg_l = np.where(pl < -th.inverted_min_p_w, -pl, 0.0)
    pos_l = np.where(pl > th.inverted_min_p_w, pl, 0.0)

    def per_day(values, days=dl):
        return np.bincount(days, weights=values, minlength=n_days)

    neg_wh, pos_wh = per_day(neg_l * wl), per_day(pos_l * wl)
    cnt = np.bincount(dl, minlength=n_days).astype(float)
    x = -pl
    sx, sy = per_day(x), per_day(gl)
    sxx, syy, sxy = per_day(x * x), per_day(gl * gl), per_day(x * gl)
    di = np.flatnonzero(dark)
    neg_d = np.clip(-pz[di], 0.0, None)
    neg_d = np.where(neg_d > th.inverted_min_p_w, neg_d, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sxy - sx * sy / cnt
        var = (sxx - sx * sx / cnt) * (syy - sy * sy / cnt)
        corr = np.where(var > 0, cov / np.sqrt(var), np.nan)
        mean_neg_day = per_day(neg_l) / cnt
        n_night = np.bincount(d[di], minlength=n_days).astype(float)
        night_all = float(neg_d.mean()) if len(di) else 0.0
        mean_neg_night = np.where(
            n_night > 0, per_day(neg_d, d[di]) / np.maximum(n_night, 1), night_all
        )
    decided = (neg_wh >= th.inverted_min_wh) | (pos_wh >= th.inverted_min_wh)
    inverted = (
        decided
        & (neg_wh >= th.inverted_min_wh)
        & (neg_wh >= th.inverted_min_ratio * pos_wh)
        & (np.nan_to_num(corr) >= th.inverted_min_corr)
        & (mean_neg_day >= th.inverted_day_night_ratio * mean_neg_night)
    )
    info["days"] = int(decided.sum())
    info["inverted_days"] = int(inverted.sum())
    if not inverted.any():
        return _series(out, readings), info
    info["corr"] = float(np.nanmedian(corr[inverted]))
    state = pd.Series(np.where(decided, inverted.astype(float), np.nan)).ffill().bfill()
    verdict = state.to_numpy() > 0.5
    return _series(verdict[d], readings), info


def sensor_offline(
    readings: pd.DataFrame, th: Thresholds, *, site_median_c: np.ndarray | None = None
) -> pd.Series:
    """Temperature sensor offline: runs of exactly 0.0 degC, or far from the site's other plugs.

    Parameters
    ----------
    site_median_c : numpy.ndarray, optional
        Per reading: median temperature of the site's other plugs at that time [degC] (NaN
        where unknown).
    """
    if "temp_c" not in readings:
        return _series(np.zeros(len(readings), bool), readings)
    temp = readings["temp_c"].to_numpy(dtype=float, na_value=np.nan)
    zero = temp == 0.0
    out = np.zeros(len(temp), dtype=bool)
    starts, ends = _runs(zero)
    for a, b in zip(starts, ends):
        if b - a >= th.sensor_zero_min_run:
            out[a:b] = True
    if site_median_c is not None:
        far = np.abs(temp - site_median_c) > th.sensor_site_max_diff_k
        out |= np.nan_to_num(far, nan=0).astype(bool)
    return _series(out, readings)


# -- time stamps -------------------------------------------------------------------------------


def stamp_checks(readings: pd.DataFrame, th: Thresholds) -> tuple[pd.Series, pd.Series, dict]:
    """Duplicated stamps and stamps off the logger's schedule.

    A reading closer to its predecessor than :data:`DUPLICATE_MAX_STEP_SHARE` x the typical
    step is a duplicated stamp. A reading whose phase on the logger's schedule (its stamp
    modulo the typical step) is more than :data:`IRREGULAR_MAX_PHASE_SHARE` x step away from
    the schedule's phase (the circular mean over about a day around it, so slow drift is not a
    fault) is irregular. A logger with more than :data:`IRREGULAR_FREE_RUNNING_SHARE` such
    stamps runs free (its phase wanders): a step shorter than 1.5 typical steps (longer ones
    are gaps) that is more than that share away from the typical step is then irregular. A logger with more than :data:`IRREGULAR_NATIVE_SHARE` irregular stamps,
    or with fewer than 1 - that share of its steps within 10 % of the typical step, logs on
    events (Home Assistant): its stamps are not flagged, and ``info`` says so.

    Returns
    -------
    (irregular, duplicate, info)
    """
    t = _epoch_s(readings["ts"])
    n = len(t)
    info: dict = {}
    none = _series(np.zeros(n, bool), readings)
    step = typical_step_s(t)
    if n < 3 or not np.isfinite(step) or step <= 0:
        return none, none, info
    info["step_s"] = step
    dt = np.diff(t, prepend=-np.inf)
    duplicate = dt < th.duplicate_max_step_share * step
    theta = (2 * np.pi * np.mod(t, step) / step).astype(np.float32)  # 1e-7 of a step
    window = int(min(max(3, round(86400 / step)), n)) | 1
    c = pd.Series(np.cos(theta)).rolling(window, center=True, min_periods=1).mean().to_numpy()
    s = pd.Series(np.sin(theta)).rolling(window, center=True, min_periods=1).mean().to_numpy()
    ref = np.arctan2(s, c)
    dev = np.abs(np.mod(theta - ref + np.pi, 2 * np.pi) - np.pi) / (2 * np.pi) * step
    del theta, ref, c, s
    irregular = (dev > th.irregular_max_phase_share * step) & ~duplicate
    share = float(irregular.mean())
    info["irregular_share"] = share
    if share > th.irregular_free_running_share:
        # the phase wanders (each poll waits a step after the last one): judge the steps
        steps = dt.copy()
        steps[0] = step
        # a longer step is a gap (after which a free-running logger has no phase to keep)
        irregular = (
            (np.abs(steps - step) > th.irregular_max_phase_share * step)
            & (steps < 1.5 * step)
            & ~duplicate
        )
        info["free_running"] = True
        share = float(irregular.mean())
        info["irregular_share"] = share
    # an event-driven logger has no schedule: most steps differ from the typical one
    on_schedule = float(np.mean(np.abs(dt[1:] - step) <= 0.1 * step))
    info["on_schedule_share"] = on_schedule
    if share > th.irregular_native_share or on_schedule < 1.0 - th.irregular_native_share:
        info["event_driven"] = True
        irregular = np.zeros(n, bool)
    return _series(irregular, readings), _series(duplicate, readings), info


def _dst_changes(t_lo: float, t_hi: float, tz: str) -> list[float]:
    """UTC epochs [s] of the DST changes of ``tz`` within [t_lo, t_hi]."""
    hours = pd.date_range(
        pd.Timestamp(t_lo, unit="s", tz="UTC").floor("h"),
        pd.Timestamp(t_hi, unit="s", tz="UTC").ceil("h"),
        freq="h",
    )
    if len(hours) < 2:
        return []
    offsets = np.array([x.utcoffset().total_seconds() for x in hours.tz_convert(tz)])
    change = np.flatnonzero(np.diff(offsets) != 0) + 1
    return [float(hours[i].value / 1e9) for i in change]


def dst_gap(readings: pd.DataFrame, system: SystemInfo, th: Thresholds) -> pd.Series:
    """A missing or repeated hour at a DST change of the system's time zone.

    Missing: a gap of one hour (+- :data:`DST_TOLERANCE_STEPS` steps) beginning within an hour of
    the change; the readings on both sides of it are flagged. Repeated: the hour after the
    change repeats the power values of the hour before it (a wall-clock hour logged twice);
    the repeated readings are flagged.
    """
    t = _epoch_s(readings["ts"])
    out = np.zeros(len(t), dtype=bool)
    if not system.timezone or len(t) < 3:
        return _series(out, readings)
    step = typical_step_s(t)
    tol = th.dst_tolerance_steps * step
    p = readings["p_w"].to_numpy(dtype=float)
    for change in _dst_changes(t[0], t[-1], system.timezone):
        i = int(np.searchsorted(t, change - 3600.0))
        j = int(np.searchsorted(t, change + 3600.0))
        for k in range(max(i, 1), min(j + 1, len(t))):
            gap = t[k] - t[k - 1]
            if abs(gap - step - 3600.0) <= tol:
                out[k - 1] = out[k] = True
        before = (t >= change - 3600.0) & (t < change)
        after = (t >= change) & (t < change + 3600.0)
        if before.sum() >= 4 and before.sum() == after.sum():
            pb, pa = p[before], p[after]
            if np.any(pb != 0.0) and np.array_equal(pb, pa):
                out[after] = True
    return _series(out, readings)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 6 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return float("nan")
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def clock_jump(
    readings: pd.DataFrame,
    sun: SunData,
    th: Thresholds,
    *,
    reference: pd.Series | None = None,
) -> pd.Series:
    """Segments whose clock ran whole hours off while the data went on: backward steps in file
    order (a repeated hour), or a forward jump of whole hours (a skipped hour) after which the
    data continue where they were.

    A logger gap that simply resumes (on the hour or not) is no clock jump: its stamps are
    right. A forward jump is confirmed only by evidence that the data continued through it:

    - the energy counter: across the jump it advanced by less than
      :data:`CLOCK_JUMP_COUNTER_MAX_SHARE` of the energy the stamps' gap would hold at the
      power on both sides (both above :data:`CLOCK_JUMP_COUNTER_MIN_P_W`) — the meter saw one
      step pass, not an hour (a clipped segment, flat at the rating, is found this way too);
    - the day profile: the segment's power correlates better with the reference shifted back
      by the jump than unshifted, by :data:`CLOCK_JUMP_MIN_GAIN`; or the shifted reference fits
      it well (:data:`CLOCK_JUMP_MIN_CORR`) and leaves at most
      :data:`CLOCK_JUMP_MAX_UNEXPLAINED_RATIO` of the variance unexplained that the unshifted
      one leaves (on a clear day the shape an hour off still correlates by 0.9 or more).

    Parameters
    ----------
    reference : pandas.Series, optional
        Power of a same-site system [W] on a regular UTC index (1-minute means); without one
        the clear-sky GHI is the reference shape.
    """
    n = len(readings)
    out = np.zeros(n, dtype=bool)
    if n < 10 or "source_row" not in readings:
        return _series(out, readings)
    t = _epoch_s(readings["ts"])
    step = typical_step_s(t)
    tol = th.clock_jump_tolerance_steps * step
    p = readings["p_w"].to_numpy(dtype=float)
    files = None
    if "source_file" in readings:
        sf = readings["source_file"]
        sf = sf if isinstance(sf.dtype, pd.CategoricalDtype) else sf.astype("category")
        files = sf.cat.codes.to_numpy()
    rows = readings["source_row"].to_numpy(dtype=np.int64)
    order = np.lexsort((rows, files)) if files is not None else np.argsort(rows, kind="stable")
    e = (
        readings["e_wh"].to_numpy(dtype=float, na_value=np.nan)
        if "e_wh" in readings
        else np.full(n, np.nan)
    )

    def _counter_continued(i: int, j: int) -> bool:
        """The counter from reading i to j advanced by a step's energy, not the stamps' gap's."""
        de = e[j] - e[i]
        if not np.isfinite(de) or de < 0 or min(p[i], p[j]) < th.clock_jump_counter_min_p_w:
            return False
        gap_wh = 0.5 * (p[i] + p[j]) * (t[j] - t[i]) / 3600.0
        return bool(de <= th.clock_jump_counter_max_share * gap_wh)

    tf = t[order]
    same_file = np.ones(n, dtype=bool)
    if files is not None:
        ff = files[order]
        same_file[1:] = ff[1:] == ff[:-1]
    same_file[0] = False
    dtf = np.diff(tf, prepend=np.nan)
    # backward steps in file order: flag until the clock passes the stamp before the step
    for k in np.flatnonzero(same_file & (dtf < -0.5 * step)):
        resume = tf[k - 1]
        m = k
        while m < n and same_file[m] and tf[m] <= resume:
            out[order[m]] = True
            m += 1
    # forward jumps of whole hours in file order
    hours = np.round((dtf - step) / 3600.0)
    cand = np.flatnonzero(same_file & (hours >= 1) & (np.abs(dtf - step - hours * 3600.0) <= tol))
    for k in cand:
        shift = hours[k] * 3600.0
        m = k + 1
        while (
            m < n
            and same_file[m]
            and 0 < dtf[m] <= 5 * step
            and tf[m] - tf[k] < th.clock_jump_max_s
        ):
            m += 1
        seg = order[k:m]
        if len(seg) < 6:
            continue
        ts_seg = t[seg]
        if reference is not None and len(reference):
            ref_index = _epoch_s(reference.index)
            ref_now = np.interp(ts_seg, ref_index, reference.to_numpy(), left=np.nan, right=np.nan)
            ref_back = np.interp(
                ts_seg - shift, ref_index, reference.to_numpy(), left=np.nan, right=np.nan
            )
        else:
            ghi = np.nan_to_num(sun.ghi_clearsky)
            ref_now = ghi[seg]
            ref_back = np.interp(ts_seg - shift, t, ghi)
        c_now, c_back = _corr(p[seg], ref_now), _corr(p[seg], ref_back)
        gain = c_back - c_now if np.isfinite(c_back) and np.isfinite(c_now) else float("nan")
        better = gain >= th.clock_jump_min_gain or (
            c_back >= th.clock_jump_min_corr
            and 1.0 - c_back**2 <= th.clock_jump_max_unexplained_ratio * (1.0 - c_now**2)
        )
        if better or _counter_continued(order[k - 1], order[k]):
            out[seg] = True
    return _series(out, readings)


# -- metadata against data ---------------------------------------------------------------------


def _quarter_hour_means(readings: pd.DataFrame) -> pd.Series:
    s = pd.Series(readings["p_w"].to_numpy(dtype=float), index=pd.DatetimeIndex(readings["ts"]))
    return s.resample("15min").mean()


def estimate_orientation(
    readings: pd.DataFrame, system: SystemInfo, th: Thresholds, *, exclude=None
) -> dict | None:
    """The tilt and azimuth whose clear-sky plane-of-array shape best fits the clearest days.

    The clearest days are those whose 15-minute power curve is smooth (total variation at most
    :data:`ORIENTATION_MAX_ROUGHNESS` x twice the day's peak) with at least half the best
    day's energy; on them, a least-squares scale of pvlib's Ineichen clear-sky POA (isotropic
    sky) is fitted for every tilt (0-90 deg, 5 deg steps) and azimuth (45-315 deg, 5 deg
    steps). Readings near the inverter rating (clipping) are left out.

    Returns
    -------
    dict or None
        ``tilt_deg``, ``azimuth_deg``, ``error`` (relative RMS error of the best fit),
        ``error_metadata`` (at the metadata's orientation), ``days`` (dates used); None when
        no clear day is found or the system has no coordinates.
    """
    if not system.located or len(readings) == 0:
        return None
    frame = readings
    if exclude is not None and exclude.any():
        frame = readings[~np.asarray(exclude)]
    q = _quarter_hour_means(frame).dropna()
    if len(q) < 96:
        return None
    tz = system.timezone or "UTC"
    day = q.index.tz_convert(tz).normalize()
    by_day = q.groupby(day)
    stats = pd.DataFrame(
        {
            "energy": by_day.sum(),
            "peak": by_day.max(),
            "tv": by_day.apply(lambda x: np.abs(np.diff(x.to_numpy())).sum()),
            "n": by_day.size(),
        }
    )
    stats = stats[(stats.n >= 80) & (stats.peak > 0)]
    if stats.empty:
        return None
    rough = stats.tv / (2 * stats.peak)
    good = stats[
        (rough <= th.orientation_max_roughness) & (stats.energy >= 0.5 * stats.energy.max())
    ]
    if good.empty:
        return None
    days = good.sort_values("energy", ascending=False).index[: th.orientation_max_days]
    sel = q[day.isin(days)]
    t_mid = sel.index + pd.Timedelta("7.5min")
    loc = pvlib.location.Location(float(system.latitude_deg), float(system.longitude_deg))
    sp = loc.get_solarposition(t_mid)
    cs = loc.get_clearsky(t_mid, model="ineichen", solar_position=sp)
    p = sel.to_numpy()
    keep = (sp["apparent_elevation"].to_numpy() > 3.0) & np.isfinite(p)
    if system.ac_power_w:
        keep &= p < 0.95 * system.ac_power_w
    if keep.sum() < 20:
        return None
    zen = sp["apparent_zenith"].to_numpy()[keep]
    az_sun = sp["azimuth"].to_numpy()[keep]
    dni, ghi, dhi = (cs[c].to_numpy()[keep] for c in ("dni", "ghi", "dhi"))
    p = p[keep]

    def fit_error(tilt: float, azimuth: float) -> float:
        poa = pvlib.irradiance.get_total_irradiance(
            tilt, azimuth, zen, az_sun, dni, ghi, dhi, model="isotropic"
        )["poa_global"]
        x = np.nan_to_num(np.asarray(poa, dtype=float))
        denom = float(x @ x)
        if denom <= 0:
            return float("inf")
        k = float(x @ p) / denom
        return float(np.sqrt(np.mean((p - k * x) ** 2)) / max(np.mean(p), 1e-9))

    best = (float("inf"), None, None)
    for tilt in np.arange(0.0, 90.1, 5.0):
        for az in np.arange(45.0, 315.1, 5.0) if tilt > 0 else [180.0]:
            e = fit_error(tilt, az)
            if e < best[0]:
                best = (e, float(tilt), float(az))
    meta = None
    if system.tilt_deg is not None and system.azimuth_deg is not None:
        meta = fit_error(float(system.tilt_deg), float(system.azimuth_deg))
    return {
        "tilt_deg": best[1],
        "azimuth_deg": best[2],
        "error": best[0],
        "error_metadata": meta,
        "days": [d.strftime("%Y-%m-%d") for d in sorted(days)],
    }


def orientation_mismatch(
    estimate: dict | None, system: SystemInfo, th: Thresholds
) -> tuple[bool, str]:
    """Whether the production's daily shape contradicts the metadata's tilt and azimuth."""
    if estimate is None:
        return False, "no clear day to estimate the orientation from"
    if system.tilt_deg is None or system.azimuth_deg is None:
        return False, "metadata has no tilt/azimuth"
    d_az = abs((estimate["azimuth_deg"] - system.azimuth_deg + 180.0) % 360.0 - 180.0)
    d_tilt = abs(estimate["tilt_deg"] - system.tilt_deg)
    az_counts = max(estimate["tilt_deg"], system.tilt_deg) >= 15.0
    worse = (estimate["error_metadata"] or 0.0) >= th.orientation_min_error_ratio * max(
        estimate["error"], 1e-3
    )
    bad = worse and (
        (az_counts and d_az > th.orientation_azimuth_tol_deg)
        or d_tilt > th.orientation_tilt_tol_deg
    )
    text = (
        f"production's shape fits tilt {estimate['tilt_deg']:.0f} deg, azimuth "
        f"{estimate['azimuth_deg']:.0f} deg (error {estimate['error']:.2f}); metadata says tilt "
        f"{system.tilt_deg:.0f}, azimuth {system.azimuth_deg:.0f} (error "
        f"{estimate['error_metadata']:.2f}); {len(estimate['days'])} clear days "
        f"{estimate['days'][0]}..{estimate['days'][-1]}"
    )
    return bool(bad), text


def rating_mismatch(
    readings: pd.DataFrame, system: SystemInfo, th: Thresholds, *, exclude=None
) -> tuple[bool, str, float]:
    """Whether the observed peak exceeds the inverter rating or the array's STC rating.

    The peak is the :data:`RATING_PEAK_PERCENTILE` percentile of power (spikes left out).
    Returns (mismatch, detail, peak [W]).
    """
    p = readings["p_w"].to_numpy(dtype=float)
    if exclude is not None:
        p = p[~np.asarray(exclude)]
    p = p[np.isfinite(p)]
    if len(p) == 0:
        return False, "no readings", float("nan")
    peak = float(np.percentile(p, th.rating_peak_percentile))
    problems = []
    if system.ac_power_w and peak > th.rating_max_factor * system.ac_power_w:
        problems.append(
            f"observed peak {peak:.0f} W exceeds the inverter rating {system.ac_power_w:.0f} W"
        )
    if system.dc_power_w and peak > th.rating_max_dc_factor * system.dc_power_w:
        problems.append(
            f"observed peak {peak:.0f} W exceeds the modules' {system.dc_power_w:.0f} Wp"
        )
    if problems:
        return True, "; ".join(problems), peak
    return False, f"observed peak {peak:.0f} W within the ratings", peak
