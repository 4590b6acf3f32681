"""A realistic synthetic raw dataset of balcony PV smart-plug logs, with an answer key.

>>> from mpvbench.sample import generate_sample
>>> summary = generate_sample("raw", seed=42)          # doctest: +SKIP
>>> print(summary)                                     # doctest: +SKIP

The folder holds logs of eleven systems at two sites in seven raw formats (MPVBench wide CSV
with Markdown metadata, myStrom JSON lines and CSV, Shelly Gen1 and Gen2, Tasmota MQTT, Home
Assistant history), a ``systems.toml``, a ``README.md`` and ``answer_key.json`` listing every
injected fault, the cases of ordinary recordings (clipping, a polled plug stamped by its
device minute, meters that count generation as negative, counters across gaps and resets:
:mod:`mpvbench.sample._cases`, :mod:`mpvbench.sample._plugs`), the exact accounting of each
file and the true daily energy of each system.
"""

from __future__ import annotations

import importlib
from os import PathLike
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mpvbench.sample._generate import SampleSummary

__all__ = ["generate_sample", "SampleSummary", "ANSWER_KEY"]

#: public name -> module that defines it, imported on first access (with pvlib, scipy)
_LAZY = {
    "ANSWER_KEY": "mpvbench.sample._generate",
    "SampleSummary": "mpvbench.sample._generate",
}


def generate_sample(
    out_dir: str | PathLike,
    *,
    seed: int = 0,
    start: str = "2024-03-25",
    days: int = 14,
    overwrite: bool = False,
) -> SampleSummary:
    """Write the synthetic raw dataset to ``out_dir``.

    Parameters
    ----------
    out_dir : str or path-like
        Folder to write; created if missing. It must be empty unless ``overwrite``.
    seed : int, default 0
        Seed of every random draw (weather, noise, faults, device ids). The same seed gives the
        same bytes in every file; different seeds give different data.
    start : str, default "2024-03-25"
        First local day (Europe/Berlin). The default period contains the DST change of
        2024-03-31.
    days : int, default 14
        Number of local days, 7 to 366.
    overwrite : bool, default False
        Write into a non-empty folder: files of a previous sample listed in its
        ``answer_key.json`` are removed first, anything else is left alone.

    Returns
    -------
    SampleSummary
        The files written [bytes], the systems, the period and the number of faults.

    Raises
    ------
    mpvbench.errors.ConfigError
        The folder is not empty (and ``overwrite`` is false) or an option is invalid.
    """
    from mpvbench.sample._generate import generate

    return generate(out_dir, seed=seed, start=start, days=days, overwrite=overwrite)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mpvbench.sample' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
