"""Time is int nanoseconds since the UNIX epoch (UTC); windows are half-open ``[start, stop)``.

Conversions happen once, at the ingest edge, with the helpers here.
"""

from __future__ import annotations

import calendar
import re
from dataclasses import dataclass

__all__ = [
    "NS_PER_MS",
    "NS_PER_S",
    "NS_PER_US",
    "TimeWindow",
    "format_iso_ns",
    "from_sec_nsec",
    "ns_to_seconds",
    "parse_iso_ns",
    "seconds_to_ns",
    "to_sec_nsec",
]

NS_PER_US = 1_000
NS_PER_MS = 1_000_000
NS_PER_S = 1_000_000_000

_ISO = re.compile(r"^(\d{4})-(\d{2})-(\d{2})[ T](\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?$")


def seconds_to_ns(seconds: float) -> int:
    """Seconds (float) to int nanoseconds, rounded to the nearest nanosecond."""
    return round(seconds * NS_PER_S)


def ns_to_seconds(ns: int) -> float:
    """Int nanoseconds to float seconds (lossy beyond ~1e-7 s for epoch times)."""
    return ns / NS_PER_S


def from_sec_nsec(sec: int, nsec: int) -> int:
    """A (seconds, nanoseconds) pair, as in ROS / protobuf Timestamp, to int nanoseconds."""
    return sec * NS_PER_S + nsec


def to_sec_nsec(ns: int) -> tuple[int, int]:
    """Int nanoseconds to a (seconds, nanoseconds) pair with ``0 <= nanoseconds < 1e9``."""
    return divmod(ns, NS_PER_S)


def parse_iso_ns(text: str) -> int:
    """Parse ``YYYY-MM-DD HH:MM:SS[.fffffffff]`` (naive, read as UTC) to int nanoseconds exactly.

    Up to 9 fractional digits are kept without float rounding (KITTI writes 9).
    Raises ValueError with the offending text when it does not parse.
    """
    match = _ISO.match(text.strip())
    if match is None:
        raise ValueError(f"{text!r} is not a timestamp of the form 'YYYY-MM-DD HH:MM:SS.fffffffff'")
    year, month, day, hour, minute, second = (int(g) for g in match.groups()[:6])
    if not (1 <= month <= 12 and 1 <= day <= 31 and hour < 24 and minute < 60 and second < 61):
        raise ValueError(f"{text!r} has a field out of range")
    frac = match.group(7) or ""
    try:
        epoch = calendar.timegm((year, month, day, hour, minute, second, 0, 0, 0))
    except (OverflowError, ValueError) as err:
        raise ValueError(f"{text!r} is not a representable date") from err
    return epoch * NS_PER_S + int(frac.ljust(9, "0") or 0)


def format_iso_ns(ns: int) -> str:
    """Int nanoseconds to ``YYYY-MM-DD HH:MM:SS.fffffffff`` (UTC), the inverse of parse_iso_ns."""
    import time as _time

    sec, nsec = to_sec_nsec(ns)
    return _time.strftime("%Y-%m-%d %H:%M:%S", _time.gmtime(sec)) + f".{nsec:09d}"


@dataclass(frozen=True, slots=True, kw_only=True)
class TimeWindow:
    """A half-open time window ``[start_ns, stop_ns)``; ``None`` means unbounded on that side."""

    start_ns: int | None = None
    stop_ns: int | None = None

    def __post_init__(self) -> None:
        if self.start_ns is not None and self.stop_ns is not None and self.stop_ns < self.start_ns:
            raise ValueError(f"window stop {self.stop_ns} is before its start {self.start_ns}")

    def __contains__(self, t_ns: int) -> bool:
        if self.start_ns is not None and t_ns < self.start_ns:
            return False
        return self.stop_ns is None or t_ns < self.stop_ns
