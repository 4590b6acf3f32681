"""Format detection: which reader (or metadata parser) a raw file is for.

:func:`detect_format` looks at the file name and sniffs the first few KB of the (gzip-decompressed)
content; it never reads the whole file. ``generic-csv`` is never detected: a system's systems.toml
entry must say ``format = "generic-csv"``.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

from mpvbench.ingest.readers._common import open_binary, read_head
from mpvbench.ingest.readers._csv import base_column

__all__ = [
    "detect_format",
    "explain_format",
    "resolve_format",
    "head_devices",
    "FORMATS",
    "METADATA_FORMATS",
    "SNIFF_BYTES",
]

#: Data formats with a reader (see mpvbench.ingest.readers.READERS).
FORMATS = (
    "mpvbench",
    "mystrom-json",
    "mystrom-csv",
    "shelly-gen1",
    "shelly-gen2",
    "tasmota",
    "homeassistant",
    "generic-csv",
    "shelly-em-csv",
)
#: Metadata kinds handled by mpvbench.ingest.metadata / mpvbench.ingest.systems_toml.
METADATA_FORMATS = ("mpvbench-metadata", "systems-toml")
#: How much of a file is sniffed [bytes].
SNIFF_BYTES = 16384

_MPV_DATA = re.compile(r"^(p_watt|t_celsius)[^/]*\.csv$", re.IGNORECASE)
_MPV_META = re.compile(r"^\d\d[a-z]?_[a-z0-9_]*metadata\.md$", re.IGNORECASE)
_TOPIC_LINE = re.compile(rb"^\S*tele/\S+\s+\S")
_CONSOLE_LINE = re.compile(rb"^\d\d:\d\d:\d\d(?:\.\d+)?\s+MQT:\s+\S*(?:tele|stat)/\S+ = \{")
_SHELLY_TOPIC = re.compile(rb"^\S+/(?:events/rpc|status/(?:switch|pm1|em1?):\d+)\s+\{")
_TIME_KEYS = ("ts", "timestamp", "time")


def _json_kind(obj: dict) -> str | None:
    sns = obj.get("StatusSNS")
    if "ENERGY" in obj or (isinstance(sns, dict) and "ENERGY" in sns):
        return "tasmota"
    if isinstance(obj.get("meters"), list):
        return "shelly-gen1"
    status = obj.get("result") if isinstance(obj.get("result"), dict) else obj
    if "apower" in status or "aenergy" in status:
        return "shelly-gen2"
    if isinstance(obj.get("method"), str) and obj["method"].startswith("Notify"):
        return "shelly-gen2"
    if any(k.split(":")[0] in ("switch", "pm1", "em", "em1") and ":" in k for k in status):
        return "shelly-gen2"
    if "power" in obj and any(k in obj for k in _TIME_KEYS):
        return "mystrom-json"
    return None


def _csv_kind(header: str) -> str | None:
    try:
        fields = next(csv.reader([header]))
    except (csv.Error, StopIteration):
        return None
    names = {base_column(f).lower() for f in fields}
    if {"date/time utc", "active energy wh"} <= names:
        return "shelly-em-csv"
    if {"entity_id", "state", "last_changed"} <= names:
        return "homeassistant"
    if "power" in names and names & set(_TIME_KEYS) and names & {"ws", "relay", "temperature"}:
        return "mystrom-csv"
    return None


def detect_format(path: Path) -> str | None:
    """Name of the format of ``path``, or None when it is not a supported source.

    Parameters
    ----------
    path : pathlib.Path
        A raw file (plain or gzip; gzip is recognised by its magic bytes).

    Returns
    -------
    str or None
        One of :data:`FORMATS` (except ``generic-csv``) or :data:`METADATA_FORMATS`; None for
        other files (README.md, LICENSE, answer_key.json, images ...). See
        :func:`explain_format` for the reason of a None.
    """
    return explain_format(path)[0]


#: Byte-order marks of encodings the readers do not read (they read UTF-8, and UTF-16 with a
#: byte-order mark, which :func:`~mpvbench.ingest.readers._lines.open_binary` decodes).
_FOREIGN_BOMS = {
    b"\xff\xfe\x00\x00": "UTF-32 LE",
    b"\x00\x00\xfe\xff": "UTF-32 BE",
}
#: The first line PowerShell 5.1's ``Export-Csv`` writes before the header (without
#: ``-NoTypeInformation``): ``#TYPE System.Management.Automation.PSCustomObject``.
PS_TYPE_LINE = b"#TYPE "


def explain_format(path: Path) -> tuple[str | None, str | None]:
    """Format of ``path`` as :func:`detect_format`, and why it is None.

    Never raises for a file's content or name: an unreadable file, a file name that is not
    UTF-8, UTF-16/UTF-32 text, NUL bytes in the first KB (binary), JSON nested too deeply on the
    first lines, or content of no known format each give ``(None, reason)``.

    Returns
    -------
    fmt : str or None
    reason : str or None
        One line saying why the file is not read (None when ``fmt`` is not None).
    """
    path = Path(path)
    try:
        path.name.encode("utf-8")
    except UnicodeEncodeError:
        shown = path.name.encode("utf-8", errors="surrogateescape").decode("utf-8", "replace")
        return None, f"file name is not valid UTF-8 ({shown!r}): rename the file"
    name = path.name[:-3] if path.name.lower().endswith(".gz") else path.name
    if name.lower() == "systems.toml":
        return "systems-toml", None
    if _MPV_META.match(name):
        return "mpvbench-metadata", None
    try:
        head = _read_head_strict(path)
    except (OSError, EOFError) as exc:
        return None, f"cannot read: {exc}"
    if not head:
        return None, "empty file"
    for bom, enc in _FOREIGN_BOMS.items():
        if head.startswith(bom):
            return None, f"{enc} text (byte-order mark): save the file as UTF-8"
    if b"\x00" in head[:1024]:
        k = head[:1024]
        half = max(1, len(k) // 2)
        if max(k[1::2].count(0), k[0::2].count(0)) > 0.4 * half:
            return None, (
                "UTF-16 text without byte-order mark (NUL bytes): save it as UTF-8 or as "
                "UTF-16 with a byte-order mark"
            )
        return None, "binary content (NUL bytes in the first KB), not a text log"
    try:
        fmt = _sniff(name, head)
    except RecursionError:
        return None, "JSON nested too deeply in the first lines"
    if fmt is None:
        return None, "not a supported format (no known header, JSON fields or MQTT topics)"
    return fmt, None


def _read_head_strict(path: Path) -> bytes:
    with open_binary(path) as fh:
        return fh.read(SNIFF_BYTES)


def _sniff(name: str, head: bytes) -> str | None:
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:]
    lines = [ln.strip() for ln in head.split(b"\n")]
    if len(head) == SNIFF_BYTES and len(lines) > 1:
        lines = lines[:-1]  # the last line may be cut
    lines = [ln for ln in lines if ln]
    if lines and lines[0].startswith(PS_TYPE_LINE):
        lines = lines[1:]  # PowerShell's type line before a CSV header
    if not lines:
        return None
    first = lines[0].decode("utf-8", errors="replace")
    if _MPV_DATA.match(name) and first.lower().replace('"', "").startswith("time,"):
        return "mpvbench"
    votes: dict[str, int] = {}
    for raw in lines[:50]:
        if raw.startswith(b"{"):
            try:
                obj = json.loads(raw)
            except ValueError:
                continue
            kind = _json_kind(obj) if isinstance(obj, dict) else None
        elif _TOPIC_LINE.match(raw) or _CONSOLE_LINE.match(raw):
            kind = "tasmota"
        elif _SHELLY_TOPIC.match(raw):
            kind = "shelly-gen2"
        else:
            continue
        if kind:
            votes[kind] = votes.get(kind, 0) + 1
    if votes:
        return max(sorted(votes), key=lambda k: votes[k])
    if lines[0].startswith((b"{", b"[")):
        return None
    return _csv_kind(first)


def head_devices(path: Path, n_lines: int = 50) -> list[str]:
    """Device ids named by the first lines of a file (Shelly ``src``/``mac``, MQTT topics,
    myStrom ``mac``), for matching a file to a system by ``device_ids`` before reading it."""
    from mpvbench.ingest.readers.tasmota import _device_of

    head = read_head(path, SNIFF_BYTES)
    found: list[str] = []
    for raw in head.split(b"\n")[:n_lines]:
        raw = raw.strip()
        obj = None
        if raw.startswith(b"{"):
            try:
                obj = json.loads(raw)
            except (ValueError, RecursionError):
                continue
        else:
            topic, _, payload = raw.partition(b" ")
            t = topic.decode("utf-8", errors="replace")
            if "/" in t:
                if "/tele/" in f"/{t}" or "/stat/" in f"/{t}":
                    dev = _device_of(t)
                else:
                    dev = t.split("/events/rpc")[0].split("/status/")[0].split("/")[0]
                if dev:
                    found.append(dev)
            continue
        if isinstance(obj, dict):
            for key in ("src", "mac"):
                if isinstance(obj.get(key), str):
                    found.append(obj[key])
    return list(dict.fromkeys(found))


def resolve_format(
    path: Path, rel: str, systems_config, detected: str | None
) -> tuple[str | None, str | None, str | None]:
    """The reader for a file, honouring ``format = ...`` of the system it belongs to.

    The system is found as the pipeline will find it: a ``files`` pattern, the folder convention
    ``<system_id>/...``, or else the ``device_ids`` of the devices named by the file's first lines
    (:func:`head_devices`). If that system's entry sets ``format``, it forces the reader, whatever
    was detected (metadata files keep their kind).

    Parameters
    ----------
    path : pathlib.Path
        The file.
    rel : str
        Its path relative to the folder of ``systems.toml`` (POSIX form).
    systems_config : SystemsConfig or None
    detected : str or None
        Result of :func:`detect_format`.

    Returns
    -------
    fmt : str or None
        The format to read the file with (None: not a data file).
    system_id : str or None
        The system whose ``format`` decided, else None.
    note : str or None
        What was decided, for the file's report, e.g.
        ``format 'generic-csv' from systems.toml [systems.garage] (matched by files pattern;
        detected: mystrom-csv)``; None when nothing was forced.
    """
    if systems_config is None or detected in METADATA_FORMATS:
        return detected, None, None
    sid, how = systems_config.system_of_file(rel)
    if sid is None:
        for dev in head_devices(path):
            sid = systems_config.device_map.get(dev.strip().lower())
            if sid is not None:
                how = f"device id {dev!r}"
                break
    forced = systems_config.format_of(sid)
    if forced is None:
        return detected, None, None
    note = f"format {forced!r} from systems.toml [systems.{sid}] (matched by {how}"
    note += f"; detected: {detected})" if detected and detected != forced else ")"
    return forced, sid, note
