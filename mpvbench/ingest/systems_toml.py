"""``systems.toml``: describe one's own systems, map raw files and devices to them, override metadata.

.. code-block:: toml

    [sites.pforzheim]                 # any site id
    latitude_deg = 48.8922
    longitude_deg = 8.6946
    timezone = "Europe/Berlin"

    [systems.balcony-1]
    site = "pforzheim"
    format = "shelly-gen2"            # optional; forces the reader (e.g. "generic-csv")
    files = ["balcony-1/*.jsonl*"]    # glob patterns relative to the folder of systems.toml
    device_ids = ["shellyplus1pm-a8032ab12345"]
    invert_power = false
    channel = 0                       # optional: channel of a multi-channel device (or phase "a")
    tilt_deg = 35.0
    azimuth_deg = 180.0               # pvlib convention: 180 = south, 90 = east
    module_count = 2
    module_model = "..."
    module_wp = 410.0
    inverter_model = "Hoymiles HMS-800W-2T"
    ac_power_w = 800.0
    meter_model = "Shelly Plus 1PM"

    [systems.balcony-1.csv]           # generic-csv column mapping (mpvbench.ingest.readers.generic_csv)

Every key is validated: an unknown key or a wrong type is a :class:`~mpvbench.errors.ConfigError`
naming the file, the table and the key. A system inherits ``latitude_deg``, ``longitude_deg``,
``timezone`` and ``coordinates_approximate`` from its site unless it sets them itself.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from mpvbench.errors import ConfigError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = ["SystemsConfig", "load_systems_toml", "parse_systems_toml", "SITE_KEYS", "SYSTEM_KEYS"]

_NUM = (int, float)

#: Keys of a ``[sites.<id>]`` table and their types.
SITE_KEYS: dict[str, tuple[type, ...]] = {
    "name": (str,),
    "latitude_deg": _NUM,
    "longitude_deg": _NUM,
    "altitude_m": _NUM,
    "timezone": (str,),
    "coordinates_approximate": (bool,),
}
#: Keys of a ``[systems.<id>]`` table and their types (``csv`` is a table, checked separately).
SYSTEM_KEYS: dict[str, tuple[type, ...]] = {
    "name": (str,),
    "site": (str,),
    "format": (str,),
    "files": (list,),
    "device_ids": (list,),
    "invert_power": (bool,),
    "channel": (int, str),
    "channels": (list,),
    "unit": (str,),
    "tilt_deg": _NUM,
    "azimuth_deg": _NUM,
    "module_count": (int,),
    "module_model": (str,),
    "module_wp": _NUM,
    "inverter_model": (str,),
    "ac_power_w": _NUM,
    "meter_model": (str,),
    "latitude_deg": _NUM,
    "longitude_deg": _NUM,
    "timezone": (str,),
    "coordinates_approximate": (bool,),
    "csv": (dict,),
    "validate": (dict,),  # quality-check thresholds of this system (mpvbench validate)
}
#: Keys of a ``[systems.<id>.csv]`` table and their types.
CSV_KEYS: dict[str, tuple[type, ...]] = {
    "ts": (str,),
    "p_w": (str,),
    "p_kw": (str,),
    "e_wh": (str,),
    "e_kwh": (str,),
    "temp_c": (str,),
    "ts_format": (str,),
    "tz": (str,),
    "delimiter": (str,),
    "decimal": (str,),
    "skip_rows": (int,),
    "e_interval_wh": (str,),
    "e_interval_kwh": (str,),
    "e_interval_ret_wh": (str,),
    "e_interval_ret_kwh": (str,),
    "interval_s": _NUM,
    "ts_marks": (str,),
}
#: Site keys a system inherits when it does not set them.
INHERITED = ("latitude_deg", "longitude_deg", "timezone", "coordinates_approximate")
_UNITS = ("W", "kW")
#: Largest systems.toml read [bytes] (a real one is a few KB).
MAX_TOML_BYTES = 1 << 20
#: Integers are stored as 64-bit values.
_INT64 = (-(2**63), 2**63 - 1)


@dataclass
class SystemsConfig:
    """A validated ``systems.toml``.

    Attributes
    ----------
    path : pathlib.Path or None
        The file (None for a config built from a string).
    root : pathlib.Path or None
        Folder that ``files`` patterns are relative to.
    sites : dict
        ``{site_id: entry}``.
    systems : dict
        ``{system_id: entry}`` in file order, with the site's location keys inherited.
    explicit : dict
        ``{system_id: set of keys}`` written in the system's own table or inherited from its site
        (the values that override MPVBench Markdown metadata).
    device_map : dict
        ``{device id (lower case): system_id}``.
    """

    path: Path | None = None
    root: Path | None = None
    sites: dict[str, dict[str, Any]] = field(default_factory=dict)
    systems: dict[str, dict[str, Any]] = field(default_factory=dict)
    explicit: dict[str, set[str]] = field(default_factory=dict)
    device_map: dict[str, str] = field(default_factory=dict)

    def match_file(self, rel_path: str | Path) -> str | None:
        """System whose ``files`` patterns match ``rel_path`` (relative to :attr:`root`).

        Patterns are ``fnmatch`` globs on the POSIX form of the path (``*`` also crosses folder
        separators); the first system in file order with a matching pattern wins.
        """
        rel = PurePosixPath(Path(rel_path).as_posix()).as_posix()
        for system_id, entry in self.systems.items():
            for pattern in entry.get("files", ()):
                if fnmatch.fnmatchcase(rel, pattern):
                    return system_id
        return None

    def system_of_file(self, rel_path: str | Path) -> tuple[str | None, str]:
        """System a file belongs to before it is read, and how it was matched.

        ``files`` patterns first, then the folder convention ``<system_id>/...`` (a first folder
        named like a system of this file). Returns ``(None, "")`` when neither applies (device
        ids are matched from the file's rows, see :func:`mpvbench.ingest.detect.resolve_format`).
        """
        sid = self.match_file(rel_path)
        if sid is not None:
            return sid, "files pattern"
        parts = PurePosixPath(Path(rel_path).as_posix()).parts
        if len(parts) > 1 and parts[0] in self.systems:
            return parts[0], "folder"
        return None, ""

    def format_of(self, system_id: str | None) -> str | None:
        """The ``format`` a system's entry forces, or None."""
        if system_id is None:
            return None
        return (self.systems.get(system_id) or {}).get("format")


def _where(path: Path | str | None) -> str:
    return str(path) if path is not None else "systems.toml"


def _check_table(
    table: Any, keys: dict[str, tuple[type, ...]], where: str, name: str
) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [{name}] must be a table")
    for key, value in table.items():
        if key not in keys:
            raise ConfigError(
                f"{where}: unknown key '{key}' in [{name}] (allowed: {', '.join(sorted(keys))})"
            )
        types = keys[key]
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if ok and isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{where}: [{name}] key '{key}' = {value} is not a finite number")
        if ok and isinstance(value, int) and not _INT64[0] <= value <= _INT64[1]:
            raise ConfigError(f"{where}: [{name}] key '{key}' = {value} does not fit in 64 bits")
        if not ok:
            want = " or ".join(t.__name__ for t in types)
            raise ConfigError(
                f"{where}: [{name}] key '{key}' must be {want}, not {type(value).__name__} ({value!r})"
            )
    return dict(table)


def _check_tz(tz: str, where: str, name: str) -> None:
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        ZoneInfo(tz)
    except (ZoneInfoNotFoundError, ValueError) as exc:
        raise ConfigError(f"{where}: [{name}] timezone {tz!r} is not a known time zone") from exc


def parse_systems_toml(
    doc: dict[str, Any], *, path: Path | None = None, root: Path | None = None
) -> SystemsConfig:
    """Validate a parsed ``systems.toml`` document (see the module docstring for the schema)."""
    from mpvbench.ingest.detect import FORMATS

    where = _where(path)
    for key in doc:
        if key not in ("sites", "systems", "validate"):
            raise ConfigError(
                f"{where}: unknown top-level key '{key}' (allowed: sites, systems, validate)"
            )
    sites_raw = doc.get("sites", {})
    systems_raw = doc.get("systems", {})
    if not isinstance(sites_raw, dict) or not isinstance(systems_raw, dict):
        raise ConfigError(f"{where}: 'sites' and 'systems' must be tables")
    cfg = SystemsConfig(path=path, root=root)
    for site_id, entry in sites_raw.items():
        name = f"sites.{site_id}"
        site = _check_table(entry, SITE_KEYS, where, name)
        _check_ranges(site, where, name)
        cfg.sites[site_id] = site
    for system_id, entry in systems_raw.items():
        name = f"systems.{system_id}"
        system = _check_table(entry, SYSTEM_KEYS, where, name)
        _check_ranges(system, where, name)
        for key in ("files", "device_ids"):
            if not all(isinstance(v, str) for v in system.get(key, [])):
                raise ConfigError(f"{where}: [{name}] key '{key}' must be a list of strings")
        if "format" in system and system["format"] not in FORMATS:
            raise ConfigError(
                f"{where}: [{name}] key 'format' = {system['format']!r} is not one of "
                f"{', '.join(FORMATS)}"
            )
        _check_channels(system, where, name)
        if "unit" in system and system["unit"] not in _UNITS:
            raise ConfigError(f"{where}: [{name}] key 'unit' must be 'W' or 'kW'")
        if "csv" in system:
            system["csv"] = _check_table(system["csv"], CSV_KEYS, where, f"{name}.csv")
            if "tz" in system["csv"]:
                _check_tz(system["csv"]["tz"], where, f"{name}.csv")
        explicit = set(system)
        site_id = system.get("site")
        if site_id is not None:
            if site_id not in cfg.sites:
                raise ConfigError(
                    f"{where}: [{name}] key 'site' = {site_id!r} names no [sites.{site_id}] table"
                )
            for key in INHERITED:
                if key not in system and key in cfg.sites[site_id]:
                    system[key] = cfg.sites[site_id][key]
                    explicit.add(key)
        cfg.systems[system_id] = system
        cfg.explicit[system_id] = explicit
        for dev in system.get("device_ids", []):
            norm = dev.strip().lower()
            other = cfg.device_map.get(norm)
            if other is not None and other != system_id:
                raise ConfigError(
                    f"{where}: [{name}] device id {dev!r} is already listed by [systems.{other}]"
                )
            cfg.device_map[norm] = system_id
    return cfg


_PHASES = ("a", "b", "c")


def _check_channels(entry: dict[str, Any], where: str, name: str) -> None:
    """``channel`` = a 0-based channel number or a phase "a"/"b"/"c"; ``channels`` = a list."""
    if "channel" in entry and "channels" in entry:
        raise ConfigError(f"{where}: [{name}] set either 'channel' or 'channels', not both")
    values = entry.get("channels", [entry["channel"]] if "channel" in entry else [])
    if "channels" in entry and not values:
        raise ConfigError(f"{where}: [{name}] key 'channels' must list at least one channel")
    for v in values:
        ok = (isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 64) or (
            isinstance(v, str) and v.lower() in _PHASES
        )
        if not ok:
            raise ConfigError(
                f"{where}: [{name}] channel {v!r} must be a channel number 0..63 or a phase "
                "'a', 'b' or 'c'"
            )


def _check_ranges(entry: dict[str, Any], where: str, name: str) -> None:
    lat, lon = entry.get("latitude_deg"), entry.get("longitude_deg")
    if lat is not None and not -90 <= lat <= 90:
        raise ConfigError(f"{where}: [{name}] key 'latitude_deg' = {lat} is outside -90..90")
    if lon is not None and not -180 <= lon <= 180:
        raise ConfigError(f"{where}: [{name}] key 'longitude_deg' = {lon} is outside -180..180")
    tilt = entry.get("tilt_deg")
    if tilt is not None and not 0 <= tilt <= 90:
        raise ConfigError(f"{where}: [{name}] key 'tilt_deg' = {tilt} is outside 0..90")
    az = entry.get("azimuth_deg")
    if az is not None and not 0 <= az <= 360:
        raise ConfigError(
            f"{where}: [{name}] key 'azimuth_deg' = {az} is outside 0..360 (pvlib: 180 = south)"
        )
    for key in ("module_count", "module_wp", "ac_power_w"):
        v = entry.get(key)
        if v is not None and v <= 0:
            raise ConfigError(f"{where}: [{name}] key '{key}' = {v} must be positive")
    if "timezone" in entry:
        _check_tz(entry["timezone"], where, name)


def load_systems_toml(path: str | Path) -> SystemsConfig:
    """Read and validate ``systems.toml``.

    Parameters
    ----------
    path : str or pathlib.Path
        The file; ``files`` patterns are relative to its folder.

    Raises
    ------
    ConfigError
        On a TOML syntax error, an unknown key, a wrong type or an impossible value.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_TOML_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if len(data) > MAX_TOML_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_TOML_BYTES // 1024} KiB, not a systems.toml")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); save it as UTF-8"
        ) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: arrays or tables nested too deeply") from None
    return parse_systems_toml(doc, path=path, root=path.parent)
