"""One reader per raw source format, keyed by format name.

A reader is ``read_<name>(path, ctx) -> Iterator[Chunk]`` (see :mod:`mpvbench.ingest._types`).
The formats are described in ``docs/formats.md``.
"""

from __future__ import annotations

from mpvbench.ingest._types import Reader
from mpvbench.ingest.readers.generic_csv import read_generic_csv, read_shelly_em_csv
from mpvbench.ingest.readers.homeassistant import read_homeassistant
from mpvbench.ingest.readers.mpvbench_release import read_mpvbench
from mpvbench.ingest.readers.mystrom import read_mystrom_csv, read_mystrom_json
from mpvbench.ingest.readers.shelly import read_shelly_gen1, read_shelly_gen2
from mpvbench.ingest.readers.tasmota import read_tasmota

__all__ = [
    "READERS",
    "read_mpvbench",
    "read_mystrom_json",
    "read_mystrom_csv",
    "read_shelly_gen1",
    "read_shelly_gen2",
    "read_tasmota",
    "read_homeassistant",
    "read_generic_csv",
    "read_shelly_em_csv",
]

#: Reader of each data format name (metadata kinds are parsed by mpvbench.ingest.metadata and
#: mpvbench.ingest.systems_toml instead).
READERS: dict[str, Reader] = {
    "mpvbench": read_mpvbench,
    "mystrom-json": read_mystrom_json,
    "mystrom-csv": read_mystrom_csv,
    "shelly-gen1": read_shelly_gen1,
    "shelly-gen2": read_shelly_gen2,
    "tasmota": read_tasmota,
    "homeassistant": read_homeassistant,
    "generic-csv": read_generic_csv,
    "shelly-em-csv": read_shelly_em_csv,
}
