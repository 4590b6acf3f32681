"""Scenario assembly: from a :class:`ScenarioConfig` to a grid with injections ready to solve.

:func:`build_scenario` runs, in this order: grid -> feeder zones -> PV at BES buses -> MPVs ->
profiles of the window -> MPV profiles, alpha -> noise -> BES dispatch -> controlled inverters.

Randomness: every random draw comes from ``np.random.SeedSequence(config.seed).spawn(n)``
children, one per component (:data:`STREAMS`, in this fixed order; new components are appended),
so the same seed gives bit-identical scenarios and a change in one component's draws leaves the
others alone.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError
from mpvbench.simulate.bes import BesResult, add_pv_at_bes_buses, draw_bes_params
from mpvbench.simulate.config import ScenarioConfig
from mpvbench.simulate.engine import ControlledInverters, Injections
from mpvbench.simulate.feeder import (
    feeder_profiles,
    has_simbench_profiles,
    mpv_reference_net,
    needs_feeder_profiles,
    prepare_feeder,
)
from mpvbench.simulate.grids import (
    STEP_MINUTES,
    copy_net,
    grid_profiles,
    in_simbench_year,
    is_simbench_code,
    load_grid,
    profile_timestamps,
    set_tap_pos,
    study_steps,
)
from mpvbench.simulate.mpv_profiles import (
    fill_missing,
    mpv_power_w,
    simbench_per_wp_profiles,
    store_per_wp_profiles,
    w_to_mw,
)
from mpvbench.simulate.noise import noise_factor
from mpvbench.simulate.placement import (
    MPV_TYPE,
    add_mpvs,
    assign_zone_profiles,
    choose_mpv_buses,
    gamma2_for_alpha,
    penetration,
)
from mpvbench.simulate.strategies import dispatch
from mpvbench.simulate.topology import check_study_grid
from mpvbench.simulate.zones import feeder_zones

if TYPE_CHECKING:  # pragma: no cover
    from pandapower.auxiliary import pandapowerNet

log = logging.getLogger(__name__)

__all__ = ["STREAMS", "Scenario", "build_scenario", "scenario_rngs", "controlled_inverters"]

#: Random streams of a scenario, in spawn order.
STREAMS = (
    "placement",
    "profiles",
    "profiles_fallback",
    "bes",
    "noise_load",
    "noise_pv",
    "noise_mpv",
)
#: Power factor assumed to size an inverter without ``sn_mva``: sn = p / 0.9.
DEFAULT_SIZING_COSPHI = 0.9


@dataclass
class Scenario:
    """A built scenario: grid, steps, zones, injections, controlled inverters, BES, MPVs.

    ``info`` holds diagnostics: ``profile_source`` used ("store" or "simbench"), ``zone_profiles``
    (zone -> profile id), ``mpv_fallback_steps`` (store steps filled from SimBench, summed over
    zones), ``gamma2_wp`` actually used, ``alpha_target_reached`` (None without a target) and
    ``pv_at_bes_sgens`` (indices of the added PV sgens), ``mpv_per_wp`` and ``mpv_noise_factor``
    (the per-Wp profile [W/Wp] and the noise factor of every MPV, (T, n_mpv) arrays) and
    ``seconds`` (wall time of the build without the BES dispatch, and of the dispatch [s]; for
    benchmarks, never written to results).

    Tables other than ``load``, ``sgen`` and ``storage`` are copies of a per-grid template; the
    SimBench profile year ``net.profiles`` is shared between the scenarios of a grid (read-only).
    """

    config: ScenarioConfig
    net: pandapowerNet
    timestamps: pd.DatetimeIndex
    zones: pd.Series
    injections: Injections
    controlled: ControlledInverters
    bes: BesResult
    mpv: pd.DataFrame
    alpha: float
    info: dict[str, Any] = field(default_factory=dict)


def scenario_rngs(seed: int) -> dict[str, np.random.Generator]:
    """One independent Generator per component of :data:`STREAMS`."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(s) for name, s in zip(STREAMS, children, strict=True)}


def _rating(table: pd.DataFrame, p_mw: np.ndarray) -> np.ndarray:
    sn = pd.to_numeric(table.get("sn_mva"), errors="coerce")
    sn = sn.to_numpy(dtype=float) if sn is not None else np.full(len(table), np.nan)
    fallback = np.abs(p_mw) / DEFAULT_SIZING_COSPHI
    return np.where(np.isfinite(sn) & (sn > 0), sn, fallback)


def controlled_inverters(net: pandapowerNet) -> ControlledInverters:
    """PV sgens (``type != "MPV"``) and BES storages in service, with their ratings.

    The rating is the element's ``sn_mva``; where it is missing or not positive, ``|p_mw| / 0.9``
    (an inverter sized for cos phi 0.9 at its nominal power).
    """
    sgen_type = (
        net.sgen["type"].astype(str) if "type" in net.sgen else pd.Series("", net.sgen.index)
    )
    sgen_mask = (sgen_type != MPV_TYPE).to_numpy() & net.sgen.in_service.to_numpy(dtype=bool)
    storage_mask = net.storage.in_service.to_numpy(dtype=bool)
    return ControlledInverters(
        sgen_mask=sgen_mask,
        storage_mask=storage_mask,
        sgen_sn_mva=_rating(net.sgen, net.sgen.p_mw.to_numpy(dtype=float)),
        storage_sn_mva=_rating(net.storage, net.storage.p_mw.to_numpy(dtype=float)),
    )


def _mpv_per_wp(
    config: ScenarioConfig, net, mpv: pd.DataFrame, timestamps, source_steps, store, rngs
) -> tuple[np.ndarray, dict[str, Any]]:
    """Per-Wp profile of every MPV (T, n_mpv) and diagnostics."""
    n_t = len(timestamps)
    zone_ids = sorted(int(z) for z in mpv["zone"].unique())
    info: dict[str, Any] = {"mpv_fallback_steps": 0}
    need_simbench = bool(zone_ids) or config.profile_source == "simbench"
    reference, reference_code = mpv_reference_net(net)
    if reference_code is not None and need_simbench:
        info["mpv_reference_profiles"] = reference_code
    sim_pool = (
        simbench_per_wp_profiles(reference, steps=source_steps)
        if need_simbench
        else pd.DataFrame(index=pd.RangeIndex(n_t))
    )
    fallback = assign_zone_profiles(zone_ids, list(sim_pool.columns), rng=rngs["profiles_fallback"])
    source = config.profile_source
    store_pool = None
    if source == "store" and store is None:
        raise ConfigError("profile_source='store' needs a store (--store DIR)")
    if source in ("store", "auto") and store is not None:
        exact = not in_simbench_year(pd.DatetimeIndex(timestamps))
        store_pool = store_per_wp_profiles(store, timestamps, exact=exact)
        if store_pool.shape[1] == 0:
            at = "at the simulated stamps" if exact else "at the same UTC month, day and time"
            why = (
                "the store has no usable MPV data for the simulated steps (systems need a "
                f"dc_power_w and profiles from `mpvbench profiles` {at})"
            )
            if source == "store":
                raise ConfigError(why)
            log.warning("%s: MPVs use SimBench PV profiles", why)
            info["profile_note"] = f"{why}: MPVs use SimBench PV profiles"
            store_pool = None
    per_zone: dict[int, np.ndarray] = {}
    if store_pool is not None:
        assignment = assign_zone_profiles(zone_ids, list(store_pool.columns), rng=rngs["profiles"])
        for z in zone_ids:
            filled, n_missing = fill_missing(
                store_pool[assignment[z]].to_numpy(), sim_pool[fallback[z]].to_numpy()
            )
            per_zone[z] = filled
            info["mpv_fallback_steps"] += n_missing
        info["profile_source"] = "store"
    else:
        assignment = fallback
        for z in zone_ids:
            per_zone[z] = sim_pool[fallback[z]].to_numpy(dtype=float)
        info["profile_source"] = "simbench"
    info["mpv_values"] = _count_sources(mpv, store_pool, assignment, n_t)
    info["zone_profiles"] = dict(assignment)
    mpv["profile_id"] = [assignment[int(z)] for z in mpv["zone"]]
    per_wp = np.zeros((n_t, len(mpv)))
    for k, z in enumerate(mpv["zone"]):
        per_wp[:, k] = per_zone[int(z)]
    return per_wp, info


_PREPARED_CACHE_SIZE = 8
_WINDOW_CACHE_SIZE = 8
_window_cache: dict[tuple, dict] = {}


def _file_ident(name: str | None) -> tuple | None:
    """A file's resolved path, size and modification time (None without a file)."""
    if not name:
        return None
    path = Path(name)
    try:
        st = path.stat()
    except OSError:
        return (name, None)
    return (str(path.resolve()), st.st_size, st.st_mtime_ns)


def _grid_key(
    grid: str, pv_at_bes_buses: bool, tap_pos: int | None = None, feeder: tuple | None = None
) -> tuple:
    """Cache key of a grid: the SimBench code, or a JSON file's path, size and modification time,
    with the options that change the template (PV at BES buses, the transformer tap, and last the
    household PV and batteries of :func:`_feeder_key`)."""
    if is_simbench_code(grid):
        return (grid, pv_at_bes_buses, tap_pos, feeder)
    ident = _file_ident(grid)
    if ident is None or ident[1] is None:
        return (grid, pv_at_bes_buses, tap_pos, None, feeder)
    return (ident[0], pv_at_bes_buses, tap_pos, ident[1], ident[2], feeder)


def _feeder_key(config: ScenarioConfig) -> tuple:
    """What of ``config`` changes a grid template: household PV systems, battery placement."""
    return (config.pv.systems, _file_ident(config.pv.systems), config.batteries)


def _config_key(config: ScenarioConfig) -> tuple:
    """The template cache key of a scenario."""
    return _grid_key(config.grid, config.pv_at_bes_buses, config.trafo_tap_pos, _feeder_key(config))


_prepared_cache: dict[tuple, tuple[Any, pd.Series, list]] = {}


def _prepared_grid(key: tuple) -> tuple[Any, pd.Series, list]:
    """The grid with its PV systems at BES buses and its feeder zones, built once per grid.

    Every scenario of a grid starts from a :func:`copy_net` of this template (no deep copy of the
    SimBench net, no ``create_sgen`` per scenario): only MPVs, injections and parameters differ.
    The templates are read-only.
    """
    hit = _prepared_cache.get(key)
    if hit is None:
        hit = _prepare_grid(key)
        if len(_prepared_cache) >= _PREPARED_CACHE_SIZE:
            _prepared_cache.pop(next(iter(_prepared_cache)))
        _prepared_cache[key] = hit
    return hit


def prepared_grids(configs: Iterable[ScenarioConfig]) -> dict[tuple, Any]:
    """The grid templates the scenarios of ``configs`` start from, by cache key.

    A study hands them to its worker processes (:func:`seed_prepared_grids`), so that a grid is
    read (SimBench's CSV files take seconds to parse) once per study instead of once per worker.
    Scenarios under the "pide" conventions build their grids their own way and are left out.
    """
    keys = {_config_key(c) for c in configs if c.conventions != "pide"}
    return {key: _prepared_grid(key) for key in sorted(keys, key=repr)[:_PREPARED_CACHE_SIZE]}


def seed_prepared_grids(prepared: dict[tuple, Any]) -> None:
    """Take the grid templates of :func:`prepared_grids` (built in another process) as built."""
    for key, value in prepared.items():
        if key not in _prepared_cache and len(_prepared_cache) < _PREPARED_CACHE_SIZE:
            _prepared_cache[key] = value


def _prepare_grid(key: tuple) -> tuple[Any, pd.Series, list]:
    grid, pv_at_bes_buses, tap_pos, feeder = key[0], key[1], key[2], key[-1]
    net = load_grid(grid)
    if tap_pos is not None:
        set_tap_pos(net, tap_pos)
    if len(net.sgen) and (net.sgen["type"].astype(str) == MPV_TYPE).any():
        raise ConfigError(
            f"grid {grid!r} already has MPV sgens (a scenario's saved grid?): give the "
            "original grid; MPVs are placed from beta, gamma1 and gamma2"
        )
    check_study_grid(net, name=f"grid {grid}")
    zones = feeder_zones(net)
    if feeder is not None:
        from mpvbench.simulate.config import PvConfig

        pv_systems, _, batteries = feeder
        prepare_feeder(net, zones, pv=PvConfig(systems=pv_systems), batteries=batteries)
    pv_at_bes = add_pv_at_bes_buses(net) if pv_at_bes_buses else []
    return net, zones, list(pv_at_bes)


def _window_profiles(
    key: tuple,
    net,
    n_template_sgen: int,
    steps: np.ndarray,
    timestamps: pd.DatetimeIndex,
    config: ScenarioConfig,
) -> dict:
    """:func:`grid_profiles` of the template's elements at the SimBench steps ``steps`` (cached
    per grid, window and the study's load and PV options), or on a grid or study beyond
    SimBench's profiles :func:`mpvbench.simulate.feeder.feeder_profiles` at the study's own
    stamps ``timestamps``, with zero columns for the MPVs that ``net`` appends to the template's
    sgens (their powers are set from the MPV profiles later)."""
    steps = np.asarray(steps, dtype=np.int64)
    n_steps = len(steps)
    contiguous = bool(n_steps) and bool(np.all(np.diff(steps) == 1))
    skey = (int(steps[0]), n_steps) if contiguous else (steps.tobytes(),)
    wkey = (key, *skey, int(timestamps[0].value) if n_steps else 0, config.loads, config.pv)
    prof = _window_cache.get(wkey)
    if prof is None:
        template = _prepared_grid(key)[0]
        simbench = grid_profiles(template, steps=steps) if has_simbench_profiles(template) else None
        if simbench is not None and not needs_feeder_profiles(template, config):
            every = {
                "load_source": dict.fromkeys(map(int, template.load.index), "simbench"),
                "sgen_source": dict.fromkeys(map(int, template.sgen.index), "simbench"),
            }
            prof = {**simbench, "info": every}
        else:
            prof = feeder_profiles(template, config, timestamps, simbench)
        if len(_window_cache) >= _WINDOW_CACHE_SIZE:
            _window_cache.pop(next(iter(_window_cache)))
        _window_cache[wkey] = prof
    n_extra = len(net.sgen) - n_template_sgen
    sgen = prof["sgen_p_mw"]
    if n_extra:
        sgen = np.hstack([sgen, np.zeros((n_steps, n_extra))])
    return {
        "timestamps": prof["timestamps"],
        "info": dict(prof.get("info", {})),
        "load_p_mw": prof["load_p_mw"].copy(),
        "load_q_mvar": prof["load_q_mvar"].copy(),
        "sgen_p_mw": np.ascontiguousarray(sgen, dtype=float).copy(),
        "storage_p_mw": prof["storage_p_mw"].copy(),
    }


def _count_sources(mpv: pd.DataFrame, store_pool, assignment, n_t: int) -> dict[str, int]:
    """MPV values (MPVs x steps) by the source of their profile value.

    ``measured``, ``interpolated`` and ``modelled`` are the store profile's sources
    (:mod:`mpvbench.profiles`); ``simbench`` counts values from SimBench PV profiles.
    """
    counts = dict.fromkeys(("measured", "interpolated", "modelled", "simbench"), 0)
    sources = None if store_pool is None else store_pool.attrs.get("sources")
    for z, n_mpv in mpv["zone"].value_counts().items():
        col = assignment[int(z)]
        if sources is None or col not in sources:
            counts["simbench"] += n_mpv * n_t
            continue
        values = pd.Series(sources[col]).replace("", "simbench").value_counts()
        for name, n in values.items():
            counts[str(name)] = counts.get(str(name), 0) + int(n) * n_mpv
    return counts


def _feeder_info(window: dict[str, Any]) -> dict[str, Any]:
    """Where the loads' and sgens' powers came from, counted (for scenarios.parquet)."""
    out: dict[str, Any] = {}
    if "load_source" in window:
        out["load_sources"] = dict(pd.Series(window["load_source"]).value_counts().sort_index())
    if "sgen_source" in window:
        counts = pd.Series(window["sgen_source"]).replace("", "mpv").value_counts().sort_index()
        out["sgen_sources"] = {k: int(v) for k, v in counts.items() if k != "mpv"}
    if "annual_kwh" in window:
        out["load_annual_kwh"] = float(sum(window["annual_kwh"].values()))
    return out


def build_scenario(config: ScenarioConfig, *, store: Any = None) -> Scenario:
    """Assemble one scenario.

    Parameters
    ----------
    config : ScenarioConfig
        The scenario.
    store : optional
        Source of MPV profiles (``mpvbench.open_store(...)`` or any object with ``systems()`` and
        ``profiles()`` or ``readings()``); see :mod:`mpvbench.simulate.mpv_profiles`.

    Returns
    -------
    Scenario

    Raises
    ------
    ConfigError
        On an unknown grid, a window outside the profile year, a step length other than 15 min, or
        ``profile_source="store"`` without usable store data.
    """
    if config.conventions == "pide":  # the authors' code, step by step
        from mpvbench.simulate.conventions import build_pide_scenario

        return build_pide_scenario(config, store=store)
    if config.step_minutes != STEP_MINUTES:
        raise ConfigError(
            f"step_minutes must be {STEP_MINUTES} (the SimBench profile step), got "
            f"{config.step_minutes}"
        )
    dt_h = config.step_minutes / 60.0
    rngs = scenario_rngs(config.seed)
    t_start = time.perf_counter()
    key = _config_key(config)
    template, zones, pv_at_bes = _prepared_grid(key)
    net = copy_net(template)
    zones = zones.copy()
    n_template_sgen = len(net.sgen)
    sites = choose_mpv_buses(net, beta=config.beta, rng=rngs["placement"])
    mpv = add_mpvs(net, sites, zones, gamma1_w=config.gamma1_w, gamma2_wp=config.gamma2_wp)
    timestamps, source_steps = study_steps(config.start, n_steps=config.n_steps)
    prof = _window_profiles(key, net, n_template_sgen, source_steps, timestamps, config)
    load_p, load_q = prof["load_p_mw"], prof["load_q_mvar"]
    sgen_p = prof["sgen_p_mw"]

    per_wp, info = _mpv_per_wp(config, net, mpv, timestamps, source_steps, store, rngs)
    info["simbench_timestamps"] = profile_timestamps()[source_steps]
    info["calendar"] = "simbench" if in_simbench_year(timestamps) else "mapped"
    info.update(_feeder_info(prof["info"]))
    gamma2 = float(config.gamma2_wp)
    reached = None
    if config.alpha_target is not None:
        gamma2, reached = gamma2_for_alpha(
            per_wp,
            gamma1_w=config.gamma1_w,
            load_e_mw=float(load_p.sum()),
            alpha_target=float(config.alpha_target),
        )
    mpv["wp"] = gamma2
    mpv_cols = net.sgen.index.get_indexer(mpv["sgen"])
    net.sgen.loc[mpv["sgen"], "p_mw"] = w_to_mw(min(config.gamma1_w, gamma2))
    mpv_p_mw = w_to_mw(mpv_power_w(per_wp, gamma1_w=config.gamma1_w, gamma2_wp=gamma2))
    sgen_p[:, mpv_cols] = mpv_p_mw
    alpha = penetration(mpv_p_mw, load_p)
    info.update(gamma2_wp=gamma2, alpha_target_reached=reached, pv_at_bes_sgens=pv_at_bes)

    noise = config.noise
    f_load = noise_factor(
        rngs["noise_load"],
        load_p.shape,
        sigma=noise.load_sigma,
        truncate_sigma=noise.truncate_sigma,
    )
    load_p, load_q = load_p * f_load, load_q * f_load
    is_mpv = np.zeros(len(net.sgen), bool)
    is_mpv[mpv_cols] = True
    pv_cols = np.flatnonzero(~is_mpv)
    f_pv = noise_factor(
        rngs["noise_pv"],
        (len(timestamps), pv_cols.size),
        sigma=noise.pv_sigma,
        truncate_sigma=noise.truncate_sigma,
    )
    sgen_p[:, pv_cols] *= f_pv
    f_mpv = noise_factor(
        rngs["noise_mpv"],
        mpv_p_mw.shape,
        sigma=noise.mpv_sigma,
        truncate_sigma=noise.truncate_sigma,
    )
    # a noisy MPV still cannot exceed its inverter limit
    sgen_p[:, mpv_cols] = np.minimum(mpv_p_mw * f_mpv, w_to_mw(config.gamma1_w))
    # what the MPV powers are made of, so that they can be remade for another gamma1/gamma2
    # (mpvbench.simulate.hosting): per-Wp profile [W/Wp] and noise factor, (T, n_mpv) each
    info.update(mpv_per_wp=per_wp, mpv_noise_factor=f_mpv)

    # out-of-service elements inject nothing
    load_p[:, ~net.load.in_service.to_numpy(bool)] = 0.0
    load_q[:, ~net.load.in_service.to_numpy(bool)] = 0.0
    sgen_p[:, ~net.sgen.in_service.to_numpy(bool)] = 0.0

    params = draw_bes_params(net.storage, config.bes, rngs["bes"])
    t_dispatch = time.perf_counter()
    bes = dispatch(
        config.strategy,
        net=net,
        zones=zones,
        load_p_mw=load_p,
        sgen_p_mw=sgen_p,
        timestamps=timestamps,
        params=params,
        bes=config.bes,
        dt_h=dt_h,
    )
    t_dispatch = time.perf_counter() - t_dispatch
    bes.params.index = net.storage.index
    storage_p = bes.storage_p_mw
    storage_p[:, ~net.storage.in_service.to_numpy(bool)] = 0.0
    injections = Injections(
        load_p_mw=np.ascontiguousarray(load_p),
        load_q_mvar=np.ascontiguousarray(load_q),
        sgen_p_mw=np.ascontiguousarray(sgen_p),
        storage_p_mw=np.ascontiguousarray(storage_p),
    )
    info["seconds"] = {
        "build": time.perf_counter() - t_start - t_dispatch,
        "dispatch": t_dispatch,
    }
    return Scenario(
        config=config,
        net=net,
        timestamps=pd.DatetimeIndex(timestamps),
        zones=zones,
        injections=injections,
        controlled=controlled_inverters(net),
        bes=bes,
        mpv=mpv,
        alpha=alpha,
        info=info,
    )
