"""Parsers for the text files of the source formats; every failure is an ``IngestError``.

Each parser takes the text and the path it came from (for messages only), so the property
tests can feed it arbitrary strings. Messages name the file, the 1-based line and the problem.

Formats:
    * KITTI ``calib_*.txt``: ``key: v1 v2 ...`` lines (floats, ``%e``), e.g. ``P_rect_02: 7.2e+02 ...``;
      non-numeric values (``calib_time: 09-Jan-2012 13:57:47``) are kept as text.
    * KITTI ``timestamps.txt``: ``YYYY-MM-DD HH:MM:SS.fffffffff`` per line (naive, read as UTC);
      blank lines mean a frame without a time.
    * KITTI ``oxts/data/*.txt``: one line of 30 numbers (25 floats, then 5 integers).
    * RobotCar ``*.timestamps``: ``<unix epoch microseconds> <chunk id>`` per line.
    * EuRoC ``data.csv``: ``#header`` then ``<timestamp ns>,<value>[,<value>...]`` per line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import IngestError
from fleetmine.core.time import NS_PER_US, parse_iso_ns

__all__ = [
    "OXTS_FIELDS",
    "CalibFile",
    "Oxts",
    "TimedName",
    "parse_calib",
    "parse_csv_rows",
    "parse_kitti_timestamps",
    "parse_oxts",
    "parse_robotcar_timestamps",
]

OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az",
    "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy", "vel_accuracy",
    "navstat", "numsats", "posmode", "velmode", "orimode",
)
_OXTS_INTS = 5
# Epoch range accepted for any timestamp (1970 .. 2262, the int64-ns horizon).
_MAX_NS = 2**63 - 1


def _where(path: str | Path, line: int | None = None) -> str:
    return f"{str(path)!r}" if line is None else f"{str(path)!r} line {line}"


def _float(token: str, path: str | Path, line: int, what: str) -> float:
    try:
        value = float(token)
    except ValueError as err:
        raise IngestError(f"{_where(path, line)}: {what} {token!r} is not a number.") from err
    if not math.isfinite(value):
        raise IngestError(f"{_where(path, line)}: {what} {token!r} is not a finite number.")
    return value


# -- KITTI calibration ------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class CalibFile:
    """A parsed KITTI calibration file: numeric entries as float64 vectors, the rest as text."""

    path: str
    values: Mapping[str, npt.NDArray[np.float64]]
    text: Mapping[str, str]
    lines: Mapping[str, int]

    def matrix(self, key: str, shape: tuple[int, ...]) -> npt.NDArray[np.float64]:
        """The entry ``key`` reshaped to ``shape``; IngestError if absent or of the wrong size."""
        if key not in self.values:
            if key in self.text:
                raise IngestError(
                    f"{_where(self.path, self.lines[key])}: {key} is {self.text[key]!r}, not numbers.")
            raise IngestError(f"{_where(self.path)} has no {key!r} entry; is it the right calibration file?")
        vector = self.values[key]
        size = int(np.prod(shape))
        if vector.size != size:
            raise IngestError(
                f"{_where(self.path, self.lines[key])}: {key} has {vector.size} values, {size} expected "
                f"for a {'x'.join(map(str, shape))} matrix.")
        return vector.reshape(shape)

    def has(self, key: str) -> bool:
        return key in self.values


def parse_calib(text: str, path: str | Path) -> CalibFile:
    """Parse a KITTI ``key: values`` calibration file (calib_cam_to_cam/velo_to_cam/imu_to_velo)."""
    values: dict[str, npt.NDArray[np.float64]] = {}
    texts: dict[str, str] = {}
    lines: dict[str, int] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise IngestError(f"{_where(path, number)}: expected 'KEY: values', found {raw[:60]!r}.")
        if key in lines:
            raise IngestError(f"{_where(path, number)}: {key} appears twice (first on line {lines[key]}).")
        lines[key] = number
        tokens = rest.split()
        try:
            vector = np.array([float(t) for t in tokens], dtype=np.float64)
        except ValueError:
            texts[key] = rest.strip()
            continue
        if not np.all(np.isfinite(vector)):
            raise IngestError(f"{_where(path, number)}: {key} holds a value that is not finite.")
        values[key] = vector
    if not lines:
        raise IngestError(f"{_where(path)} is empty; a KITTI calibration file has 'KEY: values' lines.")
    return CalibFile(path=str(path), values=values, text=texts, lines=lines)


# -- KITTI timestamps -------------------------------------------------------------------------
def parse_kitti_timestamps(text: str, path: str | Path) -> list[int | None]:
    """Nanoseconds (UTC) per line of a KITTI ``timestamps.txt``; ``None`` for a blank line.

    The index in the list is the frame index (line i <-> file i), so a blank line never shifts
    later frames. A trailing newline does not add a frame.
    """
    out: list[int | None] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            out.append(None)
            continue
        try:
            ns = parse_iso_ns(line)
        except ValueError as err:
            raise IngestError(
                f"{_where(path, number)}: {line[:40]!r} is not a timestamp of the form "
                "'YYYY-MM-DD HH:MM:SS.fffffffff'.") from err
        if not 0 <= ns <= _MAX_NS:
            raise IngestError(f"{_where(path, number)}: {line[:40]!r} is outside 1970..2262.")
        out.append(ns)
    return out


# -- KITTI oxts -------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Oxts:
    """One OXTS packet: position (deg, deg, m), attitude (rad), position accuracy (m), status."""

    lat: float
    lon: float
    alt: float
    roll: float
    pitch: float
    yaw: float
    pos_accuracy: float
    navstat: int
    numsats: int
    values: tuple[float, ...]


def parse_oxts(text: str, path: str | Path) -> Oxts:
    """Parse one ``oxts/data/NNNNNNNNNN.txt`` (30 space-separated numbers on the first line)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) != 1:
        raise IngestError(f"{_where(path)} has {len(lines)} non-empty lines; an OXTS packet has one.")
    tokens = lines[0].split()
    number = text.splitlines().index(lines[0]) + 1
    if len(tokens) != len(OXTS_FIELDS):
        raise IngestError(
            f"{_where(path, number)}: {len(tokens)} values, {len(OXTS_FIELDS)} expected "
            f"({' '.join(OXTS_FIELDS[:3])} ... {OXTS_FIELDS[-1]}).")
    values = tuple(_float(t, path, number, name) for t, name in zip(tokens, OXTS_FIELDS, strict=True))
    lat, lon = values[0], values[1]
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0):
        raise IngestError(f"{_where(path, number)}: latitude {lat} / longitude {lon} is out of range.")
    ints = values[-_OXTS_INTS:]
    if any(v != int(v) or abs(v) > 2**31 for v in ints):
        raise IngestError(f"{_where(path, number)}: the last five OXTS fields (navstat ... orimode) must be integers.")
    return Oxts(lat=lat, lon=lon, alt=values[2], roll=values[3], pitch=values[4], yaw=values[5],
                pos_accuracy=values[23], navstat=int(values[25]), numsats=int(values[26]), values=values)


# -- RobotCar / EuRoC -------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TimedName:
    """One line of a timestamp list: time in ns (UTC), the file it names, and its line number."""

    time_ns: int
    name: str
    line: int
    chunk: int = 0


def _int_token(token: str, path: str | Path, number: int, what: str) -> int:
    if not token.isascii() or not token.isdigit():
        raise IngestError(f"{_where(path, number)}: {what} {token[:30]!r} is not a non-negative integer.")
    return int(token)


def parse_robotcar_timestamps(text: str, path: str | Path) -> list[TimedName]:
    """Parse a RobotCar ``<sensor>.timestamps``: ``<unix us> <chunk>`` per line -> ``<us>.png``."""
    out: list[TimedName] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) != 2:
            raise IngestError(
                f"{_where(path, number)}: expected '<microseconds> <chunk>', found {raw[:60]!r}.")
        us = _int_token(tokens[0], path, number, "timestamp")
        chunk = _int_token(tokens[1], path, number, "chunk id")
        if us * NS_PER_US > _MAX_NS:
            raise IngestError(f"{_where(path, number)}: timestamp {us} us is beyond the year 2262.")
        out.append(TimedName(time_ns=us * NS_PER_US, name=f"{tokens[0]}.png", line=number, chunk=chunk))
    return out


def parse_csv_rows(text: str, path: str | Path, *, columns: int | None = None) -> list[tuple[int, list[str], int]]:
    """Parse an EuRoC/ASL ``data.csv``: ``#`` comment/header lines, then ``<ns>,v1,...`` rows.

    Returns (timestamp ns, the remaining fields stripped, 1-based line) per row. ``columns``, when
    given, is the required number of fields after the timestamp.
    """
    rows: list[tuple[int, list[str], int]] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if columns is not None and len(fields) - 1 != columns:
            raise IngestError(
                f"{_where(path, number)}: {len(fields)} comma-separated fields, {columns + 1} expected.")
        if len(fields) < 2:
            raise IngestError(f"{_where(path, number)}: expected '<timestamp ns>,<value>', found {raw[:60]!r}.")
        ns = _int_token(fields[0], path, number, "timestamp")
        if ns > _MAX_NS:
            raise IngestError(f"{_where(path, number)}: timestamp {ns} ns is beyond the year 2262.")
        rows.append((ns, fields[1:], number))
    return rows
