"""``mpvbench simulate``: a thin layer over :func:`mpvbench.simulate.run_study`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

#: metrics shown in the summary table, in this order (when present)
#: the metrics whose spread ``simulate`` prints per sweep point when a study repeats its points
SPREAD_COLUMNS = (
    "alpha",
    "vm_max_pu",
    "line_loading_max_percent",
    "trafo_loading_max_percent",
    "gl_mwh",
    "reverse_flow_mwh",
)

SUMMARY_COLUMNS = (
    "alpha",
    "alpha_pide",
    "paper_vm_pu",
    "paper_gl_mwh",
    "paper_tl_percent",
    "paper_ll_percent",
    "vm_mean_pu",
    "vm_min_pu",
    "vm_max_pu",
    "gl_mwh",
    "tl_mean_percent",
    "ll_mean_percent",
    "en50160_over_count",
    "vde4105_rise_count",
    "line_overload_count",
    "reverse_flow_mwh",
    "q_pv_mvarh",
    "self_sufficiency",
    "bes_cycles",
)


def _resolve_store(store_path: str | None, *, needed: bool):
    """The store to read MPV profiles from, or None (SimBench profiles) with a note on stderr."""
    from mpvbench.errors import StoreError
    from mpvbench.store import default_store_path, open_store

    path = Path(store_path) if store_path else Path(default_store_path())
    if (path / "manifest.json").is_file():
        return open_store(path)
    if store_path or needed:
        raise StoreError(
            f"{path}: no store here (run `mpvbench ingest RAW --store {path}`, or drop --store "
            "to use SimBench PV profiles)"
        )
    click.echo(f"Note: no store at {path}; MPV profiles come from SimBench PV profiles.", err=True)
    return None


def rerun_study(results_dir: str | Path):
    """The study as run in a results folder (its ``study.toml``), for ``--rerun``.

    Raises
    ------
    ConfigError
        The folder does not exist or holds no study.
    """
    from mpvbench.errors import ConfigError
    from mpvbench.simulate.config import load_study

    path = Path(results_dir)
    if not path.is_dir():
        raise ConfigError(f"--rerun {path}: no such results folder")
    if not (path / "study.toml").is_file():
        raise ConfigError(f"--rerun {path}: holds no study (study.toml is missing)")
    return load_study(path / "study.toml")


def rerun_out(results_dir: str | Path, store) -> Path:
    """``RESULTS_DIR-rerun-<first 8 hex of the store's profiles hash>``, beside RESULTS_DIR."""
    from mpvbench.simulate.study import store_identity

    path = Path(results_dir)
    digest = store_identity(store).get("profiles_sha256") or "nostore"
    return path.parent / f"{path.name}-rerun-{digest[:8]}"


def _note_same_data(results_dir: str | Path, store) -> None:
    """A note on stderr when the new store holds the very profiles the first run used."""
    import json

    from mpvbench.simulate.study import store_identity

    run_json = Path(results_dir) / "run.json"
    if not run_json.is_file():
        return
    try:
        before = (json.loads(run_json.read_text(encoding="utf-8")).get("store") or {}).get(
            "profiles_sha256"
        )
    except ValueError:
        return
    if before and before == store_identity(store).get("profiles_sha256"):
        click.echo(
            f"Note: {getattr(store, 'path', store)} holds the same profile data as the run in "
            f"{results_dir} (profiles_sha256 {before[:12]}...); the results will be the same.",
            err=True,
        )


def summary_table(result) -> str:
    """Scenario id, swept parameters and the main metrics of a study, as text."""
    import pandas as pd

    swept = [k for k in result.config.sweep if k in result.scenarios.columns]
    table = result.scenarios[["scenario_id", *swept]].merge(result.metrics, on="scenario_id")
    cols = ["scenario_id", *swept] + [
        c
        for c in SUMMARY_COLUMNS
        if c in table.columns and c not in swept and not table[c].isna().all()
    ]
    with pd.option_context("display.max_columns", None, "display.width", 250):
        return table[cols].to_string(index=False, float_format=lambda x: f"{x:.4g}")


def spread_table(result) -> str:
    """Per sweep point the main metrics' mean and 5th-95th percentile over the repetitions."""
    import pandas as pd

    spread = result.summary()
    swept = [k for k in result.config.sweep if k in spread.columns]
    names = [c for c in SPREAD_COLUMNS if c in set(spread["metric"]) and c not in swept]
    spread = spread[spread["metric"].isin(names) & (spread["n"] > 0)]

    def text(r) -> str:
        return f"{r['mean']:.4g} ({r['p5']:.4g}-{r['p95']:.4g})"

    cells = spread.assign(value=spread.apply(text, axis=1))
    table = cells.pivot(index=["point", *swept], columns="metric", values="value")
    table = table[[c for c in names if c in table.columns]].reset_index().drop(columns="point")
    n = int(spread["n"].max()) if len(spread) else 0
    with pd.option_context("display.max_columns", None, "display.width", 250):
        head = (
            f"mean (5th-95th percentile) over {n} repetitions per sweep point; every metric's "
            f"spread in {result.path / 'summary.parquet' if result.path else 'result.summary()'}\n"
        )
        return head + table.to_string(index=False)


def mpv_sources_lines(result) -> list[str]:
    """Where the study's MPV, load and PV values came from (store, SimBench, BDEW, pvlib), as text."""
    sc = result.scenarios
    cols = [c for c in sc.columns if c.startswith("mpv_values_")]
    lines = []
    if cols:
        total = sc[cols].fillna(0).sum()
        n = float(total.sum())
        if n > 0:
            parts = [
                f"{int(total[c]):,} {c.removeprefix('mpv_values_')} ({100 * total[c] / n:.1f} %)"
                for c in cols
                if total[c] > 0
            ]
            lines.append("MPV values: " + ", ".join(parts))
    for column, label in (("load_sources", "Loads"), ("sgen_sources", "PV")):
        if column in sc.columns:
            for text in sorted({str(x) for x in sc[column].dropna() if str(x)}):
                lines.append(f"{label}: {text}")
    if "mpv_reference_profiles" in sc.columns:
        for ref in sorted({str(x) for x in sc["mpv_reference_profiles"].dropna() if str(x)}):
            lines.append(f"MPV profiles without a store: {ref}")
    if "profile_note" in sc.columns:
        for note in sorted({str(x) for x in sc["profile_note"].dropna() if str(x)}):
            lines.append(f"Warning: {note}")
    return lines


@click.command("simulate", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("study", required=False, type=click.Path(dir_okay=False))
@click.option(
    "--case",
    type=click.Choice(["1", "2", "3"]),
    help="Run one of the paper's case studies instead of a study file.",
)
@click.option(
    "--steps", type=click.IntRange(min=1), help="Override every scenario's number of steps."
)
@click.option(
    "--store",
    "store_path",
    type=click.Path(file_okay=False),
    help="Store with MPV profiles [default: $MPVBENCH_STORE, else ./mpvbench-store; "
    "SimBench PV profiles when there is none].",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Results folder [default: ./results/<study name>].",
)
@click.option(
    "--rerun",
    "rerun_dir",
    metavar="RESULTS_DIR",
    type=click.Path(file_okay=False),
    help="Re-run the study of this results folder (its study.toml, as run) on --store; the "
    "results go to --out [default: RESULTS_DIR-rerun-<first 8 hex of the new profiles hash>].",
)
@click.option(
    "--repeats",
    type=click.IntRange(min=1),
    help="Monte Carlo repetitions of every sweep point (independent seeded placements, BES "
    "parameters and noise; the paper's code runs 100) [default: the study's setting]; with "
    "more than one, summary.parquet holds each metric's mean and 5th/95th percentile per point.",
)
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True)
@click.option(
    "--outputs",
    type=click.Choice(["all", "metrics"]),
    help="'metrics' skips the per-step tables [default: the study's setting].",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    help="Run the scenarios on a Dask distributed cluster (e.g. tcp://10.0.0.5:8786); workers "
    "need mpvbench and the --out folder (and store) at the same path. Overrides --workers.",
)
@click.option("--overwrite", is_flag=True, help="Replace what the results folder holds.")
@click.option(
    "--resume",
    is_flag=True,
    help="Require an interrupted run of this study in --out and finish it (without the flag a "
    "run of the same study there is resumed too).",
)
@click.option(
    "--conventions",
    type=click.Choice(["mpvbench", "pide"]),
    help="'pide': the authors' published code where the paper is silent or differs "
    "(docs/conventions.md) [default: the study's setting, 'mpvbench' for --case].",
)
def simulate_command(
    study,
    case,
    steps,
    store_path,
    out,
    rerun_dir,
    repeats,
    workers,
    outputs,
    scheduler,
    overwrite,
    resume,
    conventions,
):
    """Run a grid-impact study and write its results folder.

    STUDY is a TOML study file (see examples/study.toml): a [base] scenario and a [sweep] of
    parameter lists whose Cartesian product gives the scenarios. Prints one summary row per
    scenario; the full tables are in the results folder (scenarios.parquet, metrics.parquet,
    bus/line/trafo/element/storage.parquet, zones.parquet, study.toml, grids/*.json).

    Every finished scenario is committed at once: an interrupted run (Ctrl-C, a crash, a lost
    machine) resumes where it stopped when it is started again with the same --out; a different
    study in that folder is refused with what differs.

    --rerun RESULTS_DIR --store NEW_STORE runs the study of an earlier results folder again on
    another store (a newer data release); `mpvbench report RESULTS_DIR --compare OUT` puts the
    two runs side by side.

    \b
    Examples:
      mpvbench simulate examples/study.toml --out results/demo
      mpvbench simulate examples/study.toml --out results/demo --resume
      mpvbench simulate examples/study.toml --scheduler tcp://10.0.0.5:8786
      mpvbench simulate --case 2 --out results/case2
      mpvbench simulate --case 1 --steps 96 --workers 2 --outputs metrics
      mpvbench simulate --case 1 --repeats 100 --workers 2 --outputs metrics
      mpvbench simulate --case 2 --conventions pide --out results/case2-pide
      mpvbench simulate --rerun results/demo --store store-2024-09 --out results/demo-2024-09
    """
    from mpvbench.simulate.cases import case_study
    from mpvbench.simulate.config import load_study
    from mpvbench.simulate.study import run_study

    if rerun_dir is not None:
        if study is not None or case is not None:
            raise click.UsageError("--rerun takes the study from RESULTS_DIR: drop STUDY/--case")
        if steps is not None or conventions is not None or repeats is not None:
            raise click.UsageError(
                "--rerun runs the study as it was run: drop --steps/--conventions/--repeats"
            )
        if not store_path:
            raise click.UsageError("--rerun needs the --store to run the study on")
    elif (study is None) == (case is None):
        raise click.UsageError("give either a STUDY file or --case 1|2|3")
    if rerun_dir is not None:
        config = rerun_study(rerun_dir)
    elif case:
        config = case_study(int(case), conventions=conventions or "mpvbench")
    else:
        config = load_study(study)
        if conventions is not None:
            config = dataclasses.replace(
                config, base=dataclasses.replace(config.base, conventions=conventions)
            )
    if steps is not None:
        config = dataclasses.replace(config, base=dataclasses.replace(config.base, n_steps=steps))
    if repeats is not None:
        config = dataclasses.replace(config, repeats=repeats)
    needed = any(s.profile_source == "store" for s in config.scenarios())
    store = _resolve_store(store_path, needed=needed)
    if rerun_dir is not None:
        out_path = Path(out) if out else rerun_out(rerun_dir, store)
        _note_same_data(rerun_dir, store)
    else:
        out_path = Path(out) if out else Path("results") / config.name
    result = run_study(
        config,
        store=store,
        out=out_path,
        workers=workers,
        scheduler=scheduler,
        outputs=outputs,
        overwrite=overwrite,
        resume=True if resume else None,
    )
    click.echo(summary_table(result) if result.config.repeats == 1 else spread_table(result))
    for line in mpv_sources_lines(result):
        click.echo(line, err=True)
    if result.n_computed == 0:
        click.echo(f"{result.path} already holds this study; nothing to run", err=True)
    elif result.n_computed < len(result.metrics):
        click.echo(
            f"resumed: {result.n_computed} of {len(result.metrics)} scenarios run now, all "
            f"written to {result.path}",
            err=True,
        )
    else:
        click.echo(f"{len(result.metrics)} scenarios written to {result.path}", err=True)
