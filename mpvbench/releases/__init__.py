"""MPVBench dataset releases: manifests, download, provenance, diff between stores, export.

>>> from mpvbench.releases import download, load_releases, match_release
>>> [r.id for r in load_releases()][:2]
['mpvbench-2024-08-01', 'mpvbench-2024-09-02']
>>> report = download("mpvbench-data", release="2024-08-01")       # doctest: +SKIP
>>> match_release({"data/p_watt.csv": "64748e82b10016516a14999274395c862ff377b3c7445854a6e2d75e11ebbccd"})
'mpvbench-2024-08-01'
"""

from __future__ import annotations

from typing import Any

from mpvbench.releases._manifest import (
    DEFAULT_URL,
    REPOSITORY,
    Release,
    ReleaseFile,
    complete_release,
    get_release,
    load_releases,
    read_manifest,
    sha256_file,
    write_manifest,
)

__all__ = [
    "DEFAULT_URL",
    "REPOSITORY",
    "RELEASES",
    "Release",
    "ReleaseFile",
    "FileMatch",
    "ReleaseMatch",
    "DownloadReport",
    "FileResult",
    "StoreDiff",
    "complete_release",
    "get_release",
    "load_releases",
    "read_manifest",
    "write_manifest",
    "sha256_file",
    "identify_release",
    "match_release",
    "match_files",
    "releases_table",
    "provenance",
    "download",
    "diff_stores",
    "export_datapackage",
]

_LAZY = {
    "RELEASES": "mpvbench.releases._match",
    "FileMatch": "mpvbench.releases._match",
    "ReleaseMatch": "mpvbench.releases._match",
    "identify_release": "mpvbench.releases._match",
    "match_files": "mpvbench.releases._match",
    "match_release": "mpvbench.releases._match",
    "provenance": "mpvbench.releases._match",
    "releases_table": "mpvbench.releases._match",
    "download": "mpvbench.releases._download",
    "DownloadReport": "mpvbench.releases._download",
    "FileResult": "mpvbench.releases._download",
    "diff_stores": "mpvbench.releases._diff",
    "StoreDiff": "mpvbench.releases._diff",
    "export_datapackage": "mpvbench.releases._export",
}


def __getattr__(name: str) -> Any:
    # matching, download, diff and export pull in pyarrow, urllib, duckdb and pandas: first use
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mpvbench.releases' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
