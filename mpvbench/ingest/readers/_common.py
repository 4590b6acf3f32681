"""Shared machinery of the readers: gzip-aware line blocks, time zones, device ids, chunks.

Every reader splits its file into blocks of whole physical lines (:func:`iter_line_blocks`), parses a
block vectorised, and hands back a :class:`~mpvbench.ingest._types.Chunk`. Line numbers are physical,
1-based, in the decompressed file (the header is line 1); blank lines (empty, or only ``\\r``) are
skipped and not counted as rows.

The machinery lives in one module per responsibility: ``_lines`` (line blocks), ``_values``
(numbers and stamps), ``_tz`` (time zones and DST), ``_devices`` (systems of rows), ``_frames``
(readings/rejects frames), ``_csv`` and ``_json`` (vectorised block parsers), ``_chunks``
(assembling a Chunk). This module gathers their public names.
"""

from __future__ import annotations

from mpvbench.ingest.readers._chunks import (
    ChunkBuilder,
)
from mpvbench.ingest.readers._csv import (
    drop_header_repeats,
    read_csv_block,
    split_header,
)
from mpvbench.ingest.readers._devices import (
    device_map,
    map_devices,
)
from mpvbench.ingest.readers._frames import (
    combine_reasons,
    empty_readings,
    empty_rejects,
    make_readings,
    make_rejects,
)
from mpvbench.ingest.readers._json import (
    read_json_block,
    struct_field,
)
from mpvbench.ingest.readers._lines import (
    GZIP_MAGIC,
    MAX_LINE_BYTES,
    RAW_PREFIX_BYTES,
    SETTLE_S,
    LineBlock,
    iter_line_blocks,
    open_binary,
    overlong_reason,
    raw_lines,
    read_head,
    text_encoding,
)
from mpvbench.ingest.readers._tz import (
    DstPairing,
    localize,
    localize_rows,
    resolve_tz,
)
from mpvbench.ingest.readers._values import (
    EPOCH_UNITS,
    epoch_to_utc,
    field_of,
    nonfinite_text,
    parse_time_strings,
    to_float,
)

__all__ = [
    "RAW_PREFIX_BYTES",
    "GZIP_MAGIC",
    "MAX_LINE_BYTES",
    "SETTLE_S",
    "overlong_reason",
    "LineBlock",
    "open_binary",
    "read_head",
    "text_encoding",
    "raw_lines",
    "field_of",
    "iter_line_blocks",
    "localize",
    "resolve_tz",
    "device_map",
    "map_devices",
    "make_readings",
    "make_rejects",
    "empty_readings",
    "empty_rejects",
    "to_float",
    "parse_time_strings",
    "nonfinite_text",
    "combine_reasons",
    "split_header",
    "drop_header_repeats",
    "read_csv_block",
    "read_json_block",
    "struct_field",
    "ChunkBuilder",
    "localize_rows",
    "DstPairing",
    "epoch_to_utc",
    "EPOCH_UNITS",
]
