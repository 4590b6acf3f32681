"""Reading a small TOML configuration file safely: a regular file, bounded, UTF-8, not too deep.

>>> doc = read_toml("raw/systems.toml", what="config file")   # doctest: +SKIP

A FIFO, a device (``/dev/zero``), a socket or a folder is refused before anything is read (the
file is opened without blocking and checked with ``fstat``, so a FIFO never hangs the command);
a file larger than ``max_bytes`` is refused after reading at most ``max_bytes + 1`` bytes; a
document nested deeper than :data:`MAX_DEPTH` is refused before ``tomllib`` could exhaust the
recursion limit. Every refusal is a :class:`~mpvbench.errors.ConfigError` naming the file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from mpvbench.errors import ConfigError

__all__ = ["read_toml", "MAX_CONFIG_BYTES", "MAX_DEPTH"]

#: Largest configuration file read [bytes] (a real one is a few kilobytes).
MAX_CONFIG_BYTES = 1 << 20
#: Deepest nesting of tables and arrays accepted (a configuration needs 4).
MAX_DEPTH = 32


def _depth(doc: Any, limit: int) -> int:
    """Nesting depth of a parsed document, counting at most to ``limit + 1``."""
    best = 0
    stack = [(doc, 0)]
    while stack:
        node, d = stack.pop()
        best = max(best, d)
        if best > limit:
            return best
        if isinstance(node, dict):
            stack.extend((v, d + 1) for v in node.values())
        elif isinstance(node, list):
            stack.extend((v, d + 1) for v in node)
    return best


def read_toml(
    path: str | os.PathLike[str], *, what: str = "config file", max_bytes: int = MAX_CONFIG_BYTES
) -> dict[str, Any]:
    """Parse a TOML file after checking that it is a regular file of at most ``max_bytes``.

    Parameters
    ----------
    path : path
        The file.
    what : str
        What the file is, for the messages ("config file", "systems.toml").
    max_bytes : int
        Largest size read [bytes].

    Raises
    ------
    ConfigError
        Missing, not a regular file, too large, not UTF-8, not TOML, or nested too deeply.
    """
    p = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a folder, not a {what}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = (
                "a FIFO"
                if stat.S_ISFIFO(st.st_mode)
                else "a folder"
                if stat.S_ISDIR(st.st_mode)
                else "a device or socket"
            )
            raise ConfigError(f"{p}: is {kind}, not a regular file; a {what} must be a file")
        if st.st_size > max_bytes:
            raise ConfigError(
                f"{p}: {st.st_size} bytes, larger than a {what} can be ({max_bytes} bytes)"
            )
        os.set_blocking(fd, True)
        chunks = []
        size = 0
        while size <= max_bytes:
            block = os.read(fd, min(1 << 16, max_bytes + 1 - size))
            if not block:
                break
            chunks.append(block)
            size += len(block)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > max_bytes:  # it grew while it was read
        raise ConfigError(f"{p}: larger than a {what} can be ({max_bytes} bytes)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{p}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); save it as UTF-8"
        ) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{p}: tables or arrays nested too deeply to be a {what}") from None
    if _depth(doc, MAX_DEPTH) > MAX_DEPTH:
        raise ConfigError(f"{p}: tables or arrays nested more than {MAX_DEPTH} deep; not a {what}")
    return doc
