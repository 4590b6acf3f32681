"""Shelly Plus Plug S logs: a plug that measures consumption, with a PV inverter behind it.

Such a plug counts the inverter's feed-in as negative ``apower`` and on its returned-energy
counter ``ret_aenergy`` (its ``aenergy`` counts the little the inverter draws at night). Two
ways owners log it:

- :func:`write_polled`: a curl loop (``while true; do curl -sS http://plug/rpc/Switch.GetStatus?id=0;
  echo; sleep 30; done >> log.jsonl``): one bare response per line, about every 30 s (the sleep
  plus the request), no stamp added. The time is the device's ``aenergy.minute_ts``, which two
  polls of one minute share: they are samples of that minute, not conflicts. The answer key's
  ``counts`` give, beside the lines, ``readings``: the distinct minutes of the good lines.
- :func:`write_collector`: a logger that adds its own ``ts`` to each RPC response frame (with
  the device id ``src``), every 60 s.

Power and energies come from the system's truth (the counters integrate it at the 10-s step),
the reported ``apower`` with the meter's noise at 0.1 W.
"""

from __future__ import annotations

import numpy as np

from mpvbench.sample import _cases as K
from mpvbench.sample import _formats as F
from mpvbench.sample._context import _corrupt, _Ctx, _duplicates, _lines, _standard_drops
from mpvbench.sample._lines import LineFile
from mpvbench.sample._physics import STEP_S

__all__ = ["write_polled", "write_collector"]

#: a curl loop's period: the sleep plus the request's time [s]
POLL_SLEEP_S = 30.0
POLL_REQUEST_S = (0.05, 0.35)


def _minute_energies(ctx: _Ctx, t: np.ndarray, e_cum: np.ndarray):
    """minute_ts [s] of each sample and by_minute [mWh] of the three minutes before it."""
    epoch0 = float(ctx.epoch[0])
    per_min = 60 // STEP_S
    step = np.clip(((t - epoch0) // STEP_S).astype(np.int64), 0, len(ctx.epoch) - 1)
    m = (step // per_min) * per_min  # step index of the current minute's start
    out = []
    for k in range(3):
        hi = np.clip(m - per_min * k, 0, None)
        lo = np.clip(m - per_min * (k + 1), 0, None)
        out.append((e_cum[hi] - e_cum[lo]) * 1000.0)
    minute_ts = np.asarray(ctx.epoch, dtype=np.int64)[m] - 60
    return step, minute_ts, out


def _status_fields(ctx: _Ctx, t: np.ndarray, keep: np.ndarray) -> tuple[dict, np.ndarray]:
    """The Switch status of every kept sample, with the meter's sign."""
    p = ctx.measured(1)
    sign = float(ctx.spec.meter_sign)
    gen = np.clip(ctx.truth.p_ac_w, 0.0, None) * STEP_S / 3600.0
    draw = np.clip(-ctx.truth.p_ac_w, 0.0, None) * STEP_S / 3600.0
    # the plug's counters: consumption on aenergy, feed-in on ret_aenergy (meter_sign -1)
    e_out = np.concatenate([[0.0], np.cumsum(gen if sign < 0 else draw)])
    e_in = np.concatenate([[0.0], np.cumsum(draw if sign < 0 else gen)])
    ret0 = float(ctx.rng.uniform(3e4, 2e5))
    imp0 = float(ctx.rng.uniform(50.0, 500.0))
    step, minute_ts, r_by = _minute_energies(ctx, t, e_out)
    _, _, a_by = _minute_energies(ctx, t, e_in)
    k = step[keep]
    apower = sign * p[k]
    v = ctx.truth.voltage_v[k]
    tc = ctx.truth.temp_plug_c[k] + 9.0  # the plug's own board temperature
    fields = {
        "apower": F.fixed(apower, 1),
        "voltage": F.fixed(v, 1),
        "current": F.fixed(np.abs(apower) / v, 3),
        "a_total": F.fixed(imp0 + e_in[k + 1], 3),
        "a0": F.fixed(a_by[0][keep], 3),
        "a1": F.fixed(a_by[1][keep], 3),
        "a2": F.fixed(a_by[2][keep], 3),
        "r_total": F.fixed(ret0 + e_out[k + 1], 3),
        "r0": F.fixed(r_by[0][keep], 3),
        "r1": F.fixed(r_by[1][keep], 3),
        "r2": F.fixed(r_by[2][keep], 3),
        "minute_ts": F.integers(minute_ts[keep]),
        "tc": F.fixed(tc, 1),
        "tf": F.fixed(tc * 9.0 / 5.0 + 32.0, 1),
    }
    return fields, minute_ts[keep]


def write_polled(ctx: _Ctx) -> list[LineFile]:
    """Bare ``Switch.GetStatus`` responses of a curl loop, no stamp added (module docstring)."""
    sid = ctx.spec.system_id
    rel = f"{sid}/switch-getstatus.jsonl"
    rng = ctx.crng
    epoch0, end = float(ctx.epoch[0]), float(ctx.epoch[-1] + STEP_S)
    n = int((end - epoch0) / POLL_SLEEP_S)
    t = epoch0 + 3.0 + np.cumsum(POLL_SLEEP_S + rng.uniform(*POLL_REQUEST_S, n))
    t = np.round(t[t < end], 3)
    keep = np.ones(len(t), dtype=bool)
    _standard_drops(ctx, rel, t, keep)
    fields, minute_ts = _status_fields(ctx, t, keep)
    r = F.Renderer(F.SHELLY_SWITCH_STATUS, fields)
    lf = LineFile(rel, sid, lines=_lines(r, t[keep]))
    _corrupt(
        ctx,
        lf,
        r,
        [
            ("the plug did not answer: curl's error message", {"__garbage__": ""}),
            ("truncated JSON (the loop was stopped mid-write)", {"__truncate__": 0.6}),
            ('apower is not a number: "NaN"', {"apower": '"NaN"'}),
        ],
    )
    for line in lf.lines:  # curl's own message rather than a generic garbage line
        if line.kind == "corrupt" and line.text in F.GARBAGE:
            line.text = F.CURL_TIMEOUT
    _duplicates(ctx, lf, 2)
    K.tag_clipping(ctx, [lf])
    minutes = {int(minute_ts[x.rec]) for x in lf.lines if x.kind == "good"}
    lf.extra = {
        "stamp_field": "aenergy.minute_ts",
        "poll_s": POLL_SLEEP_S,
        "readings": len(minutes),  # one per minute: the samples that share a minute_ts
    }
    return [lf]


def write_collector(ctx: _Ctx) -> list[LineFile]:
    """RPC response frames with a collector's ``ts``, every 60 s (module docstring)."""
    sid = ctx.spec.system_id
    rel = f"{sid}/plug-rpc.jsonl"
    idx = ctx.sample_index(2)
    t = np.asarray(ctx.epoch[idx], dtype=float) + ctx.crng.uniform(0.1, 0.9, len(idx))
    keep = np.ones(len(t), dtype=bool)
    _standard_drops(ctx, rel, t, keep)
    fields, _ = _status_fields(ctx, t, keep)
    src = "shellyplusplugs-" + "".join(f"{b:02x}" for b in ctx.crng.integers(0, 256, 6))
    n = int(keep.sum())
    fields.update(
        {"rid": F.integers(np.arange(1, n + 1)), "src": [src] * n, "ts": F.fixed(t[keep], 2)}
    )
    r = F.Renderer(F.SHELLY_SWITCH_RPC, fields)
    lf = LineFile(rel, sid, lines=_lines(r, t[keep]))
    if ctx.spec.meter_sign < 0 and not ctx.spec.invert_power:
        K.inverted_sign(ctx, rel)
    ctx.device_ids = [src]
    _corrupt(
        ctx,
        lf,
        r,
        [
            ("truncated JSON (write interrupted)", {"__truncate__": 0.5}),
            ("garbage line", {"__garbage__": ""}),
        ],
    )
    _duplicates(ctx, lf, 2)
    K.tag_clipping(ctx, [lf])
    return [lf]
