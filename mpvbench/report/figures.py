"""Figures of a study report, drawn with matplotlib's Agg backend and returned as PNG bytes.

Each function takes plain tables of a results folder (see :mod:`mpvbench.simulate.study`) and
returns one PNG, or ``None`` when the tables hold nothing to draw (a study without that sweep, or
written with ``outputs="metrics"``). Times on the x axis are the local wall clock of the
SimBench grids (Europe/Berlin) at the start of each step.

* :func:`sensitivity_figure` - paper Fig. 4: each of the paper's four metrics against the MPV
  concentration beta, one line per gamma1, one panel column per gamma2.
* :func:`qcontrol_figure` - paper Fig. 5: mean bus voltage and DER reactive power over the day,
  one line per Q-control mode.
* :func:`strategy_figure` - paper Fig. 6: BES power, SoC and mean line loading over the day, one
  panel column per strategy.
* :func:`voltage_heatmap` - voltage of every bus at every step of one scenario, coloured by the
  EN 50160 band.
* :func:`comparison_figure` - the paper's four metrics per scenario, a bar per run (two runs of
  a study side by side).
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = [
    "PAPER_METRICS",
    "LOCAL_TZ",
    "png_bytes",
    "sensitivity_figure",
    "qcontrol_figure",
    "strategy_figure",
    "voltage_heatmap",
    "comparison_figure",
]

#: the paper's four metrics: column of metrics.parquet -> axis label
PAPER_METRICS = {
    "paper_vm_pu": "VM [pu]",
    "paper_gl_mwh": "GL [MWh]",
    "paper_tl_percent": "TL [%]",
    "paper_ll_percent": "LL [%]",
}
#: wall clock of the x axes
LOCAL_TZ = "Europe/Berlin"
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
    if g1 != [None]:
        axes[0, -1].legend(fontsize="small")
    fig.tight_layout()
    return png_bytes(fig)


def qcontrol_figure(bus: pd.DataFrame, element: pd.DataFrame, labels: pd.Series) -> bytes | None:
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
    """
    if bus.empty or element.empty:
        return None
    plt = _pyplot()
    fig, (ax_v, ax_q) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    der = element[element["element_type"].isin(["pv", "bes"])].copy()
    der["q_inj_mvar"] = np.where(der["element_type"] == "bes", -der["q_mvar"], der["q_mvar"])
    for sid, label in labels.items():
        b = bus[bus["scenario_id"] == sid]
        if b.empty:
            continue
        vm = b.groupby("ts", sort=True)["vm_pu"].mean()
        ax_v.plot(_local_hours(vm.index.to_series()), vm.to_numpy(), label=str(label))
        q = der[der["scenario_id"] == sid].groupby("ts", sort=True)["q_inj_mvar"].sum()
        ax_q.plot(_local_hours(q.index.to_series()), q.to_numpy() * 1e3, label=str(label))
    ax_v.set_ylabel("mean VM [pu]")
    ax_q.set_ylabel("DER Q injection [kvar]")
    ax_q.set_xlabel(f"hour of the day ({LOCAL_TZ})")
    for ax in (ax_v, ax_q):
        ax.grid(True, alpha=0.3)
    ax_v.legend(fontsize="small")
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
        axes[2, j].set_xlabel("hour of the day")
    axes[0, 0].set_ylabel("BES P [kW]\n(charging > 0)")
    axes[1, 0].set_ylabel("SoC [%]")
    axes[2, 0].set_ylabel("mean LL [%]")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
    axes[1, -1].legend(fontsize="x-small")
    fig.tight_layout()
    return png_bytes(fig)


def voltage_heatmap(bus: pd.DataFrame, *, title: str = "") -> bytes | None:
    """Voltage of every bus at every step of one scenario, in the EN 50160 band 0.90-1.10 pu.

    Parameters
    ----------
    bus : DataFrame
        bus.parquet rows of one scenario (``step, bus, vm_pu``).
    title : str
        Figure title.
    """
    if bus.empty:
        return None
    plt = _pyplot()
    grid = bus.pivot_table(index="bus", columns="step", values="vm_pu", aggfunc="mean")
    fig, ax = plt.subplots(figsize=(9, 0.18 * len(grid) + 1.6))
    image = ax.imshow(
        grid.to_numpy(dtype=float),
        aspect="auto",
        cmap="RdBu_r",
        vmin=0.90,
        vmax=1.10,
        interpolation="nearest",
    )
    ax.set_yticks(range(len(grid)), [str(b) for b in grid.index], fontsize="x-small")
    ax.set_xlabel("step")
    ax.set_ylabel("bus")
    if title:
        ax.set_title(title)
    fig.colorbar(image, ax=ax, label="VM [pu] (EN 50160 band 0.90-1.10)")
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
        if metric == "paper_vm_pu" and len(values):  # voltages near 1 pu: show the differences
            span = max(float(values.max() - values.min()), 1e-4)
            ax.set_ylim(float(values.min()) - span, float(values.max()) + span)
    axes[0, -1].legend(fontsize="small")
    fig.tight_layout()
    return png_bytes(fig)
