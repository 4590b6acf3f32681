"""Typed, validated configuration of a grid-impact study.

A :class:`StudyConfig` holds the fixed settings of a study and the parameter grid of its sweep;
:meth:`StudyConfig.scenarios` expands it into :class:`ScenarioConfig` objects, one per simulated
scenario, each with its own seed. Everything here is plain data: the model code lives in the other
modules of :mod:`mpvbench.simulate`.

Every object validates itself when it is created: types are checked (an ``int`` is accepted where a
``float`` is expected; a TOML array where a tuple is), numbers are range-checked, and any problem
raises :class:`mpvbench.errors.ConfigError` naming the field path (``bes.soc_min``), all problems
of one object at once. Whether a grid code exists is checked lazily by :func:`check_grid` (it
needs simbench), which :func:`mpvbench.simulate.run_study` calls before the first scenario.

A study file is TOML with the fields of :class:`StudyConfig`::

    name = "beta-sweep"
    seed = 42            # study seed; scenario seeds are derived from it
    repeats = 2          # Monte Carlo repetitions of every sweep point
    outputs = "all"      # or "metrics": no per-step tables

    [base]               # a ScenarioConfig without scenario_id and seed
    grid = "1-LV-rural1--2-sw"
    n_steps = 96
    strategy = "PV-BES-2"

    [base.qcontrol]
    mode = "qv"

    [sweep]              # Cartesian product, in the order written
    beta = [0.0, 0.5, 1.0]
    "qcontrol.mode" = ["qv", "none"]

Optional fields that default to a number (``bes.soc_init``) are unset with the string ``"none"``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mpvbench.errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "ScenarioConfig",
    "QControlConfig",
    "BesConfig",
    "NoiseConfig",
    "LoadsConfig",
    "PvConfig",
    "BatteriesConfig",
    "StudyConfig",
    "load_study",
    "study_from_dict",
    "check_grid",
]

#: TOML has no null: this string stands for ``None`` in an optional field of a study file
NONE_TOKEN = "none"

Strategy = Literal["none", "PV-1", "BES-1", "PV-BES-1", "PV-BES-2", "PV-BES-3"]
QMode = Literal["none", "qv", "cosphi_p", "fixed_cosphi"]
Engine = Literal["batched", "runpp"]
ProfileSource = Literal["auto", "store", "simbench"]
Conventions = Literal["mpvbench", "pide"]


@dataclass(frozen=True)
class QControlConfig:
    """Reactive power control of PV and BES inverters (VDE-AR-N 4105); see mpvbench.simulate.qcontrol.

    Voltages in [pu], active powers as a share of the inverter's rating [-], q as a share of the
    inverter's apparent power rating [-]. Defaults and their sources are documented in
    :mod:`mpvbench.simulate.qcontrol`.
    """

    mode: QMode = "qv"
    # Q(V): +q_max_pu at v <= v1, 0 in [v2, v3], -q_max_pu at v >= v4 (linear in between)
    v1_pu: float = 0.93
    v2_pu: float = 0.97
    v3_pu: float = 1.03
    v4_pu: float = 1.07
    q_max_pu: float | None = None  # None: from the rating via cos phi 0.95 (<= 4.6 kVA) or 0.90
    # cos phi(P): c1 below p1, linear to c2 at p2 (c2 underexcited)
    p1_pu: float = 0.5
    p2_pu: float = 1.0
    c1: float = 1.0
    c2: float | None = None  # None: 0.95 (<= 4.6 kVA) or 0.90 (> 4.6 kVA)
    # fixed cos phi, underexcited, applied above p_threshold_pu
    cosphi: float = 0.95
    p_threshold_pu: float = 0.2
    # optional Gaussian error of the voltage measurement [pu] (sigma), seeded
    vm_error_sigma_pu: float = 0.0

    def __post_init__(self) -> None:
        _coerce_fields(self)
        _raise_if(_check_qcontrol(self))


@dataclass(frozen=True)
class BesConfig:
    """Battery model (paper eq. BES-1 ... BES-10)."""

    soc_min: float = 0.20
    soc_max: float = 0.90
    soc_init: float | None = 0.20  # None: drawn uniformly in [soc_min, soc_max] from the seed
    eta_cha_mean: float = 0.95
    eta_dis_mean: float = 0.95
    # relative self-discharge per 15-minute step; 6.5 %/month (paper: 6-7 %/month)
    eta_self_mean: float = 0.065 / (30 * 96)
    sigma_rel: float = 0.01  # sigma = 1 % of each mean (paper)
    capacity_scale: float = 1.0
    charge_window: tuple[int, int] = (6, 18)  # local hours [start, end) of DNC charging
    discharge_window: tuple[int, int] = (18, 6)  # wraps past midnight

    def __post_init__(self) -> None:
        _coerce_fields(self)
        _raise_if(_check_bes(self))


@dataclass(frozen=True)
class NoiseConfig:
    """Truncated Gaussian measurement noise on load, PV and MPV active power.

    Each sigma is relative to the element's own profile value [-]; truncation at
    ``truncate_sigma`` standard deviations, powers never change sign.
    """

    load_sigma: float = 0.0
    pv_sigma: float = 0.0
    mpv_sigma: float = 0.0
    truncate_sigma: float = 3.0

    def __post_init__(self) -> None:
        _coerce_fields(self)
        _raise_if(_check_noise(self))


LoadSource = Literal["auto", "simbench", "bdew", "table"]
BdewProfile = Literal["H0", "G0", "G1", "G2", "G3", "G4", "G5", "G6", "L0", "L1", "L2"]
GERMAN_STATES = (
    "BB", "BE", "BW", "BY", "HB", "HE", "HH", "MV", "NI", "NW", "RP", "SH", "SL", "SN", "ST", "TH",
)  # fmt: skip


@dataclass(frozen=True)
class LoadsConfig:
    """Load profiles of the study (``[base.loads]``); see :mod:`mpvbench.simulate.loads`.

    ``source``: "auto" (SimBench profiles where the grid has them, else "bdew"), "simbench",
    "bdew" (BDEW standard load profiles via demandlib) or "table" (a user's per-load table).
    Energies in [kWh/a], ``full_load_hours`` in [h/a], ``cos_phi`` inductive [-]; file paths are
    read relative to the working directory (like ``grid``).
    """

    source: LoadSource = "auto"
    bdew_profile: BdewProfile = "H0"  # BDEW profile of every load without profile_column
    profile_column: str | None = None  # column of net.load naming each load's BDEW profile
    dynamisation: bool = True  # BDEW's dynamisation of H0
    state: str | None = "BW"  # German state whose public holidays count as Sundays
    annual_kwh: float | None = None  # one annual energy for every load [kWh/a]
    energy_column: str | None = None  # column of net.load with each load's annual energy [kWh/a]
    energy_file: str | None = None  # CSV with columns load, annual_kwh
    full_load_hours: float | None = None  # p_mw rule; None: the profile's utilisation time
    table: str | None = None  # CSV/Parquet of per-load profiles (source "table")
    others: Literal["error", "bdew"] = "error"  # loads the table does not name
    cos_phi: float | None = None  # None: each load's own q/p in the grid, else 0.95

    def __post_init__(self) -> None:
        _coerce_fields(self)
        _raise_if(_check_loads(self))


@dataclass(frozen=True)
class PvConfig:
    """Household PV already on the feeder (``[base.pv]``); see :mod:`mpvbench.simulate.household_pv`.

    ``systems``: a CSV with one row per PV system (``bus``, ``kwp`` [kWp], ``tilt_deg``,
    ``azimuth_deg`` [deg, pvlib: 180 = south], optional ``kva`` [kVA] and ``name``), modelled with
    pvlib at the site (``latitude_deg``, ``longitude_deg`` [deg]) on the ``weather`` basis
    ("clearsky": pvlib's Ineichen clear sky); or ``table``: given per-sgen profiles (the format of
    a load table, by sgen name or index).
    """

    systems: str | None = None
    table: str | None = None
    latitude_deg: float = 48.8922  # Pforzheim, the first MPVBench site
    longitude_deg: float = 8.6946
    weather: Literal["clearsky"] = "clearsky"

    def __post_init__(self) -> None:
        _coerce_fields(self)
        _raise_if(_check_pv(self))


@dataclass(frozen=True)
class BatteriesConfig:
    """Where the BES units are (``[base.batteries]``); see :func:`mpvbench.simulate.topology.bes_buses`.

    ``placement``: "grid" (the grid's own storages only), "feeder_ends" (one per feeder zone at
    its load bus farthest from the busbar), "load_buses" (one per load bus) or "buses" (the
    listed bus indices). Added units have ``p_kw`` [kW] charge and discharge power and
    ``e_kwh`` [kWh] capacity; the grid's own storages stay.
    """

    placement: Literal["grid", "feeder_ends", "load_buses", "buses"] = "grid"
    buses: tuple[int, ...] = ()
    p_kw: float = 5.0
    e_kwh: float = 10.0

    def __post_init__(self) -> None:
        _coerce_fields(self)
        _raise_if(_check_batteries(self))


@dataclass(frozen=True)
class ScenarioConfig:
    """One simulated scenario: a grid, its MPVs, batteries, strategy and Q control."""

    scenario_id: str
    grid: str = "1-LV-rural1--2-sw"  # SimBench code or path to a pandapower JSON file
    # tap position of the grid's MV/LV transformer(s); None keeps the grid's own (SimBench's
    # tap_pos, e.g. +1 on 1-LV-rural1); must lie in the transformer's tap_min..tap_max
    trafo_tap_pos: int | None = None
    # first step: a date or time stamp; naive = Europe/Berlin wall clock. Inside SimBench's 2016
    # steps take their own SimBench step; other dates (a store's 2024) are mapped onto 2016 by the
    # calendar rule of mpvbench.simulate.grids.study_steps (same weekday, same wall-clock time)
    start: str = "2016-06-01"
    n_steps: int = 96
    step_minutes: int = 15
    beta: float = 1.0  # MPV concentration: share of load buses given one MPV
    gamma1_w: float = 800.0  # microinverter apparent-power limit [W]
    gamma2_wp: float = 800.0  # module power [Wp]
    alpha_target: float | None = None  # optional target penetration; scales gamma2 to reach it
    profile_source: ProfileSource = "auto"  # store profiles if a store is given, else SimBench
    strategy: Strategy = "PV-BES-2"
    qcontrol: QControlConfig = field(default_factory=QControlConfig)
    bes: BesConfig = field(default_factory=BesConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    pv_at_bes_buses: bool = True  # the paper adds a PV system at every BES bus
    loads: LoadsConfig = field(default_factory=LoadsConfig)  # load profiles (own feeders)
    pv: PvConfig = field(default_factory=PvConfig)  # household PV already on the feeder
    batteries: BatteriesConfig = field(default_factory=BatteriesConfig)  # BES placement
    engine: Engine = "batched"
    # "pide": follow the authors' published code where the paper is silent or differs
    # (mpvbench.simulate.conventions, docs/conventions.md); "mpvbench": mpvbench's own choices
    conventions: Conventions = "mpvbench"
    seed: int = 0

    def __post_init__(self) -> None:
        _coerce_fields(self)
        _raise_if(_check_scenario(self))

    def to_dict(self) -> dict[str, Any]:
        """The configuration as nested plain data (``None`` kept), e.g. for a table row or TOML."""
        return dataclasses.asdict(self)

    def flat(self) -> dict[str, Any]:
        """One level of ``"section.field"`` keys, e.g. ``"qcontrol.mode"``: a row of scenarios.parquet."""
        return _flatten(self.to_dict())


#: fields of ScenarioConfig a sweep may not vary: the study sets them per scenario
_UNSWEEPABLE = {"scenario_id", "seed"}

Outputs = Literal["all", "metrics"]


@dataclass(frozen=True)
class StudyConfig:
    """A study: fixed settings (``base``) and a parameter grid (``sweep``) of scenarios.

    Parameters
    ----------
    name : str
        Name of the study; used in the default results folder name.
    base : ScenarioConfig
        Settings shared by every scenario. Its ``scenario_id`` and ``seed`` are replaced per
        scenario by :meth:`scenarios`.
    sweep : mapping of str to list
        Field name -> values; the scenarios are the Cartesian product of all lists, in the order of
        the mapping (the last key varies fastest). Nested fields are addressed with a dot:
        ``"qcontrol.mode"``, ``"bes.soc_init"``. Empty: one sweep point, ``base`` itself.
    repeats : int
        Monte Carlo repetitions of every sweep point (>= 1), each with its own seed.
    seed : int
        Study seed (>= 0). Scenario seeds are drawn from ``numpy.random.SeedSequence(seed)``.
    common_random_numbers : bool
        True (default): repetition ``r`` gets the same seed at every sweep point, so that sweep
        points differ only by their parameters (same placement draws, noise and battery
        coefficients where the parameters allow), the usual variance reduction of a sensitivity
        study. False: every scenario gets its own independent seed.
    outputs : {"all", "metrics"}
        ``"metrics"`` skips the per-step tables of the results folder.
    """

    name: str = "study"
    base: ScenarioConfig = field(default_factory=lambda: ScenarioConfig(scenario_id="base"))
    sweep: Mapping[str, Sequence[Any]] = field(default_factory=dict)
    repeats: int = 1
    seed: int = 0
    common_random_numbers: bool = True
    outputs: Outputs = "all"

    def __post_init__(self) -> None:
        errors: list[str] = []
        if not isinstance(self.name, str) or not self.name.strip():
            errors.append(f"name: must be a non-empty string, got {self.name!r}")
        elif any(c in self.name for c in "/\\:") or self.name.startswith("."):
            errors.append(
                f"name: must be usable as a folder name (no / \\ : or leading .), got {self.name!r}"
            )
        if isinstance(self.base, Mapping):
            object.__setattr__(
                self, "base", _build(ScenarioConfig, {"scenario_id": "base", **self.base}, "base.")
            )
        if not isinstance(self.base, ScenarioConfig):
            errors.append(f"base: must be a ScenarioConfig, got {type(self.base).__name__}")
        for key, kind in (("repeats", 1), ("seed", 0)):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < kind:
                errors.append(f"{key}: must be an integer >= {kind}, got {value!r}")
        if not isinstance(self.common_random_numbers, bool):
            errors.append(
                f"common_random_numbers: must be true or false, got {self.common_random_numbers!r}"
            )
        if self.outputs not in typing.get_args(Outputs):
            errors.append(
                f"outputs: must be one of {list(typing.get_args(Outputs))}, got {self.outputs!r}"
            )
        if not isinstance(self.sweep, Mapping):
            errors.append(
                f"sweep: must be a table of field -> list of values, got {type(self.sweep).__name__}"
            )
        _raise_if(errors)
        sweep: dict[str, tuple[Any, ...]] = {}
        for key, values in self.sweep.items():
            path = f"sweep.{key}"
            if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
                errors.append(f"{path}: must be a list of values, got {values!r}")
                continue
            if len(values) == 0:
                errors.append(f"{path}: the list of values is empty")
                continue
            if key.split(".")[0] in _UNSWEEPABLE:
                errors.append(f"{path}: cannot be swept (set per scenario by the study)")
                continue
            try:
                _field_type(key)
            except ConfigError as exc:
                errors.append(f"{path}: {exc}")
                continue
            sweep[key] = tuple(values)
        _raise_if(errors)
        object.__setattr__(self, "sweep", sweep)
        n_points = math.prod(len(v) for v in sweep.values())
        limit = max_scenarios()
        if n_points * self.repeats > limit:
            raise ConfigError(
                f"the study has {n_points * self.repeats:,} scenarios ({n_points:,} sweep points x "
                f"{self.repeats:,} repeats), more than the limit of {limit:,}; if that is "
                "intended, raise it with the environment variable MPVBENCH_MAX_SCENARIOS"
            )
        # validate every sweep point now, so that a bad value fails before any simulation runs
        for point in self._points():
            try:
                _apply(self.base, point)
            except ConfigError as exc:
                shown = ", ".join(f"{k}={v!r}" for k, v in point.items())
                raise ConfigError(f"sweep point ({shown}): {exc}") from None

    def _points(self) -> list[dict[str, Any]]:
        keys = list(self.sweep)
        return [dict(zip(keys, combo)) for combo in itertools.product(*self.sweep.values())]

    @property
    def n_scenarios(self) -> int:
        """Number of scenarios: sweep points times repeats."""
        return math.prod(len(v) for v in self.sweep.values()) * self.repeats

    def scenarios(self) -> list[ScenarioConfig]:
        """All scenarios of the study, in a deterministic order with ids ``s0001``, ``s0002``...

        Sweep points in the order of ``itertools.product`` over ``sweep`` (last key fastest),
        repetitions innermost. Seeds: ``SeedSequence(seed)`` spawns one child per repetition
        (``common_random_numbers``) or per scenario; a child's first 63 bits are the scenario seed.
        """
        points = self._points()
        n = len(points) * self.repeats
        width = max(4, len(str(n)))
        n_streams = self.repeats if self.common_random_numbers else n
        children = np.random.SeedSequence(self.seed).spawn(n_streams)
        seeds = [int(c.generate_state(2, dtype=np.uint64)[0] >> np.uint64(1)) for c in children]
        out = []
        for i, (point, r) in enumerate(itertools.product(points, range(self.repeats))):
            seed = seeds[r] if self.common_random_numbers else seeds[i]
            cfg = _apply(self.base, {**point, "scenario_id": f"s{i + 1:0{width}d}", "seed": seed})
            out.append(cfg)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The study as plain data that :func:`study_from_dict` reads back (``None`` as ``"none"``)."""
        base = dataclasses.asdict(self.base)
        for key in _UNSWEEPABLE:
            base.pop(key)
        return _to_toml_value(
            {
                "name": self.name,
                "seed": self.seed,
                "repeats": self.repeats,
                "common_random_numbers": self.common_random_numbers,
                "outputs": self.outputs,
                "base": base,
                "sweep": {k: list(v) for k, v in self.sweep.items()},
            }
        )

    def to_toml(self) -> str:
        """The study file of this configuration (round-trips through :func:`load_study`)."""
        import tomli_w

        return tomli_w.dumps(self.to_dict())


def study_from_dict(data: Mapping[str, Any], *, source: str = "study") -> StudyConfig:
    """Build a :class:`StudyConfig` from nested plain data (a parsed study file).

    Unknown keys are rejected with their key path; ``source`` (a file name) starts every message.
    """
    try:
        data = dict(data)
        known = {f.name for f in dataclasses.fields(StudyConfig)}
        unknown = [k for k in data if k not in known]
        if unknown:
            raise ConfigError(_unknown_keys_message(unknown, "", known))
        base = data.pop("base", {})
        if not isinstance(base, Mapping):
            raise ConfigError(f"base: must be a table, got {base!r}")
        for key in _UNSWEEPABLE:
            if key in base:
                raise ConfigError(
                    f"base.{key}: set per scenario by the study (ids s0001..., seeds from the "
                    "study's seed); remove it"
                )
        base_cfg = _build(ScenarioConfig, {"scenario_id": "base", **base}, "base.")
        return StudyConfig(base=base_cfg, **data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_study(path: str | Path) -> StudyConfig:
    """Read a study file (TOML, see the module docstring) into a validated :class:`StudyConfig`.

    Raises
    ------
    ConfigError
        The file is missing, is not valid TOML, has an unknown key or an invalid value; the message
        names the file and the key path.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"study file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"cannot read study file {path}: {exc.strerror}") from None
    if len(raw) > MAX_STUDY_FILE_BYTES:
        raise ConfigError(
            f"{path}: {len(raw)} bytes, more than a study file can be ({MAX_STUDY_FILE_BYTES})"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte {exc.start} is 0x{raw[exc.start]:02x}); "
            "save the study file as UTF-8"
        ) from None
    depth = _nesting_depth(text)
    if depth > MAX_TOML_DEPTH:
        raise ConfigError(
            f"{path}: arrays or tables nested {depth} deep; a study file needs at most "
            f"{MAX_TOML_DEPTH}"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: arrays or tables nested too deeply") from None
    return study_from_dict(data, source=str(path))


#: largest study file read [bytes]; a study is a few kB
MAX_STUDY_FILE_BYTES = 10_000_000
#: deepest nesting of arrays/inline tables in a study file (the schema needs 3)
MAX_TOML_DEPTH = 20
#: most scenarios a study may have unless raised with ``MPVBENCH_MAX_SCENARIOS`` (or
#: ``StudyConfig(max_scenarios=...)``): validating and running more is a mistake far more often
#: than a plan (case 1 of the paper has 132)
DEFAULT_MAX_SCENARIOS = 100_000


def _nesting_depth(text: str) -> int:
    """Deepest bracket nesting outside strings and comments (a cheap pre-check before parsing)."""
    depth = best = 0
    quote = None
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 2
                continue
            if c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "[{":
            depth += 1
            best = max(best, depth)
        elif c in "]}":
            depth = max(0, depth - 1)
        i += 1
    return best


def max_scenarios() -> int:
    """The scenario limit: ``MPVBENCH_MAX_SCENARIOS`` if set, else :data:`DEFAULT_MAX_SCENARIOS`."""
    import os

    value = os.environ.get("MPVBENCH_MAX_SCENARIOS", "")
    if value.strip():
        try:
            limit = int(value)
        except ValueError:
            raise ConfigError(
                f"MPVBENCH_MAX_SCENARIOS must be a whole number, got {value!r}"
            ) from None
        return limit
    return DEFAULT_MAX_SCENARIOS


def check_grid(grid: str) -> None:
    """Raise :class:`ConfigError` unless ``grid`` is a supported SimBench LV code or a JSON file.

    The supported codes are :data:`mpvbench.simulate.grids.SIMBENCH_LV_CODES` (every SimBench LV
    grid in configurations 0, 1 and 2 with switches).
    """
    if grid.lower().endswith(".json"):
        if not Path(grid).is_file():
            raise ConfigError(f"grid: pandapower JSON file not found: {grid}")
        from mpvbench.simulate.grids import check_grid_file

        try:
            check_grid_file(grid)
        except ConfigError as exc:
            raise ConfigError(f"grid: {exc}") from None
        return
    from mpvbench.simulate.grids import SIMBENCH_LV_CODES

    if grid not in SIMBENCH_LV_CODES:
        raise ConfigError(
            f"grid: unknown SimBench code {grid!r}; supported: {', '.join(SIMBENCH_LV_CODES)}, "
            "or a pandapower JSON file"
        )


# --- validation helpers -------------------------------------------------------------------------


def _raise_if(errors: list[str]) -> None:
    if errors:
        raise ConfigError("; ".join(errors))


def _unknown_keys_message(unknown: list[str], prefix: str, known: set[str]) -> str:
    hint = f"unknown key (known: {', '.join(sorted(known))})"
    return "; ".join(f"{prefix}{key}: {hint}" for key in unknown)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _build(cls: type, data: Mapping[str, Any], prefix: str) -> Any:
    """Create dataclass ``cls`` from a mapping, prefixing any error with ``prefix``."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in known]
    if unknown:
        raise ConfigError(_unknown_keys_message(unknown, prefix, known))
    try:
        return cls(**data)
    except ConfigError as exc:
        raise ConfigError(_prefix_message(str(exc), prefix)) from None


def _prefix_message(message: str, prefix: str) -> str:
    if not prefix:
        return message
    return "; ".join(
        part if part.startswith(prefix) else prefix + part for part in message.split("; ")
    )


def _coerce(value: Any, tp: Any, path: str, errors: list[str]) -> Any:
    """Check ``value`` against the annotation ``tp``; return it normalised (int -> float, list -> tuple)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None or (
            isinstance(value, str) and value.lower() == NONE_TOKEN and type(None) in args
        ):
            if type(None) in args:
                return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], path, errors)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            errors.append(f"{path}: must be one of {list(choices)}, got {value!r}")
        return value
    if origin is tuple and typing.get_args(tp)[-1:] == (Ellipsis,):
        item = typing.get_args(tp)[0]
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            errors.append(f"{path}: must be a list, got {value!r}")
            return value
        return tuple(_coerce(v, item, f"{path}[{i}]", errors) for i, v in enumerate(value))
    if origin is tuple:
        args = typing.get_args(tp)
        if (
            isinstance(value, (str, bytes))
            or not isinstance(value, Sequence)
            or len(value) != len(args)
        ):
            errors.append(f"{path}: must be a list of {len(args)} values, got {value!r}")
            return value
        return tuple(
            _coerce(v, a, f"{path}[{i}]", errors) for i, (v, a) in enumerate(zip(value, args))
        )
    if _is_dataclass_type(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            try:
                return _build(tp, value, path + ".")
            except ConfigError as exc:
                errors.append(str(exc))
                return value
        errors.append(f"{path}: must be a table of {tp.__name__} fields, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, (bool, np.bool_)):
            errors.append(f"{path}: must be true or false, got {value!r}")
            return value
        return bool(value)
    if tp is int:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            errors.append(f"{path}: must be an integer, got {value!r}")
            return value
        return int(value)
    if tp is float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)
        ):
            errors.append(f"{path}: must be a number, got {value!r}")
            return value
        value = float(value)
        if not math.isfinite(value):
            errors.append(f"{path}: must be finite, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{path}: must be a string, got {value!r}")
        return value
    return value  # pragma: no cover - every annotation used above is handled


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints`` of a config class (evaluated once: it parses the annotations)."""
    return typing.get_type_hints(cls)


def _coerce_fields(obj: Any) -> None:
    hints = _type_hints(type(obj))
    errors: list[str] = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        new = _coerce(value, hints[f.name], f.name, errors)
        if new is not value:
            object.__setattr__(obj, f.name, new)
    _raise_if(errors)


def _between(
    errors: list[str],
    obj: Any,
    name: str,
    lo: float | None,
    hi: float | None,
    *,
    lo_open=False,
    hi_open=False,
) -> None:
    value = getattr(obj, name)
    if value is None:
        return
    bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
    bad_hi = hi is not None and (value >= hi if hi_open else value > hi)
    if bad_lo or bad_hi:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        errors.append(f"{name}: must be in {left}{lo_s}, {hi_s}{right}, got {value!r}")


def _check_qcontrol(q: QControlConfig) -> list[str]:
    errors: list[str] = []
    for name in ("v1_pu", "v2_pu", "v3_pu", "v4_pu"):
        _between(errors, q, name, 0.5, 1.5)
    if not (q.v1_pu < q.v2_pu <= q.v3_pu < q.v4_pu):
        errors.append(
            f"v1_pu..v4_pu: must satisfy v1 < v2 <= v3 < v4, got "
            f"{q.v1_pu:g}, {q.v2_pu:g}, {q.v3_pu:g}, {q.v4_pu:g}"
        )
    _between(errors, q, "q_max_pu", 0.0, 1.0)
    _between(errors, q, "p1_pu", 0.0, 1.0, hi_open=True)
    _between(errors, q, "p2_pu", 0.0, 1.0, lo_open=True)
    if q.p1_pu >= q.p2_pu:
        errors.append(f"p1_pu, p2_pu: must satisfy p1 < p2, got {q.p1_pu:g}, {q.p2_pu:g}")
    for name in ("c1", "c2", "cosphi"):
        _between(errors, q, name, 0.0, 1.0, lo_open=True)
    _between(errors, q, "p_threshold_pu", 0.0, 1.0)
    _between(errors, q, "vm_error_sigma_pu", 0.0, 0.1)
    return errors


def _check_bes(b: BesConfig) -> list[str]:
    errors: list[str] = []
    _between(errors, b, "soc_min", 0.0, 1.0)
    _between(errors, b, "soc_max", 0.0, 1.0)
    if b.soc_min >= b.soc_max:
        errors.append(
            f"soc_min, soc_max: must satisfy soc_min < soc_max, got {b.soc_min:g}, {b.soc_max:g}"
        )
    _between(errors, b, "soc_init", 0.0, 1.0)
    _between(errors, b, "eta_cha_mean", 0.0, 1.0, lo_open=True)
    _between(errors, b, "eta_dis_mean", 0.0, 1.0, lo_open=True)
    _between(errors, b, "eta_self_mean", 0.0, 1.0, hi_open=True)
    _between(errors, b, "sigma_rel", 0.0, 0.5)
    _between(errors, b, "capacity_scale", 0.0, None)
    for name in ("charge_window", "discharge_window"):
        start, end = getattr(b, name)
        for i, hour in enumerate((start, end)):
            if not 0 <= hour <= 23:
                errors.append(f"{name}[{i}]: must be an hour in 0..23, got {hour!r}")
        if start == end:
            errors.append(f"{name}: start and end hour must differ, got {start}..{end}")
    return errors


def _check_noise(n: NoiseConfig) -> list[str]:
    errors: list[str] = []
    for name in ("load_sigma", "pv_sigma", "mpv_sigma"):
        _between(errors, n, name, 0.0, None)
    _between(errors, n, "truncate_sigma", 0.0, None, lo_open=True)
    return errors


def _check_loads(c: LoadsConfig) -> list[str]:
    errors: list[str] = []
    rules = [k for k in ("annual_kwh", "energy_column", "energy_file") if getattr(c, k) is not None]
    if len(rules) > 1:
        errors.append(f"{', '.join(rules)}: give at most one annual-energy rule")
    if c.full_load_hours is not None and rules:
        errors.append(f"full_load_hours: applies to the p_mw rule only, not with {rules[0]}")
    _between(errors, c, "annual_kwh", 0.0, None)
    _between(errors, c, "full_load_hours", 0.0, 8784.0, lo_open=True)
    _between(errors, c, "cos_phi", 0.0, 1.0, lo_open=True)
    if c.state is not None and c.state not in GERMAN_STATES:
        errors.append(
            f"state: must be a German state code ({', '.join(GERMAN_STATES)}) or 'none', got {c.state!r}"
        )
    if c.source == "table" and not c.table:
        errors.append("table: source 'table' needs a table file (CSV or Parquet)")
    if c.table and c.source != "table":
        errors.append(f"table: is read only with source 'table', not {c.source!r}")
    return errors


def _check_pv(c: PvConfig) -> list[str]:
    errors: list[str] = []
    _between(errors, c, "latitude_deg", -90.0, 90.0)
    _between(errors, c, "longitude_deg", -180.0, 180.0)
    if c.systems and c.table:
        errors.append("systems, table: give PV systems to model or their profiles, not both")
    return errors


def _check_batteries(c: BatteriesConfig) -> list[str]:
    errors: list[str] = []
    _between(errors, c, "p_kw", 0.0, None, lo_open=True)
    _between(errors, c, "e_kwh", 0.0, None, lo_open=True)
    if c.placement == "buses" and not c.buses:
        errors.append("buses: placement 'buses' needs a list of bus indices")
    if c.buses and c.placement != "buses":
        errors.append(f"buses: used only with placement 'buses', not {c.placement!r}")
    if len(set(c.buses)) != len(c.buses):
        errors.append(f"buses: a bus is listed twice in {list(c.buses)}")
    return errors


def _check_scenario(s: ScenarioConfig) -> list[str]:
    errors: list[str] = []
    if not s.scenario_id:
        errors.append("scenario_id: must be a non-empty string")
    if not s.grid:
        errors.append("grid: must be a SimBench code or a pandapower JSON file")
    from mpvbench.simulate.grids import N_PROFILE_STEPS, study_stamps

    if s.n_steps < 1:
        errors.append(f"n_steps: must be >= 1, got {s.n_steps}")
    elif s.n_steps > N_PROFILE_STEPS:
        errors.append(
            f"n_steps: at most {N_PROFILE_STEPS} (the SimBench profile year), got {s.n_steps}"
        )
    else:
        try:
            study_stamps(s.start, n_steps=s.n_steps)
        except ConfigError as exc:
            errors.append(f"start: {exc}")
    if s.step_minutes != 15:
        errors.append(
            f"step_minutes: only 15-minute steps are supported (SimBench profiles), got {s.step_minutes}"
        )
    _between(errors, s, "beta", 0.0, 1.0)
    _between(errors, s, "gamma1_w", 0.0, None, lo_open=True)
    _between(errors, s, "gamma2_wp", 0.0, None, lo_open=True)
    _between(errors, s, "alpha_target", 0.0, None, lo_open=True)
    if s.seed < 0:
        errors.append(f"seed: must be >= 0, got {s.seed}")
    return errors


# --- sweeps -------------------------------------------------------------------------------------


def _field_type(key: str) -> Any:
    """The annotation of a (possibly dotted) ScenarioConfig field; ConfigError if unknown."""
    cls: Any = ScenarioConfig
    parts = key.split(".")
    for i, part in enumerate(parts):
        hints = _type_hints(cls)
        if part not in hints:
            known = ", ".join(sorted(hints))
            raise ConfigError(f"unknown field {'.'.join(parts[: i + 1])!r} (known: {known})")
        tp = hints[part]
        if i < len(parts) - 1:
            if not _is_dataclass_type(tp):
                raise ConfigError(f"{'.'.join(parts[: i + 1])!r} has no sub-fields")
            cls = tp
    return tp


def _apply(base: ScenarioConfig, values: Mapping[str, Any]) -> ScenarioConfig:
    """``base`` with the (possibly dotted) fields in ``values`` replaced; validated."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in values.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            top[key] = value
    for head, changes in nested.items():
        sub = top.get(head, getattr(base, head))
        try:
            top[head] = dataclasses.replace(sub, **changes)
        except ConfigError as exc:
            raise ConfigError(_prefix_message(str(exc), head + ".")) from None
    return dataclasses.replace(base, **top)


def _to_toml_value(value: Any) -> Any:
    if value is None:
        return NONE_TOKEN
    if isinstance(value, Mapping):
        return {k: _to_toml_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_toml_value(v) for v in value]
    return value


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out
