"""On-disk cache of parsed SimBench grids: read once per machine, not once per process.

Reading a SimBench grid (``simbench.get_simbench_net``: CSV files of the grid and a year of
profiles, then the taps of :func:`~mpvbench.simulate.grids.apply_tap_changer_types` and the column
order of :func:`~mpvbench.simulate.grids.canonical_columns`) takes seconds. The result is kept in
the user's cache folder (``platformdirs.user_cache_dir("mpvbench")``, or ``$MPVBENCH_CACHE_DIR``)
under ``grids/<key>/``:

- ``net.json``: the grid without its profiles, as ``pandapower.to_json`` writes it;
- ``profiles/<table>.parquet``: each table of ``net.profiles`` (a year of 15-minute values;
  Parquet reads it in a fraction of the time JSON needs);
- ``entry.json``: what the entry was made from and the sha256 of every file above.

The key is the sha256 of the grid's source (its SimBench code), the versions of pandapower,
simbench and mpvbench, and this module's format number, so a new version of any of them makes a
new entry. Nothing is unpickled: an entry is read only when ``entry.json`` names the same source
and versions and every file has its recorded sha256, and ``net.json`` goes through the same
module check as a user's grid file (:func:`~mpvbench.simulate.grids.check_grid_file`). A damaged
or foreign entry is removed with a warning and built again. An entry is written in a temporary
folder and renamed into place, so a killed process leaves no half-written entry, and two
processes that build the same grid at once both succeed (the first rename wins). When the cache
folder cannot be written, the grid is built in memory and a warning says so.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # pragma: no cover
    from pandapower.auxiliary import pandapowerNet

#: layout of an entry; bump it when what is stored changes
FORMAT = 1
ENTRY = "entry.json"
NET = "net.json"
PROFILES = "profiles"


def cache_dir() -> Path:
    """The folder of the grid cache: ``$MPVBENCH_CACHE_DIR/grids``, else the user cache's."""
    configured = os.environ.get("MPVBENCH_CACHE_DIR")
    if configured:
        return Path(configured) / "grids"
    import platformdirs

    return Path(platformdirs.user_cache_dir("mpvbench", appauthor=False)) / "grids"


def _versions() -> dict[str, Any]:
    from importlib.metadata import version

    from mpvbench import __version__

    return {
        "format": FORMAT,
        "mpvbench": __version__,
        "pandapower": version("pandapower"),
        "simbench": version("simbench"),
    }


def entry_key(source: Mapping[str, Any]) -> str:
    """The folder name of the entry of ``source`` (e.g. ``{"simbench": code}``) [hex]."""
    text = json.dumps({"source": dict(source), **_versions()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def cached_net(source: Mapping[str, Any], build: Callable[[], pandapowerNet]) -> pandapowerNet:
    """The grid of ``source`` from the cache, else ``build()`` and store it.

    Parameters
    ----------
    source : mapping
        What identifies the grid, JSON-serialisable (``{"simbench": "1-LV-rural1--2-sw"}``).
    build : callable
        Makes the grid when the cache has no valid entry.

    Returns
    -------
    pandapowerNet
        The grid; every table equal to what ``build()`` returns, ``net.profiles`` included.
    """
    folder = cache_dir() / entry_key(source)
    net = read_entry(folder, source)
    if net is not None:
        log.debug("grid %s read from the cache %s", dict(source), folder)
        return net
    net = build()
    write_entry(folder, source, net)
    return net


def read_entry(folder: Path, source: Mapping[str, Any]) -> pandapowerNet | None:
    """The grid stored in ``folder``; None when there is none or it is damaged or foreign (then
    it is removed, with a warning)."""
    if not (folder / ENTRY).is_file():
        return None
    try:
        return _read(folder, source)
    except Exception as exc:  # noqa: BLE001 - any unreadable entry is rebuilt, never trusted
        log.warning("grid cache entry %s is not usable (%s); building it again", folder, exc)
        shutil.rmtree(folder, ignore_errors=True)
        return None


def _read(folder: Path, source: Mapping[str, Any]) -> pandapowerNet:
    import pandapower
    import pyarrow.parquet as pq

    from mpvbench.simulate.grids import check_grid_file

    entry = json.loads((folder / ENTRY).read_text(encoding="utf-8"))
    expected = {"source": dict(source), **_versions()}
    made_from = {k: entry.get(k) for k in expected}
    if made_from != expected:
        raise ValueError(f"made from {made_from}, not {expected}")
    files = entry["files"]
    if NET not in files:
        raise ValueError(f"no {NET} listed")
    for rel, digest in files.items():
        path = folder / rel
        if path.parent != folder and path.parent != folder / PROFILES:
            raise ValueError(f"unexpected file {rel!r}")
        if _sha256(path) != digest:
            raise ValueError(f"{rel}: sha256 differs from the recorded one")
    net = pandapower.from_json_string(check_grid_file(folder / NET))
    _restore_nan_cells(net, entry.get("nan_cells", {}))
    profiles = {}
    for rel in files:
        if rel.startswith(f"{PROFILES}/"):
            profiles[Path(rel).stem] = pq.read_table(folder / rel).to_pandas()
    if profiles:
        net["profiles"] = profiles
    return net  # in the column order it was stored in (canonical_columns)


def _object_nan_cells(net: pandapowerNet) -> dict[str, dict[str, list[int]]]:
    """Row positions of NaN in the object columns of every table (pandapower's JSON writes NaN
    and None alike as null, which reads back as None)."""
    import pandas as pd

    cells: dict[str, dict[str, list[int]]] = {}
    for key, df in net.items():
        if isinstance(df, pd.DataFrame) and len(df):
            for i, col in enumerate(df.columns):
                if df.dtypes.iloc[i] is not _object_dtype():
                    continue
                values = df.iloc[:, i]
                rows = [j for j, v in enumerate(values) if isinstance(v, float) and v != v]
                if rows:
                    cells.setdefault(str(key), {})[str(col)] = rows
    return cells


def _restore_nan_cells(net: pandapowerNet, cells: dict[str, dict[str, list[int]]]) -> None:
    import numpy as np

    for key, columns in cells.items():
        df = net[key]
        for col, rows in columns.items():
            j = list(map(str, df.columns)).index(col)
            values = df.iloc[:, j].to_numpy(dtype=object, copy=True)
            values[rows] = np.nan
            df.isetitem(j, values)


def _object_dtype():
    import numpy as np

    return np.dtype(object)


def net_difference(a: pandapowerNet, b: pandapowerNet) -> str | None:
    """The first difference between two grids (every table, ``profiles`` included, None and NaN
    told apart, column order and dtypes included); None when they are identical."""
    import pandas as pd

    def frame_difference(x: pd.DataFrame, y: pd.DataFrame) -> str | None:
        try:
            pd.testing.assert_frame_equal(x, y, check_exact=True)
        except AssertionError as exc:
            return str(exc).splitlines()[0] if str(exc) else "differs"
        for i, col in enumerate(x.columns):
            if x.dtypes.iloc[i] is _object_dtype():
                nones = [v is None for v in x.iloc[:, i]], [v is None for v in y.iloc[:, i]]
                if nones[0] != nones[1]:
                    return f"column {col!r}: None where the other has NaN"
        return None

    if list(a.keys()) != list(b.keys()):
        return f"keys {list(a.keys())} != {list(b.keys())}"
    for key, value in a.items():
        other = b[key]
        if isinstance(value, pd.DataFrame):
            found = frame_difference(value, other)
        elif key == "profiles" and isinstance(value, dict):
            if list(value) != list(other):
                found = f"tables {list(value)} != {list(other)}"
            else:
                found = next(
                    (d for d in (frame_difference(value[k], other[k]) for k in value) if d), None
                )
        else:
            found = None if repr(value) == repr(other) else "differs"
        if found:
            return f"{key}: {found}"
    return None


def write_entry(folder: Path, source: Mapping[str, Any], net: pandapowerNet) -> None:
    """Store ``net`` as the entry ``folder`` (atomically); a failure is a warning, not an error."""
    import copy

    import pandapower
    import pyarrow as pa
    import pyarrow.parquet as pq

    tmp = None
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=folder.parent))
        (tmp / PROFILES).mkdir()
        bare = copy.copy(net)
        profiles = net.get("profiles") if isinstance(net.get("profiles"), dict) else None
        if profiles is not None:
            bare["profiles"] = {}  # stored as Parquet; the key keeps its place in the net
        (tmp / NET).write_text(pandapower.to_json(bare), encoding="utf-8")
        files = {NET: _sha256(tmp / NET)}
        for name, frame in (profiles or {}).items():
            rel = f"{PROFILES}/{name}.parquet"
            pq.write_table(pa.Table.from_pandas(frame), tmp / rel)
            files[rel] = _sha256(tmp / rel)
        entry = {
            "source": dict(source),
            **_versions(),
            "files": files,
            "nan_cells": _object_nan_cells(bare),
        }
        (tmp / ENTRY).write_text(json.dumps(entry, indent=1, sort_keys=True), encoding="utf-8")
        difference = net_difference(net, _read(tmp, source))
        if difference:  # pandapower's JSON could not carry this grid exactly
            raise ValueError(f"it does not read back as it was: {difference}")
        try:
            os.replace(tmp, folder)  # a folder another process put there first is kept
        except OSError:
            if not (folder / ENTRY).is_file():
                raise
        else:
            tmp = None
            log.info("grid %s cached in %s", dict(source), folder)
    except Exception as exc:  # noqa: BLE001 - the cache is an optimisation; say why it is off
        log.warning(
            "grid %s not cached in %s (%s: %s); it is read again in the next process",
            dict(source),
            folder.parent,
            type(exc).__name__,
            exc,
        )
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
