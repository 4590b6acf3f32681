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
``summary.parquet``
    Only with ``repeats`` > 1: per sweep point and metric the spread over the repetitions
    (``point``, the swept parameters, ``metric, n, mean, std, min, p5, p50, p95, max``;
    :mod:`mpvbench.simulate.summary`).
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
``steps.parquet``
    ``scenario_id, step, ts, simbench_ts``: the UTC stamp of each step and of the SimBench profile
    step its loads, PV and storage profiles come from — the same stamp in a study in SimBench's
    year 2016, the 2016 step of the calendar rule otherwise
    (:func:`mpvbench.simulate.grids.study_steps`; MPV power from a store then comes at ``ts``).
``zones.parquet``
    ``scenario_id, bus, zone``: the feeder control zone of every bus (-1: substation side).
``study.toml``
    The study as run (``mpvbench simulate`` reads it back).
``run.json``
    The identity of the run: the study as plain data, the mpvbench version and the store the MPV
    profiles came from (``path``, ``profiles_sha256`` — the content hash of the store files the
    profiles are made from —, ``ingest_ids`` and ``release_ids``, the MPVBench releases the
    store's ``releases`` table records; all None/empty without a store).
``grids/<scenario_id>.json``
    The scenario's grid (with its MPVs and the PV systems at BES buses) as written by
    ``pandapower.to_json``, before any power flow, without SimBench's profile year
    (``net.profiles``): write a step's powers from ``element.parquet`` into it and run
    ``pandapower.runpp`` to reproduce that step.

``ts`` is the UTC start of the step's interval; ``step`` counts from 0 within a scenario. With
``outputs="metrics"`` the per-step tables (bus, line, trafo, element, storage) and the grids are
not written.

Resumable runs
--------------
While a study runs, ``<out>/.run/`` holds its identity (``identity.json``), one folder of part
files per finished scenario (``parts/<scenario_id>/``: its tables, grid and summary, written
under a temporary name and committed by one rename) and ``manifest.jsonl`` (one line per
committed scenario). A study that is killed resumes from there when it is run again into the
same folder; a different study (or store) in that folder is refused with what differs. When
every scenario is done the parts are merged into the files above in scenario order (per-step
tables streamed row group by row group) and ``.run`` is removed; ``metrics.parquet`` is the last
file to appear.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpvbench._faults import checkpoint
from mpvbench.errors import ConfigError, MpvbenchError, StoreError
from mpvbench.simulate.config import (
    ScenarioConfig,
    StudyConfig,
    check_grid,
    load_study,
)
from mpvbench.simulate.metrics import scenario_metrics
from mpvbench.store._files import fsync_path

__all__ = [
    "StudyResult",
    "ScenarioOutput",
    "run_study",
    "run_scenario",
    "open_results",
    "STEP_TABLES",
    "TABLE_SCHEMAS",
    "store_identity",
    "step_table_chunks",
]

logger = logging.getLogger(__name__)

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
    "steps": pa.schema(_KEY + [("simbench_ts", _TS)]),
    "zones": pa.schema([("scenario_id", pa.string()), ("bus", pa.int64()), ("zone", pa.int64())]),
}
#: The per-step tables that ``outputs="metrics"`` skips.
STEP_TABLES = ("bus", "line", "trafo", "element", "storage", "steps")

Outputs = Literal["all", "metrics"]

#: spawn key of the Generator handed to the engine, see :func:`run_scenario`
ENGINE_SPAWN_KEY = 1000


@dataclass
class ScenarioOutput:
    """Everything one scenario contributes to a study's results."""

    config: ScenarioConfig
    alpha: float
    metrics: dict[str, Any]
    # per-step tables (none with outputs="metrics") and zones: a DataFrame, or a function that
    # yields the table in Arrow chunks (run_scenario: bounded memory for long horizons)
    tables: dict[str, Any]
    grid_json: str | Callable[[], str] | None  # None: not written (outputs="metrics")
    details: dict[str, Any] = field(default_factory=dict)  # what the scenario resolved to
    seconds: dict[str, float] = field(default_factory=dict)  # wall time per phase (benchmarks)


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


#: steps per chunk of the per-step tables (bounds the memory of writing a long scenario)
TABLE_CHUNK_STEPS = 2048


def _chunk_tables(scenario: Any, result: Any, name: str, sl: slice) -> pa.Table:
    """One per-step table of the steps ``sl`` of a scenario, as an Arrow table."""
    sid = scenario.config.scenario_id
    net = scenario.net
    ts = pd.DatetimeIndex(scenario.timestamps)[sl]
    t = len(ts)
    schema = TABLE_SCHEMAS[name]

    def block(values) -> np.ndarray:
        return _block(np.asarray(values)[sl])

    if name == "bus":
        zones = scenario.zones.reindex(net.bus.index).fillna(-1).astype(np.int64)
        cols = _step_frame(
            sid,
            ts,
            {
                "bus": _tile(net.bus.index, t),
                "vm_pu": block(result.vm_pu),
                "va_degree": block(result.va_degree),
                "zone": _tile(zones.to_numpy(), t),
            },
            len(net.bus),
        )
    elif name == "line":
        cols = _step_frame(
            sid,
            ts,
            {
                "line": _tile(net.line.index, t),
                "loading_percent": block(result.line_loading_percent),
                "pl_mw": block(result.line_pl_mw),
                "i_ka": block(result.line_i_ka),
            },
            len(net.line),
        )
    elif name == "trafo":
        cols = _step_frame(
            sid,
            ts,
            {
                "trafo": _tile(net.trafo.index, t),
                "loading_percent": block(result.trafo_loading_percent),
                "pl_mw": block(result.trafo_pl_mw),
            },
            len(net.trafo),
        )
    elif name == "element":
        inj = scenario.injections
        sgen_type = np.where(net.sgen["type"].astype(str).str.upper() == "MPV", "mpv", "pv")
        parts = []
        for kind, table, p, q in (
            ("load", net.load, inj.load_p_mw, inj.load_q_mvar),
            ("sgen", net.sgen, inj.sgen_p_mw, result.sgen_q_mvar),
            # the engine reports storage q as injection; pandapower's storage table absorbs
            ("bes", net.storage, inj.storage_p_mw, -np.asarray(result.storage_q_mvar, float)),
        ):
            n = len(table)
            if n == 0:
                continue
            types = np.tile(sgen_type, t) if kind == "sgen" else np.full(t * n, kind, dtype=object)
            parts.append(
                _arrow(
                    _step_frame(
                        sid,
                        ts,
                        {
                            "element_type": types,
                            "element": _tile(table.index, t),
                            "bus": _tile(table.bus.to_numpy(), t),
                            "p_mw": block(p),
                            "q_mvar": block(q),
                        },
                        n,
                    ),
                    schema,
                )
            )
        return pa.concat_tables(parts) if parts else schema.empty_table()
    elif name == "steps":
        simbench_ts = (getattr(scenario, "info", None) or {}).get("simbench_timestamps")
        simbench_ts = pd.DatetimeIndex(ts if simbench_ts is None else simbench_ts[sl])
        cols = _step_frame(sid, ts, {"simbench_ts": simbench_ts.to_numpy("datetime64[ns]")}, 1)
    elif name == "storage":
        bes = scenario.bes
        if not len(net.storage) or bes is None:
            return schema.empty_table()
        cols = _step_frame(
            sid,
            ts,
            {
                "storage": _tile(net.storage.index, t),
                "bus": _tile(net.storage.bus.to_numpy(), t),
                "soc": block(bes.soc),
                "p_mw": block(scenario.injections.storage_p_mw),
                "e_mwh": block(bes.e_mwh),
            },
            len(net.storage),
        )
    else:  # pragma: no cover - callers pass STEP_TABLES only
        raise ConfigError(f"unknown per-step table {name!r}")
    return _arrow(cols, schema)


def _arrow(columns: dict[str, np.ndarray], schema: pa.Schema) -> pa.Table:
    arrays = []
    for f in schema:
        values = columns[f.name]
        if f.name == "ts":
            arrays.append(pa.array(values, type=pa.timestamp("ns")).cast(f.type))
        else:
            arrays.append(pa.array(values, type=f.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def step_table_chunks(
    scenario: Any, result: Any, name: str, chunk_steps: int = TABLE_CHUNK_STEPS
) -> Iterator[pa.Table]:
    """The per-step table ``name`` of one scenario in Arrow tables of ``chunk_steps`` steps."""
    n = len(scenario.timestamps)
    for start in range(0, n, chunk_steps):
        yield _chunk_tables(scenario, result, name, slice(start, min(n, start + chunk_steps)))


def step_tables(scenario: Any, result: Any) -> dict[str, pd.DataFrame]:
    """The per-step tables of one scenario (see the module docstring for columns and signs)."""
    out = {}
    for name in STEP_TABLES:
        chunks = list(step_table_chunks(scenario, result, name))
        table = pa.concat_tables(chunks) if chunks else TABLE_SCHEMAS[name].empty_table()
        out[name] = table.to_pandas()
    return out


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


#: Tables a study reads from a store (checked for size, footer and columns when it opens).
STORE_TABLES = ("profiles", "systems", "ingests", "releases")


def _open_store(store: Any) -> Any:
    if store is None:
        return store
    if isinstance(store, (str, os.PathLike)):
        path = Path(store)
        if not path.is_dir():
            raise StoreError(f"store not found: {path}")
        import mpvbench

        store = mpvbench.open_store(path)
    if hasattr(store, "require_intact") and store.exists:
        store.require_intact(STORE_TABLES, command="simulate", full=("profiles",))
    return store


def grid_to_json(net: Any) -> str:
    """``pandapower.to_json`` of a scenario's grid without its SimBench profile year.

    ``net.profiles`` (the whole year of every SimBench profile, about 11 MB per grid) is left out:
    the injections of every simulated step are in ``element.parquet``, and the profiles ship with
    simbench. The text is the same for the same grid and seed in every run (pandapower's own
    bookkeeping of the last power flow, which has no place in a saved input grid, is left out).
    """
    import pandapower as pp

    saved = {}
    for key in list(net.keys()):
        if key == "profiles" or (isinstance(key, str) and key.startswith(("res_", "_"))):
            saved[key] = net[key]
    try:
        net["profiles"] = {}
        for key in saved:
            if key != "profiles" and key in net:
                del net[key]
        return pp.to_json(net)
    finally:
        for key, value in saved.items():
            net[key] = value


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
        ``"metrics"``: skip the per-step tables and the grid JSON.

    Returns
    -------
    ScenarioOutput
        Its per-step tables are produced lazily (chunk by chunk) when they are written.
    """
    from mpvbench.simulate.engine import solve_timeseries
    from mpvbench.simulate.scenario import build_scenario

    scenario = build_scenario(config, store=_open_store(store))
    info = getattr(scenario, "info", {}) or {}
    seconds = dict(info.get("seconds", {}))
    # the engine's own stream (voltage measurement error): a spawn key far from the children
    # 0, 1, ... that the scenario's components draw from the same seed
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(ENGINE_SPAWN_KEY,)))
    t0 = time.perf_counter()
    result = solve_timeseries(
        scenario.net,
        scenario.injections,
        qcontrol=config.qcontrol,
        controlled=scenario.controlled,
        engine=config.engine,
        rng=rng,
        scenario_id=config.scenario_id,
    )
    seconds["power_flow"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    metrics = scenario_metrics(scenario, result)
    seconds["metrics"] = time.perf_counter() - t0
    tables: dict[str, Any] = {}
    if outputs == "all":
        for name in STEP_TABLES:
            tables[name] = functools.partial(step_table_chunks, scenario, result, name)
    tables["zones"] = zones_table(scenario)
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
            "mpv_reference_profiles": str(info.get("mpv_reference_profiles", "")),
            "load_sources": _counts_text(info.get("load_sources")),
            "load_annual_kwh": float(info.get("load_annual_kwh", float("nan"))),
            "sgen_sources": _counts_text(info.get("sgen_sources")),
        },
        metrics=metrics,
        tables=tables,
        grid_json=(lambda: grid_to_json(scenario.net)) if outputs == "all" else None,
        seconds=seconds,
    )


def _counts_text(counts: dict | None) -> str:
    """``"bdew:H0=13, table=2"``: where a scenario's element powers came from ("" if unknown)."""
    if not counts:
        return ""
    return ", ".join(f"{k}={int(v)}" for k, v in sorted(counts.items()))


# --- part files of one scenario ---------------------------------------------------------------------


def _scenario_row(output: ScenarioOutput) -> dict[str, Any]:
    row = output.config.flat()
    row = {"scenario_id": row.pop("scenario_id"), **row, "alpha": output.alpha, **output.details}
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in row.items()}


def _table(frame: pd.DataFrame, schema: pa.Schema) -> pa.Table:
    return pa.Table.from_pandas(frame[schema.names], schema=schema, preserve_index=False)


def _plain(value: Any) -> Any:
    """A JSON value for a metric or parameter (numpy scalars to Python; NaN kept as NaN)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, pd.Timestamp):
        return value.isoformat()
    return value


def _write_parts(output: ScenarioOutput, parts: Path, outputs: Outputs) -> dict[str, Any]:
    """Write one scenario's part files and commit them with one rename; returns its summary.

    The files go to ``parts/<id>.tmp-<pid>-<n>/`` and the folder is renamed to ``parts/<id>/``
    when every file is flushed: a crash leaves either no part folder or a complete one.
    """
    sid = output.config.scenario_id
    t0 = time.perf_counter()
    tmp = parts / f"{sid}.tmp-{os.getpid()}-{next(_TMP_COUNTER)}"
    tmp.mkdir(parents=True)
    names = list(STEP_TABLES) + ["zones"] if outputs == "all" else ["zones"]
    for name in names:
        source = output.tables.get(name)
        schema = TABLE_SCHEMAS[name]
        with pq.ParquetWriter(tmp / f"{name}.parquet", schema) as writer:
            if source is None:
                pass
            elif isinstance(source, pd.DataFrame):
                if len(source):
                    writer.write_table(_table(source, schema))
            else:
                for chunk in source():
                    if chunk.num_rows:
                        writer.write_table(chunk)
        checkpoint(f"simulate: part {name} of {sid} written")
    if outputs == "all" and output.grid_json is not None:
        text = output.grid_json() if callable(output.grid_json) else output.grid_json
        (tmp / "grid.json").write_text(text, encoding="utf-8")
    output.seconds["writing"] = time.perf_counter() - t0
    seconds = dict(output.seconds)
    summary = {
        "scenario_id": sid,
        "row": {k: _plain(v) for k, v in _scenario_row(output).items()},
        "metrics": {k: _plain(v) for k, v in output.metrics.items()},
        "seconds": seconds,
    }
    (tmp / "summary.json").write_text(json.dumps(summary), encoding="utf-8")
    for child in tmp.iterdir():
        fsync_path(child)
    checkpoint(f"simulate: parts of {sid} flushed")
    final = parts / sid
    if final.exists():  # a part folder of an interrupted run that never reached the manifest
        shutil.rmtree(final)
    tmp.rename(final)
    fsync_path(parts)
    checkpoint(f"simulate: parts of {sid} committed")
    return summary


_TMP_COUNTER = itertools.count()


def _scenario_job(args: tuple[ScenarioConfig, Any, str, str]) -> dict[str, Any]:
    """Run one scenario and write its part files (in a worker process or on a Dask worker)."""
    config, store, outputs, parts = args
    output = run_scenario(config, store=store, outputs=outputs)
    return _write_parts(output, Path(parts), outputs)


# --- the results -----------------------------------------------------------------------------------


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
    identity : dict
        What the study's data came from (``run.json``): store path, profiles' content hash,
        ingest ids, mpvbench version.
    n_computed : int
        Scenarios computed by the call that returned this result (fewer than all on a resume,
        0 when the folder already held the finished study).
    """

    config: StudyConfig
    scenarios: pd.DataFrame
    metrics: pd.DataFrame
    path: Path | None = None
    _tables: dict[str, pd.DataFrame] = field(default_factory=dict, repr=False)
    identity: dict[str, Any] = field(default_factory=dict)
    n_computed: int = 0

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

    def summary(self) -> pd.DataFrame:
        """The Monte Carlo spread of every metric per sweep point (``summary.parquet``).

        Returns
        -------
        DataFrame
            One row per sweep point and metric: ``point``, the swept parameters, ``metric``,
            ``n``, ``mean``, ``std``, ``min``, ``p5``, ``p50``, ``p95``, ``max``
            (:func:`mpvbench.simulate.summary.point_summary`; computed from the metrics when the
            folder has no ``summary.parquet``, e.g. a study with ``repeats = 1``).
        """
        from mpvbench.simulate.summary import point_summary

        if self.path is not None and (self.path / "summary.parquet").is_file():
            return pd.read_parquet(self.path / "summary.parquet")
        return point_summary(self.config, self.scenarios, self.metrics)

    def grid(self, scenario_id: str):
        """The saved pandapower grid of a scenario (needs a results folder)."""
        from mpvbench.simulate.grids import load_grid

        if self.path is None:
            raise MpvbenchError("grids are kept only in a results folder: run with out=...")
        path = self.path / "grids" / f"{scenario_id}.json"
        if not path.is_file():
            raise MpvbenchError(f"no grid for scenario {scenario_id!r} in {self.path}")
        return load_grid(path)

    def sql(self, query: str) -> pd.DataFrame:
        """Run DuckDB SQL over the folder's tables, each a view named after its file."""
        import duckdb

        if self.path is None:
            raise MpvbenchError("SQL needs a results folder: run with out=...")
        con = duckdb.connect()
        try:
            for file in sorted(self.path.glob("*.parquet")):
                # identifiers and the path are quoted, never pasted in: a folder may be named
                # anything (quotes, semicolons)
                view = '"' + file.stem.replace('"', '""') + '"'
                literal = "'" + file.resolve().as_posix().replace("'", "''") + "'"
                con.execute(f"CREATE VIEW {view} AS SELECT * FROM read_parquet({literal})")
            return con.execute(query).df()
        finally:
            con.close()


def read_results_table(file: Path, **kwargs: Any) -> pd.DataFrame:
    """A Parquet table of a results folder; a damaged file is an error naming it (and how to
    write it again), never a traceback."""
    try:
        return pd.read_parquet(file, **kwargs)
    except (pa.ArrowException, OSError, ValueError) as exc:
        reason = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
        raise MpvbenchError(
            f"{file}: damaged, cannot be read ({reason}); run the study again into a new "
            f"folder (`mpvbench simulate {file.parent / 'study.toml'} --out NEW_FOLDER`)"
        ) from None


def open_results(path: str | os.PathLike[str]) -> StudyResult:
    """Open an existing results folder written by :func:`run_study`."""
    path = Path(path)
    for name in ("study.toml", "scenarios.parquet", "metrics.parquet"):
        if not (path / name).is_file():
            raise MpvbenchError(f"{path} is not a results folder: {name} is missing")
    identity = {}
    if (path / "run.json").is_file():
        try:
            identity = json.loads((path / "run.json").read_text(encoding="utf-8"))
        except (OSError, ValueError, UnicodeError) as exc:
            raise MpvbenchError(f"{path / 'run.json'}: damaged, not JSON ({exc})") from None
        if not isinstance(identity, dict):
            raise MpvbenchError(f"{path / 'run.json'}: damaged, not a JSON object")
    return StudyResult(
        config=load_study(path / "study.toml"),
        scenarios=read_results_table(path / "scenarios.parquet"),
        metrics=read_results_table(path / "metrics.parquet"),
        path=path,
        identity=identity,
    )


# --- identity of a run ---------------------------------------------------------------------------

_RUN_DIR = ".run"  # the unfinished run inside a results folder
_RESULT_ENTRIES = (
    "scenarios.parquet",
    "metrics.parquet",
    "summary.parquet",
    *(f"{n}.parquet" for n in TABLE_SCHEMAS),
    "study.toml",
    "run.json",
    "grids",
)


def store_identity(store: Any) -> dict[str, Any]:
    """Path, content hash of the data MPV profiles are made from, and ingest ids of a store.

    ``profiles_sha256`` hashes the committed files of the store's ``profiles`` table when it has
    one, else of ``readings`` and ``systems`` (what profiles are built from), in manifest order;
    None without a store. ``release_ids`` are the MPVBench releases of the store's ``releases``
    table (see :mod:`mpvbench.releases`).
    """
    if store is None:
        return {"path": None, "profiles_sha256": None, "ingest_ids": [], "release_ids": []}
    root = Path(getattr(store, "path", store))
    manifest = getattr(store, "manifest", None)
    if manifest is None:  # an object that is not a Store (tests): no files to hash
        return {"path": str(root), "profiles_sha256": None, "ingest_ids": [], "release_ids": []}
    tables = ["profiles"] if manifest.get("profiles") else ["readings", "systems"]
    digest = hashlib.sha256()
    for table in tables:
        entries = manifest.get(table) or []
        entries = [entries] if isinstance(entries, str) else entries
        for rel in entries:
            if not rel:
                continue
            digest.update(f"\x1e{table}\x1f{rel}\x1f".encode())
            with open(root / rel, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    digest.update(block)
    ingest_ids = sorted(Path(rel).stem for rel in manifest.get("ingests") or [] if rel)
    return {
        "path": str(root.resolve()),
        "profiles_sha256": digest.hexdigest(),
        "profiles_tables": tables,
        "ingest_ids": ingest_ids,
        "release_ids": _release_ids(store),
    }


def _release_ids(store: Any) -> list[str]:
    """The distinct ``release_id`` of the store's ``releases`` table, sorted (empty if none)."""
    ids = store.sql("SELECT DISTINCT release_id FROM releases ORDER BY release_id")
    return [str(x) for x in ids["release_id"]]


def _identity_doc(config: StudyConfig, store: Any) -> dict[str, Any]:
    from mpvbench import __version__

    return {
        "study": config.to_dict(),
        "store": store_identity(store),
        "mpvbench": __version__,
        "grid_model": GRID_MODEL,
    }


#: what the grid physics of a run follows; part of a run's identity, so that a results folder
#: computed under other physics (before transformer taps were in force) is never resumed
GRID_MODEL = "transformer taps in force"


def _differences(old: dict[str, Any], new: dict[str, Any], limit: int = 6) -> list[str]:
    from mpvbench.simulate.config import _flatten

    a, b = _flatten(old), _flatten(new)
    diffs = []
    for key in sorted(set(a) | set(b)):
        if key == "mpvbench":
            continue
        if a.get(key, "<unset>") != b.get(key, "<unset>"):
            diffs.append(f"{key}: {a.get(key, '<unset>')!r} there, {b.get(key, '<unset>')!r} now")
    if len(diffs) > limit:
        diffs = diffs[:limit] + [f"and {len(diffs) - limit} more"]
    return diffs


# --- the study -------------------------------------------------------------------------------------


def _read_manifest(run: Path) -> list[str]:
    """Scenario ids committed to an unfinished run (a torn last line is ignored)."""
    path = run / "manifest.jsonl"
    if not path.is_file():
        return []
    done = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            done.append(json.loads(line)["scenario_id"])
        except (ValueError, KeyError, TypeError):
            continue
    return done


def _append_manifest(run: Path, summary: dict[str, Any]) -> None:
    line = json.dumps({"scenario_id": summary["scenario_id"], "seconds": summary["seconds"]})
    with open(run / "manifest.jsonl", "a", encoding="utf-8") as fh:
        fh.write(line + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    checkpoint(f"simulate: manifest entry of {summary['scenario_id']}")


def _prepare_folder(
    out: Path, identity: dict[str, Any], *, overwrite: bool, resume: bool | None
) -> tuple[Path, bool]:
    """The run folder inside ``out``; True if ``out`` already holds the finished study."""
    run = out / _RUN_DIR
    if out.exists() and not out.is_dir():
        raise ConfigError(f"results path {out} exists and is not a folder")
    if out.is_dir():
        for stale in out.glob(f"{_RUN_DIR}-done-*"):  # a finished run's folder being removed
            shutil.rmtree(stale, ignore_errors=True)
        if run.is_dir() and not (run / "identity.json").is_file():  # killed while starting
            shutil.rmtree(run)
    held = None  # identity of what the folder holds (an unfinished run or finished results)
    for candidate in (run / "identity.json", out / "run.json"):
        if candidate.is_file():
            try:
                held = json.loads(candidate.read_text(encoding="utf-8"))
            except ValueError:
                held = {"study": "<unreadable>"}
            finished = candidate.parent == out
            break
    if overwrite:
        if run.exists():
            shutil.rmtree(run)
        held = None
    if held is not None and not overwrite:
        held_store = held.get("store")
        if isinstance(held_store, dict) and "release_ids" not in held_store:
            # written before run.json recorded release ids: the profiles' hash still pins the data
            held_store = {
                **held_store,
                "release_ids": (identity.get("store") or {}).get("release_ids"),
            }
        diffs = _differences(
            {"study": held.get("study"), "store": held_store, "grid_model": held.get("grid_model")},
            {k: identity.get(k) for k in ("study", "store", "grid_model")},
        )
        if diffs:
            state = "the results of" if finished else "an unfinished run of"
            raise ConfigError(
                f"results folder {out} holds {state} a different study ({'; '.join(diffs)}); "
                "choose another --out, or pass --overwrite to replace it"
            )
        if finished and not run.exists():
            return run, True
    elif resume:
        raise ConfigError(f"nothing to resume in {out}: it holds no run of this study")
    elif out.exists() and any(out.iterdir()) and not overwrite:
        raise ConfigError(
            f"results folder {out} is not empty; choose another --out or pass overwrite=True "
            "(--overwrite)"
        )
    if not (run / "identity.json").is_file():
        (run / "parts").mkdir(parents=True, exist_ok=True)
        tmp = run / "identity.json.tmp"
        tmp.write_text(json.dumps(identity, indent=1), encoding="utf-8")
        fsync_path(tmp)
        tmp.rename(run / "identity.json")
        fsync_path(run)
        checkpoint("simulate: run started")
    return run, False


def _clean_parts(run: Path, done: set[str]) -> None:
    """Remove part folders that no manifest entry covers (a crash between rename and entry)."""
    parts = run / "parts"
    for child in parts.iterdir():
        if child.name not in done:
            shutil.rmtree(child, ignore_errors=True)


def _assemble(
    run: Path, out: Path, configs: list[ScenarioConfig], config: StudyConfig, identity: dict
) -> None:
    """Merge the part files into the results folder, in scenario order; then drop the run."""
    final = run / "final"
    parts = run / "parts"
    if not (final / "COMPLETE").is_file():
        if final.exists():
            shutil.rmtree(final)
        final.mkdir()
        names = list(TABLE_SCHEMAS) if config.outputs == "all" else ["zones"]
        for name in names:
            with pq.ParquetWriter(final / f"{name}.parquet", TABLE_SCHEMAS[name]) as writer:
                for cfg in configs:
                    part = pq.ParquetFile(parts / cfg.scenario_id / f"{name}.parquet")
                    for i in range(part.num_row_groups):
                        writer.write_table(part.read_row_group(i))
            checkpoint(f"simulate: {name}.parquet assembled")
        rows, metrics = [], []
        for cfg in configs:
            summary = json.loads((parts / cfg.scenario_id / "summary.json").read_text("utf-8"))
            rows.append(summary["row"])
            metrics.append(summary["metrics"])
        pd.DataFrame(rows).to_parquet(final / "scenarios.parquet", index=False)
        pd.DataFrame(metrics).to_parquet(final / "metrics.parquet", index=False)
        if config.repeats > 1:
            from mpvbench.simulate.summary import point_summary

            spread = point_summary(config, pd.DataFrame(rows), pd.DataFrame(metrics))
            spread.to_parquet(final / "summary.parquet", index=False)
        if config.outputs == "all":
            (final / "grids").mkdir()
            for cfg in configs:
                src = parts / cfg.scenario_id / "grid.json"
                if src.is_file():
                    shutil.copyfile(src, final / "grids" / f"{cfg.scenario_id}.json")
        from mpvbench import __version__

        header = f"# study as run by mpvbench {__version__}\n"
        (final / "study.toml").write_text(header + config.to_toml(), encoding="utf-8")
        (final / "run.json").write_text(json.dumps(identity, indent=1), encoding="utf-8")
        for child in final.iterdir():
            if child.is_file():
                fsync_path(child)
        names = sorted(p.name for p in final.iterdir())
        (final / "ENTRIES.json").write_text(json.dumps(names), encoding="utf-8")
        (final / "COMPLETE").write_text("", encoding="utf-8")
        fsync_path(final)
        checkpoint("simulate: results assembled")
    # replace what the folder held by the new results, metrics.parquet (what marks a results
    # folder) last; every step can be repeated after a crash
    entries = json.loads((final / "ENTRIES.json").read_text(encoding="utf-8"))
    for child in out.iterdir():
        if child.name != _RUN_DIR and child.name not in entries:
            shutil.rmtree(child) if child.is_dir() else child.unlink()
    for name in sorted(entries, key=lambda n: (n == "metrics.parquet", n)):
        entry = final / name
        if not entry.exists():  # moved before a crash
            continue
        target = out / name
        if target.is_dir():
            shutil.rmtree(target)
        os.replace(entry, target)
    fsync_path(out)
    checkpoint("simulate: results in place")
    done = out / f"{_RUN_DIR}-done-{os.getpid()}"
    os.replace(run, done)
    checkpoint("simulate: run closed")
    shutil.rmtree(done)


def _local_jobs(jobs: list[tuple], workers: int) -> Iterator[dict[str, Any]]:
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield _scenario_job(job)
        return
    import multiprocessing
    from concurrent.futures import as_completed

    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold threads
    from mpvbench.simulate.scenario import prepared_grids

    n_proc = min(workers, len(jobs))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    threads = max(1, (cores or 1) // n_proc)
    grids = prepared_grids(job[0] for job in jobs)  # read once here, not once per worker
    with ProcessPoolExecutor(
        max_workers=n_proc, mp_context=ctx, initializer=_worker_init, initargs=(threads, grids)
    ) as pool:
        futures = [pool.submit(_scenario_job, job) for job in jobs]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _worker_init(threads: int, grids: dict) -> None:
    """Start a local worker: its share of the cores, and the grid templates read by the parent.

    Each worker's power-flow kernel would otherwise start one thread per core, so that ``workers``
    processes oversubscribe the machine ``workers``-fold and lose more to contention than the
    threads gain. ``grids`` are the templates of :func:`~mpvbench.simulate.scenario.prepared_grids`.
    """
    import numba

    from mpvbench.simulate.scenario import seed_prepared_grids

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    seed_prepared_grids(grids)


def _dask_jobs(jobs: list[tuple], scheduler: Any) -> Iterator[dict[str, Any]]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError(
            "--scheduler needs dask.distributed: pip install 'mpvbench[dask]'"
        ) from None
    own = not hasattr(scheduler, "submit")
    try:
        client = Client(scheduler, set_as_default=False) if own else scheduler
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler {scheduler!r}: {exc}") from None
    try:
        futures = [
            client.submit(
                _scenario_job, job, key=f"mpvbench-{job[0].scenario_id}-{os.getpid()}", pure=False
            )
            for job in jobs
        ]
        for future in as_completed(futures, loop=client.loop):
            yield future.result()
    finally:
        if own:
            client.close()


def run_study(
    config: StudyConfig | str | os.PathLike[str],
    *,
    store: Any = None,
    out: str | os.PathLike[str] | None = None,
    workers: int = 1,
    scheduler: Any = None,
    outputs: Outputs | None = None,
    overwrite: bool = False,
    resume: bool | None = None,
    progress: bool | Callable[[ScenarioOutput], None] | None = None,
) -> StudyResult:
    """Run every scenario of a study and collect (and optionally write) the results.

    Each scenario's results are committed on their own as soon as it finishes (its part files,
    then an entry in the run's manifest), so an interrupted study resumes where it stopped: run
    it again with the same ``out`` (``resume=None``, the default, resumes whenever the folder
    holds an unfinished run of the same study and store). The results folder appears when every
    scenario has finished; the tables are in scenario order whatever order the scenarios finished
    in, so ``workers``, ``scheduler`` and interruptions do not change a byte of the results.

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
        Number of local worker processes; results are identical to ``workers=1``.
    scheduler : str or distributed.Client, optional
        Address of a Dask distributed scheduler (``"tcp://host:8786"``) or a client: the scenarios
        run on its workers, which need mpvbench installed and ``out`` (and the store) at the same
        path (a shared file system). Overrides ``workers``.
    outputs : {"all", "metrics"}, optional
        Overrides the study's ``outputs``.
    overwrite : bool
        Replace what ``out`` holds (only once the new results are complete).
    resume : bool, optional
        True: ``out`` must hold a run of this study to resume. None: resume when it does.
    progress : bool or callable, optional
        A tqdm bar with ETA over scenarios (default: when stderr is a terminal), or a function
        called with each finished :class:`ScenarioOutput` (without its per-step tables when the
        scenario ran in another process).

    Returns
    -------
    StudyResult

    Raises
    ------
    ConfigError
        Invalid study, unknown grid, a non-empty ``out`` without ``overwrite``, or an ``out``
        holding another study (the message names what differs).
    PowerFlowNotConverged
        A scenario's power flow did not converge (the study stops; the scenarios committed so far
        are kept for a resume only if the run was interrupted, not after such an error).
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
    from mpvbench.simulate.feeder import check_study_configs

    check_study_configs(configs)  # slack, buses, radial feeders, options the grid allows
    opened = _open_store(store)
    identity = _identity_doc(config, opened)
    if out is None:
        with tempfile.TemporaryDirectory(prefix="mpvbench-study-") as tmp:
            result = _run_in(
                config,
                configs,
                store,
                opened,
                Path(tmp) / "results",
                identity,
                workers=workers,
                scheduler=scheduler,
                overwrite=False,
                resume=None,
                progress=progress,
            )
            names = list(TABLE_SCHEMAS) if config.outputs == "all" else ["zones"]
            tables = {name: result.table(name) for name in names}
        return StudyResult(
            config=config,
            scenarios=result.scenarios,
            metrics=result.metrics,
            path=None,
            _tables=tables,
            identity=identity,
            n_computed=result.n_computed,
        )
    return _run_in(
        config,
        configs,
        store,
        opened,
        Path(out),
        identity,
        workers=workers,
        scheduler=scheduler,
        overwrite=overwrite,
        resume=resume,
        progress=progress,
    )


def _run_in(
    config,
    configs,
    store,
    opened,
    out: Path,
    identity,
    *,
    workers,
    scheduler,
    overwrite,
    resume,
    progress,
) -> StudyResult:
    created = not out.exists()
    out.parent.mkdir(parents=True, exist_ok=True)
    run, finished = _prepare_folder(out, identity, overwrite=overwrite, resume=resume)
    if finished:
        logger.info("%s already holds the finished study; nothing to run", out)
        return open_results(out)
    done = set(_read_manifest(run))
    _clean_parts(run, done)
    todo = [c for c in configs if c.scenario_id not in done]
    if done:
        logger.info("resuming %s: %d of %d scenarios already done", out, len(done), len(configs))
    callback = progress if callable(progress) else None
    show_bar = (
        progress if isinstance(progress, bool) else (progress is None and sys.stderr.isatty())
    )
    store_arg = store
    if store_arg is not None and not isinstance(store_arg, (str, os.PathLike)):
        store_arg = str(getattr(store_arg, "path", store_arg))
    parts = str(run / "parts")
    try:
        from tqdm.auto import tqdm

        with tqdm(
            total=len(configs),
            initial=len(configs) - len(todo),
            desc=config.name,
            unit="scenario",
            disable=not show_bar,
        ) as bar:
            if scheduler is not None:
                summaries = _dask_jobs(
                    [(c, store_arg, config.outputs, parts) for c in todo], scheduler
                )
            elif workers <= 1 or len(todo) <= 1:
                summaries = _serial_jobs(todo, opened, config.outputs, run / "parts", callback)
            else:
                summaries = _local_jobs(
                    [(c, store_arg, config.outputs, parts) for c in todo], workers
                )
            by_id = {c.scenario_id: c for c in todo}
            for summary in summaries:
                _append_manifest(run, summary)
                if callback is not None and not summary.get("_called"):
                    cfg = by_id[summary["scenario_id"]]
                    callback(
                        ScenarioOutput(
                            config=cfg,
                            alpha=float(summary["row"]["alpha"]),
                            metrics=summary["metrics"],
                            tables={},
                            grid_json=None,
                            seconds=summary["seconds"],
                        )
                    )
                bar.update(1)
        _assemble(run, out, configs, config, identity)
    except MpvbenchError:
        # a deterministic failure (a power flow without solution, bad data): a resume would
        # fail the same way, so nothing is kept
        if created:
            shutil.rmtree(out, ignore_errors=True)
        else:
            shutil.rmtree(run, ignore_errors=True)
        raise
    result = open_results(out)
    result.n_computed = len(todo)
    return result


def _serial_jobs(
    todo: list[ScenarioConfig], store: Any, outputs: Outputs, parts: Path, callback
) -> Iterator[dict[str, Any]]:
    for cfg in todo:
        output = run_scenario(cfg, store=store, outputs=outputs)
        summary = _write_parts(output, parts, outputs)
        if callback is not None:
            callback(output)
            summary["_called"] = True
        yield summary
