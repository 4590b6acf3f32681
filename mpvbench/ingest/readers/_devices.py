"""Systems and device ids: which system a row belongs to."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mpvbench.errors import NoSystemError


def _norm_device(device: str) -> str:
    return str(device).strip().lower()


def device_map(systems: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """``{normalised device id: system_id}`` from the ``device_ids`` lists of systems.toml."""
    out: dict[str, str] = {}
    for system_id, entry in systems.items():
        for dev in entry.get("device_ids", ()) or ():
            out.setdefault(_norm_device(dev), system_id)
    return out


def map_devices(
    devices: pd.Series | None, ctx: Any, path: Path, *, n: int | None = None, first: bool = True
) -> tuple[np.ndarray, np.ndarray, list[str | None]]:
    """System of each row: ``ctx.system_id`` if given, else the row's device id via device_ids.

    Parameters
    ----------
    devices : pandas.Series or None
        Device id per row (None/NaN where a row names none).
    n : int, optional
        Number of rows when ``devices`` is None.
    first : bool
        True for the first chunk of a file that has parsed rows: if none of them names a device
        (and the file has no system), the file as a whole has no system.

    Returns
    -------
    system_id : numpy.ndarray of object
    bad : numpy.ndarray of bool
        Rows whose system cannot be determined.
    reasons : list of str or None

    Raises
    ------
    NoSystemError
        When ``ctx.system_id`` is None and either systems.toml lists no device ids at all, or the
        file's first rows name no device.
    """
    if devices is not None:
        n = len(devices)
        if devices.isna().all():
            devices = None
    n = int(n or 0)
    if ctx.system_id is not None:
        # The file's system (systems.toml 'files' or raw/<system_id>/) wins over device ids.
        return np.full(n, ctx.system_id, dtype=object), np.zeros(n, dtype=bool), [None] * n
    dmap = device_map(ctx.systems)
    if not dmap or (devices is None and first and n > 0):
        raise NoSystemError(
            f"{path}: no system for this file: it matches no 'files' pattern in systems.toml, is not "
            "under raw/<system_id>/, and "
            + ("no system lists device_ids" if not dmap else "its rows name no device id")
        )
    if devices is None:
        devices = pd.Series([None] * n, dtype=object)
    raw = devices.to_numpy(dtype=object)
    norm = pd.Series(raw).astype("string").str.strip().str.lower()
    mapped = norm.map(dmap).to_numpy(dtype=object)
    bad = pd.isna(mapped)
    reasons: list[str | None] = [None] * n
    for i in np.flatnonzero(bad):
        if pd.isna(raw[i]) or str(raw[i]).strip() == "":
            reasons[i] = "no system: the row names no device id and the file matches no system"
        else:
            reasons[i] = f"no system for device '{raw[i]}' (add it to systems.toml device_ids)"
    mapped = np.where(bad, None, mapped)
    return mapped, bad, reasons
