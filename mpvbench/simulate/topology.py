"""What a study needs from any pandapower LV grid, checked up front; feeder ends and BES buses.

A study grid may be any pandapower net (a SimBench code, ``pandapower.to_json`` of a net built by
hand, exported from a GIS or converted by ``pandapower.converter``). :func:`check_study_grid`
checks, before any scenario is built, what the method relies on, and raises one
:class:`~mpvbench.errors.ConfigError` that names every offending element:

* **one slack**: exactly one in-service ``ext_grid`` (the batched engine solves around one
  reference bus; a ``gen`` with ``slack=True`` is not supported), at an in-service bus;
* **elements at real buses**: every load, sgen and storage names a bus of ``net.bus``, and every
  in-service one sits at an in-service bus that is connected to the slack (pandapower would give an
  isolated load NaN results, or drop it silently);
* **loads**: at least one in-service load (MPVs are placed at load buses);
* **radial feeders**: the low-voltage side, cut at the transformers and respecting open switches,
  holds no mesh. Feeder control zones, feeder ends and the zone strategies (PV-BES-2, -3) assume
  that every bus hangs on exactly one path to the substation. Parallel branches between the same
  two buses (a doubled cable) do not mesh a feeder and are accepted.

What the topology gives every radial grid (documented in docs/own-feeder.md):

* feeder control zones: :func:`mpvbench.simulate.zones.feeder_zones` (the branches leaving each
  transformer's LV busbar, multi-source Dijkstra over line lengths);
* MPV sites: the buses with an in-service load (:func:`mpvbench.simulate.placement.choose_mpv_buses`);
* BES sites (:func:`bes_buses`): the grid's own storages, or one per feeder end
  (:func:`feeder_ends`: the load bus of each zone farthest from the busbar along the lines), or
  every load bus, or buses given in the study.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import networkx as nx
import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from pandapower.auxiliary import pandapowerNet

log = logging.getLogger(__name__)

__all__ = ["check_study_grid", "feeder_ends", "bes_buses", "element_label", "MAX_NAMED"]

#: at most this many offending elements are named in one message (the count is always given)
MAX_NAMED = 8
#: element tables whose rows must sit at a bus
_BUS_ELEMENTS = ("load", "sgen", "storage")


def element_label(net: pandapowerNet, table: str, index: int) -> str:
    """``load 3 ('Load R11')``: an element's table, index and name where it has one."""
    name = None
    if table in net and "name" in net[table] and index in net[table].index:
        value = net[table].at[index, "name"]
        if isinstance(value, str) and value.strip():
            name = value
    return f"{table} {index}" + (f" ({name!r})" if name else "")


def _listing(items: list[str]) -> str:
    shown = ", ".join(items[:MAX_NAMED])
    more = len(items) - MAX_NAMED
    return shown + (f" and {more} more" if more > 0 else "")


def _in_service(df: pd.DataFrame) -> pd.Series:
    if "in_service" not in df:
        return pd.Series(True, index=df.index)
    return df["in_service"].fillna(False).astype(bool)


def _lv_graph(net: pandapowerNet) -> nx.Graph:
    import pandapower.topology as top

    return top.create_nxgraph(
        net, respect_switches=True, include_trafos=False, include_trafo3ws=False, multi=False
    )


def check_study_grid(net: pandapowerNet, *, name: str = "grid") -> None:
    """Raise :class:`ConfigError` unless the grid has what a study needs (module docstring).

    Parameters
    ----------
    net : pandapowerNet
        The grid as loaded (:func:`mpvbench.simulate.grids.load_grid`).
    name : str
        How the grid is named in the message (its code or file).

    Raises
    ------
    ConfigError
        ``grid X: ...`` with every problem found, each naming its elements.
    """
    import pandapower.topology as top

    problems: list[str] = []
    buses = net.bus.index
    bus_on = _in_service(net.bus)
    ext = net.ext_grid if "ext_grid" in net else pd.DataFrame()
    ext_on = ext[_in_service(ext)] if len(ext) else ext
    gen = net.gen if "gen" in net else pd.DataFrame()
    slack_gens = gen[_in_service(gen) & gen.get("slack", False).astype(bool)] if len(gen) else gen
    if len(slack_gens):
        labels = [element_label(net, "gen", int(i)) for i in slack_gens.index]
        problems.append(
            f"{_listing(labels)} is a slack generator; give the slack as one ext_grid "
            "(the engine solves around one external grid)"
        )
    if len(ext_on) == 0:
        problems.append(
            "no slack: net.ext_grid has no in-service external grid (create one at the MV or "
            "LV busbar with pandapower.create_ext_grid)"
        )
    elif len(ext_on) > 1:
        labels = [element_label(net, "ext_grid", int(i)) for i in ext_on.index]
        problems.append(
            f"{len(ext_on)} slacks ({_listing(labels)}): the engine solves around exactly one "
            "in-service ext_grid; set the others out of service"
        )
    else:
        slack_bus = int(ext_on.bus.iloc[0])
        if slack_bus not in buses:
            problems.append(f"the ext_grid is at bus {slack_bus}, which net.bus does not have")
        elif not bool(bus_on.loc[slack_bus]):
            problems.append(f"the ext_grid is at bus {slack_bus}, which is out of service")
    loads_on = _in_service(net.load) if len(net.load) else pd.Series(dtype=bool)
    if len(net.load) == 0 or not loads_on.any():
        problems.append("no in-service load (MPVs are placed at the buses of loads)")
    for table in _BUS_ELEMENTS:
        df = net[table] if table in net else pd.DataFrame()
        if not len(df):
            continue
        missing = ~df["bus"].isin(buses)
        if missing.any():
            labels = [
                f"{element_label(net, table, int(i))} at bus {df.at[i, 'bus']}"
                for i in df.index[missing]
            ]
            problems.append(f"{_listing(labels)}: no such bus in net.bus")
        on = _in_service(df) & ~missing
        bus_ok = df["bus"].map(bus_on.to_dict()).astype("boolean").fillna(False).astype(bool)
        dead = on & ~bus_ok
        if dead.any():
            labels = [
                f"{element_label(net, table, int(i))} at bus {df.at[i, 'bus']}"
                for i in df.index[dead]
            ]
            problems.append(f"{_listing(labels)}: in service at an out-of-service bus")
    if problems:  # the topology checks below need a slack and real buses
        raise ConfigError(f"{name}: " + "; ".join(problems))

    supplied = set(top.connected_component(top.create_nxgraph(net), int(ext_on.bus.iloc[0])))
    for table in _BUS_ELEMENTS:
        df = net[table] if table in net else pd.DataFrame()
        if not len(df):
            continue
        isolated = _in_service(df) & ~df["bus"].isin(supplied)
        if isolated.any():
            labels = [
                f"{element_label(net, table, int(i))} at bus {df.at[i, 'bus']}"
                for i in df.index[isolated]
            ]
            problems.append(
                f"{_listing(labels)}: not connected to the slack (an open switch or a missing "
                "line); set it out of service or connect its bus"
            )
    mesh = _first_mesh(net)
    if mesh:
        problems.append(
            "a meshed part on the low-voltage side (the loop "
            + " - ".join(str(b) for b in mesh)
            + " of buses): feeder zones and the zone strategies assume radial feeders; open a "
            "switch (net.switch closed=False) or set a line out of service to break the loop"
        )
    if problems:
        raise ConfigError(f"{name}: " + "; ".join(problems))


def _first_mesh(net: pandapowerNet) -> list[int]:
    """Buses of one loop of the LV side (transformers cut, open switches respected), or []."""
    graph = _lv_graph(net)
    try:
        cycle = nx.find_cycle(graph)
    except nx.NetworkXNoCycle:
        return []
    return [int(u) for u, _ in cycle] + [int(cycle[0][0])]


def _distances_from_busbar(net: pandapowerNet) -> dict[int, float]:
    """Line length [km] from the nearest substation busbar to every reachable bus."""
    from mpvbench.simulate.zones import _edge_weight, substation_buses

    graph = _lv_graph(net)
    sources = [b for b in substation_buses(net) if b in graph]
    if not sources:
        return {}
    dist = nx.multi_source_dijkstra_path_length(graph, sources, weight=_edge_weight)
    return {int(b): float(d) for b, d in dist.items()}


def feeder_ends(net: pandapowerNet, zones: pd.Series) -> list[int]:
    """The end bus of every feeder zone: its load bus farthest from the busbar along the lines.

    Parameters
    ----------
    net : pandapowerNet
        A radial grid (:func:`check_study_grid`).
    zones : Series
        Feeder zone of every bus (:func:`mpvbench.simulate.zones.feeder_zones`).

    Returns
    -------
    list of int
        One bus per zone that has an in-service load, in zone order; ties in distance go to the
        smaller bus index.
    """
    dist = _distances_from_busbar(net)
    load_buses = set(net.load.bus[_in_service(net.load)].astype(int))
    ends = []
    for zone in sorted(int(z) for z in zones.unique() if z >= 0):
        members = [int(b) for b in zones.index[zones == zone] if int(b) in load_buses]
        if not members:
            continue
        ends.append(min(members, key=lambda b: (-dist.get(b, -np.inf), b)))
    return ends


def bes_buses(net: pandapowerNet, zones: pd.Series, placement: str, buses=()) -> list[int]:
    """Buses that get a battery under a placement rule (see :class:`BatteriesConfig`).

    ``"feeder_ends"``: :func:`feeder_ends`; ``"load_buses"``: every bus with an in-service load,
    sorted; ``"buses"``: the given buses (each must exist and carry a load or be in a zone);
    ``"grid"``: none (the grid's own storages are the batteries).

    Raises
    ------
    ConfigError
        A given bus is not in the grid or not in service.
    """
    if placement == "grid":
        return []
    if placement == "feeder_ends":
        return feeder_ends(net, zones)
    if placement == "load_buses":
        return sorted({int(b) for b in net.load.bus[_in_service(net.load)]})
    bad = [int(b) for b in buses if int(b) not in net.bus.index]
    if bad:
        raise ConfigError(f"batteries.buses: no bus {_listing([str(b) for b in bad])} in the grid")
    off = [int(b) for b in buses if not bool(_in_service(net.bus).loc[int(b)])]
    if off:
        raise ConfigError(
            f"batteries.buses: bus {_listing([str(b) for b in off])} is out of service"
        )
    return [int(b) for b in buses]
