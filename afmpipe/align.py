"""Curve times and the RH log on one clock; RH, T, spread and plateau per curve (SPEC section 3).

Clocks
------
Every instrument writes its own wall-clock time. With the manifest's ``timezone`` (IANA) and
``clock_offset`` (instrument clock minus true time) the true UTC instant is

    t_true = localize(t_clock, timezone) -> UTC, minus clock_offset.

A tz-aware time in a file keeps its own offset (the zone is then not needed); the clock offset
still applies. Dates are never taken from file names or file times.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from zoneinfo import ZoneInfo

import numpy as np

__all__ = ["instrument_time_to_utc", "local_times_to_utc"]


def instrument_time_to_utc(t: datetime, timezone: str = "UTC", clock_offset: float = 0.0) -> np.datetime64:
    """One instrument clock time -> UTC ``datetime64[ns]`` (true = clock - offset).

    Parameters
    ----------
    t
        Naive (the instrument's local wall clock in ``timezone``) or tz-aware.
    timezone
        IANA zone of the instrument clock.
    clock_offset
        Instrument clock minus true time [s].
    """
    if t.tzinfo is None:
        # fold=0: an ambiguous wall time in the autumn DST change is taken as the first (DST) one
        t = t.replace(tzinfo=ZoneInfo(timezone))
    utc = t.astimezone(UTC).replace(tzinfo=None) - timedelta(seconds=float(clock_offset))
    return np.datetime64(utc, "ns")


def local_times_to_utc(
    local: np.ndarray, timezone: str = "UTC", clock_offset: float = 0.0
) -> np.ndarray:
    """Naive local wall-clock ``datetime64`` values -> UTC ``datetime64[ns]`` (vectorised).

    Nonexistent times (spring-forward gap) are shifted forward, ambiguous ones (fall-back hour)
    are resolved by order where possible (pandas ``ambiguous="infer"``), else as DST.
    """
    import pandas as pd

    idx = pd.DatetimeIndex(np.asarray(local, dtype="datetime64[ns]"))
    if timezone not in ("UTC", "Etc/UTC"):
        try:
            idx = idx.tz_localize(timezone, ambiguous="infer", nonexistent="shift_forward")
        except Exception:  # noqa: BLE001 - "infer" fails on unsorted or repeated stamps
            amb = np.ones(len(idx), dtype=bool)
            idx = idx.tz_localize(timezone, ambiguous=amb, nonexistent="shift_forward")
        idx = idx.tz_convert("UTC").tz_localize(None)
    out = idx.values.astype("datetime64[ns]")
    return out - np.timedelta64(int(round(float(clock_offset) * 1e9)), "ns")
