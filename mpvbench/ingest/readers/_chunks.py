"""Building chunks: per-row failures of a block assembled into a Chunk."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.ingest._types import Chunk
from mpvbench.ingest.readers._frames import make_readings, make_rejects
from mpvbench.ingest.readers._lines import LineBlock, overlong_reason
from mpvbench.ingest.readers._tz import DstPairing


class ChunkBuilder:
    """Collect per-row failures of one block and assemble the :class:`Chunk`.

    Rows are addressed by position ``pos`` in the block; ``rows`` are the positions that reached
    field parsing (structurally sound lines). A row's first failure reason wins.
    """

    def __init__(self, block: LineBlock, rows: np.ndarray, system_id: str | None = None):
        self.block = block
        self.default_system = system_id
        self.rows = np.asarray(rows, dtype=np.int64)
        self.bad = np.zeros(len(self.rows), dtype=bool)
        self.reasons: list[str | None] = [None] * len(self.rows)
        self.system_id = np.full(len(self.rows), None, dtype=object)
        self._extra_pos: list[int] = []
        self._extra_reason: list[str] = []
        self._extra_system: list[Any] = []
        self.rows_skipped = 0
        #: DST pairing state of the file (see DstPairing), or None.
        self.pairing: DstPairing | None = None

    def skip_lines(self, pos: Sequence[int] | np.ndarray) -> None:
        """Count lines that the reader recognises as not-data by a documented rule (skipped)."""
        self.rows_skipped += len(pos)

    def reject_lines(self, pos: Sequence[int] | np.ndarray, reasons: Sequence[str]) -> None:
        """Reject lines that never reached field parsing (wrong field count, bad JSON...)."""
        self._extra_pos.extend(int(p) for p in pos)
        self._extra_reason.extend(reasons)
        self._extra_system.extend([self.default_system] * len(reasons))

    def _defer(self, pending: np.ndarray, columns: dict[str, Any]) -> None:
        """Hand rows with a not-yet-repeated ambiguous wall time to the file's DstPairing."""
        pairing = self.pairing
        assert pairing is not None
        idx = np.flatnonzero(pending)
        cols = {}
        for key, val in columns.items():
            if val is None or np.isscalar(val):
                cols[key] = np.full(len(self.rows), np.nan if val is None else val)
            elif isinstance(val, pd.Series):
                cols[key] = val.reset_index(drop=True).to_numpy()
            else:
                cols[key] = np.asarray(val)
        frame = make_readings(
            system_id=self.system_id[idx],
            source_row=self.block.line_no[self.rows[idx]],
            **{k: (pd.Series(v[idx]) if k == "ts" else v[idx]) for k, v in cols.items()},
        )
        for j, i in enumerate(idx):
            reading = frame.iloc[j].to_dict()
            reason, key = pairing.reason_of[int(i)]
            row = {
                "reading": reading,
                "source_row": int(reading["source_row"]),
                "raw": self.block.text(int(self.rows[i])),
                "reason": reason,
                "system_id": self.system_id[i],
            }
            pairing.held.setdefault(key, []).append(row)

    def fail(self, mask: np.ndarray, reasons: Sequence[str | None]) -> None:
        """Mark rows (aligned with ``rows``) as rejected with their reasons."""
        mask = np.asarray(mask, dtype=bool)
        for i in np.flatnonzero(mask & ~self.bad):
            self.reasons[i] = reasons[i] or "unreadable row"
        self.bad |= mask

    def build(self, *, device: Any = None, **columns: Any) -> Chunk:
        """Chunk with readings = good rows (``columns`` aligned with ``rows``) and all rejects.

        ``device`` (a :class:`~mpvbench.ingest.readers._polled.DeviceStamps` aligned with
        ``rows``) goes with the readings it describes, for the samples of polled devices to be
        combined.
        """
        from mpvbench.ingest._types import Chunk

        pairing = self.pairing
        pending = None
        if (
            pairing is not None
            and pairing.pending is not None
            and len(pairing.pending) == len(self.rows)
            and pairing.pending.any()
        ):
            pending = np.asarray(pairing.pending, dtype=bool) & ~self.bad
        ok = ~self.bad if pending is None else ~self.bad & ~pending
        if pending is not None and pending.any():
            self._defer(pending, columns)
        all_ok = bool(ok.all())
        cols = {}
        for key, val in columns.items():
            if val is None or np.isscalar(val) or all_ok:
                cols[key] = val
            elif isinstance(val, pd.Series):
                cols[key] = val.reset_index(drop=True)[ok]
            else:
                cols[key] = np.asarray(val)[ok]
        if all_ok:
            sid, rows = self.system_id, self.block.line_no[self.rows]
        else:
            sid, rows = self.system_id[ok], self.block.line_no[self.rows[ok]]
        readings = make_readings(system_id=sid, source_row=rows, **cols)
        if device is not None and not all_ok:
            device = device.take(np.flatnonzero(ok))
        if pairing is not None and pairing.released:
            extra = pd.DataFrame([r["reading"] for r in pairing.released])[readings.columns]
            extra["ts"] = extra["ts"].astype("datetime64[ns, UTC]")
            pairing.released = []
            readings = pd.concat([readings, extra], ignore_index=True).astype(readings.dtypes)
            if device is not None:  # released rows are local wall times: stamps of their own
                device = device.padded(len(readings))
        bad_idx = np.flatnonzero(self.bad)
        pos = np.concatenate([self.rows[bad_idx], np.asarray(self._extra_pos, dtype=np.int64)])
        reasons = [self.reasons[i] for i in bad_idx] + self._extra_reason
        systems = list(self.system_id[bad_idx]) + self._extra_system
        rows = list(self.block.line_no[pos])
        texts = self.block.texts(pos)
        for line_no, prefix, length in self.block.overlong:
            rows.append(line_no)
            texts.append(prefix)
            reasons.append(overlong_reason(length))
            systems.append(self.default_system)
        order = np.argsort(np.asarray(rows, dtype=np.int64), kind="stable")
        rejects = make_rejects(
            np.asarray(rows, dtype=np.int64)[order],
            [texts[i] for i in order],
            [reasons[i] for i in order],
            [systems[i] for i in order],
        )
        return Chunk(
            readings=readings,
            rejects=rejects,
            rows_read=len(readings) + len(rejects) + self.rows_skipped,
            rows_skipped=self.rows_skipped,
            rows_held=self.block.held,
            device=device,
        )
