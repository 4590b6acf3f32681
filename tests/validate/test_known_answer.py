"""Known-answer tests: every injected data-quality fault of ``mpvbench sample`` is found.

The answer key lists each fault with the 1-based lines of the readings it touched (or, for
faults without lines, its true UTC span; for metadata faults, the system). A reading is a
true positive of a check when the check flags it and the key says that fault touched it. Each
check must reach precision and recall of at least 0.9 over all systems: a flag on a system
without the fault is a false positive, so the precision also guards the clean systems.

Two scoring rules follow from what can be observed at all:

- ``outage``: an inverter that is off at night looks like any night, and one that is off at
  dawn looks like dawn, so the truth is the outage's readings whose clear-sky GHI (pvlib's
  Ineichen, computed here at the interval midpoints) exceeds the check's threshold
  ``OUTAGE_MIN_CLEARSKY_GHI``; the outage's other readings are neither counted nor penalised.
- ``not_commissioned`` / ``decommissioned``: the key gives the span from the start to the first
  production (from the last production to the end); the readings inside it are the truth.
  ``inverted_sign`` likewise: the span of a meter that counts generation as negative.
- ``clipping`` is information, not a fault, but scored the same way: the key lists the
  readings logged while the inverter held its rating.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
import pytest

from mpvbench.validate import CHECKS, validate_store
from mpvbench.validate.checks import OUTAGE_MIN_CLEARSKY_GHI

#: answer-key kind -> check name (the others have the check's own name)
KIND_TO_CHECK = {"outage_zeros": "outage", "stuck_value": "stuck"}
SYSTEM_LEVEL = ("orientation_mismatch", "rating_mismatch")
SPAN_ONLY = ("not_commissioned", "decommissioned", "inverted_sign")
MIN_SCORE = 0.9


@pytest.fixture(scope="module")
def validated(sample_store):
    store, key, _ = sample_store
    report = validate_store(store)
    assert report.ok, report.schema_errors
    readings = store.readings(columns=["system_id", "ts", "source_file", "source_row"])
    flags = store.table("flags")
    return store, key, report, readings, flags


def _flagged(readings: pd.DataFrame, flags: pd.DataFrame, check: str) -> set[int]:
    """Positions in ``readings`` inside the stored periods of ``check`` (start/end inclusive)."""
    out: set[int] = set()
    f = flags[flags["check"] == check]
    for sid, group in f.groupby("system_id"):
        sel = readings.index[readings["system_id"] == sid]
        ts = readings.loc[sel, "ts"]
        for row in group.itertuples():
            out.update(sel[(ts >= row.start) & (ts <= row.end)].tolist())
    return out


def _truth(readings: pd.DataFrame, key: dict, check: str) -> set[int]:
    out: set[int] = set()
    for f in key["faults"]:
        if KIND_TO_CHECK.get(f["kind"], f["kind"]) != check:
            continue
        sys_rows = readings[readings["system_id"] == f["system_id"]]
        if check in SPAN_ONLY:
            t0, t1 = pd.Timestamp(f["start"]), pd.Timestamp(f["end"])
            out.update(sys_rows.index[(sys_rows.ts >= t0) & (sys_rows.ts < t1)].tolist())
            continue
        lines = set(f["lines"])
        in_file = sys_rows["source_file"].astype(str).str.endswith("/" + f["file"])
        hit = sys_rows[in_file & sys_rows["source_row"].isin(lines)]
        idx = hit.index
        if check == "outage":
            site = key["sites"][key["systems"][f["system_id"]]["site"]]
            t = pd.DatetimeIndex(hit["ts"])
            mid = t + pd.Timedelta(seconds=450 if f["file"].startswith("mpvbench/") else 0)
            loc = pvlib.location.Location(site["latitude_deg"], site["longitude_deg"])
            ghi = loc.get_clearsky(mid, model="ineichen")["ghi"].to_numpy()
            idx = idx[ghi > OUTAGE_MIN_CLEARSKY_GHI]
        out.update(idx.tolist())
    return out


@pytest.mark.parametrize("check", [c for c in CHECKS if c not in SYSTEM_LEVEL])
def test_each_injected_fault_found_with_precision_and_recall(validated, check):
    _, key, _, readings, flags = validated
    truth = _truth(readings, key, check)
    assert truth, f"the sample injects no {check} fault"  # the test would be blind
    flagged = _flagged(readings, flags, check)
    if check == "outage":
        # low-sun readings of an outage are not scored (see the module docstring)
        low_sun = set()
        for f in key["faults"]:
            if f["kind"] == "outage_zeros":
                s = readings[readings["system_id"] == f["system_id"]]
                inside = s[(s.ts >= pd.Timestamp(f["start"])) & (s.ts < pd.Timestamp(f["end"]))]
                low_sun.update(set(inside.index) - truth)
        flagged -= low_sun
    tp = len(truth & flagged)
    precision = tp / len(flagged) if flagged else 0.0
    recall = tp / len(truth)
    assert precision >= MIN_SCORE and recall >= MIN_SCORE, (check, precision, recall)


@pytest.mark.parametrize("check", SYSTEM_LEVEL)
def test_metadata_faults_found_on_exactly_their_systems(validated, check):
    _, key, report, _, flags = validated
    truth = {f["system_id"] for f in key["faults"] if f["kind"] == check}
    assert truth
    found = set(flags.loc[flags["check"] == check, "system_id"])
    assert found == truth
    for sid in truth:
        assert (
            report.systems[sid]["checks"][check]["n_flagged"] == report.systems[sid]["n_readings"]
        )


def test_orientation_estimate_close_to_the_truth(validated):
    """On a clean system the fitted orientation is within the tolerance the check uses."""
    _, key, report, _, _ = validated
    errors = []
    for sid, entry in report.systems.items():
        est = entry["notes"].get("orientation")
        if not est:
            continue
        true = key["systems"][sid]
        d_az = abs((est["azimuth_deg"] - true["azimuth_deg"] + 180) % 360 - 180)
        errors.append((sid, d_az, abs(est["tilt_deg"] - true["tilt_deg"])))
    assert len(errors) >= 6
    assert all(d_az <= 20 and d_tilt <= 15 for _, d_az, d_tilt in errors), errors


def test_readings_unchanged_and_rerun_idempotent(validated):
    store, _, _, readings, flags = validated
    before = store.readings()
    again = validate_store(store)
    after = store.readings()
    pd.testing.assert_frame_equal(before, after)
    flags2 = store.table("flags")
    cols = ["system_id", "start", "end", "check", "severity", "n_readings"]
    a = flags.sort_values(cols[:4]).reset_index(drop=True)[cols]
    b = flags2.sort_values(cols[:4]).reset_index(drop=True)[cols]
    pd.testing.assert_frame_equal(a, b)
    assert set(flags2["validation_id"]) == {again.validation_id}
    runs = store.sql("SELECT DISTINCT validation_id FROM validations")
    assert len(runs) == 2
    assert np.isin(flags2["check"].unique(), CHECKS).all()
