"""A polled Shelly Plus Plug S log without collector stamps, with the truth it was made from.

What an owner records with the plainest loop there is::

    while true; do curl -s "http://plug/rpc/Switch.GetStatus?id=0"; echo; sleep 30; done >> plug.jsonl

One ``Switch.GetStatus`` result per line, as the Shelly Gen2 API documents it (Switch component
status): ``apower`` [W] the last measured power, ``aenergy.total`` [Wh] the counter,
``aenergy.by_minute`` [mWh] the energy of the last three complete minutes (newest first) and
``aenergy.minute_ts`` the first second (UTC) of the last complete minute, ``ret_aenergy`` the
same for returned energy, ``temperature`` [degC, degF]. Every poll within a clock minute
repeats its ``minute_ts``: two polls per stamp at 30 s.

The device is simulated second by second: a PV power curve (clear-sky shape with seeded clouds,
0 W at night), its counter integrated from it, the per-minute energies taken from the counter at
the minute boundaries, exactly as the device keeps them. The truth (power per second, counter at
every second) is returned beside the lines, so that tests compare against it, not against the
reader.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

#: 2024-06-01T00:00:00Z [s]
START = 1_717_200_000
POLL_S = 30
DEVICE = "shellyplusplugs-e8db84d5a1b2"


@dataclass
class PolledLog:
    lines: list[str]
    poll_t: np.ndarray  # poll times [s since the epoch], one per line
    p_w: np.ndarray  # true power of every second from START [W]
    e_cum_wh: np.ndarray  # true counter at every second from START [Wh] (len(p_w) + 1)
    e0_wh: float  # the counter at START [Wh]

    def counter_at(self, t: float) -> float:
        """The device's counter at a whole second ``t`` [Wh]."""
        return float(self.e_cum_wh[int(t) - START])

    def minute_mean_w(self, minute_start: int) -> float:
        """Mean power of the minute starting at ``minute_start`` [W]."""
        e = self.counter_at(minute_start + 60) - self.counter_at(minute_start)
        return e * 60.0


def _power(seconds: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    hour = (seconds % 86400) / 3600.0  # UTC; sunrise ~03:30, sunset ~19:30 in June (Germany)
    shape = np.clip(np.sin(np.pi * (hour - 3.5) / 16.0), 0.0, None) ** 1.2
    clouds = np.repeat(rng.uniform(0.35, 1.0, len(seconds) // 300 + 1), 300)[: len(seconds)]
    return np.round(760.0 * shape * clouds, 1)


def polled_plug_log(days: int = 4, *, seed: int = 16, start: int = START) -> PolledLog:
    """``days`` days of 30-s polls (2880 lines a day) of a Plus Plug S feeding a balcony PV."""
    rng = np.random.default_rng(seed)
    n_s = days * 86400
    seconds = start + np.arange(n_s)
    p = _power(seconds, rng)
    e0 = 12_345.678
    e_cum = e0 + np.concatenate([[0.0], np.cumsum(p) / 3600.0])
    n_polls = n_s // POLL_S
    # curl starts a second or so after the sleep ends, answered within a fraction of a second
    poll_t = start + np.arange(n_polls) * POLL_S + rng.uniform(0.6, 1.4, n_polls)
    lines = []
    for t in poll_t:
        s = int(t)  # the status reflects the last whole second
        minute = (s // 60) * 60  # the clock minute being measured
        by_minute = [
            (e_cum[m - start] - e_cum[m - 60 - start]) * 1000.0 if m - 60 >= start else 0.0
            for m in (minute, minute - 60, minute - 120)
        ]
        volt = 229.0 + 2.0 * rng.random()
        power = float(p[s - start])
        temp = 38.0 + 6.0 * power / 760.0 + rng.normal(0, 0.05)
        status = {
            "id": 0,
            "source": "init",
            "output": True,
            "apower": power,
            "voltage": round(volt, 1),
            "freq": 50.0,
            "current": round(power / volt, 3),
            "aenergy": {
                "total": round(float(e_cum[s - start]), 3),
                "by_minute": [round(b, 3) for b in by_minute],
                "minute_ts": minute - 60,
            },
            "ret_aenergy": {"total": 0.0, "by_minute": [0.0, 0.0, 0.0], "minute_ts": minute - 60},
            "temperature": {"tC": round(temp, 1), "tF": round(temp * 9 / 5 + 32, 1)},
        }
        lines.append(json.dumps(status, separators=(",", ":")))
    return PolledLog(lines, poll_t, p, e_cum, e0)
