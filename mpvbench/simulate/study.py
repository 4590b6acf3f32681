"""Run a study: every scenario built, solved and measured, and the results folder written.

>>> from mpvbench.simulate import run_study
>>> result = run_study("study.toml", out="results/demo")    # doctest: +SKIP
>>> result.metrics[["scenario_id", "vm_mean_pu", "ll_mean_percent"]]   # doctest: +SKIP

Results folder
--------------
``scenarios.parquet``
    One row per scenario: ``scenario_id``, every parameter of its :class:`ScenarioConfig` flattened
    with dotted names (``beta``, ``qcontrol.mode``, ``bes.soc_init``...; the same names a sweep
    uses), its ``seed``, the resulting MPV penetration ``alpha``, the number of MPVs ``n_mpv``, the
    MPV profile source used (``profile_source_used``: "store" or "simbench") and the module power
    used (``gamma2_wp_used``, differs from ``gamma2_wp`` under an ``alpha_target``), and the number
    of store steps filled from SimBench profiles (``mpv_fallback_steps``, summed over zones).
``metrics.parquet``
    One row per scenario, the columns of :mod:`mpvbench.simulate.metrics`.
``bus.parquet``
    ``scenario_id, step, ts, bus, vm_pu, va_degree, zone`` for every bus and step.
``line.parquet``
    ``scenario_id, step, ts, line, loading_percent, pl_mw, i_ka``.
``trafo.parquet``
    ``scenario_id, step, ts, trafo, loading_percent, pl_mw``.
``element.parquet``
    ``scenario_id, step, ts, element_type, element, bus, p_mw, q_mvar`` of every load
    (``element_type`` "load"), PV system ("pv"), MPV ("mpv") and battery ("bes"); ``element`` is
    the index in ``net.load`` / ``net.sgen`` / ``net.storage``. Signs follow pandapower's own
    convention of each table, so that the values can be written straight back into the saved grid:
    load ``p_mw``/``q_mvar`` consumption positive; PV and MPV generation positive; BES ``p_mw``
    positive when charging and ``q_mvar`` positive when absorbing (pandapower's storage table).
``storage.parquet``
    ``scenario_id, step, ts, storage, bus, soc, p_mw, e_mwh`` (``p_mw`` charging positive).
``zones.parquet``
    ``scenario_id, bus, zone``: the feeder control zone of every bus (-1: substation side).
``study.toml``
    The study as run (``mpvbench simulate`` reads it back).
``grids/<scenario_id>.json``
    The scenario's grid (with its MPVs and the PV systems at BES buses) as written by
    ``pandapower.to_json``, before any power flow, without SimBench's profile year
    (``net.profiles``): write a step's powers from ``element.parquet`` into it and run
    ``pandapower.runpp`` to reproduce that step.

``ts`` is the UTC start of the step's interval; ``step`` counts from 0 within a scenario. With
``outputs="metrics"`` the per-step tables (bus, line, trafo, element, storage) are not written.
The folder appears complete or not at all: it is written into ``<out>.tmp-<pid>`` beside it and
renamed when every scenario has finished.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench.errors import ConfigError, MpvbenchError, StoreError
from mpvbench.simulate.config import (
    ScenarioConfig,
    StudyConfig,
    check_grid,
    load_study,
)
from mpvbench.simulate.metrics import scenario_metrics

__all__ = [
    "StudyResult",
    "ScenarioOutput",
    "run_study",
    "run_scenario",
    "open_results",
    "STEP_TABLES",
    "TABLE_SCHEMAS",
]

_TS = pa.timestamp("ns", tz="UTC")
_KEY = [("scenario_id", pa.string()), ("step", pa.int32()), ("ts", _TS)]

#: Arrow schema of every per-scenario table of the results folder.
TABLE_SCHEMAS: dict[str, pa.Schema] = {
    "bus": pa.schema(
        _KEY
        + [
            ("bus", pa.int64()),
            ("vm_pu", pa.float64()),
            ("va_degree", pa.float64()),
            ("zone", pa.int64()),
        ]
    ),
    "line": pa.schema(
        _KEY
        + [
            ("line", pa.int64()),
            ("loading_percent", pa.float64()),
            ("pl_mw", pa.float64()),
            ("i_ka", pa.float64()),
        ]
    ),
    "trafo": pa.schema(
        _KEY + [("trafo", pa.int64()), ("loading_percent", pa.float64()), ("pl_mw", pa.float64())]
    ),
    "element": pa.schema(
        _KEY
        + [
            ("element_type", pa.string()),
            ("element", pa.int64()),
            ("bus", pa.int64()),
            ("p_mw", pa.float64()),
            ("q_mvar", pa.float64()),
        ]
    ),
    "storage": pa.schema(
        _KEY
        + [
            ("storage", pa.int64()),
            ("bus", pa.int64()),
            ("soc", pa.float64()),
            ("p_mw", pa.float64()),
            ("e_mwh", pa.float64()),
        ]
    ),
    "zones": pa.schema([("scenario_id", pa.string()), ("bus", pa.int64()), ("zone", pa.int64())]),
}
#: The per-step tables that ``outputs="metrics"`` skips.
STEP_TABLES = ("bus", "line", "trafo", "element", "storage")

Outputs = Literal["all", "metrics"]

#: spawn key of the Generator handed to the engine, see :func:`run_scenario`
ENGINE_SPAWN_KEY = 1000


@dataclass
class ScenarioOutput:
    """Everything one scenario contributes to a study's results."""

    config: ScenarioConfig
    alpha: float
    metrics: dict[str, Any]
    tables: dict[str, pd.DataFrame]  # per-step tables (empty with outputs="metrics") and zones
    grid_json: str
    details: dict[str, Any] = field(default_factory=dict)  # what the scenario resolved to


# --- one scenario ---------------------------------------------------------------------------------


def _step_frame(
    scenario_id: str, ts: pd.DatetimeIndex, columns: dict[str, np.ndarray], n_el: int
) -> dict[str, np.ndarray]:
    """Key columns (scenario_id, step, ts) for a (T, n_el) block flattened step-major."""
    t = len(ts)
    return {
        "scenario_id": np.full(t * n_el, scenario_id, dtype=object),
        "step": np.repeat(np.arange(t, dtype=np.int32), n_el),
        "ts": np.repeat(ts.to_numpy(dtype="datetime64[ns]"), n_el),
        **columns,
    }


def _block(values: np.ndarray) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(-1)


def _tile(index: Iterable[int], t: int) -> np.ndarray:
    return np.tile(np.asarray(list(index), dtype=np.int64), t)


def step_tables(scenario: Any, result: Any) -> dict[str, pd.DataFrame]:
    """The per-step tables of one scenario (see the module docstring for columns and signs)."""
    sid = scenario.config.scenario_id
    net = scenario.net
    ts = pd.DatetimeIndex(scenario.timestamps)
    t = len(ts)
    zones = scenario.zones.reindex(net.bus.index).fillna(-1).astype(np.int64)
    tables: dict[str, pd.DataFrame] = {}
    n_bus = len(net.bus)
    tables["bus"] = pd.DataFrame(
        _step_frame(
            sid,
            ts,
            {
                "bus": _tile(net.bus.index, t),
                "vm_pu": _block(result.vm_pu),
                "va_degree": _block(result.va_degree),
                "zone": _tile(zones.to_numpy(), t),
            },
            n_bus,
        )
    )
    tables["line"] = pd.DataFrame(
        _step_frame(
            sid,
            ts,
            {
                "line": _tile(net.line.index, t),
                "loading_percent": _block(result.line_loading_percent),
                "pl_mw": _block(result.line_pl_mw),
                "i_ka": _block(result.line_i_ka),
            },
            len(net.line),
        )
    )
    tables["trafo"] = pd.DataFrame(
        _step_frame(
            sid,
            ts,
            {
                "trafo": _tile(net.trafo.index, t),
                "loading_percent": _block(result.trafo_loading_percent),
                "pl_mw": _block(result.trafo_pl_mw),
            },
            len(net.trafo),
        )
    )
    inj = scenario.injections
    sgen_type = np.where(net.sgen["type"].astype(str).str.upper() == "MPV", "mpv", "pv")
    parts = []
    for kind, table, p, q in (
        ("load", net.load, inj.load_p_mw, inj.load_q_mvar),
        ("sgen", net.sgen, inj.sgen_p_mw, result.sgen_q_mvar),
        # the engine reports storage q as injection; pandapower's storage table absorbs positive
        ("bes", net.storage, inj.storage_p_mw, -np.asarray(result.storage_q_mvar, dtype=float)),
    ):
        n = len(table)
        if n == 0:
            continue
        types = np.tile(sgen_type, t) if kind == "sgen" else np.full(t * n, kind, dtype=object)
        parts.append(
            pd.DataFrame(
                _step_frame(
                    sid,
                    ts,
                    {
                        "element_type": types,
                        "element": _tile(table.index, t),
                        "bus": _tile(table.bus.to_numpy(), t),
                        "p_mw": _block(p),
                        "q_mvar": _block(q),
                    },
                    n,
                )
            )
        )
    tables["element"] = (
        pd.concat(parts, ignore_index=True) if parts else _empty_frame(TABLE_SCHEMAS["element"])
    )
    n_st = len(net.storage)
    bes = scenario.bes
    if n_st and bes is not None:
        tables["storage"] = pd.DataFrame(
            _step_frame(
                sid,
                ts,
                {
                    "storage": _tile(net.storage.index, t),
                    "bus": _tile(net.storage.bus.to_numpy(), t),
                    "soc": _block(bes.soc),
                    "p_mw": _block(inj.storage_p_mw),
                    "e_mwh": _block(bes.e_mwh),
                },
                n_st,
            )
        )
    else:
        tables["storage"] = _empty_frame(TABLE_SCHEMAS["storage"])
    return tables


def zones_table(scenario: Any) -> pd.DataFrame:
    """``scenario_id, bus, zone`` for every bus of the scenario's grid."""
    zones = scenario.zones.reindex(scenario.net.bus.index).fillna(-1).astype(np.int64)
    return pd.DataFrame(
        {
            "scenario_id": scenario.config.scenario_id,
            "bus": zones.index.to_numpy(dtype=np.int64),
            "zone": zones.to_numpy(),
        }
    )


def _empty_frame(schema: pa.Schema) -> pd.DataFrame:
    return schema.empty_table().to_pandas()


def _open_store(store: Any) -> Any:
    if store is None or not isinstance(store, (str, os.PathLike)):
        return store
    path = Path(store)
    if not path.is_dir():
        raise StoreError(f"store not found: {path}")
    import mpvbench

    return mpvbench.open_store(path)


def grid_to_json(net: Any) -> str:
    """``pandapower.to_json`` of a scenario's grid without its SimBench profile year.

    ``net.profiles`` (the whole year of every SimBench profile, about 11 MB per grid) is left out:
    the injections of every simulated step are in ``element.parquet``, and the profiles ship with
    simbench.
    """
    import pandapower as pp

    profiles = net.get("profiles") if hasattr(net, "get") else None
    if profiles is None:
        return pp.to_json(net)
    net["profiles"] = {}
    try:
        return pp.to_json(net)
    finally:
        net["profiles"] = profiles


def run_scenario(
    config: ScenarioConfig, *, store: Any = None, outputs: Outputs = "all"
) -> ScenarioOutput:
    """Build, solve and measure one scenario.

    Parameters
    ----------
    config : ScenarioConfig
        The scenario.
    store : Store or path, optional
        Source of MPV profiles (see :func:`mpvbench.simulate.scenario.build_scenario`).
    outputs : {"all", "metrics"}
        ``"metrics"``: skip the per-step tables.
    """
    from mpvbench.simulate.engine import solve_timeseries
    from mpvbench.simulate.scenario import build_scenario

    scenario = build_scenario(config, store=_open_store(store))
    grid_json = grid_to_json(scenario.net)
    # the engine's own stream (voltage measurement error): a spawn key far from the children
    # 0, 1, ... that the scenario's components draw from the same seed
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(ENGINE_SPAWN_KEY,)))
    result = solve_timeseries(
        scenario.net,
        scenario.injections,
        qcontrol=config.qcontrol,
        controlled=scenario.controlled,
        engine=config.engine,
        rng=rng,
        scenario_id=config.scenario_id,
    )
    tables = step_tables(scenario, result) if outputs == "all" else {}
    tables["zones"] = zones_table(scenario)
    info = getattr(scenario, "info", {}) or {}
    return ScenarioOutput(
        config=config,
        alpha=float(scenario.alpha),
        details={
            "n_mpv": int(len(scenario.mpv)),
            "profile_source_used": str(info.get("profile_source", "")),
            "gamma2_wp_used": float(info.get("gamma2_wp", config.gamma2_wp)),
            "profile_note": str(info.get("profile_note", "")),
            **{f"mpv_values_{name}": int(n) for name, n in (info.get("mpv_values") or {}).items()},
            "mpv_fallback_steps": int(info.get("mpv_fallback_steps", 0)),
        },
        metrics=scenario_metrics(scenario, result),
        tables=tables,
        grid_json=grid_json,
    )


def _run_scenario_job(args: tuple[ScenarioConfig, Any, str]) -> ScenarioOutput:
    config, store, outputs = args
    return run_scenario(config, store=store, outputs=outputs)


# --- the results -----------------------------------------------------------------------------------


def _scenario_row(output: ScenarioOutput) -> dict[str, Any]:
    row = output.config.flat()
    row = {"scenario_id": row.pop("scenario_id"), **row, "alpha": output.alpha, **output.details}
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in row.items()}


def _table(frame: pd.DataFrame, schema: pa.Schema) -> pa.Table:
    return pa.Table.from_pandas(frame[schema.names], schema=schema, preserve_index=False)


@dataclass(repr=False)
class StudyResult:
    """The results of a study: per-scenario tables in memory, per-step tables on demand.

    Attributes
    ----------
    config : StudyConfig
        The study as run.
    scenarios : DataFrame
        One row per scenario (``scenarios.parquet``).
    metrics : DataFrame
        One row per scenario (``metrics.parquet``).
    path : Path or None
        The results folder; None when the study ran without ``out`` (tables kept in memory).
    """

    config: StudyConfig
    scenarios: pd.DataFrame
    metrics: pd.DataFrame
    path: Path | None = None
    _tables: dict[str, pd.DataFrame] = field(default_factory=dict, repr=False)

    def __repr__(self) -> str:
        where = str(self.path) if self.path is not None else "in memory"
        return (
            f"StudyResult({self.config.name!r}, {len(self.scenarios)} scenarios, "
            f"outputs={self.config.outputs!r}, {where})"
        )

    def table(self, name: str) -> pd.DataFrame:
        """A per-step table (``bus``, ``line``, ``trafo``, ``element``, ``storage``) or ``zones``."""
        if name not in TABLE_SCHEMAS:
            raise ConfigError(f"unknown results table {name!r} (known: {', '.join(TABLE_SCHEMAS)})")
        if name not in self._tables:
            if self.path is None or not (self.path / f"{name}.parquet").is_file():
                raise MpvbenchError(
                    f"table {name!r} was not written (outputs={self.config.outputs!r})"
                )
            self._tables[name] = pd.read_parquet(self.path / f"{name}.parquet")
        return self._tables[name]

    @property
    def bus(self) -> pd.DataFrame:
        return self.table("bus")

    @property
    def line(self) -> pd.DataFrame:
        return self.table("line")

    @property
    def trafo(self) -> pd.DataFrame:
        return self.table("trafo")

    @property
    def element(self) -> pd.DataFrame:
        return self.table("element")

    @property
    def storage(self) -> pd.DataFrame:
        return self.table("storage")

    @property
    def zones(self) -> pd.DataFrame:
        return self.table("zones")

    def grid(self, scenario_id: str):
        """The saved pandapower grid of a scenario (needs a results folder)."""
        import pandapower as pp

        if self.path is None:
            raise MpvbenchError("grids are kept only in a results folder: run with out=...")
        path = self.path / "grids" / f"{scenario_id}.json"
        if not path.is_file():
            raise MpvbenchError(f"no grid for scenario {scenario_id!r} in {self.path}")
        return pp.from_json(str(path))

    def sql(self, query: str) -> pd.DataFrame:
        """Run DuckDB SQL over the folder's tables, each a view named after its file."""
        import duckdb

        if self.path is None:
            raise MpvbenchError("SQL needs a results folder: run with out=...")
        con = duckdb.connect()
        try:
            for file in sorted(self.path.glob("*.parquet")):
                con.execute(
                    f"CREATE VIEW {file.stem} AS SELECT * FROM read_parquet('{file.as_posix()}')"
                )
            return con.execute(query).df()
        finally:
            con.close()


def open_results(path: str | os.PathLike[str]) -> StudyResult:
    """Open an existing results folder written by :func:`run_study`."""
    path = Path(path)
    for name in ("study.toml", "scenarios.parquet", "metrics.parquet"):
        if not (path / name).is_file():
            raise MpvbenchError(f"{path} is not a results folder: {name} is missing")
    return StudyResult(
        config=load_study(path / "study.toml"),
        scenarios=pd.read_parquet(path / "scenarios.parquet"),
        metrics=pd.read_parquet(path / "metrics.parquet"),
        path=path,
    )


class _Writer:
    """Streams scenario outputs into Parquet files (one row group per scenario)."""

    def __init__(self, folder: Path | None, outputs: Outputs):
        self.folder = folder
        self.outputs = outputs
        self.scenario_rows: list[dict[str, Any]] = []
        self.metric_rows: list[dict[str, Any]] = []
        self.frames: dict[str, list[pd.DataFrame]] = {}
        self.writers: dict[str, pq.ParquetWriter] = {}
        names = list(TABLE_SCHEMAS) if outputs == "all" else ["zones"]
        self.names = names
        if folder is not None:
            (folder / "grids").mkdir(parents=True)
            for name in names:
                self.writers[name] = pq.ParquetWriter(
                    folder / f"{name}.parquet", TABLE_SCHEMAS[name]
                )

    def add(self, output: ScenarioOutput) -> None:
        self.scenario_rows.append(_scenario_row(output))
        self.metric_rows.append(output.metrics)
        for name in self.names:
            frame = output.tables[name]
            if self.folder is None:
                self.frames.setdefault(name, []).append(frame)
            elif len(frame):
                self.writers[name].write_table(_table(frame, TABLE_SCHEMAS[name]))
        if self.folder is not None:
            sid = output.config.scenario_id
            (self.folder / "grids" / f"{sid}.json").write_text(output.grid_json, encoding="utf-8")

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()
        self.writers = {}

    def finish(self, config: StudyConfig) -> StudyResult:
        self.close()
        scenarios = pd.DataFrame(self.scenario_rows)
        metrics = pd.DataFrame(self.metric_rows)
        tables: dict[str, pd.DataFrame] = {}
        if self.folder is not None:
            scenarios.to_parquet(self.folder / "scenarios.parquet", index=False)
            metrics.to_parquet(self.folder / "metrics.parquet", index=False)
            from mpvbench import __version__

            header = f"# study as run by mpvbench {__version__}\n"
            (self.folder / "study.toml").write_text(header + config.to_toml(), encoding="utf-8")
        else:
            for name, frames in self.frames.items():
                tables[name] = (
                    _table(pd.concat(frames, ignore_index=True), TABLE_SCHEMAS[name]).to_pandas()
                    if frames
                    else _empty_frame(TABLE_SCHEMAS[name])
                )
        return StudyResult(
            config=config, scenarios=scenarios, metrics=metrics, path=self.folder, _tables=tables
        )


# --- the study -------------------------------------------------------------------------------------


def _check_out(out: Path, overwrite: bool) -> None:
    if out.exists():
        if not out.is_dir():
            raise ConfigError(f"results path {out} exists and is not a folder")
        if any(out.iterdir()) and not overwrite:
            raise ConfigError(
                f"results folder {out} is not empty; choose another --out or pass overwrite=True "
                "(--overwrite)"
            )


def _commit(tmp: Path, out: Path) -> None:
    """Replace ``out`` by ``tmp`` (both on the same file system)."""
    old = None
    if out.exists():
        old = out.with_name(f"{out.name}.old-{os.getpid()}")
        out.rename(old)
    tmp.rename(out)
    if old is not None:
        shutil.rmtree(old)


def _outputs_iter(
    configs: list[ScenarioConfig], store: Any, outputs: Outputs, workers: int
) -> Iterator[ScenarioOutput]:
    if workers <= 1 or len(configs) <= 1:
        opened = _open_store(store)
        for cfg in configs:
            yield run_scenario(cfg, store=opened, outputs=outputs)
        return
    if store is not None and not isinstance(store, (str, os.PathLike)):
        store = getattr(store, "path", store)  # a Store travels to the workers as its path
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold threads
    with ProcessPoolExecutor(max_workers=min(workers, len(configs)), mp_context=ctx) as pool:
        yield from pool.map(_run_scenario_job, [(c, store, outputs) for c in configs])


def run_study(
    config: StudyConfig | str | os.PathLike[str],
    *,
    store: Any = None,
    out: str | os.PathLike[str] | None = None,
    workers: int = 1,
    outputs: Outputs | None = None,
    overwrite: bool = False,
    progress: bool | Callable[[ScenarioOutput], None] | None = None,
) -> StudyResult:
    """Run every scenario of a study and collect (and optionally write) the results.

    Parameters
    ----------
    config : StudyConfig, str or path
        The study, or the path of a study file (TOML, see :mod:`mpvbench.simulate.config`).
    store : Store or path, optional
        Store with MPV profiles. None: scenarios whose ``profile_source`` is "auto" use SimBench
        PV profiles.
    out : path, optional
        Results folder to write (module docstring). None: keep every table in memory.
    workers : int
        Number of worker processes; results are identical to ``workers=1``.
    outputs : {"all", "metrics"}, optional
        Overrides the study's ``outputs``.
    overwrite : bool
        Replace a non-empty results folder (only once the new one is complete).
    progress : bool or callable, optional
        A tqdm bar over scenarios (default: when stderr is a terminal), or a function called with
        each finished :class:`ScenarioOutput`.

    Returns
    -------
    StudyResult

    Raises
    ------
    ConfigError
        Invalid study, unknown grid, or a non-empty ``out`` without ``overwrite``.
    PowerFlowNotConverged
        A scenario's power flow did not converge (the study stops; nothing is written).
    """
    if not isinstance(config, StudyConfig):
        config = load_study(config)
    if outputs is not None:
        if outputs not in ("all", "metrics"):
            raise ConfigError(f"outputs: must be 'all' or 'metrics', got {outputs!r}")
        config = dataclasses.replace(config, outputs=outputs)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers: must be an integer >= 1, got {workers!r}")
    configs = config.scenarios()
    for grid in sorted({c.grid for c in configs}):
        check_grid(grid)
    out_path = Path(out) if out is not None else None
    tmp: Path | None = None
    if out_path is not None:
        _check_out(out_path, overwrite)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = out_path.with_name(f"{out_path.name}.tmp-{os.getpid()}")
        if tmp.exists():
            shutil.rmtree(tmp)
    callback = progress if callable(progress) else None
    show_bar = (
        progress if isinstance(progress, bool) else (progress is None and sys.stderr.isatty())
    )
    writer = _Writer(tmp, config.outputs)
    try:
        from tqdm.auto import tqdm

        with tqdm(
            total=len(configs), desc=config.name, unit="scenario", disable=not show_bar
        ) as bar:
            for output in _outputs_iter(configs, store, config.outputs, workers):
                writer.add(output)
                if callback is not None:
                    callback(output)
                bar.update(1)
        result = writer.finish(config)
        if out_path is not None and tmp is not None:
            _commit(tmp, out_path)
            result.path = out_path
        return result
    except BaseException:
        writer.close()
        if tmp is not None and tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        raise
