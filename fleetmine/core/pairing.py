"""Pairing two image streams by log time within a tolerance (stereo left/right, colour/depth).

Every sensor keeps its own time in a recording (DESIGN.md 2.1: ``log_time`` = sensor time), so the
two images of a stereo pair or an RGB-D frame rarely share a nanosecond: KITTI's right camera
fires about 0.5 ms before the left one, a Kinect's depth image comes a few ms after the colour.
``TimePairer`` pairs them as they stream in log-time order: each *reference* image (left, colour)
takes the nearest not yet taken *partner* image (right, depth) whose time is within
``tolerance_ns`` of its own; a reference image with none, and a partner image that no reference
image took, are left out and counted. Memory stays bounded: nothing older than the tolerance
behind the newest time is kept.

The default tolerance is half the frame period of the reference stream (``default_tolerance_ns``):
the largest that can never pair an image with the neighbour of its true partner.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from fleetmine.core.errors import ContractError
from fleetmine.core.time import TimeWindow

__all__ = ["DEFAULT_FRAME_PERIOD_NS", "PairingCounts", "TimePairer", "default_tolerance_ns", "frame_period_ns",
           "pair_in_window", "widened"]

T = TypeVar("T")

DEFAULT_FRAME_PERIOD_NS = 100_000_000
"""Frame period assumed when a stream has fewer than two images (10 Hz, KITTI's rate)."""


def frame_period_ns(times_ns: Sequence[int]) -> int | None:
    """The median interval between consecutive distinct log times (ns), or None for < 2 times.

    The median, not the mean, so that dropped frames (one doubled interval) do not move it.
    """
    times = np.unique(np.asarray(times_ns, dtype=np.int64))
    if times.size < 2:
        return None
    return int(np.median(np.diff(times)))


def default_tolerance_ns(times_ns: Sequence[int]) -> int:
    """Half the frame period of the reference stream's log times (``DEFAULT_FRAME_PERIOD_NS`` when
    the stream has fewer than two distinct times)."""
    period = frame_period_ns(times_ns)
    return (DEFAULT_FRAME_PERIOD_NS if period is None else period) // 2


@dataclass(kw_only=True)
class PairingCounts:
    """What a ``TimePairer`` did: pairs made, reference and partner images left without a pair."""

    pairs: int = 0
    unpaired_reference: int = 0
    unpaired_partner: int = 0
    largest_offset_ns: int = 0  # max |t_partner - t_reference| over the pairs made


@dataclass
class TimePairer(Generic[T]):
    """Streaming nearest-in-time pairing of a reference stream with a partner stream.

    Feed items in non-decreasing log time with ``push``; it returns the pairs that are settled
    (no later item can change them), ``finish`` returns the rest. A pair is settled once the
    stream has moved more than ``tolerance_ns`` past its reference image.

    Args:
        tolerance_ns: the largest |t_partner - t_reference| that pairs, ns (>= 0).
    """

    tolerance_ns: int
    counts: PairingCounts = field(default_factory=PairingCounts)
    _refs: deque[tuple[int, T]] = field(default_factory=deque)
    _partners: deque[tuple[int, T]] = field(default_factory=deque)
    _last_ns: int | None = None

    def __post_init__(self) -> None:
        if self.tolerance_ns < 0:
            raise ContractError(f"a pairing tolerance must be >= 0 ns, not {self.tolerance_ns}")

    def push(self, t_ns: int, item: T, *, reference: bool) -> list[tuple[T, T]]:
        """Add one item at log time ``t_ns``; returns the (reference, partner) pairs now settled."""
        if self._last_ns is not None and t_ns < self._last_ns:
            raise ContractError(f"pairing needs items in log-time order; {t_ns} ns came after {self._last_ns} ns")
        self._last_ns = t_ns
        (self._refs if reference else self._partners).append((t_ns, item))
        return self._settle(t_ns)

    def finish(self) -> list[tuple[T, T]]:
        """The pairs still open at the end of the stream; unpaired leftovers are counted."""
        pairs = self._settle(None)
        self.counts.unpaired_partner += len(self._partners)
        self._partners.clear()
        return pairs

    def _settle(self, now_ns: int | None) -> list[tuple[T, T]]:
        tol, out = self.tolerance_ns, []
        while self._refs and (now_ns is None or self._refs[0][0] + tol < now_ns):
            t_ref, ref = self._refs.popleft()
            self._drop_partners_before(t_ref - tol)
            mate = self._nearest(t_ref)
            if mate is None:
                self.counts.unpaired_reference += 1
                continue
            t_mate, partner = self._partners[mate]
            del self._partners[mate]
            self.counts.pairs += 1
            self.counts.largest_offset_ns = max(self.counts.largest_offset_ns, abs(t_mate - t_ref))
            out.append((ref, partner))
        # partners no pending or future reference image can reach
        horizon = self._refs[0][0] if self._refs else now_ns
        if horizon is not None:
            self._drop_partners_before(horizon - tol)
        return out

    def _drop_partners_before(self, t_ns: int) -> None:
        while self._partners and self._partners[0][0] < t_ns:
            self._partners.popleft()
            self.counts.unpaired_partner += 1

    def _nearest(self, t_ref: int) -> int | None:
        """Index of the pending partner nearest to ``t_ref`` within the tolerance (earlier on a tie)."""
        best, best_dt = None, self.tolerance_ns + 1
        for i, (t, _) in enumerate(self._partners):
            if t > t_ref + self.tolerance_ns:
                break
            dt = abs(t - t_ref)
            if dt < best_dt:
                best, best_dt = i, dt
        return best


def widened(window: TimeWindow, tolerance_ns: int) -> TimeWindow:
    """``window`` grown by ``tolerance_ns`` on each bounded side (never below 0): what to read so
    that images at the window's edges find their partners."""
    return TimeWindow(start_ns=None if window.start_ns is None else max(window.start_ns - tolerance_ns, 0),
                      stop_ns=None if window.stop_ns is None else window.stop_ns + tolerance_ns)


def pair_in_window(items: Iterable[tuple[int, bool, T]], window: TimeWindow, tolerance_ns: int,
                   counts: PairingCounts) -> Iterator[tuple[T, T]]:
    """Pairs of ``items`` ((log time, is reference, item) in log-time order, read from
    ``widened(window, tolerance_ns)``) whose reference lies in ``window``.

    Items outside the window take part in the pairing, so that the images at its edges pair as in
    a full read; pairs with a reference outside are not yielded, and items outside the window are
    never counted as unpaired. ``counts`` is filled in when the iteration ends.
    """
    pairer: TimePairer[tuple[T, bool]] = TimePairer(tolerance_ns=tolerance_ns)
    outside = {"ref": 0, "partner": 0, "ref paired": 0, "partner paired": 0}

    def inside_pairs(settled: list[tuple[tuple[T, bool], tuple[T, bool]]]) -> Iterator[tuple[T, T]]:
        for (ref, ref_inside), (partner, partner_inside) in settled:
            outside["partner paired"] += not partner_inside
            if ref_inside:
                yield ref, partner
            else:
                outside["ref paired"] += 1

    for t_ns, reference, item in items:
        inside = t_ns in window
        outside["ref" if reference else "partner"] += not inside
        yield from inside_pairs(pairer.push(t_ns, (item, inside), reference=reference))
    yield from inside_pairs(pairer.finish())
    done = pairer.counts
    counts.pairs = done.pairs - outside["ref paired"]
    counts.unpaired_reference = done.unpaired_reference - (outside["ref"] - outside["ref paired"])
    counts.unpaired_partner = done.unpaired_partner - (outside["partner"] - outside["partner paired"])
    counts.largest_offset_ns = done.largest_offset_ns
