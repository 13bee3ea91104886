"""The mining back end as one object: tracklets -> near-online selection -> merging.

``MiningSession.update(frame, observations)`` takes the front end's output frame by frame;
selection of frame t runs once frame ``t + W/2`` has been seen (latency W/2). ``finish()``
flushes the last frames, merges the selected tracklets and returns a ``SessionResult``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import MiningError
from fleetmine.mining.config import MiningConfig
from fleetmine.mining.backend.coasting import BandFrame, coast_tracks
from fleetmine.mining.backend.merging import MinedTrack, SelectedTracklet, merge_tracklets
from fleetmine.mining.backend.selection import select_frame
from fleetmine.mining.backend.tracklets import Tracklet, TrackletTracker
from fleetmine.mining.types import FrameData, Observation

FloatArray = npt.NDArray[np.float64]

__all__ = ["FrameInfo", "MiningSession", "SessionResult", "Statistics"]


@dataclass(frozen=True, kw_only=True)
class Statistics:
    """The counts of the mining paper's Table 1 (plus known / unknown tracks)."""

    frames: int = 0
    proposals: int = 0
    tracklets: int = 0
    selected: int = 0
    tracks: int = 0
    known: int = 0
    unknown: int = 0

    @property
    def compression(self) -> float:
        """Proposals per track (how much the tracker condenses its input)."""
        return self.proposals / self.tracks if self.tracks else 0.0


@dataclass(frozen=True, kw_only=True, eq=False)
class FrameInfo:
    """What write-back needs of a processed frame."""

    index: int
    timestamp_ns: int
    camera: str
    calibration: CameraCalibration
    pose: FloatArray | None = None  # (4, 4) camera -> world


@dataclass(frozen=True, kw_only=True, eq=False)
class SessionResult:
    """Tracks, per-frame info, counts and back-end seconds per step."""

    tracks: list[MinedTrack]
    frames: dict[int, FrameInfo]
    proposals_per_frame: dict[int, int]
    tracklets: int
    selected: int
    seconds: dict[str, float] = field(default_factory=dict)
    cpu_seconds: dict[str, float] = field(default_factory=dict)


class MiningSession:
    """Runs the back end over one recording's frames (in order)."""

    def __init__(self, config: MiningConfig | None = None, *,
                 cpu_clock: Callable[[], float] = time.process_time) -> None:
        """``cpu_clock`` times the stages' CPU: the process's (default, all threads) or, when
        another thread works beside the session (the overlapped front end), ``time.thread_time``."""
        self.config = config or MiningConfig()
        self._cpu_clock = cpu_clock
        self.tracker = TrackletTracker(self.config.tracklets, self.config.selection)
        self.frames: dict[int, FrameInfo] = {}
        self.proposals: dict[int, int] = {}
        self._bands: dict[int, BandFrame] = {}  # RGB-D depth border band per frame (coasting.py)
        self._order: list[int] = []
        self._pool: dict[int, Tracklet] = {}
        self._selected: dict[int, SelectedTracklet] = {}
        self._next_select = 0
        self._components_rig = False  # selection.components applies to this rig (set by update)
        self._finished = False
        self.seconds = {"tracklets": 0.0, "selection": 0.0, "merging": 0.0}
        self.cpu_seconds = dict.fromkeys(self.seconds, 0.0)  # CPU time of cpu_clock (robust to machine load)

    def update(self, frame: FrameData, observations: Sequence[Observation]) -> None:
        if self._finished:
            raise MiningError("MiningSession.update was called after finish().")
        start, cpu = time.perf_counter(), self._cpu_clock()
        self.frames[frame.index] = FrameInfo(index=frame.index, timestamp_ns=frame.timestamp_ns,
                                             camera=frame.camera, calibration=frame.calibration,
                                             pose=np.asarray(frame.pose, dtype=np.float64))
        self.proposals[frame.index] = len(observations)
        _, _, left, right = frame.depth_border
        self._bands[frame.index] = BandFrame(timestamp_ns=frame.timestamp_ns, width=frame.calibration.width,
                                             height=frame.calibration.height, left=left, right=right)
        self._order.append(frame.index)
        limit = self.config.selection.components_max_focal_baseline  # the rig gate of component search
        fb = frame.calibration.fx * frame.baseline
        self._components_rig = limit <= 0 or 0 < fb <= limit
        for tracklet in self.tracker.update(frame, observations):
            self._pool[tracklet.id] = tracklet
        self.seconds["tracklets"] += time.perf_counter() - start
        self.cpu_seconds["tracklets"] += self._cpu_clock() - cpu
        half = self.config.selection.window // 2
        while self._next_select < len(self._order) - half:
            self._select(self._order[self._next_select])
            self._next_select += 1

    def _select(self, t: int) -> None:
        start, cpu = time.perf_counter(), self._cpu_clock()
        candidates = [tr for tr in (*self.tracker.active, *self._pool.values()) if t in tr.frames]
        chosen, unary = select_frame(candidates, t, self.tracker, self.config.selection,
                                     components=self._components_rig)
        by_id = {c.id: u for c, u in zip(candidates, unary, strict=True)}
        for tracklet in chosen:
            item = self._selected.get(tracklet.id)
            if item is None:
                item = self._selected[tracklet.id] = SelectedTracklet(tracklet=tracklet, unary={})
            item.unary[t] = float(by_id[tracklet.id])
        for tid in [tid for tid, tr in self._pool.items() if tr.end <= t]:
            del self._pool[tid]
        self.tracker.release_before(t + 1 - self.config.selection.window // 2)
        self.seconds["selection"] += time.perf_counter() - start
        self.cpu_seconds["selection"] += self._cpu_clock() - cpu

    def finish(self) -> SessionResult:
        """Flush the selection of the last W/2 frames, merge, and return the result."""
        if self._finished:
            raise MiningError("MiningSession.finish was called twice.")
        self._finished = True
        for tracklet in self.tracker.finish():
            self._pool[tracklet.id] = tracklet
        while self._next_select < len(self._order):
            self._select(self._order[self._next_select])
            self._next_select += 1
        start, cpu = time.perf_counter(), self._cpu_clock()
        selected = []
        for item in self._selected.values():
            # a frame selected while it was a predicted hole is gone when the tracklet ended there
            # (termination trims trailing holes); its selection goes with it
            for t in [t for t in item.unary if t not in item.tracklet.frames]:
                del item.unary[t]
            if item.unary:
                selected.append(item)
        poses = {i: info.pose for i, info in self.frames.items() if info.pose is not None}
        tracks = merge_tracklets(selected, self.config.merging, poses)
        merging = self.config.merging
        tracks = coast_tracks(tracks, self._bands, max_frames=merging.band_coast_frames,
                              min_speed_px=merging.band_coast_min_speed_px)
        self.seconds["merging"] += time.perf_counter() - start
        self.cpu_seconds["merging"] += self._cpu_clock() - cpu
        return SessionResult(tracks=tracks, frames=dict(self.frames), proposals_per_frame=dict(self.proposals),
                             tracklets=self.tracker.exported, selected=len(self._selected),
                             seconds=dict(self.seconds), cpu_seconds=dict(self.cpu_seconds))
