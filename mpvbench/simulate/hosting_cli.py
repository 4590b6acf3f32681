"""``mpvbench hosting-capacity``: a thin layer over :func:`mpvbench.simulate.hosting.hosting_capacity`."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import click

_CRITERIA = ("en50160", "vde4105", "line", "trafo")
_QMODES = ("qv", "none", "cosphi_p", "fixed_cosphi")
_STRATEGIES = ("none", "PV-1", "BES-1", "PV-BES-1", "PV-BES-2", "PV-BES-3")


def _criteria(value: str | None) -> tuple[str, ...]:
    if value is None or value.strip().lower() == "all":
        return _CRITERIA
    names = tuple(dict.fromkeys(v.strip().lower() for v in value.split(",") if v.strip()))
    unknown = [n for n in names if n not in _CRITERIA]
    if unknown or not names:
        raise click.BadParameter(
            f"unknown {', '.join(unknown) or '(none given)'}; give a comma-separated list of "
            f"{', '.join(_CRITERIA)} or 'all'",
            param_hint="--criteria",
        )
    return names


def base_scenario(grid, study, overrides: dict):
    """The scenario the search starts from: the study's base (or the defaults), with the options
    given on the command line in place; also the study's seed and a note on its sweep."""
    from mpvbench.simulate.config import load_study
    from mpvbench.simulate.hosting import default_scenario

    seed = None
    notes = []
    if study is not None:
        config = load_study(study)
        base = config.base
        seed = config.seed
        if config.sweep:
            notes.append(
                f"Note: the sweep of {study} ({', '.join(config.sweep)}) is not run; the search "
                "starts from its [base] scenario"
            )
        if grid is not None:
            base = dataclasses.replace(base, grid=grid)
    else:
        if grid is None:
            raise click.UsageError("give a GRID (SimBench code or pandapower JSON file) or --study")
        base = default_scenario(grid)
    changes = {k: v for k, v in overrides.items() if v is not None and k != "qcontrol.mode"}
    if overrides.get("qcontrol.mode") is not None:
        changes["qcontrol"] = dataclasses.replace(base.qcontrol, mode=overrides["qcontrol.mode"])
    if changes:
        base = dataclasses.replace(base, **changes)
    return base, seed, notes


def _value(result, cap) -> str:
    from mpvbench.simulate.hosting import format_value

    return format_value(result.param, cap, result.n_load_buses)


def summary_text(result) -> str:
    """The summary of a search as text: one line per criterion, the binding elements below."""
    from mpvbench.simulate.hosting import format_value

    s = result.scenario
    n = len(result.placements)
    lines = [
        f"Hosting capacity of {result.grid} in {result.param}"
        + (
            f" (share of the {result.n_load_buses} load buses with one MPV; beta = n / "
            f"{result.n_load_buses} only)"
            if result.param == "beta"
            else f" ({result.n_mpv} MPVs at beta = {100 * s.beta:g} %, values 0 .. "
            f"{result.values[-1]:g} {result.unit} in steps of {result.resolution:g})"
        ),
        f"{s.n_steps} steps from {s.start}, strategy {s.strategy}, Q control {s.qcontrol.mode}, "
        f"gamma1 {s.gamma1_w:g} W, gamma2 {s.gamma2_wp:g} Wp, {n} placements (seed "
        f"{result.seed}), existing violations: {result.existing}",
        "",
    ]
    table = result.summary()
    header = (
        f"{'criterion':<30} {'5 %':>20} {'median':>20} {'95 %':>20} {'worst there':>12}  placements"
    )
    lines.append(header)
    for row in table.to_dict("records"):
        cells = []
        for key in ("p5", "median", "p95"):
            value = row[key]
            cells.append(
                format_value(
                    result.param,
                    value if math.isfinite(value) else None,
                    lower_bound=row[f"{key}_lower_bound"],
                )
            )
        counts = [f"{row['n_limited']} limited"]
        if row["n_not_limited"]:
            counts.append(f"{row['n_not_limited']} not limited in the range")
        if row["n_violated_without_mpvs"]:
            counts.append(f"{row['n_violated_without_mpvs']} violated without MPVs")
        if row["n_not_evaluated"]:
            counts.append(f"{row['n_not_evaluated']} not evaluated")
        if row["n_not_monotone"]:
            counts.append(f"{row['n_not_monotone']} NOT MONOTONE")
        margin = row["at_capacity_median"]
        unit = " pu" if row["criterion"] in ("en50160", "vde4105") else " %"
        margin_text = f"{margin:.4g}{unit}" if math.isfinite(margin) else "-"
        lines.append(
            f"{row['label']:<30} {cells[0]:>20} {cells[1]:>20} {cells[2]:>20} {margin_text:>12}  "
            + ", ".join(counts)
        )
    lines.append(
        "(worst there: at the capacity, the median over the placements of the bus voltage "
        "nearest the band, the largest MPV voltage rise, the highest loading)"
    )
    lines.append("")
    for row in table.to_dict("records"):
        if row["binding_element"]:
            what = "first violated" if row["criterion"] != "all" else "binding overall"
            lines.append(f"{row['label']}: {what} at {row['binding_element']}")
    for p in result.placements[:1]:
        fv = p.overall.first_violation
        if fv is not None:
            lines.append(
                f"placement 1: {', '.join(p.overall.binding)} first violated at "
                f"{_value(result, p.overall.first_violation_value)}: {fv.element_type} {fv.name}, "
                f"step {fv.step} ({fv.time}), {fv.value:.4g} against {fv.limit:g}"
            )
    for note in result.notes:
        lines.append(f"Note: {note}")
    lines.append(
        f"{result.evaluations} power-flow runs of {s.n_steps} steps in {result.seconds:.1f} s"
    )
    return "\n".join(lines)


@click.command("hosting-capacity", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("grid", required=False)
@click.option(
    "--param",
    type=click.Choice(["beta", "gamma1", "gamma2"]),
    default="beta",
    show_default=True,
    help="What to search: MPV concentration beta (over the number of MPVs), microinverter limit "
    "gamma1 [W] or module power gamma2 [Wp].",
)
@click.option(
    "--criteria",
    metavar="LIST",
    help="Comma-separated: en50160 (LV buses in 0.90-1.10 pu), vde4105 (MPV voltage rise <= 3 %), "
    "line, trafo (loading <= 100 %) [default: all].",
)
@click.option(
    "--placements",
    type=click.IntRange(min=1),
    default=20,
    show_default=True,
    help="Seeded Monte Carlo placements.",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    help="Seed of the placements [default: 0, or the study's].",
)
@click.option(
    "--study",
    type=click.Path(dir_okay=False),
    help="Take the scenario from this study file's [base] (its sweep is not run).",
)
@click.option("--start", help="First step, e.g. 2016-07-25T00:00+02:00 [default: the case day].")
@click.option("--steps", type=click.IntRange(min=1), help="Number of 15-min steps [default: 96].")
@click.option(
    "--strategy",
    type=click.Choice(_STRATEGIES),
    help="BES strategy [default: none, the batteries idle].",
)
@click.option(
    "--qcontrol", type=click.Choice(_QMODES), help="Q control of PV and BES [default: qv]."
)
@click.option("--gamma1", type=float, help="Microinverter limit [W] [default: 800].")
@click.option("--gamma2", type=float, help="Module power [Wp] [default: 2000].")
@click.option(
    "--beta", type=float, help="MPV concentration of the gamma searches, 0-1 [default: 1]."
)
@click.option(
    "--max",
    "max_value",
    type=float,
    help="Upper end of a gamma search [default: gamma2 for gamma1, 10000 Wp for gamma2].",
)
@click.option("--resolution", type=float, help="Step of a gamma search [default: 10 W / 10 Wp].")
@click.option(
    "--trafo-tap-pos", type=int, help="Tap position of the MV/LV transformer [default: the grid's]."
)
@click.option(
    "--existing",
    type=click.Choice(["strict", "exclude"]),
    default="strict",
    show_default=True,
    help="'strict': a criterion violated without MPVs has no capacity; 'exclude': leave the "
    "elements violating it without MPVs out of it.",
)
@click.option(
    "--store",
    "store_path",
    type=click.Path(file_okay=False),
    help="Store with MPV profiles [default: $MPVBENCH_STORE, else ./mpvbench-store; SimBench PV "
    "profiles when there is none].",
)
@click.option("--figure", type=click.Path(dir_okay=False), help="Write the figure (PNG) here.")
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Write hosting-capacity.json, .png and -placements.csv into this folder.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as one JSON object.")
def hosting_capacity_command(
    grid,
    param,
    criteria,
    placements,
    seed,
    study,
    start,
    steps,
    strategy,
    qcontrol,
    gamma1,
    gamma2,
    beta,
    max_value,
    resolution,
    trafo_tap_pos,
    existing,
    store_path,
    figure,
    out,
    as_json,
):
    """The largest MPV concentration (or inverter / module power) before each grid limit.

    Bisection over scenarios on GRID (a SimBench code such as 1-LV-rural1--2-sw, or a pandapower
    JSON file) with seeded Monte Carlo placements: per criterion the median and the 5th/95th
    percentile over the placements, and the element (bus, line, transformer) and step where each
    placement is first violated. beta takes only the values n / N (N load buses, one MPV each),
    so the search runs over the number of MPVs. The voltage rise of VDE-AR-N 4105 is measured
    against the same placement's run without MPVs. Monotonicity is checked (the bracket's
    neighbours, every value evaluated); where it fails the output says so and the capacity comes
    from a scan from below.

    Defaults: the case studies' clear summer day (96 steps from 2016-07-25 00:00 CEST), batteries
    idle, Q(V), gamma1 800 W, gamma2 2000 Wp, beta 100 % for the gamma searches. Progress goes to
    stderr. See docs/hosting-capacity.md.

    \b
    Examples:
      mpvbench hosting-capacity 1-LV-rural2--2-sw
      mpvbench hosting-capacity 1-LV-rural2--2-sw --qcontrol none --placements 50 --figure hc.png
      mpvbench hosting-capacity 1-LV-semiurb4--2-sw --param gamma1 --gamma2 10000 --max 10000
      mpvbench hosting-capacity 1-LV-urban6--2-sw --criteria vde4105,line --json > hc.json
      mpvbench hosting-capacity --study examples/study.toml --out results/hc
      mpvbench hosting-capacity my-feeder.json --existing exclude --out results/feeder-hc
    """
    from mpvbench.simulate.cli import _resolve_store
    from mpvbench.simulate.hosting import hosting_capacity, write_atomic

    names = _criteria(criteria)
    overrides = {
        "start": start,
        "n_steps": steps,
        "strategy": strategy,
        "qcontrol.mode": qcontrol,
        "gamma1_w": gamma1,
        "gamma2_wp": gamma2,
        "beta": beta,
        "trafo_tap_pos": trafo_tap_pos,
    }
    base, study_seed, notes = base_scenario(grid, study, overrides)
    for note in notes:
        click.echo(note, err=True)
    store = _resolve_store(store_path, needed=base.profile_source == "store")
    result = hosting_capacity(
        scenario=base,
        param=param,
        criteria=names,
        placements=placements,
        seed=seed if seed is not None else (study_seed or 0),
        existing=existing,
        max_value=max_value,
        resolution=resolution,
        store=store,
        progress=lambda line: click.echo(line, err=True),
    )
    if out:
        paths = result.write(out)
        click.echo(f"written: {', '.join(str(p) for p in paths.values())}", err=True)
    if figure:
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(figure, result.figure_png())
        click.echo(f"figure: {figure}", err=True)
    if as_json:
        click.echo(result.to_json())
    else:
        click.echo(summary_text(result))
