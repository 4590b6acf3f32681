"""Polled devices: rows that share a device stamp are samples of one device interval.

A device that stamps its status more coarsely than it is polled gives several rows the same
stamp: a curl loop polling a Shelly Plus Plug S (``Switch.GetStatus``) every 30 s without a stamp
of its own gets two statuses per ``aenergy.minute_ts`` (the first second of the device's last
complete minute); a loop polling a Shelly Gen1 ``/status`` twice a second gets two per
``unixtime`` (whole seconds). Such rows are not conflicting readings: they are samples of one
interval of the device, and :func:`combine_samples` makes one reading of them:

* a **run** is a sequence of consecutive rows of one system (rows of other systems may lie in
  between) with the same device stamp and device interval;
* a row of the run is a **sample** of it unless it cannot be one: another energy of the
  interval (``aenergy.by_minute[0]``) than the run's first row, or a counter (``e_wh``) below
  the first row's or above it by more than a plug can count in one interval
  (:data:`MAX_PLUG_W`). Such a row stays a reading of its own, which the pipeline then
  quarantines as a conflicting reading;
* a row whose raw line repeats the previous sample's byte for byte is an **exact duplicate**
  (a line written twice), not a second sample;
* a run of two or more samples becomes one reading at the device stamp with ``interval_s`` =
  the device interval, ``p_w`` = the device's own energy of the interval over its length where
  the status carries it (``aenergy.by_minute[0]``), else the mean of the samples' power,
  ``e_wh`` = the counter of the first sample, ``temp_c`` = the mean of the samples', and
  ``n_samples`` = the number of samples; its ``source_row`` is the first sample's. The other
  samples are counted as ``rows_combined`` (accepted, without a reading of their own). A run of
  one sample is left as it is: an instantaneous reading at the device stamp.

Runs continue across chunks. The last run of each system is held back (``rows_held``: not
read, the file to be read again) while more samples of its interval may still come: while the
file may still be written (modified less than :data:`~mpvbench.ingest.readers._lines.SETTLE_S`
ago) and its device stamp is less than two device intervals (the polls of the next interval
repeat it) plus :data:`CLOCK_MARGIN_S` old.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mpvbench.ingest._types import Chunk
from mpvbench.ingest.readers._frames import empty_rejects
from mpvbench.ingest.readers._lines import may_grow

__all__ = ["MAX_PLUG_W", "DeviceStamps", "combine_samples", "line_keys"]

#: The most a plug's counter can advance per second of a device interval [W]: 16 A at 230 V,
#: the rating of a Schuko socket. A counter that advances by more within one run is not a
#: sample of one interval.
MAX_PLUG_W = 3680.0
#: Allowance for the device's clock and the collector's delay when deciding whether a device
#: interval is over [s].
CLOCK_MARGIN_S = 60.0
#: Rounding of counters as written (Shelly writes 3 decimals) [Wh].
_COUNTER_ROUNDING_WH = 0.001

_WORK = ["_iv", "_e", "_key"]


@dataclass
class DeviceStamps:
    """What a reader knows about the stamp of each reading of a chunk (aligned with its rows).

    Attributes
    ----------
    interval_s : numpy.ndarray
        The device interval the row's stamp names [s]: 60 for ``aenergy.minute_ts``, 1 for a
        Gen1 ``unixtime``; NaN for a stamp of the row's own time (a collector's ``ts``).
    energy_wh : numpy.ndarray
        The device's own energy of that interval [Wh] (``aenergy.by_minute[0]`` / 1000), NaN
        where the status carries none.
    line_key : numpy.ndarray
        A 64-bit hash of the row's raw line (int64), to tell a line written twice from a second
        sample.
    """

    interval_s: np.ndarray
    energy_wh: np.ndarray
    line_key: np.ndarray

    @classmethod
    def none(cls, n: int) -> DeviceStamps:
        """Stamps of n rows that are all fine (nothing to combine)."""
        nan = np.full(n, np.nan)
        return cls(nan, nan.copy(), np.zeros(n, dtype=np.int64))

    def take(self, idx: np.ndarray) -> DeviceStamps:
        """The stamps of the rows ``idx``."""
        return DeviceStamps(self.interval_s[idx], self.energy_wh[idx], self.line_key[idx])

    def padded(self, n: int) -> DeviceStamps:
        """These stamps followed by fine ones, for ``n`` rows in all."""
        extra = DeviceStamps.none(n - len(self.interval_s))
        return DeviceStamps(
            np.concatenate([self.interval_s, extra.interval_s]),
            np.concatenate([self.energy_wh, extra.energy_wh]),
            np.concatenate([self.line_key, extra.line_key]),
        )


def line_keys(lines: list[bytes]) -> np.ndarray:
    """The :attr:`DeviceStamps.line_key` of raw lines."""
    return np.fromiter((hash(b) for b in lines), dtype=np.int64, count=len(lines))


def _work_frame(chunk: Chunk) -> pd.DataFrame:
    df = chunk.readings
    dev = getattr(chunk, "device", None)
    n = len(df)
    if dev is None or len(dev.interval_s) != n:
        dev = DeviceStamps.none(n)
    out = df.reset_index(drop=True)
    if isinstance(out["system_id"].dtype, pd.CategoricalDtype):  # carried rows may join it
        out = out.assign(system_id=out["system_id"].astype(object))
    if "n_samples" not in out:
        out = out.assign(n_samples=np.nan)
    return out.assign(_iv=dev.interval_s, _e=dev.energy_wh, _key=dev.line_key)


def _combine(work: pd.DataFrame, *, final: bool) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """Combine the runs of ``work`` (rows in file order).

    Returns the readings (work columns dropped), the rows of each system's last run left open
    (none when ``final``), and the number of rows combined into another row's reading.
    """
    n = len(work)
    iv = work["_iv"].to_numpy(dtype=float)
    if n == 0 or not np.isfinite(iv).any():
        return work.drop(columns=_WORK), work.iloc[:0], 0
    codes, _ = pd.factorize(work["system_id"].to_numpy(dtype=object))
    order = np.argsort(codes, kind="stable")  # each system's rows together, in file order
    c = codes[order]
    w = work.iloc[order].reset_index(drop=True)
    ts = w["ts"].to_numpy(dtype="datetime64[ns]").astype(np.int64)
    ivs = iv[order]
    coarse = np.isfinite(ivs)
    same = np.zeros(n, dtype=bool)
    same[1:] = (c[1:] == c[:-1]) & coarse[1:] & coarse[:-1] & (ts[1:] == ts[:-1])
    same[1:] &= ivs[1:] == ivs[:-1]
    run = np.cumsum(~same) - 1  # run of each row (sorted order)
    starts = np.flatnonzero(~same)
    first = starts[run]  # first row of each row's run
    # each system's last run stays open while more of its samples may follow
    held = np.zeros(n, dtype=bool)
    if not final:
        ends = np.append(np.flatnonzero(c[1:] != c[:-1]), n - 1)
        open_run = np.zeros(len(starts), dtype=bool)
        open_run[run[ends]] = coarse[ends]
        held = open_run[run]
    p_w = w["p_w"].to_numpy(dtype=float)
    e_wh = w["e_wh"].to_numpy(dtype=float)
    energy = w["_e"].to_numpy(dtype=float)
    key = w["_key"].to_numpy(dtype=np.int64)
    with np.errstate(invalid="ignore"):
        same_energy = (np.isnan(energy) & np.isnan(energy[first])) | (energy == energy[first])
        span = e_wh - e_wh[first]
        counter_ok = np.isnan(span) | (
            (span >= -_COUNTER_ROUNDING_WH)
            & (span <= ivs * MAX_PLUG_W / 3600.0 + _COUNTER_ROUNDING_WH)
        )
    member = coarse & same_energy & counter_ok & ~held
    m = np.flatnonzero(member)
    dup = np.zeros(n, dtype=bool)
    if len(m) > 1:
        dup[m[1:]] = (run[m[1:]] == run[m[:-1]]) & (key[m[1:]] == key[m[:-1]]) & (key[m[1:]] != 0)
    sample = member & ~dup
    n_run = np.bincount(run, weights=sample, minlength=len(starts))
    combine = n_run >= 2
    keep = ~held
    combined = 0
    out_cols = {}
    if combine.any() or dup.any():
        temp = w["temp_c"].to_numpy(dtype=float)
        interval = w["interval_s"].to_numpy(dtype=float).copy()
        n_samples = w["n_samples"].to_numpy(dtype=float).copy()
        p_new, t_new = p_w.copy(), temp.copy()
        heads = starts[combine]
        p_sum = np.bincount(run, weights=np.where(sample, p_w, 0.0), minlength=len(starts))
        t_ok = sample & np.isfinite(temp)
        t_sum = np.bincount(run, weights=np.where(t_ok, temp, 0.0), minlength=len(starts))
        t_n = np.bincount(run, weights=t_ok, minlength=len(starts))
        runs = np.flatnonzero(combine)
        own = energy[heads]
        p_new[heads] = np.where(
            np.isfinite(own), own * 3600.0 / ivs[heads], p_sum[runs] / n_run[runs]
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            t_new[heads] = np.where(t_n[runs] > 0, t_sum[runs] / t_n[runs], np.nan)
        interval[heads] = ivs[heads]
        n_samples[heads] = n_run[runs]
        folded = sample & combine[run] & (np.arange(n) != first)
        keep &= ~folded
        combined = int(folded.sum())
        # a line written twice repeats the reading of its run: an exact duplicate of it
        d = np.flatnonzero(dup)
        p_new[d], t_new[d] = p_new[first[d]], t_new[first[d]]
        interval[d], n_samples[d] = interval[first[d]], n_samples[first[d]]
        e_new = e_wh.copy()
        e_new[d] = e_wh[first[d]]
        out_cols = {
            "p_w": p_new,
            "e_wh": e_new,
            "temp_c": t_new,
            "interval_s": interval,
            "n_samples": n_samples,
        }
    if out_cols:
        w = w.assign(**out_cols)
    back_keep = np.flatnonzero(keep)
    readings = w.iloc[back_keep[np.argsort(order[back_keep], kind="stable")]]
    held_rows = np.flatnonzero(held)
    carry = w.iloc[held_rows[np.argsort(order[held_rows], kind="stable")]]
    return (
        readings.drop(columns=_WORK).reset_index(drop=True),
        carry.reset_index(drop=True),
        combined,
    )


def combine_samples(chunks: Iterator[Chunk], path: Path) -> Iterator[Chunk]:
    """Chunks of a reader with the samples of each device interval combined (module docstring).

    Per chunk the accounting stays ``rows_read == len(readings) + rows_joined + rows_combined +
    len(rejects) + rows_skipped``: rows held open for the next chunk move their ``rows_read``
    with them.
    """
    carry: pd.DataFrame | None = None
    for chunk in chunks:
        work = _work_frame(chunk)
        carried = 0 if carry is None else len(carry)
        if carried:
            work = pd.concat([carry, work], ignore_index=True)
        elif not np.isfinite(work["_iv"].to_numpy(dtype=float)).any():
            carry = None
            chunk.device = None
            yield chunk
            continue
        readings, carry, combined = _combine(work, final=False)
        dtypes = {
            c: d for c, d in chunk.readings.dtypes.items() if not isinstance(d, pd.CategoricalDtype)
        }
        chunk.readings = readings.astype(dtypes, copy=False)
        chunk.rows_read += carried - len(carry)
        chunk.rows_combined = getattr(chunk, "rows_combined", 0) + combined
        chunk.device = None
        yield chunk
    if carry is None or not len(carry):
        return
    # the last run of a system may still grow while the device repeats its stamp: until two
    # device intervals after it (the statuses polled in the next interval repeat it), and
    # only if the file itself may still be written
    age_s = time.time() - carry["ts"].to_numpy(dtype="datetime64[ns]").astype(np.int64) / 1e9
    recent = age_s < 2.0 * carry["_iv"].to_numpy(dtype=float) + CLOCK_MARGIN_S
    held = recent & may_grow(path) if recent.any() else recent
    readings, _, combined = _combine(carry[~held], final=True)
    yield Chunk(
        readings=readings,
        rejects=empty_rejects(),
        rows_read=len(readings) + combined,
        rows_combined=combined,
        rows_held=int(held.sum()),
    )
