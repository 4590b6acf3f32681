"""Line blocks: gzip-aware streaming of whole physical lines, line length cap, growing files.

Every reader, the format detection and the raw text of rejected rows open files through
:func:`open_binary`: gzip is decompressed (recognised by its magic bytes) and UTF-16 text with a
byte-order mark is decoded to UTF-8, so all of them see the same lines, numbered alike.
"""

from __future__ import annotations

import codecs
import gzip
import io
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from mpvbench.errors import IngestError

GZIP_MAGIC = b"\x1f\x8b"
_BLOCK_MIN_BYTES = 1 << 16
_BLOCK_MAX_BYTES = 1 << 28
#: Longest line a reader parses [bytes]. A longer line is a reject (its raw text truncated to
#: :data:`RAW_PREFIX_BYTES`, its length in the reason); it is never held in memory whole.
MAX_LINE_BYTES = 1 << 20
#: Bytes of an overlong line kept as its raw text in quarantine.
RAW_PREFIX_BYTES = 200
#: A plain file modified less than this long ago may still be being written [s]: its
#: unterminated last line is held back (``Chunk.rows_held``) rather than read.
SETTLE_S = 60.0


#: Byte-order marks of UTF-16 text, which is decoded and read as UTF-8 (Windows PowerShell 5.1's
#: ``Out-File`` and ``>`` write UTF-16 LE with a mark). UTF-32 marks are checked first.
UTF16_BOMS = {b"\xff\xfe": "utf-16-le", b"\xfe\xff": "utf-16-be"}
_UTF32_BOMS = (b"\xff\xfe\x00\x00", b"\x00\x00\xfe\xff")


class _Utf16AsUtf8(io.RawIOBase):
    """A binary stream of UTF-16 text (after its byte-order mark) as UTF-8 bytes, decoded in
    bounded pieces. The mark becomes the UTF-8 mark (which the readers drop); line numbers are
    unchanged. Undecodable code units (a lone surrogate, an odd last byte) become U+FFFD."""

    def __init__(self, raw: io.BufferedIOBase, encoding: str):
        self._raw = raw
        self._decoder = codecs.getincrementaldecoder(encoding)(errors="replace")
        self._buffer = b"\xef\xbb\xbf"
        self._eof = False

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        while not self._buffer and not self._eof:
            piece = self._raw.read(1 << 20)
            self._eof = not piece
            self._buffer = self._decoder.decode(piece, final=self._eof).encode("utf-8")
        n = min(len(b), len(self._buffer))
        b[:n] = self._buffer[:n]
        self._buffer = self._buffer[n:]
        return n

    def close(self) -> None:
        self._raw.close()
        super().close()


def text_encoding(path: Path) -> str | None:
    """``"UTF-16 LE"`` or ``"UTF-16 BE"`` for a file (or gzip stream) of UTF-16 text with a
    byte-order mark, which the readers decode; None otherwise."""
    with _open_raw(path) as fh:
        head = fh.read(4)
    if head.startswith(_UTF32_BOMS):
        return None
    enc = UTF16_BOMS.get(head[:2])
    return enc.upper().replace("UTF-16-", "UTF-16 ") if enc else None


def _open_raw(path: Path) -> io.BufferedIOBase:
    path = Path(path)
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == GZIP_MAGIC:
        return gzip.open(path, "rb")  # type: ignore[return-value]
    return open(path, "rb")


def open_binary(path: Path) -> io.BufferedIOBase:
    """Open ``path`` for binary reading, decompressing gzip (detected by its magic bytes) and
    decoding UTF-16 text with a byte-order mark to UTF-8 (:data:`UTF16_BOMS`)."""
    fh = _open_raw(path)
    head = fh.peek(4)[:4] if hasattr(fh, "peek") else b""
    enc = None if head.startswith(_UTF32_BOMS) else UTF16_BOMS.get(head[:2])
    if enc is None:
        return fh
    fh.read(2)  # the mark
    return io.BufferedReader(_Utf16AsUtf8(fh, enc), buffer_size=1 << 16)


def raw_lines(path: Path, rows: set[int] | Sequence[int]) -> dict[int, str]:
    """Raw text of the given 1-based physical lines, numbered exactly as the readers number them.

    Only ``\n`` ends a line (a stray ``\r`` inside a line is part of it; a ``\r`` before the
    ``\n`` is removed), a leading UTF-8 byte-order mark is dropped, bad UTF-8 bytes become
    U+FFFD, and a line longer than :data:`MAX_LINE_BYTES` is given truncated to
    :data:`RAW_PREFIX_BYTES`. Reads the file in bounded pieces (gzip decompressed as a stream).
    Python's text-mode line iteration, by contrast, also ends lines at a lone ``\r``, which
    shifts every later line number.
    """
    wanted = set(int(r) for r in rows)
    found: dict[int, str] = {}
    if not wanted:
        return found
    last = max(wanted)
    number = 1
    line = bytearray()
    first = True
    try:
        with open_binary(path) as fh:
            while number <= last:
                piece = fh.read(1 << 20)
                if first and piece.startswith(b"\xef\xbb\xbf"):
                    piece = piece[3:]
                first = False
                if not piece:
                    if line and number in wanted:
                        found[number] = bytes(line).rstrip(b"\r").decode("utf-8", "replace")
                    break
                start = 0
                while True:
                    k = piece.find(b"\n", start)
                    part = piece[start:] if k < 0 else piece[start:k]
                    if number in wanted and len(line) <= MAX_LINE_BYTES:
                        line += part[: MAX_LINE_BYTES + 1 - len(line)]
                    if k < 0:
                        break
                    if number in wanted:
                        text = bytes(line)
                        if len(text) > MAX_LINE_BYTES:
                            text = text[:RAW_PREFIX_BYTES]
                        found[number] = text.rstrip(b"\r").decode("utf-8", "replace")
                    line = bytearray()
                    number += 1
                    start = k + 1
                    if number > last:
                        break
    except (OSError, EOFError):
        pass
    return found


def read_head(path: Path, n_bytes: int = 8192) -> bytes:
    """First ``n_bytes`` of the (decompressed) file; b"" if a gzip stream is damaged early."""
    try:
        with open_binary(path) as fh:
            return fh.read(n_bytes)
    except (OSError, EOFError):
        return b""


class LineBlock:
    """Consecutive physical lines of a file, blank lines removed.

    Attributes
    ----------
    data : bytes
        The non-blank lines, each terminated by ``\\n`` (``\\r`` removed), ready for a parser.
    line_no : numpy.ndarray
        Physical 1-based line number of each line in ``data`` (int64).
    starts, ends : numpy.ndarray
        Byte offsets of each line in ``data`` (``ends`` exclusive, without the ``\\n``); computed
        on first use.
    """

    def __init__(
        self,
        data: bytes,
        line_no: np.ndarray,
        starts: np.ndarray | None = None,
        ends: np.ndarray | None = None,
    ):
        self.data = data
        self.line_no = line_no
        self._starts = starts
        self._ends = ends
        #: Lines longer than MAX_LINE_BYTES met before this block: (line number, raw prefix,
        #: length in bytes). Not in ``data``; readers report them as rejects.
        self.overlong: list[tuple[int, str, int]] = []
        #: Unterminated last lines held back (0 or 1), see SETTLE_S.
        self.held = 0

    def _offsets(self) -> None:
        arr = np.frombuffer(self.data, dtype=np.uint8)
        nl = np.flatnonzero(arr == 10).astype(np.int64)
        starts = np.empty(len(nl), dtype=np.int64)
        if len(nl):
            starts[0] = 0
            starts[1:] = nl[:-1] + 1
        self._starts, self._ends = starts, nl

    @property
    def starts(self) -> np.ndarray:
        if self._starts is None:
            self._offsets()
        return self._starts  # type: ignore[return-value]

    @property
    def ends(self) -> np.ndarray:
        if self._ends is None:
            self._offsets()
        return self._ends  # type: ignore[return-value]

    def __len__(self) -> int:
        return len(self.line_no)

    def text(self, i: int) -> str:
        """Raw text of line ``i`` of the block (decoded as UTF-8, bad bytes replaced)."""
        return self.data[self.starts[i] : self.ends[i]].decode("utf-8", errors="replace")

    def texts(self, idx: Sequence[int] | np.ndarray) -> list[str]:
        """Raw texts of several lines of the block."""
        return [self.text(int(i)) for i in idx]

    def subset(self, idx: np.ndarray) -> LineBlock:
        """A new block with only the lines ``idx`` (positions into this block)."""
        idx = np.asarray(idx, dtype=np.int64)
        parts = [self.data[self.starts[i] : self.ends[i]] for i in idx]
        data = b"\n".join(parts) + (b"\n" if parts else b"")
        lengths = self.ends[idx] - self.starts[idx]
        starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64)
        return LineBlock(data, self.line_no[idx], starts, starts + lengths)


def _split_block(buf: bytes, first_line: int) -> tuple[LineBlock, int]:
    """Split a buffer of complete lines (each ending with ``\\n``) into a :class:`LineBlock`;
    also return the number of physical lines in the buffer."""
    arr = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(arr == 10).astype(np.int64, copy=False)
    starts = np.empty(len(nl), dtype=np.int64)
    if len(nl):
        starts[0] = 0
        np.add(nl[:-1], 1, out=starts[1:])
    ends = nl
    line_no = np.arange(first_line, first_line + len(nl), dtype=np.int64)
    if b"\r" in buf:
        has_cr = np.zeros(len(nl), dtype=bool)
        nonempty = ends > starts
        has_cr[nonempty] = arr[ends[nonempty] - 1] == 13
        ends[has_cr] -= 1
    else:  # no carriage return anywhere: nothing to look up per line
        has_cr = np.zeros(0, dtype=bool)
    keep = ends > starts
    if keep.all() and not has_cr.any():
        return LineBlock(buf, line_no, starts, ends), len(nl)
    idx = np.flatnonzero(keep)
    block = LineBlock(buf, line_no, starts, ends)
    if has_cr.any():
        # Rebuild so that every line ends with a bare "\n".
        return block.subset(idx), len(nl)
    if len(idx) == len(nl):
        return block, len(nl)
    return block.subset(idx), len(nl)


def may_grow(path: Path) -> bool:
    """True for a plain (not gzip) file modified less than SETTLE_S ago."""
    try:
        with open(path, "rb") as fh:
            if fh.read(2) == GZIP_MAGIC:
                return False
        return (time.time() - Path(path).stat().st_mtime) < SETTLE_S
    except OSError:
        return False


def overlong_reason(length: int) -> str:
    """Reject reason of a line longer than :data:`MAX_LINE_BYTES`."""
    return (
        f"line too long: {length:,} bytes (limit {MAX_LINE_BYTES:,}); raw text truncated to "
        f"its first {RAW_PREFIX_BYTES} bytes"
    )


def iter_line_blocks(
    path: Path, *, chunk_rows: int = 1_000_000, skip_lines: int = 0
) -> Iterator[LineBlock]:
    """Yield the non-blank lines of ``path`` in blocks of about ``chunk_rows`` lines.

    Parameters
    ----------
    path : pathlib.Path
        Plain or gzip-compressed text file (gzip is decompressed as a stream).
    chunk_rows : int
        Target number of lines per block (the byte size of a block is estimated from the first
        block's mean line length).
    skip_lines : int
        Physical lines to skip at the start (they are not returned and not counted as rows).

    Notes
    -----
    * A UTF-8 byte-order mark at the start of the file is removed.
    * A line longer than :data:`MAX_LINE_BYTES` is not returned: it is listed in the next
      block's ``overlong`` (line number, first :data:`RAW_PREFIX_BYTES` bytes, length) and
      read past in bounded pieces, so memory stays bounded whatever the line length.
    * A last line without a trailing newline is returned like any other when the file is
      complete: a gzip stream, or a plain file unchanged for :data:`SETTLE_S`. Otherwise the file
      may still be being written and the line is held back: the last block has ``held = 1``
      (a block with no lines is yielded for it if need be).
    """
    chunk_rows = max(1, int(chunk_rows))
    block_bytes = _BLOCK_MIN_BYTES
    estimated = False
    next_line = 1
    carry = b""
    first = True
    overlong: list[tuple[int, str, int]] = []
    skipping: list | None = None  # [line number, prefix, length] of an overlong line being read
    held = 0
    with open_binary(path) as fh:
        while True:
            try:
                new = fh.read(block_bytes if skipping is None else MAX_LINE_BYTES)
            except (OSError, EOFError) as exc:
                raise IngestError(f"{path}: cannot read past line {next_line}: {exc}") from exc
            eof = not new
            if skipping is not None:
                k = new.find(b"\n")
                if k < 0 and not eof:
                    skipping[2] += len(new)
                    continue
                skipping[2] += k if k >= 0 else 0
                overlong.append((skipping[0], skipping[1], skipping[2]))
                skipping = None
                next_line += 1
                new = new[k + 1 :] if k >= 0 else b""
                if not new and not eof:
                    continue
            buf = carry + new
            if first and buf.startswith(b"\xef\xbb\xbf"):
                buf = buf[3:]
            first = False
            if eof:
                if not buf and not overlong:
                    break
                if buf and not buf.endswith(b"\n"):
                    last = buf.rfind(b"\n") + 1
                    if buf[last:].strip(b"\r") == b"":
                        buf = buf[:last]  # a blank last line: nothing to hold back
                    elif may_grow(path) and len(buf) - last <= MAX_LINE_BYTES:
                        buf, held = buf[:last], 1
                    else:
                        buf += b"\n"
                cut = len(buf)
            else:
                cut = buf.rfind(b"\n") + 1
                if cut == 0:
                    if len(buf) > MAX_LINE_BYTES:
                        prefix = buf[:RAW_PREFIX_BYTES].decode("utf-8", errors="replace")
                        skipping = [next_line, prefix, len(buf)]
                        carry = b""
                    else:
                        carry = buf
                        block_bytes = min(block_bytes * 2, 2 * MAX_LINE_BYTES)
                    continue
            body, carry = buf[:cut], buf[cut:]
            if not body.isascii():
                try:
                    body.decode("utf-8")
                except UnicodeDecodeError:  # parsers need valid text: bad bytes become U+FFFD
                    body = body.decode("utf-8", errors="replace").encode("utf-8")
            block, n_phys = _split_block(body, next_line)
            next_line += n_phys
            if len(block) and int((block.ends - block.starts).max()) > MAX_LINE_BYTES:
                too_long = (block.ends - block.starts) > MAX_LINE_BYTES
                for i in np.flatnonzero(too_long):
                    s0 = int(block.starts[i])
                    prefix = block.data[s0 : s0 + RAW_PREFIX_BYTES].decode(
                        "utf-8", errors="replace"
                    )
                    length = int(block.ends[i] - block.starts[i])
                    overlong.append((int(block.line_no[i]), prefix, length))
                block = block.subset(np.flatnonzero(~too_long))
            if skip_lines:
                overlong = [o for o in overlong if o[0] > skip_lines]
                if len(block) and block.line_no[0] <= skip_lines:
                    keep = block.line_no > skip_lines
                    if not keep.all():
                        block = block.subset(np.flatnonzero(keep))
            if not estimated and len(block):
                mean_len = max(1.0, len(body) / max(1, body.count(b"\n")))
                block_bytes = int(
                    min(_BLOCK_MAX_BYTES, max(_BLOCK_MIN_BYTES, mean_len * chunk_rows))
                )
                estimated = True
            if len(block) or overlong or (eof and held):
                block.overlong, overlong = overlong, []
                block.held = held if eof else 0
                yield block
            if eof:
                break
