"""Own feeders: what a scenario on any pandapower LV grid needs beside SimBench's profiles.

:mod:`mpvbench.simulate.scenario` calls this module where a grid, or the study, leaves SimBench:

* :func:`prepare_feeder` adds, once per grid template, the household PV of ``[base.pv]`` and the
  batteries of ``[base.batteries]`` (:func:`mpvbench.simulate.topology.bes_buses`);
* :func:`feeder_profiles` gives the powers of a window of steps: loads from SimBench's profiles
  where the grid has them and the study keeps them, else from :mod:`mpvbench.simulate.loads`;
  sgens from SimBench's profiles where they have one, from ``pv.table`` where it names them, else
  modelled with pvlib (:mod:`mpvbench.simulate.household_pv`);
* :func:`mpv_reference_net` is the net whose SimBench PV profiles feed the MPVs without a store
  (the grid itself, or :data:`MPV_REFERENCE_PROFILES` for a grid without SimBench profiles);
* :func:`check_study_configs` runs the up-front checks of every grid of a study
  (:func:`mpvbench.simulate.topology.check_study_grid`) and refuses what cannot run
  (``conventions = "pide"`` on a grid without SimBench profiles, SimBench load profiles on a
  grid without them).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from pandapower.auxiliary import pandapowerNet

    from mpvbench.simulate.config import BatteriesConfig, PvConfig, ScenarioConfig

log = logging.getLogger(__name__)

__all__ = [
    "MPV_REFERENCE_PROFILES",
    "BES_TYPE",
    "has_simbench_profiles",
    "uses_simbench_loads",
    "prepare_feeder",
    "feeder_profiles",
    "mpv_reference_net",
    "needs_feeder_profiles",
    "check_study_configs",
]

#: SimBench's PV profiles PV1-PV8 (the year 2016, shipped with the simbench package, from which
#: every SimBench grid takes its PV profiles) feed the MPVs of a grid without SimBench profiles
#: when no store is given: the same kind of profile MPVs get on SimBench grids
MPV_REFERENCE_PROFILES = "simbench:1-complete_data-mixed-all-0-sw/RESProfile.csv"
#: ``net.storage.type`` of a battery added by ``[base.batteries]``
BES_TYPE = "BES"


def has_simbench_profiles(net: pandapowerNet) -> bool:
    """True if the net carries SimBench's profile year (``net.profiles["load"]`` with rows)."""
    profiles = net.get("profiles") if "profiles" in net else None
    return bool(profiles) and "load" in profiles and len(profiles["load"]) > 0


def uses_simbench_loads(net: pandapowerNet, config: ScenarioConfig) -> bool:
    """True if the scenario's loads follow SimBench's profiles (``loads.source``, the grid)."""
    source = config.loads.source
    return source == "simbench" or (source == "auto" and has_simbench_profiles(net))


def prepare_feeder(
    net: pandapowerNet, zones: pd.Series, *, pv: PvConfig, batteries: BatteriesConfig
) -> dict[str, list[int]]:
    """Add the study's household PV and batteries to a grid template (in place).

    Returns
    -------
    dict
        ``household_pv_sgens`` and ``added_storages``: indices of the new elements.
    """
    from mpvbench.simulate.household_pv import add_household_pv, read_pv_systems
    from mpvbench.simulate.topology import bes_buses

    pv_sgens: list[int] = []
    if pv.systems:
        pv_sgens = add_household_pv(net, read_pv_systems(pv.systems, net))
    added: list[int] = []
    buses = bes_buses(net, zones, batteries.placement, batteries.buses)
    if buses:
        import pandapower as pp

        p_mw = batteries.p_kw / 1000.0
        e_mwh = batteries.e_kwh / 1000.0
        n = len(buses)
        for k, bus in enumerate(buses):
            added.append(
                int(
                    pp.create_storage(
                        net,
                        int(bus),
                        p_mw=0.0,
                        max_e_mwh=e_mwh,
                        sn_mva=p_mw,
                        min_p_mw=-p_mw,
                        max_p_mw=p_mw,
                        name=f"BES {k}" if n > 1 else "BES",
                        type=BES_TYPE,
                    )
                )
            )
    return {"household_pv_sgens": pv_sgens, "added_storages": added}


def feeder_profiles(
    net: pandapowerNet, config: ScenarioConfig, timestamps: pd.DatetimeIndex, simbench: dict | None
) -> dict[str, Any]:
    """Powers of a window of steps for a grid template (module docstring).

    Parameters
    ----------
    net : pandapowerNet
        The grid template (household PV, batteries and PV at BES buses added).
    config : ScenarioConfig
        The scenario (``loads``, ``pv``).
    timestamps : DatetimeIndex
        The window's UTC steps.
    simbench : dict or None
        :func:`mpvbench.simulate.grids.grid_profiles` of the window where the grid has SimBench
        profiles, else None.

    Returns
    -------
    dict
        ``timestamps``, ``load_p_mw``, ``load_q_mvar``, ``sgen_p_mw``, ``storage_p_mw`` (as
        :func:`~mpvbench.simulate.grids.grid_profiles`) and ``info``: ``load_source`` (per load),
        ``annual_kwh``, ``sgen_source`` (per sgen: "simbench", "table", "pvlib"),
        ``pv_default_orientation``.
    """
    from mpvbench.simulate.household_pv import pv_profiles_mw
    from mpvbench.simulate.loads import load_profiles, read_profile_table

    n_t = len(timestamps)
    info: dict[str, Any] = {}
    if uses_simbench_loads(net, config):
        if simbench is None:
            raise ConfigError(
                f"loads.source 'simbench': grid {config.grid!r} has no SimBench profiles; choose "
                "'bdew' or 'table' (or 'auto')"
            )
        load_p, load_q = simbench["load_p_mw"].copy(), simbench["load_q_mvar"].copy()
        info["load_source"] = {int(i): "simbench" for i in net.load.index}
    else:
        load_p, load_q, load_info = load_profiles(net, config.loads, timestamps)
        info.update(load_info)
    n_sgen = len(net.sgen)
    sgen_p = np.zeros((n_t, n_sgen))
    source = np.full(n_sgen, "", dtype=object)
    if simbench is not None:
        has_profile = (
            net.sgen["profile"].notna().to_numpy()
            if "profile" in net.sgen
            else np.zeros(n_sgen, bool)
        )
        sgen_p[:, has_profile] = simbench["sgen_p_mw"][:, has_profile]
        source[has_profile] = "simbench"
    if config.pv.table:
        tp, _ = read_profile_table(config.pv.table, net, timestamps, table="sgen", field="pv.table")
        pos = net.sgen.index.get_indexer(tp.columns)
        sgen_p[:, pos] = tp.to_numpy(dtype=float)
        source[pos] = "table"
    is_mpv = (net.sgen["type"].astype(str) == "MPV").to_numpy() if n_sgen else np.zeros(0, bool)
    model = np.flatnonzero((source == "") & ~is_mpv)
    if model.size:
        modelled, pv_info = pv_profiles_mw(net, model, config.pv, timestamps)
        sgen_p[:, model] = modelled
        source[model] = "pvlib"
        info.update(pv_info)
    info["sgen_source"] = {int(i): str(s) for i, s in zip(net.sgen.index, source, strict=True)}
    storage_p = (
        simbench["storage_p_mw"].copy()
        if simbench is not None and simbench["storage_p_mw"].shape[1] == len(net.storage)
        else np.tile(net.storage.p_mw.to_numpy(dtype=float), (n_t, 1))
    )
    return {
        "timestamps": pd.DatetimeIndex(timestamps),
        "load_p_mw": np.ascontiguousarray(load_p, dtype=float),
        "load_q_mvar": np.ascontiguousarray(load_q, dtype=float),
        "sgen_p_mw": np.ascontiguousarray(sgen_p, dtype=float),
        "storage_p_mw": np.ascontiguousarray(storage_p, dtype=float),
        "info": info,
    }


@functools.cache
def _simbench_pv_profiles() -> pd.DataFrame:
    """SimBench's PV1-PV8 profile year as in ``net.profiles["renewables"]`` (read once)."""
    from importlib.resources import files

    source = files("simbench") / "networks" / "1-complete_data-mixed-all-0-sw" / "RESProfile.csv"
    with source.open("rb") as fh:
        frame = pd.read_csv(fh, sep=";", usecols=lambda c: c == "time" or str(c).startswith("PV"))
    return frame


def mpv_reference_net(net: pandapowerNet) -> tuple[Any, str | None]:
    """What MPVs take SimBench PV profiles from, and its name (None: the grid itself).

    A grid with SimBench profiles is its own reference; any other grid gets SimBench's PV1-PV8
    (:data:`MPV_REFERENCE_PROFILES`), as a mapping with ``profiles["renewables"]`` like a SimBench
    net's (what :func:`mpvbench.simulate.mpv_profiles.simbench_per_wp_profiles` reads).
    """
    if has_simbench_profiles(net):
        return net, None
    return {"profiles": {"renewables": _simbench_pv_profiles()}}, MPV_REFERENCE_PROFILES


def needs_feeder_profiles(net: pandapowerNet, config: ScenarioConfig) -> bool:
    """True unless the scenario runs on SimBench's own profiles alone (the SimBench path)."""
    if not has_simbench_profiles(net) or not uses_simbench_loads(net, config):
        return True
    if config.pv.table or config.pv.systems:
        return True
    if "profile" not in net.sgen:
        return len(net.sgen) > 0
    is_mpv = net.sgen["type"].astype(str) == "MPV"
    return bool((net.sgen["profile"].isna() & ~is_mpv).any())


def check_study_configs(configs: Iterable[ScenarioConfig]) -> None:
    """The up-front checks of a study's grids and feeder options (module docstring).

    Raises
    ------
    ConfigError
        The first grid that fails, with every problem of it.
    """
    from mpvbench.simulate.grids import load_grid
    from mpvbench.simulate.scenario import _config_key, _prepared_grid
    from mpvbench.simulate.topology import check_study_grid

    seen: dict[str, bool] = {}
    for config in configs:
        if config.grid not in seen:
            if config.conventions == "pide":
                net = load_grid(config.grid)
                check_study_grid(net, name=f"grid {config.grid}")
            else:  # checked while the template is built, and kept for the scenarios
                net = _prepared_grid(_config_key(config))[0]
            seen[config.grid] = has_simbench_profiles(net)
        simbench = seen[config.grid]
        if config.conventions == "pide":
            if not simbench:
                raise ConfigError(
                    f"conventions 'pide': grid {config.grid!r} is no SimBench grid; the authors' "
                    "code needs SimBench's profile year, PV_Storage units and sgen profiles "
                    "(use a SimBench code, or conventions 'mpvbench')"
                )
            changed = [
                name
                for name, value, default in (
                    ("loads.source", config.loads.source, ("auto", "simbench")),
                    ("pv.systems", config.pv.systems, (None,)),
                    ("pv.table", config.pv.table, (None,)),
                    ("batteries.placement", config.batteries.placement, ("grid",)),
                )
                if value not in default
            ]
            if changed:
                raise ConfigError(
                    f"conventions 'pide' follows the authors' code on SimBench's own loads, PV "
                    f"and batteries; {', '.join(changed)} cannot be used with it"
                )
        elif simbench and config.loads.source in ("auto", "simbench"):
            unused = [
                f"loads.{name}"
                for name in ("annual_kwh", "energy_column", "energy_file", "full_load_hours")
                if getattr(config.loads, name) is not None
            ]
            if config.loads.profile_column or config.loads.bdew_profile != "H0":
                unused.append("loads.bdew_profile/profile_column")
            if unused:
                raise ConfigError(
                    f"{', '.join(unused)}: grid {config.grid!r} keeps its SimBench load profiles "
                    f"(loads.source {config.loads.source!r}), which these do not change; set "
                    "loads.source = 'bdew' to use BDEW profiles instead"
                )
        elif config.loads.source == "simbench" and not simbench:
            raise ConfigError(
                f"loads.source 'simbench': grid {config.grid!r} has no SimBench profiles "
                "(net.profiles); choose 'bdew' or 'table' (or 'auto': BDEW H0 for every load)"
            )
