"""Selected tracklets -> tracks by the lambda criterion (tracking.md 2.9).

For two selected tracklets A and B, ``matches`` = common frames whose masks have IoU > gamma,
``lambda = matches / min(|A|, |B|)``; A and B are merged when ``lambda >= lambda_min``,
transitively (union-find). ``MergeConfig.overlap`` says which frames count: ``"tracklet"``
(default) every frame of the two tracklets, ``"selected"`` only the frames each was selected in.
Selection's pairwise penalty makes two overlapping tracklets nearly exclusive in a frame, so with
``"selected"`` near-duplicates that hand an object over to each other almost never share a selected
frame and the object ends up split into several tracks. A track's mask in a
frame comes from the member with the highest unary there. Track ids are 1, 2, ... ordered by
(first frame, first tracklet id): deterministic per recording.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.mining.config import MergeConfig
from fleetmine.mining.tracklets import Tracklet, TrackletFrame

__all__ = ["MinedTrack", "SelectedTracklet", "merge_tracklets"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True, eq=False)
class SelectedTracklet:
    """A tracklet and the frames it was selected in (frame -> unary with offset there)."""

    tracklet: Tracklet
    unary: dict[int, float]

    @property
    def frames(self) -> set[int]:
        return set(self.unary)


@dataclass(frozen=True, kw_only=True, eq=False)
class MinedTrack:
    """A merged track: per-frame states, member tracklet ids, averaged class posterior."""

    id: int
    frames: dict[int, TrackletFrame]
    members: tuple[int, ...]
    posterior: FloatArray | None
    score: float

    @property
    def length(self) -> int:
        return len(self.frames)


class _UnionFind:
    def __init__(self, n: int) -> None:
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _frames_of(item: SelectedTracklet, overlap: str) -> Collection[int]:
    return item.tracklet.frames if overlap == "tracklet" else item.unary


def _matches(items: Sequence[SelectedTracklet], gamma: float, overlap: str) -> dict[tuple[int, int], int]:
    """(i, j) -> number of common frames (``overlap``: of the tracklets or of their selections)
    with mask IoU > gamma."""
    by_frame: dict[int, list[int]] = defaultdict(list)
    for i, item in enumerate(items):
        for f in _frames_of(item, overlap):
            by_frame[f].append(i)
    counts: dict[tuple[int, int], int] = defaultdict(int)
    for f, members in by_frame.items():
        masks = [items[i].tracklet.frames[f].mask for i in members]
        boxes = np.array([m.box for m in masks], dtype=np.float64).reshape(-1, 4)
        touching = ((np.minimum(boxes[:, None, 2], boxes[None, :, 2]) > np.maximum(boxes[:, None, 0], boxes[None, :, 0]))
                    & (np.minimum(boxes[:, None, 3], boxes[None, :, 3]) > np.maximum(boxes[:, None, 1], boxes[None, :, 1])))
        for a_pos, b_pos in zip(*np.nonzero(np.triu(touching, k=1)), strict=True):
            if masks[a_pos].iou(masks[b_pos]) > gamma:
                counts[(members[a_pos], members[b_pos])] += 1
    return counts


def _build(track_id: int, members: list[SelectedTracklet]) -> MinedTrack:
    frames: dict[int, TrackletFrame] = {}
    best: dict[int, float] = {}
    for item in members:
        for f, u in item.unary.items():
            if f not in best or u > best[f]:
                best[f], frames[f] = u, item.tracklet.frames[f]
    posteriors = [(len(item.unary), item.tracklet.posterior) for item in members if item.tracklet.posterior is not None]
    posterior = None
    if posteriors:
        weights = np.array([w for w, _ in posteriors], dtype=np.float64)
        posterior = (weights[:, None] * np.stack([p for _, p in posteriors])).sum(0) / weights.sum()
    score = float(np.mean([best[f] for f in frames]))
    return MinedTrack(id=track_id, frames=dict(sorted(frames.items())),
                      members=tuple(sorted(item.tracklet.id for item in members)), posterior=posterior, score=score)


def merge_tracklets(items: Sequence[SelectedTracklet], config: MergeConfig) -> list[MinedTrack]:
    """Merge selected tracklets into tracks (ids from 1); tracks shorter than
    ``config.min_track_frames`` frames are dropped."""
    items = sorted(items, key=lambda item: (min(item.unary), item.tracklet.id))
    uf = _UnionFind(len(items))
    for (a, b), matches in _matches(items, config.gamma, config.overlap).items():
        shorter = min(len(_frames_of(items[a], config.overlap)), len(_frames_of(items[b], config.overlap)))
        if matches / shorter >= config.lambda_min:
            uf.union(a, b)
    groups: dict[int, list[SelectedTracklet]] = defaultdict(list)
    for i, item in enumerate(items):
        groups[uf.find(i)].append(item)
    ordered = sorted(groups.values(), key=lambda g: (min(min(i.unary) for i in g), min(i.tracklet.id for i in g)))
    tracks = []
    for group in ordered:
        track = _build(len(tracks) + 1, group)
        if track.length >= config.min_track_frames:
            tracks.append(track)
    return tracks
