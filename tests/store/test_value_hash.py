"""The value fingerprint of readings, against a row-by-row reference.

Stored fingerprints are never saved: they are recomputed from the readings files at every ingest,
so any faster implementation must give exactly the same 64-bit values. The reference below is the
documented formula (splitmix64 finalisers over the IEEE-754 bits, combined column by column),
written with Python integers one value at a time, independent of the vectorised code.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from mpvbench.ingest.pipeline import VALUE_COLUMNS, _value_hash

_M64 = (1 << 64) - 1
_MIX = [0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0xD6E8FEB86659FD93]


def _reference(row: tuple[float, ...]) -> int:
    out = 0
    for k, v in enumerate(row):
        v = math.nan if math.isnan(v) else v + 0.0  # one NaN; -0.0 as 0.0
        x = struct.unpack("<Q", struct.pack("<d", v))[0] ^ _MIX[k]
        x = ((x ^ (x >> 30)) * _MIX[1]) & _M64
        x = ((x ^ (x >> 27)) * _MIX[2]) & _M64
        x ^= x >> 31
        out = (((out ^ x) * _MIX[3]) + k + 1) & _M64
    return out


_SPECIAL = np.array(
    [
        np.nan,
        -np.nan,
        np.frombuffer(struct.pack("<Q", 0x7FF0000000000001), np.float64)[0],  # a signalling NaN
        0.0,
        -0.0,
        np.inf,
        -np.inf,
        5e-324,
        1.0,
        -123.4,
    ]
)


def _column(rng: np.random.Generator, n: int, mode: int) -> np.ndarray:
    if mode == 0:
        return np.round(rng.normal(0, 300, n), 1)
    if mode == 1:
        return rng.choice(_SPECIAL, n)
    if mode == 2:  # one value throughout (the fast path for constant columns)
        return np.full(n, rng.choice(_SPECIAL))
    return np.where(rng.random(n) < 0.3, rng.choice(_SPECIAL, n), rng.normal(0, 1, n))


@pytest.mark.parametrize("seed", range(20))
def test_value_hash_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 40))
    cols = {c: _column(rng, n, int(rng.integers(0, 4))) for c in VALUE_COLUMNS}
    got = _value_hash(cols)
    assert got.dtype == np.uint64 and got.shape == (n,)
    expected = [_reference(tuple(float(cols[c][i]) for c in VALUE_COLUMNS)) for i in range(n)]
    assert [int(v) for v in got] == expected


def test_value_hash_treats_nan_and_signed_zero_as_equal_values():
    cols = {
        "p_w": np.array([0.0, -0.0, 1.0, 1.0]),
        "e_wh": np.array([np.nan, -np.nan, 2.0, 3.0]),
        "temp_c": np.full(4, np.nan),
        "interval_s": np.full(4, 10.0),
    }
    h = _value_hash(cols)
    assert h[0] == h[1]
    assert h[2] != h[3]
    assert cols["p_w"][1] == 0.0 and np.signbit(cols["p_w"][1])  # the input is not modified
