"""The on-disk grid cache: an entry reads back as the grid it was made from, and a damaged,
foreign or hostile entry is never trusted but built again."""

from __future__ import annotations

import json
import logging
import math

import pandapower as pp
import pandas as pd
import pytest

from mpvbench.simulate import _grid_cache as gc
from mpvbench.simulate import grids


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MPVBENCH_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / "grids"


def _small_net():
    """A grid with the value kinds of a SimBench net: NaN and None in object columns, bools,
    strings, and a profiles dict of frames."""
    net = pp.create_empty_network()
    b0 = pp.create_bus(net, 20.0, name="mv")
    b1 = pp.create_bus(net, 0.4, name=None)
    pp.create_ext_grid(net, b0)
    pp.create_transformer(net, b0, b1, "0.4 MVA 20/0.4 kV")
    pp.create_load(net, b1, p_mw=0.01, name="h1")
    net.bus["zone"] = pd.Series([math.nan, None], index=net.bus.index, dtype=object)
    idx = pd.RangeIndex(4)
    net["profiles"] = {
        "load": pd.DataFrame({"h1_pload": [0.1, 0.2, 0.3, 0.4], "time": list("abcd")}, index=idx),
        "renewables": pd.DataFrame({"pv": [0.0, 1.0, 0.5, 0.0]}, index=idx),
    }
    return net


def _assert_same(cached, fresh):
    """Independent of gc.net_difference: pandas' own comparison of every table and profile."""
    assert list(cached.keys()) == list(fresh.keys())
    for key, value in fresh.items():
        if isinstance(value, pd.DataFrame):
            pd.testing.assert_frame_equal(cached[key], value, check_exact=True, obj=key)
            for col in value.columns[value.dtypes.eq(object).to_numpy()]:
                kinds = [type(v).__name__ for v in value[col]]
                assert [type(v).__name__ for v in cached[key][col]] == kinds, (key, col)
    assert list(cached.profiles) == list(fresh.profiles)
    for name, frame in fresh.profiles.items():
        pd.testing.assert_frame_equal(cached.profiles[name], frame, check_exact=True)


def test_a_simbench_grid_from_the_cache_equals_a_fresh_read(cache):
    code = "1-LV-rural1--2-sw"
    grids._simbench_net.cache_clear()
    try:
        built = grids.load_grid(code)  # builds and stores the entry
        (folder,) = cache.iterdir()
        cached = gc.read_entry(folder, {"simbench": code})
        assert cached is not None
        _assert_same(cached, grids.read_simbench_net(code))
        _assert_same(cached, built)
        assert gc.net_difference(cached, built) is None
    finally:
        grids._simbench_net.cache_clear()


def test_a_small_grid_round_trips_with_none_and_nan_told_apart(cache):
    net = _small_net()
    first = gc.cached_net({"test": "small"}, lambda: net)
    assert first is net
    again = gc.cached_net({"test": "small"}, lambda: pytest.fail("not read from the cache"))
    _assert_same(again, _small_net())
    assert again.bus.zone.iloc[1] is None and math.isnan(again.bus.zone.iloc[0])


def _damage_net_json(folder):
    path = folder / gc.NET
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def _damage_profile(folder):
    (path,) = (folder / gc.PROFILES).glob("load.parquet")
    path.write_bytes(path.read_bytes()[:-40])


def _foreign_version(folder):
    entry = json.loads((folder / gc.ENTRY).read_text())
    entry["pandapower"] = "2.14.5"
    (folder / gc.ENTRY).write_text(json.dumps(entry))


def _garbled_entry(folder):
    (folder / gc.ENTRY).write_text("{ not json")


def _hostile_module(folder):
    # a module name pandapower would import, with the entry's checksum updated to match
    text = (
        (folder / gc.NET)
        .read_text()
        .replace('"_module": "pandapower.auxiliary"', '"_module": "mpv_hostile_mod"', 1)
    )
    assert "mpv_hostile_mod" in text
    (folder / gc.NET).write_text(text)
    entry = json.loads((folder / gc.ENTRY).read_text())
    entry["files"][gc.NET] = gc._sha256(folder / gc.NET)
    (folder / gc.ENTRY).write_text(json.dumps(entry))


@pytest.mark.parametrize(
    "damage", [_damage_net_json, _damage_profile, _foreign_version, _garbled_entry, _hostile_module]
)
def test_a_damaged_or_foreign_entry_is_built_again(cache, damage, caplog):
    gc.cached_net({"test": "small"}, _small_net)
    (folder,) = cache.iterdir()
    damage(folder)
    calls = []

    def build():
        calls.append(1)
        return _small_net()

    with caplog.at_level(logging.WARNING, logger="mpvbench.simulate._grid_cache"):
        net = gc.cached_net({"test": "small"}, build)
    assert calls == [1]
    assert "not usable" in caplog.text
    _assert_same(net, _small_net())
    again = gc.cached_net({"test": "small"}, lambda: pytest.fail("entry was not rewritten"))
    _assert_same(again, _small_net())


def test_an_unwritable_cache_folder_is_announced_and_the_grid_still_built(
    tmp_path, monkeypatch, caplog
):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv("MPVBENCH_CACHE_DIR", str(blocker))
    with caplog.at_level(logging.WARNING, logger="mpvbench.simulate._grid_cache"):
        net = gc.cached_net({"test": "small"}, _small_net)
    _assert_same(net, _small_net())
    assert "not cached" in caplog.text


def test_the_key_follows_the_source_and_the_versions(monkeypatch):
    a = gc.entry_key({"simbench": "1-LV-rural1--2-sw"})
    assert a == gc.entry_key({"simbench": "1-LV-rural1--2-sw"})
    assert a != gc.entry_key({"simbench": "1-LV-rural2--2-sw"})
    monkeypatch.setattr(gc, "FORMAT", gc.FORMAT + 1)
    assert a != gc.entry_key({"simbench": "1-LV-rural1--2-sw"})
