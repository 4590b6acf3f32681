"""A first ingest that fails leaves no half-store; a folder holding only an empty store skeleton
(what such a failure left before) is taken for a new store; anything more is still refused."""

from __future__ import annotations

import errno
import json

from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.ingest import _writer
from tests.ingest.test_readers_common import settle

T0 = 1_714_557_600  # 2024-05-01T10:00:00Z
SYSTEMS_TOML = """
[sites.home]
latitude_deg = 49.0
longitude_deg = 8.4
timezone = "Europe/Berlin"

[systems.ms]
site = "home"
files = ["ms/*"]
"""


def _raw(tmp_path):
    raw = tmp_path / "raw"
    (raw / "ms").mkdir(parents=True)
    (raw / "systems.toml").write_text(SYSTEMS_TOML)
    log = raw / "ms" / "log.jsonl"
    log.write_text("".join(json.dumps({"ts": T0 + 60 * k, "power": k}) + "\n" for k in range(5)))
    settle(log)
    return raw


def _ingest(raw, store):
    return CliRunner().invoke(cli, ["ingest", str(raw), "--store", str(store)])


def test_a_failed_first_ingest_leaves_no_half_store_and_can_be_run_again(tmp_path, monkeypatch):
    """The disk fills while the readings are written: one Error line, exit 1, and the new
    folder holds nothing of a store (before: empty ``readings/`` and ``.txn/``, which every
    later ingest refused as "a damaged store or not a store at all"). Run again, it works."""
    raw, store = _raw(tmp_path), tmp_path / "store"

    def full_disk(self, writer, table):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_writer.PartWriter, "_write_table", full_disk)
    result = _ingest(raw, store)
    assert result.exit_code == 1, result.output
    assert "Error: " in result.output and "No space left on device" in result.output
    assert "Traceback" not in result.output
    assert sorted(p.name for p in store.rglob("*")) == []  # not even an empty folder inside
    monkeypatch.undo()
    result = _ingest(raw, store)
    assert result.exit_code == 0, result.output
    assert len(mpvbench.open_store(store).readings()) == 5


def test_an_empty_store_skeleton_is_taken_for_a_new_store(tmp_path):
    """Empty table and journal folders, nested too, no manifest: nothing was ever committed
    there, so the folder is a new store."""
    raw, store = _raw(tmp_path), tmp_path / "store"
    for rel in ("readings/system_id=ms/year=2024", "quarantine", ".txn"):
        (store / rel).mkdir(parents=True)
    result = _ingest(raw, store)
    assert result.exit_code == 0, result.output
    assert len(mpvbench.open_store(store).readings()) == 5


def test_store_folders_holding_a_file_without_a_manifest_are_still_refused(tmp_path):
    """A file inside (a readings file whose manifest was lost, or someone else's folder named
    like a table) is not a skeleton: the folder is refused and left as it is."""
    raw, store = _raw(tmp_path), tmp_path / "store"
    (store / "readings").mkdir(parents=True)
    (store / "readings" / "part.parquet").write_bytes(b"PAR1")
    result = _ingest(raw, store)
    assert result.exit_code == 1, result.output
    assert "a damaged store or not a store at all" in result.output
    assert (store / "readings" / "part.parquet").read_bytes() == b"PAR1"
