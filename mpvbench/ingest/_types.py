"""What a reader hands to the ingest pipeline."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd


@dataclass
class ReadContext:
    """What a reader needs to know beyond the file itself.

    Attributes
    ----------
    system_id : str or None
        System the file belongs to (from ``systems.toml`` or the ``raw/<system_id>/`` folder
        convention). ``None`` for sources that name their systems themselves (MPVBench release).
    tz : str or None
        IANA zone or fixed offset of naive/local stamps, from ``--tz`` or the system's metadata.
    options : mapping
        Reader options from the system's ``systems.toml`` entry (for example the generic CSV's
        column mapping).
    chunk_rows : int
        Preferred number of raw rows per chunk.
    """

    system_id: str | None = None
    tz: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    chunk_rows: int = 1_000_000
    systems: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


@dataclass
class Chunk:
    """A slice of parsed rows of one raw file.

    Attributes
    ----------
    readings : pandas.DataFrame
        Columns ``mpvbench._schema.READER_COLUMNS``: ``system_id`` (str, or a categorical of
        str), ``ts`` (datetime64, UTC), ``p_w``, ``e_wh``, ``temp_c``, ``interval_s`` (float64,
        NaN where absent), ``source_row`` (int64, 1-based line number of the raw file); and,
        from readers of polled devices, ``n_samples`` (float64, NaN for one raw row; the store
        holds null where a reader gives none).
    rejects : pandas.DataFrame
        Columns ``source_row`` (int64), ``raw`` (str, the raw text of the row), ``reason`` (str,
        naming the field), ``system_id`` (str or None).
    rows_read : int
        Raw rows this chunk accounts for: ``rows_read == len(readings) + len(rejects)`` unless the
        reader documents otherwise (wide files count one row per line and system).
    rows_joined : int
        Raw rows accepted without a reading of their own, because their values were joined onto
        readings of another file (the MPVBench ``t_celsius`` cells). Accounting per chunk:
        ``rows_read == len(readings) + rows_joined + rows_combined + len(rejects) +
        rows_skipped``.
    rows_skipped : int
        Raw rows that the reader recognises as not-data and skips by a documented rule (a
        Tasmota ``STATE`` or ``LWT`` message, a Shelly event without power): counted, not
        quarantined as faults.
    rows_held : int
        Lines held back because the file may still be being written (see ``docs/formats.md``,
        "Files still being written"): an unterminated last line, or the samples of a polled
        device's last interval. Not read, not part of ``rows_read``; the file must be read again
        once it is complete.
    rows_combined : int
        Raw rows accepted as further samples of one device interval, combined into the reading
        of the interval's first row (see :mod:`mpvbench.ingest.readers._polled`).
    device : DeviceStamps or None
        Set by readers of polled devices, consumed by
        :func:`~mpvbench.ingest.readers._polled.combine_samples`: what each reading's stamp
        says about its device interval. None in the chunks handed to the pipeline.
    """

    readings: pd.DataFrame
    rejects: pd.DataFrame
    rows_read: int
    rows_joined: int = 0
    rows_skipped: int = 0
    rows_held: int = 0
    rows_combined: int = 0
    device: Any = None


Reader = Callable[[Path, ReadContext], Iterator[Chunk]]
