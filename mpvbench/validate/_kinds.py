"""What values a validate threshold may take, by its kind.

Every threshold of :class:`mpvbench.validate.checks.Thresholds` declares its kind in
:data:`mpvbench.validate.checks.THRESHOLD_KINDS` (threshold name -> kind name); a value from a
``--config`` file, a ``[validate]`` table or the Python API is checked against that kind before
any check runs. A new threshold is covered by adding one line there::

    THRESHOLD_KINDS = {
        ...,
        "clipping_min_duration_s": "duration",
    }

A threshold without a declared kind is still required to be a finite number (an integer where
its field is an ``int``), and ``tests/validate/test_config.py`` fails until it declares one.

The kinds (:data:`KINDS`), with the unit the name of such a threshold ends in:

==============  ==========================================  =====================
kind            valid values                                e.g.
==============  ==========================================  =====================
``duration``    ``0 < x <= 100 years`` [s]                  ``stuck_min_duration_s``
``share``       ``0 <= x <= 1`` [-]                         ``site_producing_share``
``percentile``  ``0 <= x <= 100`` [%]                       ``rating_peak_percentile``
``count``       an integer ``1 <= x <= 10**9`` [-]          ``spike_half_window``
``decimals``    an integer ``0 <= x <= 15`` [-]             ``stuck_decimals``
``power``       ``-10**6 <= x <= 10**6`` [W]                ``outage_max_p_w``
``irradiance``  ``0 <= x <= 2000`` [W/m^2]                  ``outage_min_clearsky_ghi``
``elevation``   ``-90 <= x <= 90`` [deg]                    ``night_max_elevation_deg``
``angle``       ``0 <= x <= 360`` [deg]                     ``orientation_azimuth_tol_deg``
``kelvin``      ``0 < x <= 200`` [K]                        ``sensor_site_max_diff_k``
``factor``      ``0 < x <= 10**6`` [-]                      ``spike_rating_factor``
``steps``       ``0 <= x <= 10**6`` [-] (logger steps)      ``dst_tolerance_steps``
``gain``        ``0 <= x <= 2`` [-] (a correlation gain)    ``clock_jump_min_gain``
``correlation`` ``-1 <= x <= 1`` [-]                        ``inverted_min_corr``
``energy``      ``0 <= x <= 10**9`` [Wh]                    ``energy_mismatch_min_wh``
==============  ==========================================  =====================

Every kind also requires a finite number (no NaN, no infinity) that is not a boolean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from mpvbench.errors import ConfigError

__all__ = ["Kind", "KINDS", "check_threshold"]

_YEAR_S = 365.25 * 86400.0


@dataclass(frozen=True)
class Kind:
    """The valid values of one kind of threshold.

    Attributes
    ----------
    name : str
    low, high : float
        Bounds of the valid range.
    low_open : bool
        The low bound itself is invalid (``x > low``).
    integer : bool
        Only whole numbers.
    unit : str
        Unit of the values, for the messages.
    """

    name: str
    low: float
    high: float
    low_open: bool = False
    integer: bool = False
    unit: str = ""

    def describe(self) -> str:
        low = f"{self.low:g} < x" if self.low_open else f"{self.low:g} <= x"
        what = "an integer" if self.integer else "a number"
        unit = f" [{self.unit}]" if self.unit else ""
        return f"{what} with {low} <= {self.high:g}{unit}"


#: Every kind a threshold may declare (see the module docstring).
KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind("duration", 0.0, 100 * _YEAR_S, low_open=True, unit="s"),
        Kind("share", 0.0, 1.0),
        Kind("percentile", 0.0, 100.0, unit="%"),
        Kind("count", 1.0, 1e9, integer=True),
        Kind("decimals", 0.0, 15.0, integer=True),
        Kind("power", -1e6, 1e6, unit="W"),
        Kind("irradiance", 0.0, 2000.0, unit="W/m^2"),
        Kind("elevation", -90.0, 90.0, unit="deg"),
        Kind("angle", 0.0, 360.0, unit="deg"),
        Kind("kelvin", 0.0, 200.0, low_open=True, unit="K"),
        Kind("factor", 0.0, 1e6, low_open=True),
        Kind("steps", 0.0, 1e6),
        Kind("gain", 0.0, 2.0),
        Kind("correlation", -1.0, 1.0),
        Kind("energy", 0.0, 1e9, unit="Wh"),
    )
}


def check_threshold(
    name: str, value: Any, kind: str | None, *, integer: bool, where: str
) -> float | int:
    """``value`` as the threshold's type, or a :class:`ConfigError` naming key and file.

    Parameters
    ----------
    name : str
        The threshold.
    value : any
        The value given (from TOML or Python).
    kind : str or None
        The threshold's declared kind (a key of :data:`KINDS`); None: any finite number.
    integer : bool
        The threshold's field is an ``int``.
    where : str
        The file (and table) the value came from.
    """
    spec = KINDS.get(kind) if kind is not None else None
    if kind is not None and spec is None:
        raise ConfigError(f"threshold {name}: unknown kind {kind!r}; known: {', '.join(KINDS)}")
    integer = integer or (spec is not None and spec.integer)
    prefix = f"{where}: validate threshold {name} = {value!r}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        want = spec.describe() if spec else ("an integer" if integer else "a number")
        raise ConfigError(f"{prefix} must be {want}, not {type(value).__name__}")
    if not math.isfinite(value):
        raise ConfigError(f"{prefix} is not a finite number")
    if integer and value != int(value):
        raise ConfigError(f"{prefix} must be a whole number")
    if spec is not None:
        too_low = value <= spec.low if spec.low_open else value < spec.low
        if too_low or value > spec.high:
            raise ConfigError(f"{prefix} is out of range: a {spec.name} must be {spec.describe()}")
    elif integer and abs(value) > 2**53:
        raise ConfigError(f"{prefix} is too large for a threshold")
    return int(value) if integer else float(value)
