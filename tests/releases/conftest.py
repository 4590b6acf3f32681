"""A local HTTP server on 127.0.0.1 serving a copy of ../shared/datasets made in tmp_path."""

from __future__ import annotations

import shutil
import threading
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

from tests.conftest import SHARED_RELEASE

SHARED_DATASETS = SHARED_RELEASE.parents[1]


@dataclass
class Behaviour:
    """What the server does wrong, per URL path (``/mpvbench-2024-08/data/p_watt.csv``)."""

    drop_after: dict[str, int] = field(default_factory=dict)  # first N requests cut at N bytes
    drops_left: dict[str, int] = field(default_factory=dict)
    corrupt: set[str] = field(default_factory=set)  # serve one byte flipped
    corrupt_left: dict[str, int] = field(default_factory=dict)  # ... only the first N times
    endless: set[str] = field(default_factory=set)  # the file, then zeros without end
    inflate: dict[str, int] = field(default_factory=dict)  # the file N times over, announced
    no_length: set[str] = field(default_factory=set)  # no Content-Length, trailing junk
    ignore_range: bool = False
    requests: list[tuple[str, str | None]] = field(default_factory=list)  # (path, Range header)


def _handler(root: Path, behaviour: Behaviour):
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args):  # keep the test output clean
            pass

        def do_GET(self):  # noqa: N802 - http.server's name
            path = unquote(urlsplit(self.path).path)
            behaviour.requests.append((path, self.headers.get("Range")))
            file = (root / path.lstrip("/")).resolve()
            if root not in file.parents or not file.is_file():
                self.send_error(404)
                return
            data = file.read_bytes()
            if behaviour.corrupt_left.get(path, 0) > 0:
                behaviour.corrupt_left[path] -= 1
                data = data[:-1] + bytes([data[-1] ^ 0xFF])
            if path in behaviour.endless or path in behaviour.no_length:
                self.send_response(200)
                self.send_header("Connection", "close")
                self.end_headers()
                self.close_connection = True
                try:
                    self.wfile.write(data)
                    block = b"\0" * 65536
                    for _ in range(10_000 if path in behaviour.endless else 1):  # 655 MB
                        self.wfile.write(block)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client stopped reading: as it should
                return
            if path in behaviour.inflate:
                data = data * behaviour.inflate[path]
            if path in behaviour.corrupt:
                mid = len(data) // 2
                data = data[:mid] + bytes([data[mid] ^ 0xFF]) + data[mid + 1 :]
            start = 0
            rng = self.headers.get("Range")
            if rng and not behaviour.ignore_range:
                start = int(rng.removeprefix("bytes=").split("-")[0])
                if start >= len(data):
                    self.send_response(416)
                    self.send_header("Content-Range", f"bytes */{len(data)}")
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                self.send_response(206)
                self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
            else:
                self.send_response(200)
            body = data[start:]
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Accept-Ranges", "bytes")
            self.end_headers()
            cut = behaviour.drop_after.get(path)
            if cut is not None and behaviour.drops_left.get(path, 0) > 0:
                behaviour.drops_left[path] -= 1
                self.wfile.write(body[:cut])
                self.wfile.flush()
                self.close_connection = True
                return
            try:
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):
                self.close_connection = True  # the client stopped reading (a body too long)

    return Handler


@dataclass
class Mirror:
    root: Path  # the copy of ../shared/datasets
    base_url: str  # http://127.0.0.1:PORT
    behaviour: Behaviour

    @property
    def release_url(self) -> str:
        """URL template of the 2024-08-01 release in the copy."""
        return self.base_url + "/mpvbench-2024-08/{path}"

    def fetched(self) -> list[str]:
        return [p for p, _ in self.behaviour.requests]


@pytest.fixture
def mirror(tmp_path):
    """Serve a fresh copy of ../shared/datasets on 127.0.0.1 (port chosen by the OS)."""
    if not (SHARED_DATASETS / "mpvbench-2024-08" / "data" / "p_watt.csv").is_file():
        pytest.skip(f"../shared/datasets not found at {SHARED_DATASETS}: absent on a user's clone")
    root = tmp_path / "mirror"
    shutil.copytree(SHARED_DATASETS, root)
    for p in root.rglob("*"):  # the shared copy is read-only; the tests' copy need not be
        p.chmod(0o755 if p.is_dir() else 0o644)
    behaviour = Behaviour()
    server = ThreadingHTTPServer(("127.0.0.1", 0), _handler(root.resolve(), behaviour))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield Mirror(root, f"http://127.0.0.1:{server.server_address[1]}", behaviour)
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)
