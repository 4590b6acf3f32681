"""systems.toml loading and validation."""

from __future__ import annotations

import pytest

from mpvbench.errors import ConfigError
from mpvbench.ingest.systems_toml import load_systems_toml

GOOD = """
[sites.pforzheim]
latitude_deg = 48.8922
longitude_deg = 8.6946
timezone = "Europe/Berlin"

[systems.balcony-1]
site = "pforzheim"
format = "shelly-gen2"
files = ["balcony-1/*.jsonl*"]
device_ids = ["shellyplus1pm-A8032AB12345"]
invert_power = false
tilt_deg = 35.0
azimuth_deg = 180.0
module_count = 2
module_wp = 410.0
ac_power_w = 800

[systems.garage]
site = "pforzheim"
timezone = "UTC"
format = "generic-csv"
files = ["*.csv", "balcony-1/x.jsonl"]

[systems.garage.csv]
ts = "time"
p_kw = "p"
delimiter = ";"
"""


def test_load_good(tmp_path):
    p = tmp_path / "systems.toml"
    p.write_text(GOOD)
    cfg = load_systems_toml(p)
    assert list(cfg.systems) == ["balcony-1", "garage"]
    b = cfg.systems["balcony-1"]
    assert b["timezone"] == "Europe/Berlin" and b["latitude_deg"] == 48.8922  # inherited
    assert cfg.systems["garage"]["timezone"] == "UTC"  # own value wins over the site's
    assert cfg.device_map == {"shellyplus1pm-a8032ab12345": "balcony-1"}
    assert cfg.match_file("balcony-1/2024-05.jsonl.gz") == "balcony-1"
    assert cfg.match_file("balcony-1/x.jsonl") == "balcony-1"  # first system in file order wins
    assert cfg.match_file("sub/dir/export.csv") == "garage"
    assert cfg.match_file("other/readme.md") is None
    assert cfg.root == tmp_path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[systems.a]\ntilt = 3\n", r"unknown key 'tilt' in \[systems.a\]"),
        ('[systems.a]\ntilt_deg = "35"\n', r"\[systems.a\] key 'tilt_deg' must be int or float"),
        ("[systems.a]\nmodule_count = 2.5\n", r"key 'module_count' must be int"),
        ("[systems.a]\ninvert_power = 1\n", r"key 'invert_power' must be bool"),
        ('[systems.a]\nfiles = "x"\n', r"key 'files' must be list"),
        ("[systems.a]\nfiles = [1]\n", r"list of strings"),
        ('[systems.a]\nsite = "nowhere"\n', r"names no \[sites.nowhere\]"),
        ('[systems.a]\nformat = "csv"\n', r"key 'format' = 'csv' is not one of"),
        ('[systems.a]\ntimezone = "Mars/Olympus"\n', r"not a known time zone"),
        ("[systems.a]\nazimuth_deg = -58\n", r"outside 0..360"),
        ('[systems.a.csv]\nts = "t"\ncolumn = "x"\n', r"unknown key 'column' in \[systems.a.csv\]"),
        ("[sites.s]\nlat = 1\n", r"unknown key 'lat' in \[sites.s\]"),
        ("[other]\n", r"unknown top-level key 'other'"),
        ('[systems.a]\ndevice_ids = ["X"]\n[systems.b]\ndevice_ids = ["x"]\n', r"already listed"),
        ("[systems.a\n", r"not valid TOML"),
    ],
)
def test_invalid(tmp_path, text, message):
    p = tmp_path / "systems.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_systems_toml(p)
    assert str(p) in str(info.value)  # names the file


@pytest.mark.parametrize(
    "body, message",
    [
        (b"x = " + b"[" * 3000 + b"]" * 3000 + b"\n", "nested too deeply"),
        (
            b"[systems.a]\nname = " + b"{a = " * 3000 + b"1" + b"}" * 3000 + b"\n",
            "nested too deeply",
        ),
        (
            b"[systems.a]\nmodule_count = 123456789012345678901234567890\n",
            "does not fit in 64 bits",
        ),
        (b'[systems.a]\nname = "\xff\xfe"\n', "not UTF-8 text (byte 0xff on line 2)"),
        (b"[systems.a]\nmodule_wp = nan\n", "'module_wp' = nan is not a finite number"),
        (b"[systems.a]\nac_power_w = inf\n", "'ac_power_w' = inf is not a finite number"),
        (b"[systems.a]\nchannel = 99\n", "channel 99 must be"),
        (b"[systems.a]\nchannels = []\n", "at least one channel"),
    ],
)
def test_hostile_systems_toml_is_one_line_config_error(tmp_path, body, message):
    from mpvbench.errors import ConfigError
    from mpvbench.ingest.systems_toml import load_systems_toml

    p = tmp_path / "systems.toml"
    p.write_bytes(body)
    with pytest.raises(ConfigError) as info:
        load_systems_toml(p)
    text = str(info.value)
    assert "\n" not in text and text.startswith(str(p)) and message in text
