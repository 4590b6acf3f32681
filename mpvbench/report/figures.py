"""Figures of a study report, drawn with matplotlib's Agg backend and returned as PNG bytes.

Each function takes plain tables of a results folder (see :mod:`mpvbench.simulate.study`) and
returns one PNG, or ``None`` when the tables hold nothing to draw (a study without that sweep, or
written with ``outputs="metrics"``). Times on the x axis are the local wall clock of the
SimBench grids (Europe/Berlin) at the start of each step, and every time axis names its zone
with the abbreviations it spans ("Europe/Berlin (CEST)"). Voltage axes span at least
:data:`MIN_VM_SPAN_PU`, so that a change of a few 1e-4 pu is not drawn as a cliff.

* :func:`sensitivity_figure` - paper Fig. 4: each of the paper's four metrics against the MPV
  concentration beta, one line per gamma1, one panel column per gamma2.
* :func:`qcontrol_figure` - paper Fig. 5: mean bus voltage and DER reactive power over the day,
  one line per Q-control mode.
* :func:`strategy_figure` - paper Fig. 6: BES power, SoC and mean line loading over the day, one
  panel column per strategy.
* :func:`feeder_profile_figure` - the voltage along each feeder: distance from the transformer
  against voltage, the min-max band over the steps per bus, the EN 50160 limits, and the rise the
  MPVs cause against VDE-AR-N 4105's 3 %.
* :func:`voltage_heatmap` - voltage (or MPV voltage rise) of every bus at every step of one
  scenario, buses ordered by feeder and distance, the colour scale fitted to the data and the
  limits marked.
* :func:`comparison_figure` - the paper's four metrics per scenario, a bar per run (two runs of
  a study side by side).
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import pandas as pd

from mpvbench.report._time import LOCAL_TZ, zone_label

__all__ = [
    "PAPER_METRICS",
    "LOCAL_TZ",
    "png_bytes",
    "sensitivity_figure",
    "qcontrol_figure",
    "strategy_figure",
    "feeder_profile_figure",
    "voltage_heatmap",
    "comparison_figure",
    "MIN_VM_SPAN_PU",
    "MIN_RISE_SPAN_PERCENT",
]

#: the paper's four metrics: column of metrics.parquet -> axis label
PAPER_METRICS = {
    "paper_vm_pu": "VM [pu]",
    "paper_gl_mwh": "GL [MWh]",
    "paper_tl_percent": "TL [%]",
    "paper_ll_percent": "LL [%]",
}
#: smallest span of a voltage axis or colour scale [pu]
MIN_VM_SPAN_PU = 0.02
#: smallest span of a voltage-rise axis or colour scale [%]
MIN_RISE_SPAN_PERCENT = 1.0
#: EN 50160 band and VDE-AR-N 4105 rise limit as drawn [pu], [%]
_VM_LIMITS_PU = (0.90, 1.10)
_RISE_LIMIT_PERCENT = 3.0
_LIMIT_STYLE = {"color": "#c0392b", "linestyle": "--", "linewidth": 1.0}
_DPI = 100
_MARKERS = ("^", "s", "D", "o", "v", "P", "X")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig) -> bytes:
    """The figure as PNG bytes; the figure is closed."""
    plt = _pyplot()
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=_DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return buf.getvalue()


def _span(lo: float, hi: float, minimum: float) -> tuple[float, float]:
    """``(lo, hi)`` widened symmetrically to at least ``minimum``."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return lo, hi
    if hi - lo < minimum:
        mid = 0.5 * (lo + hi)
        return mid - minimum / 2, mid + minimum / 2
    return lo, hi


def _voltage_ylim(ax, values: np.ndarray, minimum: float = MIN_VM_SPAN_PU) -> None:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if not len(values):
        return
    lo, hi = float(values.min()), float(values.max())
    pad = 0.1 * (hi - lo)
    ax.set_ylim(*_span(lo - pad, hi + pad, minimum))


def _local_hours(ts: pd.Series) -> np.ndarray:
    """Hours since local midnight of the first step [h] (may pass 24 on multi-day windows)."""
    local = pd.DatetimeIndex(ts).tz_convert(LOCAL_TZ)
    day0 = local.min().normalize()
    return ((local - day0) / pd.Timedelta(hours=1)).to_numpy(dtype=float)


def sensitivity_figure(
    table: pd.DataFrame, *, metrics: Sequence[str] | None = None, x: str = "beta"
) -> bytes | None:
    """Paper Fig. 4: each metric against beta [%], a line per gamma1, a column per gamma2.

    Parameters
    ----------
    table : DataFrame
        scenarios.parquet merged with metrics.parquet on ``scenario_id``; needs ``beta`` and the
        metric columns, and uses ``gamma1_w`` / ``gamma2_wp`` where they vary. Repetitions of a
        sweep point are averaged.
    metrics : sequence of str, optional
        Metric columns, one panel row each (default: those of :data:`PAPER_METRICS` present).
    """
    metrics = [m for m in (metrics or PAPER_METRICS) if m in table.columns]
    if x not in table.columns or table[x].nunique() < 2 or not metrics:
        return None
    plt = _pyplot()
    g1 = sorted(table["gamma1_w"].unique()) if "gamma1_w" in table else [None]
    g2 = sorted(table["gamma2_wp"].unique()) if "gamma2_wp" in table else [None]
    fig, axes = plt.subplots(
        len(metrics),
        len(g2),
        figsize=(3.0 * len(g2) + 0.8, 2.1 * len(metrics) + 0.6),
        squeeze=False,
        sharex=True,
        sharey="row",
    )
    for j, gamma2 in enumerate(g2):
        sub2 = table if gamma2 is None else table[table["gamma2_wp"] == gamma2]
        for k, gamma1 in enumerate(g1):
            sub = sub2 if gamma1 is None else sub2[sub2["gamma1_w"] == gamma1]
            mean = sub.groupby(x, sort=True)[metrics].mean()
            label = None if gamma1 is None else f"γ1 = {gamma1:g} W"
            for i, metric in enumerate(metrics):
                axes[i, j].plot(
                    mean.index.to_numpy() * 100.0,
                    mean[metric].to_numpy(),
                    marker=_MARKERS[k % len(_MARKERS)],
                    markersize=3,
                    linestyle="--",
                    label=label,
                )
        if gamma2 is not None:
            axes[0, j].set_title(f"γ2 = {gamma2:g} Wp")
        axes[-1, j].set_xlabel("β [%]")
    for i, metric in enumerate(metrics):
        axes[i, 0].set_ylabel(PAPER_METRICS.get(metric, metric))
        for ax in axes[i]:
            ax.grid(True, alpha=0.3)
        if metric == "paper_vm_pu":  # shared row: one honest range for the whole row
            _voltage_ylim(axes[i, 0], table[metric].to_numpy(dtype=float))
    if g1 != [None]:
        axes[0, -1].legend(fontsize="small")
    fig.tight_layout()
    return png_bytes(fig)


def qcontrol_figure(
    bus: pd.DataFrame,
    element: pd.DataFrame,
    labels: pd.Series,
    *,
    dead_band: dict[str, str] | None = None,
) -> bytes | None:
    """Paper Fig. 5: mean bus voltage and DER reactive power over the day per Q mode.

    Parameters
    ----------
    bus : DataFrame
        bus.parquet rows (``scenario_id, ts, bus, vm_pu``); the mean is over every bus of the
        grid at each step (the paper's "average VM across all buses").
    element : DataFrame
        element.parquet rows; DER reactive power is the injection of PV (``q_mvar``) plus BES
        (``-q_mvar``: the storage table counts absorption positive), summed over the units [kvar].
    labels : Series
        Label of each scenario (index ``scenario_id``), e.g. its Q mode.
    dead_band : dict, optional
        Scenario id -> a note for the scenarios whose Q(V) characteristic set no reactive power
        at any step (every inverter voltage inside its dead band); added to their legend entry
        and written in the Q panel.
    """
    if bus.empty or element.empty:
        return None
    plt = _pyplot()
    dead_band = dead_band or {}
    fig, (ax_v, ax_q) = plt.subplots(2, 1, figsize=(8, 5.8), sharex=True)
    der = element[element["element_type"].isin(["pv", "bes"])].copy()
    der["q_inj_mvar"] = np.where(der["element_type"] == "bes", -der["q_mvar"], der["q_mvar"])
    means = []
    for sid, label in labels.items():
        b = bus[bus["scenario_id"] == sid]
        if b.empty:
            continue
        vm = b.groupby("ts", sort=True)["vm_pu"].mean()
        means.append(vm.to_numpy())
        ax_v.plot(_local_hours(vm.index.to_series()), vm.to_numpy(), label=str(label))
        q = der[der["scenario_id"] == sid].groupby("ts", sort=True)["q_inj_mvar"].sum()
        text = f"{label}: Q = 0, {dead_band[sid]}" if sid in dead_band else str(label)
        ax_q.plot(_local_hours(q.index.to_series()), q.to_numpy() * 1e3, label=text)
    if means:
        _voltage_ylim(ax_v, np.concatenate(means))
    ax_v.set_ylabel("mean VM [pu]")
    ax_q.set_ylabel("DER Q injection [kvar]")
    ax_q.set_xlabel(f"hour of the day, {zone_label(bus['ts'])}")
    for ax in (ax_v, ax_q):
        ax.grid(True, alpha=0.3)
    ax_v.legend(fontsize="small")
    ax_q.legend(fontsize="x-small")
    fig.tight_layout()
    return png_bytes(fig)


def strategy_figure(storage: pd.DataFrame, line: pd.DataFrame, labels: pd.Series) -> bytes | None:
    """Paper Fig. 6: BES power, SoC and mean line loading over the day, a column per strategy.

    Parameters
    ----------
    storage : DataFrame
        storage.parquet rows (``scenario_id, ts, storage, bus, soc, p_mw``; charging positive).
    line : DataFrame
        line.parquet rows (``scenario_id, ts, line, loading_percent``).
    labels : Series
        Label of each scenario (index ``scenario_id``), e.g. its strategy.
    """
    if storage.empty:
        return None
    plt = _pyplot()
    n = len(labels)
    fig, axes = plt.subplots(
        3, n, figsize=(3.2 * n + 0.8, 7), squeeze=False, sharex=True, sharey="row"
    )
    for j, (sid, label) in enumerate(labels.items()):
        st = storage[storage["scenario_id"] == sid]
        for _unit, rows in st.groupby("storage", sort=True):
            bus = int(rows["bus"].iloc[0])
            hours = _local_hours(rows["ts"])
            axes[0, j].step(hours, rows["p_mw"].to_numpy() * 1e3, where="post", label=f"bus {bus}")
            axes[1, j].plot(hours, rows["soc"].to_numpy() * 100.0, label=f"bus {bus}")
        ln = line[line["scenario_id"] == sid].groupby("ts", sort=True)["loading_percent"].mean()
        if len(ln):
            axes[2, j].plot(_local_hours(ln.index.to_series()), ln.to_numpy())
        axes[0, j].set_title(str(label))
        axes[2, j].set_xlabel(f"hour of the day,\n{zone_label(storage['ts'])}")
    axes[0, 0].set_ylabel("BES P [kW]\n(charging > 0)")
    axes[1, 0].set_ylabel("SoC [%]")
    axes[2, 0].set_ylabel("mean LL [%]")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
    axes[1, -1].legend(fontsize="x-small")
    fig.tight_layout()
    return png_bytes(fig)


def _time_ticks(ax, ts: pd.DatetimeIndex) -> None:
    """x ticks at whole local hours (or midnights) of the steps ``ts`` (UTC), in local time."""
    local = pd.DatetimeIndex(ts).tz_convert(LOCAL_TZ)
    n_hours = max(1.0, len(local) * 0.25)
    every = next((h for h in (1, 2, 3, 4, 6, 12, 24, 48, 168, 720) if n_hours / h <= 12), 2160)
    days = local.normalize().nunique() > 1
    day0 = local[0].normalize() if len(local) else None
    positions, names = [], []
    for i, t in enumerate(local):
        if t.minute != 0:
            continue
        if every < 24:
            take = t.hour % every == 0
        else:
            take = t.hour == 0 and ((t.normalize() - day0).days * 24) % every == 0
        if take:
            positions.append(i)
            names.append(t.strftime("%m-%d\n%H:%M" if days else "%H:%M"))
    ax.set_xticks(positions, names, fontsize="small")
    ax.set_xlabel(f"local time, {zone_label(ts)} (start of each step)")


def _outline(ax, mask: np.ndarray, *, colour) -> None:
    """Draw the outline of the cells where ``mask`` holds (an imshow grid, cell = 1 x 1)."""
    from matplotlib.collections import LineCollection

    m = np.pad(np.asarray(mask, dtype=bool), 1)
    segments = []
    rows, cols = np.nonzero(m[1:, 1:-1] != m[:-1, 1:-1])  # between row r-1 and r
    segments += [[(c - 0.5, r - 0.5), (c + 0.5, r - 0.5)] for r, c in zip(rows, cols)]
    rows, cols = np.nonzero(m[1:-1, 1:] != m[1:-1, :-1])  # between column c-1 and c
    segments += [[(c - 0.5, r - 0.5), (c - 0.5, r + 0.5)] for r, c in zip(rows, cols)]
    ax.add_collection(LineCollection(segments, colors=[colour], linewidths=1.6))


def voltage_heatmap(
    bus: pd.DataFrame,
    *,
    title: str = "",
    value: str = "vm_pu",
    order: Sequence[int] | None = None,
    row_labels: Sequence[str] | None = None,
    groups: Sequence[tuple[int, str]] = (),
) -> bytes | None:
    """Voltage (or the MPV voltage rise) of every bus at every step of one scenario.

    The colour scale is fitted to the data (at least :data:`MIN_VM_SPAN_PU` or
    :data:`MIN_RISE_SPAN_PERCENT` wide); the limits (EN 50160 0.90/1.10 pu, VDE-AR-N 4105 3 %)
    are marked on the colour bar where they fall inside it, the cells beyond them are outlined,
    and the colour bar says so when every value lies inside them.

    Parameters
    ----------
    bus : DataFrame
        Rows of one scenario: ``bus``, ``ts`` (UTC; or ``step``) and the column ``value``.
    title : str
        Figure title.
    value : {"vm_pu", "rise_pu"}
        Bus voltage [pu], or the rise the MPVs cause [pu] (drawn in % of nominal).
    order : sequence of int, optional
        Buses from top to bottom (e.g. by feeder and distance); default: by index.
    row_labels : sequence of str, optional
        One label per bus of ``order``.
    groups : sequence of (int, str)
        ``(first row, name)`` of each group of rows (feeders): a line above each, its name at
        the right.
    """
    if bus.empty:
        return None
    plt = _pyplot()
    column = "ts" if "ts" in bus.columns else "step"
    grid = bus.pivot_table(index="bus", columns=column, values=value, aggfunc="first")
    if order is not None:
        grid = grid.reindex([b for b in order if b in grid.index])
    rise = value != "vm_pu"
    data = grid.to_numpy(dtype=float) * (100.0 if rise else 1.0)
    finite = data[np.isfinite(data)]
    if not finite.size:
        return None
    lo, hi = _span(float(finite.min()), float(finite.max()),
                   MIN_RISE_SPAN_PERCENT if rise else MIN_VM_SPAN_PU)  # fmt: skip
    limits = (_RISE_LIMIT_PERCENT,) if rise else _VM_LIMITS_PU
    n_rows, n_cols = data.shape
    fig, ax = plt.subplots(figsize=(10, 0.22 * n_rows + 2.0))
    image = ax.imshow(
        data,
        aspect="auto",
        cmap="PuBu" if rise else "viridis",
        vmin=lo,
        vmax=hi,
        interpolation="nearest",
    )
    with np.errstate(invalid="ignore"):
        beyond = data > _RISE_LIMIT_PERCENT if rise else (data > limits[1]) | (data < limits[0])
    if beyond.any():
        _outline(ax, beyond, colour=_LIMIT_STYLE["color"])
    labels = list(row_labels) if row_labels is not None else [f"bus {b}" for b in grid.index]
    ax.set_yticks(range(n_rows), labels, fontsize="x-small")
    for first, name in groups:
        if first > 0:
            ax.axhline(first - 0.5, color="white", linewidth=2)
        ax.annotate(name, xy=(1.0, first - 0.5), xycoords=("axes fraction", "data"), va="top",
                    xytext=(4, -2), textcoords="offset points", fontsize="x-small")  # fmt: skip
    if column == "ts":
        _time_ticks(ax, pd.DatetimeIndex(grid.columns))
    else:
        ax.set_xlabel("step")
    if title:
        ax.set_title(title)
    inside = [x for x in limits if lo <= x <= hi]
    if rise:
        label = "MPV voltage rise [% of nominal]"
        outside = "VDE-AR-N 4105 limit 3 % above this range: every rise below it"
    else:
        label = "VM [pu]"
        outside = "EN 50160 limits 0.90/1.10 pu outside this range: every value inside"
    cbar = fig.colorbar(image, ax=ax, pad=0.12 if groups else 0.03)
    for x in inside:
        cbar.ax.axhline(x, color=_LIMIT_STYLE["color"], linewidth=2)
    if inside:
        named = "VDE-AR-N 4105 3 %" if rise else "EN 50160 " + "/".join(f"{x:.2f}" for x in inside)
        label += f"\n(red line: {named}; outlined: cells beyond)"
    elif (rise and finite.max() <= _RISE_LIMIT_PERCENT) or (
        not rise and finite.min() >= _VM_LIMITS_PU[0] and finite.max() <= _VM_LIMITS_PU[1]
    ):
        label += f"\n({outside})"
    cbar.set_label(label, fontsize="small")
    fig.tight_layout()
    return png_bytes(fig)


def _feeder_colour(plt, zone: int):
    return "black" if zone < 0 else plt.get_cmap("tab10")(zone % 10)


def feeder_profile_figure(
    profile: pd.DataFrame,
    edges: Sequence[tuple[int, int]],
    *,
    heads: dict[int, str] | None = None,
    title: str = "",
    mark: tuple[int, str] | None = None,
) -> bytes | None:
    """The voltage along each feeder: distance from the transformer against voltage.

    Top panel: per bus the band between its lowest and highest voltage over the steps, drawn
    along the lines of the grid (a colour per feeder; the busbar black), the highest voltage
    without MPVs dashed, and the EN 50160 limits 0.90 and 1.10 pu. Bottom panel (where the
    rise is given): the largest rise the MPVs cause at each bus over the steps, against
    VDE-AR-N 4105's 3 %.

    Parameters
    ----------
    profile : DataFrame
        One row per LV bus (index: bus): ``distance_km`` (from the transformer's LV bus along
        the lines), ``feeder`` (zone, -1 for the busbar), ``vm_min_pu``, ``vm_max_pu``; optional
        ``base_vm_max_pu`` (the same without MPVs) and ``rise_max_pu``.
    edges : sequence of (int, int)
        The (nearer bus, farther bus) pairs of the lines between LV buses.
    heads : dict, optional
        Feeder zone -> a name for the legend (the line leaving the busbar).
    title : str
        Figure title.
    mark : (int, str), optional
        A bus whose highest voltage is annotated with the text (where the headline binds).
    """
    profile = profile.dropna(subset=["distance_km", "vm_min_pu", "vm_max_pu"])
    if profile.empty:
        return None
    plt = _pyplot()
    heads = heads or {}
    with_rise = "rise_max_pu" in profile and profile["rise_max_pu"].notna().any()
    if with_rise:
        fig, (ax, ax_r) = plt.subplots(
            2, 1, figsize=(9, 7.2), sharex=True, gridspec_kw={"height_ratios": [3, 2]}
        )
    else:
        fig, ax = plt.subplots(figsize=(9, 4.6))
        ax_r = None
    d = profile["distance_km"]
    zone_of = profile["feeder"].astype(int)
    with_base = "base_vm_max_pu" in profile and profile["base_vm_max_pu"].notna().any()
    for u, v in edges:
        if u not in profile.index or v not in profile.index:
            continue
        colour = _feeder_colour(plt, int(zone_of[v]))
        x = [d[u], d[v]]
        lo = [profile.at[u, "vm_min_pu"], profile.at[v, "vm_min_pu"]]
        hi = [profile.at[u, "vm_max_pu"], profile.at[v, "vm_max_pu"]]
        ax.fill_between(x, lo, hi, color=colour, alpha=0.14, linewidth=0)
        ax.plot(x, hi, color=colour, linewidth=1.6)
        ax.plot(x, lo, color=colour, linewidth=1.0)
        if with_base:
            base = [profile.at[u, "base_vm_max_pu"], profile.at[v, "base_vm_max_pu"]]
            ax.plot(x, base, color=colour, linewidth=1.0, linestyle=":")
        if ax_r is not None:
            rise = [profile.at[u, "rise_max_pu"] * 100.0, profile.at[v, "rise_max_pu"] * 100.0]
            ax_r.plot(x, rise, color=colour, linewidth=1.6)
    for zone, rows in profile.groupby("feeder", sort=True):
        colour = _feeder_colour(plt, int(zone))
        if int(zone) < 0:
            name = "busbar (transformer LV side)"
        else:
            head = heads.get(int(zone))
            name = f"feeder {int(zone) + 1}" + (f" ({head})" if head else "")
            buses = "1 bus" if len(rows) == 1 else f"{len(rows)} buses"
            name += f": {buses}, up to {rows['distance_km'].max():.2f} km"
        ax.vlines(rows["distance_km"], rows["vm_min_pu"], rows["vm_max_pu"], color=colour,
                  linewidth=1.0)  # fmt: skip
        ax.scatter(rows["distance_km"], rows["vm_max_pu"], color=colour, s=14, zorder=3,
                   label=name)  # fmt: skip
        ax.scatter(rows["distance_km"], rows["vm_min_pu"], color=colour, s=8, zorder=3)
        if ax_r is not None:
            ax_r.scatter(rows["distance_km"], rows["rise_max_pu"] * 100.0, color=colour, s=14,
                         zorder=3)  # fmt: skip
    if mark is not None and mark[0] in profile.index:
        x, y = profile.at[mark[0], "distance_km"], profile.at[mark[0], "vm_max_pu"]
        right = x > 0.6 * float(d.max())
        ax.annotate(mark[1], xy=(x, y), xytext=(-12 if right else 12, -34),
                    textcoords="offset points", ha="right" if right else "left",
                    fontsize="x-small", arrowprops={"arrowstyle": "->", "color": "#333"},
                    bbox={"boxstyle": "round", "fc": "white", "ec": "#999", "alpha": 0.9})  # fmt: skip
    lo_lim, hi_lim = _VM_LIMITS_PU
    for limit in _VM_LIMITS_PU:
        ax.axhline(limit, **_LIMIT_STYLE)
    ax.plot([], [], **_LIMIT_STYLE, label=f"EN 50160 limits {lo_lim:.2f} / {hi_lim:.2f} pu")
    if with_base:
        ax.plot([], [], color="grey", linestyle=":", label="highest voltage without MPVs (β = 0)")
    values = profile[["vm_min_pu", "vm_max_pu"]].to_numpy(dtype=float)
    top = max(hi_lim + 0.02, float(np.nanmax(values)) + 0.01)
    bottom = min(lo_lim - 0.02, float(np.nanmin(values)) - 0.01)
    ax.set_ylim(bottom, top)
    ax.set_ylabel("bus voltage [pu]\n(band: lowest to highest over the steps)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="x-small", loc="lower left", ncol=2)
    if title:
        ax.set_title(title, fontsize="medium")
    last = ax_r if ax_r is not None else ax
    if ax_r is not None:
        ax_r.axhline(_RISE_LIMIT_PERCENT, **_LIMIT_STYLE)
        ax_r.plot([], [], **_LIMIT_STYLE, label="VDE-AR-N 4105 limit 3 %")
        rises = profile["rise_max_pu"].to_numpy(dtype=float) * 100.0
        ax_r.set_ylim(
            min(0.0, float(np.nanmin(rises))) - 0.25,
            max(_RISE_LIMIT_PERCENT + 0.5, float(np.nanmax(rises)) + 0.25),
        )
        ax_r.set_ylabel("largest voltage rise\nby the MPVs [% of nominal]")
        ax_r.grid(True, alpha=0.3)
        ax_r.legend(fontsize="x-small", loc="upper left")
    last.set_xlabel("distance from the transformer along the feeder [km]")
    last.set_xlim(-0.02 * max(float(d.max()), 0.01), 1.04 * max(float(d.max()), 0.01))
    fig.tight_layout()
    return png_bytes(fig)


def comparison_figure(
    runs: dict[str, pd.DataFrame], *, labels: Sequence[str], metrics: Sequence[str] | None = None
) -> bytes | None:
    """The paper's metrics per scenario for two (or more) runs: a bar per run, a panel per metric.

    Parameters
    ----------
    runs : dict of str to DataFrame
        Run label -> one row per scenario (same index and order in every run), a column per
        metric.
    labels : sequence of str
        The scenarios' labels on the x axis, in the order of the rows.
    metrics : sequence of str, optional
        Metric columns, one panel each (default: those of :data:`PAPER_METRICS` present in
        every run).
    """
    frames = list(runs.values())
    if not frames or not len(frames[0]):
        return None
    metrics = [m for m in (metrics or PAPER_METRICS) if all(m in f.columns for f in frames)]
    if not metrics:
        return None
    plt = _pyplot()
    n = len(frames[0])
    x = np.arange(n, dtype=float)
    width = 0.8 / len(runs)
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(max(2.6, 0.5 * n + 1.4) * len(metrics), 3.4), squeeze=False
    )
    for ax, metric in zip(axes[0], metrics, strict=True):
        for k, (name, frame) in enumerate(runs.items()):
            ax.bar(
                x + (k - (len(runs) - 1) / 2) * width,
                frame[metric].to_numpy(dtype=float),
                width,
                label=f"run {name}",
            )
        ax.set_title(PAPER_METRICS.get(metric, metric))
        ax.set_xticks(x, list(labels), rotation=30, ha="right", fontsize="small")
        ax.grid(True, axis="y", alpha=0.3)
        values = np.concatenate([f[metric].to_numpy(dtype=float) for f in frames])
        values = values[np.isfinite(values)]
        if metric == "paper_vm_pu" and len(values):  # voltages near 1 pu, at an honest range
            _voltage_ylim(ax, values)
    axes[0, -1].legend(fontsize="small")
    fig.tight_layout()
    return png_bytes(fig)
